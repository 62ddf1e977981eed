"""The reading stage's quality checks: calibration R², A/D saturation, recordings cut short.

Each returns rows of the QA table (:mod:`pipeline.qa`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..io import Calibration, Recording
from ..qa import check, where
from ..study import QASettings

__all__ = ["R2_FLOORS", "SATURATION_EXEMPT", "calibration_checks", "duration_checks",
           "saturation_checks"]

STAGE = "read"

#: Calibrated channels whose R² the lab sets a floor for (raw-formats §3) → the QA setting.
R2_FLOORS = {"torque": "calibration_r2_biodex", "angle": "calibration_r2_biodex",
             "shear_r": "calibration_r2_pedal", "normal_r": "calibration_r2_pedal",
             "shear_l": "calibration_r2_pedal", "normal_l": "calibration_r2_pedal"}


def calibration_checks(calibration: Calibration, settings: QASettings, at: dict) -> list[dict]:
    """R² of each calibration line held against the lab's expectation."""
    rows = []
    for channel, fit in calibration.fits.items():
        floor_key = R2_FLOORS.get(channel)
        if floor_key is None:
            continue
        floor = getattr(settings, floor_key)
        ok = fit.r_squared >= floor
        rows.append(check(at, f"calibration_r2_{channel}", "pass" if ok else "fail",
                          value=fit.r_squared, limit=floor, message="" if ok else (
                              f"{calibration.source.name}: {channel} calibration R² "
                              f"{fit.r_squared:.5f} is below the expected {floor} "
                              f"(qa.{floor_key})")))
    return rows


#: The pedal potentiometers lose the signal once a revolution and read garbage, often a rail, while
#: the wiper returns (raw-formats §2): counts at the limits there are not clipping.
SATURATION_EXEMPT = {"pedal_r", "pedal_l"}


def saturation_checks(recording: Recording, at: dict) -> list[dict]:
    """Channels whose A/D counts hit the converter's limits (clipped signal)."""
    rows = []
    for channel, n in recording.saturated_samples().items():
        if n and channel not in SATURATION_EXEMPT:
            rows.append(check(at, f"saturation_{channel}", "warn", value=float(n), limit=0.0,
                              message=f"{recording.source.name}: {n} samples of '{channel}' at "
                                      f"the A/D limits (0 or {recording.adc_max_count}): clipped"))
    return rows


def duration_checks(inventory: pd.DataFrame, settings: QASettings) -> list[dict]:
    """Recordings that look cut short. A file truncated at a line boundary (or gzip-compressed
    after it was cut) reads as a valid, shorter recording, so lengths are compared: the two
    computers of a cycling trial with each other, and every recording with the median of the
    like trials (same ``active`` and ``velocity_dps``) of its subject and session
    (``qa.min_duration_fraction``)."""
    rows = []
    ok = inventory[inventory["read_status"] == "ok"]
    if "c1_duration_s" in ok:
        gap = (ok["duration_s"] - ok["c1_duration_s"]).abs()   # NaN (no log) never exceeds
        for (_, r), g in zip(ok.iterrows(), gap):
            if g > settings.max_computer_mismatch_s:
                shorter = "Computer 2's recording" if r["duration_s"] < r["c1_duration_s"] \
                    else "Computer 1's log"
                rows.append(check(
                    where(r, STAGE), "computer_length_mismatch", "warn", value=float(g),
                    limit=settings.max_computer_mismatch_s,
                    message=f"{shorter} is {g:.1f} s shorter than the other computer's "
                            f"({r['duration_s']:.1f} s vs {r['c1_duration_s']:.1f} s): "
                            "a file may be cut short"))
    # not by angle: isometric trials at each angle last as long, and one per angle is too few
    like = [c for c in ("subject", "session", "active", "velocity_dps") if c in ok]
    if "duration_s" in ok and len(ok):
        # empty angle/velocity (cycling, moving trials) is a value of its own, not a dropped group
        keyed = ok.assign(**{c: ok[c].astype(str).fillna("") for c in like})
        for _, g in keyed.groupby(like, sort=False, dropna=False):
            if len(g) < 3:
                continue
            median = float(np.median(g["duration_s"]))
            short = g[g["duration_s"] < settings.min_duration_fraction * median]
            for _, r in short.iterrows():
                rows.append(check(
                    where(r, STAGE), "short_recording", "warn", value=float(r["duration_s"]),
                    limit=settings.min_duration_fraction * median,
                    message=f"{r['duration_s']:.1f} s long, under "
                            f"{settings.min_duration_fraction:g} × the {median:.1f} s median "
                            "of the subject-session's like trials: cut short?"))
    return rows
