"""Fatigue of the stimulated quadriceps: driven by stimulation time, recovering in rest."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .leg import BiodexSubject

__all__ = ["FatigueState", "capacity"]


@dataclass
class FatigueState:
    """Fatigue level φ (0 fresh, → 1): rises with stimulation, recovers in rest.

    During stimulation ``dφ/dt = (1-φ)/τ_fatigue``; at rest ``dφ/dt = -φ/τ_recovery``; the muscle's
    capacity is ``1 - depth·φ``. τ_fatigue ≈ 100–160 s of stimulation and depth 0.55–0.7 give
    50–70 % of the initial torque after the 5-min protocol (150 s of stimulation).
    """

    p: BiodexSubject
    phi: float = 0.0
    time_s: float = -np.inf

    def rest_until(self, time_s: float) -> None:
        if np.isfinite(self.time_s) and time_s > self.time_s:
            self.phi *= np.exp(-(time_s - self.time_s) / self.p.recovery_tau_s)
        self.time_s = max(self.time_s, time_s)

    def stimulate(self, start_s: float, stop_s: float) -> float:
        """Advance through one train; return φ at its start."""
        self.rest_until(start_s)
        phi0 = self.phi
        self.phi = 1.0 - (1.0 - phi0) * np.exp(-(stop_s - start_s) / self.p.fatigue_tau_s)
        self.time_s = stop_s
        return phi0


def capacity(t_s, onsets_s, offsets_s, phi0, p: BiodexSubject) -> np.ndarray:
    """Fatigue capacity ``1 - depth·φ(t)`` within a file, from each train's starting φ."""
    t = np.asarray(t_s, dtype=float)
    phi = np.full_like(t, phi0[0] if len(phi0) else 0.0)
    for i in range(len(onsets_s)):
        nxt = onsets_s[i + 1] if i + 1 < len(onsets_s) else np.inf
        on = (t >= onsets_s[i]) & (t <= offsets_s[i])
        phi[on] = 1.0 - (1.0 - phi0[i]) * np.exp(-(t[on] - onsets_s[i]) / p.fatigue_tau_s)
        phi_end = 1.0 - (1.0 - phi0[i]) * np.exp(-(offsets_s[i] - onsets_s[i]) / p.fatigue_tau_s)
        rest = (t > offsets_s[i]) & (t < nxt)
        phi[rest] = phi_end * np.exp(-(t[rest] - offsets_s[i]) / p.recovery_tau_s)
    return 1.0 - p.fatigue_depth * phi
