"""Stimulation trains (35 Hz, 003 §4.3.1) and the stimulator's sample-and-hold monitor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import PULSE_PERIOD_S, PULSE_RATE_HZ

__all__ = ["StimTrain", "sample_and_hold"]


@dataclass(frozen=True)
class StimTrain:
    """One stimulation train: pulses at 35 Hz from ``start_s`` while ``<= stop_s`` (file time).

    ``phi0`` is the fatigue level at its start; ``rise_delay_ms``/``fall_delay_ms`` the model's
    electromechanical delays for it.
    """

    start_s: float
    stop_s: float
    current_ma: float
    voltage_v: float
    phi0: float = 0.0
    rise_delay_ms: float = 40.0
    fall_delay_ms: float = 25.0
    cycle: int = -1                       # isokinetic extension it belongs to (-1: isometric)

    def pulse_times_s(self) -> np.ndarray:
        n = int(np.floor((self.stop_s - self.start_s) * PULSE_RATE_HZ + 1e-9)) + 1
        return self.start_s + np.arange(n) * PULSE_PERIOD_S

    @property
    def last_pulse_s(self) -> float:
        return float(self.pulse_times_s()[-1])


def sample_and_hold(t_s, pulse_times_s, amplitudes, droop_per_period: float = 0.02,
                    hold_s: float = PULSE_PERIOD_S) -> np.ndarray:
    """The monitor of Figure 4.3.6.1: rises to each pulse's amplitude, droops, released to 0.

    The output droops exponentially (``droop_per_period`` per 35 Hz period) and is released to 0
    when no pulse has come for ``hold_s`` (one period: the TTL pulse that would have come next).
    A pulse at time p shows from the first sample at or after p.
    """
    t = np.asarray(t_s, dtype=float)
    pulses = np.asarray(pulse_times_s, dtype=float)
    amps = np.asarray(amplitudes, dtype=float)
    if len(pulses) == 0:
        return np.zeros_like(t)
    j = np.searchsorted(pulses, t, side="right") - 1
    jj = np.clip(j, 0, None)
    dt = t - pulses[jj]
    tau = PULSE_PERIOD_S / -np.log(1.0 - droop_per_period)
    held = (j >= 0) & (dt < hold_s)
    return np.where(held, amps[jj] * np.exp(-dt / tau), 0.0)
