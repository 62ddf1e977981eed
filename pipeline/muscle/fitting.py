"""Fitting the quadriceps model to measured curves (seed 000 §5.1–5.3), with a defined failure.

* :func:`fit_slack_lengths` — vastus and rectus femoris tendon slack lengths to the normalised
  isometric torque–angle curve (000 §5.1; Table 1), minimising RMS error.
* :func:`fit_moment_arm_and_slack` — the moment-arm quadratic (000 Eq. 1) with the two slack
  lengths: five parameters (000 §5.2).
* :func:`fit_hill_constants` — Hill a and b to the torque–velocity data at 60° (000 §5.3,
  Table 2).
* :func:`fit_strength` — per-subject strength (total F0, 5.04:1 split) by linear least squares.
* :func:`compare_variants`, :func:`paired_test` — paired t-test of two model variants over
  independent units (subjects), one value per unit.

Data are long tables: isometric ``subject, knee_angle_deg, torque_nm``; isokinetic
``subject, velocity_dps, torque_nm`` (torque at 60°; velocity 0 rows, if any, are the isometric
reference). Each subject's torques are normalised by their maximum (isometric: 000 §4 "the
pattern of torque production was more consistent when normalised") or by their isometric torque
at 60° (isokinetic). The isometric model curve is put on that scale by the least-squares factor
(reading of "normalised": see ``_iso_model_norm``); the isokinetic model is divided by its own
isometric torque at 60°. Shape is thus fitted separately from strength (:func:`fit_strength`).
RMS error is reported as % of the (normalised) maximum, as 000 Fig. 3 does.

All nonlinear fits use ``scipy.optimize.least_squares`` with bounds; ``n_starts`` > 1 adds starts
drawn uniformly inside the bounds from ``numpy.random.default_rng(seed)`` (deterministic).
Uncertainty: standard errors from the Jacobian at the optimum, ``cov = s²(JᵀJ)⁻¹`` with s² the
residual variance, and the correlation matrix from it.

**Failure is defined here, not left to the optimiser** (docs/model.md "When a fit fails").
:func:`assess_fit` — the one function every fit's outcome goes through — marks a fit
``failed`` when the optimiser reports no convergence, a parameter lies within
:data:`BOUND_RTOL` of the bound width of a bound, the Jacobian is singular (reciprocal condition
of the column-scaled Jacobian below :data:`RCOND_MIN`) or a standard error is infinite/NaN, or
the RMS error exceeds :data:`RMS_LIMIT_PERCENT` (a global optimiser "converges" on random data
too). A failed fit is retried (:func:`_fit_with_retry`): from start values computed from the
data, then by ``scipy.optimize.differential_evolution`` over the bounds (seeded) polished by
``least_squares``. The first attempt that passes is the result; if none does, the fit is
returned with ``status = "failed"`` and the reasons, and callers must not use it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import pandas as pd

from ..inference import MIN_RESIDUAL_DF, MODEL_RTOL, spread_is_noise, t_report
from .params import MomentArmQuadratic, QuadricepsParams
from .quadriceps import (MTUBatch, _equilibrium_force, isokinetic_torque, isometric_torque_nm,
                         knee_moment_arm_m, mtu_lengths_m)

__all__ = [
    "FitResult", "FitCheck", "assess_fit", "normalise_isometric", "normalise_isokinetic",
    "isometric_residuals", "fit_slack_lengths", "fit_moment_arm_and_slack", "fit_hill_constants",
    "fit_strength", "compare_variants", "paired_test", "rms_percent", "RMS_LIMIT_PERCENT",
    "BOUND_RTOL", "RCOND_MIN", "SPREAD_RTOL",
]

# ---------------------------------------------------------------------------------------------
# What counts as a failed fit, and when a test is not estimable (docs/model.md)
# ---------------------------------------------------------------------------------------------

#: RMS error (% of the normalised maximum) above which a fit is failed, per curve. Seed 000's
#: fits to real curves reached 13.5–13.8 % (torque–angle, Fig. 3) and 9.4 % (torque–velocity,
#: Fig. 8B); the limits are about 1.5× those. ``strength`` is the absolute torque–angle curve.
RMS_LIMIT_PERCENT = {"isometric": 20.0, "isokinetic": 15.0, "strength": 20.0}
#: a parameter within this fraction of its bound width from a bound is "at the bound": the
#: optimum is then the bound's, not the data's
BOUND_RTOL = 1e-3
#: smallest reciprocal condition number (smallest ÷ largest singular value) of the Jacobian with
#: unit-norm columns; below it the parameters are not separately determined by the data
RCOND_MIN = 1e-6
#: the resolution of modelled squared errors, as a fraction of their scale (the mean of both
#: variants' values): they come from integrations at rtol ≈ 1e-8 and fitted parameters, so
#: differences below this are numerical, not a difference between the variants (the noise floor
#: of :mod:`pipeline.inference` with this resolution)
SPREAD_RTOL = MODEL_RTOL
#: integration tolerances of the torque–velocity objective: LSODA's default (rtol 1e-6) makes the
#: objective jump by ~5e-6 as its step sequence changes, which swamps the finite-difference
#: gradient (measured: the example's S01 fit then stopped at the evaluation limit)
HILL_RTOL, HILL_ATOL = 1e-8, 1e-11
#: differential-evolution fallback: population per parameter, most generations and relative
#: spread of the population's costs at which it stops (seeded; its best member is then polished
#: by least_squares, so it only has to find the basin)
DE_POPSIZE, DE_MAXITER, DE_TOL = 10, 40, 0.01


class FitCheck(NamedTuple):
    """What :func:`assess_fit` found: ``status`` ("ok"/"failed"), ``reason`` ("" when ok),
    ``stderr`` (name → standard error), ``correlation`` (DataFrame), ``rcond``."""

    status: str
    reason: str
    stderr: dict
    correlation: pd.DataFrame
    rcond: float


@dataclass(frozen=True)
class FitResult:
    """Outcome of one fit.

    ``values``/``stderr``: fitted parameters and standard errors by name; ``correlation``:
    their correlation matrix (DataFrame); ``rms_percent``: RMS error as % of max;
    ``table``: the data with ``predicted`` and ``squared_error`` columns; ``params``: the model
    with the fitted values in place; ``success``/``message``: the optimiser's; ``status``
    (``"ok"``/``"failed"``) and ``reason``: :func:`assess_fit`'s verdict; ``method``: the attempt
    that gave the result (``local``, ``data_start``, ``differential_evolution``); ``attempts``:
    one ``"method: ok"`` or ``"method: reason"`` per attempt; ``first_rms_percent``: the first
    attempt's RMS; ``rcond``: reciprocal condition number of the column-scaled Jacobian.
    """

    values: dict
    stderr: dict
    correlation: pd.DataFrame
    rms_percent: float
    table: pd.DataFrame
    params: QuadricepsParams
    success: bool = True
    message: str = ""
    n_starts: int = 1
    cost: float = float("nan")
    status: str = "ok"
    reason: str = ""
    method: str = "local"
    attempts: tuple = ()
    first_rms_percent: float = float("nan")
    rcond: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def summary(self) -> pd.DataFrame:
        """``parameter, value, stderr`` rows plus ``rms_percent``; ``fit_status``/``fit_reason``."""
        rows = [{"parameter": k, "value": v, "stderr": self.stderr.get(k, np.nan)} for k, v in self.values.items()]
        rows.append({"parameter": "rms_percent", "value": self.rms_percent, "stderr": np.nan})
        return pd.DataFrame(rows).assign(fit_status=self.status, fit_reason=self.reason)


def assess_fit(names, x, lower, upper, jac, residuals, rms: float, rms_limit: float,
               optimiser_ok: bool = True, optimiser_message: str = "") -> FitCheck:
    """The verdict on one fit, and its uncertainty (the single definition of failure).

    ``x``: fitted values; ``lower``/``upper``: their bounds (±inf allowed); ``jac``: Jacobian
    of the residuals at ``x`` (n × k); ``residuals``: model − measured at ``x``; ``rms``: RMS
    error, % of max. Failed when any of: the optimiser reported no convergence; a parameter
    within :data:`BOUND_RTOL` × (upper − lower) of a finite bound (or not above an infinite
    one's finite side); a Jacobian column of zeros or a reciprocal condition number of the
    column-scaled Jacobian below :data:`RCOND_MIN`; no residual degrees of freedom or a standard
    error not finite; ``rms`` above ``rms_limit`` or not finite. All reasons found are joined
    with "; ".

    Standard errors: ``cov = s²(JᵀJ)⁻¹``, s² = Σresidual² ÷ (n − k), computed on the column-scaled
    Jacobian (the parameters' units differ by orders of magnitude) and scaled back.
    """
    names = list(names)
    x = np.asarray(x, float)
    lower = np.broadcast_to(np.asarray(lower, float), x.shape)
    upper = np.broadcast_to(np.asarray(upper, float), x.shape)
    jac = np.atleast_2d(np.asarray(jac, float))
    residuals = np.asarray(residuals, float)
    reasons = []
    if not optimiser_ok:
        reasons.append(f"optimiser did not converge ({optimiser_message.strip().rstrip('.')})")
    for name, v, lo, hi in zip(names, x, lower, upper):
        width = hi - lo
        tol = BOUND_RTOL * width if np.isfinite(width) else 0.0
        if np.isfinite(lo) and v - lo <= tol:
            reasons.append(f"{name} at its lower bound {lo:g} ({v:.4g})")
        elif np.isfinite(hi) and hi - v <= tol:
            reasons.append(f"{name} at its upper bound {hi:g} ({v:.4g})")
    n, k = jac.shape
    dof = n - k
    nan = np.full(k, np.nan)
    se, corr, rcond = nan, np.full((k, k), np.nan), np.nan
    norms = np.linalg.norm(jac, axis=0) if jac.size else nan
    if not np.all(np.isfinite(jac)):
        reasons.append("Jacobian not finite")
    elif np.any(norms == 0):
        flat = [nm for nm, c in zip(names, norms) if c == 0]
        reasons.append(f"singular Jacobian ({', '.join(flat)} do{'es' if len(flat) == 1 else ''} "
                       "not change the fit)")
    else:
        scaled = jac / norms
        sv = np.linalg.svd(scaled, compute_uv=False)
        rcond = float(sv[-1] / sv[0]) if sv.size == k and sv[0] > 0 else 0.0
        if rcond < RCOND_MIN:
            reasons.append(f"singular Jacobian (reciprocal condition {rcond:.1e} < {RCOND_MIN:g})")
        elif dof < 1:
            reasons.append(f"{n} points for {k} parameters: no residual degrees of freedom, "
                           "standard errors undefined")
        else:
            s2 = float(residuals @ residuals) / dof
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                inv = np.linalg.inv(scaled.T @ scaled)
                cov = inv / np.outer(norms, norms) * s2
                se = np.sqrt(np.diag(cov))
                corr = cov / np.outer(se, se)
            bad = [nm for nm, s in zip(names, se) if not np.isfinite(s)]
            if bad:
                reasons.append(f"standard error of {', '.join(bad)} not finite")
    if not np.isfinite(rms):
        reasons.append("RMS error not finite")
    elif rms > rms_limit:
        reasons.append(f"RMS error {rms:.1f} % of max above the limit {rms_limit:g} %")
    status = "failed" if reasons else "ok"
    return FitCheck(status, "; ".join(reasons), dict(zip(names, se)),
                    pd.DataFrame(corr, index=names, columns=names), rcond)


def rms_percent(predicted, measured) -> float:
    """RMS of (predicted − measured) as % of max(measured) (000 Fig. 3 / Fig. 8 RMS errors)."""
    predicted, measured = np.asarray(predicted, float), np.asarray(measured, float)
    return float(np.sqrt(np.mean((predicted - measured) ** 2)) / np.max(np.abs(measured)) * 100.0)


def normalise_isometric(data: pd.DataFrame) -> pd.DataFrame:
    """``torque_norm`` = torque ÷ the subject's maximum (a ``subject`` column is optional)."""
    data = data.copy()
    key = data["subject"] if "subject" in data else pd.Series(0, index=data.index)
    data["torque_norm"] = data["torque_nm"] / data.groupby(key)["torque_nm"].transform("max")
    return data


def normalise_isokinetic(data: pd.DataFrame, iso_at_60: dict | float | None = None) -> pd.DataFrame:
    """``torque_norm`` = torque at 60° ÷ the subject's isometric torque at 60°.

    The isometric reference is the mean of the subject's ``velocity_dps == 0`` rows, or
    ``iso_at_60`` (a number, or subject → number) when the table has none.
    """
    data = data.copy()
    key = data["subject"] if "subject" in data else pd.Series(0, index=data.index)
    if (data["velocity_dps"] == 0).any():
        ref = data[data["velocity_dps"] == 0].groupby(key)["torque_nm"].mean()
        data["torque_norm"] = data["torque_nm"] / key.map(ref).to_numpy()
    elif isinstance(iso_at_60, dict):
        data["torque_norm"] = data["torque_nm"] / key.map(iso_at_60).to_numpy()
    elif iso_at_60 is not None:
        data["torque_norm"] = data["torque_nm"] / float(iso_at_60)
    else:
        raise ValueError("no isometric reference: add velocity 0 rows or give iso_at_60")
    return data


# ---------------------------------------------------------------------------------------------
# The optimiser with its retry
# ---------------------------------------------------------------------------------------------

def _multistart(fun, x0, lower, upper, n_starts, seed, grid: int = 0, grid_costs=None, **kw):
    """Bounded least squares from several starts; the best (lowest cost) wins.

    Starts: ``x0``; with ``grid`` > 0 the best points of a ``grid``-per-axis lattice over the
    bounds (the slack-length surface has a curved valley with a second, shallower minimum where
    the two units peak at different angles, so a local start can stall); then uniform draws
    from ``default_rng(seed)`` up to ``n_starts``. Returns the best result, the number of starts
    and the starts themselves.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    rng = np.random.default_rng(seed)
    starts = [np.asarray(x0, float)]
    if grid:
        starts += _lattice_starts(fun, lower, upper, grid, max(n_starts - 1, 1), grid_costs)
    while len(starts) < n_starts:
        starts.append(rng.uniform(lower, upper))
    return _best_of(fun, starts, lower, upper, **kw), len(starts), starts


def _best_of(fun, starts, lower, upper, **kw):
    from scipy import optimize
    best = None
    for s in starts:
        r = optimize.least_squares(fun, np.clip(s, lower, upper), bounds=(lower, upper), **kw)
        if best is None or r.cost < best.cost:
            best = r
    return best


def _lattice_starts(fun, lower, upper, grid, keep, grid_costs=None):
    """The ``keep`` best points of a ``grid``-per-axis lattice inside the bounds, on the data."""
    axes = [np.linspace(lo, hi, grid + 2)[1:-1] for lo, hi in zip(lower, upper)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lower))
    # grid_costs: the same sums of squares for all lattice points in one vectorised call
    costs = grid_costs(pts) if grid_costs is not None else np.array([np.sum(fun(x) ** 2) for x in pts])
    return [pts[i] for i in np.argsort(costs, kind="stable")[:keep]]


def _sample_starts(fun, lower, upper, n, keep, seed):
    """The ``keep`` best of ``n`` scrambled-Sobol points inside the bounds (seeded), on the data."""
    from scipy.stats import qmc
    pts = qmc.scale(qmc.Sobol(len(lower), seed=seed).random(n), lower, upper)
    costs = np.array([np.sum(fun(x) ** 2) for x in pts])
    return [pts[i] for i in np.argsort(costs, kind="stable")[:keep]]


def _fit_with_retry(fun, names, lower, upper, scale, rms_limit, first, data_starts, de_cost,
                    seed, ls_kw):
    """Run ``first()`` (the fit as designed); if :func:`assess_fit` fails it, retry from
    ``data_starts()`` (start values computed from the data), then from the best member of
    ``scipy.optimize.differential_evolution`` over the bounds (``seed``, :data:`DE_POPSIZE`,
    :data:`DE_MAXITER`), each polished by ``least_squares``. Returns ``(res, check, method,
    attempts, n_starts, first_rms)``: the first attempt that passes, or else the one with the
    lowest cost (``check.status == "failed"``). ``scale``: max |measured| (RMS % of it)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)

    def judge(res):
        rms = float(np.sqrt(np.mean(res.fun ** 2)) / scale * 100.0) if scale > 0 else np.nan
        return assess_fit(names, res.x, lower, upper, res.jac, res.fun, rms, rms_limit,
                          bool(res.success), str(res.message)), rms

    tried, log = [], []
    res, n, used = first()
    check, rms = judge(res)
    first_rms = rms
    tried.append((res, check, "local"))
    log.append("local: " + (check.reason or "ok"))
    total = n
    if check.status != "ok":
        starts = [s for s in data_starts() if not any(np.allclose(s, u, rtol=1e-9, atol=0) for u in used)]
        if starts:
            r = _best_of(fun, starts, lower, upper, **ls_kw)
            total += len(starts)
            c, _ = judge(r)
            tried.append((r, c, "data_start"))
            log.append("data_start: " + (c.reason or "ok"))
    if tried[-1][1].status != "ok":
        from scipy import optimize
        de = optimize.differential_evolution(
            de_cost, list(zip(lower, upper)), seed=seed, popsize=DE_POPSIZE, maxiter=DE_MAXITER,
            tol=DE_TOL, polish=False, init="latinhypercube", updating="deferred", vectorized=True)
        r = _best_of(fun, [de.x], lower, upper, **ls_kw)
        total += 1
        c, _ = judge(r)
        tried.append((r, c, "differential_evolution"))
        log.append("differential_evolution: " + (c.reason or "ok"))
    passed = [t for t in tried if t[1].status == "ok"]
    res, check, method = passed[0] if passed else min(tried, key=lambda t: t[0].cost)
    return res, check, method, tuple(log), total, first_rms


def _looped(fun):
    """A vectorised cost (``x`` of shape (k, S) → (S,)) from a residual function, by a loop."""
    return lambda xs: np.array([np.sum(fun(x) ** 2) for x in np.asarray(xs).T])


# ---------------------------------------------------------------------------------------------
# Isometric fits
# ---------------------------------------------------------------------------------------------

def _iso_model_norm(params: QuadricepsParams, angles: np.ndarray, unique: np.ndarray, inv: np.ndarray,
                    measured: np.ndarray | None = None):
    """Model torque at the data angles on the normalised scale.

    With ``measured`` the scale is the least-squares factor ``(m·y)/(m·m)`` (variable
    projection): smooth in the parameters, unlike dividing by the model's maximum over the
    sampled angles, whose arg-max switches between 45° and 60° and puts a ridge across the
    slack-length valley that stops a local optimiser. Without ``measured``: ÷ the model's max.
    """
    torque = isometric_torque_nm(params, unique)[inv]
    if measured is not None:
        mm = torque @ torque
        return torque * (torque @ measured / mm) if mm > 0 else torque
    peak = torque.max()
    return torque / peak if peak > 0 else np.zeros(inv.size)


def isometric_residuals(params: QuadricepsParams, data: pd.DataFrame) -> np.ndarray:
    """Normalised model minus normalised measured torque at each data row (isometric)."""
    d = normalise_isometric(data)
    unique, inv = np.unique(d["knee_angle_deg"].to_numpy(float), return_inverse=True)
    meas = d["torque_norm"].to_numpy()
    return _iso_model_norm(params, d["knee_angle_deg"].to_numpy(float), unique, inv, meas) - meas


def _slack_grid_costs(params: QuadricepsParams, unique: np.ndarray, inv: np.ndarray, meas: np.ndarray):
    """Sum of squared normalised residuals for many (vastus, rectus) slack-length pairs at once:
    one isometric equilibrium over pairs × angles × 2 units instead of a loop over pairs."""
    l_mt = mtu_lengths_m(params, unique)                       # (2, n_a)
    arm = knee_moment_arm_m(unique, params.moment_arm)
    base = MTUBatch.from_params(params.mtus, params.hill, params.force_length, params.sarcomere)
    strain = np.array([m.tendon_strain_at_f0 for m in params.mtus])

    def costs(pts):
        n_p, n_a = len(pts), unique.size
        unit = np.tile(np.repeat([0, 1], n_a), n_p)               # order: pt, unit, angle
        l_ts = np.repeat(np.asarray(pts, float), n_a, axis=1).ravel()
        b = base.take(unit)
        b = replace(b, l_ts=l_ts, k_t=b.f0 / (strain[unit] * l_ts))
        _, f_t = _equilibrium_force(b, np.tile(l_mt.ravel(), n_p), params.activation)
        torque = (f_t.reshape(n_p, 2, n_a) * arm).sum(axis=1)[:, inv]   # (n_p, n)
        mm = np.einsum("ij,ij->i", torque, torque)
        scale = np.where(mm > 0, torque @ meas / np.where(mm > 0, mm, 1.0), 1.0)
        return np.sum((torque * scale[:, None] - meas) ** 2, axis=1)

    return costs


#: lattice per axis of the data starts of a slack-length retry (as compare.SLACK_GRID)
RETRY_GRID = 15
ISO_LS = dict(x_scale="jac", diff_step=1e-7, ftol=1e-12, xtol=1e-12, gtol=1e-12)


def _iso_fit(data, params, names, pack, x0, lower, upper, n_starts, seed, grid=0, grid_costs=None,
             rms_limit=None):
    d = normalise_isometric(data)
    angles = d["knee_angle_deg"].to_numpy(float)
    unique, inv = np.unique(angles, return_inverse=True)
    meas = d["torque_norm"].to_numpy()
    limit = RMS_LIMIT_PERCENT["isometric"] if rms_limit is None else rms_limit

    def fun(x):
        return _iso_model_norm(pack(x), angles, unique, inv, meas) - meas

    gc = grid_costs(params, unique, inv, meas) if grid_costs else None

    def data_starts():
        # the best points of a lattice (slack lengths, vectorised) or of a Sobol sample of the
        # bounds, evaluated on this subject's curve
        if gc is not None:
            return _lattice_starts(fun, lower, upper, RETRY_GRID, 3, gc)
        return _sample_starts(fun, np.asarray(lower, float), np.asarray(upper, float), 64, 3, seed)

    de_cost = (lambda xs: gc(np.asarray(xs, float).T)) if gc is not None else _looped(fun)
    res, check, method, log, n, first_rms = _fit_with_retry(
        fun, names, lower, upper, float(np.max(np.abs(meas))), limit,
        lambda: _multistart(fun, x0, lower, upper, n_starts, seed, grid, gc, **ISO_LS),
        data_starts, de_cost, seed, ISO_LS)
    fitted = pack(res.x)
    pred = _iso_model_norm(fitted, angles, unique, inv, meas)
    table = d.assign(predicted=pred, squared_error=(pred - meas) ** 2)
    return FitResult(dict(zip(names, res.x)), check.stderr, check.correlation, rms_percent(pred, meas),
                     table, fitted, bool(res.success), str(res.message), n, float(res.cost),
                     check.status, check.reason, method, log, first_rms, check.rcond)


def fit_slack_lengths(data: pd.DataFrame, params: QuadricepsParams | None = None,
                      bounds=((0.133, 0.179), (0.298, 0.404)), n_starts: int = 3, seed: int = 0,
                      grid: int = 15, rms_limit: float | None = None) -> FitResult:
    """Vastus and rectus femoris tendon slack lengths (m) minimising the RMS error between the
    normalised modelled and measured isometric torque–angle curves (000 §5.1).

    ``data``: ``knee_angle_deg, torque_nm`` (and ``subject``: each normalised by its maximum,
    all subjects' points fitted together). Parameters: ``vastus_slack_m``, ``rectus_slack_m``.
    Default bounds ±15 % around 000 Table 1: wider ones admit degenerate optima where one unit's
    tendon is slack over the whole range and the other carries the curve alone.
    The surface has a curved valley with a shallower second minimum (the units peaking at
    different angles), so starts are taken from the best points of a ``grid``×``grid`` lattice
    over the bounds as well as from the current values (see ``_multistart``). Failure and retry:
    module docstring (``rms_limit`` defaults to ``RMS_LIMIT_PERCENT["isometric"]``).
    """
    params = params or QuadricepsParams()
    names = ["vastus_slack_m", "rectus_slack_m"]
    (lv, uv), (lr, ur) = bounds
    return _iso_fit(data, params, names, lambda x: params.with_slack_lengths(x[0], x[1]),
                    [params.vastus.tendon_slack_length_m, params.rectus.tendon_slack_length_m],
                    [lv, lr], [uv, ur], n_starts, seed, grid, _slack_grid_costs, rms_limit)


def fit_moment_arm_and_slack(data: pd.DataFrame, params: QuadricepsParams | None = None,
                             n_starts: int = 8, seed: int = 0,
                             arm_bounds=((0.015, 0.06), (-0.06, 0.03), (-0.03, 0.01)),
                             slack_bounds=((0.133, 0.179), (0.298, 0.404)),
                             rms_limit: float | None = None) -> FitResult:
    """Moment-arm quadratic ``d = c0 + c1θ + c2θ²`` (000 Eq. 1, θ rad, flexion negative) and both
    slack lengths: five parameters fitted together (000 §5.2), multi-start (the surface has
    valleys: a shorter arm trades against a shorter slack length).

    Parameters: ``c0_m, c1_m_per_rad, c2_m_per_rad2, vastus_slack_m, rectus_slack_m``. Only the
    *shape* of the torque–angle curve is fitted (normalised data), so an overall scale of the arm
    is balanced by strength; the bounds keep the arm positive over 0–90° for typical values.
    """
    params = params or QuadricepsParams()
    names = ["c0_m", "c1_m_per_rad", "c2_m_per_rad2", "vastus_slack_m", "rectus_slack_m"]

    def pack(x):
        return replace(params.with_slack_lengths(x[3], x[4]), moment_arm=MomentArmQuadratic(x[0], x[1], x[2]))

    a = params.moment_arm
    x0 = [a.c0_m, a.c1_m_per_rad, a.c2_m_per_rad2, params.vastus.tendon_slack_length_m,
          params.rectus.tendon_slack_length_m]
    bounds = list(arm_bounds) + list(slack_bounds)
    return _iso_fit(data, params, names, pack, x0, [b[0] for b in bounds], [b[1] for b in bounds],
                    n_starts, seed, rms_limit=rms_limit)


# ---------------------------------------------------------------------------------------------
# Torque–velocity
# ---------------------------------------------------------------------------------------------

def _hill_data_starts(params: QuadricepsParams, vel_dps, f, lower, upper, read_deg):
    """Hill (a, b) start values from the measured curve: with a rigid tendon the fibre shortens
    at ω·d(60°)/l_fo optimal lengths per second and Hill's equation (f + a)(v + b) = (1 + a)b
    (f = torque ÷ isometric, 000 Eq. 6 normalised) is linear in a and b: f·v = b(1 − f) − a·v.
    Starts: the least-squares (a, b), and b from the data for a = the literature a and 2× it
    (a and b trade along one valley, 000 §5.3). Pulled 2 % of the bound width inside the bounds."""
    v = np.deg2rad(np.asarray(vel_dps, float)) * float(knee_moment_arm_m(read_deg, params.moment_arm)) \
        / params.vastus.optimal_fibre_length_m
    f = np.asarray(f, float)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    margin = 0.02 * (hi - lo)
    starts = []
    with np.errstate(invalid="ignore", divide="ignore"):
        ab, *_ = np.linalg.lstsq(np.column_stack([-v, 1.0 - f]), f * v, rcond=None)
        cands = [ab] + [np.array([a, np.sum((f + a) * v * (1.0 - f)) / np.sum((1.0 - f) ** 2)])
                        for a in (params.hill.a_rel, 2.0 * params.hill.a_rel)]
    for c in cands:
        if np.all(np.isfinite(c)):
            starts.append(np.clip(c, lo + margin, hi - margin))
    return starts


def fit_hill_constants(data: pd.DataFrame, params: QuadricepsParams | None = None,
                       bounds=((0.05, 1.5), (0.5, 8.0)), n_starts: int = 1, seed: int = 0,
                       start_deg: float = 90.0, read_deg: float = 60.0,
                       iso_at_60: dict | float | None = None, rms_limit: float | None = None) -> FitResult:
    """Hill a (× F0) and b (× l_fo per s) minimising the RMS error of the normalised
    torque–velocity curve at ``read_deg`` (000 §5.3, Table 2).

    ``data``: ``velocity_dps, torque_nm`` (+ ``subject``) with velocity-0 rows as each subject's
    isometric reference (or ``iso_at_60``). Every objective evaluation integrates all velocities
    as one batch (:func:`~pipeline.muscle.quadriceps.isokinetic_torque`) at rtol
    :data:`HILL_RTOL`. Parameters: ``a_rel``, ``b_rel_per_s``. Failure and retry: module
    docstring (retry starts: :func:`_hill_data_starts`; ``rms_limit`` defaults to
    ``RMS_LIMIT_PERCENT["isokinetic"]``).
    """
    params = params or QuadricepsParams()
    d = normalise_isokinetic(data, iso_at_60)
    d = d[d["velocity_dps"] != 0].reset_index(drop=True)
    vel = d["velocity_dps"].to_numpy(float)
    uv, inv = np.unique(vel, return_inverse=True)
    meas = d["torque_norm"].to_numpy()
    names = ["a_rel", "b_rel_per_s"]
    lower, upper = [b[0] for b in bounds], [b[1] for b in bounds]
    limit = RMS_LIMIT_PERCENT["isokinetic"] if rms_limit is None else rms_limit

    def pack(x):
        return replace(params, hill=replace(params.hill, a_rel=float(x[0]), b_rel_per_s=float(x[1])))

    iso = isometric_torque_nm(params, read_deg)   # Hill constants do not change isometric torque

    def model(x):
        return isokinetic_torque(pack(x), uv, start_deg, read_deg, rtol=HILL_RTOL, atol=HILL_ATOL)[inv] / iso

    def de_cost(xs):
        # the whole population in one batch (one contraction per member × velocity)
        xs = np.asarray(xs, float)
        plist = [pack(x) for x in xs.T for _ in uv]
        torque = isokinetic_torque(plist, np.tile(uv, xs.shape[1]), start_deg, read_deg)
        pred = torque.reshape(xs.shape[1], uv.size)[:, inv] / iso
        return np.sum((pred - meas) ** 2, axis=1)

    fun = lambda x: model(x) - meas
    ls_kw = dict(x_scale="jac", diff_step=1e-5)
    res, check, method, log, n, first_rms = _fit_with_retry(
        fun, names, lower, upper, float(np.max(np.abs(meas))), limit,
        lambda: _multistart(fun, [params.hill.a_rel, params.hill.b_rel_per_s], lower, upper,
                            n_starts, seed, **ls_kw),
        lambda: _hill_data_starts(params, vel, meas, lower, upper, read_deg), de_cost, seed, ls_kw)
    pred = model(res.x)
    table = d.assign(predicted=pred, squared_error=(pred - meas) ** 2)
    return FitResult(dict(zip(names, res.x)), check.stderr, check.correlation, rms_percent(pred, meas),
                     table, pack(res.x), bool(res.success), str(res.message), n, float(res.cost),
                     check.status, check.reason, method, log, first_rms, check.rcond)


# ---------------------------------------------------------------------------------------------
# Strength
# ---------------------------------------------------------------------------------------------

def fit_strength(data: pd.DataFrame, params: QuadricepsParams | None = None,
                 rms_limit: float | None = None) -> pd.DataFrame:
    """Per-subject total quadriceps strength (N, split 5.04:1) from absolute isometric torques.

    Torque is proportional to strength at fixed shape only approximately (tendon stretch moves
    with force); one fixed-point refinement of the linear least-squares scale makes it exact
    to < 0.1 %. Returns ``subject, max_isometric_force_n, stderr_n, torque_scale, rms_percent,
    fit_status, fit_reason`` (:func:`assess_fit` with bounds (0, ∞) and the Jacobian
    ∂torque/∂F0 = torque/F0; RMS limit ``RMS_LIMIT_PERCENT["strength"]``). Linear least squares
    has one optimum: a failed strength fit is not retried.
    """
    params = params or QuadricepsParams()
    limit = RMS_LIMIT_PERCENT["strength"] if rms_limit is None else rms_limit
    key = data["subject"] if "subject" in data else pd.Series("all", index=data.index)
    rows = []
    for subj, g in data.groupby(key):
        ang = g["knee_angle_deg"].to_numpy(float)
        meas = g["torque_nm"].to_numpy(float)
        p = params
        scale = 1.0
        for _ in range(3):
            model = isometric_torque_nm(p, ang)
            mm = float(model @ model)
            s = float(model @ meas / mm) if mm > 0 else np.nan
            scale *= s
            if not np.isfinite(scale) or scale <= 0:
                break
            p = params.with_strength(params.strength_n * scale)
        if np.isfinite(scale) and scale > 0:
            pred = isometric_torque_nm(p, ang)
            strength = p.strength_n
            rms = rms_percent(pred, meas)
            check = assess_fit(["max_isometric_force_n"], [strength], [0.0], [np.inf],
                               (pred / strength)[:, None], pred - meas, rms, limit)
            status, reason, se = check.status, check.reason, check.stderr["max_isometric_force_n"]
        else:
            strength, rms, se, status = np.nan, np.nan, np.nan, "failed"
            reason = ("the model's torque is zero at every measured angle" if not np.isfinite(scale)
                      else "the least-squares strength is not positive")
        rows.append({"subject": subj, "max_isometric_force_n": strength, "stderr_n": se,
                     "torque_scale": scale, "rms_percent": rms, "fit_status": status,
                     "fit_reason": reason})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------
# Tests over independent units
# ---------------------------------------------------------------------------------------------

def paired_test(a, b, unit: str = "subject") -> dict:
    """Paired t-test (``scipy.stats.ttest_rel``) of ``a`` against ``b``, one value per
    independent ``unit`` (pairs with a non-finite value dropped).

    Not estimable — ``test_status = "not estimable"``, the reason in ``test_reason``, no t or p —
    with fewer than :data:`MIN_RESIDUAL_DF` residual degrees of freedom (n_units − 1), or when
    the SD of the differences is at most :data:`SPREAD_RTOL` × the values' own scale (the mean of
    |a| and |b|): the t statistic is then a ratio of rounding errors. Returns ``unit, n_units,
    mean_a, mean_b, mean_difference`` (a − b), ``t, df, p, test_status, test_reason``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(a.size)
    out = {"unit": unit, "n_units": n, "mean_a": float(a.mean()) if n else np.nan,
           "mean_b": float(b.mean()) if n else np.nan,
           "mean_difference": float((a - b).mean()) if n else np.nan,
           "t": np.nan, "df": np.nan, "p": np.nan, "test_status": "not estimable", "test_reason": "",
           "report": ""}
    if n - 1 < MIN_RESIDUAL_DF:
        out["test_reason"] = (f"{n} {unit}{'' if n == 1 else 's'}: {max(n - 1, 0)} residual degrees "
                              f"of freedom, fewer than {MIN_RESIDUAL_DF}")
        return out
    d = a - b
    scale = float(np.mean(np.abs(a) + np.abs(b)) / 2.0)
    if spread_is_noise(d, a, b, resolution=SPREAD_RTOL * scale):
        out["test_reason"] = (f"the differences between the variants have no spread (SD "
                              f"{float(d.std(ddof=1)):.2g} ≤ {SPREAD_RTOL:g} × the values' scale "
                              f"{scale:.2g})")
        return out
    from scipy import stats
    t, p = stats.ttest_rel(a, b)
    out.update(t=float(t), df=float(n - 1), p=float(p), test_status="ok",
               report=t_report(float(t), float(n - 1), float(p), n=n, unit=unit))
    return out


def compare_variants(a: FitResult | np.ndarray, b: FitResult | np.ndarray, units=None,
                     unit: str = "subject") -> dict:
    """Paired t-test of two model variants over independent units (:func:`paired_test`).

    ``a``, ``b``: squared errors at the same data points (arrays), or fits whose ``table`` has
    them. ``units``: the unit (subject) of each point; the squared errors are averaged per unit
    and the per-unit means paired. Without ``units`` the points' ``subject`` column is used for
    fits; arrays need ``units`` (one label per point: pass the subjects, or ``np.arange(n)``
    only when each value already is one subject's).

    Seed 000 §3 paired "the squared differences between all measured and modelled isometric
    torque values", i.e. over the points of the curves; that test is not reported here because
    the points of one subject's curve are not independent units (they share the subject's
    muscle and the same fitted constants), so its p would be too small.

    Returns ``n`` (points), ``mean_sq_a``, ``mean_sq_b`` (means over units), and ``unit,
    n_units, mean_difference, t, df, p, test_status, test_reason``.
    """
    sa = a.table["squared_error"].to_numpy(float) if isinstance(a, FitResult) else np.asarray(a, float)
    sb = b.table["squared_error"].to_numpy(float) if isinstance(b, FitResult) else np.asarray(b, float)
    if sa.shape != sb.shape:
        raise ValueError("the two variants must be evaluated at the same data points")
    if units is None:
        fit = a if isinstance(a, FitResult) else b if isinstance(b, FitResult) else None
        if fit is None:
            raise ValueError("compare_variants needs the unit (subject) of each point for arrays: "
                             "points of one curve are not independent units")
        units = fit.table["subject"].to_numpy() if "subject" in fit.table else np.zeros(sa.size)
    units = np.asarray(units)
    if units.shape != sa.shape:
        raise ValueError("units must give one unit per data point")
    per = pd.DataFrame({"u": units, "a": sa, "b": sb}).groupby("u", sort=True)[["a", "b"]].mean()
    res = paired_test(per["a"].to_numpy(), per["b"].to_numpy(), unit)
    return {"n": int(sa.size), "mean_sq_a": res.pop("mean_a"), "mean_sq_b": res.pop("mean_b"), **res}
