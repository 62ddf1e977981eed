"""Fits recover the parameters used to simulate a curve; statistics of variant comparisons."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from pipeline.muscle import fitting as F, params as P, quadriceps as Q
from pipeline.muscle.interaction import parameter_interaction

ANGLES = np.array([15, 30, 45, 60, 75, 90.0])


def _iso(p, angles=ANGLES, subject="S1", scale=1.0):
    return pd.DataFrame({"subject": subject, "knee_angle_deg": angles,
                         "torque_nm": scale * Q.isometric_torque_nm(p, angles)})


def test_slack_lengths_recovered():
    p = P.default_quadriceps()
    truth = p.with_slack_lengths(0.150, 0.360)
    data = pd.concat([_iso(truth, subject="S1"), _iso(truth, subject="S2", scale=0.6)])
    fit = F.fit_slack_lengths(data, p)
    assert fit.values["vastus_slack_m"] == pytest.approx(0.150, abs=1e-6)
    assert fit.values["rectus_slack_m"] == pytest.approx(0.360, abs=1e-6)
    assert fit.rms_percent < 1e-4


def test_moment_arm_and_slack_recovered_from_nearby_start():
    p = P.default_quadriceps()
    truth = replace(p.with_slack_lengths(0.16, 0.34), moment_arm=P.MomentArmQuadratic(0.032, -0.012, -0.007))
    data = _iso(truth, np.arange(15, 91, 5.0))
    start = replace(p.with_slack_lengths(0.163, 0.335), moment_arm=P.MomentArmQuadratic(0.033, -0.0125, -0.0072))
    fit = F.fit_moment_arm_and_slack(data, start, n_starts=1)
    assert fit.rms_percent < 0.01
    assert fit.values["c0_m"] == pytest.approx(0.032, rel=2e-2)
    assert fit.values["vastus_slack_m"] == pytest.approx(0.16, rel=2e-3)


def test_hill_constants_recovered_with_uncertainty():
    p = P.default_quadriceps()
    truth = replace(p, hill=replace(p.hill, a_rel=0.45, b_rel_per_s=2.0))
    vel = np.array([0, 10, 30, 60, 90, 120, 240.0])
    data = pd.DataFrame({"subject": "S1", "velocity_dps": vel, "torque_nm": Q.isokinetic_torque(truth, vel)})
    fit = F.fit_hill_constants(data, p)
    assert fit.values["a_rel"] == pytest.approx(0.45, rel=1e-4)
    assert fit.values["b_rel_per_s"] == pytest.approx(2.0, rel=1e-4)
    assert set(fit.stderr) == {"a_rel", "b_rel_per_s"}
    assert fit.correlation.shape == (2, 2)


def test_strength_recovered_per_subject():
    p = P.default_quadriceps()
    data = pd.concat([_iso(p.with_strength(300.0), subject="A"), _iso(p.with_strength(520.0), subject="B")])
    s = F.fit_strength(data, p).set_index("subject")["max_isometric_force_n"]
    assert s["A"] == pytest.approx(300.0, rel=1e-3) and s["B"] == pytest.approx(520.0, rel=1e-3)


def test_rms_percent_and_paired_t_hand_values():
    assert F.rms_percent([1.0, 0.0], [1.0, 1.0]) == pytest.approx(100 * np.sqrt(0.5))
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.5, 2.5, 3.0, 5.0])
    d = a - b
    t_hand = d.mean() / (d.std(ddof=1) / 2.0)
    res = F.compare_variants(a, b, units=np.arange(4))      # one value per subject
    assert res["t"] == pytest.approx(t_hand) and res["n"] == 4
    with pytest.raises(ValueError, match="unit"):
        F.compare_variants(a, b)                 # arrays of points without their subjects


def test_interaction_tables_have_every_step():
    p = P.default_quadriceps()
    iso = _iso(p, np.arange(15, 91, 15.0))
    vel = np.array([0, 30, 120, 240.0])
    kin = pd.DataFrame({"subject": "S1", "velocity_dps": vel, "torque_nm": Q.isokinetic_torque(p, vel)})
    out = parameter_interaction(iso, kin, p, n_starts=2)
    assert list(out["steps"]["step"]) == ["delp", "delp_hill", "sarcomere", "sarcomere_arm",
                                          "sarcomere_arm_pm", "sarcomere_arm_hill"]
    # data made by the Delp model are fitted by it; the sarcomere curve fits worse before the arm refit
    st = out["steps"].set_index("step")
    assert st.loc["delp", "rms_isometric_percent"] < 1e-3
    assert st.loc["sarcomere", "rms_isometric_percent"] > st.loc["sarcomere_arm", "rms_isometric_percent"]
    assert out["correlation_iso"].shape == (5, 5)
