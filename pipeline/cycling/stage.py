"""The FES-cycling stage: synchronised, resampled pedal forces, torque and power of every trial.

Seed 003 §4.4.4; the synchronisation goes beyond the thesis (:mod:`.sync`).

Per session (subject × cycling session), :func:`analyse_session` takes each trial through these
steps; each returns a frozen result, and the trial's :class:`TrialState` holds one per step:

1. :func:`load_trial` → :class:`LoadedTrial`: Computer 1's calibrated crank angle made
   cumulative, velocity, dropped packets and stalls (:func:`.sync.prepare_c1`) and Computer 2's
   channels. :func:`find_alignments` → :class:`TrialAlignments`: the switch-angle crossings,
   Computer 2's switch edges, every whole-revolution alignment and the one the stimulation flag
   singles out.
2. :func:`synchronise_session` → :class:`TrialSync` per trial and the ``cycling_sessions`` row:
   the remaining trials resolved by the session or the overlap (:func:`resolve_revolutions`),
   the drift (ppm ± SE) from the trend of the offsets and each trial's final offset
   (:func:`fit_session_clock`).
3. :func:`merge_signals` → :class:`MergedSignals`: cubic splines of Computer 1's angle and
   velocity against its time, evaluated at Computer 2's corrected sample times (§4.4.4); per side
   (:class:`SideSignals`) the pedal angle (gap found and filled, hum notched: :mod:`.pedal`),
   forces (spikes removed, mains notched, zero-lag Butterworth low-pass ``filter.*``:
   :func:`filter_force`), Fx, Fy (Eq. 4.4.4.1–2) and gross crank torque (Eq. 4.2.3.9).
4. :func:`choose_passive` → :class:`PassiveChoice`: the passive profile (:func:`passive_profile`)
   of a whole passive trial or of the trial's last revolution (:func:`last_revolution_mask`).
5. :func:`analyse_trial` → :class:`TrialAnalysis`: net forces and torque (:func:`net_signals`),
   instantaneous and mean power over six complete revolutions (:func:`power_window`), crank speed
   and firing angles (:func:`firing_angles`), and the trial's profile.

The steps take the numbers they need as keyword arguments; :func:`run`, :func:`analyse_session`
and its per-trial adapters (:func:`start_trial`, :func:`merge_trial`) read them from the study's
settings (``cycling.*``, ``filter.*``, ``qa.*``).

Tables: ``cycling_trials``, ``cycling_profiles``, ``cycling_sessions``, ``cycling_fatigue``,
``cycling_crank``, ``cycling_trace`` and ``qa`` rows; docs/methods.md §6 lists every column.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy.stats import t as t_dist

from ..io import RawFormatError
from ..qa import TRIAL_KEYS, check, qa_rows, where, where_session
from ..runner import Context, carry_trial_columns
from ..signal import (butterworth_zero_lag, circular_mean_deg, despike, hum_amplitude,
                      remove_mains, residual_analysis)
from ..study import CyclingSettings, Settings, Study, is_cycling
from . import kinetics as kin
from . import sync
from .pedal import PedalAngle, absolute_pedal_deg, prepare_pedal
from .sweeps import assign_sweeps

__all__ = [
    "C2_CHANNELS", "CRANK_TABLE_STEP", "FORCE_CHANNELS", "LEFT", "RIGHT", "SESSION_LIMIT_S",
    "SIDES", "TABLES", "BinnedForces", "ChannelFilter", "CrankSpeed", "FiringAngles",
    "LoadedTrial", "MergedSignals", "NetSide", "NetSignals", "PassiveChoice", "PassiveProfile",
    "PowerWindow", "SessionResult", "Side", "SideSignals", "TrialAlignments", "TrialAnalysis",
    "TrialError", "TrialState", "TrialSync", "analyse_session", "analyse_trial", "analysis_qa",
    "choose_passive", "crank_speed", "filter_force", "find_alignments", "firing_angles",
    "fit_session_clock", "last_revolution_mask", "load_trial", "merge_signals", "merge_trial",
    "net_signals", "passive_profile", "power_standard_error", "power_window",
    "resolve_revolutions", "run", "signals_qa", "start_trial", "synchronise_session",
    "trial_trace"]

_STAGE = "cycling"             # the stage's name in its QA rows
FORCE_CHANNELS = ("shear_r", "normal_r", "shear_l", "normal_l")
C2_CHANNELS = (*FORCE_CHANNELS, "pedal_r", "pedal_l", "stim", "switch")
CRANK_TABLE_STEP = 25          # cycling_crank keeps every 25th Computer 2 sample (10 Hz)
SESSION_LIMIT_S = 0.3          # a session prediction must fall within a quarter revolution
TABLES = ("cycling_trials", "cycling_profiles", "cycling_sessions", "cycling_fatigue",
          "cycling_crank", "cycling_trace")


@dataclass(frozen=True)
class Side:
    """One leg: its Computer 2 channels, its crank's phase and its table columns' suffix."""

    suffix: str                # "r" / "l", as in ``fx_r_n``
    shear: str
    normal: str
    pedal: str
    phase_deg: float           # its crank's angle minus the right crank's [deg]


RIGHT = Side("r", "shear_r", "normal_r", "pedal_r", 0.0)
LEFT = Side("l", "shear_l", "normal_l", "pedal_l", 180.0)
SIDES = (RIGHT, LEFT)


def _sides(stimulated_side: str) -> tuple[Side, Side]:
    """The stimulated side and the other, from ``cycling.stimulated_side``."""
    return (RIGHT, LEFT) if stimulated_side == "right" else (LEFT, RIGHT)


def _active(row: pd.Series) -> bool:
    return int(row["active"]) == 1


class TrialError(Exception):
    """A trial that cannot go through the stage; the message says why."""


# ---------------------------------------------------------------------------------------------
# the steps' results


@dataclass(frozen=True, eq=False)
class LoadedTrial:
    """A trial's two recordings: Computer 1's crank and Computer 2's channels."""

    c1: sync.C1Crank
    time_s: np.ndarray               # Computer 2 sample times [s]
    fs_hz: float                     # Computer 2 sampling rate [Hz]
    channels: Mapping[str, np.ndarray]   # C2_CHANNELS, calibrated
    stim: np.ndarray                 # Computer 2's stimulation flag (bool)


@dataclass(frozen=True, eq=False)
class TrialAlignments:
    """A trial's switch events and its whole-revolution alignments, before the session."""

    crossings_s: np.ndarray          # Computer 1 switch-angle crossings [s]
    crossing_usable: np.ndarray      # bool per crossing: not inside a stall
    edges_s: np.ndarray              # Computer 2 switch edges [s]
    options: tuple[sync.Alignment, ...]
    by_stim: sync.Alignment | None   # the alternative the stimulation flag singles out
    problem: str = ""                # why the trial cannot be synchronised ("" if it can)


@dataclass(frozen=True)
class TrialSync:
    """A trial's synchronisation: the alignment used, its own, how and with which drift."""

    alignment: sync.Alignment        # the offset used
    own: sync.Alignment              # the trial's own least-squares offset under the drift
    resolution: str                  # "stimulation", "session" or "recording_overlap"
    offset_source: str               # "trial" or "session_clock"
    drift: float                     # the session's clock drift [s/s]
    n_options: int                   # whole-revolution alternatives


@dataclass(frozen=True)
class ChannelFilter:
    """What filtering found on one force channel."""

    n_spikes: int
    hum_n: float                     # mains hum amplitude before the notch [N]
    cutoff_hz: float                 # low-pass cut-off used [Hz]


@dataclass(frozen=True, eq=False)
class SideSignals:
    """One leg's merged signals at Computer 2's samples."""

    pedal: PedalAngle                # potentiometer angle, gap filled, and its gap statistics
    pedal_abs_deg: np.ndarray        # absolute pedal angle [deg]
    fx_n: np.ndarray                 # horizontal pedal force, forward positive [N]
    fy_n: np.ndarray                 # vertical pedal force, downward positive [N]
    torque_nm: np.ndarray            # gross crank torque [N·m]


@dataclass(frozen=True, eq=False)
class MergedSignals:
    """Computer 1's crank resampled at Computer 2's samples, with both legs' signals."""

    time_c2_s: np.ndarray
    time_c1_s: np.ndarray            # the same instants on Computer 1's clock [s]
    crank_deg: np.ndarray            # cumulative crank angle, NaN outside Computer 1's log [deg]
    omega_dps: np.ndarray            # crank angular velocity for power [deg/s]
    erg_velocity_dps: np.ndarray     # the ergometer's velocity channel [deg/s]
    in_stall: np.ndarray             # bool: inside a Computer 1 stall
    stim: np.ndarray                 # Computer 2's stimulation flag (bool)
    right: SideSignals
    left: SideSignals
    filters: Mapping[str, ChannelFilter]     # by force channel

    def side(self, side: Side) -> SideSignals:
        """The signals of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True, eq=False)
class BinnedForces:
    """One leg's passive forces and gross torque in crank-angle bins."""

    fx_n: np.ndarray
    fy_n: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, eq=False)
class PassiveProfile:
    """Binned passive forces and torque (:func:`passive_profile`)."""

    angle_deg: np.ndarray            # bin centres [deg]
    right: BinnedForces
    left: BinnedForces
    n_revolutions: int               # complete revolutions behind it
    power_rev_sd_w: float            # revolution-to-revolution SD of mean power [W]

    def side(self, side: Side) -> BinnedForces:
        """The binned forces of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True)
class PassiveChoice:
    """The passive profile a trial's net forces subtract, and where it came from."""

    profile: PassiveProfile | None
    method: str                      # "trial", "last_revolution" or "" (none)
    source: str                      # passive trial id, "last revolution", ... or ""


@dataclass(frozen=True, eq=False)
class NetSide:
    """One leg's forces and torque net of the passive profile."""

    fx_n: np.ndarray
    fy_n: np.ndarray
    torque_nm: np.ndarray            # net crank torque [N·m]
    passive_torque_nm: np.ndarray    # the passive profile's torque [N·m]


@dataclass(frozen=True, eq=False)
class NetSignals:
    """Both legs' net forces and torque, and the stimulated side's instantaneous power."""

    right: NetSide
    left: NetSide
    power_w: np.ndarray              # stimulated side's net torque × ω [W]

    def side(self, side: Side) -> NetSide:
        """The net signals of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True, eq=False)
class PowerWindow:
    """The power window's samples and the mean powers over it (NaN without a window)."""

    in_window: np.ndarray            # bool per Computer 2 sample
    power_window_start_c2_s: float
    power_window_end_c2_s: float
    mean_power_w: float
    mean_power_se_w: float
    mean_power_ci95_w: float
    mean_power_other_side_w: float
    mean_passive_power_w: float
    mean_gross_power_w: float
    problem: str = ""                # why there is no window ("" if there is one)


@dataclass(frozen=True)
class CrankSpeed:
    """Mean crank speed and the crank's travel between stimulation pulses."""

    mean_crank_rpm: float
    mean_ergometer_rpm: float
    pulse_uncertainty_deg: float


@dataclass(frozen=True)
class FiringAngles:
    """Stimulation onset and offset angles, from Computer 1 (primary) and Computer 2 (check)."""

    n_bursts: int
    n_onsets_used: int
    n_offsets_used: int
    stim_on_deg: float
    stim_off_deg: float
    stim_on_c2_deg: float
    stim_off_c2_deg: float
    stim_on_lag_deg: float
    stim_off_lag_deg: float


@dataclass(frozen=True, eq=False)
class TrialAnalysis:
    """Step 5: a trial's net signals, power, speed, firing angles and profile."""

    passive: PassiveChoice
    net: NetSignals
    power: PowerWindow
    speed: CrankSpeed
    angles: FiringAngles
    profile: pd.DataFrame | None     # the stimulated side's profile (active trials)


@dataclass(frozen=True, eq=False)
class TrialState:
    """A trial's results so far: one per step, None where the step was not reached."""

    row: pd.Series                   # its trials.csv row
    loaded: LoadedTrial | None = None
    alignments: TrialAlignments | None = None
    sync: TrialSync | None = None
    signals: MergedSignals | None = None
    analysis: TrialAnalysis | None = None
    error: str = ""
    qa: tuple[dict, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the trial has not failed."""
        return not self.error

    def failed(self, message: str) -> TrialState:
        """The trial, failed with ``message`` (and its QA row)."""
        return replace(self, error=message, qa=self.qa + (
            check(where(self.row, _STAGE), "cycling_trial", "fail", message=message),))

    def with_qa(self, rows) -> TrialState:
        """The trial with QA ``rows`` added."""
        return replace(self, qa=self.qa + tuple(rows))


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


# ---------------------------------------------------------------------------------------------
# 3. merged signals: crank, pedals, forces, gross torque


def filter_force(x: np.ndarray, *, fs_hz: float, spike_threshold_mad: float, mains_hz: float,
                 cutoff_hz: float | str, order: int) -> tuple[np.ndarray, ChannelFilter]:
    """One pedal-force channel despiked, its hum measured and notched, then low-passed.

    ``cutoff_hz = "residual"`` chooses the cut-off by residual analysis (Winter 1990; 10 Hz
    where it finds none).
    """
    x, n_spikes = despike(x, spike_threshold_mad)
    hum = hum_amplitude(x, fs_hz, mains_hz)
    x = remove_mains(x, fs_hz, mains_hz)
    if cutoff_hz == "residual":
        cutoff = residual_analysis(x, fs_hz, np.arange(1.0, min(40.0, 0.4 * fs_hz) + 1e-9, 0.5),
                                   order).cutoff_hz
        if not np.isfinite(cutoff):
            cutoff = 10.0
    else:
        cutoff = float(cutoff_hz)
    return butterworth_zero_lag(x, fs_hz, cutoff, order), ChannelFilter(n_spikes, hum, cutoff)


def _side_signals(trial: LoadedTrial, side: Side, forces: Mapping[str, np.ndarray],
                  crank: np.ndarray, *, crank_m: float, pedal_gap_deg: float,
                  mains_hz: float) -> SideSignals:
    """One leg's pedal angle, pedal forces (Eq. 4.4.4.1–2) and gross torque (Eq. 4.2.3.9)."""
    pedal = prepare_pedal(trial.channels[side.pedal], pedal_gap_deg, trial.fs_hz, mains_hz)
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
    forces, filters = {}, {}
    for ch in FORCE_CHANNELS:
        forces[ch], filters[ch] = filter_force(
            trial.channels[ch], fs_hz=trial.fs_hz, spike_threshold_mad=spike_threshold_mad,
            mains_hz=mains_hz, cutoff_hz=cutoff_hz, order=filter_order)
    right, left = (_side_signals(trial, side, forces, crank, crank_m=crank_m,
                                 pedal_gap_deg=pedal_gap_deg, mains_hz=mains_hz)
                   for side in SIDES)
    return MergedSignals(trial.time_s, t1, crank, omega, erg, in_stall, trial.stim, right, left,
                         filters)


def signals_qa(row: pd.Series, signals: MergedSignals, *, fs_hz: float, hum_threshold_n: float,
               mains_hz: float) -> list[dict]:
    """QA of the merged signals: potentiometer gaps against revolutions, hum and spikes."""
    qa = []
    crank, omega = signals.crank_deg, signals.omega_dps
    has_crank = bool(np.isfinite(crank).any())
    for side in SIDES:
        n_gaps = signals.side(side).pedal.n_gaps
        revs = np.nanmax(crank) / 360.0 - np.nanmin(crank) / 360.0 if has_crank else 0.0
        expected = signals.time_c2_s.size / fs_hz * np.nanmedian(omega) / 360.0 if has_crank else 0.0
        if has_crank and abs(n_gaps - expected) > 2:
            qa.append(check(
                where(row, _STAGE), f"pedal_gap_{side.suffix}", "warn", value=float(n_gaps),
                limit=float(round(expected)),
                message=f"pedal_{side.suffix}: {n_gaps} potentiometer gaps found where about "
                        f"{expected:.0f} revolutions were recorded ({revs:.1f} with crank)"))
    for ch, found in signals.filters.items():
        if found.hum_n > hum_threshold_n:
            qa.append(check(where(row, _STAGE), f"mains_hum_{ch}", "warn", value=found.hum_n,
                            limit=hum_threshold_n,
                            message=f"{mains_hz:g} Hz hum of {found.hum_n:.2f} N on {ch}, "
                                    "removed by a notch filter"))
        if found.n_spikes:
            qa.append(check(where(row, _STAGE), f"spikes_{ch}", "warn",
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


# ---------------------------------------------------------------------------------------------
# 4. the passive profile


def _binned_forces(crank: np.ndarray, side: SideSignals, bin_deg: float,
                   mask) -> tuple[np.ndarray, BinnedForces]:
    """The bin centres [deg] and one leg's binned forces and gross torque."""
    b = kin.binned_mean(crank, {"fx": side.fx_n, "fy": side.fy_n, "torque": side.torque_nm},
                        bin_deg, mask)
    return b["angle_deg"], BinnedForces(b["fx"], b["fy"], b["torque"])


def passive_profile(signals: MergedSignals, *, bin_deg: float, stimulated_side: str,
                    mask: np.ndarray | None = None) -> PassiveProfile:
    """Binned passive forces and torque of a trial (all of it, or the samples in ``mask``).

    With ``n_revolutions`` complete revolutions behind it and ``power_rev_sd_w``, the
    revolution-to-revolution SD of the stimulated side's mean power over them (NaN from one
    revolution, or for a ``mask``): what its noise puts into a trial's mean power
    (:func:`power_standard_error`).
    """
    crank = signals.crank_deg
    use = np.flatnonzero(np.isfinite(crank) if mask is None else (mask & np.isfinite(crank)))
    n_revs = int((crank[use[-1]] - crank[use[0]]) // 360.0) if use.size else 0
    rev_sd = np.nan
    if mask is None and n_revs >= 2:
        win = kin.revolution_window(crank, int(use[0]), n_revs - 1)
        if win is not None:
            torque = signals.side(_sides(stimulated_side)[0]).torque_nm
            power = torque * np.deg2rad(signals.omega_dps)
            rev_sd = kin.successive_difference_sd(kin.per_revolution_means(crank, power, *win))
            n_revs -= 1                      # complete revolutions from the first TDC
    angle_deg, right = _binned_forces(crank, signals.right, bin_deg, mask)
    _, left = _binned_forces(crank, signals.left, bin_deg, mask)
    return PassiveProfile(angle_deg, right, left, max(n_revs, 1) if use.size else 0, rev_sd)


def power_standard_error(rev_power_w: np.ndarray, *, passive_revolutions: int,
                         passive_rev_sd_w: float) -> float:
    """Standard error of a trial's mean power from the scatter of its revolutions' mean powers.

    The n power revolutions each carry measurement noise of SD σ (estimated from their
    successive differences, so that fatigue's slow trend does not count); the passive profile
    subtracted from all of them carries the noise of its own m revolutions, SD σ_p (a passive
    trial's own scatter; for the trial's last revolution, σ_p = σ and m = 1):
    SE = √(σ²/n + σ_p²/m). Not included: the subject moving between a passive trial and this
    one, and muscle force not yet decayed in a last revolution.
    """
    sigma = kin.successive_difference_sd(rev_power_w)
    n = int(np.isfinite(rev_power_w).sum())
    m = int(passive_revolutions)
    sigma_p = passive_rev_sd_w
    if not np.isfinite(sigma_p):
        sigma_p = sigma
    if n < 2 or m < 1:
        return float("nan")
    return float(np.sqrt(sigma**2 / n + sigma_p**2 / m))


def last_revolution_mask(signals: MergedSignals, *, passive_settle_s: float) -> np.ndarray | None:
    """The last complete revolution of the trial, if it starts long enough after stimulation.

    It must start ``passive_settle_s`` [s] after the last stimulation sample (003 §4.4.4: the
    12 s protocol's final 2 s are unstimulated). Returns a mask of Computer 2 samples, or None.
    """
    crank, t2 = signals.crank_deg, signals.time_c2_s
    finite = np.flatnonzero(np.isfinite(crank))
    if finite.size < 2:
        return None
    end = finite[-1]
    start_angle = crank[end] - 360.0
    if crank[finite[0]] > start_angle:
        return None
    i0 = finite[np.searchsorted(crank[finite], start_angle)]
    on = np.flatnonzero(signals.stim)
    if on.size and t2[i0] < t2[on[-1]] + passive_settle_s:
        return None
    mask = np.zeros(crank.size, dtype=bool)
    mask[i0:end + 1] = True
    return mask


def _nearest_passive(row: pd.Series, passive: list[tuple[TrialState, PassiveProfile]]):
    """The passive trial nearest in trial order (an earlier one on a tie) and its profile."""
    return min(passive, key=lambda p: (abs(int(p[0].row["trial"]) - int(row["trial"])),
                                       int(p[0].row["trial"]) > int(row["trial"])))


def choose_passive(state: TrialState, passive: list[tuple[TrialState, PassiveProfile]], *,
                   passive_subtraction: str, passive_fallback: str, profile_bin_deg: float,
                   stimulated_side: str, passive_settle_s: float) -> tuple[PassiveChoice, list]:
    """Step 4: the passive profile a trial subtracts, and its QA rows.

    ``passive`` holds the session's passive trials with their whole-trial profiles. Method
    ``trial``: the nearest passive trial's (a passive trial its own); ``last_revolution``: the
    trial's own last revolution (a passive trial: all of it). Where the method is not possible,
    ``passive_fallback = "other"`` uses the other one (a warning for an active trial).
    """
    active = _active(state.row)
    own_last = (last_revolution_mask(state.signals, passive_settle_s=passive_settle_s)
                if active else None)
    own = next((p for st, p in passive if st is state), None)

    def from_trial():
        if not passive:
            return None, ""
        if not active:
            return own, state.row["trial_id"]
        nearest, profile = _nearest_passive(state.row, passive)
        return profile, nearest.row["trial_id"]

    def from_last():
        if not active:
            return own, "whole trial (passive)"
        if own_last is None:
            return None, ""
        return passive_profile(state.signals, bin_deg=profile_bin_deg,
                               stimulated_side=stimulated_side, mask=own_last), "last revolution"

    method = passive_subtraction
    first, second = (from_trial, from_last) if method == "trial" else (from_last, from_trial)
    profile, label = first()
    qa = []
    if profile is None and passive_fallback == "other":
        profile, label = second()
        if profile is not None:
            method = "last_revolution" if method == "trial" else "trial"
            if active:
                qa.append(check(where(state.row, _STAGE), "passive_method", "warn",
                                message=f"passive_subtraction = {passive_subtraction!r} is not "
                                        f"possible for this trial; used {method!r} ({label})"))
    if profile is None:
        qa.append(check(where(state.row, _STAGE), "passive_method", "fail",
                        message="no passive trial in the session and no stimulation-free last "
                                "revolution: net forces and power left empty"))
    return PassiveChoice(profile, method if profile is not None else "", label), qa


# ---------------------------------------------------------------------------------------------
# 5. net forces and torque, power, firing angles


def _net_side(side: Side, signals: MergedSignals, passive: PassiveProfile | None,
              crank_m: float) -> NetSide:
    crank = signals.crank_deg
    if passive is None:
        return NetSide(*(np.full(crank.size, np.nan) for _ in range(4)))
    gross, binned = signals.side(side), passive.side(side)
    fxn = gross.fx_n - kin.periodic_profile(passive.angle_deg, binned.fx_n, crank)
    fyn = gross.fy_n - kin.periodic_profile(passive.angle_deg, binned.fy_n, crank)
    return NetSide(fxn, fyn, kin.crank_torque(fxn, fyn, crank + side.phase_deg, crank_m),
                   kin.periodic_profile(passive.angle_deg, binned.torque_nm, crank))


def net_signals(signals: MergedSignals, passive: PassiveProfile | None, *, crank_m: float,
                stimulated_side: str) -> NetSignals:
    """Both legs' forces net of the passive profile at each crank angle, net torque, power."""
    right = _net_side(RIGHT, signals, passive, crank_m)
    left = _net_side(LEFT, signals, passive, crank_m)
    stim_net = right if _sides(stimulated_side)[0] is RIGHT else left
    return NetSignals(right, left, stim_net.torque_nm * np.deg2rad(signals.omega_dps))


def _window_start(signals: MergedSignals, active: bool) -> int | None:
    """First stimulation onset with crank data (active), or first crank sample (passive)."""
    finite = np.isfinite(signals.crank_deg)
    stim = signals.stim
    if active:
        rise = np.flatnonzero(stim[1:] & ~stim[:-1] & finite[1:]) + 1
        return int(rise[0]) if rise.size else None
    first = np.flatnonzero(finite)
    return int(first[0]) if first.size else None


def power_window(signals: MergedSignals, net: NetSignals, passive: PassiveProfile | None, *,
                 active: bool, power_revolutions: int, stimulated_side: str) -> PowerWindow:
    """Mean power over the power window, with its SE and 95 % CI.

    The window is ``power_revolutions`` complete revolutions from the first TDC after the first
    stimulation onset (a passive trial: after its first sample).
    """
    crank = signals.crank_deg
    omega = np.deg2rad(signals.omega_dps)
    start = _window_start(signals, active)
    win = kin.revolution_window(crank, start, power_revolutions) if start is not None else None
    in_window = np.zeros(crank.size, dtype=bool)
    if win is None:
        why = ("no stimulation onset with crank data after it" if start is None else
               f"fewer than {power_revolutions} complete revolutions after the first "
               "stimulation onset")
        return PowerWindow(in_window, *([np.nan] * 8), problem=why)
    i0, i1 = win
    in_window[i0:i1] = True
    w = omega[i0:i1]
    stim_side, other = _sides(stimulated_side)
    rev_power = kin.per_revolution_means(crank, net.power_w, i0, i1)
    se = (power_standard_error(rev_power, passive_revolutions=passive.n_revolutions,
                               passive_rev_sd_w=passive.power_rev_sd_w)
          if passive is not None and active else np.nan)
    t2 = signals.time_c2_s
    return PowerWindow(
        in_window, float(t2[i0]), float(t2[i1]),
        mean_power_w=float(np.mean(net.side(stim_side).torque_nm[i0:i1] * w)),
        mean_power_se_w=se,
        mean_power_ci95_w=se * float(t_dist.ppf(0.975, max(rev_power.size - 1, 1))),
        mean_power_other_side_w=float(np.mean(net.side(other).torque_nm[i0:i1] * w)),
        mean_passive_power_w=float(np.mean(net.side(stim_side).passive_torque_nm[i0:i1] * w)),
        mean_gross_power_w=float(np.mean(signals.side(stim_side).torque_nm[i0:i1] * w)))


def crank_speed(signals: MergedSignals, *, pulse_rate_hz: float) -> CrankSpeed:
    """Mean crank and ergometer speed [rpm] and the crank's travel per pulse [deg]."""
    if not np.isfinite(signals.crank_deg).any():
        return CrankSpeed(np.nan, np.nan, np.nan)
    return CrankSpeed(float(np.nanmean(signals.omega_dps) / 6.0),
                      float(np.nanmean(signals.erg_velocity_dps) / 6.0),
                      float(np.nanmean(signals.omega_dps) / pulse_rate_hz))


def firing_angles(c1: sync.C1Crank, signals: MergedSignals, *, onset_set_deg: float,
                  offset_set_deg: float) -> FiringAngles:
    """Stimulation onset and offset angles, each a circular mean (003 §4.4.4).

    From Computer 1's switching packets (primary) and Computer 2's stimulation edges (check).
    """
    finite = np.isfinite(signals.crank_deg)
    on_deg, off_deg, n_bursts = kin.burst_angles(c1.time_s, c1.stim, c1.angle_deg,
                                                 onset_set_deg, offset_set_deg)
    on_c2, off_c2, _ = kin.burst_angles(signals.time_c2_s[finite], signals.stim[finite],
                                        signals.crank_deg[finite], onset_set_deg, offset_set_deg)
    stim_on, stim_off = circular_mean_deg(on_deg), circular_mean_deg(off_deg)
    return FiringAngles(
        n_bursts, int(on_deg.size), int(off_deg.size), stim_on, stim_off,
        circular_mean_deg(on_c2), circular_mean_deg(off_c2),
        float(kin.angle_difference_deg(stim_on, onset_set_deg)),
        float(kin.angle_difference_deg(stim_off, offset_set_deg)))


def _set_angle(row: pd.Series, key: str) -> float:
    return float(row[key]) if pd.notna(row.get(key)) else np.nan


def _trial_profile(row: pd.Series, signals: MergedSignals, net: NetSignals,
                   in_window: np.ndarray, *, bin_deg: float, stimulated_side: str) -> pd.DataFrame:
    """The stimulated side's binned net, gross and passive torque and net forces (power window)."""
    side = _sides(stimulated_side)[0]
    n = net.side(side)
    b = kin.binned_mean(signals.crank_deg, {
        "net_torque_nm": n.torque_nm, "torque_nm": signals.side(side).torque_nm,
        "passive_torque_nm": n.passive_torque_nm, "net_fx_n": n.fx_n, "net_fy_n": n.fy_n},
        bin_deg, in_window)
    return pd.DataFrame({**{k: row[k] for k in TRIAL_KEYS}, **b})


def analyse_trial(row: pd.Series, c1: sync.C1Crank, signals: MergedSignals,
                  passive: PassiveChoice, *, crank_m: float, stimulated_side: str,
                  power_revolutions: int, profile_bin_deg: float,
                  pulse_rate_hz: float) -> TrialAnalysis:
    """Step 5: net forces and torque, power, crank speed, firing angles and the 2° profile."""
    active = _active(row)
    net = net_signals(signals, passive.profile, crank_m=crank_m, stimulated_side=stimulated_side)
    power = power_window(signals, net, passive.profile, active=active,
                         power_revolutions=power_revolutions, stimulated_side=stimulated_side)
    profile = (_trial_profile(row, signals, net, power.in_window, bin_deg=profile_bin_deg,
                              stimulated_side=stimulated_side)
               if active and not power.problem else None)
    angles = firing_angles(c1, signals, onset_set_deg=_set_angle(row, "onset_deg"),
                           offset_set_deg=_set_angle(row, "offset_deg"))
    return TrialAnalysis(passive, net, power, crank_speed(signals, pulse_rate_hz=pulse_rate_hz),
                         angles, profile)


def analysis_qa(row: pd.Series, analysis: TrialAnalysis) -> list[dict]:
    """QA of step 5: no power window; an active trial without stimulation."""
    qa = []
    if analysis.power.problem:
        qa.append(check(where(row, _STAGE), "power_revolutions", "fail",
                        message=analysis.power.problem))
    if _active(row) and analysis.angles.n_bursts == 0:
        qa.append(check(where(row, _STAGE), "stimulation", "fail",
                        message="no stimulation flag in an active trial"))
    return qa


# ---------------------------------------------------------------------------------------------
# the session


@dataclass(frozen=True)
class SessionResult:
    """One subject × session through the stage."""

    trials: list[TrialState]         # in trial order
    session_row: dict                # the cycling_sessions row without its identity
    profiles: list[pd.DataFrame]     # the active trials' profiles


def _crank_length(study: Study, row: pd.Series) -> float:
    subj = study.subjects.set_index("subject")
    if "crank_length_m" in subj.columns and row["subject"] in subj.index:
        v = subj.loc[row["subject"], "crank_length_m"]
        if pd.notna(v):
            return float(v)
    return np.nan


def _start(ctx: Context, row: pd.Series, cs: CyclingSettings) -> TrialState:
    try:
        recordings = ctx.recordings(row)
    except RawFormatError as exc:
        return TrialState(row=row).failed(str(exc))
    return start_trial(row, recordings, cs)


def _merge(study: Study, state: TrialState) -> TrialState:
    crank_m = _crank_length(study, state.row)
    if not np.isfinite(crank_m):
        return state.failed(f"subjects.csv gives no crank_length_m for {state.row['subject']}")
    return merge_trial(state, study.settings, crank_m)


def _analyse(study: Study, state: TrialState,
             passive: list[tuple[TrialState, PassiveProfile]]) -> TrialState:
    cs = study.settings.cycling
    choice, qa = choose_passive(
        state, passive, passive_subtraction=cs.passive_subtraction,
        passive_fallback=cs.passive_fallback, profile_bin_deg=cs.profile_bin_deg,
        stimulated_side=cs.stimulated_side, passive_settle_s=cs.passive_settle_s)
    analysis = analyse_trial(
        state.row, state.loaded.c1, state.signals, choice, crank_m=_crank_length(study, state.row),
        stimulated_side=cs.stimulated_side, power_revolutions=cs.power_revolutions,
        profile_bin_deg=cs.profile_bin_deg, pulse_rate_hz=cs.pulse_rate_hz)
    return replace(state, analysis=analysis).with_qa(qa + analysis_qa(state.row, analysis))


def analyse_session(ctx: Context, rows: pd.DataFrame) -> SessionResult:
    """Every trial of one subject × session through the stage's steps (also ``nmes inspect``)."""
    study = ctx.study
    settings = study.settings
    cs = settings.cycling
    states = [_start(ctx, row, cs) for _, row in rows.sort_values("trial").iterrows()]
    states, session_row = synchronise_session(
        states, drift_fit=cs.drift_fit, session_clock=cs.session_clock,
        min_drift_trials=cs.min_drift_trials,
        max_sync_residual_ms=settings.qa.max_sync_residual_ms)
    states = [_merge(study, st) if st.ok else st for st in states]
    passive = [(st, passive_profile(st.signals, bin_deg=cs.profile_bin_deg,
                                    stimulated_side=cs.stimulated_side))
               for st in states if st.ok and not _active(st.row)]
    states = [_analyse(study, st, passive) if st.ok else st for st in states]
    profiles = [st.analysis.profile for st in states
                if st.analysis is not None and st.analysis.profile is not None]
    return SessionResult(states, session_row, profiles)


# ---------------------------------------------------------------------------------------------
# the stage's tables


def _identity_columns(state: TrialState) -> dict:
    r = state.row
    row = {k: r[k] for k in TRIAL_KEYS}
    row.update(active=int(r["active"]) if pd.notna(r["active"]) else np.nan,
               muscle=r.get("muscle", ""),
               onset_set_deg=r.get("onset_deg", np.nan), offset_set_deg=r.get("offset_deg", np.nan),
               status="ok" if state.ok else "failed", error=state.error)
    return row


def _sync_columns(state: TrialState) -> dict:
    row = {}
    if state.loaded is not None:
        c1 = state.loaded.c1
        row.update(c1_packets=int(c1.time_s.size), c1_dropped_packets=c1.n_dropped,
                   c1_stalls=c1.n_stalls, c1_max_gap_ms=c1.max_gap_ms)
    if state.alignments is not None:
        found = state.alignments
        row.update(switch_edges=int(found.edges_s.size), c1_crossings=int(found.crossings_s.size),
                   c1_crossings_in_stalls=int((~found.crossing_usable).sum()))
    if state.sync is not None:
        s, t2 = state.sync, state.loaded.time_s
        a = s.alignment
        t1_first = sync.c2_to_c1(t2[0], a.offset_s, s.drift, a.t_ref_s)
        row.update(sync_offset_s=float(t2[0] - t1_first), sync_t_ref_c1_s=a.t_ref_s,
                   sync_offset_trial_s=s.own.offset_s, sync_offset_source=s.offset_source,
                   sync_pairs=a.n_pairs, sync_rms_ms=a.rms_ms, sync_max_ms=a.max_ms,
                   sync_trial_rms_ms=s.own.rms_ms, sync_resolution=s.resolution,
                   sync_alternatives=s.n_options, stim_mismatch_samples=a.stim_mismatch,
                   drift_ppm=s.drift * 1e6)
    return row


def _signal_columns(signals: MergedSignals) -> dict:
    row = {}
    for side in SIDES:
        pedal = signals.side(side).pedal
        row[f"n_pedal_gaps_{side.suffix}"] = pedal.n_gaps
        row[f"pedal_gap_max_samples_{side.suffix}"] = pedal.longest_gap_samples
        row[f"pedal_hum_{side.suffix}_deg"] = pedal.hum_deg
    for ch, found in signals.filters.items():
        row[f"spikes_{ch}"] = found.n_spikes
        row[f"hum_{ch}_n"] = found.hum_n
        row[f"cutoff_{ch}_hz"] = found.cutoff_hz
    return row


def _analysis_columns(analysis: TrialAnalysis) -> dict:
    p, s, f = analysis.power, analysis.speed, analysis.angles
    return {
        "passive_method": analysis.passive.method, "passive_source": analysis.passive.source,
        "power_window_start_c2_s": p.power_window_start_c2_s,
        "power_window_end_c2_s": p.power_window_end_c2_s, "mean_power_w": p.mean_power_w,
        "mean_power_se_w": p.mean_power_se_w, "mean_power_ci95_w": p.mean_power_ci95_w,
        "mean_power_other_side_w": p.mean_power_other_side_w,
        "mean_passive_power_w": p.mean_passive_power_w,
        "mean_gross_power_w": p.mean_gross_power_w,
        "mean_crank_rpm": s.mean_crank_rpm, "mean_ergometer_rpm": s.mean_ergometer_rpm,
        "pulse_uncertainty_deg": s.pulse_uncertainty_deg,
        "n_bursts": f.n_bursts, "n_onsets_used": f.n_onsets_used,
        "n_offsets_used": f.n_offsets_used, "stim_on_deg": f.stim_on_deg,
        "stim_off_deg": f.stim_off_deg, "stim_on_c2_deg": f.stim_on_c2_deg,
        "stim_off_c2_deg": f.stim_off_c2_deg, "stim_on_lag_deg": f.stim_on_lag_deg,
        "stim_off_lag_deg": f.stim_off_lag_deg}


def _sync_ok(state: TrialState, max_sync_residual_ms: float) -> bool:
    return state.ok and state.sync.alignment.rms_ms <= max_sync_residual_ms


def _trial_row(state: TrialState, qa: list[dict], max_sync_residual_ms: float) -> dict:
    """The trial's ``cycling_trials`` row; ``qa`` are all its QA rows."""
    row = _identity_columns(state) | _sync_columns(state)
    if state.signals is not None:
        row.update(_signal_columns(state.signals))
    if state.analysis is not None:
        row.update(_analysis_columns(state.analysis))
    flags = [q["check"] for q in qa if q["status"] in ("fail", "warn")]
    row["qa_flags"] = "; ".join(dict.fromkeys(flags))
    row["sync_ok"] = bool(_sync_ok(state, max_sync_residual_ms))
    row["included"] = bool(row["sync_ok"] and np.isfinite(row.get("mean_power_w", np.nan)))
    return row


def _sync_qa(state: TrialState, *, max_sync_residual_ms: float,
             max_packet_gap_ms: float) -> list[dict]:
    if not state.ok:
        return []
    limit = max_sync_residual_ms
    a, c1, at = state.sync.alignment, state.loaded.c1, where(state.row, _STAGE)
    rows = [check(at, "sync_residual", "pass" if a.rms_ms <= limit else "fail", value=a.rms_ms,
                  limit=limit,
                  message="" if a.rms_ms <= limit else
                  f"switch pairing RMS residual {a.rms_ms:.2f} ms exceeds qa.max_sync_residual_ms "
                  f"({limit:g} ms): the trial is excluded")]
    if state.sync.resolution == "recording_overlap":
        rows.append(check(at, "sync_revolution", "warn",
                          message="neither the stimulation flag nor the session's other trials "
                                  "fix which revolution the switch edges belong to; chose the "
                                  "alignment whose recordings start and end together"))
    if c1.n_stalls:
        rows.append(check(at, "c1_stall", "warn", value=c1.max_gap_ms, limit=max_packet_gap_ms,
                          message=f"{c1.n_stalls} Computer 1 stall(s), longest "
                                  f"{c1.max_gap_ms:.0f} ms: crank angle interpolated across; "
                                  "crossings inside not used for sync"))
    return rows


def _fatigue(trials: pd.DataFrame) -> pd.DataFrame:
    """Session 1 (003 §4.4.3): mean power of each 20 s sample against time, per subject."""
    s1 = trials[(trials["session"] == "cycling1") & (trials["active"] == 1)].copy()
    cols = ["subject", "trial_id", "trial", "time_min", "mean_power_w", "power_pct_first",
            "decline_pct"]
    if s1.empty:
        return pd.DataFrame(columns=cols)
    if "time_min" not in s1.columns or s1["time_min"].isna().all():
        s1["time_min"] = np.nan
    parts = []
    for subject, g in s1.sort_values("trial").groupby("subject", sort=True):
        g = g.copy()
        if g["time_min"].isna().all() and "sync_t_ref_c1_s" in g:
            g["time_min"] = (g["sync_t_ref_c1_s"] - g["sync_t_ref_c1_s"].min()) / 60.0
        ok = g[g["included"] & g["mean_power_w"].notna()]
        first = ok["mean_power_w"].iloc[0] if len(ok) else np.nan
        g["power_pct_first"] = 100.0 * g["mean_power_w"] / first
        last = ok["mean_power_w"].iloc[-1] if len(ok) else np.nan
        g["decline_pct"] = 100.0 * (1.0 - last / first)
        parts.append(g[cols])
    return pd.concat(parts, ignore_index=True)


def trial_trace(state: TrialState) -> pd.DataFrame:
    """The merged signals of one analysed trial (the right leg's), as ``cycling_trace`` rows."""
    s, net, synced = state.signals, state.analysis.net, state.sync
    t2 = s.time_c2_s
    frame = pd.DataFrame({
        "trial_id": state.row["trial_id"], "time_s": t2 - t2[0],
        "crank_deg": np.mod(s.crank_deg, 360.0), "stim": s.stim.astype(int),
        "switch_v": state.loaded.channels["switch"], "pedal_abs_r_deg": s.right.pedal_abs_deg,
        "fx_r_n": s.right.fx_n, "fy_r_n": s.right.fy_n, "torque_r_nm": s.right.torque_nm,
        "passive_torque_r_nm": net.right.passive_torque_nm, "net_torque_r_nm": net.right.torque_nm,
        "power_w": net.power_w, "in_power_window": state.analysis.power.in_window,
        "pedal_gap_r": s.right.pedal.gap_mask, "in_stall": s.in_stall})
    a = synced.alignment
    c2_of_c1 = a.pairs_c1 + a.offset_s + synced.drift * (a.pairs_c1 - a.t_ref_s)
    k = np.clip(np.round((c2_of_c1 - t2[0]) * state.loaded.fs_hz).astype(int), 0, len(frame) - 1)
    frame["c1_switch_crossing"] = False
    frame.loc[k, "c1_switch_crossing"] = True
    return frame


def _crank_samples(state: TrialState) -> pd.DataFrame:
    t2 = state.signals.time_c2_s
    idx = np.arange(0, t2.size, CRANK_TABLE_STEP)
    return pd.DataFrame({**{k: state.row[k] for k in TRIAL_KEYS}, "sample": idx,
                         "c2_time_s": t2[idx], "crank_deg": state.signals.crank_deg[idx]})


def _with_sweeps(table: pd.DataFrame, sweeps: pd.DataFrame) -> pd.DataFrame:
    """``table`` with ``sweep`` and ``sweep_source`` (:func:`.sweeps.assign_sweeps`).

    They go after ``offset_set_deg``, in place of trials.csv's own ``sweep`` if it was carried.
    """
    if table.empty or "trial_id" not in table.columns:
        return table
    table = table.drop(columns=["sweep", "sweep_source"], errors="ignore")
    by_id = sweeps.set_index("trial_id")
    at = (table.columns.get_loc("offset_set_deg") + 1 if "offset_set_deg" in table
          else len(table.columns))
    table.insert(at, "sweep", table["trial_id"].map(by_id["sweep"]).fillna("").astype(object))
    table.insert(at + 1, "sweep_source",
                 table["trial_id"].map(by_id["sweep_source"]).fillna("").astype(object))
    return table


@dataclass
class _Collected:
    """The stage's rows, gathered session by session."""

    rows: list
    qa: list
    profiles: list
    sessions: list
    crank: list
    trace: pd.DataFrame | None = None


def _collect(ctx: Context, out: _Collected, subject: str, session: str,
             res: SessionResult) -> None:
    """Add one session's trial rows, QA, crank samples, trace and session row to ``out``."""
    settings = ctx.study.settings
    max_rms = settings.qa.max_sync_residual_ms
    for st in res.trials:
        if not st.ok:
            ctx.report_failure(st.row["trial_id"], st.error)
        qa = list(st.qa) + _sync_qa(st, max_sync_residual_ms=max_rms,
                                    max_packet_gap_ms=settings.cycling.max_packet_gap_ms)
        out.qa += qa
        row = _trial_row(st, qa, max_rms)
        out.rows.append(row)
        if st.ok:
            out.crank.append(_crank_samples(st))
            if out.trace is None and _active(st.row) and row["included"]:
                out.trace = trial_trace(st)
    out.sessions.append({"subject": subject, "session": session, **res.session_row})
    if res.session_row["drift_trials"] == 0 and res.session_row["n_synchronised"]:
        # the session's own row: its trial id names the subject and session
        at = where_session(subject, session, _STAGE) | {"trial_id": f"{subject}/{session}"}
        out.qa.append(check(at, "clock_drift", "warn",
                            message="too few synchronised trials to estimate the clock drift; "
                                    "none applied"))
    out.profiles += res.profiles


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    """The stage: every valid cycling trial, session by session, into the stage's tables."""
    study = ctx.study
    trials = study.valid_trials
    trials = trials[trials["session"].map(is_cycling)]
    trials = trials[~trials["trial_id"].isin(set(ctx.failed_trials))]
    out = _Collected([], [], [], [], [])
    sessions_in_order = list(trials.groupby(["subject", "session"], sort=True))
    for (subject, session), group in ctx.iterate(sessions_in_order, "Cycling sessions"):
        _collect(ctx, out, subject, session, analyse_session(ctx, group))
    trial_table = carry_trial_columns(pd.DataFrame(out.rows), study.trials)
    # each trial's sweep of the searching strategy (003 §4.4.3), from trials.csv's rows (also
    # those set aside), so that a failed trial leaves its neighbours' runs intact; computed
    # after the carry so it replaces trials.csv's own `sweep` column, which it takes into account
    sweeps, sweep_qa = assign_sweeps(study.trials[study.trials["session"].map(is_cycling)])
    trial_table = _with_sweeps(trial_table, sweeps)
    profile_table = (_with_sweeps(carry_trial_columns(pd.concat(out.profiles, ignore_index=True),
                                                      study.trials), sweeps)
                     if out.profiles else pd.DataFrame(columns=[*TRIAL_KEYS, "angle_deg",
                                                                "net_torque_nm"]))
    return {
        "cycling_trials": trial_table,
        "cycling_profiles": profile_table,
        "cycling_sessions": pd.DataFrame(out.sessions),
        "cycling_fatigue": _fatigue(trial_table) if len(trial_table) else pd.DataFrame(),
        "cycling_crank": pd.concat(out.crank, ignore_index=True) if out.crank else
        pd.DataFrame(columns=[*TRIAL_KEYS, "sample", "c2_time_s", "crank_deg"]),
        "cycling_trace": out.trace if out.trace is not None else
        pd.DataFrame(columns=["trial_id", "time_s", "crank_deg"]),
        "qa": qa_rows(out.qa + sweep_qa),
    }
