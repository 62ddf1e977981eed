"""One cycling trial from explicit parameters: the crank's motion, both computers' recordings, the
truth; and the two files written for it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...io import write_ads, write_c1
from ..common import ads_name
from .clocks import true_crank_angle_deg, true_crank_velocity_dps
from .computers import Packets, c1_log, c1_packets, c2_noise, c2_samples, stimulation_period
from .constants import C2_CHANNELS, C2_RATE_HZ
from .hill import HillTrial, check_muscle_model, hill_quasi_static_profile
from .optimum import steady_state_torque_profile
from .spec import TrialResult, TrialSpec, fatigue_at
from .truth import burst_table, power_revolutions, trial_truth

__all__ = ["crank_motion", "simulate_trial", "write_trial"]


def _muscle_ripple(spec: TrialSpec) -> tuple[float, float]:
    """Relative amplitude and phase (deg) of the once-per-revolution speed ripple the muscle
    drives: the first crank-angle harmonic of its steady-state torque, the speed peaking 90°
    after the torque (0 for a passive trial)."""
    if spec.muscle is None:
        return 0.0, 0.0
    level = float(fatigue_at(spec.fatigue, 0.5 * (spec.rec_start_c1_s + spec.rec_end_c1_s)))
    if check_muscle_model(spec.muscle_model) == "hill":    # a quasi-static estimate
        prof = level * hill_quasi_static_profile(spec.geometry, spec.muscle, spec.onset_deg,
                                                 spec.offset_deg)
    else:
        prof = steady_state_torque_profile(spec.geometry, spec.muscle, spec.passive_r,
                                           spec.onset_deg, spec.offset_deg, level=level,
                                           model="static")
    c1 = 2.0 * np.mean(prof * np.exp(-1j * np.deg2rad(np.arange(prof.size) * 360.0 / prof.size)))
    r1 = spec.ripple_gain_per_nm * abs(c1)
    p1 = (math.degrees(np.angle(c1)) + 90.0) % 360.0   # speed peaks 90° after the torque
    return r1, p1


def crank_motion(spec: TrialSpec) -> dict:
    """The trial's crank motion (:data:`~.clocks.CRANK_FIELDS`): ``spec.crank`` from the log's
    start, with the muscle's ripple over the stimulation period unless ``spec.crank`` gives it."""
    crank_row = {"crank_t0_c1_s": spec.rec_start_c1_s, **spec.crank}
    if "ripple1_frac" not in crank_row:
        r1, p1 = _muscle_ripple(spec)
        lo, hi = stimulation_period(spec)
        crank_row.update(ripple1_frac=float(r1), ripple1_phase_deg=float(p1),
                         ripple1_start_c1_s=float(lo), ripple1_end_c1_s=float(hi))
    return crank_row


def _hill_trial(spec: TrialSpec, crank_row: dict, packets: Packets) -> HillTrial | None:
    """The stimulated group's fibre dynamics over the trial (Hill generator), else None."""
    if spec.muscle is None or check_muscle_model(spec.muscle_model) != "hill":
        return None
    t_pk = packets.t_s
    return HillTrial(spec.geometry, spec.muscle, lambda t: true_crank_angle_deg(crank_row, t),
                     lambda t: true_crank_velocity_dps(crank_row, t), packets.on_s, packets.off_s,
                     min(float(t_pk[0]), spec.c2_start_c1_s) - 0.01,
                     max(float(t_pk[-1]), spec.c2_end_c1_s, spec.rec_end_c1_s) + 0.01)


def simulate_trial(spec: TrialSpec, rng: np.random.Generator) -> TrialResult:
    """Simulate one trial's Computer 1 packets and Computer 2 samples from explicit parameters.

    The steps draw from ``rng`` in this order: Computer 1's packets, its velocity and motor
    current noise, Computer 2's potentiometer dead band, then Computer 2's noise.
    """
    crank_row = crank_motion(spec)
    packets = c1_packets(spec, crank_row, rng)
    hill = _hill_trial(spec, crank_row, packets)
    c1_time_ms, c1_cols = c1_log(spec, crank_row, packets, hill, rng)
    c2 = c2_samples(spec, crank_row, packets, hill, rng)
    volts, counts = c2_noise(spec, c2.volts, c2.t_c2_s, rng)
    bursts = burst_table(spec, crank_row, packets)
    power = power_revolutions(spec, crank_row, packets, hill)
    truth = trial_truth(spec, crank_row, packets, c1_time_ms, c2, bursts, power)
    arrays = dict(c2.arrays, clean_volts=c2.volts)
    return TrialResult(c1_time_ms, c1_cols, c2.time0_s, counts, volts, truth, bursts,
                       power["profile"], arrays)


def write_trial(result: TrialResult, out_dir: Path, compress: bool) -> tuple[str, str]:
    """Write the trial's Computer 2 ADS file and Computer 1 log; returns their relative paths."""
    t = result.truth
    subject, session, trial = t["subject"], t["session"], t["trial"]
    file_c2 = ads_name(subject, session, trial, compress)
    file_c1 = ads_name(subject, session, trial, compress, suffix=".c1.txt")
    write_ads(Path(out_dir) / file_c2, {"subject": subject, "session": session, "trial": trial,
                                        "rate_hz": int(C2_RATE_HZ), "time0_s": float(result.c2_time0_s)},
              C2_CHANNELS, result.c2_counts, compress)
    write_c1(Path(out_dir) / file_c1, subject, trial, result.c1_time_ms, result.c1_columns, compress)
    return file_c2, file_c1
