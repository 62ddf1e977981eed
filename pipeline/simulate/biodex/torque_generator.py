"""The stimulated quadriceps: activation (003 Eq. 4.2.2.4) and the parametric torque generator.

:func:`muscle_torque_nm` is the replaceable generator (``torque_model``); the default is the
bundled muscle model, :func:`.model_torque.model_torque_nm`, which uses :func:`recruitment_factor`
from here.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .leg import BiodexSubject

__all__ = ["torque_angle_factor", "torque_velocity_factor", "recruitment_factor",
           "muscle_torque_nm", "TorqueModel", "activation"]


def torque_angle_factor(knee_deg, p: BiodexSubject) -> np.ndarray:
    """Near-parabolic torque–angle curve peaking in mid range (seed 000 §4, Fig. 3)."""
    x = (np.asarray(knee_deg, dtype=float) - p.peak_angle_deg) / p.torque_angle_width_deg
    return np.maximum(p.torque_angle_floor, 1.0 - x**2)


def torque_velocity_factor(ext_velocity_dps, p: BiodexSubject) -> np.ndarray:
    """Hill's hyperbola ``(F+a)(v+b) = (F0+a) b`` in knee terms (seed 000 Eq. 6, a = 0.35 F0).

    Concentric (extending, w > 0): ``F/F0 = (1+a)/(1 + w/w_b) - a``; w_b ≈ 258 °/s gives the 35 %
    at 240 °/s of seed 000 Fig. 5. Eccentric (w < 0): rises to ``eccentric_max`` with twice the
    concentric slope at zero (a common Hill-type extension; the seeds measured no eccentric work).
    """
    w = np.asarray(ext_velocity_dps, dtype=float)
    conc = (1.0 + p.hill_a) / (1.0 + np.maximum(w, 0.0) / p.hill_omega_dps) - p.hill_a
    k = 2.0 * (1.0 + p.hill_a) / ((p.eccentric_max - 1.0) * p.hill_omega_dps)
    ecc = 1.0 + (p.eccentric_max - 1.0) * (1.0 - np.exp(-k * np.maximum(-w, 0.0)))
    return np.where(w >= 0.0, np.maximum(conc, 0.0), ecc)


def recruitment_factor(current_ma, p: BiodexSubject) -> np.ndarray:
    """Torque relative to that at the reference current: linear above threshold (003 §4.3.4)."""
    i = np.asarray(current_ma, dtype=float)
    return np.maximum(i - p.threshold_current_ma, 0.0) / (p.reference_current_ma
                                                          - p.threshold_current_ma)


def muscle_torque_nm(activation, knee_deg, ext_velocity_dps, current_ma, capacity,
                     p: BiodexSubject) -> np.ndarray:
    """The stimulated quadriceps' knee-extension torque (the replaceable torque generator).

    ``activation`` (0–1, Eq. 4.2.2.4) × peak torque × torque–angle × torque–velocity ×
    recruitment(current) × fatigue capacity. Any function with this signature can be passed as
    ``torque_model`` to :func:`simulate_trial` (e.g. the bundled Hill muscle model later).
    """
    return (np.asarray(activation) * p.peak_torque_nm * torque_angle_factor(knee_deg, p)
            * torque_velocity_factor(ext_velocity_dps, p) * recruitment_factor(current_ma, p)
            * np.asarray(capacity))


TorqueModel = Callable[..., np.ndarray]


def activation(t_s, onsets_s, offsets_s, rise_delays_s, fall_delays_s, tau_rise_s: float,
               tau_fall_s: float) -> np.ndarray:
    """Exact solution of 003 Eq. 4.2.2.4 (a_min = 0) for a sequence of stimulation trains.

    Train i drives activation toward 1 from ``onset + rise delay`` to ``offset + fall delay``
    (offset = the last pulse) with time constant ``tau_rise``, then it decays with ``tau_fall``.
    Trains must be in time order; activation is 0 before the first.
    """
    t = np.asarray(t_s, dtype=float)
    a = np.zeros_like(t)
    a_start = 0.0
    n = len(onsets_s)
    for i in range(n):
        s = onsets_s[i] + rise_delays_s[i]
        e = max(offsets_s[i] + fall_delays_s[i], s)
        nxt = onsets_s[i + 1] + rise_delays_s[i + 1] if i + 1 < n else np.inf
        up = (t >= s) & (t < e)
        a[up] = 1.0 - (1.0 - a_start) * np.exp(-(t[up] - s) / tau_rise_s)
        a_end = 1.0 - (1.0 - a_start) * np.exp(-(e - s) / tau_rise_s)
        down = (t >= e) & (t < nxt)
        a[down] = a_end * np.exp(-(t[down] - e) / tau_fall_s)
        a_start = a_end * np.exp(-(nxt - e) / tau_fall_s) if np.isfinite(nxt) else 0.0
    return a
