"""One-way repeated-measures ANOVA with Mauchly's test and the Greenhouse–Geisser correction, and
the planned within-subject contrasts (seed 003 §4.3.8, §4.4.4; seed 000 §3–4).

The statistics are pingouin's (:func:`pingouin.rm_anova` with ``correction=True``, and the paired
:func:`pingouin.ttest` as :func:`.ttest.paired_ttest` computes it without the power and Bayes
factor it also computes); this module only prepares the long-format data, applies the
listwise exclusion the thesis's SPSS analyses imply (a subject missing any level is left out,
and named), decides which p-value is *used* and writes tidy rows.

Which p is used: the uncorrected p when Mauchly's test does not reject sphericity at
``sphericity_alpha``; the Greenhouse–Geisser corrected p when it does (003 §4.3.8: "For those
cases violating the assumption … significance was established using a Greenhouse-Geisser
adjustment"), and also when Mauchly's test cannot be computed because there are fewer subjects
than levels (n − 1 < k − 1: the covariance of the contrasts is singular) — the conservative
choice, reported as such. With two levels sphericity holds trivially (ε = 1).

Contrasts (SPSS "Tests of Within-Subjects Contrasts"): each contrast is a difference of two
levels per subject, tested against 0 with its own error term, i.e. a paired t-test, F(1, n−1) =
t². *Simple* contrasts compare each level with a reference level (velocity: isometric for the
active torque, 10 °/s for the passive torque), *repeated* contrasts each level with the next
(fatigue times). ``p`` is unadjusted, as SPSS prints it; ``p_holm`` is Holm-adjusted over the
estimable contrasts of one analysis, and ``significant`` is judged on ``p_holm``.

Units and estimability (:mod:`.inference`): every row is a test over subjects (``unit =
"subject"``, ``n_units``), on one value per subject × level (trials and contractions of a subject
are averaged first: they are repeated measures within it, never extra subjects). A test with
fewer than 2 residual degrees of freedom, or whose error variance is at floating-point noise, is
``status = "not estimable"`` with the reason and no statistic. Mauchly's test is "not estimable"
with fewer subjects than levels; the Greenhouse–Geisser correction is then applied anyway (its ε
is still defined), which is the conservative choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..inference import (MIN_RESIDUAL_DF, SUBJECT, f_report, noise_floor, spread_is_noise,
                        t_report)
from .ttest import paired_ttest

__all__ = ["ANOVA_COLUMNS", "CONTRAST_COLUMNS", "EXCLUSION_COLUMNS", "complete_cases", "contrasts",
           "level_label", "rm_anova"]

ANOVA_COLUMNS = [
    "analysis", "dv", "factor", "levels", "n_levels", "unit", "n_units", "n_subjects",
    "n_excluded", "excluded_subjects", "status", "reason", "message", "report", "F", "df1",
    "df2", "df1_gg", "df2_gg", "eps_gg", "p_unc", "p_gg", "mauchly_w", "mauchly_p",
    "mauchly_status", "sphericity_testable", "sphericity_violated", "correction", "p",
    "significant", "np2", "ng2", "ss_effect", "ss_error", "ms_effect", "ms_error"]
CONTRAST_COLUMNS = [
    "analysis", "dv", "factor", "kind", "contrast", "level", "reference", "unit", "n_units", "n",
    "mean_level", "mean_reference", "mean_difference", "t", "df", "F", "p", "p_holm",
    "correction", "ci_low", "ci_high", "cohen_d", "significant", "status", "reason", "report"]
EXCLUSION_COLUMNS = ["analysis", "dv", "subject", "missing_levels", "reason"]


def level_label(value) -> str:
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return str(int(value))
    return str(value)


def complete_cases(data: pd.DataFrame, dv: str, within: str, subject: str,
                   levels: list) -> tuple[pd.DataFrame, list[dict]]:
    """The long table restricted to ``levels`` with one mean value per subject × level, keeping
    only subjects with a finite value at every level (listwise exclusion), and the excluded
    subjects with the levels they miss."""
    d = data[[subject, within, dv]].copy()
    d = d[d[within].isin(levels)]
    d[dv] = pd.to_numeric(d[dv], errors="coerce")
    d = d[np.isfinite(d[dv].to_numpy(dtype=float))]
    d = d.groupby([subject, within], sort=True, as_index=False)[dv].mean()
    excluded = []
    keep = []
    subjects, levels_had = d[subject].to_numpy(), d[within].to_numpy()
    for s in sorted(data[subject].dropna().unique(), key=str):
        have = set(levels_had[subjects == s])
        missing = [lv for lv in levels if lv not in have]
        if missing:
            excluded.append({"subject": s, "missing_levels": ", ".join(level_label(m) for m in missing),
                             "reason": "no value at " + ", ".join(level_label(m) for m in missing)
                                       + " (listwise exclusion)"})
        else:
            keep.append(s)
    out = d[d[subject].isin(keep)].copy()
    order = {lv: i for i, lv in enumerate(levels)}
    out = out.assign(_o=out[within].map(order)).sort_values([subject, "_o"]).drop(columns="_o")
    return out.reset_index(drop=True), excluded


def _num(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def _not_estimable(row: dict, reason: str) -> dict:
    row.update(status="not estimable", reason=reason)
    return row


def _anova_row(analysis: str, dv: str, within: str, levels: list, n: int,
               excluded: list[dict]) -> dict:
    """The ANOVA row before any test: the design, the subjects and the listwise exclusions."""
    row = {c: math.nan for c in ANOVA_COLUMNS}
    row.update(analysis=analysis, dv=dv, factor=within,
               levels=", ".join(level_label(v) for v in levels), n_levels=len(levels),
               unit=SUBJECT, n_units=n, n_subjects=n, n_excluded=len(excluded),
               excluded_subjects="; ".join(f"{e['subject']} ({e['reason']})" for e in excluded),
               status="ok", reason="", message="", report="", sphericity_testable=False,
               sphericity_violated=False, mauchly_status="", correction="", significant=False)
    if excluded:
        row["message"] = f"{len(excluded)} subject(s) excluded listwise for a missing level"
    return row


def _design_reason(row: dict, within: str, n: int, k: int, excluded: list[dict]) -> str | None:
    """Why n subjects × k levels allow no F test, or None (seed 003 §4.3.8)."""
    df_error = (n - 1) * (k - 1)
    if k < 2:
        return f"only {k} level(s) of {within}"
    if n < 2 or df_error < MIN_RESIDUAL_DF:
        who = (f"{n} subject(s) with a value at every level" if n else
               "no subject has a value at every level")
        return (f"{who}: {n} × {k} levels leave {max(df_error, 0)} residual degree(s) of "
                f"freedom; at least {MIN_RESIDUAL_DF} are needed"
                + (f" ({len(excluded)} subject(s) excluded for missing levels)" if excluded
                   else ""))
    if k > 2 and n < 3:
        # Mauchly's test is not estimable, so the p is Greenhouse–Geisser corrected, and with 2
        # subjects ε is its lower bound 1/(k − 1): 1 residual degree of freedom (pingouin's
        # Mauchly test divides by zero here)
        row.update(mauchly_status=f"not estimable: {n} subjects for {k} levels (Mauchly's test "
                                  f"needs at least {k})", correction="Greenhouse–Geisser",
                   eps_gg=1.0 / (k - 1))
        return (f"2 subjects × {k} levels: the Greenhouse–Geisser correction (Mauchly's test not "
                f"estimable) leaves 1 residual degree of freedom; at least {MIN_RESIDUAL_DF} "
                "are needed")
    return None


def _noise_reason(d: pd.DataFrame, dv: str, within: str, subject: str,
                  df_error: int) -> str | None:
    """Why the residual SD is at rounding noise (F has no error term), or None."""
    wide = d.pivot(index=subject, columns=within, values=dv).to_numpy(float)
    resid = wide - wide.mean(axis=1, keepdims=True) - wide.mean(axis=0) + wide.mean()
    sd_error = math.sqrt(float((resid ** 2).sum()) / df_error)
    floor = noise_floor(wide)
    if sd_error <= floor:
        same = "is the same at every level" if spread_is_noise(wide.ravel()) else \
            "changes by the same amount between levels"
        return (f"the residual SD ({sd_error:.3g}) is at the rounding noise of {dv} "
                f"(≤ {floor:.3g}): every subject's {dv} {same}, so F has no error term")
    return None


@dataclass(frozen=True)
class _Sphericity:
    """Mauchly's test, ε and the p used (seed 003 §4.3.8); see the module notes."""

    eps: float
    testable: bool
    w: float
    pw: float
    p_unc: float
    p_gg: float
    mauchly: str
    violated: bool
    correction: str
    p_used: float


def _sphericity(eff: pd.Series, n: int, k: int, sphericity_alpha: float) -> _Sphericity:
    """Mauchly's test and the p used, corrected or not (seed 003 §4.3.8)."""
    # pingouin ≥ 0.6 column names; indexed, not .get(): a renamed column must fail loudly,
    # never fall back to the uncorrected p
    eps = _num(eff["eps"]) if k > 2 else 1.0
    testable = k == 2 or (n - 1) >= (k - 1)
    w, pw = (_num(eff["W_spher"]), _num(eff["p_spher"])) if k > 2 else (1.0, 1.0)
    p_unc = _num(eff["p_unc"])
    p_gg = _num(eff["p_GG_corr"]) if k > 2 else p_unc
    if k == 2:
        mauchly = "not needed: with 2 levels sphericity holds (ε = 1)"
    elif not testable:
        mauchly = (f"not estimable: {n} subjects for {k} levels (Mauchly's test needs at least "
                   f"{k}: the covariance of the {k - 1} differences is singular)")
    else:
        mauchly = "ok"
    if not testable:
        w = pw = math.nan
        violated, correction = False, "Greenhouse–Geisser"
        p_used = p_gg
    else:
        violated = bool(k > 2 and np.isfinite(pw) and pw < sphericity_alpha)
        correction = "Greenhouse–Geisser" if violated else "none"
        p_used = p_gg if violated else p_unc
    return _Sphericity(eps=eps, testable=testable, w=w, pw=pw, p_unc=p_unc, p_gg=p_gg,
                       mauchly=mauchly, violated=violated, correction=correction, p_used=p_used)


def _fill_f_test(row: dict, eff: pd.Series, err: pd.Series, ng2: pd.DataFrame,
                 sph: _Sphericity, alpha: float, n: int) -> None:
    """The F test's columns and report, with the df its p was computed with."""
    df1, df2 = _num(eff["DF"]), _num(err["DF"])
    ms_error = _num(err["MS"])
    eps, p_used, correction = sph.eps, sph.p_used, sph.correction
    corrected = correction != "none"
    np2, ng2v = _num(eff["np2"]), _num(ng2.iloc[0]["ng2"])
    row.update(F=_num(eff["F"]), df1=df1, df2=df2, df1_gg=df1 * eps, df2_gg=df2 * eps,
               eps_gg=eps, p_unc=sph.p_unc, p_gg=sph.p_gg, mauchly_w=sph.w, mauchly_p=sph.pw,
               mauchly_status=sph.mauchly, sphericity_testable=bool(sph.testable),
               sphericity_violated=sph.violated, correction=correction, p=p_used,
               significant=bool(np.isfinite(p_used) and p_used < alpha), np2=np2, ng2=ng2v,
               ss_effect=_num(eff["SS"]), ss_error=_num(err["SS"]), ms_effect=_num(eff["MS"]),
               ms_error=ms_error)
    row["report"] = f_report(row["F"], df1 * eps if corrected else df1,
                             df2 * eps if corrected else df2, p_used,
                             correction=(correction if sph.testable else
                                         f"{correction}; Mauchly's test not estimable")
                             if corrected else "",
                             eps=eps if corrected else None,
                             effects={"partial η²": np2, "generalised η²": ng2v}, n=n)


def rm_anova(data: pd.DataFrame, dv: str, within: str, subject: str, levels: list, *,
             analysis: str, alpha: float = 0.05, sphericity_alpha: float = 0.05
             ) -> tuple[dict, pd.DataFrame, list[dict]]:
    """One-way repeated-measures ANOVA of ``dv`` over ``levels`` of ``within``, one value per
    subject × level (the subject is the unit).

    Returns the ANOVA row (:data:`ANOVA_COLUMNS`), the complete-case long data it was computed on
    and the excluded subjects. Never raises for too little data: ``status`` is "not estimable"
    and ``reason`` says why (fewer than 2 residual degrees of freedom, or a residual variance
    at floating-point noise; :mod:`.inference`).
    """
    d, excluded = complete_cases(data, dv, within, subject, levels)
    n, k = int(d[subject].nunique()), len(levels)
    row = _anova_row(analysis, dv, within, levels, n, excluded)
    reason = (_design_reason(row, within, n, k, excluded)
              or _noise_reason(d, dv, within, subject, (n - 1) * (k - 1)))
    if reason is not None:
        return _not_estimable(row, reason), d, excluded
    import pingouin as pg

    # one call: generalised η² is the effect size it reports; partial η² is pingouin's
    # ss_effect / (ss_effect + ss_error) of the same sums of squares
    res = pg.rm_anova(data=d, dv=dv, within=within, subject=subject, correction=True,
                      detailed=True, effsize="ng2")
    eff, err = res.iloc[0].copy(), res.iloc[1]
    ng2 = res.iloc[[0]][["ng2"]].reset_index(drop=True)
    eff["np2"] = eff["SS"] / (eff["SS"] + err["SS"])
    sph = _sphericity(eff, n, k, sphericity_alpha)
    row.update(mauchly_w=sph.w, mauchly_p=sph.pw, mauchly_status=sph.mauchly, eps_gg=sph.eps,
               sphericity_testable=bool(sph.testable), sphericity_violated=sph.violated,
               correction=sph.correction)
    df2_gg = _num(err["DF"]) * sph.eps
    if sph.correction != "none" and df2_gg < MIN_RESIDUAL_DF:
        # e.g. 2 subjects: the covariance of the differences has rank 1, so ε is its lower
        # bound 1/(k − 1) and the corrected test has 1 residual degree of freedom
        why = "sphericity rejected" if sph.violated else f"Mauchly's test {sph.mauchly}"
        return _not_estimable(
            row, f"the Greenhouse–Geisser correction ({why}) leaves {df2_gg:.2f} residual "
                 f"degree(s) of freedom (ε = {sph.eps:.2f}); at least {MIN_RESIDUAL_DF} are "
                 "needed"), d, excluded
    _fill_f_test(row, eff, err, ng2, sph, alpha, n)
    return row, d, excluded


def contrasts(d: pd.DataFrame, dv: str, within: str, subject: str, levels: list, kind: str,
              reference=None, *, analysis: str, alpha: float = 0.05) -> pd.DataFrame:
    """Planned within-subject contrasts on the complete-case data ``d`` of :func:`rm_anova`.

    ``kind="simple"``: every level against ``reference``; ``kind="repeated"``: each level against
    the previous one (the contrast is "level vs previous"). Paired t-tests (pingouin).
    """
    if kind == "simple":
        pairs = [(lv, reference) for lv in levels if lv != reference]
    elif kind == "repeated":
        pairs = [(levels[i + 1], levels[i]) for i in range(len(levels) - 1)]
    else:
        raise ValueError(f"unknown contrast kind {kind!r}")
    wide = d.pivot(index=subject, columns=within, values=dv) if len(d) else pd.DataFrame()
    rows = []
    for lv, ref in pairs:
        base = {"analysis": analysis, "dv": dv, "factor": within, "kind": kind,
                "contrast": f"{level_label(lv)} vs {level_label(ref)}", "level": level_label(lv),
                "reference": level_label(ref), "unit": SUBJECT, "n_units": int(len(wide)),
                "n": int(len(wide)), "correction": "Holm", "status": "ok", "reason": "",
                "report": ""}
        if wide.empty or lv not in wide.columns or ref not in wide.columns or \
                len(wide) - 1 < MIN_RESIDUAL_DF:
            rows.append({**base, "status": "not estimable",
                         "reason": f"{len(wide)} complete subject(s) leave {max(len(wide) - 1, 0)} "
                                   f"degree(s) of freedom; at least {MIN_RESIDUAL_DF} are needed"})
            continue
        x, y = wide[lv].to_numpy(float), wide[ref].to_numpy(float)
        diff = x - y
        base.update(mean_level=float(x.mean()), mean_reference=float(y.mean()),
                    mean_difference=float(diff.mean()))
        if spread_is_noise(diff, x, y):
            rows.append({**base, "status": "not estimable",
                         "reason": f"the difference is the same for every subject (SD "
                                   f"{np.std(diff, ddof=1):.3g}, at the rounding noise of the "
                                   f"values, ≤ {noise_floor(x, y):.3g}): t has no error term"})
            continue
        t = paired_ttest(x, y, confidence=0.95)
        ci = t["ci"]
        tv = float(t["T"])
        rows.append({**base, "t": tv, "df": float(t["dof"]), "F": tv * tv,
                     "p": float(t["p_val"]), "ci_low": float(ci[0]),
                     "ci_high": float(ci[1]),
                     # |d_av|, as pingouin's; signed like the mean difference
                     "cohen_d": float(np.sign(diff.mean()) * t["cohen_d"])})
    out = pd.DataFrame(rows, columns=CONTRAST_COLUMNS)
    ok = out["p"].notna()
    if ok.any():
        import pingouin as pg
        out.loc[ok, "p_holm"] = pg.multicomp(out.loc[ok, "p"].to_numpy(float), method="holm")[1]
    out["significant"] = out["p_holm"].lt(alpha).fillna(False).astype(bool)
    out.loc[ok, "report"] = [t_report(r.t, r.df, r.p, p_holm=r.p_holm, d=r.cohen_d, n=r.n_units)
                             for r in out[ok].itertuples()]
    return out
