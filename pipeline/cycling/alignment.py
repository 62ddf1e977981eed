"""Steps 1–2 of the cycling stage: a trial's recordings and alignments, then the session clock.

Seed 003 §4.4.4 (the two computers; the synchronisation goes beyond the thesis: :mod:`.sync`).
Step 1, per trial: :func:`load_trial` (Computer 1's crank made cumulative, Computer 2's channels)
and :func:`find_alignments` (switch crossings and edges, every whole-revolution alignment and the
one the stimulation flag singles out); :func:`start_trial` runs both with ``cycling.*``. Step 2,
per session: :func:`resolve_revolutions` settles the remaining trials and
:func:`fit_session_clock` fits the drift and each trial's final offset
(:func:`synchronise_session` runs both).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace

import numpy as np
import pandas as pd

from ..study import CyclingSettings
from . import sync
from .results import C2_CHANNELS, LoadedTrial, TrialAlignments, TrialError, TrialState, TrialSync

__all__ = ["SESSION_LIMIT_S", "find_alignments", "fit_session_clock", "load_trial",
           "resolve_revolutions", "start_trial", "synchronise_session"]

SESSION_LIMIT_S = 0.3          # a session prediction must fall within a quarter revolution


# ---------------------------------------------------------------------------------------------
# 1. reading and per-trial alignment


def load_trial(recordings: Mapping, *, stim_threshold_v: float, crank_count_centre: float,
               max_packet_gap_ms: float) -> LoadedTrial:
    """Computer 1's crank (:func:`.sync.prepare_c1`) and Computer 2's channels of one trial.

    Raises :class:`TrialError` without a Computer 1 log, a Computer 2 channel or a usable crank.
    """
    main = recordings["main"]
    if "c1" not in recordings:
        raise TrialError("no Computer 1 log (file_c1) for a cycling trial")
    missing = [c for c in C2_CHANNELS if c not in main.channels]
    if missing:
        raise TrialError(f"Computer 2 file lacks channel(s) {', '.join(missing)}")
    try:
        c1 = sync.prepare_c1(recordings["c1"], crank_count_centre=crank_count_centre,
                             max_packet_gap_ms=max_packet_gap_ms)
    except sync.SyncError as exc:
        raise TrialError(str(exc)) from exc
    channels = {c: main.data[c].to_numpy(dtype=float) for c in C2_CHANNELS}
    return LoadedTrial(c1=c1, time_s=np.asarray(main.time_s, dtype=float),
                       fs_hz=float(main.rate_hz), channels=channels,
                       stim=channels["stim"] > stim_threshold_v)


def find_alignments(trial: LoadedTrial, *, switch_angle_deg: float, switch_edge: str,
                    switch_threshold_v: float, max_packet_gap_ms: float,
                    sync_tolerance_ms: float, min_sync_pairs: int) -> TrialAlignments:
    """The trial's switch crossings and edges, its alignments and the stimulation flag's choice."""
    crossings, usable = sync.c1_switch_crossings(trial.c1, switch_angle_deg=switch_angle_deg,
                                                 max_packet_gap_ms=max_packet_gap_ms)
    edges = sync.c2_switch_edges(trial.time_s, trial.channels["switch"],
                                 threshold_v=switch_threshold_v, falling=switch_edge == "falling")
    found = TrialAlignments(crossings, usable, edges, (), None)
    if edges.size == 0:
        return replace(found, problem=(
            f"no {switch_edge} switch edges on Computer 2's 'switch' channel (threshold "
            f"{switch_threshold_v:g} V): the trial cannot be synchronised"))
    if crossings.size == 0:
        return replace(found, problem=(
            f"Computer 1's crank never passes the switch angle {switch_angle_deg:g}°"))
    options = sync.alignments(crossings[usable], edges, tolerance_ms=sync_tolerance_ms,
                              min_pairs=min_sync_pairs)
    if not options:
        return replace(found, problem=(
            f"no alignment pairs {min_sync_pairs} or more of Computer 2's {edges.size} switch "
            f"edges with Computer 1's {crossings.size} switch-angle crossings within "
            f"{sync_tolerance_ms:g} ms"))
    scored = tuple(sync.score_by_stim(trial.c1, trial.time_s, trial.stim, options))
    return replace(found, options=scored, by_stim=sync.resolve_by_stim(trial.c1, list(scored)))


def start_trial(row: pd.Series, recordings: Mapping, cs: CyclingSettings) -> TrialState:
    """Step 1 of one trial (:func:`load_trial`, :func:`find_alignments`) with ``cycling.*``."""
    state = TrialState(row=row)
    try:
        loaded = load_trial(recordings, stim_threshold_v=cs.stim_threshold_v,
                            crank_count_centre=cs.crank_count_centre,
                            max_packet_gap_ms=cs.max_packet_gap_ms)
    except TrialError as exc:
        return state.failed(str(exc))
    found = find_alignments(
        loaded, switch_angle_deg=cs.switch_angle_deg, switch_edge=cs.switch_edge,
        switch_threshold_v=cs.switch_threshold_v, max_packet_gap_ms=cs.max_packet_gap_ms,
        sync_tolerance_ms=cs.sync_tolerance_ms, min_sync_pairs=cs.min_sync_pairs)
    state = replace(state, loaded=loaded, alignments=found)
    return state.failed(found.problem) if found.problem else state


# ---------------------------------------------------------------------------------------------
# 2. the session clock


def _predict(chosen: list[sync.Alignment], min_drift_trials: int) -> tuple[float, float, float]:
    """Offset [s], reference time [s] and drift [s/s] predicted from resolved trials."""
    if len(chosen) >= min_drift_trials:
        fit = sync.fit_drift([a.t_ref_s for a in chosen], [a.offset_s for a in chosen],
                             min_drift_trials)
        if fit is not None:
            return fit.offset_s, fit.t_ref_s, fit.drift_ppm * 1e-6
    return chosen[0].offset_s, chosen[0].t_ref_s, 0.0


def resolve_revolutions(trials: list[tuple[LoadedTrial, TrialAlignments]], *,
                        min_drift_trials: int) -> list[tuple[sync.Alignment, str]]:
    """Each synchronisable trial's whole-revolution alignment and how it was resolved.

    The stimulation flag's choice where it made one; else the alternative nearest the session's
    flag-resolved trials' prediction; else the one whose recordings overlap best
    (``recording_overlap``), made to agree with each other when no trial is flag-resolved.
    """
    chosen = [found.by_stim for _, found in trials]
    resolution = ["stimulation" if a is not None else "" for a in chosen]
    anchors = [a for a in chosen if a is not None]
    predicted = _predict(anchors, min_drift_trials) if anchors else None
    for k, (loaded, found) in enumerate(trials):
        if chosen[k] is not None:
            continue
        if predicted is not None:
            pick = sync.nearest_option(found.options, *predicted, SESSION_LIMIT_S)
            if pick is not None:
                chosen[k], resolution[k] = pick, "session"
                continue
        chosen[k] = sync.resolve_by_overlap(loaded.c1, loaded.time_s, found.options)
        resolution[k] = "recording_overlap"
    overlap = [k for k, how in enumerate(resolution) if how == "recording_overlap"]
    if overlap and not anchors and len(overlap) >= min_drift_trials:
        # no trial is resolved by the flag: make the overlap choices agree with each other
        predicted = _predict([chosen[k] for k in overlap], min_drift_trials)
        for k in overlap:
            pick = sync.nearest_option(trials[k][1].options, *predicted, SESSION_LIMIT_S)
            if pick is not None:
                chosen[k] = pick
    return list(zip(chosen, resolution))


def _final_sync(a: sync.Alignment, resolution: str, n_options: int, drift: float,
                line: sync.DriftFit | None) -> TrialSync:
    """The trial's own offset under the drift, or the session's clock line where they agree."""
    own = sync.refit_offset(a, drift)
    if line is not None:
        offset = line.offset_s + drift * (own.t_ref_s - line.t_ref_s)
        # the line is used only where the trial agrees with it (the clocks were not reset)
        if abs(offset - own.offset_s) * 1e3 <= max(3.0, 3 * own.rms_ms / math.sqrt(own.n_pairs)):
            c1d = own.pairs_c1 + drift * (own.pairs_c1 - own.t_ref_s)
            res = (own.pairs_c2 - c1d - offset) * 1e3
            on_line = sync.Alignment(offset, own.t_ref_s, own.pairs_c1, own.pairs_c2,
                                     float(np.sqrt(np.mean(res**2))),
                                     float(np.max(np.abs(res))), own.stim_mismatch)
            return TrialSync(on_line, own, resolution, "session_clock", drift, n_options)
    return TrialSync(own, own, resolution, "trial", drift, n_options)


def fit_session_clock(choices: list[tuple[sync.Alignment, str]], n_options: list[int], *,
                      n_trials: int, drift_fit: str, session_clock: str, min_drift_trials: int,
                      max_sync_residual_ms: float) -> tuple[list[TrialSync], dict]:
    """The session's drift and each trial's final offset; the ``cycling_sessions`` row.

    ``choices`` are :func:`resolve_revolutions`' per synchronisable trial, ``n_options`` their
    numbers of alternatives, ``n_trials`` the session's trials (also those that failed). The
    drift is fitted over the trials within ``max_sync_residual_ms`` (``drift_fit = "session"``).
    """
    row = {"n_trials": n_trials, "n_synchronised": len(choices),
           "n_resolved_stimulation": sum(how == "stimulation" for _, how in choices),
           "n_resolved_session": sum(how == "session" for _, how in choices),
           "n_resolved_overlap": sum(how == "recording_overlap" for _, how in choices),
           "drift_ppm": np.nan, "drift_se_ppm": np.nan, "drift_trials": 0,
           "drift_rms_ms": np.nan, "offset_at_ref_s": np.nan, "ref_c1_s": np.nan}
    fit = None
    if drift_fit == "session" and len(choices) >= min_drift_trials:
        good = [a for a, _ in choices if a.rms_ms <= max_sync_residual_ms]
        fit = sync.fit_drift([a.t_ref_s for a in good], [a.offset_s for a in good],
                             min_drift_trials)
    drift = fit.drift_ppm * 1e-6 if fit is not None else 0.0
    if fit is not None:
        row.update(drift_ppm=fit.drift_ppm, drift_se_ppm=fit.se_ppm, drift_trials=fit.n_trials,
                   drift_rms_ms=fit.rms_ms, offset_at_ref_s=fit.offset_s, ref_c1_s=fit.t_ref_s)
    line = fit if session_clock == "line" else None
    return [_final_sync(a, how, n, drift, line)
            for (a, how), n in zip(choices, n_options)], row


def synchronise_session(states: list[TrialState], *, drift_fit: str, session_clock: str,
                        min_drift_trials: int,
                        max_sync_residual_ms: float) -> tuple[list[TrialState], dict]:
    """Step 2 over a session's trials: each live trial's :class:`TrialSync`; the session row."""
    live = [st for st in states if st.ok]
    choices = resolve_revolutions([(st.loaded, st.alignments) for st in live],
                                  min_drift_trials=min_drift_trials)
    synced, row = fit_session_clock(
        choices, [len(st.alignments.options) for st in live], n_trials=len(states),
        drift_fit=drift_fit, session_clock=session_clock, min_drift_trials=min_drift_trials,
        max_sync_residual_ms=max_sync_residual_ms)
    by_trial = {id(st): s for st, s in zip(live, synced)}
    return [replace(st, sync=by_trial[id(st)]) if st.ok else st for st in states], row

