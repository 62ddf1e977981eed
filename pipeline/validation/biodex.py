"""``nmes validate`` for the Biodex stage: processed tables against the simulator's truth.

Reads ``processed/<study>/biodex_*`` and ``truth/biodex_*`` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..tables import read_table
from .rows import KEYS, error_row, missing_stage_row, set_row

__all__ = ["match_contractions", "validate_biodex"]


def match_contractions(found: pd.DataFrame, truth: pd.DataFrame,
                       tolerance_s: float = 0.1) -> pd.DataFrame:
    """Each found contraction paired with the true one whose stimulation began nearest in time.

    Numbering alone would pair wrongly where a file starts mid-train: the simulator counts that
    train, the pipeline cannot see its onset.
    """
    truth = truth[truth["stim_on_s"].notna()].astype({"trial": int})
    found = found.astype({"trial": int})
    truth = truth.assign(stim_on_s_true=truth["stim_on_s"]).drop(columns=["contraction"])
    paired = pd.merge_asof(found.sort_values("stim_on_s"), truth.sort_values("stim_on_s"),
                           on="stim_on_s", by=KEYS, direction="nearest", tolerance=tolerance_s,
                           suffixes=("", "_true"))
    return paired[paired["stim_on_s_true"].notna()].reset_index(drop=True)


def validate_biodex(processed: Path, truth_dir: Path) -> list[dict]:
    """The Biodex stage's rows: timing, torques, current, weight, exclusions and spikes, each
    against ``truth/``."""
    contractions = read_table(processed, "biodex_contractions")
    trials = read_table(processed, "biodex_trials")
    weight = read_table(processed, "biodex_weight")
    if not (truth_dir / "biodex_contractions.parquet").is_file():
        return []
    if contractions is None:
        return [missing_stage_row("biodex")]
    truth = pd.read_parquet(truth_dir / "biodex_contractions.parquet")
    truth_trials = pd.read_parquet(truth_dir / "biodex_trials.parquet")
    truth_weight = pd.read_parquet(truth_dir / "biodex_weight.parquet")
    poor = _poorly_calibrated(truth_dir)
    c = match_contractions(contractions, truth)
    iso = c[(c["velocity_dps"].fillna(0) == 0)]
    dyn = c[c["velocity_dps"].fillna(0) > 0].astype(
        {"lead_ge_300ms": bool, "lead_ge_100ms": bool, "stim_on_through_window": bool})
    rows = _timing_rows(iso)
    rows += _torque_rows(iso, dyn, poor)
    rows.append(error_row("current_ma", "mA", c["current_ma"], c["current_ma_true"]))
    rows += _isokinetic_rows(dyn, poor)
    if weight is not None:
        rows += _weight_rows(weight, truth_weight, poor)
    if trials is not None:
        rows += _trial_rows(trials, truth_trials, truth_dir / "biodex_spikes.parquet")
    late = set(map(tuple, dyn.loc[~dyn["lead_ge_300ms"] | ~dyn["stim_on_through_window"],
                                  KEYS + ["contraction"]].values.tolist()))
    flagged = set(map(tuple, dyn.loc[dyn["contraction_flags"].str.contains(
        "began|not on through"), KEYS + ["contraction"]].values.tolist()))
    rows.append(set_row("isokinetic contractions too late for the reference", flagged, late, True))
    return rows


def _poorly_calibrated(truth_dir: Path) -> set:
    """The (subject, session) pairs whose torque calibration the simulator made poor."""
    calibration = truth_dir / "biodex_calibration.parquet"
    if not calibration.is_file():
        return set()
    cal = pd.read_parquet(calibration)
    return set(map(tuple, cal.loc[cal["poor_calibration"], ["subject", "session"]].values))


def _timing_rows(iso: pd.DataFrame) -> list[dict]:
    rows = [error_row("stim_on_s", "ms", iso["stim_on_s"] * 1000, iso["stim_on_s_true"] * 1000)]
    for q, unit, scale in (("stim_off_s", "ms", 1000),
                           ("time_torque_on_s", "ms", 1000),
                           ("time_torque_declined_s", "ms", 1000),
                           ("time_up50_s", "ms", 1000), ("time_up95_s", "ms", 1000),
                           ("time_down50_s", "ms", 1000), ("time_down95_s", "ms", 1000)):
        rows.append(error_row(q, unit, iso[q] * scale, iso[f"{q}_true"] * scale))
    delay_limits = {"median_abs": 1.0, "p95_abs": 2.0}          # issue 3
    rows.append(error_row("rise_delay_ms", "ms", iso["rise_delay_ms"],
                          1000 * (iso["time_torque_on_s_true"] - iso["stim_on_s_true"]),
                          delay_limits))
    rows.append(error_row("fall_delay_ms", "ms", iso["fall_delay_ms"],
                          1000 * (iso["time_torque_declined_s_true"] - iso["stim_off_s_true"]),
                          delay_limits))
    return rows


def _torque_rows(iso: pd.DataFrame, dyn: pd.DataFrame, poor: set) -> list[dict]:
    good = ~pd.Series([(s, t) in poor for s, t in zip(iso["subject"], iso["session"])],
                      index=iso.index, dtype=bool)
    rows = [error_row("active_torque_nm (isometric, well-calibrated sessions)", "N·m",
                      iso.loc[good, "active_torque_nm"], iso.loc[good, "active_torque_nm_true"],
                      {"max_abs": 0.1})]
    if (~good).any():
        rows.append(error_row("active_torque_nm (isometric, poorly calibrated sessions)", "N·m",
                              iso.loc[~good, "active_torque_nm"],
                              iso.loc[~good, "active_torque_nm_true"]))
    rows.append(error_row("net_torque_nm (isometric)", "N·m", iso["net_torque_nm"],
                          iso["net_torque_nm_true"]))
    return rows


def _isokinetic_rows(dyn: pd.DataFrame, poor: set) -> list[dict]:
    both = dyn["included"] & dyn["stim_on_through_window"] & dyn["lead_ge_300ms"]
    dyn_good = both & ~pd.Series([(s, t) in poor for s, t in zip(dyn["subject"], dyn["session"])],
                                 index=dyn.index, dtype=bool)
    return [error_row("net_torque_60_nm (isokinetic, well-calibrated sessions)", "N·m",
                      dyn.loc[dyn_good, "net_torque_nm"], dyn.loc[dyn_good, "net_torque_60_nm"])]


def _weight_rows(weight: pd.DataFrame, truth_weight: pd.DataFrame, poor: set) -> list[dict]:
    rows = []
    w = weight.merge(truth_weight, on="subject", suffixes=("", "_true"))
    poor_fit = w["subject"].map(lambda subj: (subj, "isokinetic") in poor)
    for label, part in (("", w[~poor_fit]), (", poorly calibrated session", w[poor_fit])):
        if len(part):
            for p in ("a", "b"):
                true = part[f"weight_{p}_nm_true"]
                rows.append(error_row(f"weight_{p}_nm{label}", "%",
                                      100 * (part[f"weight_{p}_nm"] - true) / true.abs(), 0,
                                      None if label else {"max_abs": 2.0}))
    return rows


def _trial_rows(trials: pd.DataFrame, truth_trials: pd.DataFrame, spikes_file: Path):
    tt = truth_trials[truth_trials["active"] == 1]
    found = set(map(tuple, trials.loc[trials["current_excluded"] & (trials["active"] == 1),
                                      KEYS].astype({"trial": int}).values.tolist()))
    expected = set(map(tuple, tt.loc[tt["beyond_limit"], KEYS].values.tolist()))
    rows = [set_row("trials excluded for current deviation", found, expected, True)]
    t = trials.astype({"trial": int}).merge(truth_trials, on=KEYS, suffixes=("", "_true"))
    rows.append(error_row("current_deviation_pct", "%", t["current_deviation_pct"],
                          t["current_deviation_pct_true"]))
    if spikes_file.is_file() and "torque_spikes" in trials.columns:
        true_spikes = pd.read_parquet(spikes_file).groupby(KEYS).size()
        n_true = t.set_index(KEYS).index.map(lambda k: int(true_spikes.get(k, 0)))
        rows.append(set_row("trials with a torque spike",
                            set(t.loc[t["torque_spikes"] > 0, "trial_id"]),
                            set(t.loc[np.asarray(n_true) > 0, "trial_id"]), True))
        rows.append(error_row("torque spikes per trial", "samples", t["torque_spikes"],
                              np.asarray(n_true)))
    return rows
