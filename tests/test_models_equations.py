"""Each equation of the bundled muscle model against hand-computed values and limits."""

import math
from dataclasses import replace

import numpy as np
import pytest

from pipeline.muscle import curves, params as P, quadriceps as Q


def test_delp_curve_passes_through_its_points_and_is_zero_outside():
    x, y = curves.DELP_POINTS[:, 0], curves.DELP_POINTS[:, 1]
    assert np.allclose(curves.delp_force_length(x), y, atol=1e-12)
    assert np.all(curves.delp_force_length([0.2, 0.4, 1.63, 2.0]) == 0.0)
    g = np.linspace(0.3, 1.7, 20001)
    assert curves.delp_force_length(g).min() >= 0.0          # clipped dip of the natural spline
    # natural spline (seed 002 §4.2.1): second derivative zero at both end knots
    assert abs(curves._DELP(0.401, 2)) < 1e-9 and abs(curves._DELP(1.621, 2)) < 1e-9


def test_sarcomere_curve_filament_geometry():
    sp = P.SarcomereParams()
    opt = 2 * 1.27 + 0.10                                   # 2.64 µm, 000 App. A footnote
    assert curves.sarcomere_force_length(1.0) == 1.0
    assert curves.sarcomere_force_length((opt + 0.17) / opt) == pytest.approx(1.0)
    assert curves.sarcomere_force_length((1.60 + 2 * 1.27 + 0.10) / opt) == pytest.approx(0.0)
    assert curves.sarcomere_force_length(1.70 / opt) == pytest.approx(sp.force_at_thick_contact)
    # narrower: less force than Delp at short lengths
    assert curves.sarcomere_force_length(0.6) < curves.delp_force_length(0.6)


def test_moment_arm_eq2_hand_values():
    # 000 Eq. 2 with θ = −flexion (rad): 0° → 0.0347; 90° → 0.0347 + 0.01469·π/2 − 0.0084857·(π/2)²
    assert Q.knee_moment_arm_m(0.0) == pytest.approx(0.0347)
    hand = 0.0347 + 0.01469 * (math.pi / 2) - 0.0084857 * (math.pi / 2) ** 2
    assert Q.knee_moment_arm_m(90.0) == pytest.approx(hand, rel=1e-12)
    ang = np.linspace(0, 120, 1201)
    arm = Q.knee_moment_arm_m(ang)
    assert np.all(arm > 0)
    peak = ang[arm.argmax()]
    assert peak == pytest.approx(math.degrees(0.01469 / (2 * 0.0084857)), abs=0.1)   # 49.6°
    # the integral is the antiderivative: d/dφ ∫ = arm
    h = 1e-4
    num = (Q.knee_moment_arm_integral_m(45 + h) - Q.knee_moment_arm_integral_m(45 - h)) / math.radians(2 * h)
    assert num == pytest.approx(Q.knee_moment_arm_m(45.0), rel=1e-8)


def test_pennation_constant_thickness():
    a0, lfo = 0.157, 0.085161
    assert curves.pennation_angle(lfo, lfo, a0) == pytest.approx(a0)
    lf = 0.07
    alpha = curves.pennation_angle(lf, lfo, a0)
    assert lf * math.sin(alpha) == pytest.approx(lfo * math.sin(a0))   # thickness unchanged
    assert alpha > a0


def test_tendon_strain_33_percent_at_f0_and_never_pushes():
    lts, f0 = 0.156, 333.0
    assert curves.tendon_force(lts * 1.033, lts, f0) == pytest.approx(f0)
    assert curves.tendon_force(lts * 0.9, lts, f0) == 0.0


def test_hill_concentric_limits():
    f0, lfo, h = 100.0, 0.08, P.HillParams()
    # isometric: zero velocity at F = F_iso
    assert curves.fibre_velocity(f0, f0, 1.0, f0, lfo, h) == pytest.approx(0.0)
    # zero force at v_max = b·F0/(a) = 2.25·lfo/0.35
    vmax = 2.25 * lfo / 0.35
    assert curves.hill_force(-vmax, f0, 1.0, f0, lfo, h) == pytest.approx(0.0, abs=1e-12)
    assert curves.fibre_velocity(0.0, f0, 1.0, f0, lfo, h) == pytest.approx(-vmax)
    # hand value: F = 0.5 F0 → v = b(0.5F0 − F0)/(0.35F0 + 0.5F0)
    assert curves.fibre_velocity(50.0, f0, 1.0, f0, lfo, h) == pytest.approx(2.25 * lfo * -50 / 85)


def test_eccentric_branch_tends_to_125_percent():
    f0, lfo = 100.0, 0.08
    h = P.HillParams(eccentric_linear_above=None)
    assert curves.hill_force(1e6, f0, 1.0, f0, lfo, h) == pytest.approx(125.0, rel=1e-5)
    v = curves.fibre_velocity(np.array([110.0, 120.0, 124.9, 124.999]), f0, 1.0, f0, lfo, h)
    assert np.all(np.diff(v) > 0) and v[-1] > 100 * v[0]     # grows without bound at 1.25
    # slope continuous at the isometric point (reading of Eq. 4.2.2.2, see docstring)
    eps = 1e-6
    left = (curves.fibre_velocity(f0, f0, 0.6, f0, lfo, h) - curves.fibre_velocity(f0 - eps, f0, 0.6, f0, lfo, h)) / eps
    right = (curves.fibre_velocity(f0 + eps, f0, 0.6, f0, lfo, h) - curves.fibre_velocity(f0, f0, 0.6, f0, lfo, h)) / eps
    assert left == pytest.approx(right, rel=1e-4)
    # inverse consistency
    vv = np.array([-0.3, -0.1, 0.05, 0.4])
    ff = curves.hill_force(vv, f0, 1.0, f0, lfo, h)
    assert np.allclose(curves.fibre_velocity(ff, f0, 1.0, f0, lfo, h), vv, rtol=1e-10)


def test_linear_continuation_matches_below_threshold():
    f0, lfo = 100.0, 0.08
    bare, cont = P.HillParams(eccentric_linear_above=None), P.HillParams()
    f = np.array([90.0, 105.0, 119.0])
    assert np.allclose(curves.fibre_velocity(f, f0, 1.0, f0, lfo, bare), curves.fibre_velocity(f, f0, 1.0, f0, lfo, cont))
    assert np.isfinite(curves.fibre_velocity(200.0, f0, 1.0, f0, lfo, cont))


def test_isometric_at_optimum_gives_f0():
    # a unit whose muscle–tendon length puts the fibre at optimum under F0: tendon force = F0·cos α0
    m = P.MTUParams("u", 300.0, 0.08, 0.15, 0.2, 0.0)
    l_mt = 0.2 * (1 + 0.033 * math.cos(0.15)) + 0.08 * math.cos(0.15)
    b = Q.MTUBatch.from_params([m], P.HillParams())
    eq = Q.isometric_equilibrium(b, np.array([l_mt]), 1.0)
    fl1 = float(curves.delp_force_length(1.0))
    assert eq["fibre_length"][0] == pytest.approx(0.08, rel=2e-3)     # Delp fl(1) = 1.0002
    assert eq["fibre_force"][0] == pytest.approx(300.0 * float(curves.delp_force_length(eq["fibre_length"][0] / 0.08)), rel=1e-9)
    assert eq["tendon_force"][0] == pytest.approx(300.0 * math.cos(0.15) * fl1, rel=2e-3)
    assert abs(eq["velocity"][0]) < 1e-9
    # zero activation → slack tendon, zero force
    eq0 = Q.isometric_equilibrium(b, np.array([l_mt]), 0.0)
    assert eq0["tendon_force"][0] == pytest.approx(0.0, abs=1e-6)


def test_kernel_equals_force_chain():
    p = P.default_quadriceps()
    b = Q.MTUBatch.from_params(p.mtus * 3, p.hill)
    rng = np.random.default_rng(0)
    lf = np.tile(b.l_fo[:2], 3) * rng.uniform(0.7, 1.4, 6)
    lmt = np.tile(Q.mtu_lengths_m(p, [50.0])[:, 0], 3) + rng.uniform(-0.01, 0.01, 6)
    act = rng.uniform(0.05, 1.0, 6)
    ref = Q.mtu_state(b, lf, lmt, act)["velocity"]
    assert np.allclose(Q.velocity_kernel(b)(lf, lmt, act), ref, rtol=1e-9, atol=1e-12)


def test_default_curve_peaks_where_subjects_did_and_is_in_range():
    p = P.default_quadriceps()
    ang = np.arange(15, 91, 1.0)
    torque = Q.isometric_torque_nm(p, ang)
    assert 45 <= ang[torque.argmax()] <= 60                  # 000 §4
    assert 10.5 <= torque.max() <= 22.8                      # 000 §4 range of maxima


def test_params_round_trip_and_partial_json(tmp_path):
    p = P.default_quadriceps().with_slack_lengths(0.15, 0.36)
    assert P.from_dict(P.QuadricepsParams, P.to_dict(p)) == p
    path = tmp_path / "p.json"
    path.write_text('{"hill": {"a_rel": 0.5}, "vastus": {"tendon_slack_length_m": 0.16}}')
    q = P.load_params(P.QuadricepsParams, path)
    assert q.hill.a_rel == 0.5 and q.hill.b_rel_per_s == 2.25
    assert q.vastus.tendon_slack_length_m == 0.16 and q.vastus.optimal_fibre_length_m == 0.085161
    with pytest.raises(KeyError, match="hil"):
        P.from_dict(P.QuadricepsParams, {"hil": {}})
    c = P.default_cycling()
    assert P.from_dict(P.CyclingParams, P.to_dict(c)) == c
