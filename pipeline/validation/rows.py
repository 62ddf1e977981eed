"""The rows of ``nmes validate``'s table: an error summary, a set agreement, a missing stage.

For each recovered quantity a row reports the error (processed − truth) as median and 95th
percentile of the absolute error, the maximum, the signed median (bias) and the number of pairs,
plus exact-set agreement for exclusion decisions. Where an issue states an acceptance limit for a
quantity, the row carries it (``criterion``), whether it is met (``pass``) and the share of pairs
within it (``within_pct``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
__all__ = ["KEYS", "error_row", "missing_stage_row", "set_row"]

KEYS = ["subject", "session", "trial"]


_STATISTIC = {"median_abs": "median", "p90_abs": "p90", "p95_abs": "p95", "max_abs": "max"}


def error_row(quantity: str, unit: str, estimate, truth, limits: dict | None = None,
              gating: bool = True) -> dict:
    """Error statistics of ``estimate − truth``; ``limits`` maps a statistic (``median_abs``,
    ``p90_abs``, ``p95_abs``, ``max_abs``) to the largest value the acceptance criterion allows.
    ``gating=False``: the criterion is reported but does not set ``nmes validate``'s exit status
    (one known not to be reachable at the simulator's noise, see the README)."""
    est = np.broadcast_to(np.asarray(estimate, dtype=float), np.shape(truth) or np.shape(estimate))
    err = est - np.asarray(truth, dtype=float)
    missing = int((np.isfinite(np.asarray(truth, dtype=float)) & ~np.isfinite(est)).sum())
    err = err[np.isfinite(err)]
    row = {"quantity": quantity, "unit": unit, "n": int(err.size)}
    if missing:
        row["n_missing"] = missing          # a truth without an estimate
    if err.size:
        a = np.abs(err)
        row.update(median_abs=float(np.median(a)), p95_abs=float(np.percentile(a, 95)),
                   max_abs=float(a.max()), median_signed=float(np.median(err)))
    if limits:
        if err.size and "p90_abs" in limits:
            row["p90_abs"] = float(np.percentile(np.abs(err), 90))
        row["criterion"] = " and ".join(f"{_STATISTIC[k]} ≤ {v:g}" for k, v in limits.items())
        row["gating"] = gating
        row["pass"] = (bool(err.size) and not missing
                       and all(row[k] <= v for k, v in limits.items()))
        if err.size:
            row["within_pct"] = float(100 * np.mean(np.abs(err) <= min(limits.values())))
    return row


def set_row(quantity: str, found: set, expected: set, criterion: bool = False) -> dict:
    """Agreement of two sets of trials; ``criterion``: an issue requires them to be equal."""
    row = {"quantity": quantity, "unit": "set", "n": len(expected),
           "missed": len(expected - found), "extra": len(found - expected),
           "exact": found == expected}
    if found != expected:
        def names(items):
            shown = sorted("/".join(map(str, i)) if isinstance(i, tuple) else str(i) for i in items)
            return ", ".join(shown[:10]) + (f" (+{len(shown) - 10} more)" if len(shown) > 10 else "")
        row["detail"] = "; ".join(part for part in (
            f"missed {names(expected - found)}" if expected - found else "",
            f"extra {names(found - expected)}" if found - expected else "") if part)
    if criterion:
        row.update(criterion="exact", gating=True, **{"pass": found == expected})
    return row


def missing_stage_row(stage_tables: str) -> dict:
    """A failing row for a stage whose truth exists but whose processed tables do not (the
    stage failed, or the study was processed without it): nothing of it can pass."""
    return {"quantity": f"{stage_tables} tables processed", "unit": "set", "n": 0,
            "criterion": "present", "gating": True, "pass": False}
