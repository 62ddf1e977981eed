"""Pedal forces, crank torque, passive subtraction, power and firing angles (seed 003 §4.4.4).

Conventions (003 §4.4.4, Fig. 4.4.4.1 and its footnote 2): x forward, vertical force ``Fy``
positive **downwards**, crank angle φ from TDC in the direction of rotation, absolute pedal angle
positive when inclined forward. The left crank is at φ + 180°. The circular mean of the firing
angles is :func:`pipeline.signal.circular_mean_deg`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["angle_bins", "angle_difference_deg", "binned_mean", "burst_angles", "crank_torque",
           "pedal_forces", "per_revolution_means", "periodic_profile", "periodic_profiles",
           "revolution_window", "successive_difference_sd"]


def pedal_forces(shear_n, normal_n, pedal_abs_deg):
    """Horizontal and vertical (down-positive) pedal forces, Eq. 4.4.4.1–4.4.4.2.

    ::

        Fx = −F_norm·sin(pedang) + F_shear·cos(pedang)
        Fy =  F_norm·cos(pedang) + F_shear·sin(pedang)

    Parameters
    ----------
    shear_n : array_like
        Shear force in the pedal's plane [N].
    normal_n : array_like
        Force normal to the pedal [N].
    pedal_abs_deg : array_like
        Absolute pedal angle, positive inclined forward [deg].

    Returns
    -------
    fx : numpy.ndarray
        Horizontal force, forward positive [N].
    fy : numpy.ndarray
        Vertical force, downward positive [N].
    """
    p = np.deg2rad(pedal_abs_deg)
    sin_p, cos_p = np.sin(p), np.cos(p)
    fx = -np.asarray(normal_n) * sin_p + np.asarray(shear_n) * cos_p
    fy = np.asarray(normal_n) * cos_p + np.asarray(shear_n) * sin_p
    return fx, fy


def crank_torque(fx_n, fy_down_n, crank_deg, crank_m: float):
    """Crank torque, Eq. 4.2.3.9: ``torq = (f_px·cos q_c − f_py·sin q_c)·l_c``.

    Eq. 4.2.3.9 is written for the model's *upward*-positive vertical force (003 §4.2.3 footnote
    1), so with the measured downward-positive ``Fy`` it reads ``(Fx cos φ + Fy sin φ)·l_c``.
    Check: at φ = 90° the pedal is forward and moving down; a downward push (Fy > 0) gives
    positive, propulsive torque, which is what a quadriceps contraction in its firing window does.

    Parameters
    ----------
    fx_n : array_like
        Horizontal pedal force, forward positive [N].
    fy_down_n : array_like
        Vertical pedal force, downward positive [N].
    crank_deg : array_like
        Crank angle φ of this pedal's crank from TDC [deg].
    crank_m : float
        Crank length ``l_c`` [m].

    Returns
    -------
    numpy.ndarray
        Crank torque, propulsive positive [N·m].
    """
    phi = np.deg2rad(crank_deg)
    fy_up = -np.asarray(fy_down_n)
    return (np.asarray(fx_n) * np.cos(phi) - fy_up * np.sin(phi)) * crank_m


def angle_bins(crank_deg, bin_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Crank-angle bin of each sample, bins centred on multiples of ``bin_deg``.

    Bin ``k`` is [k·w − w/2, k·w + w/2) modulo 360°.

    Parameters
    ----------
    crank_deg : array_like
        Crank angles, any range [deg].
    bin_deg : float
        Bin width ``w`` [deg]; 360 / w is rounded to a whole number of bins.

    Returns
    -------
    index : numpy.ndarray
        Bin index of each sample (int).
    centres_deg : numpy.ndarray
        Bin centres 0, w, …, 360 − w [deg].
    """
    nb = int(round(360.0 / bin_deg))
    b = np.floor(np.mod(np.asarray(crank_deg) + bin_deg / 2, 360.0) / bin_deg).astype(int) % nb
    return b, np.arange(nb) * bin_deg


def binned_mean(crank_deg, values: dict, bin_deg: float, mask=None) -> dict:
    """Mean of each array in ``values`` in crank-angle bins (:func:`angle_bins`).

    Parameters
    ----------
    crank_deg : array_like
        Crank angle of each sample [deg]; NaN samples are left out.
    values : dict
        Name → array, one value per sample (any unit).
    bin_deg : float
        Bin width [deg].
    mask : array_like of bool, optional
        Only these samples (default all finite ones).

    Returns
    -------
    dict
        ``angle_deg`` (bin centres [deg]), ``n_samples`` (count per bin, int) and, for each
        name of ``values``, its mean per bin (in its unit; NaN where a bin is empty).
    """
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


def periodic_profile(angle_deg, binned, crank_deg) -> np.ndarray:
    """A binned profile at given crank angles, by periodic linear interpolation.

    The interpolation runs over the non-empty bins only: the passive level "at each crank
    angle" (003 §4.4.4).

    Parameters
    ----------
    angle_deg : numpy.ndarray
        Bin centres [deg] (:func:`binned_mean`'s ``angle_deg``).
    binned : numpy.ndarray
        The profile's value per bin (any unit; NaN where empty).
    crank_deg : array_like
        Crank angles to evaluate at, any range [deg].

    Returns
    -------
    numpy.ndarray
        The profile at each crank angle, in the unit of ``binned``; all NaN when fewer than two
        bins are filled.
    """
    return periodic_profiles(angle_deg, [binned], crank_deg)[0]


def periodic_profiles(angle_deg, binned: list, crank_deg) -> list[np.ndarray]:
    """:func:`periodic_profile` of several binned profiles at the same crank angles.

    ``np.interp(..., period=360)`` step by step, its preparation of the crank angles done once
    and of the bins once per set of filled bins: the same values as one call per profile.

    Parameters
    ----------
    angle_deg : numpy.ndarray
        Bin centres [deg].
    binned : list of numpy.ndarray
        The profiles' values per bin (any unit; NaN where empty).
    crank_deg : array_like
        Crank angles to evaluate at, any range [deg].

    Returns
    -------
    list of numpy.ndarray
        Each profile at each crank angle, as :func:`periodic_profile` gives it.
    """
    x = None
    prepared: dict[bytes, tuple] = {}
    out = []
    for values in binned:
        ok = np.isfinite(values)
        if ok.sum() < 2:
            out.append(np.full(np.shape(crank_deg), np.nan))
            continue
        if x is None:
            x = np.asarray(np.mod(crank_deg, 360.0), dtype=np.float64) % 360.0
        key = ok.tobytes()
        if key not in prepared:
            xp = np.asarray(angle_deg[ok], dtype=np.float64) % 360.0
            order = np.argsort(xp)
            xp = xp[order]
            prepared[key] = (np.concatenate((xp[-1:] - 360.0, xp, xp[0:1] + 360.0)), order)
        xp, order = prepared[key]
        fp = np.asarray(values[ok], dtype=np.float64)[order]
        out.append(np.interp(x, xp, np.concatenate((fp[-1:], fp, fp[0:1]))))
    return out


def revolution_window(crank_cum_deg, start_idx: int, n_revs: int) -> tuple[int, int] | None:
    """Samples of ``n_revs`` complete revolutions from the first TDC at or after a sample.

    Parameters
    ----------
    crank_cum_deg : array_like
        Cumulative crank angle [deg], NaN outside Computer 1's log.
    start_idx : int
        Sample from which the first TDC is searched.
    n_revs : int
        Complete revolutions wanted.

    Returns
    -------
    tuple of int or None
        ``(i0, i1)``: the window is samples ``[i0, i1)``; None when the recording ends (or the
        crank angle is missing) before the last revolution completes.
    """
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
    """Mean of ``values`` over each complete revolution of samples ``[i0, i1)``.

    The samples are equally spaced in time, so the mean over a revolution's samples is its time
    average.

    Parameters
    ----------
    crank_cum_deg : array_like
        Cumulative crank angle [deg].
    values : array_like
        One value per sample (any unit); NaN values are left out.
    i0, i1 : int
        The window (:func:`revolution_window`).

    Returns
    -------
    numpy.ndarray
        One mean per revolution, in the unit of ``values``.
    """
    c = np.asarray(crank_cum_deg, dtype=float)[i0:i1]
    v = np.asarray(values, dtype=float)[i0:i1]
    k = np.floor((c - c[0]) / 360.0 + 1e-9).astype(int)
    keep = (k >= 0) & np.isfinite(v)
    return np.bincount(k[keep], weights=v[keep]) / np.bincount(k[keep])


def successive_difference_sd(x) -> float:
    """SD of a series from its successive differences (von Neumann).

    ``√(Σ(x_{k+1} − x_k)² / 2(n − 1))``: a slow trend such as fatigue barely enters it.

    Parameters
    ----------
    x : array_like
        The series (any unit); NaN values are left out.

    Returns
    -------
    float
        The SD, in the unit of ``x``; NaN for fewer than 2 values.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan")
    return float(np.sqrt(np.sum(np.diff(x) ** 2) / (2.0 * (x.size - 1))))


def burst_angles(time_s, stim, crank_cum_deg, onset_set: float, offset_set: float):
    """Crank angles at Computer 1's stimulation switching packets (003 §4.4.4).

    Only switches the crank angle decided count: an onset whose previous packet was already
    inside the set window [onset, offset) was made by the stimulation period opening, an offset
    whose packet is still inside it by the period closing; both are left out (with the set angles
    unknown, the first onset and last offset are). A burst already on at the first packet has no
    onset in the log.

    Parameters
    ----------
    time_s : array_like
        Packet (or sample) times [s]; only their order matters.
    stim : array_like of bool
        The stimulation flag per packet.
    crank_cum_deg : array_like
        Cumulative crank angle per packet [deg].
    onset_set, offset_set : float
        The set firing angles [deg]; NaN when unknown.

    Returns
    -------
    on_deg : numpy.ndarray
        Crank angle of each counted onset, in [0, 360) [deg].
    off_deg : numpy.ndarray
        Crank angle of each counted offset, in [0, 360) [deg].
    n_bursts : int
        Stimulation bursts in the log (one already on at the first packet included).
    """
    s = np.asarray(stim, dtype=bool)
    cum = np.asarray(crank_cum_deg, dtype=float)
    rising = s[1:] & ~s[:-1]
    on = np.flatnonzero(rising) + 1
    off = np.flatnonzero(~s[1:] & s[:-1]) + 1

    def ang(k):                      # crank angle in [0, 360) at packets k
        return np.mod(cum[k], 360.0)
    if np.isfinite(onset_set) and np.isfinite(offset_set):
        width = (offset_set - onset_set) % 360.0
        on = on[~(np.mod(ang(on - 1) - onset_set, 360.0) < width)]
        off = off[~(np.mod(ang(off) - onset_set, 360.0) < width)]
    else:
        on, off = on[1:], off[:-1]
    return ang(on), ang(off), int(np.sum(rising) + (1 if s[0] else 0))


def angle_difference_deg(a, b):
    """Difference of angles ``a − b`` wrapped to [−180°, 180°).

    Parameters
    ----------
    a, b : array_like
        Angles [deg].

    Returns
    -------
    numpy.ndarray
        The wrapped difference [deg].
    """
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0
