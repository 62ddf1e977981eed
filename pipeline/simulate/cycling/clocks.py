"""Crank motion and the two clocks (003 §4.4.1, raw-formats §6): the true crank angle, packets."""

from __future__ import annotations

import math

import numpy as np

from .constants import PACKET_MAX_MS, PACKET_MEAN_MS, PACKET_MIN_MS, PACKET_SD_MS

__all__ = ["CRANK_FIELDS", "true_crank_angle_deg", "true_crank_velocity_dps", "c1_to_c2",
           "c2_to_c1", "c1_packet_times"]


CRANK_FIELDS = ("crank_t0_c1_s", "crank_theta0_deg", "crank_omega0_dps", "ripple2_frac",
                "ripple2_phase_deg", "ripple1_frac", "ripple1_phase_deg", "ripple1_start_c1_s",
                "ripple1_end_c1_s")


def _nominal_phase(row, t):
    return row["crank_theta0_deg"] + row["crank_omega0_dps"] * (np.asarray(t, dtype=float) - row["crank_t0_c1_s"])


def true_crank_angle_deg(truth_row, t_c1_s) -> np.ndarray:
    """The true cumulative crank angle (deg from TDC, not wrapped) at Computer 1 times ``t_c1_s``.

    ``truth_row`` is a ``cycling_trials`` row (or dict) with the :data:`CRANK_FIELDS`. With
    ``psi(t) = theta0 + omega0 (t − t0)`` and ``c(t) = clip(t, ripple1_start, ripple1_end)``::

        omega(t) = omega0 [1 + r2 cos(2 psi − p2) + r1·[start ≤ t ≤ end]·cos(psi − p1)]
        theta(t) = psi + (r2/2)(180/pi)[sin(2 psi − p2) − sin(2 theta0 − p2)]
                       + r1 (180/pi)[sin(psi(c(t)) − p1) − sin(psi(c(t0)) − p1)]

    so ``theta(t0) = theta0`` exactly. Wrap with ``% 360`` for the angle from TDC.
    """
    r = truth_row
    psi = _nominal_phase(r, t_c1_s)
    k = 180.0 / math.pi
    p2, p1 = math.radians(r["ripple2_phase_deg"]), math.radians(r["ripple1_phase_deg"])
    th0 = math.radians(r["crank_theta0_deg"])
    out = psi + 0.5 * r["ripple2_frac"] * k * (np.sin(2 * np.deg2rad(psi) - p2) - math.sin(2 * th0 - p2))
    if r["ripple1_frac"]:
        lo, hi = r["ripple1_start_c1_s"], r["ripple1_end_c1_s"]
        pc = np.deg2rad(_nominal_phase(r, np.clip(t_c1_s, lo, hi)))
        pc0 = math.radians(float(_nominal_phase(r, np.clip(r["crank_t0_c1_s"], lo, hi))))
        out = out + r["ripple1_frac"] * k * (np.sin(pc - p1) - math.sin(pc0 - p1))
    return out


def true_crank_velocity_dps(truth_row, t_c1_s) -> np.ndarray:
    """The true crank angular velocity (deg/s) at Computer 1 times (derivative of the angle)."""
    r = truth_row
    t = np.asarray(t_c1_s, dtype=float)
    psi = np.deg2rad(_nominal_phase(r, t))
    rel = 1.0 + r["ripple2_frac"] * np.cos(2 * psi - math.radians(r["ripple2_phase_deg"]))
    if r["ripple1_frac"]:
        inside = (t >= r["ripple1_start_c1_s"]) & (t <= r["ripple1_end_c1_s"])
        rel = rel + r["ripple1_frac"] * inside * np.cos(psi - math.radians(r["ripple1_phase_deg"]))
    return r["crank_omega0_dps"] * rel


def c1_to_c2(t_c1_s, session: dict):
    """Computer 2's clock at Computer 1 times: ``ref_c2 + (t_c1 − ref_c1)(1 + drift_ppm·1e-6)``."""
    return session["ref_c2_s"] + (np.asarray(t_c1_s, dtype=float) - session["ref_c1_s"]) * (
        1.0 + session["clock_drift_ppm"] * 1e-6)


def c2_to_c1(t_c2_s, session: dict):
    """Inverse of :func:`c1_to_c2`."""
    return session["ref_c1_s"] + (np.asarray(t_c2_s, dtype=float) - session["ref_c2_s"]) / (
        1.0 + session["clock_drift_ppm"] * 1e-6)


def c1_packet_times(rng: np.random.Generator, start_s: float, end_s: float,
                    drop_prob: float = 0.005, stall_at_s: float | None = None,
                    stall_ms: float = 150.0) -> tuple[np.ndarray, dict]:
    """Computer 1 packet reception times (s, exact multiples of 0.1 ms) in [start_s, end_s].

    Intervals ~ N(15.6, 2.6) ms clipped to [9, 26] ms (003 §4.4.1); each packet is lost with
    probability ``drop_prob``; if ``stall_at_s`` is given the first interval after it is lengthened
    by ``stall_ms``. Returns the times and ``{"dropped_s": times of the lost packets, "n_stalls"}``.
    """
    span_ms = (end_s - start_s) * 1e3
    n = int(span_ms / PACKET_MIN_MS) + 16
    gaps = np.clip(rng.normal(PACKET_MEAN_MS, PACKET_SD_MS, n), PACKET_MIN_MS, PACKET_MAX_MS)
    tenths = np.round(gaps * 10).astype(np.int64)
    t_tenths = int(round(start_s * 1e4)) + np.concatenate([[0], np.cumsum(tenths)])
    n_stalls = 0
    if stall_at_s is not None:
        k = int(np.searchsorted(t_tenths, stall_at_s * 1e4))
        if 0 < k < t_tenths.size:
            t_tenths[k:] += int(round(stall_ms * 10))
            n_stalls = 1
    t_tenths = t_tenths[t_tenths <= int(round(end_s * 1e4))]
    keep = rng.random(t_tenths.size) >= drop_prob
    keep[0] = True
    return t_tenths[keep] / 1e4, {"dropped_s": t_tenths[~keep] / 1e4, "n_stalls": n_stalls}
