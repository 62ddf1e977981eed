"""The report's cycling section, drawn from processed tables only (``cycling_*``)."""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from ..registry import KeyResult
from ..render import HOLLOW, Report, display_points, equal_runs, pyplot

__all__ = ["cycling_section", "key_results", "trace_figure"]

SECTION = "FES cycling"
CLOCKS = "Clock synchronisation per session"
RESIDUALS = "Synchronisation residuals per trial"
SYNC_TABLE = "Synchronisation details per trial"
PROFILES = "Net torque profiles by firing angles"
POWER = "Mean power against firing angles"
FAILED = "Trials that could not be processed"
EXCLUDED = "Trials processed but not included"

#: Session markers in the figures that colour by subject (sessions in table order).
SESSION_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
#: The two firing-angle sweeps: the ``sweep`` value, the set and the measured angle columns.
SWEEPS = (("onset", "onset_set_deg", "stim_on_deg"), ("offset", "offset_set_deg", "stim_off_deg"))

TICK_PT, LABEL_PT, LEGEND_PT = 8, 9, 8

#: ``cycling_trials`` columns this section reads and their value when a study lacks them (no
#: trial got as far as synchronisation or power).
TRIAL_DEFAULTS = {"status": "ok", "error": "", "included": False, "sync_ok": False,
                  "qa_flags": "", "active": 0, "muscle": "", "sweep": "", "sync_rms_ms": np.nan,
                  "mean_power_w": np.nan, "onset_set_deg": np.nan, "offset_set_deg": np.nan,
                  "stim_on_deg": np.nan, "stim_off_deg": np.nan}


def _style(ax) -> None:
    ax.tick_params(labelsize=TICK_PT)


def _title(ax, text: str) -> None:
    """A panel title at a fixed height (automatic placement is a good part of a draw)."""
    ax.set_title(text, fontsize=LABEL_PT, y=1.0, pad=4)


def _same_limits(axes, x: bool = True, y: bool = True) -> None:
    """One x and/or y range for all ``axes``, inner tick labels hidden; cheaper to draw than
    shared axes."""
    axes = np.asarray(axes)
    flat = list(axes.ravel())
    if y:
        low = min(a.get_ylim()[0] for a in flat)
        high = max(a.get_ylim()[1] for a in flat)
        for a in flat:
            a.set_ylim(low, high)
        for a in axes[:, 1:].ravel():
            a.tick_params(labelleft=False)
    if x:
        low = min(a.get_xlim()[0] for a in flat)
        high = max(a.get_xlim()[1] for a in flat)
        for a in flat:
            a.set_xlim(low, high)
        for a in axes[:-1, :].ravel():
            a.tick_params(labelbottom=False)


def _number(value: float, fmt: str = ".1f", unit: str = "") -> str:
    """A number for prose, or "not estimable" when it is missing."""
    if value is None or not np.isfinite(value):
        return "not estimable"
    return f"{value:{fmt}}".replace("-", "−") + unit


def _mean_sd(values: pd.Series, fmt: str, unit: str) -> str:
    """"m ± SD unit" of the finite values (SD needs two)."""
    v = values[np.isfinite(values)]
    if not len(v):
        return "not estimable (no values)"
    if len(v) < 2:
        return f"{_number(float(v.iloc[0]), fmt)} {unit} (one subject: SD not estimable)"
    return f"{_number(float(v.mean()), fmt)} ± {_number(float(v.std(ddof=1)), fmt)} {unit}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def trace_figure(trace: pd.DataFrame, title: str):
    """The merged signals of one trial, annotated (the report's figure and ``nmes inspect``'s).

    Crank and switch with Computer 1's crossings, the stimulation, pedal-gap and stall flags,
    pedal forces, gross, passive and net torque, and power over the power window; legends sit
    right of the data, and flags that never occur are named there instead of drawn.
    """
    t = trace["time_s"].to_numpy(dtype=float)
    fig, axes = pyplot().subplots(5, 1, figsize=(9.6, 8.4), sharex=True,
                             gridspec_kw=dict(height_ratios=(1.2, 0.6, 1, 1, 1), left=0.1,
                                              right=0.72, bottom=0.065, top=0.955,
                                              hspace=0.14))
    right = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=LEGEND_PT,
                 frameon=False)

    ax = axes[0]
    ax.plot(*display_points(t, trace["crank_deg"]), lw=0.7, color="#1f4e79",
            label="crank angle (C1, resampled)")
    cross = trace["c1_switch_crossing"].astype(bool).to_numpy()
    ax.plot(t[cross], trace["crank_deg"].to_numpy()[cross], "v", color="#c00000", ms=4,
            label="C1 crank at switch angle")
    ax.set_ylabel("crank [°]", fontsize=LABEL_PT)
    ax.set_ylim(0, 365)
    ax.set_yticks([0, 90, 180, 270, 360])
    ax2 = ax.twinx()  # the switch in the lower part, clear of the crossings
    ax2.plot(*display_points(t, trace["switch_v"]), lw=0.6, color="#8c8c8c",
             label="switch (C2)")
    ax2.set_ylim(-0.3, 11.0)
    ax2.set_yticks([0, 5])
    ax2.set_ylabel("switch [V]", fontsize=LABEL_PT, color="#6e6e6e", loc="bottom")
    ax2.tick_params(labelsize=TICK_PT)
    handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax2.legend(handles=handles, **{**right, "bbox_to_anchor": (1.07, 1.0)})

    flags = (("stimulation", "stim", "#f4a460"), ("pedal gap", "pedal_gap_r", "#548235"),
             ("C1 stall", "in_stall", "#7030a0"))
    shown = [f for f in flags if f[1] in trace and trace[f[1]].astype(bool).any()]
    ax = axes[1]
    for level, (_, col, colour) in enumerate(reversed(shown)):
        ax.fill_between(t, level - 0.35, level + 0.35, where=trace[col].astype(bool).to_numpy(),
                        step="post", color=colour, lw=0)
    ax.set_yticks(range(len(shown)), [f[0] for f in reversed(shown)])
    ax.set_ylim(-0.6, max(len(shown), 1) - 0.4)
    absent = [f[0] for f in flags if f not in shown]
    if absent:
        ax.text(1.01, 0.5, "not in this trial:\n" + ", ".join(absent), transform=ax.transAxes,
                fontsize=LEGEND_PT, va="center", ha="left", color="#555555")

    ax = axes[2]
    ax.plot(*display_points(t, trace["fx_r_n"]), lw=0.7, color="#2e75b6", label="Fx right")
    ax.plot(*display_points(t, trace["fy_r_n"]), lw=0.7, color="#c55a11",
            label="Fy right (down +)")
    ax.set_ylabel("force [N]", fontsize=LABEL_PT)
    ax.legend(**right)

    ax = axes[3]
    ax.plot(*display_points(t, trace["torque_r_nm"]), lw=0.7, color="#7f7f7f", label="gross")
    ax.plot(*display_points(t, trace["passive_torque_r_nm"]), lw=0.7, color="#bf9000",
            label="passive")
    ax.plot(*display_points(t, trace["net_torque_r_nm"]), lw=0.9, color="#1f4e79",
            label="net")
    ax.axhline(0, color="k", lw=0.4)
    ax.set_ylabel("crank torque,\nright [N·m]", fontsize=LABEL_PT)
    ax.legend(**right)

    ax = axes[4]
    win = trace["in_power_window"].astype(bool).to_numpy()
    if win.any():
        ax.axvspan(t[win][0], t[win][-1], color="#ddebf7", label="six power revolutions")
    ax.plot(*display_points(t, trace["power_w"]), lw=0.6, color="#404040", label="net power")
    if win.any():
        ax.axhline(float(trace.loc[win, "power_w"].mean()), color="#c00000", lw=0.9,
                   label="their mean power")
    ax.set_ylabel("power [W]", fontsize=LABEL_PT)
    ax.set_xlabel("Computer 2 time from first sample [s]", fontsize=LABEL_PT)
    ax.legend(**right)
    for a in axes:
        _style(a)
    fig.suptitle(title, fontsize=LABEL_PT + 1, x=0.41)
    return fig


def _cycling_trials(report: Report) -> pd.DataFrame | None:
    """``cycling_trials`` with every column of :data:`TRIAL_DEFAULTS`, or None without trials."""
    trials = report.get("cycling_trials")
    if trials is None or trials.empty:
        return None
    missing = {c: v for c, v in TRIAL_DEFAULTS.items() if c not in trials.columns}
    return trials.assign(**missing) if missing else trials


def _trials_summary(report: Report, trials: pd.DataFrame) -> str:
    """Counts, then the trials that failed and those processed but not included."""
    ok = trials["status"] == "ok"
    included = trials["included"].fillna(False).astype(bool)
    text = (f"<p>{_plural(len(trials), 'cycling trial')} of "
            f"{_plural(trials['subject'].nunique(), 'subject')} in "
            f"{_plural(trials['session'].nunique(), 'session')} (seed 003 §4.4.4): {int(ok.sum())} "
            f"synchronised and processed, {int(included.sum())} included in the results "
            "(synchronisation passed and mean power computed). The two computers' clocks are "
            "aligned per trial and their drift is fitted per session.</p>")
    failed = trials[~ok]
    if len(failed):
        text += (f"<h3>{FAILED}</h3>"
                 + report.table(failed[["trial_id", "error"]], name="cycling_trials"))
    left_out = trials[ok & ~included]
    if len(left_out):
        reason = np.where(~left_out["sync_ok"].fillna(False).astype(bool), "synchronisation failed",
                          "mean power not computed")
        shown = left_out[["trial_id"]].assign(reason=reason, qa_flags=left_out["qa_flags"])
        text += (f"<h3>{EXCLUDED}</h3>"
                 + report.table(shown, name="cycling_trials", caption=(
                     "Synchronised trials without a result; the QA section gives each flag's "
                     "message (e.g. `passive_method`: no passive profile for the session).")))
    return text


def _session_clocks(report: Report, sessions: pd.DataFrame | None) -> str:
    """The ``cycling_sessions`` table (drift and offsets per session)."""
    if sessions is None or not len(sessions) or "drift_ppm" not in sessions:
        return ""
    columns = [c for c in ("subject", "session", "n_trials", "n_synchronised",
                           "n_resolved_stimulation", "n_resolved_session", "n_resolved_overlap",
                           "drift_ppm", "drift_se_ppm", "drift_trials", "drift_rms_ms",
                           "offset_at_ref_s") if c in sessions.columns]
    shown = sessions[columns].copy()
    labels = {"n_trials": "trials", "n_synchronised": "synchronised",
              "n_resolved_stimulation": "resolved by stimulation",
              "n_resolved_session": "resolved by session",
              "n_resolved_overlap": "resolved by overlap", "drift_ppm": "clock drift [ppm]",
              "drift_se_ppm": "drift SE [ppm]", "drift_trials": "trials in drift fit",
              "drift_rms_ms": "drift fit RMS [ms]", "offset_at_ref_s": "offset at reference [s]"}
    drift = sessions["drift_ppm"].astype(float)
    finite = drift[np.isfinite(drift)]
    if len(finite):
        text = (f"The clock drift (slope of the offset Computer 2 − Computer 1 against time) "
                f"ranged from {_number(finite.min())} to {_number(finite.max())} ppm over "
                f"{_plural(len(finite), 'session')}")
        missing = len(drift) - len(finite)
        text += f"; not estimable in {_plural(missing, 'session')}." if missing else "."
    else:
        text = "The clock drift was not estimable in any session."
    return (f"<h3>{CLOCKS}</h3><p>{text} Each session's drift is fitted to its trials' "
            "offsets; a trial whose whole-revolution alignment is ambiguous is "
            "resolved by the stimulation flag, by the session's clock or by the recordings' "
            "overlap.</p>" + report.table(shown, name="cycling_sessions", labels=labels))


def _session_markers(trials: pd.DataFrame) -> dict[str, str]:
    """One marker per session of the study (the same in every figure)."""
    sessions = list(dict.fromkeys(trials["session"]))
    return {s: SESSION_MARKERS[i % len(SESSION_MARKERS)] for i, s in enumerate(sessions)}


def _subjects(report: Report, frame: pd.DataFrame) -> list[str]:
    """The subjects in ``frame``, in the study's order."""
    present = set(frame["subject"])
    return ([s for s in report.subjects() if s in present]
            or list(dict.fromkeys(frame["subject"])))


def _subject_session_legend(report: Report, target, subjects, markers: dict[str, str],
                            x: float, top: float = 1.0) -> None:
    """One legend right of the data, its upper left corner at (``x``, ``top``) (axes or
    figure fraction): the subjects' colours, then the sessions' markers."""
    from matplotlib.lines import Line2D

    def header(text):
        return Line2D([], [], ls="", label=text)
    handles = [header("subject")]
    handles += [Line2D([], [], color=report.subject_colour(s), lw=1.5, label=s)
                for s in subjects]
    handles += [header(""), header("session")]
    handles += [Line2D([], [], color="#555555", marker=m, ls="", ms=5, mfc="none", label=s)
                for s, m in markers.items()]
    legend = target.legend(handles=handles, loc="upper left", bbox_to_anchor=(x, top),
                           fontsize=LEGEND_PT, frameon=False, borderaxespad=0.0,
                           handlelength=1.8)
    for text in legend.get_texts():
        if text.get_text() in ("subject", "session"):
            text.set_fontweight("bold")


def _sync_residuals(report: Report, trials: pd.DataFrame) -> str:
    """The processed trials' pairing residuals (figure) and their synchronisation columns."""
    ok = trials[trials["status"] == "ok"]
    if not np.isfinite(ok["sync_rms_ms"].to_numpy(float)).any():
        return ""
    markers = _session_markers(trials)
    subjects = _subjects(report, ok)
    fig, ax = pyplot().subplots(figsize=(8.8, 3.4))
    fig.subplots_adjust(left=0.08, right=0.82, bottom=0.14, top=0.96)
    sessions = [s for s in markers if s in set(ok["session"])]
    width = 0.8 / max(len(sessions), 1)
    for i, subject in enumerate(subjects):
        mine = ok[ok["subject"] == subject]
        for j, session in enumerate(sessions):
            g = mine[mine["session"] == session]
            if not len(g):
                continue
            centre = i + (j - (len(sessions) - 1) / 2) * width
            spread = (g["trial"].to_numpy() % 7 - 3) / 7 * width * 0.6   # fixed jitter
            values = g["sync_rms_ms"].to_numpy(float)
            ax.scatter(centre + spread, values, s=14, marker=markers[session],
                       facecolors=HOLLOW, edgecolors=report.subject_colour(subject),
                       linewidths=0.8)
            if np.isfinite(values).any():
                ax.hlines(np.nanmedian(values), centre - width * 0.4, centre + width * 0.4,
                          color="k", lw=1.2)
    ax.set_xticks(range(len(subjects)), subjects)
    ax.set_xlim(-0.6, len(subjects) - 0.4)
    ax.set_xlabel("subject (sessions side by side; black: median)", fontsize=LABEL_PT)
    ax.set_ylabel("pairing RMS residual [ms]", fontsize=LABEL_PT)
    ax.set_ylim(bottom=0)
    _style(ax)
    _subject_session_legend(report, ax, subjects, {s: markers[s] for s in sessions}, 1.02)
    caption = (f"RMS residual [ms] of the pairs of Computer 1's switch-angle crossings and "
               f"Computer 2's switch edges, one point per trial with the session's clock "
               f"applied, by subject (colour) and session (marker); black bars: medians. "
               f"n = {len(ok)} trials, {len(subjects)} subjects.")
    columns = [c for c in ("trial_id", "sync_resolution", "sync_offset_source", "sync_pairs",
                           "sync_rms_ms", "sync_max_ms", "sync_offset_s", "c1_stalls",
                           "c1_dropped_packets", "c1_max_gap_ms") if c in ok.columns]
    constant = [c for c in columns[1:] if ok[c].nunique(dropna=False) == 1
                and not pd.api.types.is_numeric_dtype(ok[c].dtype)]
    same = "".join(f" Every trial's `{c}` is “{ok[c].iloc[0]}”." for c in constant)
    return (f"<h3>{RESIDUALS}</h3>" + report.figure(fig, "cycling-sync-residuals", caption)
            + f"<h3>{SYNC_TABLE}</h3>"
            + report.table(ok[[c for c in columns if c not in constant]], name="cycling_trials",
                           caption=(
                "How each processed trial was synchronised: `sync_resolution` says what chose "
                "the whole-revolution alignment, `sync_offset_s` is Computer 2's time minus "
                "Computer 1's at Computer 2's first sample; the QA flags are in the QA section."
                + same)))


def _included(trials: pd.DataFrame) -> pd.DataFrame:
    trials = trials[[c for c in ("trial_id", "subject", "session", "trial", "active", "muscle",
                                 "onset_set_deg", "offset_set_deg", "sweep", "status",
                                 "included", "mean_power_w", "mean_power_ci95_w", "stim_on_deg",
                                 "stim_off_deg") if c in trials.columns]]
    ok = trials[(trials["status"] == "ok") & trials["included"].fillna(False).astype(bool)]
    if "mean_power_w" not in ok.columns:
        ok = ok.assign(mean_power_w=np.nan)
    return ok


def _sweep_trials(trials: pd.DataFrame) -> pd.DataFrame:
    """Included active trials of the firing-angle sweeps (all active ones if none is marked)."""
    act = _included(trials)
    act = act[(act["active"] == 1) & act["muscle"].fillna("").ne("")]
    sweep = act["sweep"].fillna("") if "sweep" in act else pd.Series("", index=act.index)
    act = act.assign(sweep=sweep)
    return act[sweep.ne("")] if sweep.ne("").any() else act


def _sweep_rows(frame: pd.DataFrame, kind: str) -> pd.DataFrame:
    """The rows of one sweep kind (``onset+offset`` is both; all rows if none is marked)."""
    sweep = frame["sweep"].fillna("").astype(str)
    if not sweep.ne("").any():
        return frame
    kinds = {value: kind in value.split("+") for value in sweep.unique()}
    return frame[sweep.map(kinds).astype(bool)]


def _muscles(frame: pd.DataFrame) -> list[str]:
    return [str(m) for m in pd.unique(frame["muscle"].fillna("")) if m]


def _colour_bar(fig, ax, norm, cmap, label: str) -> None:
    """A slim colour bar right of ``ax`` (inside the figure's fixed margins)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.ticker import MaxNLocator
    cax = ax.inset_axes([1.02, 0.0, 0.045, 1.0])
    bar = fig.colorbar(ScalarMappable(norm, cmap), cax=cax)
    bar.set_label(label, fontsize=LABEL_PT, labelpad=2)
    bar.ax.tick_params(labelsize=TICK_PT)
    bar.ax.yaxis.set_major_locator(MaxNLocator(5, integer=True))


def _torque_by_trial(profiles: pd.DataFrame | None) -> pd.DataFrame | None:
    """The ``cycling_profiles`` net torque as one row per trial (index ``trial_id``), one column
    per angle bin, or None."""
    if profiles is None or not len(profiles):
        return None
    return profiles.pivot_table(index="trial_id", columns="angle_deg", values="net_torque_nm",
                                aggfunc="mean", observed=True)


def _rows_of(torque: pd.DataFrame | None, trial_ids) -> pd.DataFrame | None:
    """The rows of ``trial_ids`` that have a profile, or None."""
    if torque is None:
        return None
    return torque.loc[torque.index.intersection(pd.Index(pd.unique(np.asarray(trial_ids))))]


def _profile_lines(ax, bins: np.ndarray, curves: np.ndarray, values: np.ndarray, cmap,
                   norm) -> None:
    """Each row of ``curves`` against ``bins`` as one collection, coloured by ``values``."""
    from matplotlib.collections import LineCollection
    segments = np.stack([np.broadcast_to(bins, curves.shape), curves], axis=-1)
    ax.add_collection(LineCollection(segments, colors=cmap(norm(values)), linewidths=0.9))
    ax.autoscale_view()


def _profile_figure(report: Report, torque: pd.DataFrame | None,
                    trials: pd.DataFrame) -> str:
    """Per muscle and sweep, the mean net torque profile of each firing-angle pair."""
    sweep = _sweep_trials(trials).set_index("trial_id")
    torque = _rows_of(torque, sweep.index)
    if torque is None or not len(torque):
        return ""
    sweep = sweep[sweep.index.isin(torque.index)]      # in the table's order
    if not len(sweep):
        return ""
    bins = torque.columns.to_numpy(dtype=float)
    plt = pyplot()
    from matplotlib.colors import Normalize
    muscles = _muscles(sweep)
    fig, axes = plt.subplots(2, len(muscles), figsize=(9.8, 5.6), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.915, bottom=0.09, top=0.945, wspace=0.45,
                        hspace=0.2)
    cmap = plt.get_cmap("viridis", 12)
    for row, (kind, _, _) in enumerate(SWEEPS):
        rows = _sweep_rows(sweep, kind)
        for col, muscle in enumerate(muscles):
            ax = axes[row, col]
            ax.axhline(0, color="k", lw=0.4)
            g = rows[rows["muscle"] == muscle]
            if len(g):
                # one mean profile per pair of set angles
                mean = torque.loc[g.index].groupby(
                    [g["onset_set_deg"].to_numpy(), g["offset_set_deg"].to_numpy()]).mean()
                varied = mean.index.get_level_values(0 if kind == "onset" else 1)
                varied = _unwrapped(varied, varied)
                low, high = varied.min(), varied.max()
                norm = Normalize(low, high if high > low else low + 1.0)
                _profile_lines(ax, bins, mean.to_numpy(dtype=float), varied, cmap, norm)
                _colour_bar(fig, ax, norm, cmap, f"set {kind} [°]")
                _title(ax, f"{muscle}, {kind} sweep: {len(g)} trials, "
                           f"{g['subject'].nunique()} subj.")
            else:
                _title(ax, f"{muscle}, {kind} sweep: no trials")
            ax.set_xticks([0, 90, 180, 270, 360])
            _style(ax)
            if row == 1:
                ax.set_xlabel("crank angle [° from TDC]", fontsize=LABEL_PT)
            if col == 0:
                ax.set_ylabel("net crank torque [N·m]", fontsize=LABEL_PT)
    _same_limits(axes)
    sessions = ", ".join(str(s) for s in pd.unique(sweep["session"]))
    caption = (f"Net crank torque [N·m] against crank angle over the six power revolutions, "
               f"mean over the trials (subjects and sessions {sessions} pooled) with the same "
               f"set onset and offset angles; colour: the set angle the sweep varies, on each "
               f"panel's own scale. n = {len(sweep)} trials, {sweep['subject'].nunique()} "
               "subjects.")
    return (f"<h3>{PROFILES}</h3><p>Each line is one pair of set firing angles of the sweeps "
            "(seed 003 §4.4.4); the upper row varies the onset, the lower the offset.</p>"
            + report.figure(fig, "cycling-torque-profiles", caption))


def _unwrapped(angles_deg, about_deg) -> np.ndarray:
    """Angles [°] of a sweep shown within ±180° of the circular mean (in [0°, 360°)) of
    ``about_deg``, its set angles: a sweep across 0° stays contiguous (355° → −5° next to 20°).
    """
    angles = np.asarray(angles_deg, dtype=float)
    about = np.radians(np.asarray(about_deg, dtype=float))
    about = about[np.isfinite(about)]
    if not about.size:
        return angles
    centre = np.degrees(np.arctan2(np.sin(about).mean(), np.cos(about).mean())) % 360.0
    return centre + (angles - centre + 180.0) % 360.0 - 180.0


def _power_vs_angles(report: Report, trials: pd.DataFrame) -> str:
    """Each subject's mean power against the measured angle its sweep varies."""
    act = _sweep_trials(trials)
    act = act[act["mean_power_w"].notna()]
    if not len(act):
        return ""
    muscles = _muscles(act)
    markers = _session_markers(trials)
    markers = {s: m for s, m in markers.items() if s in set(act["session"])}
    subjects = _subjects(report, act)
    from matplotlib.collections import LineCollection
    fig, axes = pyplot().subplots(2, len(muscles), figsize=(9.8, 5.6), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.86, bottom=0.09, top=0.945, wspace=0.12,
                        hspace=0.38)
    for row, (kind, set_col, measured) in enumerate(SWEEPS):
        rows = _sweep_rows(act, kind)
        for col, muscle in enumerate(muscles):
            ax = axes[row, col]
            g = rows[rows["muscle"] == muscle]
            g = g.assign(shown=_unwrapped(g[measured], g[set_col])).sort_values(
                ["subject", "session", "shown"])
            x, y = g["shown"].to_numpy(float), g["mean_power_w"].to_numpy(float)
            colours = np.array([report.subject_colour(str(v)) for v in g["subject"]])
            if "mean_power_ci95_w" in g:       # each trial's interval: one line per colour run
                ci = g["mean_power_ci95_w"].to_numpy(float)
                for run in equal_runs(colours):
                    gap = np.full(len(x[run]), np.nan)      # a break between the bars
                    ax.plot(np.column_stack([x[run], x[run], gap]).ravel(),
                            np.column_stack([y[run] - ci[run], y[run] + ci[run], gap]).ravel(),
                            color=colours[run][0], lw=0.6, solid_capstyle="butt")
            runs = [h.index for _, h in g.groupby(["subject", "session"], sort=False)]
            where = pd.Series(np.arange(len(g)), index=g.index)
            ax.add_collection(LineCollection(   # each subject's sweep in one session
                [np.stack([x[where[i]], y[where[i]]], 1) for i in runs],
                colors=[colours[where[i[0]]] for i in runs], linewidths=0.6))
            for session, marker in markers.items():
                mine = np.flatnonzero((g["session"] == session).to_numpy())
                for run in equal_runs(colours[mine]):   # one colour each: drawn at once
                    ax.scatter(x[mine[run]], y[mine[run]], s=18, marker=marker,
                               facecolors=HOLLOW, edgecolors=colours[mine[run]][0],
                               linewidths=0.9)
            ax.autoscale_view()
            _title(ax, f"{muscle}, {kind} sweep")
            ax.set_xlabel(f"measured {kind} angle [°]", fontsize=LABEL_PT)
            _style(ax)
            if col == 0:
                ax.set_ylabel("mean power [W]", fontsize=LABEL_PT)
    _same_limits(axes, x=False)
    _subject_session_legend(report, fig, subjects, markers, 0.875, 0.945)
    caption = (f"Mean net power [W] over six revolutions of each included sweep trial against "
               f"its measured onset (upper row) or offset (lower row) angle; bars: the trial's "
               f"95 % interval from measurement noise (`mean_power_ci95_w`); colour: subject, "
               f"marker: session. n = {len(act)} trials, {len(subjects)} subjects.")
    return (f"<h3>{POWER}</h3>" + report.figure(fig, "cycling-power-vs-angles", caption))


def _fatigue_session(report: Report) -> str | None:
    fatigue, trials = report.get("cycling_fatigue"), report.get("cycling_trials")
    if fatigue is None or not len(fatigue) or trials is None:
        return None
    sessions = trials.loc[trials["trial_id"].isin(fatigue["trial_id"].unique()), "session"]
    return str(sessions.iloc[0]) if len(sessions) else None


def _fatigue_heading(session: str | None) -> str:
    return f"Fatigue in {session}" if session else "Fatigue"


def _fatigue(report: Report, fatigue: pd.DataFrame | None,
             torque: pd.DataFrame | None) -> str:
    """The fatigue session's power against time per subject and its torque profiles by time."""
    if fatigue is None or not len(fatigue):
        return ""
    subjects = _subjects(report, fatigue)
    prof = _rows_of(torque, fatigue["trial_id"])
    with_profiles = prof is not None and len(prof) > 0
    plt = pyplot()
    from matplotlib.colors import Normalize
    fig, axes = plt.subplots(1, 2 if with_profiles else 1, figsize=(9.6, 3.4), squeeze=False)
    fig.subplots_adjust(left=0.075, right=0.9 if with_profiles else 0.85, bottom=0.15,
                        top=0.91, wspace=0.42)
    ax = axes[0, 0]
    for subject in subjects:
        g = fatigue[fatigue["subject"] == subject].sort_values("time_min")
        ax.plot(g["time_min"], g["power_pct_first"], "o-", ms=4, lw=0.9,
                color=report.subject_colour(subject), label=subject)
    ax.set_xlabel("time [min]", fontsize=LABEL_PT)
    ax.set_ylabel("mean power [% of first trial]", fontsize=LABEL_PT)
    _title(ax, "power per subject")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=LEGEND_PT, frameon=False,
              title="subject", title_fontsize=LEGEND_PT)
    _style(ax)
    if with_profiles:
        ax = axes[0, 1]
        cmap = plt.get_cmap("plasma", 12)
        time_min = fatigue.set_index("trial_id")["time_min"].reindex(prof.index)
        mean = prof.groupby(time_min.to_numpy()).mean()
        times = mean.index.to_numpy(dtype=float)
        norm = Normalize(times.min(), times.max() if times.max() > times.min()
                         else times.min() + 1.0)
        ax.axhline(0, color="k", lw=0.4)
        _profile_lines(ax, prof.columns.to_numpy(dtype=float), mean.to_numpy(dtype=float),
                       times, cmap, norm)
        ax.set_xticks([0, 90, 180, 270, 360])
        ax.set_xlabel("crank angle [° from TDC]", fontsize=LABEL_PT)
        ax.set_ylabel("net crank torque [N·m]", fontsize=LABEL_PT)
        _title(ax, "torque profile, mean over subjects")
        _colour_bar(fig, ax, norm, cmap, "time [min]")
        _style(ax)
    session = _fatigue_session(report)
    caption = (f"Left: each subject's mean net power over six revolutions as % of its first "
               f"trial against time{' in ' + session if session else ''}. "
               + ("Right: net crank torque [N·m] against crank angle, mean over subjects at "
                  "each time. " if with_profiles else "")
               + f"n = {len(fatigue)} trials, {len(subjects)} subjects.")
    summary = fatigue.groupby("subject", sort=False)["decline_pct"].first().reset_index()
    return (f"<h3>{html.escape(_fatigue_heading(session))}</h3><p>Stimulation at fixed firing angles "
            "(seed 003 §4.4.3); `decline_pct` is 100 − the last trial's power as % of the "
            "first.</p>" + report.figure(fig, "cycling-fatigue", caption)
            + report.table(summary, name="cycling_fatigue"))


def _trace_heading(trace: pd.DataFrame) -> str:
    return f"Merged signals of trial {trace['trial_id'].iloc[0]}"


def _merged_trace(report: Report, trace: pd.DataFrame | None) -> str:
    """The ``cycling_trace`` trial's merged signals (:func:`trace_figure`)."""
    if trace is None or not len(trace):
        return ""
    tid = str(trace["trial_id"].iloc[0])
    duration_s = float(trace["time_s"].iloc[-1] - trace["time_s"].iloc[0])
    absent = [name for name, col in (("no pedal gap was filled", "pedal_gap_r"),
                                     ("Computer 1 did not stall", "in_stall"))
              if col in trace and not trace[col].astype(bool).any()]
    note = (" In this trial " + " and ".join(absent) + ".") if absent else ""
    caption = (f"One trial ({tid}, {duration_s:.0f} s, right leg): crank angle [°] resampled at "
               f"Computer 2's samples with Computer 1's switch-angle crossings and the switch "
               f"[V]; stimulation, filled pedal-angle gaps and Computer 1 stalls; pedal forces "
               f"[N]; gross, passive and net crank torque [N·m]; net power "
               f"[W] and its mean over the six power revolutions.{note}")
    return (f"<h3>{html.escape(_trace_heading(trace))}</h3><p>The same figure for any trial: "
            "`nmes inspect TRIAL`.</p>"
            + report.figure(trace_figure(trace, tid), "cycling-merged-signals", caption))


def cycling_section(report: Report) -> str | None:
    """The report's FES-cycling section, or None without cycling trials.

    Trial counts and failures, the session clocks, synchronisation residuals, net torque
    profiles, power against firing angles, the fatigue session and one trial's merged signals.
    """
    trials = _cycling_trials(report)
    if trials is None:
        return None
    torque = _torque_by_trial(report.get("cycling_profiles"))
    return "".join([
        f"<h2>{SECTION}</h2>",
        _trials_summary(report, trials),
        _session_clocks(report, report.get("cycling_sessions")),
        _sync_residuals(report, trials),
        _profile_figure(report, torque, trials),
        _power_vs_angles(report, trials),
        _fatigue(report, report.get("cycling_fatigue"), torque),
        _merged_trace(report, report.get("cycling_trace")),
    ])


def key_results(report: Report) -> list[KeyResult]:
    """Trial counts, the clock drift's range, mean power per muscle group and the fatigue."""
    trials = _cycling_trials(report)
    if trials is None:
        return []
    out = []
    ok = trials["status"] == "ok"
    included = trials["included"].fillna(False).astype(bool)
    out.append(KeyResult(
        "FES cycling trials",
        html.escape(f"{_plural(len(trials), 'trial')} of "
                    f"{_plural(trials['subject'].nunique(), 'subject')}:"
                    f" {int(ok.sum())} synchronised and processed, {int(included.sum())} "
                    "included in the results."), SECTION))

    sessions = report.get("cycling_sessions")
    if sessions is not None and len(sessions) and "drift_ppm" in sessions:
        drift = sessions["drift_ppm"].astype(float)
        finite = np.isfinite(drift)
        if finite.any():
            se = sessions.loc[finite, "drift_se_ppm"].astype(float)
            text = (f"{_number(drift[finite].min())} to {_number(drift[finite].max())} ppm "
                    f"across {_plural(int(finite.sum()), 'session')} of "
                    f"{_plural(sessions.loc[finite, 'subject'].nunique(), 'subject')} "
                    + (f"(each SE ≤ {_number(se.max(), '.2f')} ppm)" if np.isfinite(se).any()
                       else "(SE not estimable)"))
            if (~finite).any():
                text += f"; not estimable in {_plural(int((~finite).sum()), 'session')}"
        else:
            text = "not estimable in any session (QA check `clock_drift`)"
        out.append(KeyResult("Cycling clock drift (Computer 2 against Computer 1)",
                             html.escape(text + "."), CLOCKS))
    rms = trials.loc[ok, "sync_rms_ms"].astype(float)
    rms = rms[np.isfinite(rms)]
    if len(rms):
        out.append(KeyResult(
            "Cycling synchronisation residual",
            html.escape(f"pairing RMS residual per trial: median {_number(rms.median(), '.2f')} "
                        f"ms, range {_number(rms.min(), '.2f')}–{_number(rms.max(), '.2f')} ms "
                        f"(n = {len(rms)} trials)."), RESIDUALS))

    act = _sweep_trials(trials)
    act = act[act["mean_power_w"].notna()]
    if len(act):
        parts = []
        for muscle in _muscles(act):
            per_subject = act[act["muscle"] == muscle].groupby("subject")["mean_power_w"].mean()
            parts.append(f"{muscle} {_mean_sd(per_subject, '.2f', 'W')} "
                         f"(n = {_plural(len(per_subject), 'subject')})")
        sessions_used = ", ".join(str(s) for s in pd.unique(act["session"]))
        out.append(KeyResult(
            "Mean cycling power per muscle group",
            html.escape("; ".join(parts) + ". Mean ± SD over subjects of each subject's mean "
                        f"power over its included sweep trials, all firing angles pooled "
                        f"({len(act)} trials in {sessions_used})."), POWER))

    fatigue = report.get("cycling_fatigue")
    if fatigue is not None and len(fatigue):
        decline = fatigue.groupby("subject")["decline_pct"].first().astype(float)
        session = _fatigue_session(report)
        out.append(KeyResult(
            "Power decline with fatigue",
            html.escape(f"{_mean_sd(decline, '.1f', '%')} from the first to the last trial "
                        f"(mean ± SD, n = {_plural(int(np.isfinite(decline).sum()), 'subject')}"
                        f"{', ' + session if session else ''})."),
            _fatigue_heading(session)))
    return out
