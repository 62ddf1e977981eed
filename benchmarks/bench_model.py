"""Benchmarks of the bundled muscle model (issue 5, "Done when"): timings and accuracy.

Run: ``.venv/bin/python benchmarks/bench_model.py [--repeat N]``

Cases: isometric curve at 6 angles; one 1-s isokinetic contraction of both quadriceps units; a
batch of 100 such contractions (different velocities and parameters) in one call; one cycling
trial of 6 revolutions with 3 muscle groups (production: LSODA on a generated plain-Python
right-hand side; the numpy right-hand side beside it); a slack-length fit. Each prints its best wall time
of ``--repeat`` runs and its difference from a tight-tolerance reference (solve_ivp Radau,
rtol=1e-10; the isometric equilibrium against a bracketing scalar root solve). Where ``opensim``
imports, the OpenSim Millard2012EquilibriumMuscle runs on the same length and activation inputs
(the vastus unit's muscle–tendon length of the 1-s contraction, activation 1) and its timing and
force are printed beside ours.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import pandas as pd
from scipy import optimize

from pipeline.muscle import cycling as C, fitting as F, params as P, quadriceps as Q


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def line(name, seconds, target_s, extra=""):
    flag = "ok " if seconds < target_s else "MISS"
    print(f"{flag} {name:<46} {seconds * 1e3:9.2f} ms  (target < {target_s * 1e3:.0f} ms)  {extra}")


def bench_isometric(p, repeat):
    ang = np.array([15, 30, 45, 60, 75, 90.0])
    t, torque = best_of(lambda: Q.isometric_torque_nm(p, ang), repeat * 20)
    # reference: each unit's equilibrium by brentq on the scalar residual in fibre length
    l_mt = Q.mtu_lengths_m(p, ang)
    ref = np.zeros(ang.size)
    for j, m in enumerate(p.mtus):
        b = Q.MTUBatch.from_params([m], p.hill)
        for i in range(ang.size):
            g = lambda lf: (Q.mtu_state(b, np.array([lf]), np.array([l_mt[j, i]]), 1.0)["fibre_force"]
                            - Q.mtu_state(b, np.array([lf]), np.array([l_mt[j, i]]), 1.0)["f_iso"])[0]
            x_hi = np.sqrt((l_mt[j, i] - m.tendon_slack_length_m) ** 2 + (m.optimal_fibre_length_m * np.sin(m.pennation_rad)) ** 2)
            lf = optimize.brentq(g, 0.5 * x_hi, x_hi, xtol=1e-15, rtol=1e-15)
            f = Q.mtu_state(b, np.array([lf]), np.array([l_mt[j, i]]), 1.0)["tendon_force"][0]
            ref[i] += f * Q.knee_moment_arm_m(ang[i], p.moment_arm)
    line("isometric curve, 6 angles", t, 1e-3, f"max |Δ| vs brentq {np.abs(torque - ref).max():.2e} N·m")


def bench_single(p, repeat):
    t, fast = best_of(lambda: Q.isokinetic_batch(p, [60.0], duration_s=1.0, n_out=101), repeat)
    t_ref, ref = best_of(lambda: Q.isokinetic_batch(p, [60.0], duration_s=1.0, n_out=101, method="reference"), 1)
    err = np.abs(fast["torque_nm"] - ref["torque_nm"]).max()
    line("1-s isokinetic contraction, 2 units (LSODA, scalar)", t, 10e-3,
         f"max |Δ torque| {err:.2e} N·m of {ref['torque_nm'].abs().max():.1f} (reference {t_ref * 1e3:.0f} ms)")
    return fast


def batch_inputs(p, n=100, seed=0):
    rng = np.random.default_rng(seed)
    vel = rng.uniform(10, 240, n)
    ps = [replace(p.with_strength(rng.uniform(250, 550)).with_slack_lengths(
        0.156 * rng.uniform(0.97, 1.03), 0.351 * rng.uniform(0.97, 1.03)),
        hill=replace(p.hill, a_rel=rng.uniform(0.3, 0.45), b_rel_per_s=rng.uniform(2.0, 2.6))) for _ in range(n)]
    return ps, vel


def bench_batch(p, repeat):
    ps, vel = batch_inputs(p)
    t, fast = best_of(lambda: Q.isokinetic_batch(ps, vel, duration_s=1.0), repeat)
    t_rk, rk = best_of(lambda: Q.isokinetic_batch(ps, vel, duration_s=1.0, method="rk4"), repeat)
    t_ref, ref = best_of(lambda: Q.isokinetic_batch(ps, vel, duration_s=1.0, method="reference"), 1)
    scale = ref["torque_nm"].abs().max()
    e = np.abs(fast["torque_nm"] - ref["torque_nm"]).max()
    e_rk = np.abs(rk["torque_nm"] - ref["torque_nm"]).max()
    line("batch of 100 × 1-s contractions (LSODA)", t, 0.2, f"max |Δ| {e:.2e} N·m ({e / scale:.1e} of max); reference {t_ref:.1f} s")
    line("batch of 100 × 1-s contractions (RK4, 2 ms)", t_rk, 0.2, f"max |Δ| {e_rk:.2e} N·m ({e_rk / scale:.1e} of max)")
    per_muscle_s = t / (2 * len(vel) * 1.0)
    print(f"     throughput: {per_muscle_s * 1e3:.3f} ms wall per muscle-second "
          f"(OpenSim Millard2012 reference figure in the issue: ~9 ms) → {9e-3 / per_muscle_s:.0f}×")
    # the fitting path: torque at 60° only
    t60, v60 = best_of(lambda: Q.isokinetic_torque(ps, vel), repeat)
    r60 = Q.isokinetic_torque(ps, vel, method="reference")
    print(f"     torque at 60° for the 100 (fitting path): {t60 * 1e3:.1f} ms, max rel Δ {np.abs(v60 / r60 - 1).max():.1e}")


def bench_cycling(repeat):
    g = C.CyclingGeometry(0.43, 0.50, 0.145, -0.62, 0.20)
    stim = {"quadriceps": (300, 20), "hamstrings": (100, 200), "gluteals": (20, 120)}
    prm = P.default_cycling()
    t, fast = best_of(lambda: C.simulate_cycling(g, stim, prm), repeat)
    t_ref, ref = best_of(lambda: C.simulate_cycling(g, stim, prm, method="reference"), 1)
    e = np.abs(fast["crank_torque_nm"] - ref["crank_torque_nm"]).max()
    line("cycling trial, 6 revolutions, 3 groups (scalar)", t, 0.1,
         f"max |Δ crank torque| {e:.2e} N·m of {ref['crank_torque_nm'].abs().max():.2f}; reference {t_ref:.1f} s")
    t_np, slow = best_of(lambda: C.simulate_cycling(g, stim, prm, kernel="numpy"), 1)
    e_np = np.abs(slow["crank_torque_nm"] - ref["crank_torque_nm"]).max()
    print(f"     same trial, numpy right-hand side (the previous production path): {t_np * 1e3:.0f} ms, "
          f"max |Δ crank torque| {e_np:.2e} N·m")


def bench_fit(p, repeat):
    truth = p.with_slack_lengths(0.150, 0.360)
    ang = np.array([15, 30, 45, 60, 75, 90.0])
    data = pd.DataFrame({"subject": "S1", "knee_angle_deg": ang, "torque_nm": Q.isometric_torque_nm(truth, ang)})
    t, fit = best_of(lambda: F.fit_slack_lengths(data, p), repeat)
    err = max(abs(fit.values["vastus_slack_m"] - 0.150), abs(fit.values["rectus_slack_m"] - 0.360))
    line("slack-length fit (6 angles, grid + local)", t, 2.0, f"max |Δ slack| vs truth {err:.1e} m")


def bench_opensim(single: pd.DataFrame, p, repeat):
    try:
        import opensim as osim
    except Exception as exc:  # noqa: BLE001 - any import failure means "not available"
        print(f"--   OpenSim not available ({type(exc).__name__}): Millard2012 comparison skipped")
        return
    m = p.vastus
    t = single["time_s"].to_numpy()
    # vastus muscle–tendon length from the same knee-angle law as the 1-s contraction
    knee = single["knee_angle_deg"].to_numpy()
    l_mt = Q.mtu_lengths_m(p, knee)[0]
    osim.Logger.setLevelString("error")
    osim.Logger.removeFileSink()          # do not leave opensim.log in the working folder

    def build():
        model = osim.Model()
        ground = model.getGround()
        body = osim.Body("slider", 1.0, osim.Vec3(0), osim.Inertia(1e-3))
        model.addBody(body)
        joint = osim.SliderJoint("slide", ground, osim.Vec3(0), osim.Vec3(0), body, osim.Vec3(0), osim.Vec3(0))
        model.addJoint(joint)
        mus = osim.Millard2012EquilibriumMuscle("vastus", m.max_isometric_force_n, m.optimal_fibre_length_m,
                                                m.tendon_slack_length_m, m.pennation_rad)
        mus.addNewPathPoint("o", ground, osim.Vec3(0, 0, 0))
        mus.addNewPathPoint("i", body, osim.Vec3(1, 0, 0))     # slider along x: length = 1·? + q
        mus.set_ignore_activation_dynamics(True)          # activation = control = 1, like ours
        model.addForce(mus)
        ctrl = osim.PrescribedController()
        ctrl.addActuator(mus)
        ctrl.prescribeControlForActuator("vastus", osim.Constant(1.0))
        model.addController(ctrl)
        coord = joint.updCoordinate()
        spline = osim.SimmSpline()
        for tk, lk in zip(t[::5], l_mt[::5]):
            spline.addPoint(float(tk), float(lk - 1.0))
        coord.setPrescribedFunction(spline)
        coord.setDefaultIsPrescribed(True)
        coord.setDefaultValue(float(l_mt[0] - 1.0))
        state = model.initSystem()
        mus.setActivation(state, 1.0)
        model.equilibrateMuscles(state)
        return model, mus, state

    model, mus, state = build()
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(1e-6)
    manager.initialize(state)
    t0 = time.perf_counter()
    manager.integrate(float(t[-1]))
    wall = time.perf_counter() - t0
    # forces at the sample times (separate run, stepping; not timed)
    model, mus, state = build()
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(1e-6)
    manager.initialize(state)
    forces = [mus.getTendonForce(state)]
    for tk in t[10::10]:
        st = manager.integrate(float(tk))
        model.realizeDynamics(st)
        forces.append(mus.getTendonForce(st))
    ours = single["vastus_force_n"].to_numpy()[::10]
    n = min(len(forces), ours.size)
    diff = np.abs(np.array(forces[:n]) - ours[:n])
    print(f"--   OpenSim 4.6 Millard2012 vastus, same l_mt(t) and activation 1 ({t[-1]:.1f} s): "
          f"{wall * 1e3:.1f} ms wall per muscle-second (ours in the batch: see throughput). Force "
          f"difference ours vs Millard (different curves: Millard's own force–length, force–velocity "
          f"and non-linear tendon): median {np.median(diff):.1f} N, max {diff.max():.1f} N of "
          f"{np.abs(ours).max():.0f} N")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    p = P.default_quadriceps()
    print("nmes muscle-model benchmarks (best of --repeat; Δ = difference from tight reference)")
    bench_isometric(p, args.repeat)
    single = bench_single(p, args.repeat)
    bench_batch(p, args.repeat)
    bench_cycling(args.repeat)
    bench_fit(p, args.repeat)
    bench_opensim(single, p, args.repeat)


if __name__ == "__main__":
    main()
