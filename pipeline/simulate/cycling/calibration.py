"""The cycling days' transducers and calibration tables (raw-formats §3; 003 §4.4.1)."""

from __future__ import annotations

import math

import numpy as np

from ..common import CalibrationTable, Transducer
from .constants import (CRANK_DEG_PER_COUNT, MOTOR_CURRENT_TRANSDUCER, POT_GAP_DEG,
                        VELOCITY_TRANSDUCER, G)

__all__ = ["POOR_CALIBRATION", "FORCE_KNOWNS_N", "PEDAL_KNOWNS_DEG", "session_transducers"]


POOR_CALIBRATION = {"subject_index": 1, "session": "cycling3", "channel": "normal_r", "r2": 0.97}


FORCE_KNOWNS_N = [0.0, 2 * G, 5 * G, 10 * G, 15 * G, 20 * G]   # calibration weights, kg × g
PEDAL_KNOWNS_DEG = [45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]


def session_transducers(rng, poor: str | None):
    """Pedal force and potentiometer transducers of one day, plus the calibration table."""
    trans, pots = {}, {}
    table = CalibrationTable()
    r2 = {}
    for side in ("r", "l"):
        for kind, slope in (("shear", 80.0), ("normal", 120.0)):
            ch = f"{kind}_{side}"
            sl = slope * rng.uniform(0.98, 1.02)
            trans[ch] = Transducer(slope=sl, intercept=-sl * rng.uniform(-0.4, 0.4))
            target = POOR_CALIBRATION["r2"] if ch == poor else None
            r2[ch] = _add_calibration(table, ch, trans[ch], FORCE_KNOWNS_N, rng, 0.002, target)
        v_lo, v_hi = rng.uniform(0.2, 0.4), rng.uniform(9.0, 9.4)
        pots[side] = (v_lo, v_hi)
        sl = -(360.0 - POT_GAP_DEG) / (v_hi - v_lo)
        pot = Transducer(slope=sl, intercept=POT_GAP_DEG - sl * v_hi)
        trans[f"pedal_{side}"] = pot
        r2[f"pedal_{side}"] = _add_calibration(table, f"pedal_{side}", pot, PEDAL_KNOWNS_DEG, rng, 0.003, None)
    for k in (0.0, 90.0, 180.0, 270.0):            # digital: exact counts (spirit level at each)
        table.add_row("crank", k, k / CRANK_DEG_PER_COUNT)
    for k in (20.0, 35.0, 50.0, 65.0):
        table.add_row("velocity", k, float(np.round(VELOCITY_TRANSDUCER.to_reading(k))))
    for k in (0.0, 1.0, 2.0, 3.0):
        table.add_row("motor_current", k, round(float(MOTOR_CURRENT_TRANSDUCER.to_reading(k)) + rng.normal(0, 0.3), 1))
    return trans, pots, table, r2


def _add_calibration(table: CalibrationTable, channel: str, tr: Transducer, knowns, rng,
                     noise_v: float, target_r2: float | None, decimals: int = 4) -> float:
    """Calibration rows with reading noise; with ``target_r2`` the residuals (orthogonal to the
    line) are scaled so the least-squares R² of the written rows is that value. Returns R²."""
    k = np.asarray(knowns, dtype=float)
    ideal = tr.to_reading(k)
    e = rng.normal(0.0, noise_v, k.size)
    if target_r2 is not None:
        X = np.c_[np.ones_like(k), k]
        e = e - X @ np.linalg.lstsq(X, e, rcond=None)[0]
        ssr = np.sum((ideal - ideal.mean()) ** 2)
        e *= math.sqrt(ssr * (1 - target_r2) / target_r2 / np.sum(e**2))
    readings = np.round(ideal + e, decimals)
    for kn, rd in zip(k, readings):
        table.add_row(channel, float(kn), float(rd))
    return float(np.corrcoef(k, readings)[0, 1] ** 2)
