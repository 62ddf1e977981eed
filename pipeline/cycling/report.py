"""The report's cycling section, drawn from processed tables only (``cycling_*``)."""

from __future__ import annotations

import html

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..render import Tables, figure_html, table_html

__all__ = ["cycling_section", "trace_figure"]


def trace_figure(trace: pd.DataFrame, title: str):
    """The merged signals of one trial, annotated (the report's figure and ``nmes inspect``'s).

    Crank and switch with Computer 1's crossings, stimulation, pedal forces, gross, passive and
    net torque, and power over the power window.
    """
    t = trace["time_s"].to_numpy()
    fig, axes = plt.subplots(5, 1, figsize=(9, 8.5), sharex=True)
    ax = axes[0]
    ax.plot(t, trace["crank_deg"], lw=0.7, color="#1f4e79", label="crank (resampled)")
    ax2 = ax.twinx()
    ax2.plot(t, trace["switch_v"], lw=0.6, color="#999999", label="switch (C2)")
    cross = trace["c1_switch_crossing"].astype(bool)
    ax.plot(t[cross], np.full(cross.sum(), 320.0), "v", color="#c00000", ms=4,
            label="C1 crank at switch angle")
    ax.set_ylabel("crank [deg]", fontsize=8)
    ax2.set_ylabel("switch [V]", fontsize=8)
    ax.legend(fontsize=6, loc="upper left")
    axes[1].fill_between(t, 0, trace["stim"], step="post", color="#f4b183", label="stimulation")
    axes[1].plot(t, trace["pedal_gap_r"].astype(int) * 0.5, lw=0.6, color="#548235",
                 label="pedal gap filled")
    axes[1].set_ylabel("flags", fontsize=8)
    axes[1].legend(fontsize=6, loc="upper right")
    axes[2].plot(t, trace["fx_r_n"], lw=0.7, label="Fx right")
    axes[2].plot(t, trace["fy_r_n"], lw=0.7, label="Fy right (down +)")
    axes[2].set_ylabel("force [N]", fontsize=8)
    axes[2].legend(fontsize=6, loc="upper right")
    axes[3].plot(t, trace["torque_r_nm"], lw=0.7, label="gross")
    axes[3].plot(t, trace["passive_torque_r_nm"], lw=0.7, label="passive")
    axes[3].plot(t, trace["net_torque_r_nm"], lw=0.9, label="net")
    axes[3].axhline(0, color="k", lw=0.4)
    axes[3].set_ylabel("crank torque [N·m]", fontsize=8)
    axes[3].legend(fontsize=6, loc="upper right")
    win = trace["in_power_window"].astype(bool).to_numpy()
    axes[4].plot(t, trace["power_w"], lw=0.6, color="#7f7f7f")
    if win.any():
        axes[4].axvspan(t[win][0], t[win][-1], color="#ddebf7", label="six revolutions")
        axes[4].axhline(float(trace.loc[win, "power_w"].mean()), color="#c00000", lw=0.8,
                        label="mean power")
    axes[4].set_ylabel("power [W]", fontsize=8)
    axes[4].set_xlabel("Computer 2 time from first sample [s]", fontsize=8)
    axes[4].legend(fontsize=6, loc="upper right")
    for a in axes:
        a.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def _summary(trials: pd.DataFrame) -> str:
    """How many trials were processed and included, and those that could not be processed."""
    failed = trials[trials["status"] != "ok"]
    text = (f"<p>{len(trials)} cycling trials, {len(trials) - len(failed)} synchronised and "
            f"processed, {int(trials['included'].sum())} included in results.</p>")
    if len(failed):
        text += ("<h3>Trials that could not be processed</h3>"
                 + table_html(failed[["trial_id", "error"]]))
    return text


def _session_clocks(sessions: pd.DataFrame | None) -> str:
    """The ``cycling_sessions`` table (drift and offsets per session)."""
    if sessions is None or not len(sessions):
        return ""
    return "<h3>Clock synchronisation per session</h3>" + table_html(sessions)


def _sync_residuals(ok: pd.DataFrame) -> str:
    """The processed trials' pairing residuals by session, and their synchronisation columns."""
    if not len(ok):
        return ""
    sync_cols = [c for c in ("trial_id", "sync_resolution", "sync_offset_source", "sync_pairs",
                             "sync_rms_ms", "sync_max_ms", "sync_offset_s", "c1_stalls",
                             "c1_dropped_packets", "qa_flags") if c in ok.columns]
    fig, ax = plt.subplots(figsize=(8, 2.6))
    for (subject, session), g in ok.groupby(["subject", "session"]):
        ax.plot(g["trial"], g["sync_rms_ms"], "o-", ms=3, lw=0.6, label=f"{subject} {session}")
    ax.set_xlabel("trial", fontsize=8)
    ax.set_ylabel("pairing RMS residual [ms]", fontsize=8)
    ax.legend(fontsize=6, ncol=3)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    return figure_html(fig, "sync residuals") + table_html(ok[sync_cols])


def _profile_figures(profiles: pd.DataFrame | None, trials: pd.DataFrame) -> str:
    """Per session and muscle, the included trials' mean net torque profile per firing angles."""
    if profiles is None or not len(profiles):
        return ""
    merged = profiles.merge(trials[["trial_id", "muscle", "onset_set_deg", "offset_set_deg",
                                    "included"]].rename(columns={"muscle": "muscle_"}),
                            on="trial_id", how="left")
    merged = merged[merged["included"].fillna(False).astype(bool)]
    parts = []
    for (session, muscle), g in merged.groupby(["session", "muscle_"]):
        if not muscle:
            continue
        fig, ax = plt.subplots(figsize=(8, 2.8))
        for (on, off), h in g.groupby(["onset_set_deg", "offset_set_deg"]):
            m = h.groupby("angle_deg")["net_torque_nm"].mean()
            ax.plot(m.index, m.values, lw=0.8, label=f"{on:g}–{off:g}°")
        ax.axhline(0, color="k", lw=0.4)
        ax.set_xlabel("crank angle [deg from TDC]", fontsize=8)
        ax.set_ylabel("net crank torque [N·m]", fontsize=8)
        ax.set_title(f"{session}, {muscle}: mean net torque by firing angles (all subjects)",
                     fontsize=9)
        ax.legend(fontsize=5, ncol=4)
        ax.tick_params(labelsize=7)
        fig.tight_layout()
        parts.append(figure_html(fig, f"profiles {session} {muscle}"))
    return "".join(parts)


def _power_vs_angles(ok: pd.DataFrame) -> str:
    """The included active sweep trials' mean power against measured onset and offset angles."""
    if "mean_power_w" not in ok.columns:  # no trial got as far as power
        ok = ok.assign(mean_power_w=np.nan)
    act = ok[(ok["active"] == 1) & ok["included"].astype(bool) & ok["mean_power_w"].notna()]
    sweeps = act[act["session"] != "cycling1"]
    if not len(sweeps):
        return ""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3))
    for muscle, g in sweeps.groupby("muscle"):
        err = g["mean_power_ci95_w"] if "mean_power_ci95_w" in g else None
        for ax, x in ((axes[0], g["stim_on_deg"]), (axes[1], g["stim_off_deg"])):
            ax.errorbar(x, g["mean_power_w"], yerr=err, fmt="o", ms=3, elinewidth=0.5,
                        label=muscle)
    axes[0].set_xlabel("measured onset angle [deg]", fontsize=8)
    axes[1].set_xlabel("measured offset angle [deg]", fontsize=8)
    for a in axes:
        a.set_ylabel("mean power [W]", fontsize=8)
        a.tick_params(labelsize=7)
        a.legend(fontsize=6)
    fig.tight_layout()
    return ("<h3>Power against firing angles</h3><p>Bars: each trial's 95 % interval "
            "of mean power from measurement noise (<code>mean_power_ci95_w</code>).</p>"
            + figure_html(fig, "power vs angles"))


def _fatigue(fatigue: pd.DataFrame | None) -> str:
    """Session 1's mean power against time per subject, and each subject's decline."""
    if fatigue is None or not len(fatigue):
        return ""
    fig, ax = plt.subplots(figsize=(6, 2.8))
    for subject, g in fatigue.groupby("subject"):
        ax.plot(g["time_min"], g["power_pct_first"], "o-", ms=3, label=subject)
    ax.set_xlabel("time [min]", fontsize=8)
    ax.set_ylabel("mean power [% of first sample]", fontsize=8)
    ax.legend(fontsize=6)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    summary = fatigue.groupby("subject")["decline_pct"].first().reset_index()
    return "<h3>Fatigue (session 1)</h3>" + figure_html(fig, "fatigue") + table_html(summary)


def _merged_trace(trace: pd.DataFrame | None) -> str:
    """The ``cycling_trace`` trial's merged signals (:func:`trace_figure`)."""
    if trace is None or not len(trace):
        return ""
    tid = str(trace["trial_id"].iloc[0])
    return (f"<h3>Merged signals: {html.escape(tid)}</h3>"
            + figure_html(trace_figure(trace, tid), tid))


def cycling_section(tables: Tables) -> str | None:
    """The report's FES-cycling section, or None without cycling trials.

    Trial counts and failures, the session clocks, synchronisation residuals, net torque
    profiles, power against firing angles, session 1's fatigue and one trial's merged signals.
    """
    trials = tables.get("cycling_trials")
    if trials is None or trials.empty:
        return None
    ok = trials[trials["status"] == "ok"]
    return "".join([
        "<h2>FES cycling</h2>",
        _summary(trials),
        _session_clocks(tables.get("cycling_sessions")),
        _sync_residuals(ok),
        _profile_figures(tables.get("cycling_profiles"), trials),
        _power_vs_angles(ok),
        _fatigue(tables.get("cycling_fatigue")),
        _merged_trace(tables.get("cycling_trace")),
    ])
