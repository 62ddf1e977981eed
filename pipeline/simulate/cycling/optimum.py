"""Steady-state power and the optimum firing angles (003 §4.4.3): the truth of the sweeps."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
from scipy import optimize

from .constants import CRANK_DEG_PER_COUNT, NOMINAL_RPM, PACKET_MEAN_MS, PACKET_SD_MS
from .hill import (DEFAULT_MUSCLE_MODEL, check_muscle_model, hill_isometric_unit_torque,
                   hill_steady_state_profile)
from .kinetics import generalised_forces
from .leg import LegGeometry, cached_kinematics
from .muscles import MuscleParams, PassiveParams, activation, joint_moments

__all__ = ["steady_state_power_w", "steady_state_torque_profile", "positive_arc",
           "SEARCH_STEP_DEG", "GOLDEN_TOL_DEG", "BRENT", "SEARCH_HALF_RANGE_DEG",
           "best_onset_deg", "optimum_firing_angles", "expected_switch_lag_deg",
           "onset_sweep_offset_deg", "round5"]


def steady_state_power_w(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                         onset_deg: float, offset_deg: float, rpm: float = NOMINAL_RPM,
                         level: float = 1.0, n_per_rev: int = 360,
                         model: str = DEFAULT_MUSCLE_MODEL) -> float:
    """Mean net (muscle) power over one steady-state revolution at constant ``rpm`` with ideal
    switching exactly at the firing angles (static: 3 revolutions run in, the 4th averaged;
    hill: :func:`hill_steady_state_profile`)."""
    prof = steady_state_torque_profile(geom, muscle, passive, onset_deg, offset_deg, rpm, level,
                                       n_per_rev, model)
    return float(prof.mean() * rpm * 2 * math.pi / 60.0)


def steady_state_torque_profile(geom, muscle, passive, onset_deg, offset_deg, rpm=NOMINAL_RPM,
                                level=1.0, n_per_rev=360, model: str = DEFAULT_MUSCLE_MODEL) -> np.ndarray:
    """Net crank torque (N·m) at crank angles ``arange(n_per_rev)·360/n_per_rev`` in steady state
    (``level`` scales strength: fatigue)."""
    if check_muscle_model(model) == "hill":
        return level * hill_steady_state_profile(geom, muscle, onset_deg, offset_deg, rpm, n_per_rev)
    omega = rpm * 6.0  # deg/s
    rev_s = 360.0 / omega
    n_rev = 4
    phi = np.arange(n_rev * n_per_rev) * (360.0 / n_per_rev)
    t = phi / omega
    k = np.arange(n_rev + 1)
    on = (onset_deg % 360.0) / omega + k * rev_s - rev_s
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    a = activation(t, on, off, muscle)[-n_per_rev:]
    # The net torque is linear in activation: torque per unit activation is a fixed profile.
    return level * a * _unit_torque(geom, muscle, passive, n_per_rev)


def _unit_torque(geom, muscle, passive, n_per_rev):
    """The static law's net crank torque per unit activation (cached: the profile is linear in it)."""
    key = (geom, muscle.muscle, muscle.strength_nm, muscle.fl_centre_deg, muscle.fl_width_deg,
           muscle.hip_ratio, n_per_rev)
    if key not in _UNIT_TORQUE:
        if len(_UNIT_TORQUE) > 256:
            _UNIT_TORQUE.clear()
        kin = cached_kinematics(geom, n_per_rev)
        act, _ = joint_moments(muscle, np.ones(n_per_rev), kin, passive, 0.0)
        q_t, q_s = generalised_forces(act, kin, None, geom.thigh_m)
        _UNIT_TORQUE[key] = q_t * kin["dq_t"] + q_s * kin["dq_s"]
    return _UNIT_TORQUE[key]


_UNIT_TORQUE: dict = {}


def _argmax_angle(f, centre: float, half_range: float, step: float = 3.0,
                  tol: float = 0.01, brent: bool = False) -> tuple[float, float]:
    """Maximise f over angles centre ± half_range: grid search, then golden-section to ``tol``°
    (``brent``: bounded Brent — parabolic steps — to ``tol``°, fewer evaluations)."""
    grid = centre + np.arange(-half_range, half_range + step / 2, step)
    vals = np.array([f(x) for x in grid])
    i = int(np.argmax(vals))
    while brent and (i == 0 or i == grid.size - 1) and np.ptp(grid) < 300.0:
        # (Brent search: the grid is narrower) maximum at an end: extend the grid that way
        new = grid[i] + np.sign(i - 0.5) * step * np.arange(1, 5)
        grid = np.concatenate([grid, new]) if i else np.concatenate([new[::-1], grid])
        vals = np.concatenate([vals, [f(x) for x in new]]) if i else np.concatenate([[f(x) for x in new[::-1]], vals])
        i = int(np.argmax(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if brent:
        r = optimize.minimize_scalar(lambda x: -f(x), bounds=(lo, hi), method="bounded",
                                     options={"xatol": tol})
        x, fx = float(r.x), -float(r.fun)
        if fx < vals[i]:                      # keep the grid point if it is better
            x, fx = float(grid[i]), float(vals[i])
        return float(x % 360.0), fx
    gr = (math.sqrt(5) - 1) / 2
    c, d = hi - gr * (hi - lo), lo + gr * (hi - lo)
    fc, fd = f(c), f(d)
    while hi - lo > tol:
        if fc > fd:
            hi, d, fd = d, c, fc
            c = hi - gr * (hi - lo)
            fc = f(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + gr * (hi - lo)
            fd = f(d)
    x = (lo + hi) / 2
    return float(x % 360.0), float(f(x))


def positive_arc(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                 model: str = DEFAULT_MUSCLE_MODEL) -> tuple[float, float]:
    """Start and end (deg) of the longest crank arc where the group's torque per unit activation
    is positive (the propulsive arc; hill: the units held isometric at full activation)."""
    n = 720
    if check_muscle_model(model) == "hill":
        pos = hill_isometric_unit_torque(geom, muscle.muscle, n) > 0
    else:
        kin = cached_kinematics(geom, n)
        act, _ = joint_moments(muscle, np.ones(n), kin, passive, 0.0)
        q_t, q_s = generalised_forces(act, kin, None, geom.thigh_m)
        pos = (q_t * kin["dq_t"] + q_s * kin["dq_s"]) > 0
    if pos.all() or not pos.any():
        return 0.0, 359.5
    start = int(np.argmax(~pos))           # rotate so index 0 is negative
    rolled = np.roll(pos, -start)
    best, best_len, i = (0, 0), 0, 0
    while i < n:
        if rolled[i]:
            j = i
            while j < n and rolled[j]:
                j += 1
            if j - i > best_len:
                best, best_len = (i, j), j - i
            i = j
        else:
            i += 1
    a = ((best[0] + start) % n) * 360.0 / n
    b = ((best[1] + start) % n) * 360.0 / n
    return a, b


#: Grid step (deg) of the optimum search per generator, before golden-section refinement to
#: :data:`GOLDEN_TOL_DEG` (the Hill generator costs ~10 ms per evaluation, the static law µs).
SEARCH_STEP_DEG = {"static": 3.0, "hill": 15.0}
GOLDEN_TOL_DEG = {"static": 0.01, "hill": 0.05}
BRENT = {"static": False, "hill": True}
SEARCH_HALF_RANGE_DEG = {"static": 90.0, "hill": 60.0}


def best_onset_deg(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                   sweep_offset_deg: float, rpm: float = NOMINAL_RPM,
                   model: str = DEFAULT_MUSCLE_MODEL) -> tuple[float, float]:
    """Onset angle (deg) maximising steady-state net power with the offset held, and that power (W)."""
    check_muscle_model(model)
    if model == "hill":        # the optimum of the unit-strength muscle, scaled (power ∝ strength)
        x, p = _hill_best_onset(geom, replace(muscle, strength_nm=1.0), float(sweep_offset_deg), float(rpm))
        return x, p * muscle.strength_nm

    def p_on(x):
        return steady_state_power_w(geom, muscle, passive, x, sweep_offset_deg, rpm, model=model)
    arc_a, _ = positive_arc(geom, muscle, passive, model)
    return _argmax_angle(p_on, arc_a, 90.0, SEARCH_STEP_DEG[model], GOLDEN_TOL_DEG[model])


@lru_cache(maxsize=1024)
def _hill_best_onset(geom, unit_muscle, sweep_offset_deg, rpm):
    def p_on(x):
        return steady_state_power_w(geom, unit_muscle, None, x, sweep_offset_deg, rpm, model="hill")
    arc_a, _ = positive_arc(geom, unit_muscle, None, "hill")
    return _argmax_angle(p_on, arc_a, SEARCH_HALF_RANGE_DEG["hill"], SEARCH_STEP_DEG["hill"],
                         GOLDEN_TOL_DEG["hill"], True)


def optimum_firing_angles(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                          sweep_offset_deg: float, sweep_onset_deg: float | None = None,
                          rpm: float = NOMINAL_RPM, best_onset: tuple | None = None,
                          model: str = DEFAULT_MUSCLE_MODEL) -> dict:
    """Best onset (offset held at ``sweep_offset_deg``) and best offset (onset held at
    ``sweep_onset_deg``, default the best onset) maximising steady-state net power at full
    strength, constant ``rpm`` and ideal switching exactly at the angles (so these are the crank
    angles where stimulation actually switches). ``best_onset``: a precomputed
    :func:`best_onset_deg` result."""
    best_on, p_best_on = best_onset or best_onset_deg(geom, muscle, passive, sweep_offset_deg, rpm, model)
    if sweep_onset_deg is None:
        sweep_onset_deg = best_on

    def p_off(x):
        return steady_state_power_w(geom, muscle, passive, sweep_onset_deg, x, rpm, model=model)
    best_off, p_best_off = _argmax_angle(p_off, sweep_offset_deg, SEARCH_HALF_RANGE_DEG[model], SEARCH_STEP_DEG[model],
                                         GOLDEN_TOL_DEG[model], BRENT[model])
    return {"best_onset_deg": best_on, "power_at_best_onset_w": p_best_on,
            "best_offset_deg": best_off, "power_at_best_offset_w": p_best_off,
            "offset_sweep_onset_deg": float(sweep_onset_deg)}


def expected_switch_lag_deg(rpm: float = NOMINAL_RPM) -> float:
    """Mean crank rotation between the set angle and the packet that switches (renewal theory:
    mean residual interval = E[Δ²]/(2E[Δ]), ignoring drops/stalls), plus half a crank count."""
    lag_s = (PACKET_MEAN_MS**2 + PACKET_SD_MS**2) / (2 * PACKET_MEAN_MS) / 1e3
    return rpm * 6.0 * lag_s + CRANK_DEG_PER_COUNT / 2


def onset_sweep_offset_deg(arc_end_deg: float, muscle: MuscleParams,
                           model: str = DEFAULT_MUSCLE_MODEL, rpm: float = NOMINAL_RPM) -> float:
    """The offset the operator holds during the onset sweep (set angle, multiple of 5°): 15°
    before the end of the propulsive arc; with the Hill generator also the crank rotation
    during the group's offset delay and fall time constant, because its force outlasts the
    stimulus by about that much (with the static law's arc end the held offset lay ~60° past
    the Hill optimum and some onset sweeps had no positive power)."""
    lead = 15.0
    if check_muscle_model(model) == "hill":
        lead += rpm * 6.0 * (muscle.delay_off_s + muscle.tau_fall_s)
    return float(round5(arc_end_deg - lead))


def round5(x: float) -> int:
    return int(5 * round(x / 5.0)) % 360
