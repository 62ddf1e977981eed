"""A Biodex torque generator backed by the bundled muscle model (issue 5 item 7).

:func:`model_torque_nm` has the signature of :func:`pipeline.simulate.biodex.muscle_torque_nm`
(``activation, knee_deg, ext_velocity_dps, current_ma, capacity, p``) and can be passed as
``torque_model`` to ``simulate_trial`` / ``simulate_subject``. Per subject (cached on the
subject's constants) it builds a :class:`~pipeline.muscle.params.QuadricepsParams`
(:func:`subject_quadriceps`):

* tendon slack lengths drawn within ±3 % of seed 000 Table 1 (0.156 m, 0.351 m) — the spread of
  the paper's fitted values across variants — from a stream seeded by the subject's constants
  (the same subject always gets the same muscle), then both shifted by one common length so the
  model's isometric torque–angle curve peaks at the subject's ``peak_angle_deg`` (45–60°, where
  every subject of 000 §4 peaked);
* Hill b scaled by the subject's ``hill_omega_dps`` relative to the 258 °/s that gives seed
  000 Fig. 5's 35 % at 240 °/s, a = ``hill_a``;
* total strength scaled so the isometric peak torque equals ``peak_torque_nm``.

Torque = activation × recruitment(current) × capacity × T_iso(knee) × f_v(velocity):
T_iso from the model's isometric equilibrium (tabulated on a 0.25° grid, linear in between);
f_v in extension (quadriceps shortening) from the model's isokinetic torque at 60° relative to
isometric (the whole fibre–tendon dynamics at the trial's speed, tabulated over 0–400 °/s), in
flexion (lengthening) from the Pierrynowski–Morrison branch at the fibre velocity the knee
velocity imposes with a rigid tendon (the model's isokinetic solver only extends). Activation
and fatigue capacity stay the simulator's (its ``activation`` is Eq. 4.2.2.4 already).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
from scipy import optimize

from ...muscle.curves import hill_force
from ...muscle.params import QuadricepsParams, default_quadriceps
from ...muscle.quadriceps import isokinetic_torque, isometric_torque_nm, knee_moment_arm_m
from .torque_generator import recruitment_factor

__all__ = ["model_torque_nm", "subject_quadriceps", "SubjectMuscle"]

NOMINAL_OMEGA_DPS = 258.0       # the simulator's hill_omega_dps for seed 000 Fig. 5 (35 % at 240°/s)
ANGLE_GRID = np.arange(-10.0, 130.0001, 0.25)
VELOCITY_GRID = np.array([0.0, 2, 5, 10, 20, 30, 45, 60, 90, 120, 160, 200, 240, 300, 400])


def _seed(p) -> int:
    key = f"{p.subject}|{p.peak_torque_nm:.12g}|{p.peak_angle_deg:.12g}|{p.hill_omega_dps:.12g}"
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")


def _peak_angle(params: QuadricepsParams) -> float:
    """Angle of the isometric torque maximum (parabola through the best 1° grid point)."""
    ang = np.arange(0.0, 121.0, 1.0)
    t = isometric_torque_nm(params, ang)
    k = int(np.clip(np.argmax(t), 1, ang.size - 2))
    y0, y1, y2 = t[k - 1], t[k], t[k + 1]
    den = y0 - 2 * y1 + y2
    return float(ang[k] + (0.5 * (y0 - y2) / den if den < 0 else 0.0))


def subject_quadriceps(p) -> QuadricepsParams:
    """The model quadriceps of a simulated Biodex subject (module docstring)."""
    rng = np.random.default_rng(_seed(p))
    base = default_quadriceps()
    lv = base.vastus.tendon_slack_length_m * rng.uniform(0.97, 1.03)
    lr = base.rectus.tendon_slack_length_m * rng.uniform(0.97, 1.03)
    hill = replace(base.hill, a_rel=float(p.hill_a),
                   b_rel_per_s=base.hill.b_rel_per_s * float(p.hill_omega_dps) / NOMINAL_OMEGA_DPS)
    q = replace(base, hill=hill)

    def off(delta):      # longer tendons (delta > 0) move the peak to larger flexion
        return _peak_angle(q.with_slack_lengths(lv + delta, lr + delta)) - float(p.peak_angle_deg)

    lo, hi = -0.012, 0.012
    if off(lo) * off(hi) < 0:
        delta = optimize.brentq(off, lo, hi, xtol=1e-7)
    else:                                   # target outside reach: nearest end
        delta = lo if abs(off(lo)) < abs(off(hi)) else hi
    q = q.with_slack_lengths(lv + delta, lr + delta)
    peak = float(isometric_torque_nm(q, _peak_angle(q)))
    for _ in range(3):                      # torque ∝ strength up to tendon stretch: refine
        q = q.with_strength(q.strength_n * float(p.peak_torque_nm) / peak)
        peak = float(isometric_torque_nm(q, _peak_angle(q)))
    return q


class SubjectMuscle:
    """Tabulated T_iso(knee) and f_v(velocity) of one subject's model quadriceps."""

    def __init__(self, p):
        self.params = q = subject_quadriceps(p)
        self.iso_nm = isometric_torque_nm(q, ANGLE_GRID)
        iso60 = float(isometric_torque_nm(q, 60.0))
        moving = VELOCITY_GRID[VELOCITY_GRID > 0]
        ratio = isokinetic_torque(q, moving, start_deg=90.0, read_deg=60.0) / iso60
        self.fv_ext = np.concatenate([[1.0], np.maximum(ratio, 0.0)])
        # lengthening: Pierrynowski–Morrison at the vastus fibre velocity of a rigid tendon
        m = q.vastus
        self._arm60 = float(knee_moment_arm_m(60.0, q.moment_arm))
        self._vastus = m
        self._hill = q.hill

    def fv(self, ext_velocity_dps) -> np.ndarray:
        w = np.asarray(ext_velocity_dps, dtype=float)
        ext = np.interp(np.maximum(w, 0.0), VELOCITY_GRID, self.fv_ext)
        m = self._vastus
        v_fibre = np.maximum(-w, 0.0) * math.pi / 180.0 * self._arm60 / math.cos(m.pennation_rad)
        ecc = hill_force(v_fibre, 1.0, 1.0, 1.0, m.optimal_fibre_length_m, self._hill)
        return np.where(w >= 0.0, ext, ecc)

    def isometric(self, knee_deg) -> np.ndarray:
        return np.interp(np.asarray(knee_deg, dtype=float), ANGLE_GRID, self.iso_nm)


@lru_cache(maxsize=64)
def _muscle(p) -> SubjectMuscle:
    return SubjectMuscle(p)


def model_torque_nm(activation, knee_deg, ext_velocity_dps, current_ma, capacity, p) -> np.ndarray:
    """Stimulated quadriceps torque (N·m, extension +) from the bundled muscle model; the same
    signature as :func:`pipeline.simulate.biodex.muscle_torque_nm`."""
    m = _muscle(p)
    return (np.asarray(activation) * m.isometric(knee_deg) * m.fv(ext_velocity_dps)
            * recruitment_factor(current_ma, p) * np.asarray(capacity))
