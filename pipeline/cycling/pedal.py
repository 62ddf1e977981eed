"""Pedal angle: the potentiometer's gap found from the signal and filled (seed 003 §4.4.4).

"Within each revolution of the potentiometer, the signal was lost for approximately 10 deg while
the potentiometer returned from maximum resistance back to minimum resistance. Pedal angles during
this small period were calculated by linear extrapolation from previous angles (Newmiller et al.,
1988) before calculation of the absolute pedal angle." (003 §4.4.4)

The gap is not located from the crank angle: a sample is good when it lies in the potentiometer's
valid range [gap, 360°] and moves smoothly from its neighbours (the pedal–crank angle turns at
about the crank's rate, ~1.2° per sample at 50 rpm and 250 Hz); the wiper's return is a jump and
the samples in the gap are garbage. Each run of bad samples is filled by a straight line fitted to
the preceding good samples (the following ones where the file starts in a gap).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..signal import mains_amplitude, remove_mains, runs

__all__ = ["FIT_SAMPLES", "SMOOTH_TOL_DEG", "PedalAngle", "absolute_pedal_deg",
           "fill_potentiometer_gap", "prepare_pedal"]

#: how far (deg) a sample may depart from the local step to count as smooth; hum of 0.03 V
#: (≈1.2°) changes the step by at most ~1.4°; garbage rarely lands within it of both neighbours
SMOOTH_TOL_DEG = 4.0
#: good samples a gap's straight line is fitted to
FIT_SAMPLES = 5


@dataclass(frozen=True, eq=False)
class PedalAngle:
    """One pedal's potentiometer angle, gap filled.

    ``beta_deg`` is the pedal-to-crank angle [deg], continuous (unwrapped); ``gap_mask`` the
    samples filled by extrapolation; ``n_gaps`` and ``longest_gap_samples`` count the filled
    runs; ``hum_deg`` is the mains hum found on it [deg] (0 before :func:`prepare_pedal`).
    """

    beta_deg: np.ndarray
    gap_mask: np.ndarray
    n_gaps: int
    longest_gap_samples: int
    hum_deg: float = 0.0


def _wrap180(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def fill_potentiometer_gap(beta_deg: np.ndarray, gap_deg: float) -> PedalAngle:
    """Detect the potentiometer gap in each revolution and fill it by linear extrapolation.

    Returns the pedal-to-crank angle as a continuous (unwrapped) series: adding the cumulative
    crank angle gives the absolute pedal angle without any wrap.
    """
    b = np.asarray(beta_deg, dtype=float)
    n = b.size
    in_range = np.isfinite(b) & (b >= gap_deg - 2.0) & (b <= 362.0)
    step = _wrap180(np.diff(b))
    typical = float(np.median(step[in_range[1:] & in_range[:-1]])) if n > 2 else 0.0
    smooth = np.abs(step - typical) < SMOOTH_TOL_DEG          # between k and k+1
    prev_ok = np.r_[False, smooth]
    next_ok = np.r_[smooth, False]
    # good: in range and smooth on both sides, in runs of at least 3 (the file's first and last
    # samples need only their one neighbour)
    both = in_range & (prev_ok | (np.arange(n) == 0)) & (next_ok | (np.arange(n) == n - 1))
    s, e = runs(both)
    good = np.zeros(n, dtype=bool)
    for a, z in zip(s, e):                       # one or two runs a revolution
        if z - a >= 3:
            good[a:z] = True
    if good.sum() < FIT_SAMPLES:
        raise ValueError("the pedal potentiometer signal has too few valid samples")
    idx = np.arange(n)
    gi = idx[good]
    unwrapped = np.full(n, np.nan)
    unwrapped[gi] = np.unwrap(b[gi], period=360.0)
    bad_s, bad_e = runs(~good)
    for a, z in zip(bad_s, bad_e):
        seg = idx[a:z]
        if a > 0:
            src = gi[gi < a][-FIT_SAMPLES:]
        else:
            src = gi[gi >= z][:FIT_SAMPLES]
        if src.size >= 2:
            coef = np.polyfit(src, unwrapped[src], 1)
            unwrapped[seg] = np.polyval(coef, seg)
        else:
            unwrapped[seg] = unwrapped[src[0]]
    lengths = bad_e - bad_s
    return PedalAngle(unwrapped, ~good, int(bad_s.size),
                      int(lengths.max()) if lengths.size else 0)


def prepare_pedal(beta_deg: np.ndarray, gap_deg: float, fs: float, mains_hz: float) -> PedalAngle:
    """The pedal-to-crank angle gap filled, then its mains hum measured and notched out.

    The notch acts on the continuous angle: on the raw signal it would ring at every wrap and
    in the garbage.
    """
    p = fill_potentiometer_gap(beta_deg, gap_deg)
    # hum measured about the straight-line trend: the pedal-to-crank angle turns with the crank
    detrended = p.beta_deg - np.polyval(np.polyfit(np.arange(p.beta_deg.size), p.beta_deg, 1),
                                        np.arange(p.beta_deg.size))
    return replace(p, hum_deg=mains_amplitude(detrended, fs, mains_hz),
                   beta_deg=remove_mains(p.beta_deg, fs, mains_hz))


def absolute_pedal_deg(beta_deg: np.ndarray, crank_deg: np.ndarray) -> np.ndarray:
    """Absolute pedal angle (003 Fig. 4.4.4.1: positive inclined forward).

    The pedal-to-crank angle plus the crank angle, wrapped to [−180°, 180°).
    """
    return _wrap180(np.asarray(beta_deg) + np.asarray(crank_deg))
