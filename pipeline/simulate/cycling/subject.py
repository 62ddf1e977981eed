"""One subject's three cycling sessions written to the study folder, with their truth tables.

:func:`simulate_subject` draws the subject (:func:`_draw_subject`), then for each session its
day (:func:`_draw_session`: seat, clocks, hum, transducers, strength), the day's optimum firing
angles (:func:`_day_optimum`), the trial plan (:func:`~.protocol.session_plan`) and the trials
(:func:`_simulate_session`), in that order on the subject's random stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..common import SimOutput, SubjectSpec, calibration_name, trial_row
from .calibration import POOR_CALIBRATION, session_transducers
from .constants import MUSCLES, NOMINAL_RPM, PROFILE_BIN_DEG, SESSIONS
from .hill import DEFAULT_MUSCLE_MODEL, check_muscle_model
from .leg import LegGeometry, cached_kinematics, feasible_hip, min_knee_flexion_deg
from .muscles import MuscleParams, PassiveParams, length_proxy_deg
from .optimum import (best_onset_deg, expected_switch_lag_deg, onset_sweep_offset_deg,
                      optimum_firing_angles, positive_arc, round5)
from .protocol import (PlannedTrial, SessionFatigue, SessionWalk, TrialWindow, session_plan,
                       trial_window)
from .spec import WHITE_NOISE_FIELDS, TrialResult, TrialSpec
from .trial import simulate_trial, write_trial

__all__ = ["simulate_subject"]


def _subject_muscles(rng, geom: LegGeometry) -> dict[str, MuscleParams]:
    """Per-subject muscle groups (quadriceps strength 10.5–22.8 N·m, peak at 45–60°: seed 000)."""
    d_on, t_r = rng.uniform(0.04, 0.08), rng.uniform(0.08, 0.14)
    d_off, t_f = rng.uniform(0.05, 0.10), rng.uniform(0.12, 0.20)
    kin = cached_kinematics(geom, 720)
    ham = length_proxy_deg("hamstrings", kin)
    return {
        "quadriceps": MuscleParams("quadriceps", rng.uniform(10.5, 22.8), rng.uniform(45, 60),
                                   rng.uniform(45, 60), d_on, t_r, d_off, t_f),
        "hamstrings": MuscleParams("hamstrings", rng.uniform(6, 12),
                                   float(ham.min() + 0.65 * np.ptp(ham)), float(0.8 * np.ptp(ham) + 20),
                                   d_on, t_r, d_off, t_f, hip_ratio=rng.uniform(1.2, 1.6)),
        "gluteals": MuscleParams("gluteals", rng.uniform(8, 16), rng.uniform(90, 105),
                                 rng.uniform(50, 65), d_on * 1.1, t_r * 1.2, d_off * 1.1, t_f * 1.2),
    }


def _passive(rng, spec: SubjectSpec, geom: LegGeometry) -> PassiveParams:
    """Passive leg: joint stiffness/damping and segment masses (Winter's fractions × 0.85 for
    atrophy; the brace and foot shell add 0.6 kg to the shank segment)."""
    bm = spec.body_mass_kg
    return PassiveParams(
        knee_rest_deg=rng.uniform(55, 75), knee_stiffness_nm_per_deg=rng.uniform(0.04, 0.08),
        knee_damping_nms=rng.uniform(0.3, 0.6), hip_rest_deg=rng.uniform(60, 80),
        hip_stiffness_nm_per_deg=rng.uniform(0.03, 0.06), hip_damping_nms=rng.uniform(0.2, 0.4),
        thigh_mass_kg=0.100 * 0.85 * bm, thigh_com_m=0.433 * geom.thigh_m,
        shank_mass_kg=0.061 * 0.85 * bm + 0.6, shank_com_m=0.5 * geom.shank_m)


@dataclass(frozen=True)
class _Subject:
    """A subject's constants for every session: geometry (hip moved if out of reach), muscles,
    passive legs, reference currents (mA), passive method, passive drift SD, days with hum."""

    spec: SubjectSpec
    muscle_model: str
    geometry: LegGeometry
    hip_fixed: bool
    muscles: dict
    passive_r: PassiveParams
    passive_l: PassiveParams
    ref_current: dict
    passive_method: str
    drift_sd: float
    hum_days: set


def _draw_subject(spec: SubjectSpec, rng: np.random.Generator, muscle_model: str,
                  passive_drift_scale: float) -> _Subject:
    base = LegGeometry(spec.thigh_length_m, spec.shank_length_m, spec.crank_length_m,
                       spec.hip_x_m, spec.hip_y_m)
    geom0 = feasible_hip(base)
    muscles0 = _subject_muscles(rng, geom0)
    passive_r0, passive_l0 = _passive(rng, spec, geom0), _passive(rng, spec, geom0)
    ref_current = {m: float(min(140, 5 * round(rng.uniform(95, 140) / 5))) for m in MUSCLES}
    passive_method = "trial" if spec.index < 2 else "last_revolution"   # 003 §4.4.4
    # "one subject in particular": the second
    drift_sd = (1.0 if spec.index == 1 else 0.3) * passive_drift_scale
    # mains hum on one or two of the three days (seed 003 §4.3.6 note 2: "on a few testing days")
    hum_days = set(rng.choice(SESSIONS, size=int(rng.integers(1, 3)), replace=False))
    return _Subject(spec, muscle_model, geom0, geom0 != base, muscles0, passive_r0, passive_l0,
                    ref_current, passive_method, drift_sd, hum_days)


@dataclass(frozen=True)
class _Session:
    """One session's day: seat (hip moved back ``shift_m`` in cycling3), the two clocks, hum (V),
    the poorly calibrated channel, transducers and potentiometer volts, the calibration file,
    the day's muscle strengths and digital levels, the passive method."""

    session: str
    geometry: LegGeometry
    shift_m: float
    clock: dict
    hum_v: float
    poor: str | None
    transducers: dict
    pots: dict
    calibration: str
    muscles: dict
    levels: dict
    method: str


def _seat(geom0: LegGeometry, session: str, rng: np.random.Generator) -> tuple[LegGeometry, float]:
    """cycling3's seat is moved back 3–5 cm, less if the legs would not reach (knee ≥ 15°)."""
    if session != "cycling3":
        return geom0, 0.0
    shift = rng.uniform(0.03, 0.05)
    while shift > 0.0 and not (min_knee_flexion_deg(replace(geom0, hip_x_m=geom0.hip_x_m - shift)) >= 15.0):
        shift -= 0.005
    return replace(geom0, hip_x_m=round(geom0.hip_x_m - shift, 3)), shift


def _session_clock(rng: np.random.Generator) -> dict:
    """Computer 1's and 2's clocks at a common instant (s) and their drift (ppm)."""
    clock = {"ref_c1_s": round(float(rng.uniform(300, 3000)), 3)}
    offset = float(rng.uniform(-150, 150))
    if clock["ref_c1_s"] + offset < 50:
        offset = -offset
    clock["ref_c2_s"] = round(clock["ref_c1_s"] + offset, 6)
    clock["clock_drift_ppm"] = float(rng.choice([-1, 1]) * rng.uniform(10, 60))
    return clock


def _draw_session(subj: _Subject, session: str, out_dir: Path, rng: np.random.Generator,
                  calib: list) -> _Session:
    """Draw the session's day and write its calibration table (its truth rows go to ``calib``)."""
    spec = subj.spec
    geom, shift = _seat(subj.geometry, session, rng)
    clock = _session_clock(rng)
    hum = float(rng.uniform(0.01, 0.03)) if session in subj.hum_days else 0.0
    poor = POOR_CALIBRATION["channel"] if (spec.index == POOR_CALIBRATION["subject_index"]
                                           and session == POOR_CALIBRATION["session"]) else None
    trans, pots, table, r2 = session_transducers(rng, poor)
    cal_rel = calibration_name(spec.subject, session)
    table.write(out_dir / cal_rel)
    for ch, tr in trans.items():
        calib.append({"subject": spec.subject, "session": session, "channel": ch,
                      "slope": tr.slope, "intercept": tr.intercept, "r2": r2[ch],
                      "poor": ch == poor})
    day = {m: replace(p, strength_nm=p.strength_nm * rng.uniform(0.9, 1.1)) for m, p in subj.muscles.items()}
    levels = {"switch_high_v": float(rng.uniform(4.8, 5.1)), "stim_high_v": float(rng.uniform(4.9, 5.1))}
    method = "trial" if session == "cycling1" else subj.passive_method
    return _Session(session, geom, shift, clock, hum, poor, trans, pots, cal_rel, day, levels,
                    method)


def _day_optimum(subj: _Subject, sess: _Session, lag: float, rng: np.random.Generator,
                 optimum: list) -> dict:
    """The day's optimum firing angles per group (at this seat and strength) and the operator's
    onset held in the offset sweep; their ``cycling_optimum`` rows go to ``optimum``."""
    geom, model = sess.geometry, subj.muscle_model
    opt = {}
    for m, mp in sess.muscles.items():
        arc_a, arc_b = positive_arc(geom, mp, subj.passive_r, model)
        off0 = onset_sweep_offset_deg(arc_b, mp, model)
        # Computer 1 switches ~lag° after the set angle, so the sweep's held angle is set + lag.
        first = best_onset_deg(geom, mp, subj.passive_r, off0 + lag, model=model)
        chosen_on = float(round5(first[0] - lag + rng.normal(0, 4)))
        res = optimum_firing_angles(geom, mp, subj.passive_r, off0 + lag, chosen_on + lag,
                                    best_onset=first, model=model)
        opt[m] = dict(res, onset_sweep_offset_deg=off0, offset_sweep_onset_set_deg=chosen_on,
                      arc_start_deg=arc_a, arc_end_deg=arc_b)
        optimum.append({
            "subject": subj.spec.subject, "session": sess.session, "muscle": m,
            "onset_sweep_offset_set_deg": off0,
            "best_onset_deg": res["best_onset_deg"],
            "best_onset_set_deg": (res["best_onset_deg"] - lag) % 360.0,
            "power_at_best_onset_w": res["power_at_best_onset_w"],
            "offset_sweep_onset_set_deg": chosen_on,
            "best_offset_deg": res["best_offset_deg"],
            "best_offset_set_deg": (res["best_offset_deg"] - lag) % 360.0,
            "power_at_best_offset_w": res["power_at_best_offset_w"],
            "expected_switch_lag_deg": lag, "propulsive_arc_start_deg": arc_a,
            "propulsive_arc_end_deg": arc_b, "strength_nm": mp.strength_nm,
            "hip_ratio": mp.hip_ratio, "fl_centre_deg": mp.fl_centre_deg,
            "fl_width_deg": mp.fl_width_deg, "delay_on_s": mp.delay_on_s,
            "tau_rise_s": mp.tau_rise_s, "delay_off_s": mp.delay_off_s,
            "tau_fall_s": mp.tau_fall_s, "reference_current_ma": subj.ref_current[m],
            "hip_x_m": geom.hip_x_m, "hip_y_m": geom.hip_y_m, "muscle_model": model,
        })
    return opt


def _trial_spec(subj: _Subject, sess: _Session, n: int, planned: PlannedTrial,
                passive_r: PassiveParams, win: TrialWindow, noise_scale: float,
                rng: np.random.Generator) -> TrialSpec:
    """Trial ``n``'s parameters: the day's, the window's, and its own draws (C2's start and end,
    the crank's speed and ripple, packet loss, a stall, spikes)."""
    m = planned.muscle
    rec0, rec1 = win.rec_start_s, win.rec_end_s
    stall = float(rng.uniform(rec0 + 1, rec1 - 1)) if rng.random() < 0.08 else None
    return TrialSpec(
        subject=subj.spec.subject, session=sess.session, trial=n, geometry=sess.geometry,
        passive_r=passive_r, passive_l=subj.passive_l, muscle=sess.muscles[m] if m else None,
        onset_deg=planned.onset_deg, offset_deg=planned.offset_deg,
        rec_start_c1_s=rec0, rec_end_c1_s=rec1,
        c2_start_c1_s=rec0 + float(rng.uniform(-0.4, 0.4)),
        c2_end_c1_s=rec1 + float(rng.uniform(-0.4, 0.4)),
        clock=sess.clock,
        crank={"crank_theta0_deg": float(rng.uniform(0, 360)),
               "crank_omega0_dps": NOMINAL_RPM * 6.0 * float(rng.uniform(0.995, 1.005)),
               "ripple2_frac": float(rng.uniform(0.015, 0.03)),
               "ripple2_phase_deg": float(rng.uniform(0, 360))},
        transducers=sess.transducers, pot_volts=sess.pots, gate_on_c1_s=win.gate[0],
        gate_off_c1_s=win.gate[1], fatigue=win.fatigue,
        drop_prob=float(rng.uniform(0.002, 0.012)), stall_at_c1_s=stall,
        stall_ms=float(rng.uniform(100, 200)), hum_amplitude_v=sess.hum_v,
        n_spikes=int(rng.integers(1, 3)) if rng.random() < 0.15 else 0,
        extra=win.extra, muscle_model=subj.muscle_model,
        **{k: getattr(TrialSpec, k) * noise_scale for k in WHITE_NOISE_FIELDS}, **sess.levels)


def _trials_csv_row(subj: _Subject, sess: _Session, n: int, planned: PlannedTrial,
                    win: TrialWindow, files: tuple[str, str]) -> dict:
    """The trial's trials.csv row (raw-formats §4)."""
    m, on, off, kind = planned.muscle, planned.onset_deg, planned.offset_deg, planned.kind
    row = trial_row(subject=subj.spec.subject, session=sess.session, trial=n, file=files[0],
                    file_c1=files[1], calibration=sess.calibration, active=int(m is not None),
                    muscle=m or "", onset_deg=int(on) if m else "",
                    offset_deg=int(off) if m else "",
                    reference_current_ma=subj.ref_current[m] if m else "",
                    duration_s=round(win.duration_s, 2),
                    sweep=kind if kind in ("onset", "offset") else "")
    if sess.session == "cycling1":
        row["time_min"] = win.extra.get("time_min", "")
    if sess.session == "cycling3" or subj.hip_fixed:
        row["hip_x_m"], row["hip_y_m"] = sess.geometry.hip_x_m, sess.geometry.hip_y_m
    return row


def _profile_frame(subj: _Subject, sess: _Session, n: int, res: TrialResult) -> pd.DataFrame:
    return pd.DataFrame({
        "subject": subj.spec.subject, "session": sess.session, "trial": n,
        "angle_deg": np.arange(res.profile.size) * PROFILE_BIN_DEG,
        "net_torque_nm": res.profile})


def _simulate_session(subj: _Subject, sess: _Session, plan: list[PlannedTrial],
                      fatigue: SessionFatigue, walk: SessionWalk, out_dir: Path, compress: bool,
                      noise_scale: float, rng: np.random.Generator, out: SimOutput,
                      tables: dict) -> None:
    """Simulate and write the session's trials in order; rows go to ``out`` and ``tables``."""
    drift_sd = subj.drift_sd
    for n, planned in enumerate(plan, start=1):
        # passive levels wander a little as the subject moves in the chair
        walk.knee_rest_deg += rng.normal(0, drift_sd)
        walk.knee_stiffness_nm_per_deg *= math.exp(rng.normal(0, 0.03 * drift_sd))
        pr = replace(subj.passive_r, knee_rest_deg=walk.knee_rest_deg,
                     knee_stiffness_nm_per_deg=walk.knee_stiffness_nm_per_deg)
        win = trial_window(sess.session, sess.method, n, planned, walk, fatigue, rng)
        res = simulate_trial(_trial_spec(subj, sess, n, planned, pr, win, noise_scale, rng), rng)
        files = write_trial(res, out_dir, compress)
        out.trials.append(_trials_csv_row(subj, sess, n, planned, win, files))
        tables["cycling_trials"].append(res.truth)
        if len(res.bursts):
            tables["cycling_bursts"].append(res.bursts)
        if res.profile is not None:
            tables["cycling_profiles"].append(_profile_frame(subj, sess, n, res))


def _session_row(subj: _Subject, sess: _Session, fatigue: SessionFatigue, walk: SessionWalk,
                 n_trials: int) -> dict:
    """The session's ``cycling_sessions`` row."""
    clock, hum, geom, session = sess.clock, sess.hum_v, sess.geometry, sess.session
    return {
        "subject": subj.spec.subject, "session": session, "ref_c1_s": clock["ref_c1_s"],
        "ref_c2_s": clock["ref_c2_s"],
        "c2_minus_c1_offset_s": clock["ref_c2_s"] - clock["ref_c1_s"],
        "clock_drift_ppm": clock["clock_drift_ppm"], "hum": hum > 0, "hum_amplitude_v": hum,
        "passive_method": sess.method, "hip_x_m": geom.hip_x_m, "hip_y_m": geom.hip_y_m,
        "hip_shift_back_m": round(sess.shift_m, 4), "hip_adjusted_from_subjects_csv": subj.hip_fixed,
        "fatigue_rate_per_trial": fatigue.rate_per_trial if session != "cycling1" else math.nan,
        "fatigue_inf": fatigue.inf if session == "cycling1" else math.nan,
        "fatigue_tau_s": fatigue.tau_s if session == "cycling1" else math.nan,
        "cycling_start_c1_s": walk.cycling_start_s if walk.cycling_start_s is not None else math.nan,
        "n_trials": n_trials, "poor_calibration_channel": sess.poor or "",
    }


def simulate_subject(spec: SubjectSpec, rng: np.random.Generator, out_dir: Path, scale: str,
                     compress: bool, muscle_model: str = DEFAULT_MUSCLE_MODEL,
                     noise_scale: float = 1.0, passive_drift_scale: float = 1.0) -> SimOutput:
    """Simulate and write the three cycling sessions of one subject (see the package docstring).

    ``muscle_model``: ``"hill"`` (default, the bundled muscle model) or ``"static"``; the random
    draws are the same for both, so the two differ only in the muscles' force. ``noise_scale``
    multiplies every white noise of :data:`WHITE_NOISE_FIELDS`, ``passive_drift_scale`` the
    trial-to-trial wander of the passive leg (same draws at any scale)."""
    check_muscle_model(muscle_model)
    out = SimOutput()
    out_dir = Path(out_dir)
    subj = _draw_subject(spec, rng, muscle_model, passive_drift_scale)
    tables = {k: [] for k in ("cycling_sessions", "cycling_trials", "cycling_optimum",
                              "cycling_profiles", "cycling_bursts", "cycling_calibration")}
    for session in SESSIONS:
        sess = _draw_session(subj, session, out_dir, rng, tables["cycling_calibration"])
        lag = expected_switch_lag_deg()
        opt = _day_optimum(subj, sess, lag, rng, tables["cycling_optimum"])
        plan = session_plan(session, scale, sess.method, opt, lag, rng)
        fat_rate = float(rng.uniform(0.002, 0.005))
        fat_inf, fat_tau = float(rng.uniform(0.45, 0.65)), float(rng.uniform(90, 180))
        fatigue = SessionFatigue(fat_rate, fat_inf, fat_tau)
        walk = SessionWalk(sess.clock["ref_c1_s"] + float(rng.uniform(20, 120)),
                           subj.passive_r.knee_rest_deg, subj.passive_r.knee_stiffness_nm_per_deg)
        _simulate_session(subj, sess, plan, fatigue, walk, out_dir, compress, noise_scale, rng,
                          out, tables)
        tables["cycling_sessions"].append(_session_row(subj, sess, fatigue, walk, len(plan)))
    out.add_truth("cycling_sessions", pd.DataFrame(tables["cycling_sessions"]))
    out.add_truth("cycling_trials", pd.DataFrame(tables["cycling_trials"]))
    out.add_truth("cycling_optimum", pd.DataFrame(tables["cycling_optimum"]))
    out.add_truth("cycling_bursts", pd.concat(tables["cycling_bursts"], ignore_index=True))
    out.add_truth("cycling_profiles", pd.concat(tables["cycling_profiles"], ignore_index=True))
    out.add_truth("cycling_calibration", pd.DataFrame(tables["cycling_calibration"]))
    return out
