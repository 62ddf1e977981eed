"""The simulator's Biodex torque generator backed by the muscle model (biodex/model_torque.py)."""

import numpy as np
import pytest

from pipeline.simulate import biodex as B, make_subjects
from pipeline.simulate.biodex.model_torque import model_torque_nm, subject_quadriceps


@pytest.fixture(scope="module")
def subject():
    return B.draw_subject(make_subjects(1, 7)[0], np.random.default_rng(3))


def test_model_generator_matches_the_drawn_subject(subject):
    p = subject
    ref_i = p.reference_current_ma
    knee = np.arange(10.0, 100.0, 0.5)
    iso = model_torque_nm(1.0, knee, 0.0, ref_i, 1.0, p)
    # the isometric curve peaks at the subject's drawn angle with the drawn peak torque
    assert knee[np.argmax(iso)] == pytest.approx(p.peak_angle_deg, abs=0.5)
    assert iso.max() == pytest.approx(p.peak_torque_nm, rel=1e-3)
    q = subject_quadriceps(p)
    assert 0.156 * 0.9 < q.vastus.tendon_slack_length_m < 0.156 * 1.1
    assert 0.351 * 0.9 < q.rectus.tendon_slack_length_m < 0.351 * 1.1
    assert subject_quadriceps(p) == q                                # deterministic per subject


def test_model_generator_scales_and_velocity(subject):
    p = subject
    i = p.reference_current_ma
    base = model_torque_nm(1.0, 60.0, 0.0, i, 1.0, p)
    # activation, recruitment and capacity multiply (the simulator's contract)
    assert model_torque_nm(0.0, 60.0, 0.0, i, 1.0, p) == 0.0
    assert model_torque_nm(0.5, 60.0, 0.0, i, 0.8, p) == pytest.approx(0.4 * base)
    assert model_torque_nm(1.0, 60.0, 0.0, p.threshold_current_ma, 1.0, p) == 0.0
    w = np.array([-200.0, -30.0, 0.0, 30.0, 120.0, 240.0])
    f = model_torque_nm(1.0, 60.0, w, i, 1.0, p) / base
    assert np.all(np.diff(f) < 0)                           # force falls with shortening speed
    assert 1.0 < f[0] < 1.25                                # eccentric: below the 1.25 asymptote
    assert f[2] == pytest.approx(1.0)
    assert 0.2 < f[-1] < 0.5                                # 000 Fig. 5: ~35 % at 240 °/s


def test_model_generator_in_simulate_trial(subject):
    # the generator drops into the simulator's replaceable slot
    motion = B.IsokineticMotion(velocity_dps=60.0, flex_deg=90.0, ext_deg=10.0, start_s=1.2,
                                ramp_s=0.05, pause_ext_s=0.5, pause_flex_s=0.5, n_cycles=1)
    plan = B.TrialPlan(session="isokinetic", trial=1, active=True, rate_hz=500, duration_s=5.0,
                       time0_s=0.0, angle_deg=None, velocity_dps=60.0, knee_deg=90.0, motion=motion,
                       trains=[B.StimTrain(start_s=0.8, stop_s=3.0, current_ma=subject.reference_current_ma,
                                           voltage_v=50.0)])
    sig = B.simulate_trial(plan, subject, torque_model=model_torque_nm)
    assert np.isfinite(sig.muscle_nm).all() and sig.muscle_nm.max() > 0.3 * subject.peak_torque_nm
