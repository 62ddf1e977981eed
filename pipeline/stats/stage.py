"""The statistics stage: the thesis's SPSS analyses from the processed tables, every time the same
(seed 003 §4.3.8, §4.4.4; seed 000 §3–5).

Reads (whatever of them exists; an analysis whose table is missing is skipped, with the reason in
``qa``): ``biodex_isokinetic``, ``biodex_fatigue``, ``biodex_contractions``, ``cycling_trials``,
``model_cycling_profiles`` (muscle-model stage) or ``cycling_profiles``.

Writes one tidy table per analysis (docs/methods.md §7 lists every column):

* ``stats_anova`` — repeated-measures ANOVAs (:mod:`.anova`): active torque at 60° vs velocity
  (7 levels, isometric = 0 °/s), passive torque vs velocity (6 levels), each fatigue variable vs
  time (first 60° test + 0–5 min), model performance (Pearson r) vs stimulation angle per muscle;
* ``stats_contrasts`` — their planned contrasts (simple vs isometric / vs 10 °/s; repeated
  between successive times);
* ``stats_exclusions`` — subjects left out of an ANOVA for a missing level (listwise);
* ``stats_regression`` and ``stats_regression_steps`` — forward stepwise OLS of each isometric
  parameter of Table 4.3.6.2 (:mod:`.regression`);
* ``stats_peak_angles``, ``stats_peak_terms``, ``stats_peak_points`` — Eq. 4.4.4.3–4.4.4.6 per
  muscle × sweep, pooled over subjects (the thesis's six regressions) and per subject-day
  (:mod:`.peaks`);
* ``stats_agreement``, ``stats_agreement_tests`` — Pearson r / RMS of model vs measurement per
  trial and the paired t-tests between model variants (:mod:`.agreement`).

:func:`stats_json` collects every number the report quotes.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..qa import check, qa_rows, where_study
from ..runner import Context
from ..tables import write_json
from . import agreement as agr
from .anova import ANOVA_COLUMNS, CONTRAST_COLUMNS, EXCLUSION_COLUMNS, contrasts, rm_anova
from .peaks import PEAK_COLUMNS, POINT_COLUMNS, TERM_COLUMNS, peak_regression, peak_row
from .regression import FORMS, MODEL_COLUMNS, PREDICTORS, STEP_COLUMNS, forward_stepwise
from .settings import StatsSettings, from_study

FATIGUE_VARIABLES = ("net_torque_nm", "rise_delay_ms", "rt50_ms", "rt95_ms", "rr50_nm_per_s",
                     "rr95_nm_per_s", "fall_delay_ms", "ft50_ms", "ft95_ms", "fr50_nm_per_s",
                     "fr95_nm_per_s")
#: dependent variables of the stepwise regressions: Table 4.3.6.2 (Max Torque is a predictor)
REGRESSION_VARIABLES = FATIGUE_VARIABLES
MUSCLES = ("quadriceps", "hamstrings", "gluteals")
SWEEPS = ("onset", "offset")
#: The tables the statistics read when present (003 §4.3.8, §4.4.4).
INPUTS = ("biodex_isokinetic", "biodex_fatigue", "biodex_contractions", "cycling_trials",
          "cycling_profiles", "model_cycling_profiles")
TABLES = ("stats_anova", "stats_contrasts", "stats_exclusions", "stats_regression",
          "stats_regression_steps", "stats_peak_angles", "stats_peak_terms", "stats_peak_points",
          "stats_agreement", "stats_agreement_tests")
#: where every QA row of this stage is: the study as a whole, with the analysis named in
#: ``trial_id`` (e.g. ``stats/anova/fatigue``)
STUDY_WIDE = where_study("stats")

__all__ = ["FATIGUE_VARIABLES", "INPUTS", "MUSCLES", "REGRESSION_VARIABLES", "STUDY_WIDE",
           "SWEEPS", "TABLES", "agreement_summary", "biodex_anovas", "compute", "model_anovas",
           "peak_angles", "peak_data", "regression_data", "regressions", "run", "stats_json",
           "write_stats_json"]


# ---------------------------------------------------------------------------------------------
# ANOVAs


def _anova(data, dv, within, subject, levels, analysis, s: StatsSettings, kind=None,
           reference=None):
    row, d, excluded = rm_anova(data, dv, within, subject, levels, analysis=analysis,
                                alpha=s.alpha, sphericity_alpha=s.sphericity_alpha)
    con = contrasts(d, dv, within, subject, levels, kind, reference, analysis=analysis,
                    alpha=s.alpha) if kind and row["status"] == "ok" else \
        pd.DataFrame(columns=CONTRAST_COLUMNS)
    exc = [{"analysis": analysis, "dv": dv, **e} for e in excluded]
    return row, con, exc


def biodex_anovas(tables, s: StatsSettings, qa: list):
    rows, cons, excs = [], [], []
    iso = tables.get("biodex_isokinetic")
    if iso is None or iso.empty:
        qa.append(check(STUDY_WIDE | {"trial_id": "stats/anova/velocity"}, "anova_input", "warn",
                        message="biodex_isokinetic is missing: the velocity ANOVAs are not "
                                "computed"))
    else:
        v = pd.to_numeric(iso["velocity_dps"], errors="coerce")
        levels = sorted(float(x) for x in v.dropna().unique())
        col = s.active_torque_column if s.active_torque_column in iso.columns else "net_torque_nm"
        ref = 0.0 if 0.0 in levels else (levels[0] if levels else 0.0)
        out = _anova(iso.assign(velocity_dps=v), col, "velocity_dps", "subject", levels,
                     "active_torque_velocity", s, "simple", ref)
        rows.append(out[0]); cons.append(out[1]); excs += out[2]
        pas = [x for x in levels if x > 0]
        ref_p = 10.0 if 10.0 in pas else (pas[0] if pas else 10.0)
        if "passive_torque_nm" in iso.columns:
            out = _anova(iso.assign(velocity_dps=v), "passive_torque_nm", "velocity_dps",
                         "subject", pas, "passive_torque_velocity", s, "simple", ref_p)
            rows.append(out[0]); cons.append(out[1]); excs += out[2]
    fat = tables.get("biodex_fatigue")
    if fat is None or fat.empty:
        qa.append(check(STUDY_WIDE | {"trial_id": "stats/anova/fatigue"}, "anova_input", "warn",
                        message="biodex_fatigue is missing: the fatigue ANOVAs are not computed"))
    else:
        order = fat.sort_values("point").drop_duplicates("point")
        labels = [str(x) for x in order["fatigue_point"]] if "fatigue_point" in fat.columns \
            else [str(x) for x in order["point"]]
        f = fat.assign(time=fat["fatigue_point"].astype(str) if "fatigue_point" in fat.columns
                       else fat["point"].astype(str))
        for dv in FATIGUE_VARIABLES:
            if dv not in f.columns:
                continue
            out = _anova(f, dv, "time", "subject", labels, "fatigue", s, "repeated")
            rows.append(out[0]); cons.append(out[1]); excs += out[2]
    return rows, cons, excs


def model_anovas(agree: pd.DataFrame, s: StatsSettings, qa: list):
    rows, cons, excs = [], [], []
    a = agree[agree["variant"] == s.model_variant] if len(agree) else agree
    if a.empty:
        return rows, cons, excs
    reps = agr.representative_levels(a, s.n_representative_angles)
    a = a.assign(level=[f"{float(on):g}–{float(off):g}" for on, off in
                        zip(a["onset_deg"], a["offset_deg"])])
    for muscle, lv in reps.groupby("muscle", sort=True):
        levels = list(lv["level"])
        out = _anova(a[a["muscle"] == muscle], "pearson_r", "level", "subject", levels,
                     f"model_performance_{muscle}", s)
        rows.append(out[0]); excs += out[2]
    return rows, cons, excs


# ---------------------------------------------------------------------------------------------
# Regression


def regression_data(contractions: pd.DataFrame) -> pd.DataFrame:
    """Included isometric contractions (isometric session, velocity 0) averaged per trial, with
    knee angle²: one observation per trial, nested in its subject."""
    c = contractions
    sel = c["included"].astype(bool) if "included" in c.columns else pd.Series(True, c.index)
    if "session" in c.columns:
        sel &= c["session"] == "isometric"
    if "velocity_dps" in c.columns:
        sel &= pd.to_numeric(c["velocity_dps"], errors="coerce").fillna(0) == 0
    c = c[sel]
    cols = [x for x in ("knee_angle_deg", "max_torque_nm", *REGRESSION_VARIABLES) if x in c.columns]
    c = c.groupby(["subject", "session", "trial"], as_index=False)[cols].mean()
    c["knee_angle_sq"] = c["knee_angle_deg"] ** 2
    return c.reset_index(drop=True)


def regressions(tables, s: StatsSettings, qa: list):
    """Both forms of every stepwise regression (:mod:`.regression`): over subjects (cluster-robust,
    the default) and as in the thesis (trial-level OLS)."""
    con = tables.get("biodex_contractions")
    if con is None or con.empty or "knee_angle_deg" not in con.columns:
        qa.append(check(STUDY_WIDE | {"trial_id": "stats/regression"}, "regression_input", "warn",
                        message="biodex_contractions is missing: the stepwise regressions are "
                                "not computed"))
        return (pd.DataFrame(columns=[*STEP_COLUMNS, "headline"]),
                pd.DataFrame(columns=[*MODEL_COLUMNS, "headline"]))
    data = regression_data(con)
    headline = s.regression_form
    steps, models = [], []
    for dv in REGRESSION_VARIABLES:
        if dv not in data.columns:
            continue
        for form in FORMS:
            st, mo = forward_stepwise(data, dv, PREDICTORS, s.entry_p, s.confidence, form=form)
            # the form stats.json and the report quote (setting regression_unit)
            steps.append(st.assign(headline=form == headline))
            models.append(mo.assign(headline=form == headline))
            status = mo["status"].iloc[0]
            if form == headline and status != "ok":
                reason = mo["reason"].iloc[0]
                qa.append(check(STUDY_WIDE | {"trial_id": f"stats/regression/{dv}"},
                                "regression_outcome",
                                "pass" if status.startswith("no predictor") else "warn",
                                message=f"{dv} ({form} form): {status}"
                                + (f" — {reason}" if reason else "")))
    return (pd.concat(steps, ignore_index=True) if steps else
            pd.DataFrame(columns=[*STEP_COLUMNS, "headline"]),
            pd.concat(models, ignore_index=True) if models else
            pd.DataFrame(columns=[*MODEL_COLUMNS, "headline"]))


# ---------------------------------------------------------------------------------------------
# Peak firing angles


def peak_data(trials: pd.DataFrame, muscle: str, sweep: str, angle_source: str
              ) -> tuple[pd.DataFrame, int]:
    """The included active trials of one muscle's sweep with their firing angle and power;
    also how many were dropped for a missing angle or power. ``cycling_trials.sweep`` holds
    "+"-joined sweeps (pipeline/cycling/sweeps.py): "onset+offset", where the two sweeps meet,
    is a trial of both regressions."""
    t = trials
    tokens = t["sweep"].where(t["sweep"].notna(), "").astype(str).str.split("+", regex=False)
    sel = tokens.map(lambda parts: sweep in parts).astype(bool) & (t["muscle"].astype(str) == muscle)
    if "included" in t.columns:
        sel &= t["included"].astype(bool)
    if "active" in t.columns:
        sel &= pd.to_numeric(t["active"], errors="coerce") == 1
    t = t[sel]
    col = {("onset", "measured"): "stim_on_deg", ("offset", "measured"): "stim_off_deg",
           ("onset", "set"): "onset_set_deg", ("offset", "set"): "offset_set_deg"}[(sweep, angle_source)]
    ang = pd.to_numeric(t[col], errors="coerce") if col in t.columns else pd.Series(np.nan, t.index)
    pw = pd.to_numeric(t["mean_power_w"], errors="coerce")
    ok = np.isfinite(ang) & np.isfinite(pw)
    t = t[ok]
    frame = pd.DataFrame({"trial_id": t["trial_id"].to_numpy(), "subject": t["subject"].to_numpy(),
                          "session": t["session"].to_numpy(),
                          "group": (t["subject"].astype(str) + "/" + t["session"].astype(str)).to_numpy(),
                          "trial": pd.to_numeric(t["trial"]).to_numpy(float),
                          "angle_deg": ang[ok].to_numpy(float) % 360.0,
                          "power_w": pw[ok].to_numpy(float)})
    return frame, int((~ok).sum())


def peak_angles(tables, s: StatsSettings, qa: list):
    trials = tables.get("cycling_trials")
    rows, terms, points = [], [], []
    if trials is None or trials.empty or "sweep" not in trials.columns or \
            "mean_power_w" not in trials.columns:
        why = ("cycling_trials is missing (no cycling trials)" if trials is None or trials.empty
               else "cycling_trials has no sweep column (written before nmes inferred sweeps: "
                    "run `nmes run` again)" if "sweep" not in trials.columns
               else "no cycling trial has a mean power")
        qa.append(check(STUDY_WIDE | {"trial_id": "stats/peaks"}, "peak_input", "warn",
                        message=f"{why}: no peak firing angles"))
        return (pd.DataFrame(columns=PEAK_COLUMNS), pd.DataFrame(columns=TERM_COLUMNS),
                pd.DataFrame(columns=POINT_COLUMNS))
    for i, muscle in enumerate(MUSCLES):
        for j, sweep in enumerate(SWEEPS):
            data, dropped = peak_data(trials, muscle, sweep, s.angle_source)
            analysis = STUDY_WIDE | {"trial_id": f"stats/peaks/{muscle}/{sweep}"}
            if dropped:
                qa.append(check(analysis, "peak_input", "warn", dropped,
                                message=f"{dropped} {muscle} {sweep}-sweep trial(s) without a "
                                        f"{s.angle_source} firing angle or power are left out"))
            if data.empty:
                continue
            row, tm, pts = peak_regression(
                data, muscle=muscle, sweep=sweep, scope="pooled", group_label="all",
                form=s.fatigue_form, angle_source=s.angle_source,
                min_trials_for_fatigue=s.min_trials_for_fatigue, confidence=s.confidence,
                bootstrap=s.bootstrap_resamples, seed=s.bootstrap_seed + 10 * i + j,
                count_from=s.trial_count_from)
            rows.append(row); terms += tm; points.append(pts)
            if row["status"] != "peak":
                qa.append(check(analysis, "peak_angle", "warn",
                                message=f"{muscle} {sweep} (pooled): {row['status']}"
                                + (f" — {row['message']}" if row["message"] else "")))
            n_fixed = sum(not t_["fatigue_fitted"] for t_ in tm)
            if n_fixed:
                qa.append(check(analysis, "peak_fatigue_term", "warn", n_fixed,
                                s.min_trials_for_fatigue,
                                f"{n_fixed} subject-day(s) with fewer than "
                                f"{s.min_trials_for_fatigue} trials: fatigue constant d_i fixed "
                                "at 0"))
            centre = row["unwrap_centre_deg"]
            for group, g in data.groupby("group", sort=True):
                r = peak_row(
                    g, muscle=muscle, sweep=sweep, scope="subject_day", group_label=group,
                    form=s.fatigue_form, angle_source=s.angle_source,
                    min_trials_for_fatigue=s.min_trials_for_fatigue, confidence=s.confidence,
                    centre=centre if np.isfinite(centre) else None,
                    count_from=s.trial_count_from)
                rows.append(r)
    return (pd.DataFrame(rows, columns=PEAK_COLUMNS),
            pd.DataFrame(terms, columns=TERM_COLUMNS),
            pd.concat(points, ignore_index=True) if points else pd.DataFrame(columns=POINT_COLUMNS))


# ---------------------------------------------------------------------------------------------
# The stage


def compute(tables, settings: StatsSettings | None = None) -> dict[str, pd.DataFrame]:
    """Every stats table from ``tables`` (anything with ``.get(name)``), plus ``qa``."""
    s = settings or StatsSettings()
    qa: list[dict] = []
    rows, cons, excs = biodex_anovas(tables, s, qa)
    long, why = agr.modelled_profiles(tables)
    if long is None:
        agree = pd.DataFrame(columns=agr.AGREEMENT_COLUMNS)
        tests = pd.DataFrame(columns=agr.TEST_COLUMNS)
        qa.append(check(STUDY_WIDE | {"trial_id": "stats/agreement"}, "agreement_input", "warn",
                        message=f"model agreement and the model-performance ANOVAs skipped: "
                                f"{why}"))
    else:
        agree = agr.agreement(long)
        tests = agr.variant_tests(long, s.alpha)
        r2, c2, e2 = model_anovas(agree, s, qa)
        rows += r2; cons += c2; excs += e2
    anova = pd.DataFrame(rows, columns=ANOVA_COLUMNS)
    for _, r in anova.iterrows():
        analysis = STUDY_WIDE | {"trial_id": f"stats/anova/{r['analysis']}/{r['dv']}"}
        if r["status"] != "ok":
            qa.append(check(analysis, "anova", "warn", message=f"{r['analysis']} ({r['dv']}): "
                                                               f"{r['status']} — {r['reason']}"))
        elif r["sphericity_violated"] or not r["sphericity_testable"]:
            why = "Mauchly's test rejects sphericity" if r["sphericity_violated"] else \
                f"Mauchly's test {r['mauchly_status']}"
            qa.append(check(analysis, "sphericity", "warn", r["mauchly_p"], s.sphericity_alpha,
                            f"{r['analysis']} ({r['dv']}): Greenhouse–Geisser corrected p used "
                            f"({why}), ε = {r['eps_gg']:.3f}"))
    exclusions = pd.DataFrame(excs, columns=EXCLUSION_COLUMNS)
    for _, e in exclusions.iterrows():
        qa.append(check(STUDY_WIDE | {"trial_id": f"stats/anova/{e['analysis']}/{e['dv']}"},
                        "listwise_exclusion", "warn",
                        message=f"{e['subject']} left out of {e['analysis']} ({e['dv']}): "
                                f"{e['reason']}"))
    steps, models = regressions(tables, s, qa)
    peaks, terms, points = peak_angles(tables, s, qa)
    return {
        "stats_anova": anova,
        "stats_contrasts": pd.concat([c for c in cons if len(c)], ignore_index=True)
        if any(len(c) for c in cons) else pd.DataFrame(columns=CONTRAST_COLUMNS),
        "stats_exclusions": exclusions,
        "stats_regression": models,
        "stats_regression_steps": steps,
        "stats_peak_angles": peaks,
        "stats_peak_terms": terms,
        "stats_peak_points": points,
        "stats_agreement": agree,
        "stats_agreement_tests": tests,
        "qa": qa_rows(qa),
    }


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    return compute(ctx.tables, from_study(ctx.study))


def write_stats_json(ctx, out_dir) -> None:
    """``stats.json``: every number the report quotes (issue 6 item 5)."""
    write_json(Path(out_dir) / "stats.json", stats_json(ctx.tables, ctx.study.settings.stats))




# ---------------------------------------------------------------------------------------------
# stats.json


def _clean(value):
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(float(value)) else float(value)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return value


def _records(frame: pd.DataFrame | None, columns=None) -> list[dict]:
    if frame is None or frame.empty:
        return []
    cols = [c for c in (columns or frame.columns) if c in frame.columns]
    return [{c: _clean(v) for c, v in zip(cols, row)} for row in frame[cols].itertuples(index=False)]


def stats_json(tables, settings: StatsSettings | None = None) -> dict:
    """Every number the report's statistics section quotes, from the stats tables."""
    anova = tables.get("stats_anova")
    cons = tables.get("stats_contrasts")
    out = {"settings": (settings or StatsSettings()).as_dict(), "anova": [], "regression": [],
           "peak_angles": _records(_pooled(tables.get("stats_peak_angles"))),
           "peak_angles_subject_day": _records(_subject_day(tables.get("stats_peak_angles"))),
           "agreement_summary": _records(agreement_summary(tables.get("stats_agreement"))),
           "agreement_tests": _records(tables.get("stats_agreement_tests")),
           "exclusions": _records(tables.get("stats_exclusions"))}
    for rec in _records(anova):
        if cons is not None and len(cons):
            c = cons[(cons["analysis"] == rec["analysis"]) & (cons["dv"] == rec["dv"])]
            rec["contrasts"] = _records(c)
        else:
            rec["contrasts"] = []
        out["anova"].append(rec)
    reg = tables.get("stats_regression")
    steps = tables.get("stats_regression_steps")
    headline = (settings or StatsSettings()).regression_form
    if reg is not None and len(reg) and "form" in reg.columns:
        reg = reg[reg["form"] == headline]
        steps = steps[steps["form"] == headline] if steps is not None and len(steps) else steps
    if reg is not None and len(reg):
        for dv, g in reg.groupby("dv", sort=False):
            st = steps[steps["dv"] == dv] if steps is not None and len(steps) else None
            out["regression"].append({"dv": dv, "terms": _records(g),
                                      "steps": _records(st) if st is not None else []})
    return out


def _pooled(peaks):
    return None if peaks is None or peaks.empty else peaks[peaks["scope"] == "pooled"]


def _subject_day(peaks):
    return None if peaks is None or peaks.empty else peaks[peaks["scope"] == "subject_day"]


def agreement_summary(agree: pd.DataFrame | None) -> pd.DataFrame:
    """Mean, SD and range of r and RMS per muscle × variant."""
    cols = ["muscle", "variant", "n_trials", "r_mean", "r_sd", "r_min", "r_max", "rms_mean_nm",
            "rms_sd_nm"]
    if agree is None or agree.empty:
        return pd.DataFrame(columns=cols)
    a = agree[agree["pearson_r"].notna()]
    if a.empty:
        return pd.DataFrame(columns=cols)
    g = a.groupby(["muscle", "variant"], sort=True)
    return g.agg(n_trials=("trial_id", "nunique"), r_mean=("pearson_r", "mean"),
                 r_sd=("pearson_r", "std"), r_min=("pearson_r", "min"),
                 r_max=("pearson_r", "max"), rms_mean_nm=("rms_nm", "mean"),
                 rms_sd_nm=("rms_nm", "std")).reset_index()[cols]
