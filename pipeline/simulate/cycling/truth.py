"""Truth of one cycling trial: the bursts' true crank angles, six revolutions of net power, the 2°
net-torque profile and the ``cycling_trials`` row (docs/simulator_cycling.md §4).

Computed from the true crank motion and the noise-free forces, with the simulator's own helpers
(:func:`_circ_mean_deg`, :func:`_tdc_times`): see the package docstring of
:mod:`pipeline.simulate` for why they are not the pipeline's.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import integrate

from .clocks import CRANK_FIELDS, true_crank_angle_deg, true_crank_velocity_dps
from .computers import C2Samples, Packets
from .constants import N_POWER_REVOLUTIONS, PROFILE_BIN_DEG
from .hill import HillTrial
from .physics import leg_forces
from .spec import TrialSpec, fatigue_at

__all__ = ["burst_table", "power_revolutions", "trial_truth"]


def _tdc_times(crank_row: dict, t0: float, t1: float) -> np.ndarray:
    """C1 times in [t0, t1] where the true crank passes TDC (Newton-refined to < 1 µs)."""
    t = np.arange(t0, t1, 0.002)
    rev = np.floor(true_crank_angle_deg(crank_row, t) / 360.0)
    k = np.nonzero(np.diff(rev) > 0)[0]
    target = (rev[k + 1]) * 360.0
    tt = t[k].copy()
    for _ in range(4):
        tt -= (true_crank_angle_deg(crank_row, tt) - target) / true_crank_velocity_dps(crank_row, tt)
    return tt


def _circ_mean_deg(x) -> float:
    x = np.deg2rad(np.asarray(x, dtype=float))
    if x.size == 0:
        return float("nan")
    return float(np.rad2deg(np.arctan2(np.sin(x).mean(), np.cos(x).mean())) % 360.0)


def burst_table(spec: TrialSpec, crank_row: dict, packets: Packets) -> pd.DataFrame:
    """One ``cycling_bursts`` row per burst: its C1 on/off times, the true crank angles there,
    whether it is in the log and whether the stimulation period (not the angle) switched it."""
    on_t, off_t = packets.on_s, packets.off_s
    gate, on_idx, off_idx = packets.gate, packets.on_idx, packets.off_idx
    rec_burst = (on_t >= spec.rec_start_c1_s) & (on_t <= spec.rec_end_c1_s)
    return pd.DataFrame({
        "subject": spec.subject, "session": spec.session, "trial": spec.trial,
        "burst": np.arange(on_t.size) + 1, "on_c1_s": on_t, "off_c1_s": off_t,
        "on_true_deg": np.mod(true_crank_angle_deg(crank_row, on_t), 360.0),
        "off_true_deg": np.where(np.isfinite(off_t),
                                 np.mod(true_crank_angle_deg(crank_row, np.where(np.isfinite(off_t), off_t, 0.0)), 360.0),
                                 np.nan),
        "in_recording": rec_burst,
        # switched by the stimulation period opening/closing rather than by the crank angle
        "on_by_gate": ~np.r_[False, gate[:-1]][on_idx],
        "off_by_gate": np.r_[~gate[off_idx], np.ones(on_t.size - off_idx.size, dtype=bool)],
    })


def power_revolutions(spec: TrialSpec, crank_row: dict, packets: Packets,
                      hill: HillTrial | None) -> dict:
    """Mean net and passive power (W) of the right leg over the first six whole revolutions (TDC
    to TDC) after the first stimulation onset both computers recorded, and the 2° net-torque
    profile of those revolutions (N·m; active trials)."""
    on_t, off_t = packets.on_s, packets.off_s
    start = max(spec.rec_start_c1_s, spec.c2_start_c1_s)
    end = min(spec.rec_end_c1_s, spec.c2_end_c1_s)
    ok = (on_t >= start) & (on_t < end)
    first_on = float(on_t[ok][0]) if ok.any() else (start if spec.muscle is None else math.nan)
    tdc = _tdc_times(crank_row, start, end) if np.isfinite(first_on) else np.array([])
    tdc = tdc[tdc >= first_on] if tdc.size else tdc
    out = {"first_on": first_on, "rev_start": math.nan, "rev_end": math.nan,
           "mean_power": math.nan, "passive_power": math.nan, "profile": None}
    if tdc.size >= N_POWER_REVOLUTIONS + 1:
        rev_start, rev_end = float(tdc[0]), float(tdc[N_POWER_REVOLUTIONS])
        td = np.linspace(rev_start, rev_end, N_POWER_REVOLUTIONS * 1000 + 1)   # ~1.2 ms steps
        pd_ = leg_forces(spec, crank_row, td, on_t, off_t, sides="r", hill=hill)
        w = np.deg2rad(pd_["omega_dps"])
        net = pd_["r"]["active"]["crank_torque_nm"]
        out.update(rev_start=rev_start, rev_end=rev_end,
                   mean_power=float(integrate.trapezoid(net * w, td) / (rev_end - rev_start)),
                   passive_power=float(integrate.trapezoid(pd_["r"]["passive"]["crank_torque_nm"] * w, td) / (rev_end - rev_start)))
        if spec.muscle is not None:
            nb = int(round(360.0 / PROFILE_BIN_DEG))
            b = np.floor(np.mod(pd_["theta"] + PROFILE_BIN_DEG / 2, 360.0) / PROFILE_BIN_DEG).astype(int) % nb
            out["profile"] = np.bincount(b, weights=net, minlength=nb) / np.bincount(b, minlength=nb)
    return out


def _switching_truth(spec: TrialSpec, bursts: pd.DataFrame) -> dict:
    """Bursts in the log, the circular mean true crank angles of the switches the crank angle
    decided, and Computer 1's lag behind the set angles (mean and max, deg)."""
    active = spec.muscle is not None
    rb = bursts[bursts["in_recording"]]
    rb_on = rb[~rb["on_by_gate"]]                  # onsets decided by the crank angle
    rb_off = rb[~rb["off_by_gate"]]
    lag_on = ((rb_on["on_true_deg"] - (spec.onset_deg or 0.0) + 180.0) % 360.0 - 180.0).to_numpy()
    lag_off = ((rb_off["off_true_deg"] - (spec.offset_deg or 0.0) + 180.0) % 360.0 - 180.0).to_numpy()
    return {
        "n_bursts": int(rb.shape[0]),
        "stim_on_true_deg": _circ_mean_deg(rb_on["on_true_deg"]) if active else math.nan,
        "stim_off_true_deg": _circ_mean_deg(rb_off["off_true_deg"]) if active else math.nan,
        "stim_on_lag_deg": float(lag_on.mean()) if lag_on.size else math.nan,
        "stim_off_lag_deg": float(lag_off.mean()) if lag_off.size else math.nan,
        "stim_on_lag_max_deg": float(lag_on.max()) if lag_on.size else math.nan,
        "stim_off_lag_max_deg": float(lag_off.max()) if lag_off.size else math.nan,
    }


def trial_truth(spec: TrialSpec, crank_row: dict, packets: Packets, c1_time_ms: np.ndarray,
                c2: C2Samples, bursts: pd.DataFrame, power: dict) -> dict:
    """The trial's ``cycling_trials`` row (columns in docs/simulator_cycling.md §4)."""
    active = spec.muscle is not None
    gaps = np.diff(c1_time_ms)
    dropped = packets.info["dropped_s"]
    time0, t2 = c2.time0_s, c2.t_c1_s
    return {
        "subject": spec.subject, "session": spec.session, "trial": spec.trial,
        "active": int(active), "muscle": spec.muscle.muscle if active else "",
        "onset_set_deg": float(spec.onset_deg) if active else math.nan,
        "offset_set_deg": float(spec.offset_deg) if active else math.nan,
        "c1_start_s": float(c1_time_ms[0] / 1e3), "c1_end_s": float(c1_time_ms[-1] / 1e3),
        "c2_time0_s": time0, "c2_start_c1_s": float(t2[0]), "c2_n_samples": int(t2.size),
        "c2_minus_c1_s": float(time0 - t2[0]),
        "gate_on_c1_s": float(spec.gate_on_c1_s) if spec.gate_on_c1_s is not None else math.nan,
        "gate_off_c1_s": float(spec.gate_off_c1_s) if spec.gate_off_c1_s is not None else math.nan,
        **_switching_truth(spec, bursts),
        "first_stim_on_c1_s": power["first_on"] if active else math.nan,
        "power_rev_start_c1_s": power["rev_start"], "power_rev_end_c1_s": power["rev_end"],
        "mean_power_w": 0.0 if not active and np.isfinite(power["rev_start"]) else power["mean_power"],
        "passive_power_w": power["passive_power"],
        "n_packets": int(c1_time_ms.size), "n_dropped": int(((dropped >= spec.rec_start_c1_s) & (dropped <= spec.rec_end_c1_s)).sum()),
        "n_stalls": packets.info["n_stalls"], "max_gap_ms": float(gaps.max()) if gaps.size else math.nan,
        "n_spikes": int(spec.n_spikes), "hum_amplitude_v": float(spec.hum_amplitude_v),
        "fatigue_factor": float(fatigue_at(spec.fatigue, c1_time_ms[0] / 1e3)),
        "passive_knee_rest_deg": spec.passive_r.knee_rest_deg,
        "passive_knee_stiffness_nm_per_deg": spec.passive_r.knee_stiffness_nm_per_deg,
        "hip_x_m": spec.geometry.hip_x_m, "hip_y_m": spec.geometry.hip_y_m,
        **{k: float(crank_row[k]) for k in CRANK_FIELDS},
        **spec.extra,
    }
