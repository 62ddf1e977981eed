"""``nmes validate``: a simulated study's processed tables against the simulator's truth.

Only this module reads ``truth/``. For each recovered quantity it reports the error
(processed − truth) as median and 95th percentile of the absolute error, the maximum, the signed
median (bias) and the number of pairs, plus exact-set agreement for exclusion decisions. Where an
issue states an acceptance limit for a quantity, the row carries it (``criterion``), whether it is
met (``pass``) and the share of pairs within it (``within_pct``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .tables import read_table

KEYS = ["subject", "session", "trial"]


_STATISTIC = {"median_abs": "median", "p90_abs": "p90", "p95_abs": "p95", "max_abs": "max"}


def error_row(quantity: str, unit: str, estimate, truth, limits: dict | None = None,
              gating: bool = True) -> dict:
    """Error statistics of ``estimate − truth``; ``limits`` maps a statistic (``median_abs``,
    ``p90_abs``, ``p95_abs``, ``max_abs``) to the largest value the acceptance criterion allows.
    ``gating=False``: the criterion is reported but does not set ``nmes validate``'s exit status
    (one known not to be reachable at the simulator's noise, see the README)."""
    est = np.broadcast_to(np.asarray(estimate, dtype=float), np.shape(truth) or np.shape(estimate))
    err = est - np.asarray(truth, dtype=float)
    missing = int((np.isfinite(np.asarray(truth, dtype=float)) & ~np.isfinite(est)).sum())
    err = err[np.isfinite(err)]
    row = {"quantity": quantity, "unit": unit, "n": int(err.size)}
    if missing:
        row["n_missing"] = missing          # a truth without an estimate
    if err.size:
        a = np.abs(err)
        row.update(median_abs=float(np.median(a)), p95_abs=float(np.percentile(a, 95)),
                   max_abs=float(a.max()), median_signed=float(np.median(err)))
    if limits:
        if err.size and "p90_abs" in limits:
            row["p90_abs"] = float(np.percentile(np.abs(err), 90))
        row["criterion"] = " and ".join(f"{_STATISTIC[k]} ≤ {v:g}" for k, v in limits.items())
        row["gating"] = gating
        row["pass"] = (bool(err.size) and not missing
                       and all(row[k] <= v for k, v in limits.items()))
        if err.size:
            row["within_pct"] = float(100 * np.mean(np.abs(err) <= min(limits.values())))
    return row


def set_row(quantity: str, found: set, expected: set, criterion: bool = False) -> dict:
    """Agreement of two sets of trials; ``criterion``: an issue requires them to be equal."""
    row = {"quantity": quantity, "unit": "set", "n": len(expected),
           "missed": len(expected - found), "extra": len(found - expected),
           "exact": found == expected}
    if found != expected:
        def names(items):
            shown = sorted("/".join(map(str, i)) if isinstance(i, tuple) else str(i) for i in items)
            return ", ".join(shown[:10]) + (f" (+{len(shown) - 10} more)" if len(shown) > 10 else "")
        row["detail"] = "; ".join(part for part in (
            f"missed {names(expected - found)}" if expected - found else "",
            f"extra {names(found - expected)}" if found - expected else "") if part)
    if criterion:
        row.update(criterion="exact", gating=True, **{"pass": found == expected})
    return row


def missing_stage_row(stage_tables: str) -> dict:
    """A failing row for a stage whose truth exists but whose processed tables do not (the
    stage failed, or the study was processed without it): nothing of it can pass."""
    return {"quantity": f"{stage_tables} tables processed", "unit": "set", "n": 0,
            "criterion": "present", "gating": True, "pass": False}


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
    c = match_contractions(contractions, truth)
    iso = c[(c["velocity_dps"].fillna(0) == 0)]
    rows: list[dict] = []
    rows.append(error_row("stim_on_s", "ms", iso["stim_on_s"] * 1000, iso["stim_on_s_true"] * 1000))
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
    calibration = truth_dir / "biodex_calibration.parquet"
    poor = set()
    if calibration.is_file():
        cal = pd.read_parquet(calibration)
        poor = set(map(tuple, cal.loc[cal["poor_calibration"], ["subject", "session"]].values))
    good = ~pd.Series([(s, t) in poor for s, t in zip(iso["subject"], iso["session"])],
                      index=iso.index, dtype=bool)
    rows.append(error_row("active_torque_nm (isometric, well-calibrated sessions)", "N·m",
                          iso.loc[good, "active_torque_nm"], iso.loc[good, "active_torque_nm_true"],
                          {"max_abs": 0.1}))
    if (~good).any():
        rows.append(error_row("active_torque_nm (isometric, poorly calibrated sessions)", "N·m",
                              iso.loc[~good, "active_torque_nm"],
                              iso.loc[~good, "active_torque_nm_true"]))
    rows.append(error_row("net_torque_nm (isometric)", "N·m", iso["net_torque_nm"],
                          iso["net_torque_nm_true"]))
    rows.append(error_row("current_ma", "mA", c["current_ma"], c["current_ma_true"]))
    dyn = c[c["velocity_dps"].fillna(0) > 0].astype(
        {"lead_ge_300ms": bool, "lead_ge_100ms": bool, "stim_on_through_window": bool})
    both = dyn["included"] & dyn["stim_on_through_window"] & dyn["lead_ge_300ms"]
    dyn_good = both & ~pd.Series([(s, t) in poor for s, t in zip(dyn["subject"], dyn["session"])],
                                 index=dyn.index, dtype=bool)
    rows.append(error_row("net_torque_60_nm (isokinetic, well-calibrated sessions)", "N·m",
                          dyn.loc[dyn_good, "net_torque_nm"], dyn.loc[dyn_good, "net_torque_60_nm"]))
    if weight is not None:
        w = weight.merge(truth_weight, on="subject", suffixes=("", "_true"))
        poor_fit = w["subject"].map(lambda subj: (subj, "isokinetic") in poor)
        for label, part in (("", w[~poor_fit]), (", poorly calibrated session", w[poor_fit])):
            if len(part):
                for p in ("a", "b"):
                    true = part[f"weight_{p}_nm_true"]
                    rows.append(error_row(f"weight_{p}_nm{label}", "%",
                                          100 * (part[f"weight_{p}_nm"] - true) / true.abs(), 0,
                                          None if label else {"max_abs": 2.0}))
    if trials is not None:
        tt = truth_trials[truth_trials["active"] == 1]
        found = set(map(tuple, trials.loc[trials["current_excluded"] & (trials["active"] == 1),
                                          KEYS].astype({"trial": int}).values.tolist()))
        expected = set(map(tuple, tt.loc[tt["beyond_limit"], KEYS].values.tolist()))
        rows.append(set_row("trials excluded for current deviation", found, expected, True))
        t = trials.astype({"trial": int}).merge(truth_trials, on=KEYS, suffixes=("", "_true"))
        rows.append(error_row("current_deviation_pct", "%", t["current_deviation_pct"],
                              t["current_deviation_pct_true"]))
        spikes_file = truth_dir / "biodex_spikes.parquet"
        if spikes_file.is_file() and "torque_spikes" in trials.columns:
            true_spikes = pd.read_parquet(spikes_file).groupby(KEYS).size()
            n_true = t.set_index(KEYS).index.map(lambda k: int(true_spikes.get(k, 0)))
            rows.append(set_row("trials with a torque spike",
                                set(t.loc[t["torque_spikes"] > 0, "trial_id"]),
                                set(t.loc[np.asarray(n_true) > 0, "trial_id"]), True))
            rows.append(error_row("torque spikes per trial", "samples", t["torque_spikes"],
                                  np.asarray(n_true)))
    late = set(map(tuple, dyn.loc[~dyn["lead_ge_300ms"] | ~dyn["stim_on_through_window"],
                                  KEYS + ["contraction"]].values.tolist()))
    flagged = set(map(tuple, dyn.loc[dyn["contraction_flags"].str.contains(
        "began|not on through"), KEYS + ["contraction"]].values.tolist()))
    rows.append(set_row("isokinetic contractions too late for the reference", flagged, late, True))
    return rows


def validate(study_dir: Path, processed: Path) -> pd.DataFrame:
    truth_dir = Path(study_dir) / "truth"
    if not truth_dir.is_dir():
        raise FileNotFoundError(f"{study_dir} has no truth/ folder: not a simulated study")
    from .cycling.validate import validate_cycling

    rows = [dict(stage="biodex", **r) for r in validate_biodex(Path(processed), truth_dir)]
    rows += [dict(stage="cycling", **r) for r in validate_cycling(Path(processed), truth_dir)]
    table = pd.DataFrame(rows)
    for col in ("criterion", "gating", "pass", "within_pct", "detail"):
        if col not in table:
            table[col] = pd.NA
    return table
