"""The Biodex section of the report, and the annotated trial figure shared with ``nmes inspect``.

Reads only processed tables: ``biodex_torque_angle``, ``biodex_isokinetic``,
``biodex_contractions``, ``biodex_trace`` (seed 000 Figs. 2, 3, 5; 003 Table 4.3.6.1).
"""

from __future__ import annotations

import html

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..render import Tables, figure_html, table_html

__all__ = ["EVENT_STYLE", "TIMING_SUMMARY", "biodex_section", "plot_trace"]

EVENT_STYLE = [  # column, label, colour
    ("stim_on_s", "stim on", "#2ca02c"), ("time_torque_on_s", "torque on", "#1f77b4"),
    ("time_up50_s", "up 50 %", "#9ecae1"), ("time_up95_s", "up 95 %", "#6baed6"),
    ("stim_off_s", "stim off", "#d62728"), ("time_torque_declined_s", "declined", "#ff7f0e"),
    ("time_down50_s", "down 50 %", "#fdae6b"), ("time_down95_s", "down 95 %", "#fd8d3c"),
]

TIMING_SUMMARY = ["rise_delay_ms", "rt50_ms", "rt95_ms", "rr50_nm_per_s", "rr95_nm_per_s",
                  "fall_delay_ms", "ft50_ms", "ft95_ms", "fr50_nm_per_s", "fr95_nm_per_s",
                  "net_torque_nm"]


def _mark_events(ax, c: pd.Series, t0: float, labelled: set | None = None) -> None:
    for column, label, colour in EVENT_STYLE:
        if column in c and np.isfinite(c[column]):
            show = labelled is not None and label not in labelled
            ax.axvline(c[column] - t0, color=colour, lw=0.8, ls="--",
                       label=label if show else None)
            if labelled is not None:
                labelled.add(label)


def _mark_levels(ax, c: pd.Series, t0: float) -> None:
    on, off = c["stim_on_s"] - t0, c["stim_off_s"] - t0
    windows = {"torque_rest_nm": (on - 1.0, on), "active_torque_nm": (on + 0.5, on + 1.5),
               "torque_stim_off_nm": (off - 0.05, off + 0.05)}
    if "reference_entry_s" in c and np.isfinite(c["reference_entry_s"]):
        windows = {"active_torque_nm": (c["reference_entry_s"] - t0, c["reference_exit_s"] - t0)}
        ax.axvspan(*windows["active_torque_nm"], color="#9467bd", alpha=0.25, lw=0)
    for level, (start, stop) in windows.items():
        if level in c and np.isfinite(c[level]):
            ax.hlines(c[level], start, stop, color="#9467bd", lw=2.5)


def plot_trace(trace: pd.DataFrame, contractions: pd.DataFrame, title: str):
    """Torque, current and knee angle of one trial with every detected event marked.

    Top: the whole trial; below it, the first contraction's onset and offset at full resolution,
    where the delays are read. Dashed lines: the event times of Table 4.3.6.1; purple bars: the
    rest, active-torque and stim-off averaging windows at their levels; shading: the
    reference-angle window of an isokinetic contraction. Excluded contractions carry their reason.
    """
    fig = plt.figure(figsize=(10, 8))
    grid = fig.add_gridspec(4, 2, height_ratios=[2.2, 1.8, 0.9, 0.9])
    ax = fig.add_subplot(grid[0, :])
    zoom_on, zoom_off = fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[1, 1])
    ax_i = fig.add_subplot(grid[2, :], sharex=ax)
    ax_a = fig.add_subplot(grid[3, :], sharex=ax)
    t = trace["time_s"].to_numpy()
    t0 = t[0]
    torque = trace["torque_nm"].to_numpy()
    for a in (ax, zoom_on, zoom_off):
        a.plot(t - t0, torque, lw=0.6, color="#333", marker="." if a is not ax else None,
               ms=1.5)
    ax_i.plot(t - t0, trace["current_ma"], lw=0.6, color="#555")
    ax_a.plot(t - t0, trace["knee_deg"], lw=0.8, color="#555")
    labelled: set = set()
    for _, c in contractions.iterrows():
        _mark_events(ax, c, t0, labelled)
        _mark_levels(ax, c, t0)
        for column in ("stim_on_s", "stim_off_s"):
            if np.isfinite(c[column]):
                ax_i.axvline(c[column] - t0, color="#999", lw=0.8, ls="--")
        reason = c.get("exclusion_reason") or c.get("contraction_flags")
        if reason:  # the first clause only; the full reason is in the tables
            short = reason.split(",")[0].split(";")[0]
            ax.annotate(f"excluded: {short[:38]}", (c["stim_on_s"] - t0, 0.98),
                        xycoords=("data", "axes fraction"), va="top", ha="right", fontsize=5.5,
                        color="#d62728", rotation=90, annotation_clip=True)
    if len(contractions):
        first = contractions.iloc[0]
        for a, centre, span in ((zoom_on, first["stim_on_s"], (-0.15, 0.35)),
                                (zoom_off, first["stim_off_s"], (-0.1, 0.5))):
            if not np.isfinite(centre):
                a.set_visible(False)
                continue
            _mark_events(a, first, t0)
            _mark_levels(a, first, t0)
            lo, hi = centre - t0 + span[0], centre - t0 + span[1]
            a.set_xlim(lo, hi)
            inside = (t - t0 >= lo) & (t - t0 <= hi)
            if inside.any():
                pad = 0.05 * (np.ptp(torque[inside]) + 1e-9)
                a.set_ylim(torque[inside].min() - pad, torque[inside].max() + pad)
            a.set_title("first contraction: " + ("onset" if a is zoom_on else "offset"),
                        fontsize=8)
            a.tick_params(labelsize=7)
    else:
        zoom_on.set_visible(False)
        zoom_off.set_visible(False)
    ax.set_ylabel("torque [N·m]")
    ax_i.set_ylabel("current [mA]")
    ax_a.set_ylabel("knee [deg]")
    ax_a.set_xlabel("time from the first sample [s]")
    if labelled:
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def _mean_sd(frame: pd.DataFrame, by: str, value: str) -> pd.DataFrame:
    return frame.groupby(by)[value].agg(["mean", "std", "count"]).reset_index()


def _errorbar(ax, summary: pd.DataFrame, x: str, label: str | None = None):
    ax.errorbar(summary[x], summary["mean"], yerr=summary["std"].fillna(0), marker="o",
                capsize=3, lw=1, label=label)


def biodex_section(tables: Tables) -> str | None:
    angle = tables.get("biodex_torque_angle")
    contractions = tables.get("biodex_contractions")
    if angle is None or contractions is None or contractions.empty:
        return None
    parts = ["<h2>Biodex knee extension</h2>"]
    if len(angle):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        _errorbar(axes[0], _mean_sd(angle, "angle_deg", "net_torque_nm"), "angle_deg")
        _errorbar(axes[1], _mean_sd(angle, "angle_deg", "net_torque_normalised"), "angle_deg")
        axes[0].set_ylabel("net torque [N·m]")
        axes[1].set_ylabel("net torque / subject's max")
        for ax in axes:
            ax.set_xlabel("knee angle [deg flexion]")
        fig.suptitle("Isometric torque–angle, mean ± SD across subjects (cf. seed 000 Fig. 3)",
                     fontsize=9)
        fig.tight_layout()
        parts.append(figure_html(fig, "torque-angle"))
    velocity = tables.get("biodex_isokinetic")
    if velocity is not None and len(velocity):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        passive = velocity[velocity["velocity_dps"] > 0]
        if "passive_torque_nm" in passive:
            _errorbar(axes[0], _mean_sd(passive, "velocity_dps", "passive_torque_nm"),
                      "velocity_dps")
        _errorbar(axes[1], _mean_sd(velocity, "velocity_dps", "net_torque_nm"), "velocity_dps")
        axes[0].set_ylabel("passive torque at 60° [N·m]")
        axes[1].set_ylabel("net torque at 60° [N·m]")
        for ax in axes:
            ax.set_xlabel("extension velocity [°/s] (0: isometric)")
        fig.suptitle("Isokinetic: passive (cf. seed 000 Fig. 2) and net torque (Fig. 5) at the "
                     "reference angle", fontsize=9)
        fig.tight_layout()
        parts.append(figure_html(fig, "torque-velocity"))
        parts.append(table_html(velocity))
    iso = contractions[(contractions["session"] == "isometric") & contractions["included"]]
    if len(iso):
        per_subject = iso.groupby(["subject", "angle_deg"])[TIMING_SUMMARY].mean()
        summary = per_subject.groupby("angle_deg").agg(["mean", "std"])
        summary.columns = [f"{a} {b}" for a, b in summary.columns]
        parts.append("<h3>Timing parameters by knee angle (Table 4.3.6.2), mean and SD across "
                     "subjects of per-subject means</h3>" + table_html(summary.reset_index()))
    excluded = contractions[~contractions["included"]]
    if len(excluded):
        parts.append(f"<h3>{len(excluded)} contractions excluded</h3>" + table_html(
            excluded[["trial_id", "contraction", "exclusion_reason"]]))
    trace = tables.get("biodex_trace")
    if trace is not None and len(trace):
        trial_id = trace["trial_id"].iloc[0]
        fig = plot_trace(trace, contractions[contractions["trial_id"] == trial_id], trial_id)
        parts.append(f"<h3>Detected events, {html.escape(trial_id)}</h3>"
                     "<p>`nmes inspect TRIAL` draws this figure for any trial.</p>"
                     + figure_html(fig, trial_id))
    return "".join(parts)
