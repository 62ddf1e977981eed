"""The reading stage's report sections: the raw signals and the inventory (the appendix)."""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from ..render import Report, display_points, pyplot

__all__ = ["inventory_section", "signals_section"]

#: Below this peak-to-peak range a channel is drawn on at least this span, so that a constant
#: signal's noise is not blown up to fill its panel (the knee angle of an isometric trial).
MIN_SPAN = {"N·m": 5.0, "mA": 10.0, "V": 1.0, "deg": 10.0, "N": 10.0, "rpm": 5.0, "A": 0.5,
            "count": 1.0}


def _channel_label(computer: str, channel: str) -> str:
    return channel if computer == "main" else f"C1 {channel}"


def _panels(shape: tuple[int, int], height: float, made: dict):
    """A figure of ``shape`` (rows, columns) panels sharing x, with fixed margins. One made for
    an earlier session (``made``, by shape) is emptied and used again, drawing the same bytes as
    a new one: the sessions share two or three shapes, and making axes and their ticks is a
    tenth of this section's time."""
    plt = pyplot()
    key = shape
    if key not in made:
        fig, axes = plt.subplots(*shape, figsize=(10, height), squeeze=False, sharex=True)
        # fixed margins: a layout engine over a dozen axes costs seconds per figure
        fig.subplots_adjust(left=0.09, right=0.985, top=1 - 0.55 / height, bottom=0.5 / height,
                            hspace=0.55, wspace=0.25)
        made[key] = fig, axes
        return fig, axes
    fig, axes = made[key]
    for legend in list(fig.legends):
        legend.remove()
    for row, line in enumerate(axes):
        for ax in line:
            for collection in list(ax.collections):
                collection.remove()
            ax.set_visible(True)
            ax.set_xscale("linear")     # the default locators and formatters again
            ax.set_yscale("linear")
            ax.relim()                  # no data: limits from what is drawn next
            ax.autoscale(True)
            ax.set_xlabel("")
            ax.xaxis.set_tick_params(labelbottom=row == shape[0] - 1)   # as subplots sets it
    return fig, axes


def _session_figure(report: Report, session: str, frame: pd.DataFrame, made: dict):
    """One panel per channel that varies, each subject's trial in the subject's colour; returns
    (figure or None, the constant channels, the channels without a valid sample). ``made``:
    the figures of earlier sessions, by shape (:func:`_panels`)."""
    keys = list(frame[["computer", "channel"]].drop_duplicates().itertuples(index=False,
                                                                          name=None))
    values = frame.groupby(["computer", "channel"], sort=False)["value"]
    low, high = values.min(), values.max()          # NaN: no sample in any trial shown
    absent = [k for k in keys if np.isnan(low[k])]
    flat = [k for k in keys if k not in absent and low[k] == high[k]]
    drawn = [k for k in keys if k not in flat and k not in absent]
    if not drawn:
        return None, flat, absent
    plt = pyplot()
    from matplotlib.collections import LineCollection
    n_cols = 2 if len(drawn) > 3 else 1
    n_rows = -(-len(drawn) // n_cols)
    height = 1.35 * n_rows + 0.9
    fig, axes = _panels((n_rows, n_cols), height, made)
    subjects = list(frame["subject"].unique())
    for ax, (computer, channel) in zip(axes.ravel(), drawn):
        part = frame[(frame["computer"] == computer) & (frame["channel"] == channel)]
        lines, colours = [], []
        for subject, g in part.groupby("subject", sort=False):
            x, y = display_points(g["time_s"].to_numpy(), g["value"].to_numpy(), 700)
            lines.append(np.column_stack([x, y]))
            colours.append(report.subject_colour(subject))
        # one artist per panel, not one per subject: the subjects in order, drawn as lines are
        # (projecting caps, round joins)
        ax.add_collection(LineCollection(lines, colors=colours, linewidths=0.6,
                                         capstyle="projecting", joinstyle="round"))
        unit = part["unit"].iloc[0]
        low, high = float(np.nanmin(part["value"])), float(np.nanmax(part["value"]))
        floor = MIN_SPAN.get(unit, 0.0)
        if high - low < floor:
            mid = (high + low) / 2
            ax.set_ylim(mid - floor / 2, mid + floor / 2)
        ax.set_ylabel(f"{_channel_label(computer, channel)} [{unit}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.locator_params(axis="y", nbins=3)
    for ax in axes.ravel()[len(drawn):]:
        ax.set_visible(False)
    for ax in axes.ravel()[:len(drawn)][-n_cols:]:     # the lowest drawn axes of each column
        ax.set_xlabel("time from the trial's first sample [s]", fontsize=8)
        ax.xaxis.set_tick_params(labelbottom=True)
    handles = [plt.Line2D([], [], color=report.subject_colour(s), lw=1.5) for s in subjects]
    fig.legend(handles, subjects, loc="upper center", ncol=min(len(subjects), 10), fontsize=8,
               frameon=False, bbox_to_anchor=(0.5, 1.0))
    return fig, flat, absent


def signals_section(report: Report) -> str | None:
    """Per session, the first readable trial of each subject, calibrated and decimated; channels
    that are constant in every trial shown are named, not drawn."""
    previews = report.get("signal_previews")
    if previews is None or previews.empty:
        return None
    parts = ["<h2>Raw signals</h2><p>For each session, the first readable trial of each subject "
             "(table <code>signal_previews</code>): every calibrated channel, one colour per "
             "subject, reduced for display to each interval's minimum and maximum.</p>"]
    made: dict = {}
    for session, frame in previews.groupby("session", sort=False):
        trials = list(frame["trial_id"].unique())
        fig, flat, absent = _session_figure(report, session, frame, made)
        parts.append(f"<h3>Raw signals: {html.escape(session)}</h3>")
        if absent:
            names = ", ".join(_channel_label(c, ch) for c, ch in absent)
            parts.append(f"<p>No valid sample in any trial shown, not drawn: "
                         f"{html.escape(names)}.</p>")
        if flat:
            names = ", ".join(_channel_label(c, ch) for c, ch in flat)
            values = frame[pd.MultiIndex.from_frame(frame[["computer", "channel"]]).isin(flat)]
            constant = sorted(set(np.round(values["value"].dropna(), 6)))
            said = (f" (value {constant[0]:g})" if len(constant) == 1 else "")
            parts.append(f"<p>Constant in every trial shown, not drawn: {html.escape(names)}"
                         f"{said}.</p>")
        if fig is not None:
            caption = (f"Session {session}: calibrated channels of {len(trials)} trials "
                       f"({', '.join(trials)}), one per subject (n = "
                       f"{frame['subject'].nunique()} subjects), against time from each trial's "
                       "first sample [s]; units on each axis.")
            parts.append(report.figure(fig, f"raw-{session}", caption))
    return "".join(parts)


def inventory_section(report: Report) -> str | None:
    """Every trial: files read, rates, durations, Computer 1 packets, the lowest calibration R²
    and errors (the full table, with R² per channel, is ``inventory.csv``)."""
    inventory = report.get("inventory")
    if inventory is None:
        return None
    columns = [c for c in ("trial_id", "read_status", "rate_hz", "n_samples", "duration_s",
                           "c1_packets", "c1_max_interval_ms", "saturated_samples")
               if c in inventory.columns]
    shown = inventory[columns].copy()
    r2 = inventory[[c for c in inventory.columns if c.startswith("r2_")]]
    if r2.shape[1]:
        values = r2.to_numpy(dtype=float, na_value=np.nan)
        has = np.isfinite(values).any(axis=1)
        lowest = np.where(has, np.nanmin(np.where(np.isfinite(values), values, np.inf), axis=1),
                          np.nan)
        shown["calibration_r2_min"] = lowest
        shown["calibration_r2_min_channel"] = [
            r2.columns[int(np.nanargmin(np.where(np.isfinite(v), v, np.inf)))][3:] if h else ""
            for v, h in zip(values, has)]
    if "error" in inventory.columns:
        shown["error"] = inventory["error"]
    return ("<h2>Inventory</h2><p>One row per trial of trials.csv, summarised: the lowest "
            "calibration R² of the trial's channels stands for the per-channel columns, which "
            "are in the CSV with the files, channels and units.</p>"
            + report.table(shown, name="inventory", labels={
                "calibration_r2_min": "lowest calibration R²",
                "calibration_r2_min_channel": "channel"}))
