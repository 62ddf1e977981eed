"""The dynamometer's isokinetic motion: raised-cosine ramps, constant velocity, pauses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

__all__ = ["move_profile", "IsokineticMotion", "ramp_time_s"]


def move_profile(tau_s, distance_deg: float, speed_dps: float, ramp_s: float):
    """Position, speed, acceleration of one isokinetic move with raised-cosine ramps.

    Speed rises as ``w (1 - cos(π τ / ramp)) / 2`` over ``ramp`` seconds, holds ``w``, and falls
    symmetrically; the move lasts ``distance / w + ramp``. Returns ``(s_deg, v_dps, a_dps2)``.
    """
    tau = np.asarray(tau_s, dtype=float)
    w, r = speed_dps, ramp_s
    total = distance_deg / w + r

    def up(x):
        s = 0.5 * w * (x - r / np.pi * np.sin(np.pi * x / r))
        v = 0.5 * w * (1.0 - np.cos(np.pi * x / r))
        a = 0.5 * w * np.pi / r * np.sin(np.pi * x / r)
        return s, v, a

    s_up, v_up, a_up = up(np.clip(tau, 0.0, r))
    s_dn, v_dn, a_dn = up(np.clip(total - tau, 0.0, r))
    s_mid = 0.5 * w * r + w * (tau - r)
    s = np.select([tau < r, tau > total - r], [s_up, distance_deg - s_dn], s_mid)
    v = np.select([tau < r, tau > total - r], [v_up, v_dn], w)
    a = np.select([tau < r, tau > total - r], [a_up, -a_dn], 0.0)
    return np.clip(s, 0.0, distance_deg), v, a


@dataclass(frozen=True)
class IsokineticMotion:
    """The dynamometer's path: start flexed, ``n_cycles`` × (extend, pause, flex, pause).

    Times are file-relative seconds. The knee holds at ``flex_deg`` before ``start_s`` and after
    the last cycle.
    """

    velocity_dps: float
    flex_deg: float
    ext_deg: float
    start_s: float
    ramp_s: float
    pause_ext_s: float
    pause_flex_s: float
    n_cycles: int = 3

    @property
    def move_s(self) -> float:
        return (self.flex_deg - self.ext_deg) / self.velocity_dps + self.ramp_s

    @property
    def cycle_s(self) -> float:
        return 2 * self.move_s + self.pause_ext_s + self.pause_flex_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.n_cycles * self.cycle_s

    def extension_start_s(self, cycle: int) -> float:
        return self.start_s + cycle * self.cycle_s

    def extension_end_s(self, cycle: int) -> float:
        return self.extension_start_s(cycle) + self.move_s

    def evaluate(self, t_s):
        """Knee angle (deg), dθ/dt (°/s) and d²θ/dt² (°/s²) at file-relative times."""
        t = np.asarray(t_s, dtype=float)
        d = self.flex_deg - self.ext_deg
        rel = t - self.start_s
        inside = (rel >= 0.0) & (rel < self.n_cycles * self.cycle_s)
        tau = np.where(inside, np.mod(rel, self.cycle_s), 0.0)
        ext = tau < self.move_s
        t_flex0 = self.move_s + self.pause_ext_s
        flex = (tau >= t_flex0) & (tau < t_flex0 + self.move_s)
        s_e, v_e, a_e = move_profile(np.where(ext, tau, 0.0), d, self.velocity_dps, self.ramp_s)
        s_f, v_f, a_f = move_profile(np.where(flex, tau - t_flex0, 0.0), d, self.velocity_dps,
                                     self.ramp_s)
        knee = np.full_like(t, self.flex_deg)
        dknee = np.zeros_like(t)
        ddknee = np.zeros_like(t)
        m = inside & ext
        knee[m], dknee[m], ddknee[m] = self.flex_deg - s_e[m], -v_e[m], -a_e[m]
        m = inside & (tau >= self.move_s) & (tau < t_flex0)
        knee[m] = self.ext_deg
        m = inside & flex
        knee[m], dknee[m], ddknee[m] = self.ext_deg + s_f[m], v_f[m], a_f[m]
        return knee, dknee, ddknee

    def time_at_angle_s(self, cycle: int, knee_deg: float) -> float:
        """File-relative time the knee passes ``knee_deg`` while extending in ``cycle``."""
        d = self.flex_deg - knee_deg
        total = self.flex_deg - self.ext_deg
        if not 0.0 < d < total:
            raise ValueError(f"{knee_deg}° is outside the range of motion")
        w, r = self.velocity_dps, self.ramp_s
        if 0.5 * w * r <= d <= total - 0.5 * w * r:       # constant-velocity part: exact
            tau = r + (d - 0.5 * w * r) / w
        else:
            tau = brentq(lambda x: float(move_profile(x, total, w, r)[0]) - d, 0.0, self.move_s,
                         xtol=1e-12)
        return self.extension_start_s(cycle) + tau


def ramp_time_s(velocity_dps: float) -> float:
    """Acceleration ramp of the dynamometer: ``w/600`` s within 50–180 ms.

    Peak acceleration ``π w / (2 ramp)`` is then ~940 °/s² up to 108 °/s and ~2100 °/s² at
    240 °/s, where the ramp covers ~22° at each end (003 §4.3.7: "the Biodex machine had to slow
    before it reached the end of range"); 60° always lies in the constant-velocity part.
    """
    return float(np.clip(velocity_dps / 600.0, 0.05, 0.18))
