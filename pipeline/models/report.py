"""The muscle-model section of the report (issue 5 item 8), from processed tables only.

Reads ``model_predictions``, ``model_curves``, ``model_fit_summary``, ``model_parameters``,
``model_interaction*``, ``model_cycling_profiles`` and ``model_cycling_agreement`` (written by
the ``model`` stage). Figures follow seed 000: measured vs modelled torque–angle with literature
(Fig. 3B) and fitted (Fig. 3C) constants; torque–velocity (Fig. 5); moment arms (Fig. 4);
force–length curves (Fig. 6); the interaction steps on the torque–angle (Fig. 7) and
torque–velocity (Fig. 8) curves; measured vs modelled crank torque per firing angle with r.
"""

from __future__ import annotations

import html

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..render import Tables, figure_html, table_html
from .compare import CURVE_LABEL

__all__ = ["model_section"]

LIT, FIT = "#1f77b4", "#d62728"


def _subjects(frame: pd.DataFrame) -> list[str]:
    return [s for s in dict.fromkeys(frame["subject"]) if s not in ("all", "pooled", "")]


def _torque_angle_fig(pred: pd.DataFrame, curves: pd.DataFrame):
    ta = pred[pred["curve"] == "torque_angle"]
    subjects = _subjects(ta)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, variant, colour, title in ((axes[0], "literature", LIT, "literature constants (cf. 000 Fig. 3B)"),
                                       (axes[1], "fitted", FIT, "fitted slack lengths (cf. 000 Fig. 3C)")):
        for k, s in enumerate(subjects):
            d = ta[ta["subject"] == s].sort_values("angle_deg")
            ax.plot(d["angle_deg"], d["measured_normalised"], "o", color="#333", ms=4,
                    label="measured" if k == 0 else None)
            ax.plot(d["angle_deg"], d[f"{variant}_normalised"], "-", color=colour, lw=1, alpha=0.8,
                    label="model" if k == 0 else None)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("knee angle [deg flexion]")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("torque / subject's max")
    fig.tight_layout()
    return fig


def _torque_velocity_fig(pred: pd.DataFrame):
    tv = pred[pred["curve"] == "torque_velocity"]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k, s in enumerate(_subjects(tv)):
        d = tv[tv["subject"] == s].sort_values("velocity_dps")
        ax.plot(d["velocity_dps"], d["measured_normalised"], "o", color="#333", ms=4,
                label="measured" if k == 0 else None)
        ax.plot(d["velocity_dps"], d["literature_normalised"], "-", color=LIT, lw=1,
                label="model, literature" if k == 0 else None)
        ax.plot(d["velocity_dps"], d["fitted_normalised"], "--", color=FIT, lw=1,
                label="model, fitted" if k == 0 else None)
    ax.set_xlabel("extension velocity [deg/s]")
    ax.set_ylabel("torque at 60° / isometric at 60°")
    ax.set_title("Torque–velocity (cf. seed 000 Fig. 5)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _curves_fig(curves: pd.DataFrame):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    arm = curves[curves["curve"] == "moment_arm"]
    # the per-subject fits and the first interaction steps keep the literature arm
    for variant, label, style in (("literature", "Kellis & Baltzopoulos (000 Eq. 2)", dict(color="#333", lw=2)),
                                  ("sarcomere_arm", "refitted with the sarcomere curve (000 Fig. 4B)",
                                   dict(color=FIT, lw=1.5))):
        d = arm[arm["variant"] == variant]
        if len(d):
            axes[0].plot(d["x"], d["y"] * 1000, label=label, **style)
    axes[0].set_xlabel("knee angle [deg flexion]")
    axes[0].set_ylabel("moment arm [mm]")
    axes[0].set_title("Quadriceps moment arm (cf. 000 Fig. 4)", fontsize=9)
    axes[0].legend(fontsize=6)
    fl = curves[curves["curve"] == "force_length"]
    for variant, d in fl.groupby("variant", sort=False):
        axes[1].plot(d["x"], d["y"], label={"delp": "Delp et al. 1990", "sarcomere": "sarcomere-based"}.get(variant, variant))
    axes[1].set_xlabel("fibre length / optimum")
    axes[1].set_ylabel("force / F0")
    axes[1].set_title("Force–length curves (cf. 000 Fig. 6)", fontsize=9)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _interaction_fig(pred: pd.DataFrame, curves: pd.DataFrame, steps: pd.DataFrame):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ta = pred[pred["curve"] == "torque_angle"]
    tv = pred[pred["curve"] == "torque_velocity"]
    for s in _subjects(ta):
        d = ta[ta["subject"] == s]
        axes[0].plot(d["angle_deg"], d["measured_normalised"], "o", color="#999", ms=3)
    for s in _subjects(tv):
        d = tv[tv["subject"] == s]
        axes[1].plot(d["velocity_dps"], d["measured_normalised"], "o", color="#999", ms=3)
    rms = steps.set_index("step") if len(steps) else pd.DataFrame()
    for step in ("delp", "sarcomere", "sarcomere_arm"):
        d = curves[(curves["curve"] == "torque_angle") & (curves["variant"] == step)]
        if len(d):
            axes[0].plot(d["x"], d["y"], label=f"{step} ({rms.loc[step, 'rms_isometric_percent']:.1f} %)")
    for step in ("delp", "delp_hill", "sarcomere_arm_pm", "sarcomere_arm_hill"):
        d = curves[(curves["curve"] == "torque_velocity") & (curves["variant"] == step)]
        if len(d):
            axes[1].plot(d["x"], d["y"], label=f"{step} ({rms.loc[step, 'rms_isokinetic_percent']:.1f} %)")
    axes[0].set_xlabel("knee angle [deg flexion]")
    axes[0].set_ylabel("torque / max")
    axes[0].set_title("Interaction, torque–angle (cf. 000 Fig. 7)", fontsize=9)
    axes[1].set_xlabel("extension velocity [deg/s]")
    axes[1].set_ylabel("torque at 60° / isometric")
    axes[1].set_title("Interaction, torque–velocity (cf. 000 Fig. 8)", fontsize=9)
    for ax in axes:
        ax.legend(fontsize=6)
    fig.tight_layout()
    return fig


def _cycling_fig(prof: pd.DataFrame, agree: pd.DataFrame, per_muscle: int = 4):
    """Measured vs modelled crank torque, one row per muscle group and one panel per firing-angle
    setting (the first trial of the first ``per_muscle`` settings; r of every trial is in the
    table below)."""
    muscles = list(dict.fromkeys(prof["muscle"]))
    picks = []
    for m in muscles:
        d = prof[prof["muscle"] == m].drop_duplicates(["subject", "onset_deg", "offset_deg"])
        picks.append(d["trial_id"].head(per_muscle).tolist())
    cols = max(len(p) for p in picks)
    fig, axes = plt.subplots(len(muscles), cols, figsize=(2.6 * cols, 2.1 * len(muscles)),
                             squeeze=False, sharex=True)
    r_of = agree.set_index(["trial_id", "variant"])["pearson_r"]
    for row, (m, ids) in enumerate(zip(muscles, picks)):
        for col in range(cols):
            ax = axes[row, col]
            if col >= len(ids):
                ax.set_visible(False)
                continue
            t = prof[prof["trial_id"] == ids[col]]
            ax.plot(t["angle_deg"], t["measured_torque_nm"], color="#333", lw=1, label="measured")
            ax.plot(t["angle_deg"], t["literature_torque_nm"], color=LIT, lw=1, label="literature")
            txt = f"r {r_of.get((ids[col], 'literature'), np.nan):.2f}"
            if t["fitted_torque_nm"].notna().any():
                ax.plot(t["angle_deg"], t["fitted_torque_nm"], color=FIT, lw=1, ls="--", label="fitted")
                txt += f" / {r_of.get((ids[col], 'fitted'), np.nan):.2f}"
            first = t.iloc[0]
            ax.set_title(f"{m} {first['subject']} {first['onset_deg']:g}–{first['offset_deg']:g}°, {txt}",
                         fontsize=6.5)
            ax.tick_params(labelsize=6)
            ax.axhline(0, color="#ccc", lw=0.5)
    axes[0, 0].legend(fontsize=5)
    for ax in axes[-1]:
        ax.set_xlabel("crank angle [deg]", fontsize=7)
    fig.suptitle("Measured vs modelled net crank torque [N·m] (r: literature / fitted)", fontsize=9)
    fig.tight_layout()
    return fig


def _failures_html(summary: pd.DataFrame) -> str:
    """A paragraph naming every failed per-subject fit with its reason ("" when none)."""
    if "fit_status" not in summary:
        return ""
    bad = summary[(summary["subject"] != "all") & (summary["fit_status"] != "ok")]
    if not len(bad):
        return ""
    items = "".join(f"<li><b>{html.escape(str(r['subject']))}</b>, "
                    f"{html.escape(CURVE_LABEL.get(r['curve'], str(r['curve'])))}: "
                    f"{html.escape(str(r['fit_reason']))}</li>" for _, r in bad.iterrows())
    return ("<h3>Failed fits</h3><p class='failed'>These fits did not give a result; the subject's "
            "fitted model is not used (no fitted crank-torque variant, model curve or statistics):</p>"
            f"<ul>{items}</ul>")


def _constants_html(params: pd.DataFrame) -> str:
    """The fitted constants per subject; a value from a failed fit is shown as "failed" and the
    reason listed below the table."""
    fitted = params[params["variant"] == "fitted"]
    keep = [c for c in ("strength_n", "vastus_slack_m", "rectus_slack_m", "a_rel", "b_rel_per_s")
            if c in set(fitted["parameter"])]
    rows, notes = [], {}
    for subject, g in fitted.groupby("subject", sort=False):
        g = g.set_index("parameter")
        row = {"subject": subject}
        for k in keep:
            status = g.loc[k, "fit_status"] if "fit_status" in g else "ok"
            v = g.loc[k, "value"]
            if status == "failed":
                row[k] = "failed"
                notes[(subject, g.loc[k, "fit"])] = g.loc[k, "fit_reason"]
            else:
                row[k] = "" if pd.isna(v) else f"{v:.4g}"
        rows.append(row)
    text = table_html(pd.DataFrame(rows, columns=["subject", *keep]))
    if notes:
        text += "<ul>" + "".join(f"<li>{html.escape(str(s))} {html.escape(str(f).replace('_', ' '))} fit failed: "
                                 f"{html.escape(str(r))}</li>" for (s, f), r in notes.items()) + "</ul>"
    return text


def _fit_errors_html(summary: pd.DataFrame) -> str:
    """The failed fits, then the per-subject fit errors and the literature-vs-fitted tests."""
    parts = [_failures_html(summary)]
    per = summary[summary["subject"] != "all"]
    over = summary[summary["subject"] == "all"]
    parts.append("<h3>Fit errors</h3><p>RMS error as % of the normalised maximum (000 reports "
                 "13.8 % and 13.5 % for the torque–angle fits). A fit fails — and its subject's "
                 "fitted model is used nowhere downstream — when the optimiser did not converge, a "
                 "parameter sits at a bound, the Jacobian is singular or a standard error is not "
                 "finite, or the RMS error is above the limit (docs/model.md); failed fits are "
                 "retried first, from start values computed from the data, then by differential "
                 "evolution. Per-subject rows are descriptive: the points of one curve are "
                 "not independent, so no test is made on them.</p>"
                 + table_html(per[[c for c in ("subject", "curve", "n_points", "rms_literature_percent",
                                               "rms_fitted_percent", "fit_status", "fit_method",
                                               "fit_reason") if c in per]]))
    if len(over):
        parts.append("<p>Literature vs fitted over subjects: each subject's mean squared "
                     "normalised error under each variant, paired t-test over subjects (unit = "
                     "subject; subjects whose fit failed left out; not estimable with fewer than "
                     "2 residual degrees of freedom).</p>"
                     + table_html(over[[c for c in ("curve", "unit", "n_units", "mean_sq_literature",
                                                    "mean_sq_fitted", "t", "df", "p", "test_status",
                                                    "test_reason") if c in over]]))
    return "".join(parts)


def _interaction_html(pred: pd.DataFrame, curves: pd.DataFrame, steps: pd.DataFrame,
                      moves: pd.DataFrame | None, corr: pd.DataFrame | None,
                      tests: pd.DataFrame | None) -> str:
    """Seed 000 §5.4's parameter-interaction steps: figure, failed steps, moves, correlation, tests."""
    parts = []
    parts.append("<h3>Parameter interaction (seed 000 §5.4)</h3><p>Each step refits one part "
                 "of the model to all subjects' normalised curves, starting from the step "
                 "before: swap the force–length curve, refit the moment arm with the slack "
                 "lengths, refit Hill's a and b. The moves table shows how each refit moved the "
                 "other parameters; the correlation matrix how interchangeable they are.</p>")
    parts.append(figure_html(_interaction_fig(pred, curves, steps), "parameter interaction"))
    failed = steps[steps["fit_status"] != "ok"] if "fit_status" in steps else steps.iloc[:0]
    if len(failed):
        parts.append("<p class='failed'>Failed steps (no curve, moves or tests from them): "
                     + "; ".join(f"<b>{html.escape(str(r['step']))}</b>: {html.escape(str(r['fit_reason']))}"
                                 for _, r in failed.iterrows()) + "</p>")
    parts.append(table_html(steps))
    if moves is not None and len(moves):
        parts.append("<p>Change from the previous step:</p>" + table_html(moves))
    if corr is not None and len(corr):
        m = corr[corr["matrix"] == "isometric"].pivot(index="parameter", columns="other", values="r")
        parts.append("<p>Correlation of the five fitted parameters (step sarcomere_arm):</p>"
                     + table_html(m.reset_index(), "{:.2f}"))
    if tests is not None and len(tests):
        parts.append("<p>Tests between consecutive steps: per-subject mean squared errors, "
                     "paired over subjects (000 §5.2–5.3 paired the points; points are not "
                     "independent units).</p>" + table_html(tests))
    return "".join(parts)


def _crank_torque_html(prof: pd.DataFrame, agree: pd.DataFrame, summary: pd.DataFrame | None
                       ) -> str:
    """Measured vs modelled crank torque: figure, subjects without a fitted variant, agreement."""
    parts = []
    parts.append("<h3>Crank torque</h3><p>Each active cycling trial simulated with the subject's "
                 "geometry, stimulated muscle group and firing angles (seed 003 §4.2); Pearson "
                 "r and RMS difference over the 2° bins.</p>")
    parts.append(figure_html(_cycling_fig(prof, agree), "measured vs modelled crank torque"))
    if summary is not None and len(summary) and "fit_status" in summary:
        gone = sorted({str(r["subject"]) for _, r in summary.iterrows()
                       if r["subject"] != "all" and r["fit_status"] != "ok"})
        quad = set(agree.loc[agree["muscle"] == "quadriceps", "subject"].astype(str))
        gone = [g for g in gone if g in quad]
        if gone:
            parts.append("<p class='failed'>No fitted variant for " + ", ".join(map(html.escape, gone))
                         + ": a fit of the subject failed (see Failed fits); only the literature "
                         "model is compared.</p>")
    by = agree.groupby(["muscle", "variant"]).agg(
        n_trials=("trial_id", "nunique"), pearson_r_mean=("pearson_r", "mean"),
        pearson_r_min=("pearson_r", "min"), rms_nm_mean=("rms_nm", "mean")).reset_index()
    parts.append(table_html(by))
    parts.append(table_html(agree[["trial_id", "muscle", "onset_deg", "offset_deg", "variant",
                                   "pearson_r", "rms_nm", "measured_mean_nm", "model_mean_nm"]]))
    return "".join(parts)


def model_section(tables: Tables) -> str | None:
    """HTML of the model section, or ``None`` when the model stage wrote nothing to show."""
    pred = tables.get("model_predictions")
    curves = tables.get("model_curves")
    if pred is None or curves is None:
        return None
    summary = tables.get("model_fit_summary")
    params = tables.get("model_parameters")
    steps = tables.get("model_interaction")
    moves = tables.get("model_interaction_moves")
    corr = tables.get("model_interaction_correlation")
    tests = tables.get("model_interaction_tests")
    prof = tables.get("model_cycling_profiles")
    agree = tables.get("model_cycling_agreement")
    if pred.empty and (agree is None or agree.empty):
        return None
    parts = ["<h2>Muscle model</h2>",
             "<p>The bundled Hill model (seed 000 App. A; docs/model.md) with literature constants "
             "and with each subject's fitted tendon slack lengths, strength and Hill constants. "
             "Normalised curves: measured ÷ the subject's maximum (torque–angle) or ÷ its isometric "
             "torque at 60° (torque–velocity); the model on the same scale.</p>"]
    if len(pred):
        if (pred["curve"] == "torque_angle").any():
            parts.append(figure_html(_torque_angle_fig(pred, curves), "measured vs modelled torque-angle"))
        if (pred["curve"] == "torque_velocity").any():
            parts.append(figure_html(_torque_velocity_fig(pred), "measured vs modelled torque-velocity"))
    if summary is not None and len(summary):
        parts.append(_fit_errors_html(summary))
    if params is not None and len(params):
        parts.append("<h3>Fitted constants</h3>" + _constants_html(params))
    parts.append(figure_html(_curves_fig(curves), "moment arms and force-length curves"))
    if steps is not None and len(steps):
        parts.append(_interaction_html(pred, curves, steps, moves, corr, tests))
    if prof is not None and len(prof) and agree is not None and len(agree):
        parts.append(_crank_torque_html(prof, agree, summary))
    return "".join(parts)
