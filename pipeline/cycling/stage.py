"""The FES-cycling stage: each session's trials through the steps, and the stage's tables.

Seed 003 §4.4.4. The package docstring (:mod:`pipeline.cycling`) lists the steps and the modules
that hold them; here :func:`analyse_session` takes one subject × session through them, reading
their numbers from the study's settings (``cycling.*``, ``filter.*``, ``qa.*``), and :func:`run`
gathers every session into the tables.

Tables: ``cycling_trials``, ``cycling_profiles``, ``cycling_sessions``, ``cycling_fatigue``,
``cycling_crank``, ``cycling_trace`` and ``qa`` rows; docs/methods.md §6 lists every column.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ..io import RawFormatError
from ..qa import TRIAL_KEYS, check, qa_rows, where, where_session
from ..runner import Context, carry_trial_columns
from ..study import CyclingSettings, Study, is_cycling
from . import sync
from .alignment import start_trial, synchronise_session
from .analysis import analyse_trial, analysis_qa
from .passive import choose_passive, passive_profile
from .results import (SIDES, STAGE_NAME, MergedSignals, PassiveProfile, TrialAnalysis,
                      TrialState, is_active)
from .signals import merge_trial
from .sweeps import assign_sweeps

__all__ = ["CRANK_TABLE_STEP", "TABLES", "SessionResult", "analyse_session", "run", "session_tables",
           "trial_trace"]

CRANK_TABLE_STEP = 25          # cycling_crank keeps every 25th Computer 2 sample (10 Hz)
TABLES = ("cycling_trials", "cycling_profiles", "cycling_sessions", "cycling_fatigue",
          "cycling_crank", "cycling_trace")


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
               for st in states if st.ok and not is_active(st.row)]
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
    a, c1, at = state.sync.alignment, state.loaded.c1, where(state.row, STAGE_NAME)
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
            if out.trace is None and is_active(st.row) and row["included"]:
                out.trace = trial_trace(st)
    out.sessions.append({"subject": subject, "session": session, **res.session_row})
    if res.session_row["drift_trials"] == 0 and res.session_row["n_synchronised"]:
        # the session's own row: its trial id names the subject and session
        at = where_session(subject, session, STAGE_NAME) | {"trial_id": f"{subject}/{session}"}
        out.qa.append(check(at, "clock_drift", "warn",
                            message="too few synchronised trials to estimate the clock drift; "
                                    "none applied"))
    out.profiles += res.profiles


def session_tables(ctx: Context, unit: tuple[str, str, pd.DataFrame]) -> _Collected:
    """One subject × session through :func:`analyse_session`, as its rows of the stage's
    tables: a unit of :meth:`Context.map <pipeline.runner.Context.map>`. Only these rows leave
    the unit; the trials' signals do not outlive it."""
    subject, session, rows = unit
    out = _Collected([], [], [], [], [])
    _collect(ctx, out, subject, session, analyse_session(ctx, rows))
    return out


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    """The stage: every valid cycling trial, session by session, into the stage's tables."""
    study = ctx.study
    trials = study.valid_trials
    trials = trials[trials["session"].map(is_cycling)]
    trials = trials[~trials["trial_id"].isin(set(ctx.failed_trials))]
    out = _Collected([], [], [], [], [])
    units = [ctx.unit(group, (subject, session, group))
             for (subject, session), group in trials.groupby(["subject", "session"], sort=True)]
    for part in ctx.map(session_tables, units, "Cycling"):
        if part is None:            # its worker died: its trials are failed, said in qa
            continue
        out.rows += part.rows
        out.qa += part.qa
        out.profiles += part.profiles
        out.sessions += part.sessions
        out.crank += part.crank
        if out.trace is None:
            out.trace = part.trace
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
