"""Peak firing angles (seed 003 §4.4.4, Eq. 4.4.4.3–4.4.4.6) with their uncertainty.

Eq. 4.4.4.3, for one muscle group and one sweep (onset or offset), over all trials of every
subject-day *i*::

    additive (as printed):  P = a·x + b·x² + c_i + e^(d_i·trial)
    multiplicative:         P = (a·x + b·x² + c_i)·e^(d_i·trial)

with a, b shared by all subjects and c_i, d_i per subject-day, fitted by non-linear least squares
(:func:`scipy.optimize.curve_fit`, ``method="trf"``, analytic Jacobian, the covariance
s²(JᵀJ)⁻¹ that curve_fit returns; run by :func:`scipy.optimize.least_squares` as curve_fit
runs it, without curve_fit's per-call checks). Peak angle (Eq. 4.4.4.4) = −a/(2b), a maximum only if b < 0.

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

from ..inference import MIN_RESIDUAL_DF, SUBJECT
from ..signal import circular_mean_deg

__all__ = ["MIN_BOOTSTRAP_SUBJECTS", "PEAK_COLUMNS", "POINT_COLUMNS", "TERM_COLUMNS",
           "bootstrap_peak", "fit_eq_4443", "peak_and_errors", "peak_regression", "peak_row",
           "unwrap_deg"]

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
    if centre is None:
        c = circular_mean_deg(deg)
    else:
        c = float(centre)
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
        self.u2 = u**2
        n = u.size
        self._rows = np.arange(n)
        self._has = self.dpos[gidx] >= 0
        self._rows_has = self._rows[self._has]
        self._col_c = 2 + gidx
        self._col_d = 2 + self.G + self.dpos[gidx[self._has]]
        self._last = None                    # (theta, q, e) of the last value()

    def split(self, theta):
        alpha, beta = theta[0], theta[1]
        c = theta[2:2 + self.G]
        d = np.zeros(self.G)
        d[self.fg] = theta[2 + self.G:]
        return alpha, beta, c, d

    def _parts(self, theta):
        last = self._last
        if last is not None and last[0] is theta:
            return last[1], last[2]
        alpha, beta, c, d = self.split(theta)
        q = alpha * self.u + beta * self.u2 + c[self.g]
        e = np.exp(d[self.g] * self.t)
        self._last = (theta, q, e)
        return q, e

    def value(self, theta: np.ndarray) -> np.ndarray:
        """The model's power at parameters ``theta`` (an array)."""
        q, e = self._parts(theta)
        return q * e if self.form == "multiplicative" else q + e

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """∂ power / ∂ theta, shape (n, p)."""
        q, e = self._parts(theta)
        J = np.zeros((self.u.size, self.p))
        if self.form == "multiplicative":
            J[:, 0], J[:, 1] = self.u * e, self.u2 * e
            J[self._rows, self._col_c] = e
            J[self._rows_has, self._col_d] = (self.t * q * e)[self._has]
        else:
            J[:, 0], J[:, 1] = self.u, self.u2
            J[self._rows, self._col_c] = 1.0
            J[self._rows_has, self._col_d] = (self.t * e)[self._has]
        return J

    def __call__(self, _x, *theta):
        return self.value(np.asarray(theta, dtype=float))

    def jac(self, _x, *theta):
        return self.jacobian(np.asarray(theta, dtype=float))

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


def _setup(x, y, t, labels, gidx, *, form: str, min_trials_for_fatigue: int, count_from: str):
    """The model of one regression from unwrapped angles ``x``, power ``y``, trial numbers ``t``
    and the subject-day index ``gidx`` into the sorted ``labels``; or an error message."""
    G = labels.size
    # trials counted from each subject-day's first trial of the sweep (see the module notes)
    first = np.full(G, np.inf)
    np.minimum.at(first, gidx, t)
    if count_from == "sweep":
        t = t - first[gidx]
    counts = np.bincount(gidx, minlength=G)
    distinct = np.unique(np.round(x, 6)).size
    out = _model_of(x, y, t, gidx, counts, form=form,
                    min_trials_for_fatigue=min_trials_for_fatigue, distinct=distinct)
    return out if isinstance(out, str) else (*out, t, counts)


def _model_of(x, y, t, gidx, counts, *, form: str, min_trials_for_fatigue: int, distinct: int):
    """:class:`_Model` on the centred angles and its centre x0 and fatigue groups, or why the
    regression cannot be fitted; ``t`` already counted, ``counts`` the trials per group and
    ``distinct`` the number of distinct angles (to 1e-6°)."""
    G = counts.size
    fatigue = np.flatnonzero(counts >= max(int(min_trials_for_fatigue), 2))
    x0 = float(x.mean())
    model = _Model(x - x0, t, gidx, G, fatigue, form)
    n = y.size
    if distinct < 3:
        return f"{distinct} distinct angle(s): a quadratic needs 3"
    if n <= model.p:
        return (f"{n} trials for {model.p} parameters (2 shared + {G} c_i + "
                f"{fatigue.size} d_i): no residual degrees of freedom")
    return model, x0, fatigue


def _warm_start(start, labels, x0: float, fatigue):
    """``start`` (a, b, {group: c_i}, {group: d_i}) as centred parameters, or None if any is
    missing or not finite."""
    a0, b0, c_of, d_of = start
    return _centred_start(a0, b0, np.array([c_of.get(lab, math.nan) for lab in labels]),
                          np.array([d_of.get(lab, math.nan) for lab in labels]), x0, fatigue)


def _centred_start(a0: float, b0: float, c: np.ndarray, d: np.ndarray, x0: float, fatigue):
    """(a, b, c_i, d_i) of the uncentred equation as [α, β, c_i(u), d_j], or None if not all
    finite."""
    al0 = a0 + 2.0 * b0 * x0
    c0 = c + al0 * x0 - b0 * x0**2
    warm = np.concatenate(([al0, b0], c0, d[fatigue]))
    return warm if np.isfinite(warm).all() else None


class FitFailed(Exception):
    """The cases in which ``curve_fit`` raises (RuntimeError, ValueError, LinAlgError)."""


def _solve(model: "_Model", y, p0, tol: float):
    """Least squares as ``curve_fit(method="trf", x_scale="jac")`` does it
    (:func:`scipy.optimize.least_squares`, analytic Jacobian): the parameters, the Jacobian
    there and ½·RSS; :class:`FitFailed` where curve_fit raises."""
    from scipy.optimize import least_squares

    if not np.isfinite(y).all():
        raise FitFailed("array must not contain infs or NaNs")
    try:
        res = least_squares(lambda th: model.value(th) - y, p0, jac=model.jacobian,
                            method="trf", x_scale="jac", ftol=tol, xtol=tol, gtol=tol,
                            max_nfev=2000)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise FitFailed(str(exc)) from exc
    if not res.success:
        raise FitFailed(f"Optimal parameters not found: {res.message}")
    return res.x, res.jac, res.cost


def _covariance(J: np.ndarray, cost: float) -> np.ndarray:
    """``curve_fit``'s covariance of the parameters: s²·(JᵀJ)⁺ by SVD with the singular values
    below its threshold dropped, s² = 2·cost/(m − n); all inf when it cannot be estimated."""
    from scipy.linalg import svd

    m, n = J.shape
    _, s, VT = svd(J, full_matrices=False)
    threshold = np.finfo(float).eps * max(J.shape) * s[0]
    s = s[s > threshold]
    VT = VT[:s.size]
    pcov = np.dot(VT.T / s**2, VT)
    if np.isnan(pcov).any() or m <= n:
        return np.full((n, n), np.inf)
    return pcov * (2 * cost / (m - n))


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
    setup = _setup(x, y, np.asarray(trial, dtype=float), labels, gidx, form=form,
                   min_trials_for_fatigue=min_trials_for_fatigue, count_from=count_from)
    if isinstance(setup, str):
        return {"error": setup}
    model, x0, fatigue, t, counts = setup
    n = y.size
    p0 = _warm_start(start, labels, x0, fatigue) if start is not None else None
    if p0 is None:
        p0 = model.start(y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            popt, J, cost = _solve(model, y, p0, tol)
            pcov = _covariance(J, cost)
        except FitFailed as exc:
            return {"error": f"fit failed: {exc}"}
    resid = y - model.value(popt)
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
    from scipy import stats     # (imported when first needed: it is slow to import)

    tq = float(stats.t.ppf(0.5 + confidence / 2.0, dof)) if dof > 0 else math.nan
    return out | {"peak_deg": peak, "error_a_deg": abs(g[0]) * se_a,
                  "error_b_deg": abs(g[1]) * se_b, "se_delta_deg": se,
                  "ci_low_deg": peak - tq * se, "ci_high_deg": peak + tq * se}


def bootstrap_peak(frame: pd.DataFrame, fit: dict, *, form: str, min_trials_for_fatigue: int,
                   n_resamples: int, seed: int, confidence: float, count_from: str = "sweep"
                   ) -> dict:
    """Percentile bootstrap of the peak over subjects (``frame``: angle, power, trial, group,
    subject columns of the regression).

    Each resample draws ``len(subjects)`` subjects with replacement (``rng.choice``, seeded),
    sorted; every copy of a subject-day is its own group (``"S01/1#0"``, ``"S01/1#1"``, …) and
    the fit is :func:`fit_eq_4443`'s, warm-started from ``fit`` with ``tol=1e-9`` — the same
    numbers, assembled here from arrays instead of a data frame per resample. Resamples with
    the same subjects share one fit."""
    subj = frame["subject"].astype(str).to_numpy()
    subjects = np.array(sorted(np.unique(subj)))
    if subjects.size < MIN_BOOTSTRAP_SUBJECTS or n_resamples <= 0:
        return {"boot_n": 0, "boot_no_max": 0}
    rng = np.random.default_rng(seed)
    # rng.choice(subjects, size, replace=True) per resample is rng.integers(0, k, size): one
    # draw of all of them gives the same numbers in the same order
    picks = np.sort(rng.integers(0, subjects.size, size=(int(n_resamples), subjects.size)),
                    axis=1)
    boot = _Resampler(frame, subj, subjects, fit, form=form,
                      min_trials_for_fatigue=min_trials_for_fatigue, count_from=count_from)
    peaks, no_max = [], 0
    cache: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for pick in picks.tolist():
            key = tuple(pick)            # the fit depends only on which subjects, not the order
            if key not in cache:
                cache[key] = boot.peak(key)
            if cache[key] is None:
                no_max += 1
            else:
                peaks.append(cache[key])
    out = {"boot_n": len(peaks), "boot_no_max": no_max}
    if len(peaks) >= 10:
        lo, hi = np.quantile(peaks, [0.5 - confidence / 2, 0.5 + confidence / 2])
        out.update(boot_ci_low_deg=float(lo), boot_ci_high_deg=float(hi),
                   boot_se_deg=float(np.std(peaks, ddof=1)))
    return out


class _Resampler:
    """The regression of one bootstrap resample as :func:`fit_eq_4443` would set it up from the
    concatenated subjects' rows, from per-subject arrays computed once."""

    def __init__(self, frame, subj, subjects, fit, *, form, min_trials_for_fatigue, count_from):
        self.fit, self.form, self.min_trials = fit, form, min_trials_for_fatigue
        # element by element, so the same as on each resample: the angles unwrapped about the
        # full fit's centre, and each copy of a subject-day (one subject's rows of one group)
        # has its trials counted from its first
        x = unwrap_deg(frame["angle_deg"], fit["centre"])[0]
        y = np.asarray(frame["power_w"], dtype=float)
        t = np.asarray(frame["trial"], dtype=float).copy()
        names, g = np.unique(frame["group"].astype(str).to_numpy(), return_inverse=True)
        index_of = {str(lab): k for k, lab in enumerate(fit["labels"])}
        fit_index = np.array([index_of[str(nm)] for nm in names])
        self.rows, self.local, self.groups, self.counts, self.fit_k = [], [], [], [], []
        self.distinct = []
        for s in subjects:
            rows = np.flatnonzero(subj == s)
            own, local = np.unique(g[rows], return_inverse=True)
            if count_from == "sweep":
                first = np.full(own.size, np.inf)
                np.minimum.at(first, local, t[rows])
                t[rows] = t[rows] - first[local]
            self.rows.append(rows)
            self.local.append(local)
            self.groups.append([str(names[k]) for k in own])
            self.counts.append(np.bincount(local, minlength=own.size))
            self.fit_k.append(fit_index[own])
            self.distinct.append(np.unique(np.round(x[rows], 6)))
        self.x, self.y, self.t = x, y, t

    def peak(self, pick: tuple) -> float | None:
        """−a/(2b) of the resample of subjects ``pick`` (sorted), or None: no maximum or no
        fit."""
        # the copies' labels "<subject-day>#<position>" in np.unique's (sorted) order
        labs = [(f"{name}#{j}", j, k) for j, s in enumerate(pick)
                for k, name in enumerate(self.groups[s])]
        order = sorted(range(len(labs)), key=lambda i: labs[i][0])
        rank = np.empty(len(labs), dtype=np.int64)
        rank[order] = np.arange(len(labs))
        offsets = np.cumsum([0] + [len(self.groups[s]) for s in pick])
        rows = np.concatenate([self.rows[s] for s in pick])
        gidx = np.concatenate([rank[offsets[j] + self.local[s]] for j, s in enumerate(pick)])
        counts = np.concatenate([self.counts[s] for s in pick])[order]
        fit_k = np.concatenate([self.fit_k[s] for s in pick])[order]
        distinct = max(v.size for v in (self.distinct[s] for s in pick))
        if distinct < 3:
            distinct = np.unique(np.concatenate([self.distinct[s] for s in pick])).size
        x, y = self.x[rows], self.y[rows]
        setup = _model_of(x, y, self.t[rows], gidx, counts, form=self.form,
                          min_trials_for_fatigue=self.min_trials, distinct=distinct)
        if isinstance(setup, str):
            return None
        model, x0, fatigue = setup
        fit = self.fit
        p0 = _centred_start(fit["a"], fit["b"], fit["c"][fit_k], fit["d"][fit_k], x0, fatigue)
        if p0 is None:
            p0 = model.start(y)
        try:
            popt, J, _ = _solve(model, y, p0, 1e-9)
        except FitFailed:
            return None
        if not np.isfinite(J).all():     # curve_fit's covariance would fail
            return None
        M = np.array([[1.0, -2.0 * x0], [0.0, 1.0]])
        a, b = (float(v) for v in M @ np.array([popt[0], popt[1]]))
        if not b < 0:
            return None
        return -a / (2 * b)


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


def _first_by_group(values: pd.Series, gidx: np.ndarray, n_groups: int) -> list:
    """Each group's first non-missing value (``groupby(...).first()``), NaN if it has none."""
    v = values.to_numpy(dtype=object)
    have = np.flatnonzero(values.notna().to_numpy())
    out = [math.nan] * n_groups
    groups, first = np.unique(gidx[have], return_index=True)
    for k, i in zip(groups.tolist(), have[first].tolist()):
        out[k] = v[i]
    return out


def _term_rows(frame: pd.DataFrame, fit: dict, *, muscle: str, sweep: str,
               scope: str) -> list[dict]:
    """One row per subject-day: its c_i and d_i of Eq. 4.4.4.3 with their standard errors."""
    terms = []
    subj_of = _first_by_group(frame["subject"], fit["gidx"], fit["labels"].size)
    sess_of = _first_by_group(frame["session"], fit["gidx"], fit["labels"].size) \
        if "session" in frame.columns else None
    for k, lab in enumerate(fit["labels"]):
        terms.append({"muscle": muscle, "sweep": sweep, "scope": scope, "group": lab,
                      "subject": subj_of[k],
                      "session": sess_of[k] if sess_of is not None else "",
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


def _regress(frame: pd.DataFrame, *, muscle: str, sweep: str, scope: str, group_label: str,
             form: str, angle_source: str, min_trials_for_fatigue: int, confidence: float,
             bootstrap: int, seed: int, centre: float | None, count_from: str
             ) -> tuple[dict, dict | None]:
    """The peak row of :func:`peak_regression` and the fit (None when there is none)."""
    base = _base_columns(frame, muscle=muscle, sweep=sweep, scope=scope,
                         group_label=group_label, form=form, angle_source=angle_source,
                         confidence=confidence)
    pooled = scope == "pooled"
    if len(frame) == 0:
        return _empty_row(**base, status="no data", message="no included trials"), None
    fit = fit_eq_4443(frame["angle_deg"], frame["power_w"], frame["trial"], frame["group"],
                      form=form, min_trials_for_fatigue=min_trials_for_fatigue, centre=centre,
                      cluster=frame["subject"] if pooled else None, count_from=count_from)
    if "error" in fit:
        x, ctr = unwrap_deg(frame["angle_deg"], centre)
        return _empty_row(**base, status="not estimable", message=fit["error"],
                          angle_min_deg=float(x.min()), angle_max_deg=float(x.max()),
                          unwrap_centre_deg=ctr), None
    pk, df_inf, interval = _peak_interval(fit, base, pooled, confidence)
    row = _peak_row(base, fit, pk, df_inf, interval)
    if np.isfinite(row["peak_deg"]) and bootstrap and scope == "pooled":
        row.update(bootstrap_peak(frame, fit, form=form,
                                  min_trials_for_fatigue=min_trials_for_fatigue,
                                  n_resamples=bootstrap, seed=seed, confidence=confidence,
                                  count_from=count_from))
    return row, fit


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
    row, fit = _regress(frame, muscle=muscle, sweep=sweep, scope=scope, group_label=group_label,
                        form=form, angle_source=angle_source,
                        min_trials_for_fatigue=min_trials_for_fatigue, confidence=confidence,
                        bootstrap=bootstrap, seed=seed, centre=centre, count_from=count_from)
    if fit is None:
        return row, [], pd.DataFrame(columns=POINT_COLUMNS)
    terms = _term_rows(frame, fit, muscle=muscle, sweep=sweep, scope=scope)
    return row, terms, _point_rows(frame, fit, muscle=muscle, sweep=sweep, form=form)


def peak_row(frame: pd.DataFrame, *, muscle: str, sweep: str, scope: str = "pooled",
             group_label: str = "all", form: str = "multiplicative",
             angle_source: str = "measured", min_trials_for_fatigue: int = 3,
             confidence: float = 0.95, bootstrap: int = 0, seed: int = 0,
             centre: float | None = None, count_from: str = "sweep") -> dict:
    """The peak row of :func:`peak_regression` alone (no terms or points are built)."""
    return _regress(frame, muscle=muscle, sweep=sweep, scope=scope, group_label=group_label,
                    form=form, angle_source=angle_source,
                    min_trials_for_fatigue=min_trials_for_fatigue, confidence=confidence,
                    bootstrap=bootstrap, seed=seed, centre=centre, count_from=count_from)[0]
