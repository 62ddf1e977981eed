"""Peak firing angles (seed 003 §4.4.4, Eq. 4.4.4.3–4.4.4.6) with their uncertainty.

Eq. 4.4.4.3, for one muscle group and one sweep (onset or offset), over all trials of every
subject-day *i*::

    additive (as printed):  P = a·x + b·x² + c_i + e^(d_i·trial)
    multiplicative:         P = (a·x + b·x² + c_i)·e^(d_i·trial)

with a, b shared by all subjects and c_i, d_i per subject-day, fitted by non-linear least squares
(:func:`scipy.optimize.curve_fit`, ``method="trf"``, analytic Jacobian, the covariance
s²(JᵀJ)⁻¹ that curve_fit returns). Peak angle (Eq. 4.4.4.4) = −a/(2b), a maximum only if b < 0.

Uncertainty:

* the thesis's two error terms (Eq. 4.4.4.5–4.4.4.6, Kirkup 1994), reported as magnitudes:
  ``error_a = |−1/(2b)|·SE_a`` and ``error_b = |a/(2b²)|·SE_b`` (the "a₁" of Eq. 4.4.4.6 read as
  a). They ignore the covariance of a and b, which for uncentred angles (x ≈ 250°) is close to
  −1 in correlation, so each alone is far larger than the real uncertainty;
* beyond the thesis, the delta-method standard error ``SE² = gᵀ Σ g`` with
  g = (−1/(2b), a/(2b²)) and Σ the covariance of (a, b), and the interval peak ± t·SE;
* which Σ and which t: the pooled regression's trials come from several subjects and are not
  independent, so Σ is the cluster-robust (CR1 sandwich) covariance with the subjects as
  clusters and t has G − 1 degrees of freedom (``unit = "subject"``, ``n_units = G``); with
  fewer than 3 subjects the interval (and the two error terms) is "not estimable"
  (``interval_status``). A subject-day's own regression has its trials as the units
  (``unit = "trial (within subject-day)"``): Σ = s²(JᵀJ)⁻¹ and the fit's n − p degrees of
  freedom. The thesis's two error terms use the same Σ as the row's interval;
* a percentile bootstrap over subjects (whole subjects with all their days resampled with
  replacement, each copy its own c_i, d_i; :data:`~.settings.BOOTSTRAP_RESAMPLES` resamples).

Implementation notes. The fit is done with centred angles u = x − x₀ (x₀ = mean angle), the same
model reparametrised (a = α − 2βx₀, b = β, c_i(x) = c_i(u) + βx₀² − αx₀), so the normal equations
are well conditioned; a, b and their covariance are transformed back exactly. Angles are
unwrapped before fitting (onsets near TDC: 350° and 5° are 15° apart): each regression's angles
are put within ±180° of their circular mean. A subject-day with fewer than
``min_trials_for_fatigue`` trials in the sweep gets no d_i of its own (d_i = 0, reported).
"trial" is counted from the subject-day's first trial of the sweep (0, 1, 2, …), so c_i and the
shared a, b describe the curve at the start of each sweep: with the day's own trial numbers a
late sweep (the gluteals, trials 60–90) multiplies its quadratic by e^(d_i·80), which both
extrapolates a and b back to trial 0 and is ill-conditioned (a subject-day was once fitted by
e^(d_i·trial) → 0 with every prediction 0). The peak angle −a/(2b) does not depend on where the
count starts when there is one subject-day; with several it weights each at its sweep's start.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
from scipy import optimize, stats

from ..inference import MIN_RESIDUAL_DF, SUBJECT
from ..signal import circular_mean_deg

__all__ = ["MIN_BOOTSTRAP_SUBJECTS", "PEAK_COLUMNS", "POINT_COLUMNS", "TERM_COLUMNS",
           "bootstrap_peak", "fit_eq_4443", "peak_and_errors", "peak_regression", "unwrap_deg"]

PEAK_COLUMNS = [
    "muscle", "sweep", "scope", "group", "form", "angle_source", "status", "message", "n_trials",
    "n_subject_days", "n_subjects", "unit", "n_units", "n_params", "dof", "df_inference",
    "interval_status", "a", "b", "se_a", "se_b", "cov_ab",
    "corr_ab", "peak_deg", "peak_mod360_deg", "error_a_deg", "error_b_deg", "se_delta_deg",
    "ci_low_deg", "ci_high_deg", "boot_ci_low_deg", "boot_ci_high_deg", "boot_se_deg",
    "boot_n", "boot_no_max", "angle_min_deg", "angle_max_deg", "peak_inside", "unwrap_centre_deg",
    "rss", "rmse_w", "r2", "c_mean_w", "confidence"]
TERM_COLUMNS = ["muscle", "sweep", "scope", "group", "subject", "session", "n_trials", "c_w",
                "se_c_w", "d_per_trial", "se_d_per_trial", "fatigue_fitted"]
#: the bootstrap over subjects needs at least this many subjects (with 2 there are only 3
#: distinct resamples)
MIN_BOOTSTRAP_SUBJECTS = 3
POINT_COLUMNS = ["muscle", "sweep", "trial_id", "subject", "session", "group", "trial",
                 "angle_deg", "angle_raw_deg", "power_w", "fitted_w", "adjusted_w"]


def unwrap_deg(deg, centre: float | None = None) -> tuple[np.ndarray, float]:
    """Angles within ±180° of ``centre`` (default their circular mean), and the centre."""
    deg = np.asarray(deg, dtype=float)
    c = circular_mean_deg(deg) if centre is None else float(centre)
    return c + np.mod(deg - c + 180.0, 360.0) - 180.0, c


class _Model:
    """Eq. 4.4.4.3 on centred angles; parameters [α, β, c_1..c_G, d_j for fatigue groups]."""

    def __init__(self, u, trial, gidx, n_groups, fatigue_groups, form):
        self.u, self.t, self.g = u, trial, gidx
        self.G = n_groups
        self.fg = np.asarray(fatigue_groups, dtype=int)          # groups with their own d
        self.dpos = np.full(n_groups, -1)
        self.dpos[self.fg] = np.arange(self.fg.size)
        self.form = form
        self.p = 2 + n_groups + self.fg.size

    def split(self, theta):
        alpha, beta = theta[0], theta[1]
        c = theta[2:2 + self.G]
        d = np.zeros(self.G)
        d[self.fg] = theta[2 + self.G:]
        return alpha, beta, c, d

    def __call__(self, _x, *theta):
        alpha, beta, c, d = self.split(np.asarray(theta))
        q = alpha * self.u + beta * self.u**2 + c[self.g]
        e = np.exp(d[self.g] * self.t)
        return q * e if self.form == "multiplicative" else q + e

    def jac(self, _x, *theta):
        alpha, beta, c, d = self.split(np.asarray(theta))
        n = self.u.size
        J = np.zeros((n, self.p))
        e = np.exp(d[self.g] * self.t)
        rows = np.arange(n)
        if self.form == "multiplicative":
            q = alpha * self.u + beta * self.u**2 + c[self.g]
            J[:, 0], J[:, 1] = self.u * e, self.u**2 * e
            J[rows, 2 + self.g] = e
            has = self.dpos[self.g] >= 0
            J[rows[has], 2 + self.G + self.dpos[self.g[has]]] = (self.t * q * e)[has]
        else:
            J[:, 0], J[:, 1] = self.u, self.u**2
            J[rows, 2 + self.g] = 1.0
            has = self.dpos[self.g] >= 0
            J[rows[has], 2 + self.G + self.dpos[self.g[has]]] = (self.t * e)[has]
        return J

    def start(self, y):
        """Linear least squares with a per-group linear trend in trial as the fatigue term."""
        n = self.u.size
        X = np.zeros((n, 2 + self.G + self.fg.size))
        X[:, 0], X[:, 1] = self.u, self.u**2
        X[np.arange(n), 2 + self.g] = 1.0
        has = self.dpos[self.g] >= 0
        tc = self.t - np.array([self.t[self.g == k].mean() for k in range(self.G)])[self.g]
        X[np.arange(n)[has], 2 + self.G + self.dpos[self.g[has]]] = tc[has]
        coef = np.linalg.lstsq(X, y, rcond=None)[0]
        alpha, beta = coef[0], coef[1]
        c = coef[2:2 + self.G].copy()
        slope = np.zeros(self.G)
        slope[self.fg] = coef[2 + self.G:]
        tmean = np.array([self.t[self.g == k].mean() for k in range(self.G)])
        level = c - slope * tmean                        # value of the trend at trial 0
        if self.form == "multiplicative":
            base = np.array([np.mean(alpha * self.u[self.g == k] + beta * self.u[self.g == k]**2)
                             for k in range(self.G)]) + level
            d = np.where(np.abs(base) > 1e-9, slope / np.where(base == 0, 1, base), 0.0)
            c0 = level
        else:
            d = slope
            c0 = level - 1.0
        d = np.clip(d, -0.2, 0.2)
        return np.r_[alpha, beta, c0, d[self.fg]]


def _empty_row(**kw) -> dict:
    row = {c: math.nan for c in PEAK_COLUMNS}
    row.update(status="", message="", boot_n=0, boot_no_max=0, peak_inside=False)
    row.update(kw)
    return row


def fit_eq_4443(angle_deg, power_w, trial, group, *, form: str = "multiplicative",
                min_trials_for_fatigue: int = 3, centre: float | None = None, start=None,
                tol: float = 1e-10, cluster=None, count_from: str = "sweep"):
    """Fit Eq. 4.4.4.3 to one regression's data. Returns a dict with the parameters, covariance
    and fit quantities in the equation's own (uncentred) terms, or ``{"error": reason}``.

    ``start``: optional ``(a, b, {group: c_i}, {group: d_i})`` in the equation's terms (the
    bootstrap warm-starts from the full fit); otherwise a linear least-squares start.
    ``cluster``: optional label per observation (the subject); the result then also has
    ``cov_ab_cluster``, the cluster-robust (sandwich, CR1) covariance of (a, b), and
    ``n_clusters``. ``count_from``: ``"sweep"`` counts trials from each subject-day's first
    trial in the regression (the default, see the module notes); ``"day"`` uses the day's own
    trial numbers, as the thesis did (Eq. 4.4.4.3 "with each trial throughout a day's
    experiment"; ill-conditioned for late sweeps)."""
    x, ctr = unwrap_deg(angle_deg, centre)
    y = np.asarray(power_w, dtype=float)
    labels, gidx = np.unique(np.asarray(group).astype(str), return_inverse=True)
    G = labels.size
    # trials counted from each subject-day's first trial of the sweep (see the module notes)
    t = np.asarray(trial, dtype=float)
    first = np.full(G, np.inf)
    np.minimum.at(first, gidx, t)
    if count_from == "sweep":
        t = t - first[gidx]
    counts = np.bincount(gidx, minlength=G)
    fatigue = np.flatnonzero(counts >= max(int(min_trials_for_fatigue), 2))
    x0 = float(x.mean())
    u = x - x0
    model = _Model(u, t, gidx, G, fatigue, form)
    n = y.size
    if np.unique(np.round(x, 6)).size < 3:
        return {"error": f"{np.unique(np.round(x, 6)).size} distinct angle(s): a quadratic needs 3"}
    if n <= model.p:
        return {"error": f"{n} trials for {model.p} parameters (2 shared + {G} c_i + "
                         f"{fatigue.size} d_i): no residual degrees of freedom"}
    p0 = model.start(y)
    if start is not None:
        a0, b0, c_of, d_of = start
        al0 = a0 + 2.0 * b0 * x0
        c0 = np.array([c_of.get(lab, math.nan) for lab in labels]) + al0 * x0 - b0 * x0**2
        d0 = np.array([d_of.get(lab, math.nan) for lab in labels])
        warm = np.r_[al0, b0, c0, d0[fatigue]]
        if np.all(np.isfinite(warm)):
            p0 = warm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            popt, pcov = optimize.curve_fit(model, np.arange(n), y, p0=p0, jac=model.jac,
                                            method="trf", x_scale="jac", ftol=tol,
                                            xtol=tol, gtol=tol, max_nfev=2000)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
            return {"error": f"fit failed: {exc}"}
    resid = y - model(None, *popt)
    rss = float(resid @ resid)
    dof = n - model.p
    alpha, beta, c, d = model.split(popt)
    M = np.array([[1.0, -2.0 * x0], [0.0, 1.0]])          # (a, b) = M (α, β)
    ab = M @ np.array([alpha, beta])
    cov_ab = M @ pcov[:2, :2] @ M.T
    # c_i of the uncentred equation: α u + β u² = a x + b x² + (β x0² − α x0)
    shift = beta * x0**2 - alpha * x0
    sst = float(((y - y.mean()) ** 2).sum())
    se = np.sqrt(np.clip(np.diag(pcov), 0, None))
    extra = {}
    if cluster is not None:
        extra = _cluster_cov(model, popt, resid, np.asarray(cluster).astype(str), M)
    return {**extra, "a": float(ab[0]), "b": float(ab[1]), "cov_ab": cov_ab, "centre": ctr, "x": x,
            "x0": x0, "c": c + shift, "se_c": se[2:2 + G], "d": d,
            "se_d": np.array([se[2 + G + model.dpos[k]] if model.dpos[k] >= 0 else math.nan
                              for k in range(G)]),
            "fatigue": model.dpos >= 0, "labels": labels, "gidx": gidx, "counts": counts,
            "rss": rss, "dof": dof, "n": n, "p": model.p, "fitted": y - resid, "t": t,
            "r2": 1 - rss / sst if sst > 0 else math.nan, "theta": popt, "pcov": pcov}


def _cluster_cov(model: "_Model", theta, resid, cluster, M) -> dict:
    """CR1 sandwich covariance of (a, b) with the observations clustered (by subject):
    (JᵀJ)⁻¹ (Σ_g J_gᵀe_g e_gᵀJ_g) (JᵀJ)⁻¹ · G/(G−1) · (n−1)/(n−p), as statsmodels' OLS
    ``cov_type="cluster"``; it has rank at most G − 1, so inference on it uses t(G − 1)."""
    J = model.jac(None, *theta)
    labels, g = np.unique(cluster, return_inverse=True)
    G, (n, p) = labels.size, J.shape
    scores = np.zeros((G, p))
    np.add.at(scores, g, J * resid[:, None])
    bread = np.linalg.pinv(J.T @ J)
    factor = G / (G - 1) * (n - 1) / (n - p) if G > 1 and n > p else math.nan
    V = factor * bread @ (scores.T @ scores) @ bread
    return {"cov_ab_cluster": M @ V[:2, :2] @ M.T, "n_clusters": int(G)}


def peak_and_errors(a: float, b: float, cov_ab: np.ndarray, dof: int, confidence: float = 0.95
                    ) -> dict:
    """Eq. 4.4.4.4–4.4.4.6 and the delta-method interval for one (a, b) with covariance."""
    se_a, se_b = math.sqrt(max(cov_ab[0, 0], 0.0)), math.sqrt(max(cov_ab[1, 1], 0.0))
    out = {"se_a": se_a, "se_b": se_b, "cov_ab": float(cov_ab[0, 1]),
           "corr_ab": float(cov_ab[0, 1] / (se_a * se_b)) if se_a > 0 and se_b > 0 else math.nan}
    if not b < 0:
        return out | {"peak_deg": math.nan}
    peak = -a / (2.0 * b)
    g = np.array([-1.0 / (2.0 * b), a / (2.0 * b * b)])
    se = float(math.sqrt(max(g @ cov_ab @ g, 0.0)))
    tq = float(stats.t.ppf(0.5 + confidence / 2.0, dof)) if dof > 0 else math.nan
    return out | {"peak_deg": peak, "error_a_deg": abs(g[0]) * se_a,
                  "error_b_deg": abs(g[1]) * se_b, "se_delta_deg": se,
                  "ci_low_deg": peak - tq * se, "ci_high_deg": peak + tq * se}


def bootstrap_peak(frame: pd.DataFrame, fit: dict, *, form: str, min_trials_for_fatigue: int,
                   n_resamples: int, seed: int, confidence: float, count_from: str = "sweep"
                   ) -> dict:
    """Percentile bootstrap of the peak over subjects (``frame``: angle, power, trial, group,
    subject columns of the regression)."""
    subjects = np.array(sorted(frame["subject"].astype(str).unique()))
    if subjects.size < MIN_BOOTSTRAP_SUBJECTS or n_resamples <= 0:
        return {"boot_n": 0, "boot_no_max": 0}
    rng = np.random.default_rng(seed)
    by_subject = {s: frame[frame["subject"].astype(str) == s] for s in subjects}
    c_of = dict(zip(fit["labels"], fit["c"]))
    d_of = dict(zip(fit["labels"], fit["d"]))
    peaks, no_max = [], 0
    cache: dict = {}
    for _ in range(int(n_resamples)):
        pick = np.sort(rng.choice(subjects, size=subjects.size, replace=True))
        key = tuple(pick)
        if key in cache:                 # the fit depends only on which subjects, not the order
            if cache[key] is None:
                no_max += 1
            else:
                peaks.append(cache[key])
            continue
        parts = [by_subject[s].assign(group=by_subject[s]["group"].astype(str) + f"#{j}")
                 for j, s in enumerate(pick)]
        d = pd.concat(parts, ignore_index=True)
        labs = d["group"].unique()
        start = (fit["a"], fit["b"], {g: c_of[g.rsplit("#", 1)[0]] for g in labs},
                 {g: d_of[g.rsplit("#", 1)[0]] for g in labs})
        res = fit_eq_4443(d["angle_deg"], d["power_w"], d["trial"], d["group"], form=form,
                          min_trials_for_fatigue=min_trials_for_fatigue, centre=fit["centre"],
                          start=start, tol=1e-9, count_from=count_from)
        if "error" in res or not res["b"] < 0:
            cache[key] = None
            no_max += 1
            continue
        cache[key] = -res["a"] / (2 * res["b"])
        peaks.append(cache[key])
    out = {"boot_n": len(peaks), "boot_no_max": no_max}
    if len(peaks) >= 10:
        lo, hi = np.quantile(peaks, [0.5 - confidence / 2, 0.5 + confidence / 2])
        out.update(boot_ci_low_deg=float(lo), boot_ci_high_deg=float(hi),
                   boot_se_deg=float(np.std(peaks, ddof=1)))
    return out


def _base_columns(frame: pd.DataFrame, *, muscle: str, sweep: str, scope: str,
                  group_label: str, form: str, angle_source: str, confidence: float) -> dict:
    """The columns every peak row has: what was regressed, on how many trials and units."""
    base = dict(muscle=muscle, sweep=sweep, scope=scope, group=group_label, form=form,
                angle_source=angle_source, confidence=confidence,
                n_trials=int(len(frame)), n_subject_days=int(frame["group"].nunique()),
                n_subjects=int(frame["subject"].nunique()))
    pooled = scope == "pooled"
    base.update(unit=SUBJECT if pooled else "trial (within subject-day)",
                n_units=base["n_subjects"] if pooled else base["n_trials"])
    return base


def _peak_interval(fit: dict, base: dict, pooled: bool, confidence: float
                   ) -> tuple[dict, int, str]:
    """Peak, error terms and interval (Eq. 4.4.4.4–4.4.4.6), their df and status."""
    # pooled: trials of one subject are not independent, so the interval is cluster-robust by
    # subject with G − 1 degrees of freedom; within one subject-day the trials are the units
    cov, df_inf = (fit["cov_ab_cluster"], fit["n_clusters"] - 1) if pooled else \
        (fit["cov_ab"], fit["dof"])
    interval = "ok" if df_inf >= MIN_RESIDUAL_DF else (
        f"not estimable: {base['n_units']} {'subjects' if pooled else 'trials'} leave {df_inf} "
        f"degree(s) of freedom for the interval; at least {MIN_RESIDUAL_DF} are needed")
    if not np.all(np.isfinite(fit["cov_ab"])):
        # curve_fit's covariance is inf when JᵀJ is singular; the sandwich's pseudo-inverse would
        # hide that
        interval = "not estimable: the fit's Jacobian is singular (a and b not both determined)"
    pk = peak_and_errors(fit["a"], fit["b"], cov, df_inf, confidence)
    if interval != "ok":
        for k in ("se_a", "se_b", "cov_ab", "corr_ab", "error_a_deg", "error_b_deg",
                  "se_delta_deg", "ci_low_deg", "ci_high_deg"):
            pk[k] = math.nan
    return pk, df_inf, interval


def _peak_row(base: dict, fit: dict, pk: dict, df_inf: int, interval: str) -> dict:
    """The peak row: a peak inside/outside the tested angles, or no maximum (Eq. 4.4.4.4)."""
    x = fit["x"]
    row = _empty_row(**base, n_params=fit["p"], dof=fit["dof"], df_inference=df_inf,
                     interval_status=interval, a=fit["a"], b=fit["b"],
                     angle_min_deg=float(x.min()), angle_max_deg=float(x.max()),
                     unwrap_centre_deg=fit["centre"], rss=fit["rss"],
                     rmse_w=math.sqrt(fit["rss"] / fit["dof"]), r2=fit["r2"],
                     c_mean_w=float(np.mean(fit["c"])), **pk)
    if not np.isfinite(row["peak_deg"]):
        row.update(status="no maximum",
                   message=f"b = {fit['b']:.4g} ≥ 0: the fitted quadratic has no maximum, so "
                           "there is no peak angle")
        return row
    row["peak_mod360_deg"] = row["peak_deg"] % 360.0
    inside = bool(x.min() <= row["peak_deg"] <= x.max())
    row["peak_inside"] = inside
    row["status"] = "peak" if inside else "peak outside the angles tested"
    if not inside:
        row["message"] = (f"the maximum {row['peak_deg']:.1f}° lies outside the tested "
                          f"{x.min():.1f}–{x.max():.1f}°: an extrapolation")
    return row


def _term_rows(frame: pd.DataFrame, fit: dict, *, muscle: str, sweep: str,
               scope: str) -> list[dict]:
    """One row per subject-day: its c_i and d_i of Eq. 4.4.4.3 with their standard errors."""
    terms = []
    subj_of = frame.groupby(frame["group"].astype(str))["subject"].first()
    sess_of = frame.groupby(frame["group"].astype(str))["session"].first() \
        if "session" in frame.columns else None
    for k, lab in enumerate(fit["labels"]):
        terms.append({"muscle": muscle, "sweep": sweep, "scope": scope, "group": lab,
                      "subject": subj_of.get(lab, ""),
                      "session": sess_of.get(lab, "") if sess_of is not None else "",
                      "n_trials": int(fit["counts"][k]), "c_w": float(fit["c"][k]),
                      "se_c_w": float(fit["se_c"][k]), "d_per_trial": float(fit["d"][k]),
                      "se_d_per_trial": float(fit["se_d"][k]),
                      "fatigue_fitted": bool(fit["fatigue"][k])})
    return terms


def _point_rows(frame: pd.DataFrame, fit: dict, *, muscle: str, sweep: str,
                form: str) -> pd.DataFrame:
    """The trials' fitted power and power adjusted to the mean c_i, no fatigue (Eq. 4.4.4.3)."""
    g = fit["gidx"]
    c, d = fit["c"], fit["d"]
    t = fit["t"]
    y = frame["power_w"].to_numpy(float)
    cbar = float(np.mean(c))
    if form == "multiplicative":
        adjusted = y / np.exp(d[g] * t) - c[g] + cbar
    else:
        adjusted = y - c[g] - np.exp(d[g] * t) + cbar
    return pd.DataFrame({
        "muscle": muscle, "sweep": sweep,
        "trial_id": frame["trial_id"].to_numpy() if "trial_id" in frame.columns else "",
        "subject": frame["subject"].to_numpy(),
        "session": frame["session"].to_numpy() if "session" in frame.columns else "",
        "group": frame["group"].astype(str).to_numpy(), "trial": t, "angle_deg": fit["x"],
        "angle_raw_deg": frame["angle_deg"].to_numpy(float), "power_w": y,
        "fitted_w": fit["fitted"], "adjusted_w": adjusted})


def peak_regression(frame: pd.DataFrame, *, muscle: str, sweep: str, scope: str = "pooled",
                    group_label: str = "all", form: str = "multiplicative",
                    angle_source: str = "measured", min_trials_for_fatigue: int = 3,
                    confidence: float = 0.95, bootstrap: int = 0, seed: int = 0,
                    centre: float | None = None, count_from: str = "sweep"
                    ) -> tuple[dict, list[dict], pd.DataFrame]:
    """One regression of Eq. 4.4.4.3. ``frame`` has ``angle_deg`` (raw, 0–360), ``power_w``,
    ``trial``, ``group`` (subject-day), ``subject`` and optionally ``trial_id``, ``session``.

    Returns the peak row (:data:`PEAK_COLUMNS`), the per-subject-day terms and the points with
    the fitted and adjusted power. A fit with b ≥ 0 is reported as "no maximum", never as a peak.
    """
    base = _base_columns(frame, muscle=muscle, sweep=sweep, scope=scope,
                         group_label=group_label, form=form, angle_source=angle_source,
                         confidence=confidence)
    pooled = scope == "pooled"
    if len(frame) == 0:
        return _empty_row(**base, status="no data", message="no included trials"), [], \
            pd.DataFrame(columns=POINT_COLUMNS)
    fit = fit_eq_4443(frame["angle_deg"], frame["power_w"], frame["trial"], frame["group"],
                      form=form, min_trials_for_fatigue=min_trials_for_fatigue, centre=centre,
                      cluster=frame["subject"] if pooled else None, count_from=count_from)
    if "error" in fit:
        x, ctr = unwrap_deg(frame["angle_deg"], centre)
        return _empty_row(**base, status="not estimable", message=fit["error"],
                          angle_min_deg=float(x.min()), angle_max_deg=float(x.max()),
                          unwrap_centre_deg=ctr), [], pd.DataFrame(columns=POINT_COLUMNS)
    pk, df_inf, interval = _peak_interval(fit, base, pooled, confidence)
    row = _peak_row(base, fit, pk, df_inf, interval)
    if np.isfinite(row["peak_deg"]) and bootstrap and scope == "pooled":
        row.update(bootstrap_peak(frame.assign(angle_deg=frame["angle_deg"]), fit, form=form,
                                  min_trials_for_fatigue=min_trials_for_fatigue,
                                  n_resamples=bootstrap, seed=seed, confidence=confidence,
                                  count_from=count_from))
    terms = _term_rows(frame, fit, muscle=muscle, sweep=sweep, scope=scope)
    return row, terms, _point_rows(frame, fit, muscle=muscle, sweep=sweep, form=form)
