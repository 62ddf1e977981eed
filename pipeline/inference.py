"""What makes a test estimable, and how a test is written (APA style).

Every test of the statistics stage is computed on independent units — the subject — and says so
in ``unit`` and ``n_units``. A test is *not estimable* (``status = "not estimable"``, the reason
in ``reason``, no statistic and no p) when

* it has fewer than :data:`MIN_RESIDUAL_DF` residual degrees of freedom before any correction
  (a paired t-test on 2 subjects has 1: its p rests on one number's spread);
* the variance it divides by is zero or indistinguishable from floating-point noise: the
  standard deviation of the values the test compares (differences, residuals) is at most
  :func:`noise_floor` of the data — √ε_machine × the largest magnitude in the data, i.e. the
  spread a sum of values of that size acquires from rounding alone — or at most the
  measurement resolution where one is known. A relative floor of the data's own scale, not a
  fixed epsilon: 1e-9 N·m is noise on torques of 20 N·m and a signal on 1e-6 N·m;
* its design is singular, or the fit behind it did not converge (each caller says which).

p-values are written as a paper writes them (APA 7): ``p = .031``, ``p < .001``; F with both
degrees of freedom and the correction named with its ε; effect sizes with their names.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MIN_RESIDUAL_DF", "SUBJECT", "MODEL_RTOL", "noise_floor", "spread_is_noise", "apa_p", "apa_number",
           "f_report", "t_report"]

#: fewest residual degrees of freedom (before any sphericity or small-sample correction) a test
#: needs to be reported
MIN_RESIDUAL_DF = 2
#: the independent unit of every between-condition test
SUBJECT = "subject"
#: relative resolution of modelled quantities (muscle-model integrations at rtol ≈ 1e-8 with
#: fitted parameters): differences below this fraction of their scale are numerical
MODEL_RTOL = 1e-6
_SQRT_EPS = math.sqrt(np.finfo(float).eps)


def noise_floor(*arrays, resolution: float = 0.0) -> float:
    """The smallest standard deviation distinguishable from rounding: √ε × max |value| over
    ``arrays`` (the data entering the test, not their differences), or ``resolution`` if larger."""
    finite = [np.abs(np.asarray(a, float)) for a in arrays]
    finite = [a[np.isfinite(a)] for a in finite]
    scale = max((float(a.max()) for a in finite if a.size), default=0.0)
    return max(_SQRT_EPS * scale, float(resolution))


def spread_is_noise(values, *data, resolution: float = 0.0) -> bool:
    """True when the sample SD of ``values`` is at or below :func:`noise_floor` of ``data``
    (default: ``values`` themselves)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return True
    sd = float(np.std(v, ddof=1))
    return sd <= noise_floor(*(data or (v,)), resolution=resolution)


def apa_p(p: float) -> str:
    """``p = .031`` / ``p < .001`` (APA: no leading zero, three decimals)."""
    if p is None or not np.isfinite(p):
        return ""
    if p < 0.001:
        return "p < .001"
    text = f"{p:.3f}"
    return "p = " + (text[1:] if text.startswith("0") else text)


def apa_number(x: float, digits: int = 2) -> str:
    """A statistic to ``digits`` decimals (degrees of freedom: whole numbers stay whole)."""
    if x is None or not np.isfinite(x):
        return ""
    if float(x).is_integer() and digits <= 2:
        return str(int(x))
    return f"{x:.{digits}f}"


def f_report(F: float, df1: float, df2: float, p: float, *, correction: str = "", eps=None,
             effects: dict | None = None, n: int | None = None, unit: str = SUBJECT) -> str:
    """``F(1.55, 6.20) = 12.31, p = .004, ε = 0.52 (Greenhouse–Geisser), partial η² = 0.75,
    n = 5 subjects``: the degrees of freedom are the ones the p was computed with."""
    parts = [f"F({apa_number(df1)}, {apa_number(df2)}) = {apa_number(F)}", apa_p(p)]
    if correction:
        parts.append(f"ε = {eps:.2f} ({correction})" if eps is not None and np.isfinite(eps)
                     else correction)
    for name, value in (effects or {}).items():
        if value is not None and np.isfinite(value):
            parts.append(f"{name} = {value:.2f}")
    if n is not None:
        parts.append(f"n = {n} {unit}s")
    return ", ".join(parts)


def t_report(t: float, df: float, p: float, *, p_holm=None, d=None, n: int | None = None,
             unit: str = SUBJECT) -> str:
    """``t(4) = 3.10, p = .036 (Holm: p = .072), Cohen's d_av = 1.39, n = 5 subjects``: d_av is
    the paired effect size pingouin gives (mean difference ÷ √((SD₁² + SD₂²)/2)), signed as
    the mean difference."""
    text = f"t({apa_number(df)}) = {apa_number(t)}, {apa_p(p)}"
    if p_holm is not None and np.isfinite(p_holm):
        text += f" (Holm: {apa_p(p_holm)})"
    if d is not None and np.isfinite(d):
        text += f", Cohen's d_av = {d:.2f}"
    if n is not None:
        text += f", n = {n} {unit}s"
    return text
