"""The statistics section of the report (seed 003 §4.3.8, §4.4.4): ANOVA tables with F, df and
GG-corrected df, p, ε, effect size and contrasts; the stepwise regressions; power against firing
angle per muscle group with the fitted quadratic, the peak and its interval."""

from __future__ import annotations


import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..render import Tables, figure_html, table_html
from .stage import agreement_summary

__all__ = ["AGREEMENT_TEST_SHOWN", "ANOVA_SHOWN", "CONTRAST_SHOWN", "PEAK_SHOWN",
           "REGRESSION_SHOWN", "peak_figure", "stats_section"]

# the APA ``report`` string carries F, df, ε, p and the effect sizes; the tables under
# processed/ have every number
ANOVA_SHOWN = ["analysis", "dv", "n_units", "n_excluded", "status", "report", "reason"]
CONTRAST_SHOWN = ["analysis", "dv", "contrast", "n_units", "mean_difference", "ci_low", "ci_high",
                  "status", "report", "reason"]
REGRESSION_SHOWN = ["dv", "form", "term", "coef", "ci_low", "ci_high", "status", "report",
                    "reason"]
PEAK_SHOWN = ["muscle", "sweep", "status", "n_trials", "n_units", "peak_mod360_deg",
              "ci_low_deg", "ci_high_deg", "interval_status", "boot_ci_low_deg",
              "boot_ci_high_deg", "message"]
AGREEMENT_TEST_SHOWN = ["muscle", "variant_a", "variant_b", "n_units", "n_trials", "mean_sq_a",
                        "mean_sq_b", "status", "report", "reason"]


def _cols(frame: pd.DataFrame, cols) -> pd.DataFrame:
    return frame[[c for c in cols if c in frame.columns]]


def peak_figure(peaks: pd.DataFrame, points: pd.DataFrame):
    """Power against firing angle per muscle (rows) and sweep (columns): trials adjusted to the
    common curve (their subject-day's c_i and fatigue removed), the fitted quadratic, the peak
    and its 95 % interval (delta method, bootstrap dashed)."""
    pooled = peaks[peaks["scope"] == "pooled"]
    muscles = [m for m in ("quadriceps", "hamstrings", "gluteals") if m in set(pooled["muscle"])]
    if not muscles:
        return None
    fig, axes = plt.subplots(len(muscles), 2, figsize=(10, 2.8 * len(muscles)), squeeze=False)
    for i, muscle in enumerate(muscles):
        for j, sweep in enumerate(("onset", "offset")):
            ax = axes[i, j]
            row = pooled[(pooled["muscle"] == muscle) & (pooled["sweep"] == sweep)]
            pts = points[(points["muscle"] == muscle) & (points["sweep"] == sweep)]
            ax.set_title(f"{muscle}, {sweep}", fontsize=9)
            ax.set_xlabel(f"stimulation {sweep} angle [deg, unwrapped]", fontsize=8)
            ax.set_ylabel("power [W] (adjusted)", fontsize=8)
            ax.tick_params(labelsize=7)
            if row.empty:
                ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center")
                continue
            r = row.iloc[0]
            for _, g in pts.groupby("group", sort=True):
                ax.plot(g["angle_deg"], g["adjusted_w"], "o", ms=2.5, alpha=0.7)
            if np.isfinite(r["a"]) and len(pts):
                x = np.linspace(pts["angle_deg"].min(), pts["angle_deg"].max(), 200)
                ax.plot(x, r["a"] * x + r["b"] * x**2 + r["c_mean_w"], color="k", lw=1.2,
                        label="fitted quadratic")
            if np.isfinite(r["peak_deg"]):
                ax.axvline(r["peak_deg"], color="#c00000", lw=1.0,
                           label=f"peak {r['peak_mod360_deg']:.1f}°")
                if np.isfinite(r["ci_low_deg"]) and np.isfinite(r["ci_high_deg"]):
                    ax.axvspan(r["ci_low_deg"], r["ci_high_deg"], color="#c00000", alpha=0.12,
                               lw=0, label="95 % CI (delta, by subject)")
                for edge in (r["boot_ci_low_deg"], r["boot_ci_high_deg"]):
                    if np.isfinite(edge):
                        ax.axvline(edge, color="#c00000", lw=0.7, ls="--")
            else:
                ax.text(0.02, 0.92, r["status"], transform=ax.transAxes, fontsize=8,
                        color="#c00000")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6, loc="lower center")
    fig.tight_layout()
    return fig


def stats_section(tables: Tables) -> str | None:
    anova = tables.get("stats_anova")
    if anova is None:
        return None
    parts = ["<h2>Statistics</h2><p>Seed 003 §4.3.8 and §4.4.4 (pingouin, statsmodels, scipy; "
             "docs/methods.md §7). Every test is over subjects, the independent unit (trials "
             "are averaged within their subject, or enter nested in it); a test the data cannot "
             "support is marked <em>not estimable</em> with the reason. The p used is "
             "Greenhouse–Geisser corrected where Mauchly's test rejects sphericity (or is not "
             "estimable); contrasts are judged on Holm-adjusted p.</p>"]
    if len(anova):
        parts.append("<h3>Repeated-measures ANOVAs</h3>" + table_html(_cols(anova, ANOVA_SHOWN)))
    exc = tables.get("stats_exclusions")
    if exc is not None and len(exc):
        parts.append("<h4>Subjects excluded listwise</h4>" + table_html(exc))
    con = tables.get("stats_contrasts")
    if con is not None and len(con):
        parts.append("<h3>Planned contrasts</h3>" + table_html(_cols(con, CONTRAST_SHOWN)))
    reg = tables.get("stats_regression")
    if reg is not None and len(reg):
        parts.append("<h3>Forward stepwise regressions (Table 4.3.6.2 parameters)</h3><p>Form "
                     "<em>subject</em>: one observation per trial, standard errors cluster-robust "
                     "by subject, t with subjects − 1 degrees of freedom. Form <em>thesis</em>: "
                     "the thesis's trial-level OLS, shown for comparison; its p treats trials as "
                     "independent and is optimistic.</p>"
                     + table_html(_cols(reg, REGRESSION_SHOWN)))
    steps = tables.get("stats_regression_steps")
    if steps is not None and len(steps):
        parts.append("<h4>Steps</h4>" + table_html(_cols(steps, ["dv", "form", "step",
                                                                "predictor", "r", "entered",
                                                                "t", "df", "p", "r2",
                                                                "r2_change", "note"])))
    peaks = tables.get("stats_peak_angles")
    if peaks is not None and len(peaks):
        pooled = peaks[peaks["scope"] == "pooled"]
        parts.append("<h3>Peak firing angles (Eq. 4.4.4.3–4.4.4.6)</h3>"
                     + table_html(_cols(pooled, PEAK_SHOWN)))
        points = tables.get("stats_peak_points")
        if points is not None and len(points):
            fig = peak_figure(peaks, points)
            if fig is not None:
                parts.append(figure_html(fig, "power against firing angle"))
        sd = peaks[peaks["scope"] == "subject_day"]
        if len(sd):
            parts.append("<h4>Per subject-day</h4>" + table_html(
                _cols(sd, ["muscle", "sweep", "group", "status", "n_trials", "peak_mod360_deg",
                           "se_delta_deg", "ci_low_deg", "ci_high_deg"])))
    agree = tables.get("stats_agreement")
    if agree is not None and len(agree):
        parts.append("<h3>Model against measurement (crank torque)</h3>"
                     + table_html(agreement_summary(agree)))
        tests = tables.get("stats_agreement_tests")
        if tests is not None and len(tests):
            parts.append("<h4>Model variants compared over subjects (paired t-tests on each "
                         "subject's mean squared difference)</h4>"
                         + table_html(_cols(tests, AGREEMENT_TEST_SHOWN)))
    else:
        parts.append("<p class='note'>Model agreement: no modelled crank-torque profiles "
                     "(see the qa table).</p>")
    return "".join(parts)
