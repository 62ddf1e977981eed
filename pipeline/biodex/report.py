"""The Biodex section of the report, and the annotated trial figure shared with ``nmes inspect``.

Reads only processed tables: ``biodex_torque_angle``, ``biodex_isokinetic``,
``biodex_contractions``, ``biodex_trace`` (seed 000 Figs. 2, 3, 5; seed 003 Table 4.3.6.1).
"""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from ..registry import KeyResult
from ..render import Report, display_points, pyplot, split_unit

__all__ = ["EVENT_STYLE", "TIMING_SUMMARY", "biodex_section", "flat_channels", "key_results",
           "plot_trace", "timing_summary", "zoomed_contraction"]

#: Each event of Table 4.3.6.1: column, label, colour, line style. Eight distinct colours
#: (Okabe–Ito plus brown and olive); the line style repeats the role (stimulation solid,
#: torque on/declined dashed, 50 % dash-dot, 95 % dotted).
EVENT_STYLE = [
    ("stim_on_s", "stim on", "#009E73", "-"),
    ("time_torque_on_s", "torque on", "#0072B2", "--"),
    ("time_up50_s", "up 50 %", "#E69F00", "-."),
    ("time_up95_s", "up 95 %", "#CC79A7", ":"),
    ("stim_off_s", "stim off", "#D55E00", "-"),
    ("time_torque_declined_s", "declined", "#56B4E9", "--"),
    ("time_down50_s", "down 50 %", "#8C564B", "-."),
    ("time_down95_s", "down 95 %", "#7A7A00", ":"),
]
_ONSET, _OFFSET = EVENT_STYLE[:4], EVENT_STYLE[4:]
WINDOW_COLOUR = "#9467bd"

TIMING_SUMMARY = ["rise_delay_ms", "rt50_ms", "rt95_ms", "rr50_nm_per_s", "rr95_nm_per_s",
                  "fall_delay_ms", "ft50_ms", "ft95_ms", "fr50_nm_per_s", "fr95_nm_per_s",
                  "net_torque_nm"]

#: A channel whose range over the trial is below this is named in a sentence, not drawn.
FLAT_RANGE = {"knee_deg": 1.0, "current_ma": 1.0}

# --- the annotated trial figure -----------------------------------------------------------------


def flat_channels(trace: pd.DataFrame) -> dict[str, str]:
    """The knee-angle and current channels that are flat over the trial, each with a sentence.

    An isometric trial's knee angle varies only by sensor noise (a few tenths of a degree): drawn
    on its own axis that noise fills the panel, so it is stated instead.
    """
    notes = {}
    for column, what, unit in (("knee_deg", "knee angle", "°"), ("current_ma", "current", " mA")):
        values = trace[column].to_numpy(dtype=float) if column in trace else np.array([])
        values = values[np.isfinite(values)]
        if not len(values):
            notes[column] = f"no {what} samples, not drawn"
        elif np.ptp(values) < FLAT_RANGE[column]:
            notes[column] = (f"{what} constant at {values.mean():.1f}{unit} "
                             f"(range {np.ptp(values):.2f}{unit}), not drawn")
    return notes


def _mark_levels(ax, c: pd.Series, t0: float, scale: float = 1.0) -> None:
    # the rest, active-torque and stim-off averaging windows at their levels; the reference
    # window shaded (isokinetic); times relative to t0, multiplied by scale
    on, off = c["stim_on_s"] - t0, c["stim_off_s"] - t0
    windows = {"torque_rest_nm": (on - 1.0, on), "active_torque_nm": (on + 0.5, on + 1.5),
               "torque_stim_off_nm": (off - 0.005, off + 0.005)}
    if "reference_entry_s" in c and np.isfinite(c["reference_entry_s"]):
        windows = {"active_torque_nm": (c["reference_entry_s"] - t0, c["reference_exit_s"] - t0)}
        ax.axvspan(*(scale * w for w in windows["active_torque_nm"]), color=WINDOW_COLOUR,
                   alpha=0.2, lw=0)
    for level, (start, stop) in windows.items():
        if level in c and np.isfinite(c[level]):
            ax.hlines(c[level], scale * start, scale * stop, color=WINDOW_COLOUR, lw=2.5,
                      zorder=4)


def _zoom(ax, t: np.ndarray, torque: np.ndarray, c: pd.Series, centre_column: str,
          span_ms: tuple[float, float], events: list) -> None:
    """Torque at full resolution around one stimulation edge, times in ms from that edge."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    centre = c[centre_column]
    rel_ms = (t - centre) * 1000.0
    inside = (rel_ms >= span_ms[0]) & (rel_ms <= span_ms[1])
    ax.plot(rel_ms[inside], torque[inside], lw=0.7, color="#222", marker=".", ms=2)
    _mark_levels(ax, c, centre, scale=1000.0)
    handles = []
    for column, label, colour, style in events:
        if column in c and np.isfinite(c[column]):
            at = (c[column] - centre) * 1000.0
            ax.axvline(at, color=colour, ls=style, lw=1.3)
            text = label if column == centre_column else f"{label}: {at:+.0f} ms"
            handles.append(Line2D([], [], color=colour, ls=style, lw=1.3, label=text))
    handles.append(Line2D([], [], color=WINDOW_COLOUR, lw=2.5, label="averaging window"))
    entry = c.get("reference_entry_s", np.nan)
    if np.isfinite(entry) and span_ms[0] <= (entry - centre) * 1000.0 <= span_ms[1]:
        handles.append(Patch(color=WINDOW_COLOUR, alpha=0.2, label="reference-angle window"))
    ax.set_xlim(*span_ms)
    if inside.any():
        pad = 0.06 * (np.ptp(torque[inside]) + 1e-9)
        ax.set_ylim(torque[inside].min() - pad, torque[inside].max() + pad)
    edge = "stim on" if centre_column == "stim_on_s" else "stim off"
    ax.set_xlabel(f"time from {edge} [ms]")
    ax.set_ylabel("torque [N·m]")
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=3,
              fontsize=7.5, frameon=False, handlelength=2.2, columnspacing=1.2)


def zoomed_contraction(contractions: pd.DataFrame) -> pd.Series | None:
    """The contraction whose onset and offset :func:`plot_trace` zooms into.

    The first with a stim on and no exclusion reason or flag, else the first with a stim on,
    else None.
    """
    if not len(contractions):
        return None
    timed = contractions[np.isfinite(contractions["stim_on_s"].to_numpy(dtype=float))]
    clean = timed[[not _reason(c) for _, c in timed.iterrows()]]
    timed = clean if len(clean) else timed
    return timed.iloc[0] if len(timed) else None


def plot_trace(trace: pd.DataFrame, contractions: pd.DataFrame, title: str):
    """Torque, current and knee angle of one trial with every detected event marked.

    Top: the whole trial's torque with each contraction's stim on and off and its averaging
    windows, then current and knee angle on the same time axis, each only when it varies (a
    flat channel is named in the title); bottom: one contraction's onset and offset at full
    resolution (the first included one, else the first), where the delays are read, each event
    labelled with its time from stim on or off. Excluded contractions carry their reason.

    Parameters
    ----------
    trace : DataFrame
        ``time_s``, ``torque_nm``, ``current_ma``, ``knee_deg`` of one trial.
    contractions : DataFrame
        That trial's rows of ``biodex_contractions``.
    title : str
        The figure's title (the trial id).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    t = trace["time_s"].to_numpy(dtype=float)
    torque = trace["torque_nm"].to_numpy(dtype=float)
    t0 = t[0] if len(t) else 0.0
    flat = flat_channels(trace)
    zoomed = zoomed_contraction(contractions)
    channels = [c for c in ("current_ma", "knee_deg") if c not in flat]
    # fixed layout in inches (top to bottom): faster than a layout engine on every save
    notes = [*flat.values()] + ([] if len(contractions) else ["no contractions"])
    width, left, right, top = 10.0, 0.8, 0.25, 0.45 + 0.16 * len(notes)
    rows = [("torque", 2.0, 0.1)] + [(c, 0.85, 0.1) for c in channels]
    rows[-1] = (rows[-1][0], rows[-1][1], 0.9 if zoomed is not None else 0.55)
    if zoomed is not None:
        rows.append(("zoom", 1.9, 1.05))
    footnote = _exclusions(contractions)
    height = top + sum(h + gap for _, h, gap in rows) + 0.17 * len(footnote)
    fig = plt.figure(figsize=(width, height))
    y = height - top
    boxes = {}
    for name, h, gap in rows:
        y -= h
        boxes[name] = (left / width, y / height, (width - left - right) / width, h / height)
        y -= gap
    ax = fig.add_axes(boxes["torque"])
    ax.plot(*display_points(t - t0, torque), lw=0.7, color="#222")
    stim = [e for e in EVENT_STYLE if e[0] in ("stim_on_s", "stim_off_s")]
    reference = False
    for _, c in contractions.iterrows():
        for column, _label, colour, style in stim:
            if np.isfinite(c[column]):
                ax.axvline(c[column] - t0, color=colour, ls=style, lw=0.9)
        _mark_levels(ax, c, t0)
        reference |= "reference_entry_s" in c and bool(np.isfinite(c["reference_entry_s"]))
        if _reason(c) and np.isfinite(c["stim_on_s"]):  # the reason is in the footnote
            ax.annotate("excluded", (c["stim_on_s"] - t0, 0.97), xycoords=("data", "axes fraction"),
                        va="top", ha="right", fontsize=7, color="#a40000", rotation=90,
                        annotation_clip=True, bbox={"fc": "white", "ec": "none", "pad": 0.5})
    handles = [Line2D([], [], color=colour, ls=style, lw=0.9, label=label)
               for column, label, colour, style in stim
               if len(contractions) and np.isfinite(contractions[column]).any()]
    handles.append(Line2D([], [], color=WINDOW_COLOUR, lw=2.5,
                          label="averaging window at its level"))
    if reference:
        handles.append(Patch(color=WINDOW_COLOUR, alpha=0.2, label="reference-angle window"))
    if len(contractions):  # on the title's first line, right; the notes below the title
        fig.legend(handles=handles, loc="upper right", ncol=len(handles), fontsize=7.5,
                   frameon=False, borderaxespad=0.0,
                   bbox_to_anchor=(1 - right / width, 1 - 0.08 / height))
    ax.set_title("\n".join([title, *notes]), fontsize=9, loc="left")
    ax.set_ylabel("torque [N·m]")
    last = ax
    for column in channels:
        a = fig.add_axes(boxes[column], sharex=ax)
        a.plot(*display_points(t - t0, trace[column].to_numpy(dtype=float)), lw=0.7,
               color="#555")
        if column == "current_ma":
            for _, c in contractions.iterrows():
                for event, _label, colour, style in stim:
                    if np.isfinite(c[event]):
                        a.axvline(c[event] - t0, color=colour, ls=style, lw=0.7)
        a.set_ylabel("current [mA]" if column == "current_ma" else "knee [°]", fontsize=8)
        last.tick_params(labelbottom=False)
        last = a
    last.set_xlabel("time from the first sample [s]")
    fig.align_ylabels(fig.axes)
    for a in fig.axes:
        a.tick_params(labelsize=8)
    if zoomed is not None:
        x0, y0, w, h = boxes["zoom"]
        gap = 0.8 / width
        half = (w - gap) / 2
        zoom_on = fig.add_axes((x0, y0, half, h))
        zoom_off = fig.add_axes((x0 + half + gap, y0, half, h))
        number = int(zoomed["contraction"]) if "contraction" in zoomed else 1
        _zoom(zoom_on, t, torque, zoomed, "stim_on_s", (-150.0, 350.0), _ONSET)
        zoom_on.set_title(f"contraction {number}: onset", fontsize=9)
        if np.isfinite(zoomed["stim_off_s"]):
            _zoom(zoom_off, t, torque, zoomed, "stim_off_s", (-100.0, 500.0), _OFFSET)
            zoom_off.set_title(f"contraction {number}: offset", fontsize=9)
        else:
            zoom_off.set_axis_off()
            zoom_off.text(0.5, 0.5, "stimulation never stops: no offset", ha="center",
                          transform=zoom_off.transAxes, fontsize=8)
        for a in (zoom_on, zoom_off):
            a.tick_params(labelsize=8)
    for i, line in enumerate(footnote):
        fig.text(left / width, (0.17 * (len(footnote) - i) - 0.05) / height, line, fontsize=7.5,
                 color="#a40000", va="bottom")
    return fig


def _reason(c: pd.Series) -> str:
    for column in ("exclusion_reason", "contraction_flags"):
        value = c.get(column)
        if isinstance(value, str) and value:
            return value
    return ""


def _exclusions(contractions: pd.DataFrame) -> list[str]:
    """One line per exclusion reason of the trial: the contractions it excludes and why."""
    by_reason: dict[str, list[str]] = {}
    for _, c in contractions.iterrows():
        if reason := _reason(c):
            number = str(int(c["contraction"])) if "contraction" in c else "?"
            by_reason.setdefault(reason, []).append(number)
    lines = []
    for reason, numbers in by_reason.items():
        which = "contraction" + ("s " if len(numbers) > 1 else " ") + ", ".join(numbers)
        text = f"excluded, {which}: {reason}"
        lines.append(text if len(text) <= 140 else text[:139] + "…")
    return lines


# --- summaries ----------------------------------------------------------------------------------


def _ordered(report: Report, subjects) -> list[str]:
    order = report.subjects()
    present = [str(s) for s in dict.fromkeys(subjects)]
    return sorted(present, key=lambda s: (order.index(s) if s in order else len(order), s))


def _subjects_and_mean(report: Report, ax, frame: pd.DataFrame, x: str, y: str) -> int:
    # each subject's line in its colour and the across-subject mean ± SD in black; returns
    # the number of subjects drawn
    data = frame.dropna(subset=[x, y])
    subjects = _ordered(report, data["subject"].astype(str))
    xs = np.sort(data[x].unique())
    for subject in subjects:  # reindexed on every x: a missing cell breaks the line
        own = data[data["subject"].astype(str) == subject].groupby(x)[y].mean().reindex(xs)
        ax.plot(xs, own.to_numpy(), marker="o", ms=3.5, lw=1, alpha=0.85,
                color=report.subject_colour(subject), label=subject)
    summary = data.groupby(x)[y].agg(["mean", "std"])
    if len(summary):
        ax.errorbar(summary.index, summary["mean"], yerr=summary["std"].fillna(0.0),
                    color="black", lw=2, marker="s", ms=5, capsize=3, zorder=5,
                    label="mean ± SD")
    ax.tick_params(labelsize=8)
    return len(subjects)


def _missing_cells(frame: pd.DataFrame, x: str, y: str) -> int:
    data = frame.dropna(subset=[x])
    have = data.dropna(subset=[y]).groupby(["subject", x]).size()
    return data["subject"].nunique() * data[x].nunique() - len(have)


def _summary_figure(panels: int):
    # one or two panels with room on the right for the legend (fixed margins: faster than a
    # layout engine on each of the three saves)
    fig, axes = pyplot().subplots(1, panels, figsize=(10, 3.6), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.87, bottom=0.14, top=0.96, wspace=0.27)
    return fig, list(axes[0])


def _outside_legend(fig, ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(0.88, 0.96), fontsize=8,
                   frameon=False, title="subject", title_fontsize=8)


def _torque_angle(report: Report, angle: pd.DataFrame) -> str:
    fig, axes = _summary_figure(2)
    n = _subjects_and_mean(report, axes[0], angle, "angle_deg", "net_torque_nm")
    _subjects_and_mean(report, axes[1], angle, "angle_deg", "net_torque_normalised")
    axes[0].set_ylabel("net torque [N·m]")
    axes[1].set_ylabel("net torque / subject's largest")
    for ax in axes:
        ax.set_xlabel("knee angle [° flexion]")
    _outside_legend(fig, axes[0])
    missing = _missing_cells(angle, "angle_deg", "net_torque_nm")
    gaps = (f"; {missing} subject × angle cells have no included contraction and are not "
            "drawn" if missing else "")
    caption = (f"Isometric net torque (N·m, left) and net torque as a fraction of the subject's "
               f"largest included contraction (right) by knee angle (degrees of flexion): each "
               f"subject's mean of its included contractions in its colour, and the mean ± SD "
               f"across subjects in black (n = {n} subjects{gaps}; cf. seed 000 Fig. 3).")
    return report.figure(fig, "biodex-torque-angle", caption)


def _torque_velocity(report: Report, velocity: pd.DataFrame) -> str:
    reference = report.settings().get("biodex", {}).get("reference_angle_deg", 60.0)
    passive = velocity[velocity["velocity_dps"] > 0]
    has_passive = ("passive_torque_nm" in passive
                   and passive["passive_torque_nm"].notna().any())
    fig, axes = _summary_figure(2 if has_passive else 1)
    net_ax = axes[-1]
    n = _subjects_and_mean(report, net_ax, velocity, "velocity_dps", "net_torque_nm")
    net_ax.set_ylabel(f"net torque at {reference:g}° [N·m]")
    if has_passive:
        _subjects_and_mean(report, axes[0], passive, "velocity_dps", "passive_torque_nm")
        axes[0].set_ylabel(f"passive torque at {reference:g}° [N·m]")
    for ax in axes:
        ax.set_xlabel("extension velocity [°/s] (0: isometric)")
    _outside_legend(fig, net_ax)
    passive_text = ("passive torque (weight removed) of the passive trials (left, seed 000 "
                    "Fig. 2) and " if has_passive else "")
    missing = _missing_cells(velocity, "velocity_dps", "net_torque_nm")
    gaps = (f"; {missing} subject × velocity cells have no included contraction" if missing
            else "")
    caption = (f"Torque at the reference angle ({reference:g}° flexion) by extension velocity "
               f"(°/s): {passive_text}net torque of the stimulated trials "
               f"({'right, ' if has_passive else ''}seed 000 Fig. 5), N·m; each subject in its "
               f"colour, mean ± SD across subjects in black (n = {n} subjects{gaps}).")
    if not has_passive:
        caption += " No passive torque at the reference angle was measured."
    return report.figure(fig, "biodex-torque-velocity", caption)


def timing_summary(contractions: pd.DataFrame) -> pd.DataFrame:
    """Seed 003 Table 4.3.6.2 by knee angle, across subjects.

    The mean and SD across subjects of each subject's mean over its included isometric
    contractions.

    Columns ``angle_deg``, ``n_subjects`` and, for each of :data:`TIMING_SUMMARY`, the stem
    with ``_mean`` / ``_sd`` before the unit suffix (``rise_delay_mean_ms``,
    ``rise_delay_sd_ms``), so that the unit stays the column's last part.
    """
    iso = contractions[(contractions["session"] == "isometric")
                       & contractions["included"].astype(bool)]
    columns = [c for c in TIMING_SUMMARY if c in iso]
    per_subject = iso.groupby(["subject", "angle_deg"])[columns].mean()
    summary = per_subject.groupby("angle_deg").agg(["mean", "std"])
    names = {}
    for column in columns:
        stem, unit = split_unit(column)
        names[(column, "mean")] = f"{stem}_mean_{unit}"
        names[(column, "std")] = f"{stem}_sd_{unit}"
    summary.columns = [names[c] for c in summary.columns]
    counts = per_subject.reset_index().groupby("angle_deg")["subject"].nunique()
    summary.insert(0, "n_subjects", counts.reindex(summary.index).astype(int))
    return summary.reset_index()


def _pick(summary: pd.DataFrame, stems: list[str]) -> pd.DataFrame:
    keep = ["angle_deg", "n_subjects"]
    for stem in stems:
        keep += [c for c in summary.columns if c.startswith((stem + "_mean", stem + "_sd"))]
    return summary[keep]


def _peak_torque(angle: pd.DataFrame | None) -> dict | None:
    # each subject's largest angle-mean net torque (mean, SD, n) and the angle where the
    # across-subject mean peaks; None without data
    if angle is None or not len(angle) or "net_torque_nm" not in angle:
        return None
    data = angle.dropna(subset=["angle_deg", "net_torque_nm"])
    if not len(data):
        return None
    peaks = data.groupby("subject")["net_torque_nm"].max()
    means = data.groupby("angle_deg")["net_torque_nm"].agg(["mean", "count"])
    best = means["mean"].idxmax()
    return {"mean": float(peaks.mean()), "sd": float(peaks.std()) if len(peaks) > 1 else
            float("nan"), "n": int(len(peaks)), "angle": float(best),
            "at_angle": float(means.loc[best, "mean"]), "n_at_angle": int(means.loc[best, "count"])}


# --- the section ----------------------------------------------------------------------------------

TORQUE_ANGLE_HEADING = "Isometric net torque by knee angle"
TORQUE_VELOCITY_HEADING = "Isokinetic torque by extension velocity"
TIMING_HEADING = "Timing parameters by knee angle"
EXCLUDED_HEADING = "Excluded contractions"


def biodex_section(report: Report) -> str | None:
    """The Biodex section: torque–angle, torque–velocity, timing, exclusions, one trial.

    ``None`` when ``biodex_torque_angle`` or ``biodex_contractions`` is missing or empty.
    """
    angle = report.get("biodex_torque_angle")
    contractions = report.get("biodex_contractions")
    if angle is None or contractions is None or contractions.empty:
        return None
    included = contractions["included"].astype(bool)
    n_subjects = contractions["subject"].nunique()
    parts = ["<h2>Biodex knee extension</h2>",
             f"<p>{len(contractions)} stimulated contractions from {n_subjects} subjects, "
             f"{int(included.sum())} included in the results (seed 003 §4.3.6–4.3.7, "
             "docs/methods.md §5).</p>"]
    parts.append(f"<h3>{TORQUE_ANGLE_HEADING}</h3>")  # always: the key result links here
    if _peak_torque(angle) is not None:
        parts.append(_torque_angle(report, angle) + "<p class='table-source'>table <a href='"
                     f"{report.csv_href}/biodex_torque_angle.csv'>biodex_torque_angle.csv</a>"
                     "</p>")
    else:
        parts.append("<p>Not estimable: no included isometric contraction, so no net torque "
                     "by knee angle.</p>")
    velocity = report.get("biodex_isokinetic")
    if velocity is not None and len(velocity):
        shown = [c for c in ("subject", "velocity_dps", "n_contractions", "n_excluded",
                             "active_torque_nm", "net_torque_nm", "weight_torque_nm",
                             "passive_torque_nm") if c in velocity]
        parts.append(f"<h3>{TORQUE_VELOCITY_HEADING}</h3>" + _torque_velocity(report, velocity)
                     + report.table(velocity[shown], name="biodex_isokinetic", caption=(
                         "Per subject and velocity: mean active and net torque of the included "
                         "contractions at the reference angle, and the passive trial's weight "
                         "and passive torque there (velocity 0: the isokinetic session's "
                         "isometric trials).")))
    parts.append(f"<h3>{TIMING_HEADING}</h3>")  # always: the key result links here
    if not len(contractions[(contractions["session"] == "isometric") & included]):
        parts.append("<p>Not estimable: no included isometric contraction.</p>")
    else:
        summary = timing_summary(contractions)
        parts.append(
            "<p>Seed 003 Table 4.3.6.2 by knee angle: for each "
            "parameter the mean and SD across subjects of each subject's mean over its included "
            "isometric contractions (n subjects per angle). Each contraction's delays are whole "
            "sampling intervals (1 ms at 1 kHz).</p>"
            + report.table(_pick(summary, ["rise_delay", "rt50", "rt95", "rr50", "rr95",
                                           "net_torque"]), name="biodex_contractions",
                           caption="Onset: rise delay, rise times and rates, and net torque.")
            + report.table(_pick(summary, ["fall_delay", "ft50", "ft95", "fr50", "fr95"]),
                           name="biodex_contractions",
                           caption="Offset: fall delay, fall times and rates."))
    excluded = contractions[~included]
    if len(excluded):
        by_session = excluded.groupby("session", sort=False).size()
        counts = ", ".join(f"{k} {html.escape(str(s))}" for s, k in by_session.items())
        parts.append(f"<h3>{EXCLUDED_HEADING}</h3><p>{len(excluded)} of {len(contractions)} "
                     f"contractions are excluded from every result ({counts}); each keeps its "
                     "row in `biodex_contractions` with its reason.</p>"
                     + report.table(excluded[["trial_id", "contraction", "exclusion_reason"]],
                                    name="biodex_contractions"))
    trace = report.get("biodex_trace")
    if trace is not None and len(trace):
        parts.append(_trace_part(report, trace, contractions))
    return "".join(parts)


def _trace_part(report: Report, trace: pd.DataFrame, contractions: pd.DataFrame) -> str:
    trial_id = str(trace["trial_id"].iloc[0])
    own = contractions[contractions["trial_id"] == trial_id]
    fig = plot_trace(trace, own, trial_id)
    flat = flat_channels(trace)
    rate = 1.0 / float(np.median(np.diff(trace["time_s"]))) if len(trace) > 1 else float("nan")
    drawn = [("torque", "N·m")] + [(what, unit) for c, what, unit in (
        ("current_ma", "stimulation current", "mA"), ("knee_deg", "knee angle", "°"))
        if c not in flat]
    unstated = (" " + "; ".join(s[0].upper() + s[1:] for s in flat.values()) + "."
                if flat else "")
    zoomed = zoomed_contraction(own)
    number = int(zoomed["contraction"]) if zoomed is not None else None
    zoom_text = (f" Bottom: contraction {number}'s onset and offset at full resolution "
                 f"({rate:.0f} Hz samples), each event of seed 003 Table 4.3.6.1 in its own "
                 "colour and line style, labelled with its time from stim on or off."
                 if number is not None else "")
    caption = (f"Trial {trial_id}: " + ", ".join(f"{w} ({u})" for w, u in drawn)
               + f" over the whole trial, with the stim on and off of each of its {len(own)} "
               f"contractions and the averaging windows at their levels.{zoom_text}{unstated}")
    return (f"<h3>Detected events in trial {html.escape(trial_id)}</h3>"
            "<p>`nmes inspect TRIAL` draws this figure for any trial, at the full sampling "
            "rate.</p>" + report.figure(fig, "biodex-events", caption))


# --- key results --------------------------------------------------------------------------------


def key_results(report: Report) -> list[KeyResult]:
    """The peak isometric net torque and the mean rise delay."""
    angle = report.get("biodex_torque_angle")
    contractions = report.get("biodex_contractions")
    if angle is None or contractions is None or contractions.empty:
        return []                                   # no section to link to
    out = []
    peak = _peak_torque(angle)
    if peak is None:
        finding = "not estimable: no included isometric contraction"
    else:
        spread = (f" ± {peak['sd']:.1f} N·m (mean ± SD over subjects" if np.isfinite(peak["sd"])
                  else " N·m (one subject, SD not estimable; the value")
        finding = (f"{peak['mean']:.1f}{spread} of each subject's largest angle-mean net "
                   f"torque, n = {peak['n']} subjects); the across-subject mean peaks at "
                   f"{peak['angle']:g}° flexion ({peak['at_angle']:.1f} N·m, "
                   f"n = {peak['n_at_angle']} subjects)")
    out.append(KeyResult("Peak isometric net torque", html.escape(finding), TORQUE_ANGLE_HEADING))
    if "rise_delay_ms" in contractions:
        iso = contractions[(contractions["session"] == "isometric")
                           & contractions["included"].astype(bool)]
        per_subject = iso.groupby("subject")["rise_delay_ms"].mean().dropna()
        if not len(per_subject):
            finding = "not estimable: no included isometric contraction with a rise delay"
        else:
            spread = (f" ± {per_subject.std():.1f} ms (mean ± SD over subjects" if
                      len(per_subject) > 1 else " ms (one subject, SD not estimable; the value")
            finding = (f"{per_subject.mean():.1f}{spread} of each subject's mean over its "
                       "included isometric contractions at all angles, from stim on to torque "
                       f"on, n = {len(per_subject)} subjects, "
                       f"{int(iso['rise_delay_ms'].notna().sum())} contractions)")
        out.append(KeyResult("Isometric rise delay", html.escape(finding), TIMING_HEADING))
    return out
