"""Pedal forces, crank torque, passive subtraction, power and firing angles (seed 003 §4.4.4).

Conventions (003 §4.4.4, Fig. 4.4.4.1 and its footnote 2): x forward, vertical force ``Fy``
positive **downwards**, crank angle φ from TDC in the direction of rotation, absolute pedal angle
positive when inclined forward. The left crank is at φ + 180°.
"""

from __future__ import annotations

import numpy as np


def pedal_forces(shear_n, normal_n, pedal_abs_deg):
    """Horizontal and vertical (down-positive) pedal forces, Eq. 4.4.4.1–4.4.4.2::

        Fx = −F_norm·sin(pedang) + F_shear·cos(pedang)
        Fy =  F_norm·cos(pedang) + F_shear·sin(pedang)
    """
    p = np.deg2rad(pedal_abs_deg)
    fx = -np.asarray(normal_n) * np.sin(p) + np.asarray(shear_n) * np.cos(p)
    fy = np.asarray(normal_n) * np.cos(p) + np.asarray(shear_n) * np.sin(p)
    return fx, fy


def crank_torque(fx_n, fy_down_n, crank_deg, crank_m: float):
    """Crank torque (N·m), Eq. 4.2.3.9: ``torq = (f_px·cos q_c − f_py·sin q_c)·l_c``.

    Eq. 4.2.3.9 is written for the model's *upward*-positive vertical force (003 §4.2.3 footnote
    1), so with the measured downward-positive ``Fy`` it reads ``(Fx cos φ + Fy sin φ)·l_c``.
    Check: at φ = 90° the pedal is forward and moving down; a downward push (Fy > 0) gives
    positive, propulsive torque, which is what a quadriceps contraction in its firing window does.
    """
    phi = np.deg2rad(crank_deg)
    fy_up = -np.asarray(fy_down_n)
    return (np.asarray(fx_n) * np.cos(phi) - fy_up * np.sin(phi)) * crank_m


def angle_bins(crank_deg, bin_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Bin index of each sample (bins centred on multiples of ``bin_deg``: [a − w/2, a + w/2))
    and the bin centres 0, w, …, 360 − w."""
    nb = int(round(360.0 / bin_deg))
    b = np.floor(np.mod(np.asarray(crank_deg) + bin_deg / 2, 360.0) / bin_deg).astype(int) % nb
    return b, np.arange(nb) * bin_deg


def binned_mean(crank_deg, values: dict, bin_deg: float, mask=None) -> dict:
    """Mean of each array in ``values`` in crank-angle bins (NaN where a bin is empty), plus the
    bin centres ``angle_deg`` and counts ``n_samples``."""
    crank = np.asarray(crank_deg, dtype=float)
    ok = np.isfinite(crank) if mask is None else (np.asarray(mask) & np.isfinite(crank))
    b, centres = angle_bins(crank[ok], bin_deg)
    nb = centres.size
    count = np.bincount(b, minlength=nb).astype(float)
    out = {"angle_deg": centres, "n_samples": count.astype(int)}
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, v in values.items():
            out[name] = np.bincount(b, weights=np.asarray(v)[ok], minlength=nb) / count
    return out


def periodic_profile(profile: dict, crank_deg, name: str) -> np.ndarray:
    """A binned profile evaluated at crank angles by periodic linear interpolation over the
    non-empty bins (the passive level "at each crank angle", 003 §4.4.4)."""
    x = profile["angle_deg"]
    y = profile[name]
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(np.shape(crank_deg), np.nan)
    return np.interp(np.mod(crank_deg, 360.0), x[ok], y[ok], period=360.0)


def revolution_window(crank_cum_deg, start_idx: int, n_revs: int) -> tuple[int, int] | None:
    """Samples ``[i0, i1)`` of ``n_revs`` complete revolutions starting at the first TDC at or
    after sample ``start_idx`` (``crank_cum_deg`` cumulative, NaN outside Computer 1's log)."""
    c = np.asarray(crank_cum_deg, dtype=float)
    n = c.size
    finite = np.isfinite(c)
    if start_idx >= n or not finite[start_idx:].any():
        return None
    i = start_idx + int(np.argmax(finite[start_idx:]))
    first_tdc = np.ceil(c[i] / 360.0) * 360.0
    target = first_tdc + 360.0 * n_revs
    cc = np.where(finite, c, -np.inf)
    i0 = int(np.searchsorted(np.maximum.accumulate(cc), first_tdc))
    i1 = int(np.searchsorted(np.maximum.accumulate(cc), target))
    if i1 >= n or not finite[i0:i1 + 1].all():
        return None
    return i0, i1


def per_revolution_means(crank_cum_deg, values, i0: int, i1: int) -> np.ndarray:
    """Mean of ``values`` over each complete revolution of samples ``[i0, i1)`` (equally spaced
    samples, so the mean over a revolution's samples is its time average)."""
    c = np.asarray(crank_cum_deg, dtype=float)[i0:i1]
    v = np.asarray(values, dtype=float)[i0:i1]
    k = np.floor((c - c[0]) / 360.0 + 1e-9).astype(int)
    keep = (k >= 0) & np.isfinite(v)
    return np.bincount(k[keep], weights=v[keep]) / np.bincount(k[keep])


def successive_difference_sd(x) -> float:
    """The SD of a series from its successive differences, ``√(Σ(x_{k+1} − x_k)² / 2(n − 1))``
    (von Neumann): a slow trend such as fatigue barely enters it. NaN for fewer than 2 values."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan")
    return float(np.sqrt(np.sum(np.diff(x) ** 2) / (2.0 * (x.size - 1))))


def burst_angles(time_s, stim, crank_cum_deg, onset_set: float, offset_set: float):
    """Crank angles (deg from TDC) at Computer 1's stimulation switching packets (003 §4.4.4).

    Only switches the crank angle decided count: an onset whose previous packet was already
    inside the set window [onset, offset) was made by the stimulation period opening, an offset
    whose packet is still inside it by the period closing; both are left out (with the set angles
    unknown, the first onset and last offset are). A burst already on at the first packet has no
    onset in the log. Returns ``(on_deg, off_deg, n_bursts)``.
    """
    s = np.asarray(stim, dtype=bool)
    ang = np.mod(np.asarray(crank_cum_deg, dtype=float), 360.0)
    on = np.flatnonzero(s[1:] & ~s[:-1]) + 1
    off = np.flatnonzero(~s[1:] & s[:-1]) + 1
    if np.isfinite(onset_set) and np.isfinite(offset_set):
        width = (offset_set - onset_set) % 360.0

        def inside(a):
            return np.mod(a - onset_set, 360.0) < width
        on = on[~inside(ang[on - 1])]
        off = off[~inside(ang[off])]
    else:
        on, off = on[1:], off[:-1]
    return ang[on], ang[off], int(np.sum(s[1:] & ~s[:-1]) + (1 if s[0] else 0))


def circular_mean_deg(x) -> float:
    x = np.deg2rad(np.asarray(x, dtype=float))
    if x.size == 0:
        return float("nan")
    return float(np.rad2deg(np.arctan2(np.sin(x).mean(), np.cos(x).mean())) % 360.0)


def angle_difference_deg(a, b):
    """a − b wrapped to (−180°, 180°]."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0
