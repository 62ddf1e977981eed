"""``nmes validate`` for the cycling stage: processed tables against the simulator's truth.

Reads ``processed/<study>/cycling_*`` and ``truth/cycling_*`` only, and the simulator's true
crank angle (:func:`pipeline.simulate.cycling.true_crank_angle_deg`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..simulate.cycling import true_crank_angle_deg
from ..tables import read_table
from .rows import KEYS, error_row, missing_stage_row, set_row

__all__ = ["validate_cycling"]


def validate_cycling(processed_dir: Path, truth_dir: Path) -> list[dict]:
    """The cycling stage's rows: synchronisation, crank angle, power, firing angles, torque
    profiles and the detected events, each against ``truth/``."""
    processed_dir, truth_dir = Path(processed_dir), Path(truth_dir)
    trials = read_table(processed_dir, "cycling_trials")
    if not (truth_dir / "cycling_trials.parquet").is_file():
        return []
    if trials is None:
        return [missing_stage_row("cycling")]
    truth = pd.read_parquet(truth_dir / "cycling_trials.parquet")
    sessions_true = pd.read_parquet(truth_dir / "cycling_sessions.parquet")
    poor = _poorly_calibrated(truth_dir)
    t = trials.astype({"trial": int}).merge(truth, on=KEYS, suffixes=("", "_true"))
    ok = t[t["status"] == "ok"]
    rows = [set_row("cycling trials processed", set(ok["trial_id"]), set(t["trial_id"]))]
    rows += _sync_rows(ok, read_table(processed_dir, "cycling_sessions"), sessions_true)
    rows += _crank_rows(read_table(processed_dir, "cycling_crank"), truth, sessions_true)
    good = ~pd.Series([(a, b) in poor for a, b in zip(ok["subject"], ok["session"])],
                      index=ok.index, dtype=bool)
    act = ok[(ok["active_true"] == 1) & ok["mean_power_w"].notna() & ok["mean_power_w_true"].notna()]
    rows += _power_rows(ok, act, good)
    rows += _firing_angle_rows(act)
    rows += _profile_rows(read_table(processed_dir, "cycling_profiles"),
                          truth_dir / "cycling_profiles.parquet", poor)
    rows += _event_rows(ok)
    return rows


def _poorly_calibrated(truth_dir: Path) -> set[tuple[str, str]]:
    """The (subject, session) pairs whose pedal calibration the simulator made poor."""
    calib = truth_dir / "cycling_calibration.parquet"
    if not calib.is_file():
        return set()
    c = pd.read_parquet(calib)
    return set(map(tuple, c.loc[c["poor"], ["subject", "session"]].values.tolist()))


def _sync_rows(ok: pd.DataFrame, sess: pd.DataFrame | None, sessions_true: pd.DataFrame):
    rows = [error_row("sync offset (C2 − C1 at first C2 sample)", "ms",
                      ok["sync_offset_s"] * 1e3, ok["c2_minus_c1_s"] * 1e3, {"max_abs": 1.0})]
    rows.append(error_row("sync offset, trial's own least squares", "ms",
                          (ok["sync_offset_trial_s"] + ok["drift_ppm"] * 1e-6
                           * (ok["c2_start_c1_s"] - ok["sync_t_ref_c1_s"])) * 1e3,
                          ok["c2_minus_c1_s"] * 1e3))
    if sess is not None:
        s = sess.merge(sessions_true, on=["subject", "session"], suffixes=("", "_true"))
        rows.append(error_row("clock drift per session", "ppm", s["drift_ppm"],
                              s["clock_drift_ppm"], {"max_abs": 5.0}))
    return rows


def _crank_rows(crank: pd.DataFrame | None, truth: pd.DataFrame, sessions_true: pd.DataFrame):
    if crank is None or not len(crank):
        return []
    errs = []
    truth_idx = truth.set_index(KEYS)
    drift = sessions_true.set_index(["subject", "session"])["clock_drift_ppm"]
    for key, g in crank.astype({"trial": int}).groupby(KEYS):
        if key not in truth_idx.index:
            continue
        tr = truth_idx.loc[key]
        d = drift.loc[(key[0], key[1])] * 1e-6
        t_c1 = tr["c2_start_c1_s"] + g["sample"].to_numpy() / 250.0 / (1 + d)
        est = g["crank_deg"].to_numpy()
        fin = np.isfinite(est)
        true = true_crank_angle_deg(tr.to_dict() | dict(zip(KEYS, key)), t_c1[fin])
        # both cumulative: compare modulo a revolution
        errs.append(((est[fin] - true + 180.0) % 360.0) - 180.0)
    e = np.concatenate(errs) if errs else np.array([])
    rows = [error_row("crank angle after resampling", "deg", e, 0.0)]
    if e.size:
        rms = float(np.sqrt(np.mean(e**2)))
        rows.append({"quantity": "crank angle after resampling, RMS", "unit": "deg",
                     "n": int(e.size), "median_abs": rms, "criterion": "RMS ≤ 0.5",
                     "pass": rms <= 0.5})
    return rows


def _power_rows(ok: pd.DataFrame, act: pd.DataFrame, good: pd.Series):
    g_act = act[good.loc[act.index]]
    rows = [error_row("mean power (well-calibrated sessions)", "%",
                      100 * (g_act["mean_power_w"] - g_act["mean_power_w_true"])
                      / g_act["mean_power_w_true"].abs(), 0.0, {"max_abs": 2.0},
                      gating=False)]
    rows.append(error_row("mean power (well-calibrated sessions)", "W",
                          g_act["mean_power_w"], g_act["mean_power_w_true"]))
    if "mean_power_se_w" in g_act:
        # a calibrated SE with 5 degrees of freedom: 95 % of |error/SE| ≤ 2.57, median 0.73
        rows.append(error_row("mean power error / its standard error (well-calibrated)", "SE",
                              (g_act["mean_power_w"] - g_act["mean_power_w_true"])
                              / g_act["mean_power_se_w"], 0.0, {"p90_abs": 2.571}))
    b_act = act[~good.loc[act.index]]
    if len(b_act):
        rows.append(error_row("mean power (poorly calibrated sessions)", "%",
                              100 * (b_act["mean_power_w"] - b_act["mean_power_w_true"])
                              / b_act["mean_power_w_true"].abs(), 0.0))
    pas = ok[(ok["active_true"] == 0) & ok["mean_power_w"].notna()]
    rows.append(error_row("mean net power, passive trials (truth 0)", "W", pas["mean_power_w"], 0.0))
    return rows


def _firing_angle_rows(act: pd.DataFrame):
    rows = []
    for q in ("on", "off"):
        e = ((act[f"stim_{q}_deg"] - act[f"stim_{q}_true_deg"] + 180.0) % 360.0) - 180.0
        rows.append(error_row(f"stimulation {q} angle (Computer 1 flag)", "deg", e, 0.0))
        rows.append(error_row(f"stimulation {q} angle (Computer 1 flag) in pulse intervals",
                              "pulses", e / act["pulse_uncertainty_deg"], 0.0, {"max_abs": 1.0}))
        e2 = ((act[f"stim_{q}_c2_deg"] - act[f"stim_{q}_true_deg"] + 180.0) % 360.0) - 180.0
        rows.append(error_row(f"stimulation {q} angle (Computer 2 flag)", "deg", e2, 0.0))
    return rows


def _profile_rows(prof: pd.DataFrame | None, tp: Path, poor: set):
    if prof is None or not len(prof) or not tp.is_file():
        return []
    p = prof.astype({"trial": int}).merge(pd.read_parquet(tp), on=[*KEYS, "angle_deg"],
                                          suffixes=("", "_true"))
    pgood = ~pd.Series([(a, b) in poor for a, b in zip(p["subject"], p["session"])],
                       index=p.index, dtype=bool)
    return [error_row("net crank torque profile, 2° bins (well-calibrated)", "N·m",
                      p.loc[pgood, "net_torque_nm"], p.loc[pgood, "net_torque_nm_true"])]


def _event_rows(ok: pd.DataFrame):
    stalls = set(ok.loc[ok["c1_stalls"] > 0, "trial_id"])
    true_stalls = set(ok.loc[ok["n_stalls"] > 0, "trial_id"])
    rows = [set_row("trials with a Computer 1 stall", stalls, true_stalls)]
    spikes = ok[[c for c in ok.columns if c.startswith("spikes_")]].sum(axis=1)
    rows.append(set_row("trials with a pedal-force spike", set(ok.loc[spikes > 0, "trial_id"]),
                        set(ok.loc[ok["n_spikes"] > 0, "trial_id"]), True))
    rows.append(error_row("pedal-force spikes per trial", "samples", spikes, ok["n_spikes"]))
    rows.append(error_row("dropped packets per trial", "packets", ok["c1_dropped_packets"],
                          ok["n_dropped"]))
    return rows
