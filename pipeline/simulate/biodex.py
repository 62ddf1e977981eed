"""Biodex knee-extension sessions of the study simulator: isometric, isokinetic and fatigue.

Each subject has three sessions (raw-formats §4): ``isometric`` (knee angles 15–90°, seed 003
§4.3.4, Table 4.3.4.1), ``isokinetic`` (10–240 °/s, Table 4.3.4.2; seed 000 §3) and ``fatigue``
(5 min of 2 s on / 2 s off at 60°, sampled at 0–5 min; 003 §4.3.4). Every trial is an ADS export
(raw-formats §2) with channels ``torque current voltage angle``; every session has a calibration
CSV (raw-formats §3; 003 §4.3.3).

Generative model (all angles are anatomical knee FLEXION in degrees, 0 = straight knee; all torques
are knee EXTENSION positive, N·m; the extension velocity is ``-dθ/dt`` in °/s)::

    torque(t) = W(θ) + P(θ, ω) + I·θ̈ + M(t)          (the recorded torque, noise-free)

* ``W(θ) = a + b·cos θ``: weight of leg and Biodex arm (003 Eq. 4.3.7.1). The shank hangs at
  θ = 90°, so the leg pulls into flexion with a moment ``m g r cos θ``: ``b < 0``. The torque
  channel is tared with the unloaded arm horizontal (003 §4.3.3, weights hung from the arm), so
  the arm's own moment appears as ``a = +m_arm g r_arm`` and in ``b`` with the leg's.
* ``P(θ, ω)``: passive joint resistance — exponential end-range elastic terms (posterior
  structures resisting extension near 0°, quadriceps stretch near 90°+), a viscous term
  ``-(c1 ω + c3 ω³)`` that stays small up to 120 °/s and is marked at 240 °/s (seed 000 §4,
  Fig. 2), and a small Coulomb-like term ``-f tanh(ω/ω_f)`` that opens the hysteresis loop seen
  at 10 °/s (003 §4.3.7, Fig. 4.3.7.1).
* ``I·θ̈``: inertia of leg and arm during the dynamometer's acceleration/deceleration ramps at
  each end of range (003 §4.3.7: "inertial forces during the deceleration produced obvious
  deviations"). The sign follows from the leg's equation of motion with the arm's reaction.
* ``M(t) = activation(t) · muscle capacity``: the stimulated quadriceps (:func:`muscle_torque_nm`,
  replaceable): first-order activation with separate rise and fall delays (003 Eq. 4.2.2.4,
  a_min = 0), times a torque–angle parabola peaking at 45–60° (seed 000 §4, Fig. 3), Hill's
  torque–velocity hyperbola with a = 0.35 (seed 000 Eq. 6 and Appendix A; 35 % at 240 °/s,
  Fig. 5), recruitment linear above a threshold current (003 §4.3.4: threshold 35 mA, strong at
  90 mA), and fatigue driven by stimulation time with recovery in rest.

The stimulator monitor (`current`, `voltage`) is the sample-and-hold output of Figure 4.3.6.1:
35 Hz pulses (003 §4.3.1); at each pulse it rises to the pulse amplitude and droops until the next;
one pulse period after the last pulse it is released to 0. Stimulation on = first sample above
5 mA, off = the last rise (003 Table 4.3.6.1).

Every quantity in the truth tables is computed from the noise-free arrays with the definitions
of 003 Table 4.3.6.1 and §4.3.7 (see :func:`isometric_timing_parameters` and
:func:`reference_angle_parameters`); ``docs/simulator_biodex.md`` lists every parameter and column.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from .common import (CalibrationTable, SimOutput, SubjectSpec, Transducer, ads_name,
                     calibration_name, trial_row, values_to_counts, write_ads)

SESSIONS = ("isometric", "isokinetic", "fatigue")
CHANNELS = ["torque", "current", "voltage", "angle"]
ISOMETRIC_ANGLES_DEG = (15, 30, 45, 60, 75, 90)          # 003 §4.3.4
ISOKINETIC_VELOCITIES_DPS = (10, 30, 60, 90, 120, 240)   # seed 000 §3 (003 Table 4.3.4.2: "250")
SLOW_VELOCITIES_DPS = (10, 30)                           # sampled at 200 Hz (003 §4.3.5)
REFERENCE_ANGLE_DEG = 60.0                               # 003 §4.3.7
REFERENCE_WINDOW_DEG = 0.5
PULSE_RATE_HZ = 35.0                                     # 003 §4.3.1
PULSE_PERIOD_S = 1.0 / PULSE_RATE_HZ
CURRENT_THRESHOLD_MA = 5.0                               # 003 Table 4.3.6.1
TORQUE_ONSET_NM = 0.1                                    # 003 Table 4.3.6.1
PLATEAU_WINDOW_S = (0.5, 1.5)                            # 003 Table 4.3.6.1
REST_WINDOW_S = 1.0
MIN_REST_SAMPLES = 300                                   # 003 Table 4.3.6.1, note 1
STIM_OFF_HALF_WIDTH = 5                                  # "five time periods before and after"
DUTY_ON_S, DUTY_OFF_S = 2.0, 2.0                         # 003 §4.3.4
FATIGUE_SAMPLE_MIN = (0, 1, 2, 3, 4, 5)
FILE_DURATION_S = 15.0                                   # 003 §4.3.5
CURRENT_LIMIT_PCT = 7.0                                  # 003 §4.3.6; seed 000 §3
GRAVITY = 9.81
#: (subject index, session) of the one deliberately poor torque calibration (R² < 0.999).
POOR_CALIBRATION = (1, "isokinetic")


# ----------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BiodexSubject:
    """Every per-subject constant of the knee-extension model (units in the names)."""

    subject: str
    # Weight torque W = a + b cos θ (003 Eq. 4.3.7.1) and the masses behind it.
    weight_a_nm: float
    weight_b_nm: float
    leg_mass_kg: float
    leg_com_m: float
    arm_moment_nm: float
    inertia_kgm2: float
    # Passive joint resistance.
    elastic_ext_nm: float          # flexing torque at elastic_ext_deg, growing toward 0°
    elastic_ext_deg: float
    elastic_ext_scale_deg: float
    elastic_flex_nm: float         # extending torque at elastic_flex_deg, growing with flexion
    elastic_flex_deg: float
    elastic_flex_scale_deg: float
    viscous_nm_per_dps: float
    viscous_cubic_nm_per_dps3: float
    friction_nm: float
    friction_scale_dps: float
    # Muscle.
    peak_torque_nm: float          # at peak angle, reference current, isometric, unfatigued
    peak_angle_deg: float
    torque_angle_width_deg: float  # parabola reaches 0 this far from the peak
    torque_angle_floor: float
    hill_a: float                  # Hill's a / F0 (seed 000, 0.35)
    hill_omega_dps: float          # Hill's b expressed as knee extension velocity
    eccentric_max: float
    reference_current_ma: float
    threshold_current_ma: float
    electrode_resistance_ohm: float
    rise_delay_ms: float           # electromechanical delays at 60°
    fall_delay_ms: float
    delay_angle_slope_per_deg: float
    tau_rise_ms: float
    tau_fall_ms: float
    fatigue_depth: float           # capacity = 1 - depth * phi
    fatigue_tau_s: float           # stimulation seconds
    recovery_tau_s: float

    def delays_ms(self, knee_deg: float) -> tuple[float, float]:
        """Rise and fall delays at a knee angle: a little shorter with the muscle longer."""
        scale = 1.0 + self.delay_angle_slope_per_deg * (knee_deg - REFERENCE_ANGLE_DEG)
        return self.rise_delay_ms * scale, self.fall_delay_ms * scale


def draw_subject(spec: SubjectSpec, rng: np.random.Generator) -> BiodexSubject:
    """Draw one subject's constants; ranges and sources in ``docs/simulator_biodex.md``."""
    leg_mass = 0.061 * spec.body_mass_kg * rng.uniform(0.75, 0.95)   # Winter shank+foot, atrophied
    leg_com = 0.5 * spec.shank_length_m * rng.uniform(0.9, 1.1)
    arm_moment = rng.uniform(2.5, 4.5)
    tare_error = rng.normal(0.0, 0.3)
    inertia = leg_mass * (leg_com**2 + (0.3 * spec.shank_length_m) ** 2) + rng.uniform(0.04, 0.08)
    reference = round(float(rng.uniform(60.0, 135.0)), 1)   # as written to trials.csv
    return BiodexSubject(
        subject=spec.subject,
        weight_a_nm=arm_moment + tare_error,
        weight_b_nm=-(leg_mass * GRAVITY * leg_com + arm_moment),
        leg_mass_kg=leg_mass, leg_com_m=leg_com, arm_moment_nm=arm_moment, inertia_kgm2=inertia,
        # End-range only: ≤ 0.1 N·m inside 20–80° (where the lab fits the weight curve), so the
        # fit of Eq. 4.3.7.1 to mid-range passive data is biased by < 1 % of a.
        elastic_ext_nm=rng.uniform(0.3, 0.9), elastic_ext_deg=10.0,
        elastic_ext_scale_deg=rng.uniform(3.0, 4.5),
        elastic_flex_nm=rng.uniform(0.6, 1.4), elastic_flex_deg=100.0,
        elastic_flex_scale_deg=rng.uniform(4.0, 5.5),
        viscous_nm_per_dps=rng.uniform(0.0005, 0.0015),
        viscous_cubic_nm_per_dps3=rng.uniform(1.0e-7, 1.8e-7),
        friction_nm=rng.uniform(0.15, 0.3), friction_scale_dps=2.0,
        peak_torque_nm=rng.uniform(11.0, 24.0),
        peak_angle_deg=rng.uniform(45.0, 60.0),
        torque_angle_width_deg=rng.uniform(60.0, 75.0),
        torque_angle_floor=0.1,
        hill_a=0.35,
        hill_omega_dps=258.0 * rng.uniform(0.85, 1.2),
        eccentric_max=1.3,
        reference_current_ma=reference,
        threshold_current_ma=reference * rng.uniform(0.4, 0.6),
        electrode_resistance_ohm=rng.uniform(700.0, 1300.0),
        rise_delay_ms=rng.uniform(25.0, 50.0),
        fall_delay_ms=rng.uniform(15.0, 35.0),
        delay_angle_slope_per_deg=-rng.uniform(0.001, 0.003),
        tau_rise_ms=rng.uniform(30.0, 70.0),
        tau_fall_ms=rng.uniform(50.0, 100.0),
        fatigue_depth=rng.uniform(0.55, 0.7),
        fatigue_tau_s=rng.uniform(100.0, 160.0),
        recovery_tau_s=rng.uniform(200.0, 400.0),
    )


# ----------------------------------------------------------------------------------------------
# Torque components
# ----------------------------------------------------------------------------------------------

def weight_torque_nm(knee_deg, a_nm: float, b_nm: float) -> np.ndarray:
    """003 Eq. 4.3.7.1, ``y = a + b cos θ`` with θ the knee flexion angle."""
    return a_nm + b_nm * np.cos(np.radians(knee_deg))


def passive_torque_nm(knee_deg, ext_velocity_dps, p: BiodexSubject) -> np.ndarray:
    """Passive joint resistance (extension positive): elastic end-range + viscous + friction."""
    knee = np.asarray(knee_deg, dtype=float)
    w = np.asarray(ext_velocity_dps, dtype=float)
    elastic = (-p.elastic_ext_nm * np.exp((p.elastic_ext_deg - knee) / p.elastic_ext_scale_deg)
               + p.elastic_flex_nm * np.exp((knee - p.elastic_flex_deg) / p.elastic_flex_scale_deg))
    viscous = -(p.viscous_nm_per_dps * w + p.viscous_cubic_nm_per_dps3 * w**3)
    friction = -p.friction_nm * np.tanh(w / p.friction_scale_dps)
    return elastic + viscous + friction


def inertial_torque_nm(knee_accel_dps2, inertia_kgm2: float) -> np.ndarray:
    """Recorded torque due to accelerating leg and arm: ``+I θ̈`` (θ flexion, torque extension).

    The leg obeys ``I·(-θ̈) = τ_muscle + τ_weight + τ_passive - τ_recorded``.
    """
    return inertia_kgm2 * np.radians(np.asarray(knee_accel_dps2, dtype=float))


def torque_angle_factor(knee_deg, p: BiodexSubject) -> np.ndarray:
    """Near-parabolic torque–angle curve peaking in mid range (seed 000 §4, Fig. 3)."""
    x = (np.asarray(knee_deg, dtype=float) - p.peak_angle_deg) / p.torque_angle_width_deg
    return np.maximum(p.torque_angle_floor, 1.0 - x**2)


def torque_velocity_factor(ext_velocity_dps, p: BiodexSubject) -> np.ndarray:
    """Hill's hyperbola ``(F+a)(v+b) = (F0+a) b`` in knee terms (seed 000 Eq. 6, a = 0.35 F0).

    Concentric (extending, w > 0): ``F/F0 = (1+a)/(1 + w/w_b) - a``; w_b ≈ 258 °/s gives the 35 %
    at 240 °/s of seed 000 Fig. 5. Eccentric (w < 0): rises to ``eccentric_max`` with twice the
    concentric slope at zero (a common Hill-type extension; the seeds measured no eccentric work).
    """
    w = np.asarray(ext_velocity_dps, dtype=float)
    conc = (1.0 + p.hill_a) / (1.0 + np.maximum(w, 0.0) / p.hill_omega_dps) - p.hill_a
    k = 2.0 * (1.0 + p.hill_a) / ((p.eccentric_max - 1.0) * p.hill_omega_dps)
    ecc = 1.0 + (p.eccentric_max - 1.0) * (1.0 - np.exp(-k * np.maximum(-w, 0.0)))
    return np.where(w >= 0.0, np.maximum(conc, 0.0), ecc)


def recruitment_factor(current_ma, p: BiodexSubject) -> np.ndarray:
    """Torque relative to that at the reference current: linear above threshold (003 §4.3.4)."""
    i = np.asarray(current_ma, dtype=float)
    return np.maximum(i - p.threshold_current_ma, 0.0) / (p.reference_current_ma
                                                          - p.threshold_current_ma)


def muscle_torque_nm(activation, knee_deg, ext_velocity_dps, current_ma, capacity,
                     p: BiodexSubject) -> np.ndarray:
    """The stimulated quadriceps' knee-extension torque (the replaceable torque generator).

    ``activation`` (0–1, Eq. 4.2.2.4) × peak torque × torque–angle × torque–velocity ×
    recruitment(current) × fatigue capacity. Any function with this signature can be passed as
    ``torque_model`` to :func:`simulate_trial` (e.g. the bundled Hill muscle model later).
    """
    return (np.asarray(activation) * p.peak_torque_nm * torque_angle_factor(knee_deg, p)
            * torque_velocity_factor(ext_velocity_dps, p) * recruitment_factor(current_ma, p)
            * np.asarray(capacity))


TorqueModel = Callable[..., np.ndarray]


def activation(t_s, onsets_s, offsets_s, rise_delays_s, fall_delays_s, tau_rise_s: float,
               tau_fall_s: float) -> np.ndarray:
    """Exact solution of 003 Eq. 4.2.2.4 (a_min = 0) for a sequence of stimulation trains.

    Train i drives activation toward 1 from ``onset + rise delay`` to ``offset + fall delay``
    (offset = the last pulse) with time constant ``tau_rise``, then it decays with ``tau_fall``.
    Trains must be in time order; activation is 0 before the first.
    """
    t = np.asarray(t_s, dtype=float)
    a = np.zeros_like(t)
    a_start = 0.0
    n = len(onsets_s)
    for i in range(n):
        s = onsets_s[i] + rise_delays_s[i]
        e = max(offsets_s[i] + fall_delays_s[i], s)
        nxt = onsets_s[i + 1] + rise_delays_s[i + 1] if i + 1 < n else np.inf
        up = (t >= s) & (t < e)
        a[up] = 1.0 - (1.0 - a_start) * np.exp(-(t[up] - s) / tau_rise_s)
        a_end = 1.0 - (1.0 - a_start) * np.exp(-(e - s) / tau_rise_s)
        down = (t >= e) & (t < nxt)
        a[down] = a_end * np.exp(-(t[down] - e) / tau_fall_s)
        a_start = a_end * np.exp(-(nxt - e) / tau_fall_s) if np.isfinite(nxt) else 0.0
    return a


# ----------------------------------------------------------------------------------------------
# Fatigue
# ----------------------------------------------------------------------------------------------

@dataclass
class FatigueState:
    """Fatigue level φ (0 fresh, → 1): rises with stimulation, recovers in rest.

    During stimulation ``dφ/dt = (1-φ)/τ_fatigue``; at rest ``dφ/dt = -φ/τ_recovery``; the muscle's
    capacity is ``1 - depth·φ``. τ_fatigue ≈ 100–160 s of stimulation and depth 0.55–0.7 give
    50–70 % of the initial torque after the 5-min protocol (150 s of stimulation).
    """

    p: BiodexSubject
    phi: float = 0.0
    time_s: float = -np.inf

    def rest_until(self, time_s: float) -> None:
        if np.isfinite(self.time_s) and time_s > self.time_s:
            self.phi *= np.exp(-(time_s - self.time_s) / self.p.recovery_tau_s)
        self.time_s = max(self.time_s, time_s)

    def stimulate(self, start_s: float, stop_s: float) -> float:
        """Advance through one train; return φ at its start."""
        self.rest_until(start_s)
        phi0 = self.phi
        self.phi = 1.0 - (1.0 - phi0) * np.exp(-(stop_s - start_s) / self.p.fatigue_tau_s)
        self.time_s = stop_s
        return phi0


def capacity(t_s, onsets_s, offsets_s, phi0, p: BiodexSubject) -> np.ndarray:
    """Fatigue capacity ``1 - depth·φ(t)`` within a file, from each train's starting φ."""
    t = np.asarray(t_s, dtype=float)
    phi = np.full_like(t, phi0[0] if len(phi0) else 0.0)
    for i in range(len(onsets_s)):
        nxt = onsets_s[i + 1] if i + 1 < len(onsets_s) else np.inf
        on = (t >= onsets_s[i]) & (t <= offsets_s[i])
        phi[on] = 1.0 - (1.0 - phi0[i]) * np.exp(-(t[on] - onsets_s[i]) / p.fatigue_tau_s)
        phi_end = 1.0 - (1.0 - phi0[i]) * np.exp(-(offsets_s[i] - onsets_s[i]) / p.fatigue_tau_s)
        rest = (t > offsets_s[i]) & (t < nxt)
        phi[rest] = phi_end * np.exp(-(t[rest] - offsets_s[i]) / p.recovery_tau_s)
    return 1.0 - p.fatigue_depth * phi


# ----------------------------------------------------------------------------------------------
# Dynamometer motion
# ----------------------------------------------------------------------------------------------

def move_profile(tau_s, distance_deg: float, speed_dps: float, ramp_s: float):
    """Position, speed, acceleration of one isokinetic move with raised-cosine ramps.

    Speed rises as ``w (1 - cos(π τ / ramp)) / 2`` over ``ramp`` seconds, holds ``w``, and falls
    symmetrically; the move lasts ``distance / w + ramp``. Returns ``(s_deg, v_dps, a_dps2)``.
    """
    tau = np.asarray(tau_s, dtype=float)
    w, r = speed_dps, ramp_s
    total = distance_deg / w + r

    def up(x):
        s = 0.5 * w * (x - r / np.pi * np.sin(np.pi * x / r))
        v = 0.5 * w * (1.0 - np.cos(np.pi * x / r))
        a = 0.5 * w * np.pi / r * np.sin(np.pi * x / r)
        return s, v, a

    s_up, v_up, a_up = up(np.clip(tau, 0.0, r))
    s_dn, v_dn, a_dn = up(np.clip(total - tau, 0.0, r))
    s_mid = 0.5 * w * r + w * (tau - r)
    s = np.select([tau < r, tau > total - r], [s_up, distance_deg - s_dn], s_mid)
    v = np.select([tau < r, tau > total - r], [v_up, v_dn], w)
    a = np.select([tau < r, tau > total - r], [a_up, -a_dn], 0.0)
    return np.clip(s, 0.0, distance_deg), v, a


@dataclass(frozen=True)
class IsokineticMotion:
    """The dynamometer's path: start flexed, ``n_cycles`` × (extend, pause, flex, pause).

    Times are file-relative seconds. The knee holds at ``flex_deg`` before ``start_s`` and after
    the last cycle.
    """

    velocity_dps: float
    flex_deg: float
    ext_deg: float
    start_s: float
    ramp_s: float
    pause_ext_s: float
    pause_flex_s: float
    n_cycles: int = 3

    @property
    def move_s(self) -> float:
        return (self.flex_deg - self.ext_deg) / self.velocity_dps + self.ramp_s

    @property
    def cycle_s(self) -> float:
        return 2 * self.move_s + self.pause_ext_s + self.pause_flex_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.n_cycles * self.cycle_s

    def extension_start_s(self, cycle: int) -> float:
        return self.start_s + cycle * self.cycle_s

    def extension_end_s(self, cycle: int) -> float:
        return self.extension_start_s(cycle) + self.move_s

    def evaluate(self, t_s):
        """Knee angle (deg), dθ/dt (°/s) and d²θ/dt² (°/s²) at file-relative times."""
        t = np.asarray(t_s, dtype=float)
        d = self.flex_deg - self.ext_deg
        rel = t - self.start_s
        inside = (rel >= 0.0) & (rel < self.n_cycles * self.cycle_s)
        tau = np.where(inside, np.mod(rel, self.cycle_s), 0.0)
        ext = tau < self.move_s
        t_flex0 = self.move_s + self.pause_ext_s
        flex = (tau >= t_flex0) & (tau < t_flex0 + self.move_s)
        s_e, v_e, a_e = move_profile(np.where(ext, tau, 0.0), d, self.velocity_dps, self.ramp_s)
        s_f, v_f, a_f = move_profile(np.where(flex, tau - t_flex0, 0.0), d, self.velocity_dps,
                                     self.ramp_s)
        knee = np.full_like(t, self.flex_deg)
        dknee = np.zeros_like(t)
        ddknee = np.zeros_like(t)
        m = inside & ext
        knee[m], dknee[m], ddknee[m] = self.flex_deg - s_e[m], -v_e[m], -a_e[m]
        m = inside & (tau >= self.move_s) & (tau < t_flex0)
        knee[m] = self.ext_deg
        m = inside & flex
        knee[m], dknee[m], ddknee[m] = self.ext_deg + s_f[m], v_f[m], a_f[m]
        return knee, dknee, ddknee

    def time_at_angle_s(self, cycle: int, knee_deg: float) -> float:
        """File-relative time the knee passes ``knee_deg`` while extending in ``cycle``."""
        d = self.flex_deg - knee_deg
        total = self.flex_deg - self.ext_deg
        if not 0.0 < d < total:
            raise ValueError(f"{knee_deg}° is outside the range of motion")
        w, r = self.velocity_dps, self.ramp_s
        if 0.5 * w * r <= d <= total - 0.5 * w * r:       # constant-velocity part: exact
            tau = r + (d - 0.5 * w * r) / w
        else:
            tau = brentq(lambda x: float(move_profile(x, total, w, r)[0]) - d, 0.0, self.move_s,
                         xtol=1e-12)
        return self.extension_start_s(cycle) + tau


def ramp_time_s(velocity_dps: float) -> float:
    """Acceleration ramp of the dynamometer: ``w/600`` s within 50–180 ms.

    Peak acceleration ``π w / (2 ramp)`` is then ~940 °/s² up to 108 °/s and ~2100 °/s² at
    240 °/s, where the ramp covers ~22° at each end (003 §4.3.7: "the Biodex machine had to slow
    before it reached the end of range"); 60° always lies in the constant-velocity part.
    """
    return float(np.clip(velocity_dps / 600.0, 0.05, 0.18))


# ----------------------------------------------------------------------------------------------
# Stimulation and the monitor
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StimTrain:
    """One stimulation train: pulses at 35 Hz from ``start_s`` while ``<= stop_s`` (file time).

    ``phi0`` is the fatigue level at its start; ``rise_delay_ms``/``fall_delay_ms`` the model's
    electromechanical delays for it.
    """

    start_s: float
    stop_s: float
    current_ma: float
    voltage_v: float
    phi0: float = 0.0
    rise_delay_ms: float = 40.0
    fall_delay_ms: float = 25.0
    cycle: int = -1                       # isokinetic extension it belongs to (-1: isometric)

    def pulse_times_s(self) -> np.ndarray:
        n = int(np.floor((self.stop_s - self.start_s) * PULSE_RATE_HZ + 1e-9)) + 1
        return self.start_s + np.arange(n) * PULSE_PERIOD_S

    @property
    def last_pulse_s(self) -> float:
        return float(self.pulse_times_s()[-1])


def sample_and_hold(t_s, pulse_times_s, amplitudes, droop_per_period: float = 0.02,
                    hold_s: float = PULSE_PERIOD_S) -> np.ndarray:
    """The monitor of Figure 4.3.6.1: rises to each pulse's amplitude, droops, released to 0.

    The output droops exponentially (``droop_per_period`` per 35 Hz period) and is released to 0
    when no pulse has come for ``hold_s`` (one period: the TTL pulse that would have come next).
    A pulse at time p shows from the first sample at or after p.
    """
    t = np.asarray(t_s, dtype=float)
    pulses = np.asarray(pulse_times_s, dtype=float)
    amps = np.asarray(amplitudes, dtype=float)
    if len(pulses) == 0:
        return np.zeros_like(t)
    j = np.searchsorted(pulses, t, side="right") - 1
    jj = np.clip(j, 0, None)
    dt = t - pulses[jj]
    tau = PULSE_PERIOD_S / -np.log(1.0 - droop_per_period)
    held = (j >= 0) & (dt < hold_s)
    return np.where(held, amps[jj] * np.exp(-dt / tau), 0.0)


# ----------------------------------------------------------------------------------------------
# One trial
# ----------------------------------------------------------------------------------------------

@dataclass
class TrialPlan:
    """Everything that defines one recording; times are file-relative seconds."""

    session: str
    trial: int
    active: bool
    rate_hz: int
    duration_s: float
    time0_s: float
    angle_deg: float | None            # nominal isometric angle (trials.csv)
    velocity_dps: float                # 0 isometric
    knee_deg: float = 60.0             # true static knee angle (isometric) / flexed end
    motion: IsokineticMotion | None = None
    trains: list[StimTrain] = field(default_factory=list)
    current_ma: float = float("nan")   # the trial's pulse amplitude (active)
    voltage_v: float = float("nan")
    deviation_pct: float = float("nan")
    time_min: float | None = None
    pulse_jitter: float = 0.002

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


@dataclass
class TrialSignals:
    """Noise-free arrays of one trial (file-relative time ``t_s``; sample k at time0 + k/rate)."""

    t_s: np.ndarray
    knee_deg: np.ndarray
    ext_velocity_dps: np.ndarray
    knee_accel_dps2: np.ndarray
    weight_nm: np.ndarray
    passive_nm: np.ndarray
    inertial_nm: np.ndarray
    activation: np.ndarray
    capacity: np.ndarray
    muscle_nm: np.ndarray
    torque_nm: np.ndarray            # weight + passive + inertial + muscle: what the Biodex records
    current_ma: np.ndarray           # monitor (sample-and-hold)
    voltage_v: np.ndarray
    pulses_s: list[np.ndarray]       # per train
    pulse_amplitudes_ma: list[np.ndarray]


def default_torque_model() -> TorqueModel:
    """The bundled quadriceps Hill model (seed 000 App. A, via :mod:`.model_torque`): simulated
    studies are physiologically consistent with the model the pipeline compares against.
    :func:`muscle_torque_nm`, the parametric generator, remains available as ``torque_model``."""
    from .model_torque import model_torque_nm

    return model_torque_nm


def simulate_trial(plan: TrialPlan, p: BiodexSubject, rng: np.random.Generator | None = None,
                   torque_model: TorqueModel | None = None,
                   droop_per_period: float = 0.02) -> TrialSignals:
    """Noise-free signals of one trial from explicit parameters.

    ``rng`` draws only the pulse-to-pulse amplitude jitter (``plan.pulse_jitter``, relative SD);
    without it the pulses are exactly the train's amplitude. Edge cases (no stimulation, a train
    running past the end of the file, a train starting before it) are plain plans.
    """
    t = np.arange(plan.n_samples) / plan.rate_hz
    if plan.motion is None:
        knee = np.full_like(t, plan.knee_deg)
        dknee = np.zeros_like(t)
        ddknee = np.zeros_like(t)
    else:
        knee, dknee, ddknee = plan.motion.evaluate(t)
    w = -dknee
    weight = weight_torque_nm(knee, p.weight_a_nm, p.weight_b_nm)
    passive = passive_torque_nm(knee, w, p)
    inertial = inertial_torque_nm(ddknee, p.inertia_kgm2)

    trains = sorted(plan.trains, key=lambda tr: tr.start_s)
    pulses, amps_ma, amps_v = [], [], []
    for tr in trains:
        pt = tr.pulse_times_s()
        jitter = 1.0 + (rng.normal(0.0, plan.pulse_jitter, len(pt)) if rng is not None
                        else np.zeros(len(pt)))
        pulses.append(pt)
        amps_ma.append(tr.current_ma * jitter)
        amps_v.append(tr.voltage_v * jitter)
    all_p = np.concatenate(pulses) if pulses else np.zeros(0)
    current = sample_and_hold(t, all_p, np.concatenate(amps_ma) if pulses else [],
                              droop_per_period)
    voltage = sample_and_hold(t, all_p, np.concatenate(amps_v) if pulses else [],
                              droop_per_period)

    if trains:
        on = np.array([tr.start_s for tr in trains])
        off = np.array([tr.last_pulse_s for tr in trains])
        act = activation(t, on, off, [tr.rise_delay_ms / 1e3 for tr in trains],
                         [tr.fall_delay_ms / 1e3 for tr in trains], p.tau_rise_ms / 1e3,
                         p.tau_fall_ms / 1e3)
        cap = capacity(t, on, off, [tr.phi0 for tr in trains], p)
        # The recruited fraction follows the train whose activation is current.
        idx = np.clip(np.searchsorted(on, t, side="right") - 1, 0, None)
        train_current = np.array([tr.current_ma for tr in trains])[idx]
    else:
        act = np.zeros_like(t)
        cap = np.ones_like(t)
        train_current = np.full_like(t, p.reference_current_ma)
    muscle = (torque_model or default_torque_model())(act, knee, w, train_current, cap, p)
    torque = weight + passive + inertial + muscle
    return TrialSignals(t, knee, w, ddknee, weight, passive, inertial, act, cap, muscle, torque,
                        current, voltage, pulses, amps_ma)


# ----------------------------------------------------------------------------------------------
# Truth: the definitions of 003 Table 4.3.6.1 and §4.3.7 on noise-free arrays
# ----------------------------------------------------------------------------------------------

def stim_samples(t_s: np.ndarray, pulse_times_s: np.ndarray) -> tuple[int | None, int | None]:
    """Sample indices of stimulation on (first pulse) and off (last pulse = last rise).

    The first sample at or after a pulse, as in :func:`sample_and_hold`.
    """
    if len(pulse_times_s) == 0:
        return None, None
    k_on = int(np.searchsorted(t_s, pulse_times_s[0], side="left"))
    k_off = int(np.searchsorted(t_s, pulse_times_s[-1], side="left"))
    n = len(t_s)
    return (k_on if k_on < n else None), (k_off if k_off < n else None)


def isometric_timing_parameters(torque_nm: np.ndarray, rate_hz: float, k_on: int, k_off: int,
                                k_next: int, time0_s: float = 0.0) -> dict:
    """003 Table 4.3.6.1 for one isometric contraction, on a (noise-free) net torque.

    ``k_on``/``k_off``: samples of stimulation on/off; ``k_next``: the next contraction's ``k_on``
    (or the file length). Choices where the table is not explicit: rest = mean of the ``rate``
    samples before ``k_on`` (fewer if the file starts later, at least 300); active torque = mean
    of samples ``k_on + 0.5 rate <= k < k_on + 1.5 rate``; Torque Stim Off = mean of samples
    ``k_off - 5 … k_off + 5``; "reached"/"declined to" use ``>=``/``<=``; torque on/declined are
    the first sample of the final run above/below the 0.1 N·m threshold lasting to ``k_off`` /
    ``k_next``.
    Times are ``time0 + k / rate``.
    """
    y = np.asarray(torque_nm, dtype=float)
    nan = float("nan")
    out = dict(torque_rest_nm=nan, time_torque_on_s=nan, active_torque_nm=nan, time_up50_s=nan,
               time_up95_s=nan, torque_stim_off_nm=nan, time_torque_declined_s=nan,
               time_down50_s=nan, time_down95_s=nan)
    rate = float(rate_hz)
    k0 = max(0, k_on - int(round(REST_WINDOW_S * rate)))
    p0, p1 = k_on + int(round(PLATEAU_WINDOW_S[0] * rate)), k_on + int(round(PLATEAU_WINDOW_S[1]
                                                                             * rate))
    if k_on - k0 < MIN_REST_SAMPLES or p1 > len(y) or k_off + STIM_OFF_HALF_WIDTH >= len(y):
        return out
    ts = lambda k: time0_s + k / rate  # noqa: E731
    rest = float(y[k0:k_on].mean())
    active = float(y[p0:p1].mean())
    out.update(torque_rest_nm=rest, active_torque_nm=active)
    seg = y[k_on:k_off + 1]
    below = np.flatnonzero(seg <= rest + TORQUE_ONSET_NM)
    k_t_on = k_on + (below[-1] + 1 if len(below) else 0)
    if k_t_on <= k_off:
        out["time_torque_on_s"] = ts(k_t_on)
    for frac, key in ((0.5, "time_up50_s"), (0.95, "time_up95_s")):
        hit = np.flatnonzero(seg - rest >= frac * (active - rest))
        if len(hit):
            out[key] = ts(k_on + hit[0])
    t_off = float(y[k_off - STIM_OFF_HALF_WIDTH:k_off + STIM_OFF_HALF_WIDTH + 1].mean())
    out["torque_stim_off_nm"] = t_off
    fall = y[k_off:k_next]
    above = np.flatnonzero(fall >= t_off - TORQUE_ONSET_NM)
    k_decl = k_off + (above[-1] + 1 if len(above) else 0)
    if k_decl < k_next:
        out["time_torque_declined_s"] = ts(k_decl)
    for frac, key in ((0.5, "time_down50_s"), (0.95, "time_down95_s")):
        hit = np.flatnonzero(fall <= t_off - frac * (t_off - rest))
        if len(hit):
            out[key] = ts(k_off + hit[0])
    return out


def reference_window(signals: TrialSignals, t_from_s: float, t_to_s: float) -> np.ndarray:
    """Samples in [t_from, t_to] where the knee extends through 60° ± 0.5° (003 §4.3.7)."""
    t = signals.t_s
    return np.flatnonzero((t >= t_from_s) & (t <= t_to_s) & (signals.ext_velocity_dps > 0)
                          & (np.abs(signals.knee_deg - REFERENCE_ANGLE_DEG)
                             <= REFERENCE_WINDOW_DEG))


def reference_angle_parameters(signals: TrialSignals, motion: IsokineticMotion, cycle: int,
                               k_on: int | None, k_off: int | None, rate_hz: float,
                               time0_s: float) -> dict:
    """003 §4.3.7 / seed 000 §3 quantities of one extension at the 60° reference angle."""
    t60 = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG)
    t_in = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG + REFERENCE_WINDOW_DEG)
    t_out = motion.time_at_angle_s(cycle, REFERENCE_ANGLE_DEG - REFERENCE_WINDOW_DEG)
    win = reference_window(signals, motion.extension_start_s(cycle), motion.extension_end_s(cycle))
    mean = lambda x: float(x[win].mean()) if len(win) else float("nan")  # noqa: E731
    out = dict(time_knee_60_s=time0_s + t60, n_window_samples=int(len(win)),
               active_torque_60_nm=mean(signals.torque_nm),
               net_torque_60_nm=mean(signals.muscle_nm),
               weight_torque_60_nm=mean(signals.weight_nm),
               passive_torque_60_nm=mean(signals.passive_nm + signals.inertial_nm),
               activation_60=mean(signals.activation))
    if k_on is None:
        out.update(stim_lead_ms=float("nan"), stim_on_through_window=False, lead_ge_100ms=False,
                   lead_ge_300ms=False)
        return out
    on_s = k_on / rate_hz
    off_s = (k_off if k_off is not None else len(signals.t_s)) / rate_hz
    lead_ms = (t60 - on_s) * 1e3
    through = bool(on_s <= t_in and off_s >= t_out)
    out.update(stim_lead_ms=lead_ms, stim_on_through_window=through,
               lead_ge_100ms=bool(through and lead_ms >= 100.0),
               lead_ge_300ms=bool(through and lead_ms >= 300.0))
    return out


def contraction_truth(plan: TrialPlan, signals: TrialSignals, subject: str) -> list[dict]:
    """One row per stimulation train touching the file (``biodex_contractions``)."""
    rows = []
    t = signals.t_s
    rate = plan.rate_hz
    trains = sorted(plan.trains, key=lambda tr: tr.start_s)
    ks = [stim_samples(t, pt) for pt in signals.pulses_s]
    n = len(t)
    for i, (tr, (k_on, k_off)) in enumerate(zip(trains, ks)):
        pulses = signals.pulses_s[i]
        starts_in = tr.start_s >= 0.0 and k_on is not None
        ends_in = k_off is not None and 0.0 <= pulses[-1] <= t[-1]
        k_next = next((k for k, _ in ks[i + 1:] if k is not None), n)
        isometric = plan.motion is None
        complete = bool(starts_in and ends_in and k_on >= MIN_REST_SAMPLES
                        and k_off + int(rate) <= k_next)
        knee_on = float(np.interp(max(tr.start_s, 0.0), t, signals.knee_deg))
        held = (k_on is not None) and starts_in
        row = dict(subject=subject, session=plan.session, trial=plan.trial, contraction=i + 1,
                   angle_deg=plan.angle_deg if isometric else float("nan"),
                   velocity_dps=plan.velocity_dps, knee_angle_deg=knee_on,
                   cycle=tr.cycle + 1 if tr.cycle >= 0 else 0,
                   starts_in_file=bool(starts_in), ends_in_file=bool(ends_in), complete=complete,
                   first_pulse_s=plan.time0_s + tr.start_s,
                   last_pulse_s=plan.time0_s + tr.last_pulse_s,
                   stim_on_s=plan.time0_s + k_on / rate if held else float("nan"),
                   stim_off_s=plan.time0_s + k_off / rate if ends_in else float("nan"),
                   n_pulses=int(len(pulses)),
                   current_ma=float(np.mean(signals.pulse_amplitudes_ma[i])),
                   monitor_current_ma=(float(signals.current_ma[k_on:k_off + 1].mean())
                                       if held and ends_in else float("nan")),
                   voltage_v=tr.voltage_v, rise_delay_ms=tr.rise_delay_ms,
                   fall_delay_ms=tr.fall_delay_ms, fatigue_phi=tr.phi0,
                   capacity=float(np.interp(max(tr.start_s, 0.0), t, signals.capacity)))
        timing = dict.fromkeys(["torque_rest_nm", "time_torque_on_s", "active_torque_nm",
                                "time_up50_s", "time_up95_s", "torque_stim_off_nm",
                                "time_torque_declined_s", "time_down50_s", "time_down95_s"],
                               float("nan"))
        if isometric and complete:
            timing = isometric_timing_parameters(signals.torque_nm, rate, k_on, k_off, k_next,
                                                 plan.time0_s)
        row.update(timing)
        # Table 4.3.6.2: Nett = Active - Weight, "weight" being the passive leg's static torque.
        row["weight_torque_nm"] = (float((signals.weight_nm + signals.passive_nm)[0])
                                   if isometric else float("nan"))
        row["net_torque_nm"] = row["active_torque_nm"] - row["weight_torque_nm"]
        row["muscle_plateau_nm"] = (float(signals.muscle_nm[k_on + int(0.5 * rate):
                                                          k_on + int(1.5 * rate)].mean())
                                    if isometric and complete else float("nan"))
        ref = dict(time_knee_60_s=float("nan"), stim_lead_ms=float("nan"),
                   stim_on_through_window=False, lead_ge_100ms=False, lead_ge_300ms=False,
                   active_torque_60_nm=float("nan"), net_torque_60_nm=float("nan"),
                   weight_torque_60_nm=float("nan"), passive_torque_60_nm=float("nan"),
                   activation_60=float("nan"), n_window_samples=0)
        if not isometric and tr.cycle >= 0:
            ref = reference_angle_parameters(signals, plan.motion, tr.cycle,
                                             k_on if held else None, k_off, rate, plan.time0_s)
        row.update(ref)
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------------------------
# Calibration, day conditions and measurement
# ----------------------------------------------------------------------------------------------

TORQUE_KNOWNS_NM = (0.0, 20.4, 40.8, 61.2, 81.6)      # hanging weights (003 §4.3.3, App. 3.1)
ANGLE_KNOWNS_DEG = (0.0, 30.0, 60.0, 90.0)            # arm positions
CURRENT_KNOWNS_MA = (0.0, 50.0, 100.0, 150.0)
VOLTAGE_KNOWNS_V = (0.0, 50.0, 100.0, 150.0)


def r_squared(known, reading) -> float:
    """R² of the least-squares line of known on reading (what the calibration reader reports)."""
    return float(np.corrcoef(np.asarray(reading, float), np.asarray(known, float))[0, 1] ** 2)


@dataclass(frozen=True)
class SessionCalibration:
    """The true transducers of one session and the calibration rows logged for them."""

    torque: Transducer
    angle: Transducer
    current: Transducer
    voltage: Transducer
    arm_offset_deg: float          # calibrated arm angle minus anatomical knee angle
    anatomical_reading_v: float
    poor: bool
    table: CalibrationTable

    def r2(self, channel: str) -> float:
        rows = [(k, r) for c, k, r in self.table.rows if c == channel]
        return r_squared([k for k, _ in rows], [r for _, r in rows])


def draw_calibration(rng: np.random.Generator, poor: bool = False) -> SessionCalibration:
    """Gains near the lab's (19.7 N·m/V, 19.8 °/V with offset, 50 mA/V) with per-session spread.

    Normal sessions log readings with 2 mV (torque, angle) / 1 mV reading noise (R² > 0.99999).
    A ``poor`` session has one hanging-weight reading 0.15 V off (a swinging weight), enough for
    R² < 0.999 (checked; the error grows until it is).
    """
    torque = Transducer(19.7 * (1 + rng.normal(0, 0.01)), rng.normal(0.0, 0.3))
    angle = Transducer(19.8 * (1 + rng.normal(0, 0.005)), rng.uniform(70.0, 85.0))
    current = Transducer(50.0 * (1 + rng.normal(0, 0.005)), rng.normal(0.0, 0.2))
    voltage = Transducer(25.0 * (1 + rng.normal(0, 0.005)), rng.normal(0.0, 0.2))
    table = CalibrationTable()
    table.add("torque", torque, TORQUE_KNOWNS_NM, rng, 0.002)
    if poor:
        base = list(table.rows)
        bad = 2 + int(rng.integers(0, 3))   # one of the three loaded readings
        error = 0.15
        while True:
            rows = list(base)
            c, k, r = rows[bad]
            rows[bad] = (c, k, round(r + error, 3))
            if r_squared([x[1] for x in rows], [x[2] for x in rows]) < 0.999:
                break
            error *= 1.25
        table.rows = rows
    table.add("angle", angle, ANGLE_KNOWNS_DEG, rng, 0.002)
    table.add("current", current, CURRENT_KNOWNS_MA, rng, 0.001)
    table.add("voltage", voltage, VOLTAGE_KNOWNS_V, rng, 0.001)
    # Goniometer check at 60° (003 §4.3.3): the arm reads 60 + offset; the offset is defined by
    # the logged (rounded) reading so that the lab's rule gives the true anatomical angle exactly.
    reading = round(float(angle.to_reading(REFERENCE_ANGLE_DEG + rng.normal(0.0, 2.5))), 3)
    table.add_row("anatomical", REFERENCE_ANGLE_DEG, reading)
    offset = angle.slope * reading + angle.intercept - REFERENCE_ANGLE_DEG
    return SessionCalibration(torque, angle, current, voltage, offset, reading, poor, table)


@dataclass(frozen=True)
class SessionDay:
    """Noise conditions of one laboratory day (003 §4.3.6 note 2: mains hum on a few days)."""

    hum: bool
    hum_amplitude_nm: float
    hum_amplitude_deg: float
    hum_hz: float
    torque_noise_nm: float
    angle_noise_deg: float = 0.03
    current_noise_ma: float = 0.05
    voltage_noise_v: float = 0.05
    spike_probability: float = 0.1


def draw_day(rng: np.random.Generator, hum: bool | None = None) -> SessionDay:
    hum = bool(rng.random() < 0.25) if hum is None else hum
    amp_nm, amp_deg = rng.uniform(0.3, 0.8), rng.uniform(0.1, 0.3)
    return SessionDay(hum=hum, hum_amplitude_nm=amp_nm if hum else 0.0,
                      hum_amplitude_deg=amp_deg if hum else 0.0,
                      hum_hz=50.0 + rng.normal(0.0, 0.02),
                      torque_noise_nm=rng.uniform(0.08, 0.12))


def scale_noise(day: SessionDay, factor: float) -> SessionDay:
    """The day with its white-noise SDs multiplied by ``factor`` (hum and spikes unchanged)."""
    return replace(day, torque_noise_nm=day.torque_noise_nm * factor,
                   angle_noise_deg=day.angle_noise_deg * factor,
                   current_noise_ma=day.current_noise_ma * factor,
                   voltage_noise_v=day.voltage_noise_v * factor)


def measure(signals: TrialSignals, plan: TrialPlan, cal: SessionCalibration, day: SessionDay,
            rng: np.random.Generator) -> tuple[np.ndarray, list[dict]]:
    """Add noise, hum and the odd spike; quantise through the transducers to 12-bit counts.

    Returns the (n, 4) counts in ``CHANNELS`` order and the spikes added (sample, amplitude).
    White torque noise of SD 0.08–0.12 N·m is "noise of up to 0.2 N·m" (003 §4.3.6 note 2).
    Spikes (one single-sample torque spike in ~10 % of files) avoid ±0.3 s around every
    stimulation edge so that they exercise filtering without moving the Table 4.3.6.1 times.
    """
    n = len(signals.t_s)
    tt = plan.time0_s + signals.t_s
    torque = signals.torque_nm + rng.normal(0.0, day.torque_noise_nm, n)
    arm = signals.knee_deg + cal.arm_offset_deg + rng.normal(0.0, day.angle_noise_deg, n)
    if day.hum:
        phase = rng.uniform(0.0, 2 * np.pi, 2)
        torque += day.hum_amplitude_nm * np.sin(2 * np.pi * day.hum_hz * tt + phase[0])
        arm += day.hum_amplitude_deg * np.sin(2 * np.pi * day.hum_hz * tt + phase[1])
    spikes = []
    if rng.random() < day.spike_probability:
        edges = [x for pt in signals.pulses_s for x in (pt[0], pt[-1])]
        k = int(rng.integers(0, n))
        amp = float(rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 6.0))
        if all(abs(signals.t_s[k] - e) > 0.3 for e in edges):
            torque[k] += amp
            spikes.append(dict(sample=k, time_s=plan.time0_s + k / plan.rate_hz,
                               amplitude_nm=amp))
    current = signals.current_ma + rng.normal(0.0, day.current_noise_ma, n)
    voltage = signals.voltage_v + rng.normal(0.0, day.voltage_noise_v, n)
    counts = np.column_stack([values_to_counts(torque, cal.torque),
                              values_to_counts(current, cal.current),
                              values_to_counts(voltage, cal.voltage),
                              values_to_counts(arm, cal.angle)])
    return counts, spikes


# ----------------------------------------------------------------------------------------------
# Session plans
# ----------------------------------------------------------------------------------------------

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


# ----------------------------------------------------------------------------------------------
# A subject
# ----------------------------------------------------------------------------------------------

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


def trial_truth(plan: TrialPlan, signals: TrialSignals, p: BiodexSubject, day: SessionDay,
                spikes: list) -> dict:
    """One ``biodex_trials`` row."""
    nan = float("nan")
    m = plan.motion
    row = dict(subject=p.subject, session=plan.session, trial=plan.trial, active=int(plan.active),
               motion="isometric" if m is None else "isokinetic",
               angle_deg=plan.angle_deg if plan.angle_deg is not None else nan,
               knee_angle_deg=plan.knee_deg if m is None else nan,
               velocity_dps=plan.velocity_dps,
               time_min=plan.time_min if plan.time_min is not None else nan,
               rate_hz=plan.rate_hz, n_samples=plan.n_samples, time0_s=plan.time0_s,
               duration_s=plan.duration_s,
               n_contractions=sum(1 for tr in plan.trains if tr.start_s >= 0.0),
               current_ma=plan.current_ma, voltage_v=plan.voltage_v,
               reference_current_ma=p.reference_current_ma,
               current_deviation_pct=plan.deviation_pct,
               beyond_limit=bool(plan.active and abs(plan.deviation_pct) > CURRENT_LIMIT_PCT),
               hum=day.hum, hum_amplitude_nm=day.hum_amplitude_nm,
               hum_amplitude_deg=day.hum_amplitude_deg, torque_noise_nm=day.torque_noise_nm,
               n_spikes=len(spikes),
               flex_deg=m.flex_deg if m else nan, ext_deg=m.ext_deg if m else nan,
               ramp_s=m.ramp_s if m else nan,
               weight_torque_nm=float(signals.weight_nm[0]) if m is None else nan,
               passive_torque_nm=float(signals.passive_nm[0]) if m is None else nan,
               weight_torque_60_nm=nan, passive_torque_60_nm=nan, torque_60_nm=nan)
    if m is not None:
        win = np.concatenate([reference_window(signals, m.extension_start_s(c),
                                               m.extension_end_s(c)) for c in range(m.n_cycles)])
        row.update(weight_torque_60_nm=float(signals.weight_nm[win].mean()),
                   passive_torque_60_nm=float((signals.passive_nm + signals.inertial_nm)[win]
                                              .mean()),
                   torque_60_nm=float(signals.torque_nm[win].mean()))
    return row


WEIGHT_FIELDS = ("weight_a_nm", "weight_b_nm", "leg_mass_kg", "leg_com_m", "arm_moment_nm",
                 "inertia_kgm2", "elastic_ext_nm", "elastic_ext_deg", "elastic_ext_scale_deg",
                 "elastic_flex_nm", "elastic_flex_deg", "elastic_flex_scale_deg",
                 "viscous_nm_per_dps", "viscous_cubic_nm_per_dps3", "friction_nm",
                 "friction_scale_dps")


def calibration_truth(subject: str, session: str, cal: SessionCalibration,
                      day: SessionDay) -> dict:
    return dict(subject=subject, session=session,
                torque_slope_nm_per_v=cal.torque.slope, torque_intercept_nm=cal.torque.intercept,
                angle_slope_deg_per_v=cal.angle.slope, angle_intercept_deg=cal.angle.intercept,
                current_slope_ma_per_v=cal.current.slope,
                current_intercept_ma=cal.current.intercept,
                voltage_slope_v_per_v=cal.voltage.slope, voltage_intercept_v=cal.voltage.intercept,
                anatomical_reading_v=cal.anatomical_reading_v, arm_offset_deg=cal.arm_offset_deg,
                torque_r2=cal.r2("torque"), angle_r2=cal.r2("angle"),
                current_r2=cal.r2("current"), voltage_r2=cal.r2("voltage"),
                poor_calibration=cal.poor, hum=day.hum, hum_amplitude_nm=day.hum_amplitude_nm,
                hum_amplitude_deg=day.hum_amplitude_deg, hum_hz=day.hum_hz,
                torque_noise_nm=day.torque_noise_nm, angle_noise_deg=day.angle_noise_deg)


def simulate_subject(spec: SubjectSpec, rng: np.random.Generator, out_dir: Path, scale: str,
                     compress: bool, torque_model: TorqueModel | None = None,
                     noise_scale: float = 1.0) -> SimOutput:
    """Write one subject's three Biodex sessions; return trials.csv rows and ``biodex_*`` truth.

    ``noise_scale`` multiplies the days' white torque, angle, current and voltage noise."""
    out_dir = Path(out_dir)
    p = draw_subject(spec, rng)
    cal_iso = draw_calibration(rng, poor=(spec.index, "isometric") == POOR_CALIBRATION)
    cal_isok = draw_calibration(rng, poor=(spec.index, "isokinetic") == POOR_CALIBRATION)
    day_iso = scale_noise(draw_day(rng), noise_scale)
    day_isok = scale_noise(draw_day(rng, hum=True if spec.index == 0 else None),  # the study always has hum
                           noise_scale)
    # The fatigue protocol followed the isometric session on the same day (003 §4.3.4).
    cals = {"isometric": cal_iso, "fatigue": cal_iso, "isokinetic": cal_isok}
    days = {"isometric": day_iso, "fatigue": day_iso, "isokinetic": day_isok}
    plans = plan_subject(spec, p, rng, scale)

    out = SimOutput()
    contractions, trials, spikes_rows = [], [], []
    for session in SESSIONS:
        cal, day = cals[session], days[session]
        cal.table.write(out_dir / calibration_name(spec.subject, session))
        for plan in plans[session]:
            signals = simulate_trial(plan, p, rng, torque_model)
            counts, spikes = measure(signals, plan, cal, day, rng)
            name = ads_name(spec.subject, session, plan.trial, compress)
            header = {"subject": spec.subject, "session": session, "trial": plan.trial,
                      "rate_hz": plan.rate_hz, "time0_s": float(plan.time0_s),
                      "mode": ("isometric" if plan.motion is None else "isokinetic")
                      + ("" if plan.active else " passive")}
            write_ads(out_dir / name, header, CHANNELS, counts, compress)
            row = trial_row(subject=spec.subject, session=session, trial=plan.trial, file=name,
                            calibration=calibration_name(spec.subject, session),
                            active=int(plan.active),
                            angle_deg=plan.angle_deg if plan.angle_deg is not None else "",
                            velocity_dps=plan.velocity_dps,
                            reference_current_ma=p.reference_current_ma)
            if plan.time_min is not None:
                row["time_min"] = plan.time_min
            out.trials.append(row)
            contractions.extend(contraction_truth(plan, signals, spec.subject))
            trials.append(trial_truth(plan, signals, p, day, spikes))
            spikes_rows.extend(dict(subject=spec.subject, session=session, trial=plan.trial, **s)
                               for s in spikes)

    out.add_truth("biodex_contractions", pd.DataFrame(contractions))
    out.add_truth("biodex_trials", pd.DataFrame(trials))
    params = {k: getattr(p, k) for k in p.__dataclass_fields__}
    out.add_truth("biodex_weight", pd.DataFrame([{"subject": p.subject,
                                                  **{k: params[k] for k in WEIGHT_FIELDS}}]))
    out.add_truth("biodex_muscle", pd.DataFrame([{k: v for k, v in params.items()
                                                  if k not in WEIGHT_FIELDS}]))
    out.add_truth("biodex_calibration", pd.DataFrame(
        [calibration_truth(spec.subject, s, cals[s], days[s]) for s in SESSIONS]))
    out.add_truth("biodex_spikes", pd.DataFrame(
        spikes_rows, columns=["subject", "session", "trial", "sample", "time_s", "amplitude_nm"]))
    return out
