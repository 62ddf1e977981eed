"""Dynamic contractions and the cycling model against references and independent checks."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.muscle import cycling as C, params as P, quadriceps as Q


def test_isokinetic_production_matches_tight_reference():
    p = P.default_quadriceps()
    vel = np.array([10.0, 60.0, 240.0])
    fast = Q.isokinetic_torque(p, vel, method="lsoda")
    ref = Q.isokinetic_torque(p, vel, method="reference")
    assert np.allclose(fast, ref, rtol=2e-5)
    rk4 = Q.isokinetic_torque(p, vel, method="rk4")
    assert np.allclose(rk4, ref, rtol=1e-3)
    # torque declines with velocity and a very slow contraction tends to the isometric value
    iso = Q.isometric_torque_nm(p, 60.0)
    assert np.all(np.diff(ref) < 0) and ref[0] < iso
    slow = Q.isokinetic_torque(p, [0.5])[0]
    assert slow == pytest.approx(iso, rel=5e-3)


def test_batch_mixing_parameters_equals_separate_runs():
    p = P.default_quadriceps()
    q = replace(p.with_strength(550.0), hill=replace(p.hill, a_rel=0.5))
    both = Q.isokinetic_torque([p, q], [90.0, 90.0])
    assert both[0] == pytest.approx(Q.isokinetic_torque(p, [90.0])[0], rel=1e-5)
    assert both[1] == pytest.approx(Q.isokinetic_torque(q, [90.0])[0], rel=1e-5)


def test_initial_transient_from_optimum_dies_out():
    # 003 §4.2.2: starting at optimum length the model moves quickly to the equilibrium (held
    # isometric here): within 2 % by 0.1 s, and to the directly solved equilibrium in the end
    p = P.default_quadriceps()
    opt = Q.isokinetic_contraction(p, 1e-9, start_deg=60, duration_s=2.0, sample_hz=100, initial="optimal")
    iso = Q.isometric_torque_nm(p, 60.0)
    assert opt["torque_nm"].iloc[10] == pytest.approx(iso, rel=2e-2)
    assert opt["torque_nm"].iloc[-1] == pytest.approx(iso, rel=1e-6)


def test_closed_form_leg_satisfies_segment_lengths():
    g = C.CyclingGeometry(0.43, 0.50, 0.145, -0.62, 0.20)
    k = C.leg_kinematics(g, np.arange(0, 360, 1.0))
    assert np.allclose(np.hypot(k["knee_x"] - g.hip_x_m, k["knee_y"] - g.hip_y_m), 0.43, atol=1e-9)
    assert np.allclose(np.hypot(k["knee_x"] - k["pedal_x"], k["knee_y"] - k["pedal_y"]), 0.50, atol=1e-9)
    assert np.allclose(np.hypot(k["pedal_x"], k["pedal_y"]), 0.145, atol=1e-12)
    assert np.all(k["knee_flexion_deg"] > 0)                 # branch without hyperextension
    # derivatives of the closed form match finite differences
    h = 1e-4
    kp, km = C.leg_kinematics(g, [100 + h]), C.leg_kinematics(g, [100 - h])
    assert (kp["knee_flexion_deg"] - km["knee_flexion_deg"])[0] / (2 * h) == pytest.approx(
        C.leg_kinematics(g, [100.0])["dknee_dphi"][0], rel=1e-6)


def test_closed_form_matches_thesis_ode_4217_4218():
    g = C.CyclingGeometry(0.42, 0.50, 0.145, -0.62, 0.20)
    w = 2 * math.pi * 50 / 60
    phi0 = 0.3

    def ang(phi):
        k = C.leg_kinematics(g, [np.degrees(phi)])
        return k["theta_t"][0], k["theta_s"][0]

    h = 1e-6
    (tt0, ts0), (tt1, ts1), (ttm, tsm) = ang(phi0), ang(phi0 + h), ang(phi0 - h)
    y0 = [tt0, ts0, (tt1 - ttm) / (2 * h) * w, (ts1 - tsm) / (2 * h) * w]

    def rhs(t, y):
        dds, ddt = C.thesis_angular_accelerations(y[0], y[1], y[2], y[3], phi0 - math.pi / 2 + w * t, w,
                                                  g.thigh_length_m, g.shank_length_m, g.crank_length_m)
        return [y[2], y[3], ddt, dds]

    T = np.linspace(0, 1.2, 25)                             # one revolution
    sol = solve_ivp(rhs, (0, 1.2), y0, t_eval=T, rtol=1e-11, atol=1e-12)
    k = C.leg_kinematics(g, np.degrees(phi0 + w * T))
    d = lambda a, b: np.abs(np.angle(np.exp(1j * (a - b)))).max()
    assert d(sol.y[0], k["theta_t"]) < 1e-7 and d(sol.y[1], k["theta_s"]) < 1e-7


def test_massless_pedal_forces_equal_virtual_work_and_torque_sign():
    g = C.CyclingGeometry(0.43, 0.50, 0.145, -0.62, 0.20)
    phi = np.arange(0, 360, 10.0)
    k = C.leg_kinematics(g, phi)
    rng = np.random.default_rng(3)
    mk, mh = rng.normal(size=phi.size), rng.normal(size=phi.size)
    fx, fy = C.pedal_forces_massless(k["theta_t"], k["theta_s"], mh, mk, 0.43, 0.50)
    # virtual work: the foot force times pedal velocity equals the joint-moment power
    vx, vy = 0.145 * np.cos(np.radians(phi)), -0.145 * np.sin(np.radians(phi))     # dP/dφ
    power = mk * (-k["dknee_dphi"]) + mh * (-k["dhip_dphi"])                      # extension +
    assert np.allclose(fx * vx + fy * vy, power, atol=1e-10)
    # Eq. 4.2.3.9 in the measured convention is that same power (torque·dφ)
    tau = C.crank_torque_measured(fx, fy, phi, 0.145)
    assert np.allclose(tau, power, atol=1e-10)
    # a pure knee-extension moment propels the crank while the knee extends (pedal moving away)
    tau_q = C.crank_torque_measured(*C.pedal_forces_massless(k["theta_t"], k["theta_s"], 0 * mk, 1 + 0 * mk, 0.43, 0.5), phi, 0.145)
    assert np.all((tau_q > 0) == (k["dknee_dphi"] < 0))


def test_activation_eq4224_closed_form():
    a = P.ActivationParams(delay_on_s=0.05, tau_rise_s=0.1, delay_off_s=0.04, tau_fall_s=0.2, a_min=0.0)
    # 60 rpm: 1 s per revolution; stimulation 90°–180° is on from 0.25 s to 0.5 s
    ev = C.activation_events(90, 180, 60.0, 3.0, a)
    assert C.activation(0.29, ev) == pytest.approx(0.0)
    assert C.activation(0.30 + 0.1, ev) == pytest.approx(1 - math.exp(-1), rel=1e-12)
    a_off = 1 - math.exp(-(0.54 - 0.30) / 0.1)
    assert C.activation(0.54 + 0.2, ev) == pytest.approx(a_off * math.exp(-1), rel=1e-12)


def test_cycling_quadriceps_propels_in_its_window_and_profile_shape():
    g = C.CyclingGeometry(0.43, 0.50, 0.145, -0.62, 0.20)
    prm = replace(P.default_cycling(), n_revolutions=3)
    prof = C.crank_torque_profile(g, {"quadriceps": (300, 20)}, prm)
    assert list(prof["crank_angle_deg"]) == list(np.arange(0, 360, 2.0))
    assert prof["crank_torque_nm"].idxmax() * 2 in range(330, 360) or prof["crank_torque_nm"].idxmax() * 2 < 100
    assert prof["crank_torque_nm"].max() > 0.5
    assert prof.set_index("crank_angle_deg").loc[30, "crank_torque_nm"] > 0


def test_geometry_from_subjects_with_trial_override():
    import pandas as pd
    subj = pd.DataFrame([{"subject": "S01", "thigh_length_m": 0.43, "shank_length_m": 0.5,
                          "crank_length_m": 0.145, "hip_x_m": -0.62, "hip_y_m": 0.2}])
    g = C.geometry_from_subjects(subj, "S01", {"hip_x_m": -0.66, "hip_y_m": ""})
    assert g.hip_x_m == -0.66 and g.hip_y_m == 0.2
