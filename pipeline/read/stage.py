"""The reading stage: every trial read and calibrated; the inventory and the raw-signal previews.

Tables written:

* ``inventory`` — one row per trial of trials.csv: files, rates, durations, channels, Computer 1
  packet statistics, calibration R² per channel, saturated samples, read status and error.
* ``signal_previews`` — for the first readable trial of each subject × session, every calibrated
  channel decimated to at most :data:`PREVIEW_POINTS` points (long format), so that the report can
  draw raw signals while reading only ``processed/``.
* ``qa`` rows — read failures, calibration R² against the lab's floors, A/D saturation,
  recordings that look cut short (:mod:`.checks`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..io import RawFormatError
from ..qa import check, qa_rows, where, where_session
from ..runner import Context, carry_trial_columns
from .checks import STAGE, calibration_checks, duration_checks, saturation_checks

__all__ = ["PREVIEW_POINTS", "run"]

PREVIEW_POINTS = 1500


def _relative(ctx: Context, path) -> str:
    if path is None or (isinstance(path, float) and np.isnan(path)):
        return ""
    return path.relative_to(ctx.study.root.resolve()).as_posix()


def _preview(trial: pd.Series, recording, computer: str) -> pd.DataFrame:
    step = max(1, int(np.ceil(recording.n_samples / PREVIEW_POINTS)))
    time_s = recording.time_s[::step]
    parts = []
    for channel in recording.channels:
        parts.append(pd.DataFrame({
            "trial_id": trial["trial_id"], "subject": trial["subject"],
            "session": trial["session"], "computer": computer, "channel": channel,
            "unit": recording.units[channel], "time_s": time_s - recording.time_s[0],
            "value": recording.data[channel].to_numpy()[::step]}))
    return pd.concat(parts, ignore_index=True)


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    study = ctx.study
    rows, qa_list, previews = [], [], []
    previewed: set[tuple[str, str]] = set()
    checked_calibrations: set = set()
    for trial in ctx.iterate(study.trials, "Reading trials"):
        at = where(trial, STAGE)
        row = {"trial_id": trial["trial_id"], "subject": trial["subject"],
               "session": trial["session"], "trial": trial["trial"],
               "file": trial["file"], "file_c1": trial["file_c1"],
               "calibration": trial["calibration"]}
        if not trial["valid"]:
            message = "; ".join(p.message for p in study.trial_problems(trial["trial_id"]))
            row.update(read_status="invalid", error=message)
            qa_list.append(check(at, "trial_row", "fail", message=message))
            rows.append(row)
            continue
        try:
            recordings = ctx.recordings(trial)
        except RawFormatError as exc:
            path = exc.path.resolve()
            shown = _relative(ctx, path) if path.is_relative_to(study.root.resolve()) else exc.path
            message = str(exc).replace(str(exc.path), str(shown), 1)
            ctx.report_failure(trial["trial_id"], message)
            row.update(read_status="failed", error=message)
            qa_list.append(check(at, "read", "fail", message=message))
            rows.append(row)
            continue
        main = recordings["main"]
        row.update(read_status="ok", error="", rate_hz=main.rate_hz, n_samples=main.n_samples,
                   duration_s=main.duration_s, time0_s=float(main.time_s[0]),
                   channels=" ".join(main.channels),
                   units=" ".join(main.units[c] for c in main.channels),
                   saturated_samples=int(sum(main.saturated_samples().values())))
        c1 = recordings.get("c1")
        if c1 is not None:
            gaps_ms = np.diff(c1.time_s) * 1000.0
            row.update(c1_packets=c1.n_samples, c1_duration_s=c1.duration_s,
                       c1_time0_s=float(c1.time_s[0]),
                       c1_mean_interval_ms=float(gaps_ms.mean()) if gaps_ms.size else np.nan,
                       c1_max_interval_ms=float(gaps_ms.max()) if gaps_ms.size else np.nan)
        for rec in recordings.values():
            for channel, fit in rec.fits.items():
                row[f"r2_{channel}"] = fit.r_squared
        rows.append(row)
        qa_list.append(check(at, "read", "pass", message=""))
        calibration = ctx.calibration(trial["path_calibration"])
        if trial["path_calibration"] not in checked_calibrations:
            checked_calibrations.add(trial["path_calibration"])
            qa_list += calibration_checks(calibration, study.settings.qa, where_session(
                trial["subject"], trial["session"], STAGE))
        qa_list += saturation_checks(main, at)
        key = (trial["subject"], trial["session"])
        if key not in previewed:
            previewed.add(key)
            previews.append(_preview(trial, main, "main"))
            if c1 is not None:
                previews.append(_preview(trial, c1, "c1"))

    inventory = pd.DataFrame(rows)
    r2_columns = sorted(c for c in inventory.columns if c.startswith("r2_"))
    head = [c for c in inventory.columns if not c.startswith("r2_")]
    inventory = inventory[head + r2_columns]
    for column in ("n_samples", "saturated_samples", "c1_packets"):
        if column in inventory:
            inventory[column] = inventory[column].astype("Int64")
    inventory = carry_trial_columns(inventory, study.trials)
    qa_list += duration_checks(inventory, study.settings.qa)
    preview = (pd.concat(previews, ignore_index=True) if previews else pd.DataFrame(
        columns=["trial_id", "subject", "session", "computer", "channel", "unit", "time_s",
                 "value"]))
    return {"inventory": inventory, "signal_previews": preview, "qa": qa_rows(qa_list)}

