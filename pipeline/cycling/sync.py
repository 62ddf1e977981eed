"""Two-computer synchronisation on the ergometer's 320° switch (seed 003 §4.4.4, beyond it: drift).

Computer 1 (the MOTOmed log) and Computer 2 (the 250 Hz pedal A/D) run unsynchronised clocks. The
thesis matched "the time of each crank angle reaching 320 deg on Computer 1" to "the time when the
ergometer switch changed from 5 to 0 V on Computer 2", adjusting Computer 2's first-sample time to
minimise the sum of squared differences (§4.4.4). Here:

* Computer 1's crossings of the switch angle are interpolated between packets (an inverse cubic
  spline of time against cumulative angle), not taken at the nearest packet; crossings inside a
  stall (a packet gap longer than ``cycling.max_packet_gap_ms``) are not used.
* Computer 2's switch edges are located to a fraction of a sample (:func:`~pipeline.signal.edge_times`).
* The model is ``t_c2 = t_c1 + offset + drift·(t_c1 − t_ref)``; for a given drift the offset is the
  least-squares (mean) difference over the paired crossings. Pairs are nearest neighbours within
  ``cycling.sync_tolerance_ms``, one edge per crossing, so a missing or spurious edge simply goes
  unpaired.
* The switch fixes the offset only modulo one revolution. Every whole-revolution alternative is
  kept and resolved by the stimulation flag, recorded by both computers (:func:`stim_mismatch`):
  the bursts that the stimulation period's opening and closing cut differ between revolutions.
  Where the flag cannot tell (no stimulation, or stimulation through the whole recording) the
  session's other trials resolve it (offsets drift by only milliseconds over a session), and
  failing that the alternative whose recording spans best overlap, flagged as a warning.
* The drift (tens of ppm: a fraction of a millisecond within one trial) is estimated per session
  as the slope of the trials' offsets against time, with its standard error, and applied.

The functions take the numbers they need as keyword arguments (the ``cycling.*`` settings named in
each); the stage reads them from the study's settings (:func:`.alignment.start_trial`,
:func:`.stage.analyse_session`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from typing import TYPE_CHECKING

import numpy as np

from ..signal import edge_times, level_crossing_times, unwrap_deg

if TYPE_CHECKING:
    from scipy.interpolate import CubicSpline

__all__ = ["STIM_GROUPS", "Alignment", "C1Crank", "DriftFit", "SyncError", "alignments",
           "c1_switch_crossings", "c2_switch_edges", "c2_to_c1", "fit_drift", "nearest_option",
           "prepare_c1", "refit_offset", "resolve_by_overlap", "resolve_by_stim", "score_by_stim",
           "stim_mismatch"]

#: Computer 1's stimulation-flag columns and the muscle group each switches.
STIM_GROUPS = {"stim_q": "quadriceps", "stim_h": "hamstrings", "stim_g": "gluteals"}


class SyncError(Exception):
    """A trial that cannot be synchronised; the message says why."""


@dataclass(frozen=True)
class C1Crank:
    """Computer 1's crank on its own clock: calibrated, cumulative, with the packet statistics.

    Attributes
    ----------
    time_s : numpy.ndarray
        Packet times on Computer 1's clock [s], strictly increasing; shape (n,).
    angle_deg : numpy.ndarray
        Cumulative crank angle (no reset at TDC) [deg]; shape (n,).
    velocity_dps : numpy.ndarray
        The ergometer's velocity channel [deg/s]; shape (n,).
    stim : numpy.ndarray
        Any muscle group's stimulation flag on (bool); shape (n,).
    group_flags : dict
        Each stimulation column of :data:`STIM_GROUPS` present → its flag (bool array).
    gap_ms : numpy.ndarray
        Interval before each packet [ms] (the first: 0); shape (n,).
    median_interval_ms : float
        Median packet interval [ms].
    n_dropped : int
        Packets dropped (outside stalls).
    n_stalls : int
        Intervals longer than ``cycling.max_packet_gap_ms``.
    max_gap_ms : float
        Longest packet interval [ms].
    stall_spans_s : list of tuple of float
        (start, end) of each stall on Computer 1's clock [s].
    angle_spline : scipy.interpolate.CubicSpline
        Cubic spline of ``angle_deg`` against ``time_s``.
    velocity_spline : scipy.interpolate.CubicSpline
        Cubic spline of ``velocity_dps`` against ``time_s``.
    """

    time_s: np.ndarray
    angle_deg: np.ndarray
    velocity_dps: np.ndarray
    stim: np.ndarray
    group_flags: dict
    gap_ms: np.ndarray
    median_interval_ms: float
    n_dropped: int
    n_stalls: int
    max_gap_ms: float
    stall_spans_s: list
    angle_spline: CubicSpline = field(repr=False)
    velocity_spline: CubicSpline = field(repr=False)


def prepare_c1(rec, *, crank_count_centre: float, max_packet_gap_ms: float) -> C1Crank:
    """Cumulative crank angle and velocity from Computer 1's calibrated log (003 §4.4.4).

    Dropped packets are counted from intervals longer than 1.6× the median (each ≈ one median
    interval lost); stalls are intervals longer than ``max_packet_gap_ms``. A duplicated
    timestamp carries no new information and is dropped.

    Parameters
    ----------
    rec : pipeline.io.recording.Recording
        Computer 1's log with calibrated ``crank`` [deg] and ``velocity`` channels and optional
        stimulation flags (:data:`STIM_GROUPS`).
    crank_count_centre : float
        ``cycling.crank_count_centre``: fraction of one encoder count added to the angle (the
        encoder truncates; 0.5 gives the count's centre).
    max_packet_gap_ms : float
        ``cycling.max_packet_gap_ms``: a longer packet interval is a stall [ms].

    Returns
    -------
    C1Crank
        The crank on Computer 1's clock, with its packet statistics and splines.

    Raises
    ------
    SyncError
        The log lacks ``crank`` or ``velocity``, its crank is not calibrated to degrees, or it
        has fewer than 8 packets.
    """
    for ch in ("crank", "velocity"):
        if ch not in rec.channels:
            raise SyncError(f"Computer 1 log has no '{ch}' channel")
    if rec.units.get("crank") != "deg":
        raise SyncError("Computer 1's crank channel is not calibrated to degrees (no 'crank' "
                        "rows in the calibration table)")
    t = np.asarray(rec.time_s, dtype=float)
    if t.size < 8:
        raise SyncError(f"Computer 1 log has only {t.size} packets")
    keep = np.concatenate([[True], t[1:] > t[:-1]])   # a duplicated timestamp: no new information
    t = t[keep]
    angle = unwrap_deg(rec.data["crank"].to_numpy()[keep])
    fit = rec.fits.get("crank")
    if fit is not None:                        # the encoder truncates: centre of the count
        angle = angle + crank_count_centre * abs(fit.slope)
    rpm = rec.data["velocity"].to_numpy()[keep]
    velocity = rpm * 6.0 if rec.units.get("velocity") == "rpm" else np.gradient(angle, t)
    flags = {c: rec.data[c].to_numpy()[keep] > 0.5 for c in STIM_GROUPS if c in rec.channels}
    stim = np.zeros(t.size, dtype=bool)
    for f in flags.values():
        stim |= f
    gap = np.concatenate([[0.0], (t[1:] - t[:-1]) * 1e3])
    med = float(np.median(gap[1:]))
    long = gap > 1.6 * med
    stall = gap > max_packet_gap_ms
    n_dropped = int(np.sum(np.round(gap[long & ~stall] / med) - 1))
    stall_idx = np.flatnonzero(stall)
    from scipy.interpolate import CubicSpline     # slow to import: imported when a log is read
    return C1Crank(
        time_s=t, angle_deg=angle, velocity_dps=velocity, stim=stim, group_flags=flags,
        gap_ms=gap, median_interval_ms=med, n_dropped=n_dropped, n_stalls=int(stall.sum()),
        max_gap_ms=float(gap.max()), stall_spans_s=[(t[i - 1], t[i]) for i in stall_idx],
        angle_spline=CubicSpline(t, angle), velocity_spline=CubicSpline(t, velocity))


def c1_switch_crossings(c1: C1Crank, *, switch_angle_deg: float,
                        max_packet_gap_ms: float) -> tuple[np.ndarray, np.ndarray]:
    """Computer 1 times the crank passes the switch angle, and whether each is usable.

    A crossing is interpolated between packets (:func:`~pipeline.signal.level_crossing_times`);
    one whose packet interval is a stall is not usable for synchronisation.

    Parameters
    ----------
    c1 : C1Crank
        Computer 1's crank.
    switch_angle_deg : float
        ``cycling.switch_angle_deg``: the crank angle the ergometer's switch marks [deg].
    max_packet_gap_ms : float
        ``cycling.max_packet_gap_ms``: a longer packet interval is a stall [ms].

    Returns
    -------
    times : numpy.ndarray
        Crossing times on Computer 1's clock [s].
    usable : numpy.ndarray
        Bool per crossing: not inside a stall.
    """
    times, before = level_crossing_times(c1.time_s, c1.angle_deg, switch_angle_deg)
    usable = c1.gap_ms[np.minimum(before + 1, c1.gap_ms.size - 1)] <= max_packet_gap_ms
    return times, usable


def c2_switch_edges(time_s: np.ndarray, switch_v: np.ndarray, *, threshold_v: float,
                    falling: bool) -> np.ndarray:
    """Computer 2 times of the switch edge that marks the switch angle, to a fraction of a sample.

    Parameters
    ----------
    time_s : numpy.ndarray
        Computer 2 sample times [s]; shape (n,).
    switch_v : numpy.ndarray
        The ergometer switch channel [V]; shape (n,).
    threshold_v : float
        ``cycling.switch_threshold_v``: the logic threshold [V].
    falling : bool
        Whether the marking edge falls (``cycling.switch_edge = "falling"``) or rises.

    Returns
    -------
    numpy.ndarray
        Edge times on Computer 2's clock [s].
    """
    return edge_times(time_s, switch_v, threshold_v, falling=falling)


@dataclass(frozen=True)
class Alignment:
    """One whole-revolution alternative of a trial's offset.

    Attributes
    ----------
    offset_s : float
        ``t_c2 − t_c1`` at ``t_ref_s`` [s].
    t_ref_s : float
        Reference time of the drift term, on Computer 1's clock [s].
    pairs_c1 : numpy.ndarray
        Paired crossing times on Computer 1's clock [s].
    pairs_c2 : numpy.ndarray
        Paired edge times on Computer 2's clock [s].
    rms_ms : float
        RMS pairing residual [ms].
    max_ms : float
        Largest absolute pairing residual [ms].
    stim_mismatch : int
        Computer 2 samples whose stimulation state disagrees with Computer 1's (-1: not
        compared; :func:`score_by_stim`).
    """

    offset_s: float
    t_ref_s: float
    pairs_c1: np.ndarray
    pairs_c2: np.ndarray
    rms_ms: float = np.nan
    max_ms: float = np.nan
    stim_mismatch: int = -1

    @property
    def n_pairs(self) -> int:
        """Number of paired crossings and edges."""
        return int(self.pairs_c1.size)


def _pair(c1: np.ndarray, c2: np.ndarray, shifts: np.ndarray, tol: float):
    """Nearest-neighbour pairs of ``c1 + shift`` and ``c2`` within ``tol``, for each shift.

    One edge per crossing and one crossing per edge. Returns ``(row, i, j)``: the shift each
    pair belongs to (its index into ``shifts``), in order, and the pair's indices into ``c1``
    and ``c2``, each shift's pairs in increasing ``j``.
    """
    if c1.size == 0 or c2.size == 0:
        empty = np.empty(0, dtype=int)
        return empty, empty, empty
    pred = c1[None, :] + shifts[:, None]
    if c2.size > 1:
        j = np.minimum(np.maximum(np.searchsorted(c2, pred), 1), c2.size - 1)
        j -= np.abs(c2[j - 1] - pred) < np.abs(c2[j] - pred)       # the left one is nearer
    else:
        j = np.zeros(pred.shape, int)
    d = np.abs(c2[j] - pred)
    row, i = np.nonzero(d <= tol)
    j, d = j[row, i], d[row, i]
    # a spurious edge near a true one: keep, for each edge, its closest crossing only
    order = np.lexsort((d, j, row))
    ro, jo = row[order], j[order]
    first = np.empty(jo.size, dtype=bool)
    first[:1] = True
    first[1:] = (jo[1:] != jo[:-1]) | (ro[1:] != ro[:-1])
    sel = order[first]
    return row[sel], i[sel], j[sel]


def _row_starts(counts: np.ndarray) -> np.ndarray:
    """Index of each row's first value, values stored row after row ``counts[r]`` each."""
    starts = np.zeros(counts.size, dtype=int)
    np.cumsum(counts[:-1], out=starts[1:])
    return starts


def _row_medians(values: np.ndarray, row: np.ndarray, n_rows: int) -> np.ndarray:
    """``np.median`` of the values of each row (``row`` sorted; no NaN).

    The middle value, or the mean of the middle two; NaN for an empty row.
    """
    counts = np.bincount(row, minlength=n_rows)
    if values.size == 0:
        return np.full(n_rows, np.nan)
    s = values[np.lexsort((values, row))]
    mid = _row_starts(counts) + counts // 2
    hi = s[np.minimum(mid, s.size - 1)]
    lo = s[np.maximum(mid - 1, 0)]
    out = np.where(counts % 2 == 1, hi, (lo + hi) / 2)
    return np.where(counts > 0, out, np.nan)


def _row_means(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``np.mean`` of the values of each row (stored row after row, ``counts`` each).

    Each row's own sum, in numpy's order for it, over its count.
    """
    starts = _row_starts(counts)
    return np.array([np.add.reduce(values[a:a + n]) / n
                     for a, n in zip(starts.tolist(), counts.tolist())], dtype=float)


def _refine(c1d: np.ndarray, c2: np.ndarray, shifts: np.ndarray, tol: float, min_pairs: int):
    """Pairs and least-squares shift from each candidate of ``shifts``.

    Three rounds of pairing, outliers (beyond 4 robust SDs, at least 3 ms) dropped; a candidate
    left with fewer than ``min_pairs`` pairs is dropped. The candidates go through each round
    together; each one's least-squares shift is ``np.mean`` of its own differences
    (:func:`_row_means`). Returns ``(shift, counts, i, j)`` for the candidates kept, in their
    order: the shifts [s], their numbers of pairs, and the pairs' indices into ``c1d`` and ``c2``,
    candidate after candidate (each one's in increasing ``j``).
    """
    current = np.asarray(shifts, dtype=float).copy()
    i = j = np.empty(0, dtype=int)
    n_good = np.empty(0, dtype=int)
    for _ in range(3):
        if current.size == 0:
            break
        row, i, j = _pair(c1d, c2, current, tol)
        counts = np.bincount(row, minlength=current.size)
        res = c2[j] - c1d[i] - current[row]
        dev = np.abs(res - _row_medians(res, row, current.size)[row])
        mad = 1.4826 * _row_medians(dev, row, current.size)
        good = dev <= np.maximum(4 * mad, 3e-3)[row]
        n_good = np.bincount(row[good], minlength=current.size)
        keep = (counts >= min_pairs) & (n_good >= min_pairs)
        good &= keep[row]
        i, j, n_good = i[good], j[good], n_good[keep]
        current = _row_means(c2[j] - c1d[i], n_good)
    return current, n_good, i, j


def alignments(c1_times: np.ndarray, c2_edges: np.ndarray, *, tolerance_ms: float,
               min_pairs: int, drift: float = 0.0, t_ref: float | None = None) -> list[Alignment]:
    """Every whole-revolution alternative offset with at least ``min_pairs`` pairs.

    Candidate shifts are all edge − crossing differences, clustered within the tolerance; each
    cluster's median is refined by least squares (mean difference) over its pairs with outliers
    (beyond 4 robust SDs, at least 3 ms) dropped. An alternative reached from several clusters
    is kept once (the one with most pairs, then the smallest residual).

    Parameters
    ----------
    c1_times : numpy.ndarray
        Computer 1's usable switch-angle crossings [s].
    c2_edges : numpy.ndarray
        Computer 2's switch edges [s].
    tolerance_ms : float
        ``cycling.sync_tolerance_ms``: an edge pairs with a crossing within this [ms].
    min_pairs : int
        ``cycling.min_sync_pairs``: fewest pairs for an alternative.
    drift : float, default 0.0
        Clock drift applied to the crossings [s/s] (1 ppm = 1e-6).
    t_ref : float, optional
        Reference time of the drift [s] (Computer 1's clock); default the crossings' mean.

    Returns
    -------
    list of Alignment
        The alternatives in increasing offset, each with its pairs and residuals; empty when
        there are no crossings or no edges.
    """
    tol = tolerance_ms / 1e3
    c1 = np.sort(np.asarray(c1_times, dtype=float))
    c2 = np.sort(np.asarray(c2_edges, dtype=float))
    if c1.size == 0 or c2.size == 0:
        return []
    if t_ref is None:
        t_ref = float(np.mean(c1))
    c1d = c1 + drift * (c1 - t_ref)
    cand = (c2[None, :] - c1d[:, None]).ravel()
    cand = np.sort(cand)
    # cluster candidates closer than the tolerance; one representative (median) each: the
    # groups are sorted, so the median is the middle element or the mean of the middle two
    starts = np.concatenate([[0], np.flatnonzero(cand[1:] - cand[:-1] > tol) + 1])
    sizes = np.concatenate([starts[1:], [cand.size]]) - starts
    starts, sizes = starts[sizes >= min_pairs], sizes[sizes >= min_pairs]
    mid = starts + sizes // 2
    medians = np.where(sizes % 2 == 1, cand[mid], (cand[mid - 1] + cand[mid]) / 2)
    shifts, counts, i, j = _refine(c1d, c2, medians, tol, min_pairs)
    res = (c2[j] - c1d[i] - np.repeat(shifts, counts)) * 1e3
    rms = np.sqrt(_row_means(res**2, counts))
    starts = _row_starts(counts)
    largest = np.maximum.reduceat(np.abs(res), starts) if res.size else np.empty(0)
    p1, p2 = c1[i], c2[j]
    out = [Alignment(shift, t_ref, p1[a:a + n], p2[a:a + n], r, m)
           for shift, a, n, r, m in zip(shifts.tolist(), starts.tolist(), counts.tolist(),
                                        rms.tolist(), largest.tolist())]
    # the same alternative may be reached from several candidate groups
    unique: list[Alignment] = []
    for a in sorted(out, key=lambda a: (-a.n_pairs, a.rms_ms)):
        if all(abs(a.offset_s - u.offset_s) > tol for u in unique):
            unique.append(a)
    return sorted(unique, key=lambda a: a.offset_s)


def c2_to_c1(t_c2: np.ndarray, offset_s: float, drift: float, t_ref: float) -> np.ndarray:
    """Computer 1 time of Computer 2 times: the inverse of ``t_c2 = t_c1 + o + D·(t_c1 − t_ref)``.

    Parameters
    ----------
    t_c2 : numpy.ndarray
        Times on Computer 2's clock [s].
    offset_s : float
        The offset ``o`` [s].
    drift : float
        The drift ``D`` [s/s].
    t_ref : float
        Reference time of the drift, Computer 1's clock [s].

    Returns
    -------
    numpy.ndarray
        The same instants on Computer 1's clock [s].
    """
    return (np.asarray(t_c2, dtype=float) - offset_s + drift * t_ref) / (1.0 + drift)


def stim_mismatch(c1: C1Crank, t_c2: np.ndarray, stim_c2: np.ndarray, a: Alignment,
                  drift: float = 0.0) -> int:
    """Computer 2 samples whose stimulation state disagrees with Computer 1's under an alignment.

    Only samples inside Computer 1's log count; Computer 1's flag holds from its packet on.

    Parameters
    ----------
    c1 : C1Crank
        Computer 1's crank and stimulation flag.
    t_c2 : numpy.ndarray
        Computer 2 sample times [s].
    stim_c2 : numpy.ndarray
        Computer 2's stimulation flag (bool), one per sample.
    a : Alignment
        The alignment tested.
    drift : float, default 0.0
        Clock drift [s/s].

    Returns
    -------
    int
        Number of disagreeing samples.
    """
    t1 = c2_to_c1(t_c2, a.offset_s, drift, a.t_ref_s)
    inside = (t1 >= c1.time_s[0]) & (t1 <= c1.time_s[-1])
    k = np.searchsorted(c1.time_s, t1[inside], side="right") - 1
    return int(np.sum(c1.stim[np.clip(k, 0, None)] != stim_c2[inside]))


def score_by_stim(c1: C1Crank, t_c2: np.ndarray, stim_c2: np.ndarray,
                  options: list[Alignment]) -> list[Alignment]:
    """The alternatives, each with its stimulation mismatch (:func:`stim_mismatch`) filled in.

    Parameters
    ----------
    c1, t_c2, stim_c2
        As for :func:`stim_mismatch`.
    options : list of Alignment
        The alternatives (:func:`alignments`).

    Returns
    -------
    list of Alignment
        ``options`` in the same order with ``stim_mismatch`` set.
    """
    t_c2 = np.asarray(t_c2, dtype=float)
    stim_c2 = np.asarray(stim_c2, dtype=bool)
    if t_c2.size > 1 and not np.all(t_c2[1:] >= t_c2[:-1]):
        counts = [stim_mismatch(c1, t_c2, stim_c2, a) for a in options]
    else:
        # increasing Computer 2 times: the samples inside Computer 1's log are one index range,
        # and those under each run of one flag state on Computer 1 a sub-range of it, whose
        # disagreements the running count of Computer 2's flag gives
        change = np.flatnonzero(c1.stim[1:] != c1.stim[:-1]) + 1      # packets opening a run
        state = c1.stim[np.concatenate([[0], change])]
        at = np.concatenate([[c1.time_s[0]], c1.time_s[change], [c1.time_s[-1]]])
        n_on_before = np.concatenate([[0], np.cumsum(stim_c2)])
        bounds = np.empty((len(options), at.size), dtype=int)
        for k, a in enumerate(options):
            t1 = c2_to_c1(t_c2, a.offset_s, 0.0, a.t_ref_s)
            bounds[k] = np.searchsorted(t1, at, side="left")
            bounds[k, -1] = np.searchsorted(t1, at[-1], side="right")
        n_on, n_all = np.diff(n_on_before[bounds], axis=1), np.diff(bounds, axis=1)
        counts = np.sum(np.where(state, n_all - n_on, n_on), axis=1).tolist()
    return [Alignment(a.offset_s, a.t_ref_s, a.pairs_c1, a.pairs_c2, a.rms_ms, a.max_ms, n)
            for a, n in zip(options, counts)]


def resolve_by_stim(c1: C1Crank, options: list[Alignment]) -> Alignment | None:
    """The alternative the stimulation flag singles out, or None where it cannot tell.

    Correct alignment: disagreement only at transitions (≤ 1–2 samples each). A wrong revolution
    disagrees over whole bursts where the stimulation period opens or closes; it must be worse
    by at least 10 samples and 3 per transition, or the flag does not resolve the trial.

    Parameters
    ----------
    c1 : C1Crank
        Computer 1's crank and stimulation flag (its transitions set the margins).
    options : list of Alignment
        The alternatives, scored by :func:`score_by_stim`.

    Returns
    -------
    Alignment or None
        The resolved alternative; None with fewer than two alternatives, no stimulation
        transition on Computer 1, or no clear winner.
    """
    if len(options) <= 1:
        return None
    n_trans = int(np.sum(c1.stim[1:] != c1.stim[:-1]))
    if n_trans == 0:
        return None
    ranked = sorted(options, key=lambda a: a.stim_mismatch)
    best, second = ranked[0], ranked[1]
    if best.stim_mismatch <= 2 * n_trans + 5 and second.stim_mismatch - best.stim_mismatch >= max(10, 3 * n_trans):
        return best
    return None


def resolve_by_overlap(c1: C1Crank, t_c2: np.ndarray, options: list[Alignment]) -> Alignment | None:
    """The alternative whose mapped Computer 2 span starts and ends nearest Computer 1's.

    The two computers were started and stopped together, to within a fraction of a revolution.

    Parameters
    ----------
    c1 : C1Crank
        Computer 1's crank (its first and last packet times).
    t_c2 : numpy.ndarray
        Computer 2 sample times [s].
    options : list of Alignment
        The alternatives.

    Returns
    -------
    Alignment or None
        The alternative with the smallest summed start and end mismatch [s]; None without
        alternatives.
    """
    if not options:
        return None

    def cost(a):
        t1 = c2_to_c1(t_c2[[0, -1]], a.offset_s, 0.0, a.t_ref_s)
        return abs(t1[0] - c1.time_s[0]) + abs(t1[1] - c1.time_s[-1])
    return min(options, key=cost)


def nearest_option(options: list[Alignment], predicted_offset_s: float, t_ref_pred: float,
                   drift: float, limit_s: float) -> Alignment | None:
    """The alternative closest to a predicted offset (from the session's other trials).

    Parameters
    ----------
    options : list of Alignment
        The alternatives.
    predicted_offset_s : float
        Predicted offset at ``t_ref_pred`` [s].
    t_ref_pred : float
        Reference time of the prediction, Computer 1's clock [s].
    drift : float
        Drift of the prediction [s/s].
    limit_s : float
        Largest accepted distance from the prediction [s].

    Returns
    -------
    Alignment or None
        The closest alternative, or None if none lies within ``limit_s``.
    """
    if not options:
        return None
    best = min(options, key=lambda a: abs(a.offset_s - predicted_offset_s
                                          - drift * (a.t_ref_s - t_ref_pred)))
    err = abs(best.offset_s - predicted_offset_s - drift * (best.t_ref_s - t_ref_pred))
    return best if err <= limit_s else None


@dataclass(frozen=True)
class DriftFit:
    """A session's clock line ``offset = offset_s + D·(t − t_ref_s)``.

    Attributes
    ----------
    drift_ppm : float
        The drift ``D`` [ppm].
    se_ppm : float
        Its OLS standard error [ppm] (NaN from two trials).
    offset_s : float
        The offset at ``t_ref_s`` [s].
    t_ref_s : float
        Mean reference time of the trials used, Computer 1's clock [s].
    n_trials : int
        Trials in the fit.
    rms_ms : float
        RMS residual of the trials' offsets about the line [ms].
    used : numpy.ndarray
        Bool per input trial: in the fit.
    """

    drift_ppm: float
    se_ppm: float
    offset_s: float
    t_ref_s: float
    n_trials: int
    rms_ms: float
    used: np.ndarray


def fit_drift(t_ref_s: np.ndarray, offsets_s: np.ndarray, n_min: int,
              outlier_ms: float = 5.0) -> DriftFit | None:
    """Least-squares line ``offset = a + D·(t − t̄)`` over a session's trials: D is the clock drift.

    Trials more than ``outlier_ms`` off a first (Theil–Sen) line are left out. The SE is the OLS
    standard error of the slope.

    Parameters
    ----------
    t_ref_s : numpy.ndarray
        Each trial's reference time, Computer 1's clock [s].
    offsets_s : numpy.ndarray
        Each trial's offset at its reference time [s].
    n_min : int
        Fewest trials for a fit (``cycling.min_drift_trials``).
    outlier_ms : float, default 5.0
        Distance from the Theil–Sen line beyond which a trial is left out [ms].

    Returns
    -------
    DriftFit or None
        The line; None with fewer than ``n_min`` finite (or retained) trials or no spread in
        time.
    """
    t = np.asarray(t_ref_s, dtype=float)
    o = np.asarray(offsets_s, dtype=float)
    ok = np.isfinite(t) & np.isfinite(o)
    if ok.sum() < n_min:
        return None
    from scipy.stats import theilslopes           # slow to import: imported when a drift is fitted
    slope, icpt, _, _ = theilslopes(o[ok], t[ok])
    used = ok & (np.abs(o - (icpt + slope * t)) <= outlier_ms / 1e3)
    if used.sum() < n_min:
        return None
    tm = float(t[used].mean())
    x, y = t[used] - tm, o[used]
    sxx = float(np.sum(x**2))
    if sxx <= 0:
        return None
    b = float(np.sum(x * (y - y.mean())) / sxx)
    a = float(y.mean())
    res = y - a - b * x
    dof = used.sum() - 2
    se = float(np.sqrt(np.sum(res**2) / dof / sxx)) if dof > 0 else np.nan
    return DriftFit(b * 1e6, se * 1e6, a, tm, int(used.sum()),
                    float(np.sqrt(np.mean(res**2)) * 1e3), used)


def refit_offset(a: Alignment, drift: float) -> Alignment:
    """The alignment's offset re-estimated by least squares with the session's drift applied.

    Parameters
    ----------
    a : Alignment
        The trial's alignment (its pairs and reference time are kept).
    drift : float
        The session's drift [s/s].

    Returns
    -------
    Alignment
        Same pairs, new offset [s] and residuals [ms].
    """
    c1d = a.pairs_c1 + drift * (a.pairs_c1 - a.t_ref_s)
    offset = float(np.mean(a.pairs_c2 - c1d))
    res = (a.pairs_c2 - c1d - offset) * 1e3
    return Alignment(offset, a.t_ref_s, a.pairs_c1, a.pairs_c2, float(np.sqrt(np.mean(res**2))),
                     float(np.max(np.abs(res))), a.stim_mismatch)
