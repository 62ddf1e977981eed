"""Session plans: trial order (003 Tables 4.3.4.1–2), trains, currents and fatigue of each trial."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..common import SubjectSpec
from .constants import (DUTY_OFF_S, DUTY_ON_S, FATIGUE_SAMPLE_MIN, FILE_DURATION_S,
                        ISOKINETIC_VELOCITIES_DPS, ISOMETRIC_ANGLES_DEG, PULSE_PERIOD_S,
                        PULSE_RATE_HZ, REFERENCE_ANGLE_DEG, SLOW_VELOCITIES_DPS)
from .fatigue import FatigueState
from .leg import BiodexSubject
from .motion import IsokineticMotion, ramp_time_s
from .stimulation import StimTrain
from .trial import TrialPlan

__all__ = ["isometric_trains", "isometric_plan", "MANUAL_START_MEAN_S", "MANUAL_START_SD_S",
           "isokinetic_plan", "plan_isometric", "plan_isokinetic", "plan_fatigue",
           "plan_subject"]


def isometric_trains(first_s: float, n: int = 3) -> list[StimTrain]:
    """The stimulator's automatic duty cycle: 2 s trains (70 pulses) every 4 s (003 §4.3.4)."""
    last = (round(DUTY_ON_S * PULSE_RATE_HZ) - 1) * PULSE_PERIOD_S
    return [StimTrain(first_s + i * (DUTY_ON_S + DUTY_OFF_S),
                      first_s + i * (DUTY_ON_S + DUTY_OFF_S) + last, 0.0, 0.0) for i in range(n)]


def isometric_plan(session: str, trial: int, active: bool, angle_deg: float, time0_s: float,
                   rng: np.random.Generator) -> TrialPlan:
    """An isometric trial: the arm set to the angle (±0.3° setting error), 15 s at 1000 Hz."""
    knee = angle_deg + rng.normal(0.0, 0.3)
    first = rng.uniform(0.7, 2.3)   # sometimes < 1 s of rest before (003 Table 4.3.6.1 note 1)
    return TrialPlan(session=session, trial=trial, active=active, rate_hz=1000,
                     duration_s=FILE_DURATION_S, time0_s=round(time0_s, 3), angle_deg=angle_deg,
                     velocity_dps=0.0, knee_deg=knee,
                     trains=isometric_trains(first) if active else [])


def _avoid_thresholds(lead_s: float) -> float:
    """Keep stimulation leads ≥ 10 ms from the 100/300 ms rules so inclusion is unambiguous."""
    for edge in (0.1, 0.3):
        if abs(lead_s - edge) < 0.01:
            lead_s = edge + np.copysign(0.012, lead_s - edge)
    return lead_s


#: Experimenter's mean stimulation start relative to the start of each extension (s): after it at
#: slow speeds, in anticipation of it at fast ones; SD 0.12 s (003 §4.3.5 "controlled manually").
MANUAL_START_MEAN_S = {10: 0.3, 30: 0.3, 60: 0.05, 90: 0.05, 120: -0.1, 240: -0.1}
MANUAL_START_SD_S = 0.12


def isokinetic_plan(session: str, trial: int, active: bool, velocity_dps: float, time0_s: float,
                    flex_deg: float, ext_deg: float, rng: np.random.Generator,
                    forced_leads_s: dict[int, float] | None = None) -> TrialPlan:
    """Three extension/flexion cycles at a set velocity; manual stimulation in each extension.

    ``forced_leads_s`` maps a cycle to a stimulation lead before 60° (s) to impose (late trains).
    """
    rate = 200 if velocity_dps in SLOW_VELOCITIES_DPS else 1000
    start = rng.uniform(1.5, 2.5)
    motion = IsokineticMotion(velocity_dps, flex_deg, ext_deg, start, ramp_time_s(velocity_dps),
                              pause_ext_s=rng.uniform(0.2, 0.4), pause_flex_s=rng.uniform(0.5, 1.0))
    duration = max(FILE_DURATION_S, float(np.ceil(motion.end_s + rng.uniform(1.5, 2.5))))
    trains = []
    if active:
        for c in range(motion.n_cycles):
            t_es, t_ee = motion.extension_start_s(c), motion.extension_end_s(c)
            t60 = motion.time_at_angle_s(c, REFERENCE_ANGLE_DEG)
            on = t_es + rng.normal(MANUAL_START_MEAN_S.get(int(velocity_dps), 0.0),
                                   MANUAL_START_SD_S)
            if forced_leads_s and c in forced_leads_s:
                on = t60 - forced_leads_s[c]
            on = t60 - _avoid_thresholds(t60 - on)
            off = max(t_ee - rng.uniform(0.0, 0.15), on + 0.3)
            trains.append(StimTrain(on, off, 0.0, 0.0, cycle=c))
    return TrialPlan(session=session, trial=trial, active=active, rate_hz=rate,
                     duration_s=duration, time0_s=round(time0_s, 3), angle_deg=None,
                     velocity_dps=float(velocity_dps), knee_deg=flex_deg, motion=motion,
                     trains=trains)


def _gap(rng, same_condition: bool) -> float:
    """Time between recordings: ~1 min to the passive trial, ~5 min between conditions (§4.3.4)."""
    return rng.uniform(40.0, 90.0) if same_condition else rng.uniform(240.0, 360.0)


def plan_isometric(rng, scale: str, clock0_s: float) -> list[TrialPlan]:
    """Table 4.3.4.1 order: 60° first and repeated; a passive trial after each angle's first."""
    o = [int(x) for x in rng.permutation([a for a in ISOMETRIC_ANGLES_DEG if a != 60])]
    if scale == "full":
        order = [60, o[0], o[1], 60, o[2], o[3], 60, o[4], 60]
    else:
        order = [60, o[0], o[1], o[2], 60, o[3], o[4], 60]
    plans, t, seen = [], clock0_s, set()
    for angle in order:
        for active in ((True, False) if angle not in seen else (True,)):
            plan = isometric_plan("isometric", len(plans) + 1, active, float(angle), t, rng)
            plans.append(plan)
            t = plan.time0_s + plan.duration_s + _gap(rng, same_condition=active)
        seen.add(angle)
    return plans


def plan_isokinetic(rng, scale: str, clock0_s: float, late_trains: bool = True) -> list[TrialPlan]:
    """Table 4.3.4.2 order: isometric 60° first and repeated; passive after each velocity.

    So that the study always holds late trains, the 240 °/s trial has one cycle whose train starts
    20–85 ms before 60° (< 100 ms) and the 120 °/s trial one starting 130–270 ms before (< 300 ms).
    """
    v = [int(x) for x in rng.permutation(ISOKINETIC_VELOCITIES_DPS)]
    iso = None
    if scale == "full":
        order = [iso, v[0], v[1], iso, v[2], v[3], iso, v[4], v[5], iso]
    else:
        order = [iso, v[0], v[1], v[2], iso, v[3], v[4], v[5], iso]
    flex, ext = rng.uniform(87.0, 92.0), rng.uniform(10.0, 20.0)   # ROM limits, set per session
    plans, t = [], clock0_s
    for cond in order:
        if cond is None:
            plan = isometric_plan("isokinetic", len(plans) + 1, True, REFERENCE_ANGLE_DEG, t, rng)
            plans.append(plan)
            t = plan.time0_s + plan.duration_s + _gap(rng, False)
            continue
        forced = None
        if late_trains and cond == 240:
            forced = {int(rng.integers(0, 3)): rng.uniform(0.02, 0.085)}
        elif late_trains and cond == 120:
            forced = {int(rng.integers(0, 3)): rng.uniform(0.13, 0.27)}
        for active in (True, False):
            plan = isokinetic_plan("isokinetic", len(plans) + 1, active, cond, t, flex, ext, rng,
                                   forced if active else None)
            plans.append(plan)
            t = plan.time0_s + plan.duration_s + _gap(rng, same_condition=active)
    return plans


def plan_fatigue(rng, start_s: float, protocol_s: float = 300.0):
    """5 min of 2 s on / 2 s off at 60° (003 §4.3.4) with six 15 s samples at 0–5 min.

    The protocol's stimulator runs on until the 5-min sample has been recorded. Returns the
    plans (trains not yet filled) and the protocol's absolute train start times.
    """
    knee = REFERENCE_ANGLE_DEG + rng.normal(0.0, 0.3)
    time0 = [start_s - rng.uniform(1.0, 2.0)] + [start_s + 60.0 * m + rng.uniform(-1.5, 1.5)
                                                 for m in FATIGUE_SAMPLE_MIN[1:]]
    time0 = [round(x, 3) for x in time0]
    end = time0[-1] + FILE_DURATION_S
    period = DUTY_ON_S + DUTY_OFF_S
    starts = start_s + period * np.arange(int(np.ceil((end - start_s) / period)) + 1)
    plans = [TrialPlan(session="fatigue", trial=i + 1, active=True, rate_hz=1000,
                       duration_s=FILE_DURATION_S, time0_s=t0, angle_deg=REFERENCE_ANGLE_DEG,
                       velocity_dps=0.0, knee_deg=knee, time_min=float(m))
             for i, (m, t0) in enumerate(zip(FATIGUE_SAMPLE_MIN, time0))]
    return plans, starts, protocol_s


def _deviation_pct(rng, beyond: bool) -> float:
    """Current deviation from the reference (003 §4.3.6: mean |dev| 1.4 %, limit 7 %).

    Normal trials: N(0, 1.75 %) (mean |dev| = 1.75·√(2/π) = 1.40 %), clipped to ±5 %; trials
    pushed beyond the limit: 8–12 % either way. The 3-point gap keeps every trial clearly on one
    side of 7 % even for a current measured from the drooping monitor (~1 % low).
    """
    if beyond:
        return float(rng.choice([-1.0, 1.0]) * rng.uniform(8.0, 12.0))
    return float(np.clip(rng.normal(0.0, 1.75), -5.0, 5.0))


def _fill_trains(plan: TrialPlan, p: BiodexSubject, rng, phis, currents, voltages) -> None:
    """Give each train its current, fatigue level and (angle-dependent, jittered) delays."""
    filled = []
    for tr, phi, i_ma, v in zip(plan.trains, phis, currents, voltages):
        knee = (plan.knee_deg if plan.motion is None
                else float(plan.motion.evaluate(np.array([tr.start_s]))[0][0]))
        rise, fall = p.delays_ms(knee)
        filled.append(replace(tr, current_ma=float(i_ma), voltage_v=float(v), phi0=float(phi),
                              rise_delay_ms=float(rise + rng.normal(0.0, 1.0)),
                              fall_delay_ms=float(fall + rng.normal(0.0, 1.0))))
    plan.trains = filled


def plan_subject(spec: SubjectSpec, p: BiodexSubject, rng: np.random.Generator, scale: str):
    """All three sessions' plans with currents, fatigue and delays filled in."""
    iso = plan_isometric(rng, scale, rng.uniform(300.0, 1500.0))
    isok = plan_isokinetic(rng, scale, rng.uniform(300.0, 1500.0))
    fat_start = iso[-1].time0_s + iso[-1].duration_s + rng.uniform(240.0, 360.0)
    fat, fat_starts, protocol_s = plan_fatigue(rng, fat_start)

    active = [pl for pl in iso + isok if pl.active]
    n_beyond = 1 if scale == "small" else int(rng.integers(1, 4))
    beyond = {int(i) for i in rng.choice(len(active), n_beyond, replace=False)}
    for i, pl in enumerate(active):
        pl.deviation_pct = _deviation_pct(rng, i in beyond)
        pl.current_ma = p.reference_current_ma * (1 + pl.deviation_pct / 100)
        resistance = p.electrode_resistance_ohm * (1 + rng.normal(0.0, 0.03))
        pl.voltage_v = pl.current_ma * resistance / 1000.0

    # Fatigue protocol: one current drifting slowly with electrode impedance.
    dev0, drift = _deviation_pct(rng, False), rng.normal(0.0, 0.5)
    last = (round(DUTY_ON_S * PULSE_RATE_HZ) - 1) * PULSE_PERIOD_S
    fat_dev = dev0 + drift * (fat_starts - fat_start) / protocol_s
    fat_i = p.reference_current_ma * (1 + fat_dev / 100)
    fat_v = fat_i * p.electrode_resistance_ohm * (1 + rng.normal(0.0, 0.03)) / 1000.0

    # Fatigue runs through each day in time order: isometric then the fatigue protocol; the
    # isokinetic session is another day and starts fresh.
    state = FatigueState(p)
    for pl in iso:
        phis = [state.stimulate(pl.time0_s + tr.start_s, pl.time0_s + tr.last_pulse_s)
                for tr in pl.trains]
        _fill_trains(pl, p, rng, phis, [pl.current_ma] * len(phis), [pl.voltage_v] * len(phis))
    fat_phi = np.array([state.stimulate(s, s + last) for s in fat_starts])
    for pl in fat:
        rel = fat_starts - pl.time0_s
        sel = np.flatnonzero((rel < pl.duration_s) & (rel + last + 1.5 > 0.0))
        pl.trains = [StimTrain(float(rel[j]), float(rel[j] + last), 0.0, 0.0) for j in sel]
        _fill_trains(pl, p, rng, fat_phi[sel], fat_i[sel], fat_v[sel])
        inside = [j for j in sel if rel[j] >= 0.0]
        pl.current_ma = float(np.mean(fat_i[inside])) if inside else float(fat_i[sel].mean())
        pl.voltage_v = float(np.mean(fat_v[inside])) if inside else float(fat_v[sel].mean())
        pl.deviation_pct = (pl.current_ma / p.reference_current_ma - 1) * 100
    state = FatigueState(p)
    for pl in isok:
        phis = [state.stimulate(pl.time0_s + tr.start_s, pl.time0_s + tr.last_pulse_s)
                for tr in pl.trains]
        _fill_trains(pl, p, rng, phis, [pl.current_ma] * len(phis), [pl.voltage_v] * len(phis))
    return {"isometric": iso, "isokinetic": isok, "fatigue": fat}
