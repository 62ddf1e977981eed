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

from dataclasses import dataclass

import numpy as np

from ..signal import mains_amplitude, remove_mains, runs


__all__ = ["FIT_SAMPLES", "SMOOTH_TOL_DEG", "PedalAngle", "absolute_pedal_deg",
           "fill_potentiometer_gap", "prepare_pedal", "prepare_pedals"]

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
    # good: in range and smooth on both sides, in runs of at least 3 (the file's first and last
    # samples need only their one neighbour)
    prev_ok = np.concatenate([[True], smooth])
    next_ok = np.concatenate([smooth, [True]])
    s, e = runs(in_range & prev_ok & next_ok)
    long = e - s >= 3                            # one or two runs a revolution
    edges = np.zeros(n + 1, dtype=int)
    edges[s[long]] += 1
    edges[e[long]] -= 1
    good = np.cumsum(edges[:n]) > 0
    if good.sum() < FIT_SAMPLES:
        raise ValueError("the pedal potentiometer signal has too few valid samples")
    gi = np.flatnonzero(good)
    unwrapped = np.full(n, np.nan)
    unwrapped[gi] = np.unwrap(b[gi], period=360.0)
    bad_s, bad_e = runs(~good)
    # each gap's source: the good samples before it (after it where the file starts in one)
    at = np.searchsorted(gi, np.where(bad_s > 0, bad_s, bad_e))
    lo = np.where(bad_s > 0, np.maximum(at - FIT_SAMPLES, 0), at)
    hi = np.where(bad_s > 0, at, np.minimum(at + FIT_SAMPLES, gi.size))
    sources = [gi[a:z] for a, z in zip(lo.tolist(), hi.tolist())]
    lines = _line_fits(sources, unwrapped)
    fitted = np.array([c is not None for c in lines], dtype=bool)
    for a, z, src in zip(bad_s[~fitted].tolist(), bad_e[~fitted].tolist(),
                         [s for s, c in zip(sources, lines) if c is None]):
        unwrapped[a:z] = unwrapped[src[0]]
    if fitted.any():
        # np.polyval of each gap's line over its samples, all gaps at once
        coef = np.array([c for c in lines if c is not None])
        length = (bad_e - bad_s)[fitted]
        seg = np.arange(length.sum()) - np.repeat(np.cumsum(length) - length, length) + \
            np.repeat(bad_s[fitted], length)
        unwrapped[seg] = ((np.zeros_like(seg) * seg + np.repeat(coef[:, 0], length)) * seg
                          + np.repeat(coef[:, 1], length))
    lengths = bad_e - bad_s
    return PedalAngle(unwrapped, ~good, int(bad_s.size),
                      int(lengths.max()) if lengths.size else 0)


def _line_fits(sources: list[np.ndarray], y: np.ndarray) -> list[np.ndarray | None]:
    """``np.polyfit(src, y[src], 1)`` for each ``src`` of two or more samples (None otherwise)."""
    return [np.polyfit(src, y[src], 1) if src.size >= 2 else None for src in sources]


def prepare_pedal(beta_deg: np.ndarray, gap_deg: float, fs: float, mains_hz: float) -> PedalAngle:
    """The pedal-to-crank angle gap filled, then its mains hum measured and notched out.

    The notch acts on the continuous angle: on the raw signal it would ring at every wrap and
    in the garbage.
    """
    return prepare_pedals([beta_deg], gap_deg, fs, mains_hz)[0]


def prepare_pedals(betas: list[np.ndarray], gap_deg: float, fs: float,
                   mains_hz: float) -> list[PedalAngle]:
    """:func:`prepare_pedal` of several pedals.

    Those of one length are notched together: the notch treats each row of a 2-D array as it
    treats one signal, so the result is the same.
    """
    filled = [fill_potentiometer_gap(b, gap_deg) for b in betas]
    hums = []
    for p in filled:
        # hum measured about the straight-line trend: the pedal-to-crank angle turns with the
        # crank
        k = np.arange(p.beta_deg.size)
        hums.append(mains_amplitude(p.beta_deg - np.polyval(np.polyfit(k, p.beta_deg, 1), k),
                                    fs, mains_hz))
    if len({p.beta_deg.shape for p in filled}) == 1:
        notched = list(remove_mains(np.stack([p.beta_deg for p in filled]), fs, mains_hz))
    else:
        notched = [remove_mains(p.beta_deg, fs, mains_hz) for p in filled]
    return [PedalAngle(beta, p.gap_mask, p.n_gaps, p.longest_gap_samples, hum)
            for p, beta, hum in zip(filled, notched, hums)]


def absolute_pedal_deg(beta_deg: np.ndarray, crank_deg: np.ndarray) -> np.ndarray:
    """Absolute pedal angle (003 Fig. 4.4.4.1: positive inclined forward).

    The pedal-to-crank angle plus the crank angle, wrapped to [−180°, 180°).
    """
    return _wrap180(np.asarray(beta_deg) + np.asarray(crank_deg))
