"""Step 3 of the cycling stage: Computer 1's crank at Computer 2's samples, and each leg's signals.

Seed 003 §4.4.4: cubic splines of Computer 1's angle and velocity evaluated at Computer 2's
corrected sample times; per leg the pedal angle (gap found and filled, hum notched:
:mod:`.pedal`), the pedal forces (spikes removed, mains notched, zero-lag Butterworth low-pass
``filter.*``: :func:`filter_force`), Fx, Fy (Eq. 4.4.4.1–2) and gross crank torque
(Eq. 4.2.3.9). :func:`merge_trial` runs it with the study's settings; :func:`signals_qa` checks it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np
import pandas as pd

from ..qa import check, where
from ..signal import (ResidualAnalysis, butterworth_zero_lag, despike, hum_amplitudes,
                      remove_mains, residual_analysis)
from ..study import Settings
from . import kinetics as kin
from . import sync
from .pedal import PedalAngle, absolute_pedal_deg, prepare_pedals
from .results import (FORCE_CHANNELS, SIDES, STAGE_NAME, ChannelFilter, LoadedTrial,
                      MergedSignals, Side, SideSignals, TrialState, TrialSync)

__all__ = ["clean_force", "filter_force", "force_residuals", "merge_signals", "merge_trial",
           "signals_qa"]


def clean_force(x: np.ndarray, *, fs_hz: float, spike_threshold_mad: float,
                mains_hz: float) -> tuple[np.ndarray, int, float]:
    """One pedal-force channel despiked and mains-notched, before any low-pass.

    Returns the cleaned channel, its number of spike samples and its hum amplitude before the
    notch [N] (measured after the spikes are removed).
    """
    cleaned, (n_spikes,), (hum,) = _clean_forces([x], fs_hz=fs_hz,
                                                 spike_threshold_mad=spike_threshold_mad,
                                                 mains_hz=mains_hz)
    return cleaned[0], n_spikes, hum


def _clean_forces(channels: list[np.ndarray], *, fs_hz: float, spike_threshold_mad: float,
                  mains_hz: float) -> tuple[list[np.ndarray], list[int], list[float]]:
    """:func:`clean_force` of each channel: the cleaned channels, spike counts and hums.

    Channels of one length (a trial's) are measured and notched together, one row each: the
    filters treat each row of a 2-D array exactly as they treat one channel, so the result is
    the same as channel by channel.
    """
    despiked = [despike(x, spike_threshold_mad) for x in channels]
    if len({np.shape(x) for x, _ in despiked}) != 1:
        parts = [_clean_forces([x], fs_hz=fs_hz, spike_threshold_mad=spike_threshold_mad,
                               mains_hz=mains_hz) for x in channels]
        return [c[0] for c, _, _ in parts], [n[0] for _, n, _ in parts], [h[0] for *_, h in parts]
    x = np.stack([d for d, _ in despiked])
    return (list(remove_mains(x, fs_hz, mains_hz)), [n for _, n in despiked],
            hum_amplitudes(x, fs_hz, mains_hz).tolist())


def force_residuals(x: np.ndarray, *, fs_hz: float, order: int) -> ResidualAnalysis:
    """Residual analysis (Winter 1990) of a cleaned force channel (:func:`clean_force`).

    Over cut-offs from 1 Hz to min(40 Hz, 0.4·fs) in 0.5 Hz steps, with the low-pass's ``order``.
    """
    return residual_analysis(x, fs_hz, np.arange(1.0, min(40.0, 0.4 * fs_hz) + 1e-9, 0.5), order)


def filter_force(x: np.ndarray, *, fs_hz: float, spike_threshold_mad: float, mains_hz: float,
                 cutoff_hz: float | str, order: int) -> tuple[np.ndarray, ChannelFilter]:
    """One pedal-force channel despiked, its hum measured and notched, then low-passed.

    ``cutoff_hz = "residual"`` chooses the cut-off by residual analysis (Winter 1990:
    :func:`force_residuals`; 10 Hz where it finds none).
    """
    (filtered,), (found,) = _filter_forces([x], fs_hz=fs_hz,
                                           spike_threshold_mad=spike_threshold_mad,
                                           mains_hz=mains_hz, cutoff_hz=cutoff_hz, order=order)
    return filtered, found


def _filter_forces(channels: list[np.ndarray], *, fs_hz: float, spike_threshold_mad: float,
                   mains_hz: float, cutoff_hz: float | str,
                   order: int) -> tuple[list[np.ndarray], list[ChannelFilter]]:
    """:func:`filter_force` of each channel.

    Cleaned as :func:`_clean_forces` cleans them; with a fixed cut-off the low-pass too takes
    channels of one length together, one row each.
    """
    cleaned, spikes, hums = _clean_forces(channels, fs_hz=fs_hz,
                                          spike_threshold_mad=spike_threshold_mad,
                                          mains_hz=mains_hz)
    if cutoff_hz == "residual":
        cutoffs = [force_residuals(x, fs_hz=fs_hz, order=order).cutoff_hz for x in cleaned]
        cutoffs = [c if np.isfinite(c) else 10.0 for c in cutoffs]
        filtered = [butterworth_zero_lag(x, fs_hz, c, order) for x, c in zip(cleaned, cutoffs)]
    elif len({x.shape for x in cleaned}) == 1:
        cutoffs = [float(cutoff_hz)] * len(cleaned)
        filtered = list(butterworth_zero_lag(np.stack(cleaned), fs_hz, float(cutoff_hz), order))
    else:
        cutoffs = [float(cutoff_hz)] * len(cleaned)
        filtered = [butterworth_zero_lag(x, fs_hz, float(cutoff_hz), order) for x in cleaned]
    return filtered, [ChannelFilter(n, hum, c) for n, hum, c in zip(spikes, hums, cutoffs)]


def _side_signals(side: Side, pedal: PedalAngle, forces: Mapping[str, np.ndarray],
                  crank: np.ndarray, *, crank_m: float) -> SideSignals:
    """One leg's pedal forces (Eq. 4.4.4.1–2) and gross torque (Eq. 4.2.3.9).

    From its pedal angle (:func:`.pedal.prepare_pedal`).
    """
    phi = crank + side.phase_deg
    p_abs = absolute_pedal_deg(pedal.beta_deg, phi)
    fx, fy = kin.pedal_forces(forces[side.shear], forces[side.normal], p_abs)
    return SideSignals(pedal, p_abs, fx, fy, kin.crank_torque(fx, fy, phi, crank_m))


def merge_signals(trial: LoadedTrial, synced: TrialSync, *, crank_m: float, velocity_source: str,
                  pedal_gap_deg: float, mains_hz: float, spike_threshold_mad: float,
                  cutoff_hz: float | str, filter_order: int) -> MergedSignals:
    """Computer 1's crank at Computer 2's samples (§4.4.4 resampling) and both legs' signals."""
    a, c1 = synced.alignment, trial.c1
    t1 = sync.c2_to_c1(trial.time_s, a.offset_s, synced.drift, a.t_ref_s)
    inside = (t1 >= c1.time_s[0]) & (t1 <= c1.time_s[-1])
    crank = np.full(t1.size, np.nan)
    crank[inside] = c1.angle_spline(t1[inside])
    omega = np.full(t1.size, np.nan)
    if velocity_source == "angle":
        omega[inside] = c1.angle_spline.derivative()(t1[inside])
    else:
        omega[inside] = c1.velocity_spline(t1[inside])
    erg = np.full(t1.size, np.nan)
    erg[inside] = c1.velocity_spline(t1[inside])
    in_stall = np.zeros(t1.size, dtype=bool)
    for lo, hi in c1.stall_spans_s:
        in_stall |= (t1 > lo) & (t1 < hi)
    filtered, found = _filter_forces(
        [trial.channels[ch] for ch in FORCE_CHANNELS], fs_hz=trial.fs_hz,
        spike_threshold_mad=spike_threshold_mad, mains_hz=mains_hz, cutoff_hz=cutoff_hz,
        order=filter_order)
    forces, filters = dict(zip(FORCE_CHANNELS, filtered)), dict(zip(FORCE_CHANNELS, found))
    pedals = prepare_pedals([trial.channels[side.pedal] for side in SIDES], pedal_gap_deg,
                            trial.fs_hz, mains_hz)
    right, left = (_side_signals(side, pedal, forces, crank, crank_m=crank_m)
                   for side, pedal in zip(SIDES, pedals))
    return MergedSignals(trial.time_s, t1, crank, omega, erg, in_stall, trial.stim, right, left,
                         filters)


def signals_qa(row: pd.Series, signals: MergedSignals, *, fs_hz: float, hum_threshold_n: float,
               mains_hz: float) -> list[dict]:
    """QA of the merged signals: potentiometer gaps against revolutions, hum and spikes."""
    qa = []
    at = where(row, STAGE_NAME)
    crank, omega = signals.crank_deg, signals.omega_dps
    has_crank = bool(np.isfinite(crank).any())
    revs = np.nanmax(crank) / 360.0 - np.nanmin(crank) / 360.0 if has_crank else 0.0
    expected = (signals.time_c2_s.size / fs_hz * np.nanmedian(omega) / 360.0
                if has_crank else 0.0)
    for side in SIDES:
        n_gaps = signals.side(side).pedal.n_gaps
        if has_crank and abs(n_gaps - expected) > 2:
            qa.append(check(
                at, f"pedal_gap_{side.suffix}", "warn", value=float(n_gaps),
                limit=float(round(expected)),
                message=f"pedal_{side.suffix}: {n_gaps} potentiometer gaps found where about "
                        f"{expected:.0f} revolutions were recorded ({revs:.1f} with crank)"))
    for ch, found in signals.filters.items():
        if found.hum_n > hum_threshold_n:
            qa.append(check(at, f"mains_hum_{ch}", "warn", value=found.hum_n,
                            limit=hum_threshold_n,
                            message=f"{mains_hz:g} Hz hum of {found.hum_n:.2f} N on {ch}, "
                                    "removed by a notch filter"))
        if found.n_spikes:
            qa.append(check(at, f"spikes_{ch}", "warn",
                            value=float(found.n_spikes), limit=0.0,
                            message=f"{found.n_spikes} spike sample(s) on {ch} replaced by "
                                    "interpolation"))
    return qa


def merge_trial(state: TrialState, settings: Settings, crank_m: float) -> TrialState:
    """Step 3 of one synchronised trial (:func:`merge_signals`, :func:`signals_qa`)."""
    cs, fset = settings.cycling, settings.filter
    signals = merge_signals(state.loaded, state.sync, crank_m=crank_m,
                            velocity_source=cs.velocity_source, pedal_gap_deg=cs.pedal_gap_deg,
                            mains_hz=fset.mains_hz, spike_threshold_mad=fset.spike_threshold_mad,
                            cutoff_hz=fset.cutoff_hz, filter_order=fset.order)
    qa = signals_qa(state.row, signals, fs_hz=state.loaded.fs_hz,
                    hum_threshold_n=fset.hum_threshold_n, mains_hz=fset.mains_hz)
    return replace(state, signals=signals).with_qa(qa)

