"""The paired t-test of :func:`pingouin.ttest` without its power and Bayes-factor extras.

``pingouin.ttest(x, y, paired=True)`` also computes the achieved power and a Bayes factor (a
numerical integral) on every call, which the statistics stage never reads. :func:`paired_ttest`
does what it does for the columns the stage reads — T and p from :func:`scipy.stats.ttest_rel`,
df, the interval of the mean difference and Cohen's d_av — with the same operations, so the
same numbers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CI_DECIMALS", "paired_ttest"]

#: pingouin rounds the interval column of ``ttest`` to 2 decimals (its default option
#: ``round.column.CI95``); kept so the contrasts' ``ci_low`` / ``ci_high`` are unchanged
CI_DECIMALS = 2


def paired_ttest(x, y, confidence: float = 0.95) -> dict:
    """Paired two-sided t-test of ``x`` against ``y``.

    As ``pingouin.ttest(x, y, paired=True, confidence=confidence)``, for n ≥ 2 pairs.

    Returns
    -------
    dict
        ``T``, ``dof``, ``p_val``, ``ci`` (the interval of the mean difference, rounded to
        :data:`CI_DECIMALS` decimals as pingouin does) and ``cohen_d`` (d_av, unsigned).
    """
    from scipy.stats import t as t_dist
    from scipy.stats import ttest_rel

    x, y = np.asarray(x), np.asarray(y)
    keep = ~(np.isnan(x) | np.isnan(y))          # pingouin's remove_na(paired=True)
    if not keep.all():
        x, y = x[keep], y[keep]
    n = x.size
    if np.array_equal(x, y):
        tval, pval = np.nan, np.nan
    else:
        tval, pval = ttest_rel(x, y, alternative="two-sided")
    dof = n - 1
    se = np.sqrt(np.var(x - y, ddof=1) / n)
    d = (x.mean() - y.mean()) / np.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    alpha = 1 - confidence
    tcrit = t_dist.ppf(1 - alpha / 2, dof)
    ci = np.round(np.array([tval - tcrit, tval + tcrit]) * se, decimals=CI_DECIMALS)
    return {"T": tval, "dof": dof, "p_val": pval, "ci": ci, "cohen_d": abs(d)}
