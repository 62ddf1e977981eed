"""The statistics section of the report and its key results.

Seed 003 §4.3.8, §4.4.4: the ANOVAs and contrasts as their APA strings, the stepwise
regressions and their steps, the peak firing angles with their intervals and the figure of power
against firing angle, model against measurement.
"""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from ..registry import KeyResult
from ..render import Report, equal_runs, pyplot
from .stage import agreement_summary

__all__ = ["AGREEMENT_TEST_SHOWN", "ANOVA_HEADING", "ANOVA_SHOWN", "CONTRAST_SHOWN",
           "PEAK_FIGURE_HEADING", "PEAK_HEADING", "PEAK_SHOWN", "REGRESSION_SHOWN",
           "STEPS_SHOWN", "key_results", "peak_figure", "stats_section"]

ANOVA_HEADING = "Repeated-measures ANOVAs"
PEAK_HEADING = "Peak firing angles (Eq. 4.4.4.3 to 4.4.4.6)"
PEAK_FIGURE_HEADING = "Power against firing angle per muscle and sweep"

# the APA ``report`` string carries F, df, ε, p and the effect sizes (a not-estimable row's
# reason takes its place); processed/ has every number
ANOVA_SHOWN = ["analysis", "dv", "n_units", "report", "status"]
CONTRAST_SHOWN = ["analysis", "dv", "contrast", "n_units", "report", "status"]
REGRESSION_SHOWN = ["dv", "form", "term", "n_units", "report", "ci_low", "ci_high", "status"]
STEPS_SHOWN = ["dv", "form", "step", "predictor", "r", "entered", "t", "df", "p", "r2",
               "r2_change", "note"]
PEAK_SHOWN = ["muscle", "sweep", "status", "n_trials", "n_units", "peak_deg", "ci_low_deg",
              "ci_high_deg", "boot_ci_low_deg", "boot_ci_high_deg", "peak_mod360_deg",
              "interval_status", "message"]
PEAK_SUBJECT_DAY_SHOWN = ["muscle", "sweep", "group", "status", "n_trials", "peak_mod360_deg",
                          "se_delta_deg", "ci_low_deg", "ci_high_deg", "message"]
AGREEMENT_TEST_SHOWN = ["muscle", "variant_a", "variant_b", "n_units", "n_trials", "mean_sq_a",
                        "mean_sq_b", "report", "status"]

MUSCLES = ("quadriceps", "hamstrings", "gluteals")
SWEEPS = ("onset", "offset")
SESSION_MARKERS = ("o", "^", "s", "D", "v", "P")
# the fit in black and greys: every hue of the subject palette is a subject's
FIT_COLOUR = "k"
PEAK_COLOUR = "#555555"
PEAK_ALPHA = 0.18


def _cols(frame: pd.DataFrame, cols) -> pd.DataFrame:
    return frame[[c for c in cols if c in frame.columns]]


def _text(value) -> str:
    """A cell as text: '' when missing."""
    return "" if value is None or (not isinstance(value, str) and pd.isna(value)) else str(value)


def _compact(frame: pd.DataFrame, shown: list[str]) -> pd.DataFrame:
    """The ``shown`` columns of a test table, the reason of a not-estimable row in its
    ``report`` (:func:`_with_reasons`)."""
    return _cols(_with_reasons(_cols(frame, [*shown, "reason"])), shown)


def _with_reasons(frame: pd.DataFrame) -> pd.DataFrame:
    """``report`` filled with "status: reason" where a row has none (not estimable)."""
    out = frame.copy()
    if "report" not in out.columns:
        return out
    filled = []
    for _, row in out.iterrows():
        text = _text(row["report"])
        if not text:
            status, reason = _text(row.get("status")), _text(row.get("reason"))
            text = f"{status}: {reason}" if status and reason else (status or reason)
        filled.append(text)
    out["report"] = pd.Series(filled, index=out.index, dtype=object)
    return out


def _short_notes(steps: pd.DataFrame) -> pd.DataFrame:
    """The steps without the thesis form's caveat repeated in every note (the text says it)."""
    if "note" not in steps.columns:
        return steps
    out = steps.copy()
    out["note"] = [_text(n).split("; as in the thesis")[0] for n in out["note"]]
    return out


def _muscles(values) -> list[str]:
    present = set(values)
    return [m for m in MUSCLES if m in present] + sorted(present - set(MUSCLES))


def _shifted_interval(row: pd.Series) -> tuple[float, float, float]:
    """The peak mod 360 and its interval (about the unwrapped peak) moved with it."""
    shift = float(row["peak_mod360_deg"]) - float(row["peak_deg"])
    return (float(row["peak_mod360_deg"]), float(row["ci_low_deg"]) + shift,
            float(row["ci_high_deg"]) + shift)


def _deg(value: float) -> str:
    return f"{value:.1f}".replace("-", "−") + "°"


def peak_finding(row: pd.Series) -> str:
    """One pooled peak row as plain text (not HTML-escaped).

    Parameters
    ----------
    row : Series
        A row of ``stats_peak_angles``.

    Returns
    -------
    str
        The peak mod 360 with its interval (moved with it) and n, or what the status says
        instead ("no maximum (b = …)", "not estimable: …").
    """
    status, message = _text(row["status"]), _text(row["message"])
    n = f"n = {int(row['n_units'])} subjects, {int(row['n_trials'])} trials"
    if not np.isfinite(row["peak_deg"]):
        if status == "no maximum" and np.isfinite(row["b"]):
            return f"no maximum (b = {float(row['b']):.3g} W/deg² ≥ 0; {n})"
        return f"{status}: {message} ({n})" if message else f"{status} ({n})"
    peak, low, high = _shifted_interval(row)
    level = f"{100 * float(row['confidence']):g} % CI"
    if np.isfinite(low) and np.isfinite(high) and high - low >= 360:
        # wider than a revolution: the data do not locate the peak
        interval = f"{level} wider than a full revolution ({high - low:.0f}°): not informative"
    elif np.isfinite(low) and np.isfinite(high):
        interval = f"{level} {_deg(low)} to {_deg(high)}"
    else:
        reason = _text(row["interval_status"])
        interval = f"{level} " + (reason if reason.startswith("not estimable") else
                                  "not estimable")
    text = f"{_deg(peak)} ({interval}; {n})"
    if status == "peak outside the angles tested":
        text += (f", outside the angles tested ({_deg(float(row['angle_min_deg']))} to "
                 f"{_deg(float(row['angle_max_deg']))} unwrapped): an extrapolation")
    elif status != "peak":
        text += f"; {status}" + (f": {message}" if message else "")
    return text


def _panel_title(muscle: str, sweep: str, row: pd.Series | None) -> str:
    if row is None:
        return f"{muscle}, {sweep}"
    if not np.isfinite(row["peak_deg"]):
        return f"{muscle}, {sweep}: {row['status']}"
    title = f"{muscle}, {sweep}: peak {_deg(float(row['peak_mod360_deg']))}"
    return title if row["status"] == "peak" else title + " (outside the tested angles)"


def peak_figure(report: Report, peaks: pd.DataFrame, points: pd.DataFrame):
    """Adjusted power against firing angle per muscle (rows) and sweep (columns).

    Pooled fits: trials coloured by subject (marker by session), the fitted quadratic, the
    peak, its delta interval (shaded) and its bootstrap interval (dashed); legends above and
    below the panels.

    Parameters
    ----------
    report : Report
        Gives the subjects' colours.
    peaks, points : DataFrame
        ``stats_peak_angles`` and ``stats_peak_points``.

    Returns
    -------
    fig : Figure or None
        None when no panel has trials.
    missing : list of str
        The "muscle sweep" panels without trials (not drawn).
    """
    pooled = peaks[peaks["scope"] == "pooled"]
    panels = {(m, s): points[(points["muscle"] == m) & (points["sweep"] == s)]
              for m in _muscles(pooled["muscle"]) for s in SWEEPS}
    missing = [f"{m} {s}" for (m, s), pts in panels.items() if pts.empty]
    muscles = [m for m in dict.fromkeys(m for m, _ in panels)
               if any(not panels[(m, s)].empty for s in SWEEPS)]
    if not muscles:
        return None, missing
    subjects = [s for s in report.subjects() if s in set(points["subject"])]
    subjects += sorted(set(points["subject"]) - set(subjects))
    sessions = sorted(set(points["session"]))
    marker = {s: SESSION_MARKERS[i % len(SESSION_MARKERS)] for i, s in enumerate(sessions)}
    height_in = 2.4 * len(muscles) + 0.9
    plt = pyplot()
    fig, axes = plt.subplots(len(muscles), 2, figsize=(10, height_in), squeeze=False)
    # fixed margins (inches → fractions): a layout engine would run again at each of the three
    # saves; the legends sit in the top and bottom margins, outside the data
    fig.subplots_adjust(left=0.07, right=0.99, top=1 - 0.62 / height_in,
                        bottom=0.78 / height_in, wspace=0.2, hspace=0.55)
    for i, muscle in enumerate(muscles):
        for j, sweep in enumerate(SWEEPS):
            ax, pts = axes[i, j], panels[(muscle, sweep)]
            if pts.empty:
                ax.set_visible(False)
                continue
            match = pooled[(pooled["muscle"] == muscle) & (pooled["sweep"] == sweep)]
            row = match.iloc[0] if len(match) else None
            for session, g in pts.groupby("session", sort=True):    # one artist per marker
                colours = [report.subject_colour(s) for s in g["subject"]]
                for run in equal_runs(colours):     # and colour run: one colour is drawn at once
                    ax.scatter(g["angle_deg"].iloc[run], g["adjusted_w"].iloc[run], s=18,
                               marker=marker[session], color=colours[run.start], alpha=0.85,
                               linewidths=0)
            low, high = float(pts["angle_deg"].min()), float(pts["angle_deg"].max())
            span = max(high - low, 1.0)
            if row is not None and np.isfinite(row["peak_deg"]) and \
                    abs(row["peak_deg"] - (low + high) / 2) < span:
                low, high = min(low, row["peak_deg"]), max(high, row["peak_deg"])
            x0, x1 = low - 0.05 * (high - low + 1), high + 0.05 * (high - low + 1)
            if row is not None and np.isfinite(row["a"]) and np.isfinite(row["b"]):
                x = np.linspace(x0, x1, 200)
                ax.plot(x, row["a"] * x + row["b"] * x**2 + row["c_mean_w"], color=FIT_COLOUR,
                        lw=1.2)
            if row is not None and np.isfinite(row["peak_deg"]):
                ax.axvline(row["peak_deg"], color=PEAK_COLOUR, lw=1.0)
                if np.isfinite(row["ci_low_deg"]) and np.isfinite(row["ci_high_deg"]):
                    ax.axvspan(row["ci_low_deg"], row["ci_high_deg"], color=PEAK_COLOUR,
                               alpha=PEAK_ALPHA, lw=0)
                for edge in (row["boot_ci_low_deg"], row["boot_ci_high_deg"]):
                    if np.isfinite(edge):
                        ax.axvline(edge, color=PEAK_COLOUR, lw=0.8, ls="--")
            ax.set_xlim(x0, x1)
            ax.set_title(_panel_title(muscle, sweep, row), fontsize=9)
            ax.set_xlabel(f"stimulation {sweep} angle [°, unwrapped]", fontsize=8)
            ax.set_ylabel("adjusted power [W]", fontsize=8)
            ax.tick_params(labelsize=8)
            ax.locator_params(nbins=5)
    handles = [plt.Line2D([], [], color=report.subject_colour(s), marker="o", ls="none", ms=5,
                          mew=0) for s in subjects]
    labels = list(subjects)
    if len(sessions) > 1:
        handles += [plt.Line2D([], [], color="k", marker=marker[s], ls="none", ms=5, mfc="none")
                    for s in sessions]
        labels += sessions
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1.0),
               ncol=len(labels), fontsize=8, frameon=False, handletextpad=0.2,
               columnspacing=1.2)
    fit = [plt.Line2D([], [], color=FIT_COLOUR, lw=1.2),
           plt.Line2D([], [], color=PEAK_COLOUR, lw=1.0),
           plt.Rectangle((0, 0), 1, 1, color=PEAK_COLOUR, alpha=PEAK_ALPHA, lw=0),
           plt.Line2D([], [], color=PEAK_COLOUR, lw=0.8, ls="--")]
    fig.legend(fit, ["fitted quadratic", "peak", "95 % CI (delta method, by subject)",
                     "95 % CI (bootstrap over subjects)"], loc="lower center",
               bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=8, frameon=False)
    return fig, missing


def _peak_parts(report: Report, peaks: pd.DataFrame) -> list[str]:
    pooled = peaks[peaks["scope"] == "pooled"]
    parts = [f"<h3>{html.escape(PEAK_HEADING)}</h3><p>Per muscle and sweep, the pooled "
             "regression of power on the firing angle with a c_i and a fatigue term per "
             "subject-day (Eq. 4.4.4.3, docs/methods.md §7.4); the peak −a/(2b) (Eq. 4.4.4.4) "
             "unwrapped and mod 360, its interval by the delta method with cluster-robust "
             "standard errors by subject, and the percentile bootstrap over subjects. "
             "A fit without a maximum or with too few trials is reported with its reason.</p>"
             + report.table(_cols(pooled, PEAK_SHOWN), name="stats_peak_angles",
                            labels={"peak_deg": "peak (unwrapped) [°]",
                                    "peak_mod360_deg": "peak mod 360 [°]",
                                    "n_units": "n subjects"})]
    sd = peaks[peaks["scope"] == "subject_day"]
    if len(sd):
        has_peak = np.isfinite(sd["peak_deg"].to_numpy(dtype=float, na_value=np.nan))
        body = (f"<h4>Per subject-day</h4><p>The same model fitted to each subject-day alone "
                f"(its trials the units; not in the thesis): {int(has_peak.sum())} of {len(sd)} "
                "fits have a peak.</p>")
        if has_peak.any():
            body += report.table(_cols(sd[has_peak], PEAK_SUBJECT_DAY_SHOWN),
                                 name="stats_peak_angles",
                                 caption="Subject-days with a peak (interval about the "
                                         "unwrapped peak).",
                                 labels={"peak_mod360_deg": "peak mod 360 [°]"})
        if not has_peak.all():
            rest = sd[~has_peak].fillna({"message": ""})
            counts = (rest.groupby(["muscle", "sweep", "status", "message"], sort=False)
                      .size().rename("n_fits").reset_index())
            body += report.table(counts, name="stats_peak_angles",
                                 caption="Subject-days without a peak, by reason (their rows "
                                         "are in the CSV).")
        parts.append(body)
    points = report.get("stats_peak_points")
    if points is None or points.empty:
        return parts
    fig, missing = peak_figure(report, peaks, points)
    text = []
    if missing:
        text.append(f"<p>No trials, not drawn: {html.escape(', '.join(missing))}.</p>")
    if fig is not None:
        shown = points[~(points["muscle"] + " " + points["sweep"]).isin(missing)]
        n_subjects, n_trials = shown["subject"].nunique(), shown["trial_id"].nunique()
        sweep = ("onset and offset" if set(shown["sweep"]) >= set(SWEEPS) else
                 " and ".join(sorted(set(shown["sweep"]))))
        caption = (f"Power [W] against the stimulation {sweep} angle [°, unwrapped] per muscle "
                   "(rows) and sweep (columns), each trial adjusted to the common curve (its "
                   "subject-day's c_i and fatigue term removed), one colour per subject, one "
                   "marker per session; black the fitted quadratic, grey the peak (titles give "
                   "it mod 360), its 95 % delta-method interval (shaded) and bootstrap interval "
                   "(dashed), both clipped to the plotted range. "
                   f"n = {n_subjects} subjects, {n_trials} trials.")
        text.append(report.figure(fig, "peak-firing-angles", caption))
    if text:
        parts.append(f"<h3>{html.escape(PEAK_FIGURE_HEADING)}</h3>" + "".join(text))
    return parts


def stats_section(report: Report) -> str | None:
    """The statistics section, or None without ``stats_anova``."""
    anova = report.get("stats_anova")
    if anova is None:
        return None
    parts = ["<h2>Statistics</h2><p>seed 003 §4.3.8 and §4.4.4 (pingouin, statsmodels, scipy; "
             "docs/methods.md §7). Every test is over subjects, the independent unit (trials "
             "are averaged within their subject, or enter nested in it); a test the data cannot "
             "support is marked <em>not estimable</em> with the reason. The p used is "
             "Greenhouse–Geisser corrected where Mauchly's test rejects sphericity (or is not "
             "estimable); contrasts are judged on Holm-adjusted p. The tables show each test "
             "in APA form; every number (F, df, ε, p, effect sizes) is in the linked CSV.</p>"]
    if len(anova):
        parts.append(f"<h3>{html.escape(ANOVA_HEADING)}</h3>"
                     + report.table(_compact(anova, ANOVA_SHOWN), name="stats_anova", labels={"n_units": "n subjects"}))
        exc = report.get("stats_exclusions")
        if exc is not None and len(exc):
            parts.append("<h4>Subjects excluded listwise</h4><p>A subject without a value at "
                         "every level of an analysis is left out of it (as SPSS's "
                         "repeated-measures GLM does).</p>"
                         + report.table(_cols(exc, ["analysis", "dv", "subject",
                                                    "missing_levels"]), name="stats_exclusions"))
    con = report.get("stats_contrasts")
    if con is not None and len(con):
        parts.append("<h3>Planned contrasts</h3><p>Paired t-tests of each level against its "
                     "reference (simple: each against the first; repeated: each against the "
                     "previous), Holm-adjusted within each analysis.</p>"
                     + report.table(_compact(con, CONTRAST_SHOWN), name="stats_contrasts", labels={"n_units": "n subjects"}))
    reg = report.get("stats_regression")
    if reg is not None and len(reg):
        parts.append("<h3>Forward stepwise regressions (Table 4.3.6.2 parameters)</h3><p>Form "
                     "<em>subject</em>: one observation per trial, standard errors cluster-robust "
                     "by subject, t with subjects − 1 degrees of freedom. Form <em>thesis</em>: "
                     "the thesis's trial-level OLS, shown for comparison; its p treats trials as "
                     "independent and is optimistic. n is subjects (form subject) or trials "
                     "(form thesis).</p>"
                     + report.table(_compact(reg, REGRESSION_SHOWN), name="stats_regression", labels={"n_units": "n"}))
        steps = report.get("stats_regression_steps")
        if steps is not None and len(steps):
            parts.append("<h4>Steps</h4><p>Predictors tried in descending order of |r| with "
                         "the dependent variable; each enters when its p is below the entry "
                         "level, and the first that does not stops the procedure.</p>"
                         + report.table(_short_notes(_cols(steps, STEPS_SHOWN)),
                                        name="stats_regression_steps"))
    peaks = report.get("stats_peak_angles")
    if peaks is not None and len(peaks):
        parts.extend(_peak_parts(report, peaks))
    agree = report.get("stats_agreement")
    if agree is not None and len(agree):
        parts.append("<h3>Model against measurement (crank torque)</h3><p>Per trial and model "
                     "variant, Pearson r and the RMS difference between the modelled and the "
                     "measured crank-torque profile (descriptive: the 2° bins of a trial are "
                     "not independent).</p>"
                     + report.table(agreement_summary(agree), name="stats_agreement"))
        tests = report.get("stats_agreement_tests")
        if tests is not None and len(tests):
            parts.append("<h4>Model variants compared over subjects</h4><p>Paired t-tests on "
                         "each subject's mean squared difference [N·m²].</p>"
                         + report.table(_compact(tests, AGREEMENT_TEST_SHOWN),
                                        name="stats_agreement_tests", labels={"n_units": "n subjects"}))
    else:
        parts.append("<p class='note'>Model agreement: no modelled crank-torque profiles "
                     "(see the qa table).</p>")
    return "".join(parts)


def _anova_finding(anova: pd.DataFrame, analysis: str) -> str | None:
    rows = anova[anova["analysis"] == analysis]
    if rows.empty:
        return None
    findings = []
    for _, row in rows.iterrows():
        text = _text(row["report"])
        if not text:
            reason = _text(row["reason"])
            text = f"{_text(row['status']) or 'not estimable'}" + (f": {reason}" if reason
                                                                    else "")
        if "n = " not in text:
            text += f", n = {int(row['n_units'])} subjects"
        excluded = int(row["n_excluded"]) if "n_excluded" in row and pd.notna(
            row["n_excluded"]) else 0
        if excluded:
            text += f" ({excluded} excluded listwise for a missing level)"
        findings.append(f"<code>{html.escape(_text(row['dv']))}</code>: {html.escape(text)}")
    return "; ".join(findings)


def key_results(report: Report) -> list[KeyResult]:
    """Key results: the torque–velocity ANOVAs and the pooled peak firing angles.

    One item per ANOVA (active, passive: its APA report or "not estimable: reason", n) and
    per muscle (both sweeps' peaks with their intervals, or their status), each linking to the
    heading it comes from.
    """
    out = []
    anova = report.get("stats_anova")
    if anova is not None and len(anova):
        for analysis, name in (("active_torque_velocity", "Active torque–velocity ANOVA"),
                               ("passive_torque_velocity", "Passive torque–velocity ANOVA")):
            finding = _anova_finding(anova, analysis)
            if finding:
                out.append(KeyResult(name, finding, ANOVA_HEADING))
    peaks = report.get("stats_peak_angles")
    if peaks is not None and len(peaks):
        pooled = peaks[peaks["scope"] == "pooled"]
        for muscle in _muscles(pooled["muscle"]):
            rows = pooled[pooled["muscle"] == muscle]
            found = [f"{html.escape(_text(r['sweep']))}: {html.escape(peak_finding(r))}"
                     for _, r in rows.iterrows()]
            out.append(KeyResult(f"Peak firing angle, {muscle}", "; ".join(found),
                                 PEAK_HEADING))
    return out
