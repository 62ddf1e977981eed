"""Forward stepwise linear regression (seed 003 §4.3.8) with statsmodels OLS, in two forms.

"The effect of knee angle on isometric muscle performance parameters from Table 4.3.6.2 were
analysed by Linear Regression using Knee Angle, Knee Angle Squared and Max Torque as predictors …
using a forwards stepping strategy whereby predictors were entered sequentially in descending
order of their correlation to the dependent variable."

Reading used: the candidate predictors are ranked once by |Pearson r| with the dependent
variable; they are tried in that order, each added to the model if its coefficient's t-test p
(in the model that includes it) is below ``entry_p`` (0.05, SPSS's PIN); the first candidate that
fails stops the procedure (the less correlated ones after it are not tried: "entered
sequentially in descending order"). No predictor entering is a result, reported as the
intercept-only model with R² = 0, not an error.

The two forms (``form``), both always computed, on the same observations (one per trial):

* ``"subject"`` (the default, headlined): the trials of one subject are not independent, so the
  coefficients' standard errors are cluster-robust by subject (statsmodels ``cov_type="cluster"``
  with its small-sample correction G/(G−1)·(N−1)/(N−K)) and every t and F has G − 1 residual
  degrees of freedom (G subjects): ``unit = "subject"``, ``n_units = G``. Fewer than 3 subjects
  (G − 1 < 2) is "not estimable"; a candidate model with more parameters than G − 1 is not
  tried (the cluster-robust covariance has rank at most G − 1).
* ``"thesis"``: the literal SPSS analysis, ordinary OLS with trials as independent observations
  (``unit = "trial"``, N − K − 1 degrees of freedom). Kept so the thesis can be reproduced; its p
  values are optimistic because trials of one subject are correlated, which the row says.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..inference import MIN_RESIDUAL_DF, SUBJECT, f_report, spread_is_noise, t_report

__all__ = ["FORMS", "MODEL_COLUMNS", "PREDICTORS", "STEP_COLUMNS", "THESIS_NOTE",
           "forward_stepwise"]

PREDICTORS = ("knee_angle_deg", "knee_angle_sq", "max_torque_nm")
FORMS = ("subject", "thesis")
STEP_COLUMNS = ["dv", "form", "unit", "n_units", "step", "predictor", "abs_r", "r", "entered",
                "coef", "se", "t", "df", "p", "r2", "r2_change", "f_change", "p_f_change", "n",
                "note"]
MODEL_COLUMNS = ["dv", "form", "unit", "n_units", "term", "coef", "se", "t", "df", "p", "ci_low",
                 "ci_high", "r2", "r2_adj", "F", "df_model", "df_resid", "p_F", "n",
                 "predictors", "status", "reason", "report"]
THESIS_NOTE = ("as in the thesis: trials as independent observations, so p is optimistic "
               "(trials of one subject are correlated)")


def _fit(y: np.ndarray, X, groups: np.ndarray | None):
    """OLS of ``y`` on a constant and the columns of the data frame ``X`` (or the constant
    alone); cluster-robust by ``groups`` with t(G − 1) inference when given. The results'
    parameters are in that order (constant first), as arrays."""
    import statsmodels.api as sm

    # the design statsmodels makes of sm.add_constant(X) (a column-major array), without the
    # data frame: the same numbers and layout, so the same fit
    X = np.asfortranarray(np.column_stack((np.ones(len(X)), X.to_numpy(float)))) \
        if X is not None else np.ones((y.size, 1))
    model = sm.OLS(y, X)
    if groups is None:
        return model.fit()
    return model.fit(cov_type="cluster", use_t=True,
                     cov_kwds={"groups": groups, "use_correction": True, "df_correction": True})


def _df(fit) -> float:
    return float(getattr(fit, "df_resid_inference", fit.df_resid))


def _complete_observations(data: pd.DataFrame, dv: str, predictors, form: str,
                           subject: str) -> tuple[pd.DataFrame, np.ndarray | None, int]:
    """The complete observations, each one's subject index and the number of units."""
    cols = [dv, *predictors] + ([subject] if form == "subject" else [])
    d = data[cols].copy()
    for c in (dv, *predictors):
        d[c] = pd.to_numeric(d[c], errors="coerce")
    d = d.dropna().reset_index(drop=True)
    groups = pd.factorize(d[subject].astype(str), sort=True)[0] if form == "subject" else None
    n_units = int(np.unique(groups).size) if groups is not None else len(d)
    return d, groups, n_units


def _data_reason(d: pd.DataFrame, dv: str, form: str, n_units: int) -> str | None:
    """Why no model can be tested on these observations, or None."""
    n = len(d)
    if n < 3:
        return f"{n} complete observation(s)"
    if spread_is_noise(d[dv]):
        return f"{dv} is constant"
    if form == "subject" and n_units - 1 < MIN_RESIDUAL_DF:
        return (f"{n_units} subject(s): cluster-robust inference over subjects has "
                f"{n_units - 1} degree(s) of freedom; at least {MIN_RESIDUAL_DF} are needed")
    return None


def _alone(base: dict, steps: list[dict], reason: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The steps taken so far and a "not estimable" intercept-only model saying why."""
    model = [{**base, "term": "const", "status": "not estimable", "reason": reason,
              "predictors": ""}]
    return pd.DataFrame(steps, columns=STEP_COLUMNS), pd.DataFrame(model, columns=MODEL_COLUMNS)


def _entry_order(d: pd.DataFrame, y: np.ndarray, predictors) -> tuple[dict, list[str]]:
    """Each predictor's r and the entry order, by descending |r| (seed 003 §4.3.8)."""
    r = {p: (float(np.corrcoef(d[p], y)[0, 1]) if not spread_is_noise(d[p]) else math.nan)
         for p in predictors}
    order = sorted(predictors, key=lambda p: (-abs(r[p]) if np.isfinite(r[p]) else math.inf))
    return r, order


def _not_tried(r_p: float, X: np.ndarray, n_params: int, max_params: int, base: dict
               ) -> str | None:
    """Why a candidate model is not fitted, or None."""
    singular = np.linalg.matrix_rank(np.column_stack([np.ones(base["n"]), X])) < n_params
    if not np.isfinite(r_p) or singular or n_params > max_params:
        return ("not tried: constant predictor" if not np.isfinite(r_p) else
                "not tried: singular design (collinear with the predictors entered)"
                if singular else
                f"not tried: {n_params} parameters need more than "
                f"{base['n_units']} {base['unit']}s")
    return None


def _step_forward(d: pd.DataFrame, y: np.ndarray, dv: str, groups, base: dict, entry_p: float,
                  max_params: int, predictors) -> tuple[list[dict], list[str], str | None]:
    """Forward steps (seed 003 §4.3.8): rows, predictors entered, exact-fit reason or None."""
    r, order = _entry_order(d, y, predictors)
    steps: list[dict] = []
    entered: list[str] = []
    r2_prev = 0.0
    for i, p in enumerate(order, start=1):
        cand = [*entered, p]
        row = {**base, "step": i, "predictor": p, "abs_r": abs(r[p]), "r": r[p],
               "entered": False, "note": ""}
        note = _not_tried(r[p], d[cand].to_numpy(float), len(cand) + 1, max_params, base)
        if note is not None:
            row["note"] = note
            steps.append(row)
            break
        fit = _fit(y, d[cand], groups)
        if spread_is_noise(fit.resid, y):
            return steps, entered, (f"{' + '.join(cand)} fit {dv} exactly (the residual SD is "
                                    "at rounding noise): no test has an error term")
        j = len(cand)                    # p's parameter (after the constant and `entered`)
        coef, se, pv = float(fit.params[j]), float(fit.bse[j]), float(fit.pvalues[j])
        row.update(coef=coef, se=se, t=float(fit.tvalues[j]), df=_df(fit), p=pv,
                   r2=float(fit.rsquared), r2_change=float(fit.rsquared - r2_prev),
                   f_change=float(fit.tvalues[j]) ** 2, p_f_change=pv)
        if np.isfinite(pv) and pv < entry_p:
            row["note"] = f"entered (p < {entry_p:g})"
            row["entered"] = True
            entered.append(p)
            r2_prev = float(fit.rsquared)
            steps.append(row)
        else:
            row["note"] = f"not entered (p ≥ {entry_p:g}); stepping stops"
            steps.append(row)
            break
    return steps, entered, None


def _final_model(y: np.ndarray, d: pd.DataFrame, entered: list[str], groups, base: dict,
                 confidence: float, form: str) -> list[dict]:
    """One row per term of the final model, with its F test on the inference df."""
    final = _fit(y, d[entered] if entered else None, groups)
    ci = np.asarray(final.conf_int(alpha=1 - confidence))
    params, bse = np.asarray(final.params), np.asarray(final.bse)
    tvals, pvals = np.asarray(final.tvalues), np.asarray(final.pvalues)
    df_inf = _df(final)
    status = "ok" if entered else "no predictor entered: intercept-only model"
    F = float(np.squeeze(final.fvalue)) if entered else math.nan
    # from F and the inference df explicitly: statsmodels' f_pvalue uses N − K unless fvalue,
    # which sets the cluster-robust df, was read first
    from scipy import stats

    p_F = float(stats.f.sf(F, float(final.df_model), df_inf)) if entered else math.nan
    model = []
    for j, term in enumerate(["const", *entered]):
        model.append({**base, "term": term, "coef": float(params[j]), "se": float(bse[j]),
                      "t": float(tvals[j]), "df": df_inf, "p": float(pvals[j]),
                      "ci_low": float(ci[j, 0]), "ci_high": float(ci[j, 1]),
                      "r2": float(final.rsquared) if entered else 0.0,
                      "r2_adj": float(final.rsquared_adj) if entered else 0.0,
                      "F": F, "df_model": float(final.df_model), "df_resid": df_inf, "p_F": p_F,
                      "predictors": " + ".join(entered), "status": status,
                      "reason": THESIS_NOTE if form == "thesis" else "",
                      "report": f"{term}: b = {float(params[j]):.4g} (SE {float(bse[j]):.2g}), "
                                + t_report(float(tvals[j]), df_inf, float(pvals[j]),
                                           n=base["n_units"], unit=base["unit"])
                      + (f"; model {f_report(F, float(final.df_model), df_inf, p_F)}, "
                         f"R² = {final.rsquared:.2f}" if entered and j == 0 else "")})
    return model


def forward_stepwise(data: pd.DataFrame, dv: str, predictors=PREDICTORS, entry_p: float = 0.05,
                     confidence: float = 0.95, form: str = "subject",
                     subject: str = "subject") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Steps taken and the final model's coefficients (one row per term) for ``dv``.

    ``form``: ``"subject"`` (cluster-robust by ``data[subject]``, G − 1 df) or ``"thesis"``
    (trial-level OLS); see the module notes.
    """
    d, groups, n_units = _complete_observations(data, dv, predictors, form, subject)
    n = len(d)
    unit = SUBJECT if form == "subject" else "trial"
    base = {"dv": dv, "form": form, "unit": unit, "n_units": n_units, "n": n}
    reason = _data_reason(d, dv, form, n_units)
    if reason is not None:
        return _alone(base, [], reason)
    y = d[dv].to_numpy(float)
    max_params = n_units - 1 if form == "subject" else n - MIN_RESIDUAL_DF
    steps, entered, reason = _step_forward(d, y, dv, groups, base, entry_p, max_params,
                                           predictors)
    if reason is not None:
        return _alone(base, steps, reason)
    if form == "thesis":
        for s in steps:
            s["note"] = f"{s['note']}; {THESIS_NOTE}"
    model = _final_model(y, d, entered, groups, base, confidence, form)
    return pd.DataFrame(steps, columns=STEP_COLUMNS), pd.DataFrame(model, columns=MODEL_COLUMNS)
