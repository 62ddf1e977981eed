"""Signal processing shared by the stages: mains hum, zero-lag Butterworth filtering, runs.

Small functions on numpy arrays, after scipy.signal's style: each takes samples and a rate and
returns new samples; none keeps state.
"""

from __future__ import annotations

import numpy as np
from scipy import signal


def mains_amplitude(x: np.ndarray, fs: float, mains_hz: float = 50.0) -> float:
    """Amplitude of the mains component of ``x`` (same units as ``x``), by a single-bin DFT.

    The record is cut to a whole number of mains periods so that the bin falls exactly on the
    mains frequency; a Hann window would leak slow signal content less but is not needed for the
    detection this serves. Returns 0 when the rate cannot carry the mains frequency.
    """
    x = np.asarray(x, dtype=float)
    if fs <= 2 * mains_hz or x.size < fs / mains_hz * 4:
        return 0.0
    n = int(np.floor(x.size * mains_hz / fs) * fs / mains_hz)
    seg = x[:n] - x[:n].mean()
    phase = np.exp(-2j * np.pi * mains_hz * np.arange(n) / fs)
    return float(2 * np.abs(seg @ phase) / n)


def remove_mains(x: np.ndarray, fs: float, mains_hz: float = 50.0,
                 quality: float = 30.0) -> np.ndarray:
    """``x`` with the mains frequency notched out, forwards and backwards (no phase lag).

    ``scipy.signal.iirnotch`` with quality factor ``quality`` (−3 dB bandwidth mains_hz/quality),
    applied with ``filtfilt``. Signals sampled too slowly to carry mains are returned unchanged.
    """
    x = np.asarray(x, dtype=float)
    if fs <= 2 * mains_hz:
        return x.copy()
    b, a = signal.iirnotch(mains_hz, quality, fs=fs)
    return signal.filtfilt(b, a, x)


def butterworth_zero_lag(x: np.ndarray, fs: float, cutoff_hz: float, order: int = 4,
                         axis: int = -1) -> np.ndarray:
    """Zero-lag low-pass Butterworth filter of overall order ``order`` (Winter 1990, §2.2.4.4).

    A design of order ``order / 2`` is run forwards and backwards (``sosfiltfilt``). Each pass
    attenuates by −3 dB at the design cut-off, so the double pass would be −6 dB there; the design
    cut-off is raised by Winter's correction so that the *combined* response is −3 dB at
    ``cutoff_hz``: for the prewarped analogue frequency, ω_design = ω_c / C with
    C = (2^(1/2) − 1)^(1/(2·n)) and n = order/2 the order of one pass.
    """
    if order % 2:
        raise ValueError("a zero-lag filter has even overall order (two passes)")
    n_pass = order // 2
    correction = (2 ** 0.5 - 1) ** (1 / (2 * n_pass))
    warped = np.tan(np.pi * cutoff_hz / fs) / correction
    design_hz = fs / np.pi * np.arctan(warped)
    if not 0 < design_hz < fs / 2:
        raise ValueError(f"cut-off {cutoff_hz} Hz is not below the Nyquist frequency {fs / 2} Hz")
    sos = signal.butter(n_pass, design_hz, btype="low", fs=fs, output="sos")
    return signal.sosfiltfilt(sos, np.asarray(x, dtype=float), axis=axis)


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indices of each run of True in ``mask``."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges[0::2], edges[1::2]


def merge_runs(starts: np.ndarray, stops: np.ndarray, min_gap: int) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Join runs separated by fewer than ``min_gap`` samples."""
    if starts.size == 0:
        return starts, stops
    keep = np.concatenate([[True], starts[1:] - stops[:-1] >= min_gap])
    new_starts = starts[keep]
    new_stops = np.append(stops[np.flatnonzero(keep)[1:] - 1], stops[-1])
    return new_starts, new_stops


# ---------------------------------------------------------------------------------------------
# Angles, edges and crossings (used by the cycling stage, seed 003 §4.4.4)


def unwrap_deg(angle_deg: np.ndarray, period_deg: float = 360.0) -> np.ndarray:
    """A wrapped angle (e.g. crank degrees from TDC, 0–360) as a cumulative angle.

    Consecutive samples are taken to differ by less than half a period, so a packet stall of
    200 ms at 50 rpm (60°) is still unwrapped correctly.
    """
    return np.unwrap(np.asarray(angle_deg, dtype=float), period=period_deg)


def edge_times(time_s: np.ndarray, x: np.ndarray, threshold: float,
               falling: bool = True) -> np.ndarray:
    """Times where ``x`` crosses ``threshold`` downwards (``falling``) or upwards, sub-sample.

    The crossing time is interpolated linearly between the last sample on one side and the first on
    the other. For a step that falls between two samples this puts the edge at the point where the
    line between them meets the threshold (mid-interval for a threshold half-way between the
    levels): unbiased when the true edge is uniformly placed within the interval.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(x, dtype=float)
    above = v > threshold
    k = np.flatnonzero(above[:-1] & ~above[1:]) if falling else np.flatnonzero(~above[:-1] & above[1:])
    v0, v1 = v[k], v[k + 1]
    frac = (v0 - threshold) / (v0 - v1)
    return t[k] + frac * (t[k + 1] - t[k])


def level_crossing_times(time_s: np.ndarray, cumulative_deg: np.ndarray, angle_deg: float,
                         period_deg: float = 360.0) -> tuple[np.ndarray, np.ndarray]:
    """Times where an increasing cumulative angle passes ``angle_deg + k·period`` (every k in range).

    The crossing is found by inverse cubic-spline interpolation: a spline of time against angle
    (monotone for forward rotation) evaluated at each level, so the time falls between the packets
    that bracket it rather than at the nearest packet. Returns ``(times, index)`` where ``index``
    is the sample before each crossing (to judge the packet gap it fell in).
    """
    from scipy.interpolate import CubicSpline

    t = np.asarray(time_s, dtype=float)
    a = np.asarray(cumulative_deg, dtype=float)
    keep = np.r_[True, np.diff(a) > 0]          # a repeated count cannot be inverted
    t, a = t[keep], a[keep]
    idx_map = np.flatnonzero(keep)
    if a.size < 2:
        return np.empty(0), np.empty(0, dtype=int)
    k0 = np.ceil((a[0] - angle_deg) / period_deg)
    k1 = np.floor((a[-1] - angle_deg) / period_deg)
    levels = angle_deg + period_deg * np.arange(k0, k1 + 1)
    if levels.size == 0:
        return np.empty(0), np.empty(0, dtype=int)
    inverse = CubicSpline(a, t) if a.size >= 4 else None
    times = inverse(levels) if inverse is not None else np.interp(levels, a, t)
    before = np.clip(np.searchsorted(a, levels, side="right") - 1, 0, a.size - 2)
    return np.asarray(times, dtype=float), idx_map[before]


def typical_step(x: np.ndarray) -> float:
    """The median non-zero change between consecutive samples: at least one A/D step of a
    quantised recording (0 for a constant one)."""
    steps = np.abs(np.diff(np.asarray(x, dtype=float)))
    steps = steps[steps > 0]
    return float(np.median(steps)) if steps.size else 0.0


def despike(x: np.ndarray, threshold_mad: float, width: int = 5,
            min_scale: float | None = None, protect=None) -> tuple[np.ndarray, int]:
    """Isolated spikes replaced by linear interpolation; returns the cleaned copy and how many.

    A sample is a spike when it departs from the running median of ``width`` samples by more than
    ``threshold_mad`` robust standard deviations (1.4826 × the median absolute departure over the
    record), and from the mean of its two neighbours by as much: a smooth signal follows its
    running median closely, and a sharp but genuine turn (a dynamometer reversing at its range
    end) departs from the median at its tip yet not from its neighbours, so both are kept.
    A quantised, low-pass recording (the A/D step larger than the sample-to-sample noise) follows
    it exactly in most samples, leaving that median at 0; the median non-zero change between
    consecutive samples (:func:`typical_step`, at least one A/D step) is then the floor of the
    scale. ``min_scale``: that floor given by the caller, for a signal no longer quantised (taken
    from the recording before a notch filter smoothed its steps away). ``protect``: a boolean
    mask of samples never taken for spikes (where fast genuine changes are measured).
    """
    from scipy.ndimage import median_filter

    v = np.asarray(x, dtype=float)
    if v.size < width or not np.isfinite(threshold_mad):
        return v.copy(), 0
    resid = v - median_filter(v, size=width, mode="nearest")
    scale = 1.4826 * np.median(np.abs(resid - np.median(resid)))
    scale = max(scale, typical_step(v) if min_scale is None else min_scale)
    if scale == 0:
        return v.copy(), 0
    limit = threshold_mad * scale
    bad = np.abs(resid) > limit
    apart = np.ones(v.size, dtype=bool)            # the first and last have one neighbour only
    apart[1:-1] = np.abs(v[1:-1] - 0.5 * (v[:-2] + v[2:])) > limit
    bad &= apart
    if protect is not None:
        bad &= ~np.asarray(protect, dtype=bool)
    if not bad.any() or bad.all():
        return v.copy(), 0
    out = v.copy()
    idx = np.arange(v.size)
    out[bad] = np.interp(idx[bad], idx[~bad], v[~bad])
    return out, int(bad.sum())


# ---------------------------------------------------------------------------------------------
# Residual analysis (Winter 1990, §2.2.4.5; seed 003 §4.4.4 and Appendix 3.3)


class ResidualAnalysis:
    """The result of :func:`residual_analysis` for one signal.

    ``cutoffs_hz`` and ``residuals`` (RMS of signal − filtered signal, the signal's units) over the
    grid; ``noise_line`` = ``(intercept, slope)`` of the straight line fitted to the residuals in
    ``fit_range_hz`` (the noise-dominated region); ``cutoff_hz``: the frequency where the
    residual curve falls to the line's zero-frequency intercept (Winter's choice, equal signal
    distortion and noise passed). NaN if the residuals never fall that low.
    """

    def __init__(self, cutoffs_hz, residuals, noise_line, fit_range_hz, cutoff_hz):
        self.cutoffs_hz = cutoffs_hz
        self.residuals = residuals
        self.noise_line = noise_line
        self.fit_range_hz = fit_range_hz
        self.cutoff_hz = cutoff_hz

    def as_frame(self):
        import pandas as pd

        a, b = self.noise_line
        return pd.DataFrame({"cutoff_hz": self.cutoffs_hz, "residual": self.residuals,
                             "noise_line": a + b * self.cutoffs_hz})


def residual_analysis(x: np.ndarray, fs: float, cutoffs_hz: np.ndarray | None = None,
                      order: int = 4, fit_range_hz: tuple[float, float] | None = None
                      ) -> ResidualAnalysis:
    """Winter's residual analysis: the cut-off at which residual signal and passed noise balance.

    ``x`` is filtered with :func:`butterworth_zero_lag` at each cut-off of ``cutoffs_hz``
    (default 0.5 Hz steps from 0.5 Hz to 0.4·fs) and the RMS residual ``R(fc)`` computed. Where
    only noise is left above ``fc``, R falls linearly with fc (white noise: R ≈ σ·√(1 − 2fc/fs));
    the line fitted there, extrapolated to 0 Hz, gives the noise RMS ``a``. The chosen cut-off is
    the lowest fc with ``R(fc) ≤ a`` (linearly interpolated between grid points).
    ``fit_range_hz`` defaults to the upper half of the grid.
    """
    x = np.asarray(x, dtype=float)
    if cutoffs_hz is None:
        cutoffs_hz = np.arange(0.5, 0.4 * fs + 1e-9, 0.5)
    fc = np.asarray(cutoffs_hz, dtype=float)
    res = np.array([np.sqrt(np.mean((x - butterworth_zero_lag(x, fs, f, order)) ** 2)) for f in fc])
    if fit_range_hz is None:
        fit_range_hz = (float(fc[fc.size // 2]), float(fc[-1]))
    sel = (fc >= fit_range_hz[0]) & (fc <= fit_range_hz[1])
    slope, intercept = np.polyfit(fc[sel], res[sel], 1)
    below = np.flatnonzero(res <= intercept)
    cutoff = np.nan
    if below.size:
        i = int(below[0])
        if i == 0:
            cutoff = float(fc[0])
        else:
            r0, r1 = res[i - 1], res[i]
            cutoff = float(fc[i - 1] + (r0 - intercept) / (r0 - r1) * (fc[i] - fc[i - 1]))
    return ResidualAnalysis(fc, res, (float(intercept), float(slope)), tuple(fit_range_hz), cutoff)
