"""Truth: the definitions of 003 Table 4.3.6.1 and §4.3.7 on the noise-free arrays.

The simulator's own implementation of the timing and 60° reference-angle definitions, kept
apart from the Biodex stage it checks (see the package docstring of :mod:`pipeline.simulate`).
"""

from __future__ import annotations

import numpy as np

from .constants import (CURRENT_LIMIT_PCT, MIN_REST_SAMPLES, PLATEAU_WINDOW_S,
                        REFERENCE_ANGLE_DEG, REFERENCE_WINDOW_DEG, REST_WINDOW_S,
                        STIM_OFF_HALF_WIDTH, TORQUE_ONSET_NM)
from .leg import BiodexSubject
from .measurement import SessionCalibration, SessionDay
from .motion import IsokineticMotion
from .trial import TrialPlan, TrialSignals

__all__ = ["stim_samples", "isometric_timing_parameters", "reference_window",
           "reference_angle_parameters", "contraction_truth", "trial_truth", "WEIGHT_FIELDS",
           "calibration_truth"]


def stim_samples(t_s: np.ndarray, pulse_times_s: np.ndarray) -> tuple[int | None, int | None]:
    """Sample indices of stimulation on (first pulse) and off (last pulse = last rise).

    The first sample at or after a pulse, as in :func:`sample_and_hold`.
    """
    if len(pulse_times_s) == 0:
        return None, None
    k_on = int(np.searchsorted(t_s, pulse_times_s[0], side="left"))
    k_off = int(np.searchsorted(t_s, pulse_times_s[-1], side="left"))
    n = len(t_s)
    return (k_on if k_on < n else None), (k_off if k_off < n else None)


def isometric_timing_parameters(torque_nm: np.ndarray, rate_hz: float, k_on: int, k_off: int,
                                k_next: int, time0_s: float = 0.0) -> dict:
    """003 Table 4.3.6.1 for one isometric contraction, on a (noise-free) net torque.

    ``k_on``/``k_off``: samples of stimulation on/off; ``k_next``: the next contraction's ``k_on``
    (or the file length). Choices where the table is not explicit: rest = mean of the ``rate``
    samples before ``k_on`` (fewer if the file starts later, at least 300); active torque = mean
    of samples ``k_on + 0.5 rate <= k < k_on + 1.5 rate``; Torque Stim Off = mean of samples
    ``k_off - 5 … k_off + 5``; "reached"/"declined to" use ``>=``/``<=``; torque on/declined are
    the first sample of the final run above/below the 0.1 N·m threshold lasting to ``k_off`` /
    ``k_next``.
    Times are ``time0 + k / rate``.
    """
    y = np.asarray(torque_nm, dtype=float)
    nan = float("nan")
    out = dict(torque_rest_nm=nan, time_torque_on_s=nan, active_torque_nm=nan, time_up50_s=nan,
               time_up95_s=nan, torque_stim_off_nm=nan, time_torque_declined_s=nan,
               time_down50_s=nan, time_down95_s=nan)
    rate = float(rate_hz)
    k0 = max(0, k_on - int(round(REST_WINDOW_S * rate)))
    p0, p1 = k_on + int(round(PLATEAU_WINDOW_S[0] * rate)), k_on + int(round(PLATEAU_WINDOW_S[1]
                                                                             * rate))
    if k_on - k0 < MIN_REST_SAMPLES or p1 > len(y) or k_off + STIM_OFF_HALF_WIDTH >= len(y):
        return out
    ts = lambda k: time0_s + k / rate  # noqa: E731
    rest = float(y[k0:k_on].mean())
    active = float(y[p0:p1].mean())
    out.update(torque_rest_nm=rest, active_torque_nm=active)
    seg = y[k_on:k_off + 1]
    below = np.flatnonzero(seg <= rest + TORQUE_ONSET_NM)
    k_t_on = k_on + (below[-1] + 1 if len(below) else 0)
    if k_t_on <= k_off:
        out["time_torque_on_s"] = ts(k_t_on)
    for frac, key in ((0.5, "time_up50_s"), (0.95, "time_up95_s")):
        hit = np.flatnonzero(seg - rest >= frac * (active - rest))
        if len(hit):
            out[key] = ts(k_on + hit[0])
    t_off = float(y[k_off - STIM_OFF_HALF_WIDTH:k_off + STIM_OFF_HALF_WIDTH + 1].mean())
    out["torque_stim_off_nm"] = t_off
    fall = y[k_off:k_next]
    above = np.flatnonzero(fall >= t_off - TORQUE_ONSET_NM)
    k_decl = k_off + (above[-1] + 1 if len(above) else 0)
    if k_decl < k_next:
        out["time_torque_declined_s"] = ts(k_decl)
    for frac, key in ((0.5, "time_down50_s"), (0.95, "time_down95_s")):
        hit = np.flatnonzero(fall <= t_off - frac * (t_off - rest))
        if len(hit):
            out[key] = ts(k_off + hit[0])
    return out


def reference_window(signals: TrialSignals, t_from_s: float, t_to_s: float) -> np.ndarray:
    """Samples in [t_from, t_to] where the knee extends through 60° ± 0.5° (003 §4.3.7)."""
    t = signals.t_s
    return np.flatnonzero((t >= t_from_s) & (t <= t_to_s) & (signals.ext_velocity_dps > 0)
                          & (np.abs(signals.knee_deg - REFERENCE_ANGLE_DEG)
                             <= REFERENCE_WINDOW_DEG))


def reference_angle_parameters(signals: TrialSignals, motion: IsokineticMotion, cycle: int,
                               k_on: int | None, k_off: int | None, rate_hz: float,
                               time0_s: float) -> dict:
    """003 §4.3.7 / seed 000 §3 quantities of one extension at the 60° reference angle."""
    t60 = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG)
    t_in = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG + REFERENCE_WINDOW_DEG)
    t_out = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG - REFERENCE_WINDOW_DEG)
    win = reference_window(signals, motion.extension_start_s(cycle), motion.extension_end_s(cycle))
    mean = lambda x: float(x[win].mean()) if len(win) else float("nan")  # noqa: E731
    out = dict(time_knee_60_s=time0_s + t60, n_window_samples=int(len(win)),
               active_torque_60_nm=mean(signals.torque_nm),
               net_torque_60_nm=mean(signals.muscle_nm),
               weight_torque_60_nm=mean(signals.weight_nm),
               passive_torque_60_nm=mean(signals.passive_nm + signals.inertial_nm),
               activation_60=mean(signals.activation))
    if k_on is None:
        out.update(stim_lead_ms=float("nan"), stim_on_through_window=False, lead_ge_100ms=False,
                   lead_ge_300ms=False)
        return out
    on_s = k_on / rate_hz
    off_s = (k_off if k_off is not None else len(signals.t_s)) / rate_hz
    lead_ms = (t60 - on_s) * 1e3
    through = bool(on_s <= t_in and off_s >= t_out)
    out.update(stim_lead_ms=lead_ms, stim_on_through_window=through,
               lead_ge_100ms=bool(through and lead_ms >= 100.0),
               lead_ge_300ms=bool(through and lead_ms >= 300.0))
    return out


def contraction_truth(plan: TrialPlan, signals: TrialSignals, subject: str) -> list[dict]:
    """One row per stimulation train touching the file (``biodex_contractions``)."""
    rows = []
    t = signals.t_s
    rate = plan.rate_hz
    trains = sorted(plan.trains, key=lambda tr: tr.start_s)
    ks = [stim_samples(t, pt) for pt in signals.pulses_s]
    n = len(t)
    for i, (tr, (k_on, k_off)) in enumerate(zip(trains, ks)):
        pulses = signals.pulses_s[i]
        starts_in = tr.start_s >= 0.0 and k_on is not None
        ends_in = k_off is not None and 0.0 <= pulses[-1] <= t[-1]
        k_next = next((k for k, _ in ks[i + 1:] if k is not None), n)
        isometric = plan.motion is None
        complete = bool(starts_in and ends_in and k_on >= MIN_REST_SAMPLES
                        and k_off + int(rate) <= k_next)
        knee_on = float(np.interp(max(tr.start_s, 0.0), t, signals.knee_deg))
        held = (k_on is not None) and starts_in
        row = dict(subject=subject, session=plan.session, trial=plan.trial, contraction=i + 1,
                   angle_deg=plan.angle_deg if isometric else float("nan"),
                   velocity_dps=plan.velocity_dps, knee_angle_deg=knee_on,
                   cycle=tr.cycle + 1 if tr.cycle >= 0 else 0,
                   starts_in_file=bool(starts_in), ends_in_file=bool(ends_in), complete=complete,
                   first_pulse_s=plan.time0_s + tr.start_s,
                   last_pulse_s=plan.time0_s + tr.last_pulse_s,
                   stim_on_s=plan.time0_s + k_on / rate if held else float("nan"),
                   stim_off_s=plan.time0_s + k_off / rate if ends_in else float("nan"),
                   n_pulses=int(len(pulses)),
                   current_ma=float(np.mean(signals.pulse_amplitudes_ma[i])),
                   monitor_current_ma=(float(signals.current_ma[k_on:k_off + 1].mean())
                                       if held and ends_in else float("nan")),
                   voltage_v=tr.voltage_v, rise_delay_ms=tr.rise_delay_ms,
                   fall_delay_ms=tr.fall_delay_ms, fatigue_phi=tr.phi0,
                   capacity=float(np.interp(max(tr.start_s, 0.0), t, signals.capacity)))
        timing = dict.fromkeys(["torque_rest_nm", "time_torque_on_s", "active_torque_nm",
                                "time_up50_s", "time_up95_s", "torque_stim_off_nm",
                                "time_torque_declined_s", "time_down50_s", "time_down95_s"],
                               float("nan"))
        if isometric and complete:
            timing = isometric_timing_parameters(signals.torque_nm, rate, k_on, k_off, k_next,
                                                 plan.time0_s)
        row.update(timing)
        # Table 4.3.6.2: Nett = Active - Weight, "weight" being the passive leg's static torque.
        row["weight_torque_nm"] = (float((signals.weight_nm + signals.passive_nm)[0])
                                   if isometric else float("nan"))
        row["net_torque_nm"] = row["active_torque_nm"] - row["weight_torque_nm"]
        row["muscle_plateau_nm"] = (float(signals.muscle_nm[k_on + int(0.5 * rate):
                                                          k_on + int(1.5 * rate)].mean())
                                    if isometric and complete else float("nan"))
        ref = dict(time_knee_60_s=float("nan"), stim_lead_ms=float("nan"),
                   stim_on_through_window=False, lead_ge_100ms=False, lead_ge_300ms=False,
                   active_torque_60_nm=float("nan"), net_torque_60_nm=float("nan"),
                   weight_torque_60_nm=float("nan"), passive_torque_60_nm=float("nan"),
                   activation_60=float("nan"), n_window_samples=0)
        if not isometric and tr.cycle >= 0:
            ref = reference_angle_parameters(signals, plan.motion, tr.cycle,
                                             k_on if held else None, k_off, rate, plan.time0_s)
        row.update(ref)
        rows.append(row)
    return rows


def trial_truth(plan: TrialPlan, signals: TrialSignals, p: BiodexSubject, day: SessionDay,
                spikes: list) -> dict:
    """One ``biodex_trials`` row."""
    nan = float("nan")
    m = plan.motion
    row = dict(subject=p.subject, session=plan.session, trial=plan.trial, active=int(plan.active),
               motion="isometric" if m is None else "isokinetic",
               angle_deg=plan.angle_deg if plan.angle_deg is not None else nan,
               knee_angle_deg=plan.knee_deg if m is None else nan,
               velocity_dps=plan.velocity_dps,
               time_min=plan.time_min if plan.time_min is not None else nan,
               rate_hz=plan.rate_hz, n_samples=plan.n_samples, time0_s=plan.time0_s,
               duration_s=plan.duration_s,
               n_contractions=sum(1 for tr in plan.trains if tr.start_s >= 0.0),
               current_ma=plan.current_ma, voltage_v=plan.voltage_v,
               reference_current_ma=p.reference_current_ma,
               current_deviation_pct=plan.deviation_pct,
               beyond_limit=bool(plan.active and abs(plan.deviation_pct) > CURRENT_LIMIT_PCT),
               hum=day.hum, hum_amplitude_nm=day.hum_amplitude_nm,
               hum_amplitude_deg=day.hum_amplitude_deg, torque_noise_nm=day.torque_noise_nm,
               n_spikes=len(spikes),
               flex_deg=m.flex_deg if m else nan, ext_deg=m.ext_deg if m else nan,
               ramp_s=m.ramp_s if m else nan,
               weight_torque_nm=float(signals.weight_nm[0]) if m is None else nan,
               passive_torque_nm=float(signals.passive_nm[0]) if m is None else nan,
               weight_torque_60_nm=nan, passive_torque_60_nm=nan, torque_60_nm=nan)
    if m is not None:
        win = np.concatenate([reference_window(signals, m.extension_start_s(c),
                                               m.extension_end_s(c)) for c in range(m.n_cycles)])
        row.update(weight_torque_60_nm=float(signals.weight_nm[win].mean()),
                   passive_torque_60_nm=float((signals.passive_nm + signals.inertial_nm)[win]
                                              .mean()),
                   torque_60_nm=float(signals.torque_nm[win].mean()))
    return row


WEIGHT_FIELDS = ("weight_a_nm", "weight_b_nm", "leg_mass_kg", "leg_com_m", "arm_moment_nm",
                 "inertia_kgm2", "elastic_ext_nm", "elastic_ext_deg", "elastic_ext_scale_deg",
                 "elastic_flex_nm", "elastic_flex_deg", "elastic_flex_scale_deg",
                 "viscous_nm_per_dps", "viscous_cubic_nm_per_dps3", "friction_nm",
                 "friction_scale_dps")


def calibration_truth(subject: str, session: str, cal: SessionCalibration,
                      day: SessionDay) -> dict:
    return dict(subject=subject, session=session,
                torque_slope_nm_per_v=cal.torque.slope, torque_intercept_nm=cal.torque.intercept,
                angle_slope_deg_per_v=cal.angle.slope, angle_intercept_deg=cal.angle.intercept,
                current_slope_ma_per_v=cal.current.slope,
                current_intercept_ma=cal.current.intercept,
                voltage_slope_v_per_v=cal.voltage.slope, voltage_intercept_v=cal.voltage.intercept,
                anatomical_reading_v=cal.anatomical_reading_v, arm_offset_deg=cal.arm_offset_deg,
                torque_r2=cal.r2("torque"), angle_r2=cal.r2("angle"),
                current_r2=cal.r2("current"), voltage_r2=cal.r2("voltage"),
                poor_calibration=cal.poor, hum=day.hum, hum_amplitude_nm=day.hum_amplitude_nm,
                hum_amplitude_deg=day.hum_amplitude_deg, hum_hz=day.hum_hz,
                torque_noise_nm=day.torque_noise_nm, angle_noise_deg=day.angle_noise_deg)
