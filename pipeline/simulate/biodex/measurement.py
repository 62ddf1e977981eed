"""Calibration, day conditions and measurement: transducers, noise, hum, spikes, A/D counts."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..common import CalibrationTable, Transducer, values_to_counts
from .constants import REFERENCE_ANGLE_DEG
from .trial import TrialPlan, TrialSignals

__all__ = ["TORQUE_KNOWNS_NM", "ANGLE_KNOWNS_DEG", "CURRENT_KNOWNS_MA", "VOLTAGE_KNOWNS_V",
           "r_squared", "SessionCalibration", "draw_calibration", "SessionDay", "draw_day",
           "scale_noise", "measure"]


TORQUE_KNOWNS_NM = (0.0, 20.4, 40.8, 61.2, 81.6)      # hanging weights (003 §4.3.3, App. 3.1)
ANGLE_KNOWNS_DEG = (0.0, 30.0, 60.0, 90.0)            # arm positions
CURRENT_KNOWNS_MA = (0.0, 50.0, 100.0, 150.0)
VOLTAGE_KNOWNS_V = (0.0, 50.0, 100.0, 150.0)


def r_squared(known, reading) -> float:
    """R² of the least-squares line of known on reading (what the calibration reader reports)."""
    return float(np.corrcoef(np.asarray(reading, float), np.asarray(known, float))[0, 1] ** 2)


@dataclass(frozen=True)
class SessionCalibration:
    """The true transducers of one session and the calibration rows logged for them."""

    torque: Transducer
    angle: Transducer
    current: Transducer
    voltage: Transducer
    arm_offset_deg: float          # calibrated arm angle minus anatomical knee angle
    anatomical_reading_v: float
    poor: bool
    table: CalibrationTable

    def r2(self, channel: str) -> float:
        rows = [(k, r) for c, k, r in self.table.rows if c == channel]
        return r_squared([k for k, _ in rows], [r for _, r in rows])


def draw_calibration(rng: np.random.Generator, poor: bool = False) -> SessionCalibration:
    """Gains near the lab's (19.7 N·m/V, 19.8 °/V with offset, 50 mA/V) with per-session spread.

    Normal sessions log readings with 2 mV (torque, angle) / 1 mV reading noise (R² > 0.99999).
    A ``poor`` session has one hanging-weight reading 0.15 V off (a swinging weight), enough for
    R² < 0.999 (checked; the error grows until it is).
    """
    torque = Transducer(19.7 * (1 + rng.normal(0, 0.01)), rng.normal(0.0, 0.3))
    angle = Transducer(19.8 * (1 + rng.normal(0, 0.005)), rng.uniform(70.0, 85.0))
    current = Transducer(50.0 * (1 + rng.normal(0, 0.005)), rng.normal(0.0, 0.2))
    voltage = Transducer(25.0 * (1 + rng.normal(0, 0.005)), rng.normal(0.0, 0.2))
    table = CalibrationTable()
    table.add("torque", torque, TORQUE_KNOWNS_NM, rng, 0.002)
    if poor:
        base = list(table.rows)
        bad = 2 + int(rng.integers(0, 3))   # one of the three loaded readings
        error = 0.15
        while True:
            rows = list(base)
            c, k, r = rows[bad]
            rows[bad] = (c, k, round(r + error, 3))
            if r_squared([x[1] for x in rows], [x[2] for x in rows]) < 0.999:
                break
            error *= 1.25
        table.rows = rows
    table.add("angle", angle, ANGLE_KNOWNS_DEG, rng, 0.002)
    table.add("current", current, CURRENT_KNOWNS_MA, rng, 0.001)
    table.add("voltage", voltage, VOLTAGE_KNOWNS_V, rng, 0.001)
    # Goniometer check at 60° (003 §4.3.3): the arm reads 60 + offset; the offset is defined by
    # the logged (rounded) reading so that the lab's rule gives the true anatomical angle exactly.
    reading = round(float(angle.to_reading(REFERENCE_ANGLE_DEG + rng.normal(0.0, 2.5))), 3)
    table.add_row("anatomical", REFERENCE_ANGLE_DEG, reading)
    offset = angle.slope * reading + angle.intercept - REFERENCE_ANGLE_DEG
    return SessionCalibration(torque, angle, current, voltage, offset, reading, poor, table)


@dataclass(frozen=True)
class SessionDay:
    """Noise conditions of one laboratory day (003 §4.3.6 note 2: mains hum on a few days)."""

    hum: bool
    hum_amplitude_nm: float
    hum_amplitude_deg: float
    hum_hz: float
    torque_noise_nm: float
    angle_noise_deg: float = 0.03
    current_noise_ma: float = 0.05
    voltage_noise_v: float = 0.05
    spike_probability: float = 0.1


def draw_day(rng: np.random.Generator, hum: bool | None = None) -> SessionDay:
    hum = bool(rng.random() < 0.25) if hum is None else hum
    amp_nm, amp_deg = rng.uniform(0.3, 0.8), rng.uniform(0.1, 0.3)
    return SessionDay(hum=hum, hum_amplitude_nm=amp_nm if hum else 0.0,
                      hum_amplitude_deg=amp_deg if hum else 0.0,
                      hum_hz=50.0 + rng.normal(0.0, 0.02),
                      torque_noise_nm=rng.uniform(0.08, 0.12))


def scale_noise(day: SessionDay, factor: float) -> SessionDay:
    """The day with its white-noise SDs multiplied by ``factor`` (hum and spikes unchanged)."""
    return replace(day, torque_noise_nm=day.torque_noise_nm * factor,
                   angle_noise_deg=day.angle_noise_deg * factor,
                   current_noise_ma=day.current_noise_ma * factor,
                   voltage_noise_v=day.voltage_noise_v * factor)


def measure(signals: TrialSignals, plan: TrialPlan, cal: SessionCalibration, day: SessionDay,
            rng: np.random.Generator) -> tuple[np.ndarray, list[dict]]:
    """Add noise, hum and the odd spike; quantise through the transducers to 12-bit counts.

    Returns the (n, 4) counts in ``CHANNELS`` order and the spikes added (sample, amplitude).
    White torque noise of SD 0.08–0.12 N·m is "noise of up to 0.2 N·m" (003 §4.3.6 note 2).
    Spikes (one single-sample torque spike in ~10 % of files) avoid ±0.3 s around every
    stimulation edge so that they exercise filtering without moving the Table 4.3.6.1 times.
    """
    n = len(signals.t_s)
    tt = plan.time0_s + signals.t_s
    torque = signals.torque_nm + rng.normal(0.0, day.torque_noise_nm, n)
    arm = signals.knee_deg + cal.arm_offset_deg + rng.normal(0.0, day.angle_noise_deg, n)
    if day.hum:
        phase = rng.uniform(0.0, 2 * np.pi, 2)
        torque += day.hum_amplitude_nm * np.sin(2 * np.pi * day.hum_hz * tt + phase[0])
        arm += day.hum_amplitude_deg * np.sin(2 * np.pi * day.hum_hz * tt + phase[1])
    spikes = []
    if rng.random() < day.spike_probability:
        edges = [x for pt in signals.pulses_s for x in (pt[0], pt[-1])]
        k = int(rng.integers(0, n))
        amp = float(rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 6.0))
        if all(abs(signals.t_s[k] - e) > 0.3 for e in edges):
            torque[k] += amp
            spikes.append(dict(sample=k, time_s=plan.time0_s + k / plan.rate_hz,
                               amplitude_nm=amp))
    current = signals.current_ma + rng.normal(0.0, day.current_noise_ma, n)
    voltage = signals.voltage_v + rng.normal(0.0, day.voltage_noise_v, n)
    counts = np.column_stack([values_to_counts(torque, cal.torque),
                              values_to_counts(current, cal.current),
                              values_to_counts(voltage, cal.voltage),
                              values_to_counts(arm, cal.angle)])
    return counts, spikes
