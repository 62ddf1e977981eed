"""Signal processing shared by the stages: mains hum, zero-lag Butterworth filtering, runs.

Small functions on numpy arrays, after scipy.signal's style: each takes samples and a rate and
returns new samples; none keeps state (a filter's design is cached by its parameters). scipy's
submodules are imported where they are used: they are slow to import.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pandas as pd

__all__ = [
    "mains_amplitude", "remove_mains", "butterworth_zero_lag", "runs", "merge_runs",
    "unwrap_deg", "edge_times", "level_crossing_times", "typical_step", "despike",
    "ResidualAnalysis", "residual_analysis", "sample_rate_hz", "hum_amplitude", "hum_amplitudes",
    "circular_mean_deg",
]


def mains_amplitude(x: np.ndarray, fs: float, mains_hz: float = 50.0) -> float:
    """Amplitude of the mains component of ``x`` (same units as ``x``), by a single-bin DFT.

    The record is cut to a whole number of mains periods so that the bin falls exactly on the
    mains frequency; a Hann window would leak slow signal content less but is not needed for the
    detection this serves. Returns 0 when the rate cannot carry the mains frequency.

    Parameters
    ----------
    x : numpy.ndarray
        Signal whose mains component is measured, any unit; shape (n,).
    fs : float
        Sampling rate [Hz].
    mains_hz : float, default 50.0
        Mains frequency [Hz] (``filter.mains_hz``).

    Returns
    -------
    float
        Peak amplitude of the mains sinusoid, in the unit of ``x``; 0 when ``fs`` is not above
        twice ``mains_hz`` or the record holds fewer than four mains periods.
    """
    x = np.asarray(x, dtype=float)
    if fs <= 2 * mains_hz or x.size < fs / mains_hz * 4:
        return 0.0
    n = int(np.floor(x.size * mains_hz / fs) * fs / mains_hz)
    seg = x[:n] - x[:n].mean()
    return float(2 * np.abs(seg @ _mains_phase(n, fs, mains_hz)) / n)


@lru_cache(maxsize=16)
def _mains_phase(n: int, fs: float, mains_hz: float) -> np.ndarray:
    """The single-bin DFT's phasors ``exp(−2πi·f·k/fs)``, k < n (read-only, cached)."""
    phase = np.exp(-2j * np.pi * mains_hz * np.arange(n) / fs)
    phase.setflags(write=False)
    return phase


@lru_cache(maxsize=16)
def _notch_design(mains_hz: float, quality: float, fs: float) -> tuple:
    """``iirnotch``'s ``(b, a)``, designed once per parameters."""
    from scipy import signal
    return signal.iirnotch(mains_hz, quality, fs=fs)


@lru_cache(maxsize=256)
def _butter_design(n_pass: int, design_hz: float, fs: float) -> np.ndarray:
    """A low-pass ``butter`` design as ``sos``, designed once per parameters.

    Callers must not write to it: it is shared.
    """
    from scipy import signal
    return signal.butter(n_pass, design_hz, btype="low", fs=fs, output="sos")


def remove_mains(x: np.ndarray, fs: float, mains_hz: float = 50.0,
                 quality: float = 30.0) -> np.ndarray:
    """``x`` with the mains frequency notched out, forwards and backwards (no phase lag).

    ``scipy.signal.iirnotch`` with quality factor ``quality`` (−3 dB bandwidth mains_hz/quality),
    applied as ``filtfilt`` applies it (its design and steady state computed once per
    parameters). Signals sampled too slowly to carry mains are returned unchanged.

    Parameters
    ----------
    x : numpy.ndarray
        Signal to notch, any unit; shape (n,), or one signal per row (time along the last
        axis).
    fs : float
        Sampling rate of ``x`` [Hz].
    mains_hz : float, default 50.0
        Frequency notched out [Hz].
    quality : float, default 30.0
        Notch quality factor (dimensionless): centre frequency over −3 dB bandwidth.

    Returns
    -------
    numpy.ndarray
        Filtered samples, in the unit of ``x``; shape (n,). A copy of ``x`` when ``fs`` is not
        above twice ``mains_hz``.
    """
    x = np.asarray(x, dtype=float)
    if fs <= 2 * mains_hz:
        return x.copy()
    if x.ndim == 0:
        raise ValueError("x must be at least 1-D")
    from scipy import signal
    b, a = _notch_design(mains_hz, quality, fs)
    return signal.filtfilt(b, a, x, axis=-1)


def butterworth_zero_lag(x: np.ndarray, fs: float, cutoff_hz: float, order: int = 4,
                         axis: int = -1) -> np.ndarray:
    """Zero-lag low-pass Butterworth filter of overall order ``order`` (Winter 1990, §2.2.4.4).

    A design of order ``order / 2`` is run forwards and backwards (as ``sosfiltfilt`` runs it;
    the design and its steady state computed once per parameters). Each pass
    attenuates by −3 dB at the design cut-off, so the double pass would be −6 dB there; the design
    cut-off is raised by Winter's correction so that the *combined* response is −3 dB at
    ``cutoff_hz``: for the prewarped analogue frequency, ω_design = ω_c / C with
    C = (2^(1/2) − 1)^(1/(2·n)) and n = order/2 the order of one pass.

    Parameters
    ----------
    x : numpy.ndarray
        Signal samples, any unit; filtered along ``axis``.
    fs : float
        Sampling rate of ``x`` along ``axis`` [Hz].
    cutoff_hz : float
        Cut-off of the combined (two-pass) response, −3 dB there [Hz].
    order : int, default 4
        Overall order of the two passes; even.
    axis : int, default -1
        Axis of ``x`` along which time runs.

    Returns
    -------
    numpy.ndarray
        Filtered samples, in the unit of ``x``; the shape of ``x``.

    Raises
    ------
    ValueError
        If ``order`` is odd, or the corrected design cut-off is not below the Nyquist frequency.
    """
    if order % 2:
        raise ValueError("a zero-lag filter has even overall order (two passes)")
    n_pass = order // 2
    correction = (2 ** 0.5 - 1) ** (1 / (2 * n_pass))
    warped = np.tan(np.pi * cutoff_hz / fs) / correction
    design_hz = fs / np.pi * np.arctan(warped)
    if not 0 < design_hz < fs / 2:
        raise ValueError(f"cut-off {cutoff_hz} Hz is not below the Nyquist frequency {fs / 2} Hz")
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        raise ValueError("x must be at least 1-D")
    from scipy import signal
    return signal.sosfiltfilt(_butter_design(n_pass, float(design_hz), float(fs)), x, axis=axis)


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indices of each run of True in ``mask``.

    Parameters
    ----------
    mask : numpy.ndarray
        Boolean (or truthy) samples; shape (n,).

    Returns
    -------
    starts : numpy.ndarray
        Index of the first sample of each run [samples]; int, shape (k,).
    stops : numpy.ndarray
        Index one past the last sample of each run [samples]; int, shape (k,).
    """
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges[0::2], edges[1::2]


def merge_runs(starts: np.ndarray, stops: np.ndarray, min_gap: int) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Join runs separated by fewer than ``min_gap`` samples.

    Parameters
    ----------
    starts, stops : numpy.ndarray
        Runs as from :func:`runs`: first and one-past-last index [samples], in order; int,
        shape (k,).
    min_gap : int
        Smallest gap kept between two runs (next start − previous stop) [samples].

    Returns
    -------
    starts : numpy.ndarray
        First index of each merged run [samples]; int, shape (m,), m ≤ k.
    stops : numpy.ndarray
        One-past-last index of each merged run [samples]; int, shape (m,).
    """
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

    Parameters
    ----------
    angle_deg : numpy.ndarray
        Wrapped angle [deg]; shape (n,).
    period_deg : float, default 360.0
        Period of the wrapping [deg].

    Returns
    -------
    numpy.ndarray
        Cumulative angle [deg], starting at ``angle_deg[0]``; float, shape (n,).
    """
    return np.unwrap(np.asarray(angle_deg, dtype=float), period=period_deg)


def edge_times(time_s: np.ndarray, x: np.ndarray, threshold: float,
               falling: bool = True) -> np.ndarray:
    """Times where ``x`` crosses ``threshold`` downwards (``falling``) or upwards, sub-sample.

    The crossing time is interpolated linearly between the last sample on one side and the first on
    the other. For a step that falls between two samples this puts the edge at the point where the
    line between them meets the threshold (mid-interval for a threshold half-way between the
    levels): unbiased when the true edge is uniformly placed within the interval.

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times [s], increasing; shape (n,).
    x : numpy.ndarray
        Signal samples, any unit; shape (n,).
    threshold : float
        Crossing level, in the unit of ``x``.
    falling : bool, default True
        Find downward crossings (from above ``threshold`` to at or below it); upward if False.

    Returns
    -------
    numpy.ndarray
        Crossing times [s], in order; float, shape (k,).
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

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times [s], increasing; shape (n,).
    cumulative_deg : numpy.ndarray
        Cumulative (unwrapped) angle [deg], e.g. from :func:`unwrap_deg`; shape (n,). Samples
        that do not increase it are skipped (a repeated count cannot be inverted); linear
        interpolation replaces the spline when fewer than four samples remain.
    angle_deg : float
        The angle whose every passage is wanted [deg], e.g. the switch angle.
    period_deg : float, default 360.0
        Period of the angle [deg].

    Returns
    -------
    times : numpy.ndarray
        Crossing times [s], in order; float, shape (k,). Empty when fewer than two samples
        increase the angle or no level lies within its range.
    index : numpy.ndarray
        Index into ``time_s`` of the sample before each crossing; int, shape (k,).
    """
    t = np.asarray(time_s, dtype=float)
    a = np.asarray(cumulative_deg, dtype=float)
    keep = np.concatenate([[True], a[1:] > a[:-1]])     # a repeated count cannot be inverted
    t, a = t[keep], a[keep]
    idx_map = np.flatnonzero(keep)
    if a.size < 2:
        return np.empty(0), np.empty(0, dtype=int)
    k0 = np.ceil((a[0] - angle_deg) / period_deg)
    k1 = np.floor((a[-1] - angle_deg) / period_deg)
    levels = angle_deg + period_deg * np.arange(k0, k1 + 1)
    if levels.size == 0:
        return np.empty(0), np.empty(0, dtype=int)
    from scipy.interpolate import CubicSpline
    inverse = CubicSpline(a, t) if a.size >= 4 else None
    times = inverse(levels) if inverse is not None else np.interp(levels, a, t)
    before = np.clip(np.searchsorted(a, levels, side="right") - 1, 0, a.size - 2)
    return np.asarray(times, dtype=float), idx_map[before]


def _median(x: np.ndarray) -> np.float64:
    """``np.median`` of a 1-D float array: the same value, with less overhead.

    The middle order statistic, or the mean of the middle two summed from 0 as ``np.mean`` sums
    them; an empty input or one with NaN goes to ``np.median`` itself.
    """
    n = x.size
    if n == 0 or np.isnan(x).any():
        return np.median(x)
    h = n // 2
    if n % 2:
        return np.float64(0.0) + np.partition(x, h)[h]
    part = np.partition(x, (h - 1, h))
    return (np.float64(0.0) + part[h - 1] + part[h]) / 2


def typical_step(x: np.ndarray) -> float:
    """The median non-zero change between consecutive samples.

    At least one A/D step of a quantised recording (0 for a constant one).

    Parameters
    ----------
    x : numpy.ndarray
        Signal whose step is measured, any unit; shape (n,).

    Returns
    -------
    float
        Median absolute non-zero sample-to-sample change, in the unit of ``x``; 0 when ``x``
        never changes.
    """
    steps = np.abs(np.diff(np.asarray(x, dtype=float)))
    steps = steps[steps > 0]
    return float(_median(steps)) if steps.size else 0.0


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

    Parameters
    ----------
    x : numpy.ndarray
        Signal to clean, any unit; shape (n,).
    threshold_mad : float
        Spike threshold in robust standard deviations (dimensionless); not finite: no
        despiking.
    width : int, default 5
        Length of the running median [samples].
    min_scale : float, optional
        Floor of the robust scale, in the unit of ``x``; default :func:`typical_step` of ``x``.
    protect : numpy.ndarray, optional
        Boolean mask, shape (n,): samples never taken for spikes.

    Returns
    -------
    cleaned : numpy.ndarray
        Copy of ``x`` with the spikes interpolated, in the unit of ``x``; float, shape (n,).
    n_spikes : int
        Number of samples replaced; 0 (and ``x`` unchanged) when ``x`` is shorter than
        ``width``, its scale is 0, or every sample would be a spike.
    """
    v = np.asarray(x, dtype=float)
    if v.size < width or not np.isfinite(threshold_mad):
        return v.copy(), 0
    resid = v - _running_median(v, width)
    scale = 1.4826 * _median(np.abs(resid - _median(resid)))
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


def _running_median(v: np.ndarray, width: int) -> np.ndarray:
    """``median_filter(v, size=width, mode="nearest")``: the running median of ``width`` samples.

    For five finite samples a window, a min/max network over the shifted signal instead of
    scipy's per-sample selection: the median is one of the window's values, so the same values.
    """
    if width != 5 or v.size < 5 or not np.isfinite(v).all():
        from scipy.ndimage import median_filter
        return median_filter(v, size=width, mode="nearest")
    p = np.concatenate([v[:1], v[:1], v, v[-1:], v[-1:]])
    n = v.size
    a, b, c, d, e = (p[k:k + n] for k in range(5))
    lo_ab, hi_ab = np.minimum(a, b), np.maximum(a, b)
    lo_cd, hi_cd = np.minimum(c, d), np.maximum(c, d)
    # the lower of the two pairs' minima and the higher of their maxima are not the median:
    # it is the median of the three others
    x, y = np.maximum(lo_ab, lo_cd), np.minimum(hi_ab, hi_cd)
    return np.maximum(np.minimum(x, y), np.minimum(np.maximum(x, y), e))


# ---------------------------------------------------------------------------------------------
# Residual analysis (Winter 1990, §2.2.4.5; seed 003 §4.4.4 and Appendix 3.3)


class ResidualAnalysis:
    """The result of :func:`residual_analysis` for one signal.

    ``cutoffs_hz`` and ``residuals`` (RMS of signal − filtered signal, the signal's units) over the
    grid; ``noise_line`` = ``(intercept, slope)`` of the straight line fitted to the residuals in
    ``fit_range_hz`` (the noise-dominated region); ``cutoff_hz``: the frequency where the
    residual curve falls to the line's zero-frequency intercept (Winter's choice, equal signal
    distortion and noise passed). NaN if the residuals never fall that low.

    Parameters
    ----------
    cutoffs_hz : numpy.ndarray
        Grid of trial cut-offs [Hz]; shape (m,).
    residuals : numpy.ndarray
        RMS residual at each cut-off, in the signal's unit; shape (m,).
    noise_line : tuple of float
        ``(intercept, slope)`` of the noise line: intercept in the signal's unit, slope in the
        signal's unit per Hz.
    fit_range_hz : tuple of float
        ``(lo, hi)`` cut-offs over which the noise line was fitted [Hz].
    cutoff_hz : float
        The chosen cut-off [Hz]; NaN if the residuals never fall to the intercept.
    """

    def __init__(self, cutoffs_hz, residuals, noise_line, fit_range_hz, cutoff_hz):
        self.cutoffs_hz = cutoffs_hz
        self.residuals = residuals
        self.noise_line = noise_line
        self.fit_range_hz = fit_range_hz
        self.cutoff_hz = cutoff_hz

    def as_frame(self):
        """The residual curve and the noise line as a table, one row per trial cut-off.

        Returns
        -------
        pandas.DataFrame
            Columns ``cutoff_hz`` [Hz], ``residual`` and ``noise_line`` (both in the signal's
            unit); one row per grid point.
        """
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

    Parameters
    ----------
    x : numpy.ndarray
        Signal to analyse, any unit; shape (n,).
    fs : float
        Sampling rate [Hz].
    cutoffs_hz : numpy.ndarray, optional
        Grid of trial cut-offs [Hz], increasing; default 0.5 Hz to 0.4·fs in 0.5 Hz steps.
    order : int, default 4
        Overall order of the zero-lag filter (see :func:`butterworth_zero_lag`).
    fit_range_hz : tuple of float, optional
        ``(lo, hi)`` cut-offs [Hz] over which the noise line is fitted; default the upper half
        of the grid.

    Returns
    -------
    ResidualAnalysis
        The residual curve, the noise line and the chosen cut-off [Hz] (NaN if the residuals
        never fall to the noise line's intercept).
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


def sample_rate_hz(time_s: np.ndarray) -> float:
    """Sampling rate of a recording from its timestamps: the reciprocal of the median interval.

    The median, not the mean, so that a dropped or doubled sample does not move the rate.

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times [s], increasing; shape (n,), n ≥ 2.

    Returns
    -------
    float
        Sampling rate [Hz].
    """
    return 1.0 / np.median(np.diff(time_s))


def hum_amplitude(x: np.ndarray, fs: float, mains_hz: float = 50.0) -> float:
    """Amplitude of the mains hum on ``x`` once its slow content is removed.

    The signal minus its zero-lag low-pass (:func:`butterworth_zero_lag` at min(10 Hz, 0.4·fs))
    leaves the fast part, whose mains component :func:`mains_amplitude` measures: a slow
    contraction or pedal force then does not leak into the mains bin.

    Parameters
    ----------
    x : numpy.ndarray
        The recorded signal (torque, a pedal force), any unit; shape (n,).
    fs : float
        Its sampling rate [Hz].
    mains_hz : float, default 50.0
        The lab's mains frequency [Hz].

    Returns
    -------
    float
        Hum amplitude, in the unit of ``x``; 0 when ``fs`` cannot carry the mains frequency.
    """
    return mains_amplitude(x - butterworth_zero_lag(x, fs, _hum_lowpass_hz(fs)), fs, mains_hz)


def _hum_lowpass_hz(fs: float) -> float:
    """The low-pass whose residue :func:`hum_amplitude` measures [Hz]."""
    return min(10.0, 0.4 * fs)


def hum_amplitudes(x: np.ndarray, fs: float, mains_hz: float = 50.0) -> np.ndarray:
    """:func:`hum_amplitude` of each row of ``x``, the rows low-passed together.

    Parameters
    ----------
    x : numpy.ndarray
        Recorded signals sharing one rate, any unit; shape (k, n), one signal per row.
    fs : float
        Their sampling rate [Hz].
    mains_hz : float, default 50.0
        The lab's mains frequency [Hz].

    Returns
    -------
    numpy.ndarray
        Hum amplitude of each row, in the unit of ``x``; shape (k,). The same values as
        :func:`hum_amplitude` row by row.
    """
    x = np.asarray(x, dtype=float)
    fast = x - butterworth_zero_lag(x, fs, _hum_lowpass_hz(fs))
    return np.array([mains_amplitude(row, fs, mains_hz) for row in fast])


def circular_mean_deg(angle_deg) -> float:
    """Circular mean of angles.

    arctan2 of the mean sine and mean cosine. Not ``scipy.stats.circmean``: that sums rather
    than averages and converts with other constants, which differs in the last bit for about one
    input in twenty, and the tables are kept byte-for-byte reproducible across versions.

    Parameters
    ----------
    angle_deg : array_like
        Angles [deg], any range.

    Returns
    -------
    float
        Mean direction [deg] in [0, 360); NaN for no angles.
    """
    x = np.deg2rad(np.asarray(angle_deg, dtype=float))
    if x.size == 0:
        return float("nan")
    return float(np.rad2deg(np.arctan2(np.sin(x).mean(), np.cos(x).mean())) % 360.0)
