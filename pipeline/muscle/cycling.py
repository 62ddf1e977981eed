"""Isokinetic FES-cycling model (seed 003 §4.2.1–4.2.3): crank torque from stimulated muscles.

Sub-models (no feedback from kinetics to kinematics, 003 §4.2):

* **Kinematics** (003 §4.2.1). Hip fixed at (``hip_x_m`` forward, ``hip_y_m`` up) relative to
  the crank axle; thigh and braced shank+foot rigid; crank at constant speed. The crank angle φ
  is measured from TDC in the direction of rotation, so the pedal is at ``l_c (sin φ, cos φ)``.
  The leg is solved **in closed form** (:func:`leg_kinematics`): the knee is the intersection of
  the thigh and shank circles on the side without knee hyperextension (003 Eq. 4.2.1.9–4.2.1.12,
  the garbled ``(x_k² − x_p²)²`` of Eq. 4.2.1.9 read as ``(x_k − x_p)²``). The thesis's angles
  are θ_t = direction of hip − knee, θ_s = direction of knee − pedal (Eq. 4.2.1.11–12) and the
  kinematic crank angle θ_c = φ − 90° (clockwise from forward horizontal): with this reading the
  printed Eq. 4.2.1.7–4.2.1.8 are satisfied by the closed form to integration accuracy (test).
* **Muscles** (003 §4.2.2). Quadriceps = vastus + biarticular rectus femoris (seed 000 units),
  hamstrings, gluteals: one Hill unit each (:class:`~pipeline.muscle.params.CyclingMuscleParams`
  for the literature moment arms). Muscle–tendon length = anatomical length + the integral of the
  moment arms over the joint angles (Eq. 4.2.1.13 integrated in closed form). Activation from
  the firing angles with onset/offset delays and first-order rise/fall (Eq. 4.2.2.4), exact
  between switching events. Fibre ODEs of all units are integrated together by LSODA on a
  generated plain-Python right-hand side (:func:`_integrate_scalar`, the production path: ~55 ms
  for 6 revolutions of 4 units) or on the numpy kernel
  (:func:`~pipeline.muscle.quadriceps.integrate_fibres`, ``kernel="numpy"``).
* **Kinetics** (003 §4.2.3). Massless segments (the thesis's nett-force procedure), so pedal
  forces come from the joint moments alone: Eq. 4.2.3.7–4.2.3.8 with m = I = 0
  (:func:`pedal_forces_massless`). Crank torque Eq. 4.2.3.9, converted to the measured
  convention (vertical force positive **down**, 003 §4.2.3 footnote 1 / §4.4.4 footnote 2):
  ``τ = (F_x cos φ + F_y,down sin φ)·l_c``, positive propulsive; a quadriceps contraction in its
  usual firing window (about 300°–20°… the downstroke) gives positive torque (test).

Output: :func:`crank_torque_profile`, net crank torque at every even crank angle 0–358°
(003 §4.4.4), averaged over the revolutions kept after the initial transient;
:func:`crank_torque_profiles` gives the same for many trials in one vectorised solve (the model
stage's path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
import pandas as pd

from .curves import _delp_parts, _sarcomere_points
from .params import ActivationParams, CyclingParams, MTUParams, SarcomereParams
from .quadriceps import _equilibrium_force
from .quadriceps import (SCALAR_MAX_UNITS, MTUBatch, compile_scalar_rhs, integrate_fibres,
                         isometric_equilibrium, knee_moment_arm_integral_m, knee_moment_arm_m,
                         mtu_state)

__all__ = [
    "CyclingGeometry", "geometry_from_subjects", "leg_kinematics", "thesis_angular_accelerations",
    "activation_events", "activation", "pedal_forces_massless", "crank_torque_measured",
    "simulate_cycling", "crank_torque_profile", "MUSCLE_GROUPS", "muscle_units", "unit_geometry",
]

MUSCLE_GROUPS = ("quadriceps", "hamstrings", "gluteals")


@dataclass(frozen=True)
class CyclingGeometry:
    """Segment lengths (m) and hip position relative to the crank axle (m), raw-formats §4:
    ``thigh_length_m``, ``shank_length_m`` (knee to pedal axle), ``crank_length_m``,
    ``hip_x_m`` (forward +), ``hip_y_m`` (up +)."""

    thigh_length_m: float
    shank_length_m: float
    crank_length_m: float
    hip_x_m: float
    hip_y_m: float


def geometry_from_subjects(subjects: pd.DataFrame, subject: str, trial: Mapping | None = None) -> CyclingGeometry:
    """The subject's geometry from ``subjects.csv``; ``hip_x_m``/``hip_y_m`` of the trial row
    (``trials.csv``, raw-formats §4) override the subject's when present and not empty."""
    row = subjects.loc[subjects["subject"] == subject]
    if row.empty:
        raise KeyError(f"subject {subject!r} not in subjects table")
    row = row.iloc[0]
    vals = {k: float(row[k]) for k in ("thigh_length_m", "shank_length_m", "crank_length_m", "hip_x_m", "hip_y_m")}
    for k in ("hip_x_m", "hip_y_m"):
        if trial is not None and k in trial and trial[k] not in ("", None) and not pd.isna(trial[k]):
            vals[k] = float(trial[k])
    return CyclingGeometry(**vals)


def leg_closed_form(thigh_m: float, shank_m: float, crank_m: float, hip_x_m: float,
                    hip_y_m: float, crank_deg, trunk_recline_deg: float = 20.0
                    ) -> dict[str, np.ndarray]:
    """The two-segment leg closed on the pedal at crank angles φ (deg from TDC; Eq. 4.2.1.7–12).

    Absolute thigh (hip→knee) and shank (knee→pedal) angles ``alpha_t, alpha_s`` (rad, counter-
    clockwise from the forward horizontal; the knee-up solution, which avoids hyperextension),
    knee and pedal positions, ``knee_flexion_deg`` (thigh direction − shank direction) and
    ``hip_flexion_deg`` (90° + thigh elevation − trunk recline), the Jacobian ``j11, j12, j21,
    j22`` (dP/dq, m), ``dq_t, dq_s`` (dq/dφ, rad/rad, exact) and ``valid`` (pedal within reach;
    elsewhere the angles are those of the nearest reachable configuration)."""
    phi = np.deg2rad(np.asarray(crank_deg, dtype=float))
    lt, ls, lc = thigh_m, shank_m, crank_m
    px, py = lc * np.sin(phi), lc * np.cos(phi)
    dx, dy = px - hip_x_m, py - hip_y_m
    d = np.hypot(dx, dy)
    cos_g = (lt**2 + d**2 - ls**2) / (2 * lt * d)
    valid = np.abs(cos_g) <= 1.0
    gamma = np.arccos(np.clip(cos_g, -1.0, 1.0))
    alpha_t = np.arctan2(dy, dx) + gamma          # thigh hip→knee, knee above the hip–pedal line
    kx, ky = hip_x_m + lt * np.cos(alpha_t), hip_y_m + lt * np.sin(alpha_t)
    alpha_s = np.arctan2(py - ky, px - kx)        # shank knee→pedal
    # dP/dφ = l_c (cos φ, −sin φ) = J dq/dφ, J = [[−lt sin a_t, −ls sin a_s], [lt cos a_t, ls cos a_s]]
    j11, j12 = -lt * np.sin(alpha_t), -ls * np.sin(alpha_s)
    j21, j22 = lt * np.cos(alpha_t), ls * np.cos(alpha_s)
    det = j11 * j22 - j12 * j21
    vx, vy = lc * np.cos(phi), -lc * np.sin(phi)
    with np.errstate(divide="ignore", invalid="ignore"):   # singular only with the knee straight
        dq_t = (j22 * vx - j12 * vy) / det
        dq_s = (-j21 * vx + j11 * vy) / det
    knee = np.mod(alpha_t - alpha_s + np.pi, 2 * np.pi) - np.pi
    return {"phi": phi, "alpha_t": alpha_t, "alpha_s": alpha_s, "knee_x": kx, "knee_y": ky,
            "pedal_x": px, "pedal_y": py, "j11": j11, "j12": j12, "j21": j21, "j22": j22,
            "dq_t": dq_t, "dq_s": dq_s, "valid": valid, "knee_flexion_deg": np.rad2deg(knee),
            "hip_flexion_deg": 90.0 + np.rad2deg(alpha_t) - trunk_recline_deg}


def leg_kinematics(geom: CyclingGeometry, crank_deg, trunk_recline_deg: float = 20.0) -> dict[str, np.ndarray]:
    """Closed-form leg configuration at crank angles φ (deg from TDC).

    Returns arrays: ``theta_t, theta_s`` (rad; the thesis's segment angles, Eq. 4.2.1.11–12),
    ``theta_c`` (rad, = φ − 90°), ``knee_flexion_deg``, ``hip_flexion_deg`` (90° + thigh
    elevation − trunk recline), ``dknee_dphi``, ``dhip_dphi`` (deg of flexion per deg of crank,
    exact from the leg Jacobian), ``knee_x, knee_y``, ``pedal_x, pedal_y`` and ``valid``
    (pedal within reach). Raises ``ValueError`` if the pedal is out of reach anywhere.
    """
    leg = leg_closed_form(geom.thigh_length_m, geom.shank_length_m, geom.crank_length_m,
                          geom.hip_x_m, geom.hip_y_m, crank_deg, trunk_recline_deg)
    if not np.all(leg["valid"]):
        raise ValueError("pedal out of reach of the leg for some crank angles: check the geometry")
    alpha_t, alpha_s, phi = leg["alpha_t"], leg["alpha_s"], leg["phi"]
    return {
        "theta_t": np.mod(alpha_t + np.pi, 2 * np.pi), "theta_s": np.mod(alpha_s + np.pi, 2 * np.pi),
        "theta_c": phi - np.pi / 2, "alpha_t": alpha_t, "alpha_s": alpha_s,
        "knee_flexion_deg": leg["knee_flexion_deg"], "hip_flexion_deg": leg["hip_flexion_deg"],
        "dknee_dphi": leg["dq_t"] - leg["dq_s"], "dhip_dphi": leg["dq_t"],
        "knee_x": leg["knee_x"], "knee_y": leg["knee_y"], "pedal_x": leg["pedal_x"],
        "pedal_y": leg["pedal_y"], "valid": leg["valid"],
    }


def thesis_angular_accelerations(theta_t, theta_s, dtheta_t, dtheta_s, theta_c, dtheta_c,
                                 thigh_m, shank_m, crank_m):
    """003 Eq. 4.2.1.7 (θ̈_s) and Eq. 4.2.1.8 (θ̈_t) as printed, crank acceleration zero.

    Used to check the closed form (:func:`leg_kinematics`) against the thesis's differential
    formulation: integrating these from the closed-form initial state reproduces it.
    """
    csc = 1.0 / np.sin(theta_s - theta_t)
    cot = np.cos(theta_s - theta_t) * csc
    dd_s = dtheta_c * crank_m * csc * (cot * np.sin(theta_c + theta_t) * (dtheta_s - dtheta_t)
                                       - np.cos(theta_c + theta_t) * (dtheta_c + dtheta_t)) / shank_m
    dd_t = dtheta_c * crank_m * csc * (np.cos(theta_c + theta_s) * (dtheta_c + dtheta_s)
                                       - cot * np.sin(theta_c + theta_s) * (dtheta_s - dtheta_t)) / thigh_m
    return dd_s, dd_t


# ---------------------------------------------------------------------------------------------
# Activation (003 Eq. 4.2.2.4)
# ---------------------------------------------------------------------------------------------

def activation_events(onset_deg: float, offset_deg: float, rpm: float, duration_s: float,
                      p: ActivationParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Switching events of Eq. 4.2.2.4 for stimulation on while the crank is in [onset, offset)
    (wrapping through TDC), starting at crank angle 0 at t = 0 with activation ``a_min``.

    Returns ``(t_event, target, tau, a_at_event)``: after ``t_event[k]`` activation relaxes to
    ``target[k]`` (1 or a_min) with time constant ``tau[k]``; ``a_at_event[k]`` is its value
    there. Rise begins ``delay_on`` after each stimulation onset, fall ``delay_off`` after each
    cessation (never before that burst's rise).
    """
    period = 60.0 / rpm
    width = ((offset_deg - onset_deg) % 360.0) / 360.0 * period
    t_on0 = (onset_deg % 360.0) / 360.0 * period
    n = int(math.ceil(duration_s / period)) + 2
    on = t_on0 + period * np.arange(-1, n)
    off = on + width
    rise = on + p.delay_on_s
    fall = np.maximum(off + p.delay_off_s, rise)
    keep = fall > 0.0                                    # bursts still acting after t = 0
    rise, fall = rise[keep], fall[keep]
    ev = np.empty(2 * rise.size)
    ev[0::2], ev[1::2] = rise, fall
    target = np.tile([1.0, p.a_min], rise.size)
    tau = np.tile([p.tau_rise_s, p.tau_fall_s], rise.size)
    # start: t = 0 at rest (a_min); prepend that state
    ev = np.concatenate([[0.0], np.maximum(ev, 0.0)])
    target = np.concatenate([[p.a_min], target])
    tau = np.concatenate([[p.tau_fall_s], tau])
    a_ev = np.empty(ev.size)
    a = p.a_min
    for k in range(ev.size):   # a loop over switching events (2 per revolution), not time steps
        if k:
            a = target[k - 1] + (a - target[k - 1]) * math.exp(-(ev[k] - ev[k - 1]) / tau[k - 1])
        a_ev[k] = a
    return ev, target, tau, a_ev


def activation(t, events) -> np.ndarray:
    """Activation at times ``t`` from :func:`activation_events` (exact piecewise exponential)."""
    ev, target, tau, a_ev = events
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(ev, t, side="right") - 1, 0, ev.size - 1)
    return target[k] + (a_ev[k] - target[k]) * np.exp(-(t - ev[k]) / tau[k])


# ---------------------------------------------------------------------------------------------
# Kinetics (003 §4.2.3)
# ---------------------------------------------------------------------------------------------

def pedal_forces_massless(theta_t, theta_s, hip_moment, knee_moment, thigh_m, shank_m):
    """003 Eq. 4.2.3.8 and 4.2.3.7 with segment masses and inertias zero: ``(f_px, f_py)``.

    In the thesis's variables (Fig. 4.2.3.1 positive directions, f_py up-positive):
    ``f_py = (l_t M_k sin θ_t + l_s sin θ_s (M_h + M_k)) / (l_s l_t sin(θ_s − θ_t))`` and
    ``f_px = M_k / (l_s sin θ_s) + cot θ_s · f_py``. With the project's joint moments (extension
    positive) the thesis's moments are M_h = hip extension moment and M_k = knee extension
    moment, and (f_px, f_py) is then the force the foot applies to the pedal, x forward, y up
    (checked against the virtual-work solution ``Jᵀ F = Q`` in the tests; the other sign
    combinations do not match).
    """
    fpy = (thigh_m * knee_moment * np.sin(theta_t) + shank_m * np.sin(theta_s) * (hip_moment + knee_moment)) / (
        shank_m * thigh_m * np.sin(theta_s - theta_t))
    fpx = knee_moment / (shank_m * np.sin(theta_s)) + np.cos(theta_s) / np.sin(theta_s) * fpy
    return fpx, fpy


def crank_torque_measured(fx, fy_up, crank_deg, crank_m):
    """Eq. 4.2.3.9 ``(f_px cos q_c − f_py sin q_c)·l_c`` with q_c the crank angle from TDC, i.e. in
    the measured convention (``F_y,down = −f_py``): ``(F_x cos φ + F_y,down sin φ)·l_c``."""
    phi = np.deg2rad(np.asarray(crank_deg, dtype=float))
    return (fx * np.cos(phi) - fy_up * np.sin(phi)) * crank_m


# ---------------------------------------------------------------------------------------------
# Whole trial
# ---------------------------------------------------------------------------------------------

def _units(params: CyclingParams, muscles: list[str]) -> list[tuple[str, MTUParams]]:
    m = params.muscles
    units = []
    for g in muscles:
        if g == "quadriceps":
            units += [("quadriceps", m.quadriceps.vastus), ("quadriceps", m.quadriceps.rectus)]
        elif g == "hamstrings":
            units.append(("hamstrings", m.hamstrings))
        elif g == "gluteals":
            units.append(("gluteals", m.gluteals))
        else:
            raise ValueError(f"unknown muscle group {g!r} (use {', '.join(MUSCLE_GROUPS)})")
    return units


def _unit_geometry(params: CyclingParams, u: MTUParams, knee_deg, hip_deg):
    """Muscle–tendon length (m) and knee / hip moment arms (m, with sign: + extension moment)."""
    q = params.muscles.quadriceps
    if u.knee_moment_arm_m is None and u.knee_sign != 0:      # quadriceps: 000 Eq. 2 quadratic
        knee_len = knee_moment_arm_integral_m(knee_deg, q.moment_arm)
        knee_arm = knee_moment_arm_m(knee_deg, q.moment_arm)
    else:
        r = u.knee_moment_arm_m or 0.0
        knee_len = r * np.deg2rad(knee_deg)
        knee_arm = np.full(np.shape(knee_deg), r)
    l_mt = u.length_anatomical_m + u.knee_sign * knee_len + u.hip_sign * u.hip_moment_arm_m * np.deg2rad(hip_deg)
    return l_mt, u.knee_sign * knee_arm, u.hip_sign * u.hip_moment_arm_m * np.ones(np.shape(hip_deg))


def muscle_units(params: CyclingParams, muscles) -> list[tuple[str, MTUParams]]:
    """The (group, unit) pairs the model simulates for muscle groups ``muscles`` (public form of
    the helper :func:`simulate_cycling` uses; quadriceps = vastus + rectus femoris)."""
    return _units(params, list(muscles))


def unit_geometry(params: CyclingParams, unit: MTUParams, knee_deg, hip_deg):
    """Muscle–tendon length (m) and signed knee / hip moment arms (m, + = extension moment) of
    one unit at knee and hip flexion angles (deg): the geometry :func:`simulate_cycling` uses."""
    return _unit_geometry(params, unit, knee_deg, hip_deg)


#: Hermite table points per revolution for the scalar path's muscle–tendon lengths.
HERMITE_POINTS = 1024


def _integrate_scalar(batch: MTUBatch, fourier, omega_dps: float, events: dict, unit_groups: list,
                      t_out, y0, rtol=None, atol=None) -> np.ndarray:
    """LSODA on a plain-Python right-hand side (the production path of a cycling trial).

    The numpy right-hand side costs ~120 µs per call for 4 units, almost all of it per-call
    overhead, and LSODA needs ~4,700 calls for 6 revolutions (its steps crowd around the
    activation switches, where the right-hand side has a kink; restarting LSODA at each switch
    was measured and is slower). Here every call is ~10 µs of scalar
    ``math``: muscle–tendon lengths from a periodic cubic Hermite table of the Fourier series
    (values and exact derivatives at :data:`HERMITE_POINTS` per revolution, interpolation error
    < 1e-10 m, C¹ so the ODE stays smooth), activation from the switching events by bisection
    (exact Eq. 4.2.2.4), velocities from straight-line code generated for the batch
    (:func:`~pipeline.muscle.quadriceps.compile_scalar_rhs`).
    Tolerances as :func:`~pipeline.muscle.quadriceps.integrate_fibres`' LSODA (rtol 1e-6,
    atol 1e-9 m); the Jacobian is diagonal (units independent).
    """
    c0, ca, cb, kvec = fourier
    n = HERMITE_POINTS
    period = 360.0 / omega_dps
    dt = period / n
    tg = np.arange(n + 1) * dt
    arg = tg[:, None] * kvec
    val = c0 + np.cos(arg) @ ca.T + np.sin(arg) @ cb.T                   # (n+1, units)
    der = (-np.sin(arg) * kvec) @ ca.T + (np.cos(arg) * kvec) @ cb.T     # d l_mt / dt
    groups = list(dict.fromkeys(unit_groups))
    ns = {"N": n, "RATE": 1.0 / dt}
    pro = ["u = (t * RATE) % N", "i = int(u)", "s = u - i", "s2 = s * s", "s3 = s2 * s",
           "h00 = 2.0 * s3 - 3.0 * s2 + 1.0", "h10 = s3 - 2.0 * s2 + s", "h01 = 3.0 * s2 - 2.0 * s3",
           "h11 = s3 - s2"]
    for g, name in enumerate(groups):
        et, target, tau, a_ev = events[name]
        ns.update({f"E{g}": np.asarray(et, float).tolist(), f"T{g}": np.asarray(target, float).tolist(),
                   f"IT{g}": (1.0 / np.asarray(tau, float)).tolist(), f"A{g}": np.asarray(a_ev, float).tolist()})
        pro += [f"k = bisect_right(E{g}, t) - 1", "k = 0 if k < 0 else k",
                f"g{g} = T{g}[k] + (A{g}[k] - T{g}[k]) * exp((E{g}[k] - t) * IT{g}[k])"]
    for j in range(val.shape[1]):
        ns[f"P{j}"], ns[f"D{j}"] = val[:, j].tolist(), (der[:, j] * dt).tolist()
    lmt = [f"h00 * P{j}[i] + h10 * D{j}[i] + h01 * P{j}[i + 1] + h11 * D{j}[i + 1]" for j in range(val.shape[1])]
    act = [f"g{groups.index(g)}" for g in unit_groups]
    rhs = compile_scalar_rhs(batch, "\n".join(pro), lmt, act, ns)
    t_out = np.asarray(t_out, dtype=float)
    from scipy import integrate
    return integrate.odeint(rhs, np.asarray(y0, dtype=float), t_out,
                            rtol=1e-6 if rtol is None else rtol, atol=1e-9 if atol is None else atol,
                            ml=0, mu=0, mxstep=100000)


def simulate_cycling(geom: CyclingGeometry, stimulation: Mapping[str, tuple[float, float]],
                     params: CyclingParams | None = None, method: str = "lsoda",
                     samples_per_rev: int = 180, rtol=None, atol=None,
                     kernel: str = "auto") -> pd.DataFrame:
    """One isokinetic cycling trial of the right leg.

    ``stimulation``: muscle group → (onset_deg, offset_deg) firing angles from TDC, e.g.
    ``{"quadriceps": (300, 20)}``; groups not named are not simulated (no passive elements in
    the model, so an unstimulated group adds nothing beyond a_min). Simulates
    ``params.n_revolutions`` revolutions at ``params.rpm`` from φ = 0, fibres starting at
    isometric equilibrium; output every 360/``samples_per_rev`` degrees: ``time_s, revolution,
    crank_angle_deg, knee_flexion_deg, hip_flexion_deg, knee_moment_nm, hip_moment_nm`` (extension
    +), ``fx_n, fy_down_n`` (foot on pedal), ``crank_torque_nm``, and per unit
    ``<unit>_force_n``, ``<unit>_activation``. ``method``: ``"lsoda"`` (production) or
    ``"reference"`` (Radau, rtol 1e-10). ``kernel`` (LSODA only): ``"scalar"`` — plain-Python
    right-hand side (:func:`_integrate_scalar`), ~10× faster for a few units; ``"numpy"`` — the
    batched array right-hand side; ``"auto"`` (default) picks scalar up to
    :data:`SCALAR_MAX_UNITS` units.
    """
    params = params or CyclingParams()
    groups = [g for g in MUSCLE_GROUPS if g in stimulation] + [g for g in stimulation if g not in MUSCLE_GROUPS]
    units = _units(params, groups)
    omega_dps = params.rpm * 6.0
    duration = params.n_revolutions * 360.0 / omega_dps
    n_t = params.n_revolutions * samples_per_rev + 1
    t_out = np.linspace(0.0, duration, n_t)
    fourier = _length_series(geom, params, units, omega_dps)
    l_mt = _length_function(*fourier)
    events = {g: activation_events(*stimulation[g], params.rpm, duration, params.muscles.activation) for g in groups}
    act, act_many = _activation_functions(events, units)

    q = params.muscles.quadriceps
    batch = MTUBatch.from_params([u for _, u in units], q.hill, q.force_length, q.sarcomere)
    y0 = _equilibrium_force(batch, l_mt(0.0), act(0.0))[0]
    if method == "lsoda" and kernel == "auto":
        kernel = "scalar" if len(units) <= SCALAR_MAX_UNITS else "numpy"
    if method == "lsoda" and kernel == "scalar":
        sol = _integrate_scalar(batch, fourier, omega_dps, events, [g for g, _ in units],
                                t_out, y0, rtol, atol)
    else:
        sol = integrate_fibres(batch, l_mt, act, t_out, y0, method, rtol, atol)
    return _trial_outputs(geom, params, units, batch, sol, t_out, act_many(t_out), omega_dps)


def _length_series(geom: CyclingGeometry, params: CyclingParams, units, omega_dps: float):
    """Fourier coefficients ``(c0, ca, cb, kvec)`` of each unit's muscle–tendon length in time.

    Muscle–tendon lengths are smooth periodic functions of crank angle: a truncated Fourier
    series (coefficients from the closed form on a 1024-point grid) is exact to < 1e-9 m and
    smooth, where a piecewise-linear table would put a kink in the ODE every grid step.
    """
    n_grid = 1024
    grid = np.arange(n_grid) * 360.0 / n_grid
    kin = leg_kinematics(geom, grid, params.trunk_recline_deg)
    lmt_tab = np.stack([_unit_geometry(params, u, kin["knee_flexion_deg"], kin["hip_flexion_deg"])[0] for _, u in units])
    spec = np.fft.rfft(lmt_tab, axis=1) / n_grid
    mag = np.abs(spec).max(axis=0)
    n_h = int(np.max(np.flatnonzero(mag > 1e-11), initial=1)) + 1
    n_h = min(max(n_h, 2), n_grid // 2)
    c0 = spec[:, 0].real
    ca = 2.0 * spec[:, 1:n_h].real                       # cos coefficients
    cb = -2.0 * spec[:, 1:n_h].imag                      # sin coefficients
    kvec = np.arange(1, n_h) * math.radians(omega_dps)
    return c0, ca, cb, kvec


def _length_function(c0, ca, cb, kvec):
    """``l_mt(t)``: every unit's muscle–tendon length [m] at time(s) ``t`` [s], from the series."""
    def l_mt(t):
        if np.ndim(t) == 0:
            arg = kvec * t
            return c0 + ca @ np.cos(arg) + cb @ np.sin(arg)
        arg = np.asarray(t)[..., None] * kvec
        return c0 + np.cos(arg) @ ca.T + np.sin(arg) @ cb.T
    return l_mt


def _activation_functions(events: dict, units):
    """``act(t)`` (every unit at one time) and ``act_many(t)`` (at many times), from each group's
    activation events (:func:`activation_events`): first-order steps towards each target."""
    ev_t = [events[g][0] for g, _ in units]
    width = max(e.size for e in ev_t)
    pad = lambda arrs, fill: np.stack([np.concatenate([a, np.full(width - a.size, fill)]) for a in arrs])
    E_t = pad(ev_t, np.inf)
    E_target = pad([events[g][1] for g, _ in units], 0.0)
    E_tau = pad([events[g][2] for g, _ in units], 1.0)
    E_a = pad([events[g][3] for g, _ in units], 0.0)
    rows = np.arange(len(units))

    def act(t):
        k = (E_t <= t).sum(axis=1) - 1
        return E_target[rows, k] + (E_a[rows, k] - E_target[rows, k]) * np.exp(-(t - E_t[rows, k]) / E_tau[rows, k])

    def act_many(t):
        t = np.asarray(t, dtype=float)[:, None, None]
        k = (E_t[None] <= t).sum(axis=2) - 1                      # (n_t, n_units)
        r = rows[None, :]
        return E_target[r, k] + (E_a[r, k] - E_target[r, k]) * np.exp(-(t[:, :, 0] - E_t[r, k]) / E_tau[r, k])
    return act, act_many


def _trial_outputs(geom: CyclingGeometry, params: CyclingParams, units, batch, sol, t_out, a_t,
                   omega_dps: float) -> pd.DataFrame:
    """The trial's table from the fibre lengths ``sol``: kinematics, moments, pedal forces,
    crank torque, and each unit's force and activation ``a_t`` (n_t, n_units)."""
    crank = np.mod(omega_dps * t_out, 360.0)
    kin_t = leg_kinematics(geom, crank, params.trunk_recline_deg)
    lengths, knee_arms, hip_arms = zip(*[_unit_geometry(params, u, kin_t["knee_flexion_deg"], kin_t["hip_flexion_deg"]) for _, u in units])
    st = mtu_state(batch, sol, np.stack(lengths, axis=1), a_t)
    force = st["tendon_force"]
    m_knee = (force * np.stack(knee_arms, axis=1)).sum(axis=1)
    m_hip = (force * np.stack(hip_arms, axis=1)).sum(axis=1)
    fx, fy_up = pedal_forces_massless(kin_t["theta_t"], kin_t["theta_s"], m_hip, m_knee,
                                      geom.thigh_length_m, geom.shank_length_m)
    torque = crank_torque_measured(fx, fy_up, crank, geom.crank_length_m)
    out = {"time_s": t_out, "revolution": np.minimum((omega_dps * t_out // 360.0).astype(int), params.n_revolutions - 1),
           "crank_angle_deg": crank, "knee_flexion_deg": kin_t["knee_flexion_deg"],
           "hip_flexion_deg": kin_t["hip_flexion_deg"], "knee_moment_nm": m_knee, "hip_moment_nm": m_hip,
           "fx_n": fx, "fy_down_n": -fy_up, "crank_torque_nm": torque}
    for j, (_, u) in enumerate(units):
        out[f"{u.name}_force_n"] = force[:, j]
        out[f"{u.name}_activation"] = a_t[:, j]
    return pd.DataFrame(out)


def crank_torque_profile(geom: CyclingGeometry, stimulation: Mapping[str, tuple[float, float]],
                         params: CyclingParams | None = None, method: str = "lsoda") -> pd.DataFrame:
    """Modelled net crank torque per ``bin_deg`` (2°) crank angle 0–358°, like ``cycling_profiles``.

    Torque is sampled at each bin angle (003 §4.4.4: "every even crank angle") and averaged over
    the revolutions after the first ``discard_revolutions`` (the initial transient, 003 §4.2.2).
    Columns: ``crank_angle_deg, crank_torque_nm, fx_n, fy_down_n``.
    """
    params = params or CyclingParams()
    per_rev = int(round(360.0 / params.bin_deg))
    sim = simulate_cycling(geom, stimulation, params, method, samples_per_rev=per_rev)
    sim = sim.iloc[:-1]                                      # last sample is the next revolution's 0°
    kept = (sim["revolution"] >= params.discard_revolutions).to_numpy()
    b = np.round(sim["crank_angle_deg"].to_numpy()[kept] / params.bin_deg).astype(int) % per_rev
    count = np.bincount(b, minlength=per_rev).astype(float)
    out = {"crank_angle_deg": np.arange(per_rev) * params.bin_deg}
    with np.errstate(invalid="ignore", divide="ignore"):
        for c in ("crank_torque_nm", "fx_n", "fy_down_n"):
            out[c] = np.bincount(b, weights=sim[c].to_numpy()[kept], minlength=per_rev) / count
    return pd.DataFrame(out)


# ---------------------------------------------------------------------------------------------
# Many trials at once (the model stage's path)
# ---------------------------------------------------------------------------------------------

#: a switch closer than this to another [s] is taken as the same instant (batch path)
SNAP_S = 1e-9


def _unit_key(params: CyclingParams, u: MTUParams) -> tuple:
    """What a unit's muscle–tendon length depends on (not its strength or slack length)."""
    return (u.length_anatomical_m, u.knee_sign, u.hip_sign, u.hip_moment_arm_m, u.knee_moment_arm_m,
            params.muscles.quadriceps.moment_arm, params.trunk_recline_deg)


def _batch_fl(kind: str, sarcomere):
    """``fl(x)`` for an array of normalised fibre lengths: Delp's natural cubic spline (equal to
    the generated scalar code's to rounding: re-expanded on uniform cells that each lie in one
    piece, the knots being multiples of 2.5e-4 from the first) or the sarcomere curve."""
    if kind == "delp":
        kn = _delp_parts()["x"]
        coef = _delp_parts()["c"]                             # (4, pieces): t³ … t⁰
        # every knot is a multiple of DX from the first, so each cell of a uniform table lies
        # in one piece: the piece's cubic re-expanded in the cell's fraction τ ∈ [0, 1)
        dx = 2.5e-4
        n_cell = int(round((kn[-1] - kn[0]) / dx))
        assert np.allclose((kn - kn[0]) / dx, np.round((kn - kn[0]) / dx), atol=1e-6)
        start = kn[0] + dx * np.arange(n_cell)
        piece = np.clip(np.searchsorted(kn, start + 0.5 * dx, side="right") - 1, 0, kn.size - 2)
        t0 = start - kn[piece]
        a3, a2, a1, a0 = (coef[k, piece] for k in range(4))
        # p(t0 + dx·τ) in powers of τ
        cells = np.stack([((a3 * t0 + a2) * t0 + a1) * t0 + a0,
                          (3.0 * a3 * t0 * t0 + 2.0 * a2 * t0 + a1) * dx,
                          (3.0 * a3 * t0 + a2) * dx * dx,
                          a3 * dx ** 3], axis=1)
        cells = np.vstack([cells, [[0.0, 0.0, 0.0, 0.0]]])     # x at the last knot: zero
        lo, hi, inv = float(kn[0]), float(kn[-1]), 1.0 / dx

        def fl(x):
            xc = np.minimum(np.maximum(x, lo), hi)
            u = (xc - lo) * inv
            j = u.astype(np.intp)
            tau = u - j
            c = cells.take(j, axis=0)
            v = ((c[:, 3] * tau + c[:, 2]) * tau + c[:, 1]) * tau + c[:, 0]
            # zero outside [lo, hi] and where the spline dips below 0, as the scalar code
            return np.maximum(v, 0.0) * (x == xc)
        return fl
    if kind == "sarcomere":
        sx, sy = _sarcomere_points(sarcomere or SarcomereParams())
        ss = np.diff(sy) / np.diff(sx)

        def fl(x):
            k = np.clip(np.searchsorted(sx, x, side="right") - 1, 0, sx.size - 2)
            v = sy.take(k) + ss.take(k) * (x - sx.take(k))
            return np.where((x <= sx[0]) | (x >= sx[-1]), 0.0, v)
        return fl
    raise ValueError(f"unknown force-length curve {kind!r}")


def _batch_rhs(batch: MTUBatch, tab4, table_of_unit, n_points, rate, t_start, width, ev):
    """``f(s, y, k)`` of every unit in warped time s ∈ [k, k+1] of one segment: unit u's real
    time is ``t_start[u] + (s − k)·width[u]``; its muscle–tendon length from the periodic cubic
    Hermite table ``tab4`` (rows ``table_of_unit[u]·n_points + i``: the coefficients of the
    cubic in the fraction of cell i), its activation ``tg + (a − tg)·exp((e − t)·it)`` with
    ``ev = (e, tg, it, a)`` the segment's switching event. The equations of
    :func:`compile_scalar_rhs`'s generated code (equal to rounding), vectorised over units;
    returns dl_f/ds."""
    h = batch.thickness
    lfmin = h * (1.0 + 1e-9) + 1e-12
    h2 = h * h
    lts, kt, ilfo, f0 = batch.l_ts, batch.k_t, 1.0 / batch.l_fo, batch.f0
    pfl, az, bb, dfl = 1e-9 * f0, batch.a_rel * f0, batch.b_rel * batch.l_fo, 1e-12 * f0
    e = float(batch.hill.eccentric_asymptote)
    ome = 1.0 - e
    r = batch.hill.eccentric_linear_above
    a_fl = bool(batch.hill.a_scales_with_length)
    fl_of = _batch_fl(batch.fl_kind, batch.sarcomere)
    bb_ome = bb * ome
    base = np.asarray(table_of_unit, dtype=np.intp) * n_points
    e_t, e_tg, e_it, e_a = ev
    e_span = e_a - e_tg

    mask = n_points - 1 if n_points & (n_points - 1) == 0 else None

    def f(s, y, k):
        t = t_start + (s - k) * width
        u = t * rate
        it = u.astype(np.intp)
        x = u - it                                    # exact: the fraction of (t·rate) mod n
        if mask is not None:
            it &= mask
        else:
            it %= n_points
        it += base
        tb = tab4.take(it, axis=0)                    # the cell's cubic in x: a0, a1, a2, a3
        lm = ((tb[:, 3] * x + tb[:, 2]) * x + tb[:, 1]) * x + tb[:, 0]
        act = np.exp((e_t - t) * e_it)
        act *= e_span
        act += e_tg
        lf = np.maximum(y, lfmin)
        ca = lf * lf
        np.divide(h2, ca, out=ca)
        np.subtract(1.0, ca, out=ca)
        np.sqrt(ca, out=ca)
        st = lm - lf * ca
        st -= lts
        np.maximum(st, 0.0, out=st)
        ft = kt * st
        ft /= ca
        fl = fl_of(lf * ilfo)
        p = f0 * act
        p *= fl
        np.maximum(p, pfl, out=p)
        aa = az * act * fl if a_fl else az * act
        den = aa + ft
        np.maximum(den, dfl, out=den)
        v = ft - p
        v *= bb
        v /= den
        ecc = ft > p
        if ecc.any():
            c = bb_ome * p / (aa + p)
            if r is None:
                ve = c * (ft - p) / (ft - e * p)
            else:
                fr = r * p
                dn = fr - e * p
                ve = np.where(ft <= fr, c * (ft - p) / (ft - e * p),
                              c * (fr - p) / dn + c * ome * p / (dn * dn) * (ft - fr))
            v = np.where(ecc, ve, v)
        return v * width
    return f


def crank_torque_profiles(jobs, rtol: float = 1e-6, atol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """:func:`crank_torque_profile` of many trials in one solve (the model stage's path).

    ``jobs``: ``(geometry, stimulation, params)`` per trial, as for :func:`crank_torque_profile`
    (jobs whose ``params`` differ in ``rpm``, revolutions, ``bin_deg``, force–length curve or
    Hill options other than a and b are solved as separate batches; they must share
    ``bin_deg``). Every unit of every trial is integrated in one LSODA solve with the units'
    equations vectorised (numpy), in a warped time in which every unit's activation switches
    fall at the same instants: unit u's time is piecewise linear in s with knots at its switches
    (padded to a common count by splitting its longest intervals), and the solver restarts at
    each knot, so it never steps across a switch of any unit — in real time, a thousand trials'
    switches would hold its step small everywhere. The muscle–tendon lengths (periodic cubic
    Hermite table of the Fourier series), activation and force chain are those of
    :func:`_integrate_scalar`; LSODA's error test is a weighted max-norm over the units, so each
    unit is held to ``rtol``/``atol`` as in a solve of its own. Output samples come from LSODA's
    interpolating polynomial of each step. The result agrees with :func:`crank_torque_profile`
    within the integration error of either (docs/model.md), and one trial's profile depends a
    little (within that error) on the other trials of its batch through the shared steps.

    Returns ``(crank_angle_deg, torque)``: the bin angles (per_rev,) and the net crank torque
    (n_jobs, per_rev) [N·m], rows in job order. A job whose pedal is out of reach raises
    ``ValueError`` (check :func:`leg_kinematics` first).
    """
    jobs = [(g, s, p or CyclingParams()) for g, s, p in jobs]
    if not jobs:
        return np.zeros(0), np.zeros((0, 0))
    groups: dict = {}
    for j, (geom, stim, params) in enumerate(jobs):
        q = params.muscles.quadriceps
        key = (params.rpm, params.n_revolutions, params.discard_revolutions, params.bin_deg,
               q.force_length, q.sarcomere if q.force_length == "sarcomere" else None,
               replace(q.hill, a_rel=0.0, b_rel_per_s=0.0))
        groups.setdefault(key, []).append(j)
    if len({p.bin_deg for _, _, p in jobs}) != 1:
        raise ValueError("the jobs of one call must share bin_deg")
    per_rev = int(round(360.0 / jobs[0][2].bin_deg))
    out = np.empty((len(jobs), per_rev))
    for idx in groups.values():
        out[idx] = _profiles_batch([jobs[j] for j in idx], rtol, atol)
    return np.arange(per_rev) * jobs[0][2].bin_deg, out


def _warp_knots(et, duration: float, n_kn: int) -> np.ndarray:
    """Knots of one unit's time warp: 0, its switches in (0, duration), duration, with its
    longest intervals split until there are ``n_kn + 2``."""
    sw = et[(et > SNAP_S) & (et < duration - SNAP_S)]
    if sw.size:
        sw = sw[np.concatenate([[True], np.diff(sw) > SNAP_S])]
    pts = np.concatenate([[0.0], sw, [duration]])
    while pts.size < n_kn + 2:
        i = int(np.argmax(np.diff(pts)))
        pts = np.insert(pts, i + 1, 0.5 * (pts[i] + pts[i + 1]))
    return pts


def _profiles_batch(jobs, rtol, atol) -> np.ndarray:
    from scipy.integrate import LSODA
    params0 = jobs[0][2]
    omega_dps = params0.rpm * 6.0
    per_rev = int(round(360.0 / params0.bin_deg))
    duration = params0.n_revolutions * 360.0 / omega_dps
    n_t = params0.n_revolutions * per_rev + 1
    t_out = np.linspace(0.0, duration, n_t)
    crank = np.mod(omega_dps * t_out, 360.0)
    revolution = np.minimum((omega_dps * t_out // 360.0).astype(int), params0.n_revolutions - 1)
    kept = np.flatnonzero(revolution[:-1] >= params0.discard_revolutions)      # samples binned
    t_need, crank_need = t_out[kept], crank[kept]
    n_pts = HERMITE_POINTS
    dt_tab = (360.0 / omega_dps) / n_pts
    tg = np.arange(n_pts + 1) * dt_tab
    # per unit: its table of l_mt (shared by units of the same geometry), its event set
    series: dict = {}
    ev_sets: dict = {}
    kin_out: dict = {}
    geo_out: dict = {}
    units_all, hills, tab_of, ev_of, l0, lmt_cols, knee_cols, hip_cols, job_cols = ([] for _ in range(9))
    tabs = []
    for geom, stim, params in jobs:
        groups = [g for g in MUSCLE_GROUPS if g in stim] + [g for g in stim if g not in MUSCLE_GROUPS]
        units = _units(params, groups)
        skey = (geom, tuple(_unit_key(params, u) for _, u in units))
        if skey not in series:
            c0, ca, cb, kvec = _length_series(geom, params, units, omega_dps)
            arg = tg[:, None] * kvec
            val = c0 + np.cos(arg) @ ca.T + np.sin(arg) @ cb.T                    # (n+1, units)
            der = ((-np.sin(arg) * kvec) @ ca.T + (np.cos(arg) * kvec) @ cb.T) * dt_tab
            p0, d0, p1, d1 = val[:-1], der[:-1], val[1:], der[1:]                  # cubic per cell
            tab = np.stack([p0, d0, 3.0 * (p1 - p0) - 2.0 * d0 - d1, 2.0 * (p0 - p1) + d0 + d1], axis=-1)
            series[skey] = (len(tabs), c0 + ca @ np.cos(kvec * 0.0) + cb @ np.sin(kvec * 0.0))
            tabs.extend(tab[:, j] for j in range(len(units)))
        tab0, lmt0 = series[skey]
        kkey = (geom, params.trunk_recline_deg)
        if kkey not in kin_out:
            kin_out[kkey] = leg_kinematics(geom, crank_need, params.trunk_recline_deg)
        kin_t = kin_out[kkey]
        first = len(units_all)
        for j, (g, u) in enumerate(units):
            ekey = (stim[g], params.rpm, duration, params.muscles.activation)
            if ekey not in ev_sets:
                ev_sets[ekey] = (len(ev_sets),
                                 activation_events(*stim[g], params.rpm, duration, params.muscles.activation))
            gkey = (kkey, _unit_key(params, u))
            if gkey not in geo_out:
                geo_out[gkey] = _unit_geometry(params, u, kin_t["knee_flexion_deg"], kin_t["hip_flexion_deg"])
            units_all.append(u)
            hills.append(params.muscles.quadriceps.hill)
            tab_of.append(tab0 + j)
            ev_of.append(ev_sets[ekey][0])
            l0.append(lmt0[j])
            lmt_cols.append(geo_out[gkey][0])
            knee_cols.append(geo_out[gkey][1])
            hip_cols.append(geo_out[gkey][2])
        job_cols.append((geom, kin_t, first, len(units)))
    q0 = params0.muscles.quadriceps
    batch = MTUBatch.from_params(units_all, hills, q0.force_length, q0.sarcomere)
    n = len(units_all)
    tab4 = np.concatenate(tabs, axis=0)                       # (tables·n_pts, 4), table-major
    ev_list = [e for _, e in sorted(ev_sets.values(), key=lambda v: v[0])]
    ev_of = np.asarray(ev_of, dtype=np.intp)
    # the warp: knots per event set, then per unit
    n_kn = max(int(((e[0] > SNAP_S) & (e[0] < duration - SNAP_S)).sum()) for e in ev_list)
    knots_set = np.array([_warp_knots(e[0], duration, n_kn) for e in ev_list])
    knots = knots_set[ev_of]                                                   # (n, n_kn + 2)
    width = np.diff(knots, axis=1)
    # the event acting in each segment (as the scalar code's bisection at a time inside it)
    seg_ev = []
    for (et, target, tau, a_ev), kn_ in zip(ev_list, knots_set):
        i = np.maximum(np.searchsorted(et, kn_[:-1] + SNAP_S, side="right") - 1, 0)
        seg_ev.append(np.stack([et[i], target[i], 1.0 / tau[i], a_ev[i]]))      # (4, n_kn + 1)
    seg_ev = np.array(seg_ev)[ev_of]                                           # (n, 4, n_kn + 1)
    # activation at t = 0 (as act(0.0)) and the start: isometric equilibrium
    a0 = []
    for et, target, tau, a_ev in ev_list:
        k = max(int(np.searchsorted(et, 0.0, side="right")) - 1, 0)
        a0.append(target[k] + (a_ev[k] - target[k]) * np.exp(-(0.0 - et[k]) / tau[k]))
    y = _equilibrium_force(batch, np.array(l0), np.array(a0)[ev_of])[0]
    # warped time of each (unit, output sample)
    seg_of = np.clip(np.stack([np.searchsorted(kn_, t_need, side="right") - 1 for kn_ in knots_set]),
                     0, n_kn)[ev_of]                                           # (n, n_need)
    s_of = seg_of + ((t_need[None, :] - np.take_along_axis(knots, seg_of, 1))
                     / np.take_along_axis(width, seg_of, 1))
    sol = np.full((t_need.size, n), np.nan)
    for k in range(n_kn + 1):
        f = _batch_rhs(batch, tab4, tab_of, n_pts, 1.0 / dt_tab, knots[:, k].copy(), width[:, k].copy(),
                       tuple(seg_ev[:, c, k].copy() for c in range(4)))
        uu, jj = np.nonzero(seg_of == k)
        ss = s_of[uu, jj]
        order = np.argsort(ss, kind="stable")
        uu, jj, ss = uu[order], jj[order], ss[order]
        pos = 0
        solver = LSODA(lambda s_, y_: f(s_, y_, k), float(k), y, float(k + 1), rtol=rtol, atol=atol,
                       lband=0, uband=0)
        while solver.status == "running":
            with np.errstate(divide="ignore", invalid="ignore"):      # unselected branches
                msg = solver.step()
            if solver.status == "failed":
                raise RuntimeError(f"cycling batch solve failed: {msg}")
            end = np.searchsorted(ss, solver.t, side="right") if solver.status == "running" else ss.size
            if end > pos:
                dense = solver.dense_output()                  # Nordsieck polynomial of the step
                x = (ss[pos:end] - dense.t) / dense.h
                coef = dense.yh[uu[pos:end]]                    # (m, order + 1)
                val = coef[:, -1]
                for c_ in range(coef.shape[1] - 2, -1, -1):
                    val = val * x + coef[:, c_]
                sol[jj[pos:end], uu[pos:end]] = val
                pos = end
        y = solver.y
    # tendon forces (mtu_state's chain), joint moments, pedal forces, crank torque, bins
    lf = np.maximum(sol, batch.thickness * (1.0 + 1e-9) + 1e-12)
    sin_a = batch.thickness / lf
    belly = lf * np.sqrt(1.0 - sin_a * sin_a)
    force = batch.k_t * (np.maximum(np.stack(lmt_cols, axis=1) - belly, batch.l_ts) - batch.l_ts)
    m_knee_u = force * np.stack(knee_cols, axis=1)
    m_hip_u = force * np.stack(hip_cols, axis=1)
    b = np.round(crank_need / params0.bin_deg).astype(int) % per_rev
    count = np.bincount(b, minlength=per_rev).astype(float)
    prof = np.empty((len(jobs), per_rev))
    for j, (geom, kin_t, first, m) in enumerate(job_cols):
        cols = slice(first, first + m)
        fx, fy_up = pedal_forces_massless(kin_t["theta_t"], kin_t["theta_s"], m_hip_u[:, cols].sum(axis=1),
                                          m_knee_u[:, cols].sum(axis=1), geom.thigh_length_m,
                                          geom.shank_length_m)
        torque = crank_torque_measured(fx, fy_up, crank_need, geom.crank_length_m)
        with np.errstate(invalid="ignore", divide="ignore"):
            prof[j] = np.bincount(b, weights=torque, minlength=per_rev) / count
    return prof
