"""FES-cycling sessions of the study simulator: two-computer recordings on a MOTOmed ergometer.

What is simulated (seed 003 §4.4.1–4.4.4; full description with every parameter in
``docs/simulator_cycling.md``):

* **Kinematics** (003 §4.2.1). Planar two-segment leg, hip fixed at ``(hip_x, hip_y)`` relative to
  the crank axle (x forward, y up), shank+foot braced as one segment hinged at the pedal axle, knee
  on the side that avoids hyperextension. Crank angle ``phi`` is measured from TDC in the direction
  of rotation, so the pedal is at ``l_c·(sin phi, cos phi)``. The left leg is the same leg at
  ``phi + 180°``.
* **Muscles** (003 §4.2.2). Two selectable generators (``muscle_model``):

  - ``"hill"`` (default; issue 5 item 7): the bundled muscle model of ``pipeline.models`` — Hill
    muscle–tendon units (quadriceps = vastus + rectus femoris, hamstrings, gluteals; literature
    architecture and moment arms, :class:`~pipeline.muscle.params.CyclingMuscleParams`) whose fibre
    ODE is integrated over each trial (:class:`HillTrial`) at the trial's true crank angles (with
    the crank's ripple), activation Eq. 4.2.2.4 from the trial's actual switching packets with the
    subject's delays and time constants. The group's ``strength_nm`` (drawn as before) scales the
    model's F0 so that the peak isometric moment in a reference posture equals it; fatigue scales
    strength. Exact for the truth: the truth is computed from the same :class:`HillTrial`.
  - ``"static"``: joint moment = strength · fatigue · activation(t) · force–length(joint angles),
    a Gaussian force–length factor with the quadriceps peaking at 45–60° knee flexion and
    10–23 N·m isometric strength (seed 000, Results, Fig. 3); no fibre/tendon dynamics.
* **Activation** (003 Eq. 4.2.2.4): first-order rise to 1 with ``tau_rise`` starting ``delay_on``
  after stimulation onset, first-order fall to ``a_min = 0`` with ``tau_fall`` starting
  ``delay_off`` after cessation. Solved in closed form between switching events.
* **Kinetics** (003 §4.2.3 with segment inertia neglected, as the thesis does for nett forces).
  Joint moments ``M`` (muscle + passive joint stiffness/damping + segment weight) give the force
  the foot exerts on the pedal by virtual work, ``J(q)^T F = Q`` with ``J = dP/dq`` the leg's
  Jacobian; the crank torque is then exactly Eq. 4.2.3.9 in the measured (down-positive)
  convention, ``tau = (Fx·cos phi + Fy_down·sin phi)·l_c`` (= ``Q·dq/dphi``). The sign was checked:
  at phi = 90° (pedal forward) a downward push gives positive (propulsive) torque. The force has a
  tangential part ``tau/l_c`` and a radial part set by the leg geometry.
* **Pedal transducers** (003 Eq. 4.4.4.1–4.4.4.2 inverted): ``shear = Fx cos p + Fy sin p``,
  ``normal = −Fx sin p + Fy cos p`` with ``p`` the absolute pedal angle (positive = inclined
  forward; the foot is braced to the shank so the pedal is always inclined backward, ``p < 0``).
  ``pedal_*`` potentiometer: pedal-to-crank angle ``beta = (p − phi) mod 360``, valid over
  [10°, 360°); for ``beta`` in [0°, 10°) the wiper returns from maximum to minimum and the value is
  garbage (003 §4.4.4).
* **Crank motion and the two clocks** (003 §4.4.1, raw-formats §6). Motor-driven 50 rpm with a
  twice-per-revolution ripple plus a once-per-revolution ripple driven by the muscle torque (its
  first crank-angle harmonic, lagging 90°: the speed rises after the torque peak). Computer 1
  receives packets at irregular ~16 ms intervals (gaps ≤ 26 ms, dropped packets, the odd
  100–200 ms stall) and switches stimulation at its own packet times. Computer 2 samples at 250 Hz
  on its own clock: ``t_c2 = ref_c2 + (t_c1 − ref_c1)·(1 + drift_ppm·1e−6)``.

Public building blocks: :class:`LegGeometry`, :func:`leg_kinematics`, :func:`joint_moments`,
:class:`HillTrial`, :func:`hill_steady_state_profile`, :func:`hill_unit_geometry`,
:func:`pedal_forces`, :func:`activation`, :func:`stimulation_flags`, :func:`c1_packet_times`,
:func:`true_crank_angle_deg`, :func:`true_crank_velocity_dps`, :func:`steady_state_power_w`,
:func:`best_onset_deg`, :func:`optimum_firing_angles`, :class:`TrialSpec` with
:func:`default_trial_spec` (explicit parameters for edge cases), :func:`simulate_trial`,
:func:`write_trial`, and the entry point :func:`simulate_subject`.

Truth tables (columns in ``docs/simulator_cycling.md`` §4): ``cycling_sessions``,
``cycling_trials``, ``cycling_bursts``, ``cycling_optimum``, ``cycling_profiles``,
``cycling_calibration``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import integrate, signal

from .common import (
    CalibrationTable, SimOutput, SubjectSpec, Transducer, ads_name, calibration_name,
    trial_row, volts_to_counts, write_ads, write_c1,
)

SESSIONS = ("cycling1", "cycling2", "cycling3")
MUSCLES = ("quadriceps", "hamstrings", "gluteals")
STIM_COLUMNS = {"quadriceps": "stim_q", "hamstrings": "stim_h", "gluteals": "stim_g"}
C2_CHANNELS = ["shear_r", "normal_r", "pedal_r", "shear_l", "normal_l", "pedal_l", "stim", "switch"]
C2_RATE_HZ = 250.0
NOMINAL_RPM = 50.0
G = 9.81

#: MOTOmed digital stream: 2160 crank counts per revolution (1/6° per count, count 0 at TDC), so
#: that the raw-formats §6 example (812 → 841 counts in 16.1 ms) is 50 rpm.
CRANK_COUNTS_PER_REV = 2160
CRANK_DEG_PER_COUNT = 360.0 / CRANK_COUNTS_PER_REV
VELOCITY_TRANSDUCER = Transducer(slope=0.125, intercept=-1.125)   # rpm per count; 409 ↔ 50 rpm
MOTOR_CURRENT_TRANSDUCER = Transducer(slope=0.01, intercept=-2.0)  # A per count; 377 ↔ 1.77 A

SWITCH_ANGLE_DEG = 320.0      # raw-formats §2: falling edge at 320°
SWITCH_LOW_WIDTH_DEG = 30.0   # "returning high some 30° later"
POT_GAP_DEG = 10.0            # potentiometer dead band (003 §4.4.4)
STIM_PULSE_HZ = 35.0          # 003 §4.4.1; only sets the ±8.5° uncertainty, pulses not modelled

#: Packet-interval model of Computer 1 (003 §4.4.1: ~16 ms, "generally less than 26 ms").
PACKET_MEAN_MS, PACKET_SD_MS, PACKET_MIN_MS, PACKET_MAX_MS = 15.6, 2.6, 9.0, 26.0

PROFILE_BIN_DEG = 2.0
N_POWER_REVOLUTIONS = 6       # raw-formats §5 default; 003 §4.4.4 "six complete revolutions"


# --------------------------------------------------------------------------------------------
# Leg geometry and kinematics (003 §4.2.1)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LegGeometry:
    """Segment lengths (m), hip position relative to the crank axle (m) and fixed body angles.

    ``trunk_recline_deg``: trunk leaning back from vertical (sets hip flexion = 90° + thigh
    elevation − recline). ``foot_plantarflexion_deg``: the braced ankle's plantarflexion beyond
    90°, which fixes the pedal's absolute inclination relative to the shank.
    """

    thigh_m: float
    shank_m: float
    crank_m: float
    hip_x_m: float
    hip_y_m: float
    trunk_recline_deg: float = 20.0
    foot_plantarflexion_deg: float = 20.0


def leg_kinematics(geom: LegGeometry, crank_deg) -> dict[str, np.ndarray]:
    """Closed-form segment angles, joint angles, Jacobian and ``dq/dphi`` at crank angles (deg).

    Generalised coordinates ``q = (alpha_t, alpha_s)``: absolute thigh (hip→knee) and shank
    (knee→pedal) angles, rad, counter-clockwise from the forward horizontal (Eq. 4.2.1.9–4.2.1.12;
    the knee-up solution is the one that avoids hyperextension). Returns arrays:
    ``alpha_t, alpha_s`` (rad), ``knee_flexion_deg``, ``hip_flexion_deg``, ``pedal_abs_deg`` (p),
    ``j11, j12, j21, j22`` (``dP/dq``, m), ``dq_t, dq_s`` (``dq/dphi``, rad/rad), ``valid``.
    """
    from ..muscle.cycling import leg_closed_form      # the model's leg, unreachable positions masked

    leg = leg_closed_form(geom.thigh_m, geom.shank_m, geom.crank_m, geom.hip_x_m, geom.hip_y_m,
                          crank_deg, geom.trunk_recline_deg)
    alpha_t, alpha_s = leg["alpha_t"], leg["alpha_s"]
    # Toe direction = shank direction rotated by (90° − plantarflexion); p positive = toe down.
    pedal_abs = -(np.rad2deg(alpha_s) + 90.0 - geom.foot_plantarflexion_deg)
    pedal_abs = np.mod(pedal_abs + 180.0, 360.0) - 180.0
    return {"alpha_t": alpha_t, "alpha_s": alpha_s, "pedal_abs_deg": pedal_abs,
            **{k: leg[k] for k in ("knee_flexion_deg", "hip_flexion_deg", "j11", "j12", "j21",
                                   "j22", "dq_t", "dq_s", "valid")}}


def min_knee_flexion_deg(geom: LegGeometry) -> float:
    """Knee flexion at the leg's most extended position (NaN if the pedal is out of reach)."""
    kin = leg_kinematics(geom, np.arange(0.0, 360.0, 0.5))
    if not kin["valid"].all():
        return float("nan")
    return float(kin["knee_flexion_deg"].min())


def feasible_hip(geom: LegGeometry, min_knee_deg: float = 45.0) -> LegGeometry:
    """The geometry itself if the pedal is in reach with the knee ≥ 20° flexed; otherwise the hip
    moved along its line to the crank axle until the most extended knee is ``min_knee_deg``
    (003 §4.4.3: "knees approximately 45 deg at their most extended position")."""
    k = min_knee_flexion_deg(geom)
    if np.isfinite(k) and k >= 20.0:
        return geom
    lt, ls = geom.thigh_m, geom.shank_m
    d_max = math.sqrt(lt**2 + ls**2 + 2 * lt * ls * math.cos(math.radians(min_knee_deg)))
    r = math.hypot(geom.hip_x_m, geom.hip_y_m)
    scale = (d_max - geom.crank_m) / r
    return replace(geom, hip_x_m=round(geom.hip_x_m * scale, 3), hip_y_m=round(geom.hip_y_m * scale, 3))


# --------------------------------------------------------------------------------------------
# Muscles, activation, passive joint moments (003 §4.2.2)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MuscleParams:
    """One muscle group's actuator: moments in N·m, angles in deg, times in s.

    ``strength_nm``: joint moment at full activation and optimal length (knee extension for
    quadriceps, knee flexion for hamstrings, hip extension for gluteals); hamstrings add a hip
    extension moment ``hip_ratio × strength``. ``fl_centre_deg``/``fl_width_deg``: Gaussian
    force–length factor over the group's length proxy (quadriceps: knee flexion; gluteals: hip
    flexion; hamstrings: hip flexion − 0.6·knee flexion, longer with the hip flexed and knee
    straight). Activation (Eq. 4.2.2.4): ``delay_on, tau_rise, delay_off, tau_fall``.
    """

    muscle: str
    strength_nm: float
    fl_centre_deg: float
    fl_width_deg: float
    delay_on_s: float
    tau_rise_s: float
    delay_off_s: float
    tau_fall_s: float
    hip_ratio: float = 0.0


@dataclass(frozen=True)
class PassiveParams:
    """Passive joint stiffness/damping and segment masses of one leg (003 §4.4.4 passive forces).

    Elastic moments pull the knee/hip towards their rest angles (N·m per deg); damping opposes
    joint angular velocity (N·m·s/rad); masses (kg) and centre-of-mass distances (m from the
    proximal joint) give the leg weight carried by the pedal.
    """

    knee_rest_deg: float
    knee_stiffness_nm_per_deg: float
    knee_damping_nms: float
    hip_rest_deg: float
    hip_stiffness_nm_per_deg: float
    hip_damping_nms: float
    thigh_mass_kg: float
    thigh_com_m: float
    shank_mass_kg: float
    shank_com_m: float


def length_proxy_deg(muscle: str, kin: dict) -> np.ndarray:
    """The joint-angle combination the group's force–length factor depends on (deg)."""
    if muscle == "quadriceps":
        return kin["knee_flexion_deg"]
    if muscle == "gluteals":
        return kin["hip_flexion_deg"]
    if muscle == "hamstrings":
        return kin["hip_flexion_deg"] - 0.6 * kin["knee_flexion_deg"]
    raise ValueError(f"unknown muscle group {muscle!r}")


def activation(t_s, on_s, off_s, params: MuscleParams, a0: float = 0.0) -> np.ndarray:
    """Muscle activation at times ``t_s`` for stimulation bursts [on_s[j], off_s[j]) (Eq. 4.2.2.4).

    Rise towards 1 with ``tau_rise`` from ``on + delay_on``; fall towards 0 with ``tau_fall`` from
    ``off + delay_off`` (never before that burst's rise starts). ``off_s`` may be ``inf`` (a burst
    that never ends). Exact closed-form solution between events; ``a0`` before the first event.
    """
    t = np.asarray(t_s, dtype=float)
    on = np.asarray(on_s, dtype=float)
    off = np.asarray(off_s, dtype=float)
    if on.size == 0:
        return np.full(t.shape, a0)
    rise = on + params.delay_on_s
    fall = np.maximum(off + params.delay_off_s, rise)
    ev_t = np.empty(2 * on.size)
    ev_t[0::2], ev_t[1::2] = rise, fall
    target = np.tile([1.0, 0.0], on.size)
    tau = np.tile([params.tau_rise_s, params.tau_fall_s], on.size)
    a_ev = np.empty_like(ev_t)
    a = a0
    for k in range(ev_t.size):  # two events per revolution: a loop over bursts, not samples
        if k:
            dt = ev_t[k] - ev_t[k - 1]
            a = target[k - 1] + (a - target[k - 1]) * (math.exp(-dt / tau[k - 1]) if np.isfinite(dt) else 0.0)
        a_ev[k] = a
    idx = np.searchsorted(ev_t, t, side="right") - 1
    i = np.clip(idx, 0, None)
    with np.errstate(over="ignore", invalid="ignore"):
        out = target[i] + (a_ev[i] - target[i]) * np.exp(-(t - ev_t[i]) / tau[i])
    return np.where(idx < 0, a0, out)


def joint_moments(muscle: MuscleParams | None, level, kin: dict, passive: PassiveParams,
                  crank_speed_rad_s) -> tuple[dict, dict]:
    """Knee-extension and hip-extension moments (N·m) of the muscle and of the passive leg.

    ``level`` = fatigue × activation (0–1, array). Returns ``(active, passive)`` dicts with keys
    ``knee_ext, hip_ext``; the leg's weight is added as generalised forces by :func:`generalised_forces`.
    """
    zero = np.zeros_like(kin["alpha_t"])
    act = {"knee_ext": zero, "hip_ext": zero}
    if muscle is not None:
        x = length_proxy_deg(muscle.muscle, kin)
        fl = np.exp(-((x - muscle.fl_centre_deg) / muscle.fl_width_deg) ** 2)
        m = muscle.strength_nm * np.asarray(level, dtype=float) * fl
        if muscle.muscle == "quadriceps":
            act = {"knee_ext": m, "hip_ext": zero}
        elif muscle.muscle == "hamstrings":
            act = {"knee_ext": -m, "hip_ext": muscle.hip_ratio * m}
        else:
            act = {"knee_ext": zero, "hip_ext": m}
    w = np.asarray(crank_speed_rad_s, dtype=float)
    knee_ext_rate = (kin["dq_s"] - kin["dq_t"]) * w     # d(knee extension)/dt = d(alpha_s - alpha_t)/dt
    hip_ext_rate = -kin["dq_t"] * w
    p = passive
    pas = {
        # flexed beyond rest → extending moment; damping opposes motion
        "knee_ext": p.knee_stiffness_nm_per_deg * (kin["knee_flexion_deg"] - p.knee_rest_deg)
        - p.knee_damping_nms * knee_ext_rate,
        "hip_ext": p.hip_stiffness_nm_per_deg * (kin["hip_flexion_deg"] - p.hip_rest_deg)
        - p.hip_damping_nms * hip_ext_rate,
    }
    return act, pas


def generalised_forces(moments: dict, kin: dict, passive: PassiveParams | None, thigh_m: float):
    """Generalised forces on (alpha_t, alpha_s) from joint moments (+ gravity if ``passive``).

    Power = M_ke·d(alpha_s − alpha_t)/dt + M_he·d(−alpha_t)/dt  ⇒  Q_t = −M_ke − M_he, Q_s = M_ke.
    Gravity: Q = −dU/dq with U = g[m_t r_t sin alpha_t + m_s (l_t sin alpha_t + r_s sin alpha_s)].
    """
    q_t = -moments["knee_ext"] - moments["hip_ext"]
    q_s = moments["knee_ext"] + 0.0
    if passive is not None:
        q_t = q_t - G * (passive.thigh_mass_kg * passive.thigh_com_m
                         + passive.shank_mass_kg * thigh_m) * np.cos(kin["alpha_t"])
        q_s = q_s - G * passive.shank_mass_kg * passive.shank_com_m * np.cos(kin["alpha_s"])
    return q_t, q_s


def pedal_forces(kin: dict, q_t, q_s, crank_deg, crank_m: float) -> dict[str, np.ndarray]:
    """Force of the foot on the pedal from generalised forces, by ``J^T F = Q`` (massless leg).

    Returns ``fx`` (forward +), ``fy_down`` (downwards +, the measured convention of 003 §4.4.4
    footnote 2), and ``crank_torque_nm`` from Eq. 4.2.3.9 written in that convention,
    ``tau = (fx cos phi + fy_down sin phi)·l_c`` (equal to ``Q·dq/dphi`` by virtual work).
    """
    j11, j12, j21, j22 = kin["j11"], kin["j12"], kin["j21"], kin["j22"]
    det = j11 * j22 - j21 * j12
    fx = (q_t * j22 - j21 * q_s) / det
    fy_down = -(j11 * q_s - j12 * q_t) / det
    phi = np.deg2rad(np.asarray(crank_deg, dtype=float))
    torque = (fx * np.cos(phi) + fy_down * np.sin(phi)) * crank_m
    return {"fx": fx, "fy_down": fy_down, "crank_torque_nm": torque}


def shear_normal(fx, fy_down, pedal_abs_deg):
    """Shear and normal pedal forces: Eq. 4.4.4.1–4.4.4.2 inverted (rotation by the pedal angle)."""
    p = np.deg2rad(pedal_abs_deg)
    return fx * np.cos(p) + fy_down * np.sin(p), -fx * np.sin(p) + fy_down * np.cos(p)


def stimulation_flags(crank_deg, onset_deg: float, offset_deg: float, gate=None) -> np.ndarray:
    """Computer 1's decision per packet: on iff the crank angle is in [onset, offset) (wrapping
    through TDC) and the stimulation period ``gate`` (bool array) is open."""
    c = np.mod(np.asarray(crank_deg, dtype=float), 360.0)
    width = (offset_deg - onset_deg) % 360.0
    on = np.mod(c - onset_deg, 360.0) < width
    return on if gate is None else on & gate


# --------------------------------------------------------------------------------------------
# Crank motion and clocks
# --------------------------------------------------------------------------------------------

CRANK_FIELDS = ("crank_t0_c1_s", "crank_theta0_deg", "crank_omega0_dps", "ripple2_frac",
                "ripple2_phase_deg", "ripple1_frac", "ripple1_phase_deg", "ripple1_start_c1_s",
                "ripple1_end_c1_s")


def _nominal_phase(row, t):
    return row["crank_theta0_deg"] + row["crank_omega0_dps"] * (np.asarray(t, dtype=float) - row["crank_t0_c1_s"])


def true_crank_angle_deg(truth_row, t_c1_s) -> np.ndarray:
    """The true cumulative crank angle (deg from TDC, not wrapped) at Computer 1 times ``t_c1_s``.

    ``truth_row`` is a ``cycling_trials`` row (or dict) with the :data:`CRANK_FIELDS`. With
    ``psi(t) = theta0 + omega0 (t − t0)`` and ``c(t) = clip(t, ripple1_start, ripple1_end)``::

        omega(t) = omega0 [1 + r2 cos(2 psi − p2) + r1·[start ≤ t ≤ end]·cos(psi − p1)]
        theta(t) = psi + (r2/2)(180/pi)[sin(2 psi − p2) − sin(2 theta0 − p2)]
                       + r1 (180/pi)[sin(psi(c(t)) − p1) − sin(psi(c(t0)) − p1)]

    so ``theta(t0) = theta0`` exactly. Wrap with ``% 360`` for the angle from TDC.
    """
    r = truth_row
    psi = _nominal_phase(r, t_c1_s)
    k = 180.0 / math.pi
    p2, p1 = math.radians(r["ripple2_phase_deg"]), math.radians(r["ripple1_phase_deg"])
    th0 = math.radians(r["crank_theta0_deg"])
    out = psi + 0.5 * r["ripple2_frac"] * k * (np.sin(2 * np.deg2rad(psi) - p2) - math.sin(2 * th0 - p2))
    if r["ripple1_frac"]:
        lo, hi = r["ripple1_start_c1_s"], r["ripple1_end_c1_s"]
        pc = np.deg2rad(_nominal_phase(r, np.clip(t_c1_s, lo, hi)))
        pc0 = math.radians(float(_nominal_phase(r, np.clip(r["crank_t0_c1_s"], lo, hi))))
        out = out + r["ripple1_frac"] * k * (np.sin(pc - p1) - math.sin(pc0 - p1))
    return out


def true_crank_velocity_dps(truth_row, t_c1_s) -> np.ndarray:
    """The true crank angular velocity (deg/s) at Computer 1 times (derivative of the angle)."""
    r = truth_row
    t = np.asarray(t_c1_s, dtype=float)
    psi = np.deg2rad(_nominal_phase(r, t))
    rel = 1.0 + r["ripple2_frac"] * np.cos(2 * psi - math.radians(r["ripple2_phase_deg"]))
    if r["ripple1_frac"]:
        inside = (t >= r["ripple1_start_c1_s"]) & (t <= r["ripple1_end_c1_s"])
        rel = rel + r["ripple1_frac"] * inside * np.cos(psi - math.radians(r["ripple1_phase_deg"]))
    return r["crank_omega0_dps"] * rel


def c1_to_c2(t_c1_s, session: dict):
    """Computer 2's clock at Computer 1 times: ``ref_c2 + (t_c1 − ref_c1)(1 + drift_ppm·1e-6)``."""
    return session["ref_c2_s"] + (np.asarray(t_c1_s, dtype=float) - session["ref_c1_s"]) * (
        1.0 + session["clock_drift_ppm"] * 1e-6)


def c2_to_c1(t_c2_s, session: dict):
    """Inverse of :func:`c1_to_c2`."""
    return session["ref_c1_s"] + (np.asarray(t_c2_s, dtype=float) - session["ref_c2_s"]) / (
        1.0 + session["clock_drift_ppm"] * 1e-6)


def c1_packet_times(rng: np.random.Generator, start_s: float, end_s: float,
                    drop_prob: float = 0.005, stall_at_s: float | None = None,
                    stall_ms: float = 150.0) -> tuple[np.ndarray, dict]:
    """Computer 1 packet reception times (s, exact multiples of 0.1 ms) in [start_s, end_s].

    Intervals ~ N(15.6, 2.6) ms clipped to [9, 26] ms (003 §4.4.1); each packet is lost with
    probability ``drop_prob``; if ``stall_at_s`` is given the first interval after it is lengthened
    by ``stall_ms``. Returns the times and ``{"dropped_s": times of the lost packets, "n_stalls"}``.
    """
    span_ms = (end_s - start_s) * 1e3
    n = int(span_ms / PACKET_MIN_MS) + 16
    gaps = np.clip(rng.normal(PACKET_MEAN_MS, PACKET_SD_MS, n), PACKET_MIN_MS, PACKET_MAX_MS)
    tenths = np.round(gaps * 10).astype(np.int64)
    t_tenths = int(round(start_s * 1e4)) + np.concatenate([[0], np.cumsum(tenths)])
    n_stalls = 0
    if stall_at_s is not None:
        k = int(np.searchsorted(t_tenths, stall_at_s * 1e4))
        if 0 < k < t_tenths.size:
            t_tenths[k:] += int(round(stall_ms * 10))
            n_stalls = 1
    t_tenths = t_tenths[t_tenths <= int(round(end_s * 1e4))]
    keep = rng.random(t_tenths.size) >= drop_prob
    keep[0] = True
    return t_tenths[keep] / 1e4, {"dropped_s": t_tenths[~keep] / 1e4, "n_stalls": n_stalls}


# --------------------------------------------------------------------------------------------
# The bundled muscle model as the muscle generator (issue 5 item 7; docs/simulator_cycling.md §2.2)
# --------------------------------------------------------------------------------------------

#: Muscle generators: ``"hill"`` — the bundled Hill model of ``pipeline.models`` (default);
#: ``"static"`` — the static law strength · fatigue · activation · Gaussian force–length.
MUSCLE_MODELS = ("hill", "static")
DEFAULT_MUSCLE_MODEL = "hill"
#: The model's resting activation floor (Eq. 4.2.2.4 a_min). Small, so an unstimulated
#: group adds < 0.02 N·m; non-zero so the lengthening branch (Eq. 4.2.2.2) stays defined.
HILL_A_MIN = 0.001
#: Reference posture for converting a group's ``strength_nm`` into the model's F0: the peak
#: isometric primary-joint moment at full activation over knee 0–120° (hip 60°; quadriceps and
#: hamstrings) or hip 0–120° (knee 60°; gluteals). Fixed, so strength does not depend on the seat.
HILL_REF_HIP_DEG, HILL_REF_KNEE_DEG = 60.0, 60.0
HILL_TABLE_DT_S = 0.005       # time step of the muscle–tendon length (cubic Hermite) table
HILL_OUTPUT_DT_S = 0.001      # time step of the fibre-length output (linear in between)
HILL_TCRIT = False
HILL_LEAD_S = 1.0             # the ODE starts at most this long before the first time asked for
HILL_PRE_S = 0.3              # ... and this long before the first activation rise
HILL_POST_TAU = 8.0           # it ends this many fall time constants after the last fall


def _check_model(model: str) -> str:
    if model not in MUSCLE_MODELS:
        raise ValueError(f"muscle_model must be one of {MUSCLE_MODELS}, not {model!r}")
    return model


@lru_cache(maxsize=None)
def _hill_group(muscle: str):
    """The model's units of one group at literature constants, their batch, and the F0 scale
    (model moment per N·m of ``strength_nm``)."""
    from ..muscle.cycling import muscle_units, unit_geometry
    from ..muscle.params import default_cycling
    from ..muscle.quadriceps import MTUBatch, isometric_equilibrium

    params = default_cycling()
    units = [u for _, u in muscle_units(params, [muscle])]
    q = params.muscles.quadriceps
    batch = MTUBatch.from_params(units, q.hill, q.force_length, q.sarcomere)
    sweep = np.linspace(0.0, 120.0, 481)
    if muscle == "gluteals":
        knee, hip = np.full_like(sweep, HILL_REF_KNEE_DEG), sweep
    else:
        knee, hip = sweep, np.full_like(sweep, HILL_REF_HIP_DEG)
    geo = [unit_geometry(params, u, knee, hip) for u in units]
    l_mt = np.stack([g[0] for g in geo], axis=1)
    force = isometric_equilibrium(batch, l_mt, np.ones_like(l_mt))["tendon_force"]
    if muscle == "gluteals":
        moment = (force * np.stack([g[2] for g in geo], axis=1)).sum(axis=1)
    else:
        moment = (force * np.stack([g[1] for g in geo], axis=1)).sum(axis=1)
        moment = -moment if muscle == "hamstrings" else moment     # knee flexion moment
    return params, units, batch, float(moment.max())


def _model_geometry(geom: LegGeometry):
    from ..muscle.cycling import CyclingGeometry
    return CyclingGeometry(geom.thigh_m, geom.shank_m, geom.crank_m, geom.hip_x_m, geom.hip_y_m)


def hill_unit_geometry(geom: LegGeometry, muscle: str, crank_deg) -> dict:
    """Muscle–tendon lengths ``l_mt`` (n, units), their crank-angle derivatives ``dl_dphi`` (m/rad)
    and the signed knee/hip moment arms (+ extension) of the group's model units at crank angles,
    from ``pipeline.models``' closed-form leg geometry (the same closed form as
    :func:`leg_kinematics`, checked equal in the tests)."""
    from ..muscle.cycling import leg_kinematics as model_kinematics, unit_geometry

    params, units, _, _ = _hill_group(muscle)
    kin = model_kinematics(_model_geometry(geom), crank_deg, geom.trunk_recline_deg)
    geo = [unit_geometry(params, u, kin["knee_flexion_deg"], kin["hip_flexion_deg"]) for u in units]
    knee_arm = np.stack([g[1] for g in geo], axis=-1)
    hip_arm = np.stack([g[2] for g in geo], axis=-1)
    # an extensor lengthens with flexion: d l_mt / d flexion = its extension arm
    dl = knee_arm * kin["dknee_dphi"][..., None] + hip_arm * kin["dhip_dphi"][..., None]
    return {"l_mt": np.stack([g[0] for g in geo], axis=-1), "dl_dphi": dl,
            "knee_arm": knee_arm, "hip_arm": hip_arm}


def _activation_events(on_s, off_s, muscle: MuscleParams, t0: float, a_min: float | None = None):
    """Eq. 4.2.2.4 switching events for the model with floor ``a_min``: ``a = a_min + (1 − a_min)·
    a_sim`` with ``a_sim`` the simulator's :func:`activation` (exact: both satisfy the same
    first-order equations). Returns lists ``(E, T, IT, A)`` (event time, target, 1/tau, value)
    starting with a resting event at ``t0``."""
    a_min = HILL_A_MIN if a_min is None else a_min
    on = np.asarray(on_s, dtype=float)
    off = np.asarray(off_s, dtype=float)
    ev, tgt, tau = [t0], [a_min], [muscle.tau_fall_s]
    if on.size:
        rise = on + muscle.delay_on_s
        fall = np.maximum(off + muscle.delay_off_s, rise)
        for r, f in zip(rise, fall):
            ev += [float(r), float(f)]
            tgt += [1.0, a_min]
            tau += [muscle.tau_rise_s, muscle.tau_fall_s]
    a_sim = activation(np.asarray(ev, dtype=float), on, off, muscle)
    a_ev = a_min + (1.0 - a_min) * a_sim
    a_ev[0] = a_min + (1.0 - a_min) * a_sim[0]
    return [float(x) for x in ev], tgt, [1.0 / x for x in tau], [float(x) for x in a_ev]


def _hill_activation(events, t) -> np.ndarray:
    ev, tgt, it, a_ev = (np.asarray(x, dtype=float) for x in events)
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(ev, t, side="right") - 1, 0, ev.size - 1)
    with np.errstate(over="ignore", invalid="ignore"):
        return tgt[k] + (a_ev[k] - tgt[k]) * np.exp((ev[k] - t) * it[k])


class HillTrial:
    """The model's state of one group over a time span: fibre lengths from the fibre ODE
    (LSODA on ``pipeline.models``' generated right-hand side) on a :data:`HILL_TABLE_DT_S` grid,
    driven by the muscle–tendon lengths at the true crank angles ``theta_fn(t)`` (with the
    crank's ripple) and by activation from the bursts. :meth:`moments` gives the knee/hip
    extension moments at any time in the span for ``strength_nm`` (fibre length interpolated
    linearly between grid points, everything else exact at the query time). The normalised
    Hill dynamics do not depend on F0 (tendon stiffness ∝ F0, a ∝ F0), so scaling strength —
    by the subject, the day or fatigue — scales the moments exactly."""

    def __init__(self, geom: LegGeometry, muscle: MuscleParams, theta_fn, omega_fn, on_s, off_s,
                 t_start: float, t_end: float):
        from ..muscle.quadriceps import compile_scalar_rhs, isometric_equilibrium
        from scipy import integrate

        params, units, batch, ref = _hill_group(muscle.muscle)
        self.geom, self.muscle, self.batch, self.theta_fn = geom, muscle, batch, theta_fn
        self.scale = muscle.strength_nm / ref
        on = np.asarray(on_s, dtype=float)
        off = np.asarray(off_s, dtype=float)
        self.events = _activation_events(on, off, muscle, t_start - HILL_LEAD_S - 1.0)
        # The fibre ODE runs over the active window only: from HILL_PRE_S before the first rise
        # to HILL_POST_TAU fall time constants after the last fall. Outside it the muscle is at
        # rest (activation ≈ a_min) and is taken at its isometric equilibrium (quasi-static).
        if on.size == 0:
            self.t_grid = None
            return
        rise = on + muscle.delay_on_s
        fall = np.maximum(off + muscle.delay_off_s, rise)
        t0 = max(t_start - HILL_LEAD_S, float(rise.min()) - HILL_PRE_S)
        t1 = min(t_end, float(fall.max()) + HILL_POST_TAU * muscle.tau_fall_s)
        if t1 <= t0:
            self.t_grid = None
            return
        n = int(math.ceil((t1 - t0) / HILL_TABLE_DT_S)) + 2
        tg = t0 + np.arange(n) * HILL_TABLE_DT_S
        t_out = t0 + np.arange(int(math.ceil((t1 - t0) / HILL_OUTPUT_DT_S)) + 1) * HILL_OUTPUT_DT_S
        ug = hill_unit_geometry(geom, muscle.muscle, np.mod(theta_fn(tg), 360.0))
        dl_dt = ug["dl_dphi"] * np.deg2rad(omega_fn(tg))[:, None]
        ns = {"T0": t0, "RATE": 1.0 / HILL_TABLE_DT_S, "NM": n - 2,
              "E": self.events[0], "TG": self.events[1], "IT": self.events[2], "AE": self.events[3]}
        pro = ["u = (t - T0) * RATE", "i = int(u)", "i = 0 if i < 0 else (NM if i > NM else i)",
               "s = u - i", "s2 = s * s", "s3 = s2 * s", "h00 = 2.0 * s3 - 3.0 * s2 + 1.0",
               "h10 = s3 - 2.0 * s2 + s", "h01 = 3.0 * s2 - 2.0 * s3", "h11 = s3 - s2",
               "k = bisect_right(E, t) - 1", "k = 0 if k < 0 else k",
               "g = TG[k] + (AE[k] - TG[k]) * exp((E[k] - t) * IT[k])"]
        lmt = []
        for j in range(len(units)):
            ns[f"P{j}"] = ug["l_mt"][:, j].tolist()
            ns[f"D{j}"] = (dl_dt[:, j] * HILL_TABLE_DT_S).tolist()
            lmt.append(f"h00 * P{j}[i] + h10 * D{j}[i] + h01 * P{j}[i + 1] + h11 * D{j}[i + 1]")
        rhs = compile_scalar_rhs(batch, "\n".join(pro), lmt, ["g"] * len(units), ns)
        a0 = _hill_activation(self.events, t0)
        y0 = isometric_equilibrium(batch, ug["l_mt"][0], np.full(len(units), float(a0)))["fibre_length"]
        self.t_grid = t_out
        kw = {}
        if HILL_TCRIT:
            ev = np.concatenate([rise, fall])
            kw["tcrit"] = np.sort(ev[(ev > t0) & (ev < t1)])
        self.fibre = integrate.odeint(rhs, y0, t_out, rtol=1e-6, atol=1e-9, ml=0, mu=0, mxstep=100000, **kw)

    def moments(self, t, kin_theta=None) -> tuple[np.ndarray, np.ndarray]:
        """Knee- and hip-extension moments (N·m) of the group at times ``t`` (full strength)."""
        from ..muscle.quadriceps import mtu_state

        from ..muscle.quadriceps import isometric_equilibrium

        t = np.asarray(t, dtype=float)
        theta = self.theta_fn(t) if kin_theta is None else kin_theta
        ug = hill_unit_geometry(self.geom, self.muscle.muscle, np.mod(theta, 360.0))
        a = np.broadcast_to(_hill_activation(self.events, t)[..., None], ug["l_mt"].shape)
        force = np.empty(ug["l_mt"].shape)
        inside = np.zeros(t.shape, dtype=bool)
        if self.t_grid is not None:
            inside = (t >= self.t_grid[0]) & (t <= self.t_grid[-1])
        if inside.any():
            l_f = np.stack([np.interp(t[inside], self.t_grid, self.fibre[:, j])
                            for j in range(self.fibre.shape[1])], axis=-1)
            force[inside] = mtu_state(self.batch, l_f, ug["l_mt"][inside], a[inside])["tendon_force"]
        if (~inside).any():
            force[~inside] = isometric_equilibrium(self.batch, ug["l_mt"][~inside], a[~inside])["tendon_force"]
        force = force * self.scale
        return (force * ug["knee_arm"]).sum(axis=-1), (force * ug["hip_arm"]).sum(axis=-1)


def hill_steady_state_profile(geom: LegGeometry, muscle: MuscleParams, onset_deg: float,
                              offset_deg: float, rpm: float = NOMINAL_RPM, n_per_rev: int = 360,
                              n_rev: int = 2) -> np.ndarray:
    """Net crank torque (N·m, at full ``strength_nm``) of the Hill generator at crank angles
    ``arange(n_per_rev)·360/n_per_rev``: constant ``rpm``, ideal switching exactly at the firing
    angles, one burst before revolution 0 and ``n_rev`` revolutions, the last one kept (the
    transient has decayed: the activation carried over a revolution is < 1 % and the fibres
    follow within ~0.1 s).
    Cached per geometry, muscle shape, angles and speed; linear in strength."""
    unit = _hill_profile(geom, replace(muscle, strength_nm=1.0), float(onset_deg) % 360.0,
                         float(offset_deg) % 360.0, float(rpm), int(n_per_rev), int(n_rev))
    return muscle.strength_nm * unit


@lru_cache(maxsize=20000)
def _hill_profile(geom, muscle, onset_deg, offset_deg, rpm, n_per_rev, n_rev):
    omega = rpm * 6.0
    period = 360.0 / omega
    k = np.arange(-1, n_rev + 1)
    on = onset_deg / omega + k * period
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    theta_fn = lambda t: omega * np.asarray(t, dtype=float)
    omega_fn = lambda t: np.full(np.shape(t), omega)
    t_last = (n_rev - 1) * period + np.arange(n_per_rev) * period / n_per_rev
    trial = HillTrial(geom, muscle, theta_fn, omega_fn, on, off, -period, n_rev * period)
    m_knee, m_hip = trial.moments(t_last)
    kin = _kin_cache(geom, n_per_rev)
    q_t, q_s = generalised_forces({"knee_ext": m_knee, "hip_ext": m_hip}, kin, None, geom.thigh_m)
    out = q_t * kin["dq_t"] + q_s * kin["dq_s"]
    out.setflags(write=False)
    return out


def hill_quasi_static_profile(geom: LegGeometry, muscle: MuscleParams, onset_deg: float,
                              offset_deg: float, rpm: float = NOMINAL_RPM, n_per_rev: int = 360) -> np.ndarray:
    """Steady-state activation (Eq. 4.2.2.4, ideal switching at the firing angles) × the units'
    isometric crank torque at full activation × strength: a cheap, quasi-static stand-in for
    :func:`hill_steady_state_profile` (no force–velocity, no fibre dynamics), used only to size
    and phase the crank's muscle-driven speed ripple, whose gain is itself a made-up constant."""
    omega = rpm * 6.0
    period = 360.0 / omega
    t = (2 * n_per_rev + np.arange(n_per_rev)) * (period / n_per_rev)
    on = (onset_deg % 360.0) / omega + np.arange(-1, 4) * period
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    a = activation(t, on, off, muscle)
    return muscle.strength_nm * a * _hill_iso_cached(geom, muscle.muscle, n_per_rev)


@lru_cache(maxsize=512)
def _hill_iso_cached(geom, muscle, n_per_rev):
    out = hill_isometric_unit_torque(geom, muscle, n_per_rev)
    out.setflags(write=False)
    return out


def hill_isometric_unit_torque(geom: LegGeometry, muscle: str, n_per_rev: int = 720) -> np.ndarray:
    """Crank torque (N·m per N·m of strength) of the group's model units held isometric at full
    activation at each crank angle: the sign of the group's torque per unit activation, used for
    its propulsive arc."""
    from ..muscle.quadriceps import isometric_equilibrium

    _, _, batch, ref = _hill_group(muscle)
    ug = hill_unit_geometry(geom, muscle, np.arange(n_per_rev) * (360.0 / n_per_rev))
    force = isometric_equilibrium(batch, ug["l_mt"], np.ones_like(ug["l_mt"]))["tendon_force"] / ref
    kin = _kin_cache(geom, n_per_rev)
    q_t, q_s = generalised_forces({"knee_ext": (force * ug["knee_arm"]).sum(axis=1),
                                   "hip_ext": (force * ug["hip_arm"]).sum(axis=1)}, kin, None, geom.thigh_m)
    return q_t * kin["dq_t"] + q_s * kin["dq_s"]


# --------------------------------------------------------------------------------------------
# Steady-state power and the optimum firing angles
# --------------------------------------------------------------------------------------------

def steady_state_power_w(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                         onset_deg: float, offset_deg: float, rpm: float = NOMINAL_RPM,
                         level: float = 1.0, n_per_rev: int = 360,
                         model: str = DEFAULT_MUSCLE_MODEL) -> float:
    """Mean net (muscle) power over one steady-state revolution at constant ``rpm`` with ideal
    switching exactly at the firing angles (static: 3 revolutions run in, the 4th averaged;
    hill: :func:`hill_steady_state_profile`)."""
    prof = steady_state_torque_profile(geom, muscle, passive, onset_deg, offset_deg, rpm, level,
                                       n_per_rev, model)
    return float(prof.mean() * rpm * 2 * math.pi / 60.0)


def steady_state_torque_profile(geom, muscle, passive, onset_deg, offset_deg, rpm=NOMINAL_RPM,
                                level=1.0, n_per_rev=360, model: str = DEFAULT_MUSCLE_MODEL) -> np.ndarray:
    """Net crank torque (N·m) at crank angles ``arange(n_per_rev)·360/n_per_rev`` in steady state
    (``level`` scales strength: fatigue)."""
    if _check_model(model) == "hill":
        return level * hill_steady_state_profile(geom, muscle, onset_deg, offset_deg, rpm, n_per_rev)
    omega = rpm * 6.0  # deg/s
    rev_s = 360.0 / omega
    n_rev = 4
    phi = np.arange(n_rev * n_per_rev) * (360.0 / n_per_rev)
    t = phi / omega
    k = np.arange(n_rev + 1)
    on = (onset_deg % 360.0) / omega + k * rev_s - rev_s
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    a = activation(t, on, off, muscle)[-n_per_rev:]
    # The net torque is linear in activation: torque per unit activation is a fixed profile.
    return level * a * _unit_torque(geom, muscle, passive, n_per_rev)


def _unit_torque(geom, muscle, passive, n_per_rev):
    key = ("unit", geom, muscle.muscle, muscle.strength_nm, muscle.fl_centre_deg,
           muscle.fl_width_deg, muscle.hip_ratio, n_per_rev)
    if key not in _KIN_CACHE:
        kin = _kin_cache(geom, n_per_rev)
        act, _ = joint_moments(muscle, np.ones(n_per_rev), kin, passive, 0.0)
        q_t, q_s = generalised_forces(act, kin, None, geom.thigh_m)
        _KIN_CACHE[key] = q_t * kin["dq_t"] + q_s * kin["dq_s"]
    return _KIN_CACHE[key]


_KIN_CACHE: dict = {}


def _kin_cache(geom: LegGeometry, n_per_rev: int) -> dict:
    key = (geom, n_per_rev)
    if key not in _KIN_CACHE:
        if len(_KIN_CACHE) > 256:
            _KIN_CACHE.clear()
        _KIN_CACHE[key] = leg_kinematics(geom, np.arange(n_per_rev) * (360.0 / n_per_rev))
    return _KIN_CACHE[key]


def _argmax_angle(f, centre: float, half_range: float, step: float = 3.0,
                  tol: float = 0.01, brent: bool = False) -> tuple[float, float]:
    """Maximise f over angles centre ± half_range: grid search, then golden-section to ``tol``°
    (``brent``: bounded Brent — parabolic steps — to ``tol``°, fewer evaluations)."""
    grid = centre + np.arange(-half_range, half_range + step / 2, step)
    vals = np.array([f(x) for x in grid])
    i = int(np.argmax(vals))
    while brent and (i == 0 or i == grid.size - 1) and np.ptp(grid) < 300.0:
        # (Brent search: the grid is narrower) maximum at an end: extend the grid that way
        new = grid[i] + np.sign(i - 0.5) * step * np.arange(1, 5)
        grid = np.concatenate([grid, new]) if i else np.concatenate([new[::-1], grid])
        vals = np.concatenate([vals, [f(x) for x in new]]) if i else np.concatenate([[f(x) for x in new[::-1]], vals])
        i = int(np.argmax(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if brent:
        from scipy import optimize
        r = optimize.minimize_scalar(lambda x: -f(x), bounds=(lo, hi), method="bounded",
                                     options={"xatol": tol})
        x, fx = float(r.x), -float(r.fun)
        if fx < vals[i]:                      # keep the grid point if it is better
            x, fx = float(grid[i]), float(vals[i])
        return float(x % 360.0), fx
    gr = (math.sqrt(5) - 1) / 2
    c, d = hi - gr * (hi - lo), lo + gr * (hi - lo)
    fc, fd = f(c), f(d)
    while hi - lo > tol:
        if fc > fd:
            hi, d, fd = d, c, fc
            c = hi - gr * (hi - lo)
            fc = f(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + gr * (hi - lo)
            fd = f(d)
    x = (lo + hi) / 2
    return float(x % 360.0), float(f(x))


def positive_arc(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                 model: str = DEFAULT_MUSCLE_MODEL) -> tuple[float, float]:
    """Start and end (deg) of the longest crank arc where the group's torque per unit activation
    is positive (the propulsive arc; hill: the units held isometric at full activation)."""
    n = 720
    if _check_model(model) == "hill":
        pos = hill_isometric_unit_torque(geom, muscle.muscle, n) > 0
    else:
        kin = _kin_cache(geom, n)
        act, _ = joint_moments(muscle, np.ones(n), kin, passive, 0.0)
        q_t, q_s = generalised_forces(act, kin, None, geom.thigh_m)
        pos = (q_t * kin["dq_t"] + q_s * kin["dq_s"]) > 0
    if pos.all() or not pos.any():
        return 0.0, 359.5
    start = int(np.argmax(~pos))           # rotate so index 0 is negative
    rolled = np.roll(pos, -start)
    best, best_len, i = (0, 0), 0, 0
    while i < n:
        if rolled[i]:
            j = i
            while j < n and rolled[j]:
                j += 1
            if j - i > best_len:
                best, best_len = (i, j), j - i
            i = j
        else:
            i += 1
    a = ((best[0] + start) % n) * 360.0 / n
    b = ((best[1] + start) % n) * 360.0 / n
    return a, b


#: Grid step (deg) of the optimum search per generator, before golden-section refinement to
#: :data:`GOLDEN_TOL_DEG` (the Hill generator costs ~10 ms per evaluation, the static law µs).
SEARCH_STEP_DEG = {"static": 3.0, "hill": 15.0}
GOLDEN_TOL_DEG = {"static": 0.01, "hill": 0.05}
BRENT = {"static": False, "hill": True}
SEARCH_HALF_RANGE_DEG = {"static": 90.0, "hill": 60.0}


def best_onset_deg(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                   sweep_offset_deg: float, rpm: float = NOMINAL_RPM,
                   model: str = DEFAULT_MUSCLE_MODEL) -> tuple[float, float]:
    """Onset angle (deg) maximising steady-state net power with the offset held, and that power (W)."""
    _check_model(model)
    if model == "hill":        # the optimum of the unit-strength muscle, scaled (power ∝ strength)
        x, p = _hill_best_onset(geom, replace(muscle, strength_nm=1.0), float(sweep_offset_deg), float(rpm))
        return x, p * muscle.strength_nm

    def p_on(x):
        return steady_state_power_w(geom, muscle, passive, x, sweep_offset_deg, rpm, model=model)
    arc_a, _ = positive_arc(geom, muscle, passive, model)
    return _argmax_angle(p_on, arc_a, 90.0, SEARCH_STEP_DEG[model], GOLDEN_TOL_DEG[model])


@lru_cache(maxsize=1024)
def _hill_best_onset(geom, unit_muscle, sweep_offset_deg, rpm):
    def p_on(x):
        return steady_state_power_w(geom, unit_muscle, None, x, sweep_offset_deg, rpm, model="hill")
    arc_a, _ = positive_arc(geom, unit_muscle, None, "hill")
    return _argmax_angle(p_on, arc_a, SEARCH_HALF_RANGE_DEG["hill"], SEARCH_STEP_DEG["hill"],
                         GOLDEN_TOL_DEG["hill"], True)


def optimum_firing_angles(geom: LegGeometry, muscle: MuscleParams, passive: PassiveParams,
                          sweep_offset_deg: float, sweep_onset_deg: float | None = None,
                          rpm: float = NOMINAL_RPM, best_onset: tuple | None = None,
                          model: str = DEFAULT_MUSCLE_MODEL) -> dict:
    """Best onset (offset held at ``sweep_offset_deg``) and best offset (onset held at
    ``sweep_onset_deg``, default the best onset) maximising steady-state net power at full
    strength, constant ``rpm`` and ideal switching exactly at the angles (so these are the crank
    angles where stimulation actually switches). ``best_onset``: a precomputed
    :func:`best_onset_deg` result."""
    best_on, p_best_on = best_onset or best_onset_deg(geom, muscle, passive, sweep_offset_deg, rpm, model)
    if sweep_onset_deg is None:
        sweep_onset_deg = best_on

    def p_off(x):
        return steady_state_power_w(geom, muscle, passive, sweep_onset_deg, x, rpm, model=model)
    best_off, p_best_off = _argmax_angle(p_off, sweep_offset_deg, SEARCH_HALF_RANGE_DEG[model], SEARCH_STEP_DEG[model],
                                         GOLDEN_TOL_DEG[model], BRENT[model])
    return {"best_onset_deg": best_on, "power_at_best_onset_w": p_best_on,
            "best_offset_deg": best_off, "power_at_best_offset_w": p_best_off,
            "offset_sweep_onset_deg": float(sweep_onset_deg)}


def expected_switch_lag_deg(rpm: float = NOMINAL_RPM) -> float:
    """Mean crank rotation between the set angle and the packet that switches (renewal theory:
    mean residual interval = E[Δ²]/(2E[Δ]), ignoring drops/stalls), plus half a crank count."""
    lag_s = (PACKET_MEAN_MS**2 + PACKET_SD_MS**2) / (2 * PACKET_MEAN_MS) / 1e3
    return rpm * 6.0 * lag_s + CRANK_DEG_PER_COUNT / 2


def onset_sweep_offset_deg(arc_end_deg: float, muscle: MuscleParams,
                           model: str = DEFAULT_MUSCLE_MODEL, rpm: float = NOMINAL_RPM) -> float:
    """The offset the operator holds during the onset sweep (set angle, multiple of 5°): 15°
    before the end of the propulsive arc; with the Hill generator also the crank rotation
    during the group's offset delay and fall time constant, because its force outlasts the
    stimulus by about that much (with the static law's arc end the held offset lay ~60° past
    the Hill optimum and some onset sweeps had no positive power)."""
    lead = 15.0
    if _check_model(model) == "hill":
        lead += rpm * 6.0 * (muscle.delay_off_s + muscle.tau_fall_s)
    return float(round5(arc_end_deg - lead))


def round5(x: float) -> int:
    return int(5 * round(x / 5.0)) % 360


# --------------------------------------------------------------------------------------------
# One trial
# --------------------------------------------------------------------------------------------

#: TrialSpec's white-noise SDs, all multiplied by ``nmes simulate --noise-scale``
WHITE_NOISE_FIELDS = ("force_noise_v", "pot_noise_v", "velocity_noise_rpm",
                      "motor_current_noise_a", "digital_noise_v")


@dataclass
class TrialSpec:
    """Every parameter of one cycling trial (all times on Computer 1's clock, s).

    ``muscle``/``onset_deg``/``offset_deg`` None: a passive trial. ``gate_on_c1_s``/``gate_off_c1_s``:
    the stimulation period (``-inf``/``inf`` for continuous stimulation, e.g. session 1 or
    "stimulation that never ends"). ``fatigue``: ``(f0, f_inf, tau_s, t_ref_c1_s)`` giving
    ``f(t) = f_inf + (f0 − f_inf)·exp(−(t − t_ref)/tau)`` (``tau = inf``: constant ``f0``).
    ``crank``: ``crank_theta0_deg, crank_omega0_dps, ripple2_frac, ripple2_phase_deg`` (the
    muscle ripple ``ripple1_*`` is derived from the torque unless given). ``clock``: the session's
    ``ref_c1_s, ref_c2_s, clock_drift_ppm``. ``drop_switch_edges``: indices (in recording order) of
    switch pulses to suppress (a missing switch edge). ``muscle_model``: the muscle generator
    (:data:`MUSCLE_MODELS`; ``"hill"`` the bundled model, ``"static"`` the static law).
    """

    subject: str
    session: str
    trial: int
    geometry: LegGeometry
    passive_r: PassiveParams
    passive_l: PassiveParams
    muscle: MuscleParams | None
    onset_deg: float | None
    offset_deg: float | None
    rec_start_c1_s: float
    rec_end_c1_s: float
    c2_start_c1_s: float
    c2_end_c1_s: float
    clock: dict
    crank: dict
    transducers: dict
    pot_volts: dict                       # side -> (v_lo, v_hi)
    gate_on_c1_s: float | None = None
    gate_off_c1_s: float | None = None
    fatigue: tuple = (1.0, 1.0, math.inf, 0.0)
    drop_prob: float = 0.005
    stall_at_c1_s: float | None = None
    stall_ms: float = 150.0
    force_noise_v: float = 0.012
    pot_noise_v: float = 0.003
    velocity_noise_rpm: float = 0.15       # Computer 1's velocity reading
    motor_current_noise_a: float = 0.02    # Computer 1's motor current reading
    digital_noise_v: float = 0.01          # Computer 2's stim and switch channels
    hum_amplitude_v: float = 0.0
    n_spikes: int = 0
    switch_high_v: float = 5.0
    stim_high_v: float = 5.0
    ripple_gain_per_nm: float = 0.0015
    motor_idle_a: float = 1.8
    motor_a_per_nm: float = 0.08
    drop_switch_edges: tuple = ()
    pre_roll_s: float = 2.0
    extra: dict = field(default_factory=dict)
    muscle_model: str = DEFAULT_MUSCLE_MODEL


@dataclass
class TrialResult:
    """One simulated trial: what the two computers wrote, the truth row, bursts, the 2° net-torque
    profile and the noise-free signals at Computer 2's samples (``arrays``, for tests)."""

    c1_time_ms: np.ndarray
    c1_columns: dict
    c2_time0_s: float
    c2_counts: np.ndarray
    c2_volts: np.ndarray
    truth: dict
    bursts: pd.DataFrame
    profile: np.ndarray | None          # net torque in 2° bins (None for passive trials)
    arrays: dict                         # noise-free signals at C2 samples, for tests


def fatigue_at(fatigue: tuple, t_c1_s) -> np.ndarray:
    f0, f_inf, tau, t_ref = fatigue
    t = np.asarray(t_c1_s, dtype=float)
    if not np.isfinite(tau):
        return np.full(t.shape, float(f0))
    return f_inf + (f0 - f_inf) * np.exp(-(t - t_ref) / tau)


def _physics(spec: TrialSpec, crank_row: dict, t_c1, bursts_on, bursts_off,
             sides: str = "rl", hill: HillTrial | None = None) -> dict:
    """Noise-free state of the legs (``sides``) at Computer 1 times ``t_c1``; ``hill``: the
    trial's :class:`HillTrial` (the Hill generator), else the static law."""
    theta = true_crank_angle_deg(crank_row, t_c1)
    omega = true_crank_velocity_dps(crank_row, t_c1)
    w = np.deg2rad(omega)
    g = spec.geometry
    out = {"theta": theta, "omega_dps": omega}
    for side, phase, passive in (("r", 0.0, spec.passive_r), ("l", 180.0, spec.passive_l)):
        if side not in sides:
            continue
        phi = np.mod(theta + phase, 360.0)
        kin = leg_kinematics(g, phi)
        muscle = spec.muscle if side == "r" else None
        level = 0.0
        if muscle is not None and hill is not None:
            level = fatigue_at(spec.fatigue, t_c1)          # fatigue scales strength
            m_knee, m_hip = hill.moments(t_c1, theta)
            act, pas = joint_moments(None, 0.0, kin, passive, w)
            act = {"knee_ext": level * m_knee, "hip_ext": level * m_hip}
        else:
            if muscle is not None:
                level = fatigue_at(spec.fatigue, t_c1) * activation(t_c1, bursts_on, bursts_off, muscle)
            act, pas = joint_moments(muscle, level, kin, passive, w)
        fa = pedal_forces(kin, *generalised_forces(act, kin, None, g.thigh_m), phi, g.crank_m)
        fp = pedal_forces(kin, *generalised_forces(pas, kin, passive, g.thigh_m), phi, g.crank_m)
        out[side] = {"phi": phi, "kin": kin, "active": fa, "passive": fp, "level": level}
    return out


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


_B25, _A25 = signal.butter(2, 25.0 / (C2_RATE_HZ / 2))                # the 25 Hz analogue filters
_NOISE_GAIN = float(np.sqrt(np.sum(signal.lfilter(_B25, _A25, np.r_[1.0, np.zeros(999)]) ** 2)))


def simulate_trial(spec: TrialSpec, rng: np.random.Generator) -> TrialResult:
    """Simulate one trial's Computer 1 packets and Computer 2 samples from explicit parameters."""
    # --- crank motion; the muscle ripple follows the first harmonic of the steady-state torque.
    crank_row = {"crank_t0_c1_s": spec.rec_start_c1_s, **spec.crank}
    if "ripple1_frac" not in crank_row:
        r1, p1 = 0.0, 0.0
        if spec.muscle is not None:
            level = float(fatigue_at(spec.fatigue, 0.5 * (spec.rec_start_c1_s + spec.rec_end_c1_s)))
            if _check_model(spec.muscle_model) == "hill":    # quasi-static estimate (see below)
                prof = level * hill_quasi_static_profile(spec.geometry, spec.muscle, spec.onset_deg,
                                                         spec.offset_deg)
            else:
                prof = steady_state_torque_profile(spec.geometry, spec.muscle, spec.passive_r,
                                                   spec.onset_deg, spec.offset_deg, level=level,
                                                   model="static")
            c1 = 2.0 * np.mean(prof * np.exp(-1j * np.deg2rad(np.arange(prof.size) * 360.0 / prof.size)))
            r1 = spec.ripple_gain_per_nm * abs(c1)
            p1 = (math.degrees(np.angle(c1)) + 90.0) % 360.0   # speed peaks 90° after the torque
        lo = -math.inf if spec.gate_on_c1_s is None else spec.gate_on_c1_s
        hi = math.inf if spec.gate_off_c1_s is None else spec.gate_off_c1_s
        crank_row.update(ripple1_frac=float(r1), ripple1_phase_deg=float(p1),
                         ripple1_start_c1_s=float(lo), ripple1_end_c1_s=float(hi))

    # --- Computer 1: packets over a pre-roll (LabVIEW runs before logging starts) and the log.
    t_pk, pk_info = c1_packet_times(rng, spec.rec_start_c1_s - spec.pre_roll_s, spec.rec_end_c1_s + 1.0,
                                    spec.drop_prob, spec.stall_at_c1_s, spec.stall_ms)
    theta_pk = true_crank_angle_deg(crank_row, t_pk)
    crank_counts = np.floor(np.mod(theta_pk, 360.0) / CRANK_DEG_PER_COUNT).astype(np.int64) % CRANK_COUNTS_PER_REV
    if spec.muscle is not None:
        lo = -math.inf if spec.gate_on_c1_s is None else spec.gate_on_c1_s
        hi = math.inf if spec.gate_off_c1_s is None else spec.gate_off_c1_s
        gate = (t_pk >= lo) & (t_pk < hi)
        flags = stimulation_flags(crank_counts * CRANK_DEG_PER_COUNT, spec.onset_deg, spec.offset_deg, gate)
    else:
        gate = np.zeros(t_pk.size, dtype=bool)
        flags = np.zeros(t_pk.size, dtype=bool)
    prev = np.r_[False, flags[:-1]]
    on_idx = np.nonzero(flags & ~prev)[0]
    off_idx = np.nonzero(~flags & prev)[0]
    on_t = t_pk[on_idx]
    off_t = np.full(on_t.size, math.inf)
    off_t[: off_idx.size] = t_pk[off_idx]

    hill = None
    if spec.muscle is not None and _check_model(spec.muscle_model) == "hill":
        hill = HillTrial(spec.geometry, spec.muscle, lambda t: true_crank_angle_deg(crank_row, t),
                         lambda t: true_crank_velocity_dps(crank_row, t), on_t, off_t,
                         min(float(t_pk[0]), spec.c2_start_c1_s) - 0.01,
                         max(float(t_pk[-1]), spec.c2_end_c1_s, spec.rec_end_c1_s) + 0.01)
    in_rec = (t_pk >= spec.rec_start_c1_s) & (t_pk <= spec.rec_end_c1_s)
    phys_pk = _physics(spec, crank_row, t_pk[in_rec], on_t, off_t, hill=hill)
    rpm = phys_pk["omega_dps"] / 6.0 + rng.normal(0.0, spec.velocity_noise_rpm, phys_pk["omega_dps"].size)
    load_nm = sum(phys_pk[s]["active"]["crank_torque_nm"] + phys_pk[s]["passive"]["crank_torque_nm"]
                  for s in ("r", "l"))
    motor_a = spec.motor_idle_a - spec.motor_a_per_nm * load_nm + rng.normal(0.0, spec.motor_current_noise_a, load_nm.size)
    c1_cols = {
        "crank": crank_counts[in_rec],
        "velocity": np.round(VELOCITY_TRANSDUCER.to_reading(rpm)).astype(np.int64),
        "motor_current": np.round(MOTOR_CURRENT_TRANSDUCER.to_reading(motor_a)).astype(np.int64),
    }
    muscle_name = spec.muscle.muscle if spec.muscle is not None else None
    for m, col in STIM_COLUMNS.items():
        c1_cols[col] = (flags[in_rec] & (m == muscle_name)).astype(np.int64)
    c1_time_ms = np.round(t_pk[in_rec] * 1e4) / 10.0

    # --- Computer 2: 250 Hz on its own clock.
    time0 = round(float(c1_to_c2(spec.c2_start_c1_s, spec.clock)), 6)
    n2 = int(round((spec.c2_end_c1_s - spec.c2_start_c1_s) * C2_RATE_HZ))
    t2_c2 = time0 + np.arange(n2) / C2_RATE_HZ
    t2 = c2_to_c1(t2_c2, spec.clock)
    ph = _physics(spec, crank_row, t2, on_t, off_t, hill=hill)
    volts = np.empty((n2, len(C2_CHANNELS)))
    arrays = {"t_c1_s": t2, "crank_deg": ph["theta"], "omega_dps": ph["omega_dps"]}
    for side in ("r", "l"):
        s = ph[side]
        fx = s["active"]["fx"] + s["passive"]["fx"]
        fy = s["active"]["fy_down"] + s["passive"]["fy_down"]
        p_abs = s["kin"]["pedal_abs_deg"]
        shear, normal = shear_normal(fx, fy, p_abs)
        beta = np.mod(p_abs - s["phi"], 360.0)
        v_lo, v_hi = spec.pot_volts[side]
        pot = np.where(beta >= POT_GAP_DEG,
                       v_hi - (beta - POT_GAP_DEG) / (360.0 - POT_GAP_DEG) * (v_hi - v_lo),
                       v_lo + beta / POT_GAP_DEG * (v_hi - v_lo) + rng.uniform(-1.0, 1.0, n2))
        volts[:, C2_CHANNELS.index(f"shear_{side}")] = spec.transducers[f"shear_{side}"].to_reading(shear)
        volts[:, C2_CHANNELS.index(f"normal_{side}")] = spec.transducers[f"normal_{side}"].to_reading(normal)
        volts[:, C2_CHANNELS.index(f"pedal_{side}")] = pot
        arrays.update({f"fx_{side}": fx, f"fy_down_{side}": fy, f"shear_{side}": shear,
                       f"normal_{side}": normal, f"pedal_abs_{side}": p_abs, f"beta_{side}": beta,
                       f"torque_{side}": s["active"]["crank_torque_nm"] + s["passive"]["crank_torque_nm"],
                       f"passive_torque_{side}": s["passive"]["crank_torque_nm"],
                       f"net_torque_{side}": s["active"]["crank_torque_nm"]})
    stim_on = np.zeros(n2, dtype=bool)
    for a, b in zip(on_t, off_t):
        stim_on |= (t2 >= a) & (t2 < b)
    volts[:, C2_CHANNELS.index("stim")] = np.where(stim_on, spec.stim_high_v, 0.0)
    low = np.mod(ph["theta"] - SWITCH_ANGLE_DEG, 360.0) < SWITCH_LOW_WIDTH_DEG
    if spec.drop_switch_edges:
        pulse = np.cumsum(low & ~np.r_[False, low[:-1]]) - 1
        low &= ~np.isin(pulse, np.asarray(spec.drop_switch_edges))
    volts[:, C2_CHANNELS.index("switch")] = np.where(low, 0.02, spec.switch_high_v)
    arrays.update(stim_on=stim_on, switch_low=low)
    clean_volts = volts.copy()

    # --- noise: filtered white noise, 50 Hz hum through the 25 Hz filter, the odd spike.
    analog = [C2_CHANNELS.index(c) for c in ("shear_r", "normal_r", "shear_l", "normal_l")]
    pots = [C2_CHANNELS.index(c) for c in ("pedal_r", "pedal_l")]
    noise = signal.lfilter(_B25, _A25, rng.normal(0.0, 1.0, (n2 + 200, len(analog))), axis=0)[200:]
    volts[:, analog] += noise * (spec.force_noise_v / _NOISE_GAIN)
    volts[:, pots] += rng.normal(0.0, spec.pot_noise_v, (n2, len(pots)))
    if spec.hum_amplitude_v > 0:
        phases = rng.uniform(0.0, 2 * math.pi, 6)
        for j, c in enumerate(analog + pots):
            volts[:, c] += spec.hum_amplitude_v * np.sin(2 * math.pi * 50.0 * t2_c2 + phases[j])
    for c in (C2_CHANNELS.index("stim"), C2_CHANNELS.index("switch")):
        volts[:, c] += rng.normal(0.0, spec.digital_noise_v, n2)
    for _ in range(spec.n_spikes):
        volts[int(rng.integers(0, n2)), analog[int(rng.integers(0, 4))]] += rng.choice([-1, 1]) * rng.uniform(1.0, 3.0)
    counts = volts_to_counts(volts)

    # --- truth: burst angles, six revolutions of net power, the 2° profile.
    start = max(spec.rec_start_c1_s, spec.c2_start_c1_s)
    end = min(spec.rec_end_c1_s, spec.c2_end_c1_s)
    rec_burst = (on_t >= spec.rec_start_c1_s) & (on_t <= spec.rec_end_c1_s)
    bursts = pd.DataFrame({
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
    ok = (on_t >= start) & (on_t < end)
    first_on = float(on_t[ok][0]) if ok.any() else (start if spec.muscle is None else math.nan)
    tdc = _tdc_times(crank_row, start, end) if np.isfinite(first_on) else np.array([])
    tdc = tdc[tdc >= first_on] if tdc.size else tdc
    mean_power = passive_power = math.nan
    profile = None
    rev_start = rev_end = math.nan
    if tdc.size >= N_POWER_REVOLUTIONS + 1:
        rev_start, rev_end = float(tdc[0]), float(tdc[N_POWER_REVOLUTIONS])
        td = np.linspace(rev_start, rev_end, N_POWER_REVOLUTIONS * 1000 + 1)   # ~1.2 ms steps
        pd_ = _physics(spec, crank_row, td, on_t, off_t, sides="r", hill=hill)
        w = np.deg2rad(pd_["omega_dps"])
        net = pd_["r"]["active"]["crank_torque_nm"]
        mean_power = float(integrate.trapezoid(net * w, td) / (rev_end - rev_start))
        passive_power = float(integrate.trapezoid(pd_["r"]["passive"]["crank_torque_nm"] * w, td) / (rev_end - rev_start))
        if spec.muscle is not None:
            nb = int(round(360.0 / PROFILE_BIN_DEG))
            b = np.floor(np.mod(pd_["theta"] + PROFILE_BIN_DEG / 2, 360.0) / PROFILE_BIN_DEG).astype(int) % nb
            profile = np.bincount(b, weights=net, minlength=nb) / np.bincount(b, minlength=nb)
    rb = bursts[bursts["in_recording"]]
    rb_on = rb[~rb["on_by_gate"]]                  # onsets decided by the crank angle
    rb_off = rb[~rb["off_by_gate"]]
    lag_on = ((rb_on["on_true_deg"] - (spec.onset_deg or 0.0) + 180.0) % 360.0 - 180.0).to_numpy()
    lag_off = ((rb_off["off_true_deg"] - (spec.offset_deg or 0.0) + 180.0) % 360.0 - 180.0).to_numpy()
    active = spec.muscle is not None
    gaps = np.diff(c1_time_ms)
    dropped = pk_info["dropped_s"]
    truth = {
        "subject": spec.subject, "session": spec.session, "trial": spec.trial,
        "active": int(active), "muscle": muscle_name or "",
        "onset_set_deg": float(spec.onset_deg) if active else math.nan,
        "offset_set_deg": float(spec.offset_deg) if active else math.nan,
        "c1_start_s": float(c1_time_ms[0] / 1e3), "c1_end_s": float(c1_time_ms[-1] / 1e3),
        "c2_time0_s": time0, "c2_start_c1_s": float(t2[0]), "c2_n_samples": n2,
        "c2_minus_c1_s": float(time0 - t2[0]),
        "gate_on_c1_s": float(spec.gate_on_c1_s) if spec.gate_on_c1_s is not None else math.nan,
        "gate_off_c1_s": float(spec.gate_off_c1_s) if spec.gate_off_c1_s is not None else math.nan,
        "n_bursts": int(rb.shape[0]),
        "stim_on_true_deg": _circ_mean_deg(rb_on["on_true_deg"]) if active else math.nan,
        "stim_off_true_deg": _circ_mean_deg(rb_off["off_true_deg"]) if active else math.nan,
        "stim_on_lag_deg": float(lag_on.mean()) if lag_on.size else math.nan,
        "stim_off_lag_deg": float(lag_off.mean()) if lag_off.size else math.nan,
        "stim_on_lag_max_deg": float(lag_on.max()) if lag_on.size else math.nan,
        "stim_off_lag_max_deg": float(lag_off.max()) if lag_off.size else math.nan,
        "first_stim_on_c1_s": first_on if active else math.nan,
        "power_rev_start_c1_s": rev_start, "power_rev_end_c1_s": rev_end,
        "mean_power_w": 0.0 if not active and np.isfinite(rev_start) else mean_power,
        "passive_power_w": passive_power,
        "n_packets": int(c1_time_ms.size), "n_dropped": int(((dropped >= spec.rec_start_c1_s) & (dropped <= spec.rec_end_c1_s)).sum()),
        "n_stalls": pk_info["n_stalls"], "max_gap_ms": float(gaps.max()) if gaps.size else math.nan,
        "n_spikes": int(spec.n_spikes), "hum_amplitude_v": float(spec.hum_amplitude_v),
        "fatigue_factor": float(fatigue_at(spec.fatigue, c1_time_ms[0] / 1e3)),
        "passive_knee_rest_deg": spec.passive_r.knee_rest_deg,
        "passive_knee_stiffness_nm_per_deg": spec.passive_r.knee_stiffness_nm_per_deg,
        "hip_x_m": spec.geometry.hip_x_m, "hip_y_m": spec.geometry.hip_y_m,
        **{k: float(crank_row[k]) for k in CRANK_FIELDS},
        **spec.extra,
    }
    arrays.update(clean_volts=clean_volts)
    return TrialResult(c1_time_ms, c1_cols, time0, counts, volts, truth, bursts, profile, arrays)


def write_trial(result: TrialResult, out_dir: Path, compress: bool) -> tuple[str, str]:
    """Write the trial's Computer 2 ADS file and Computer 1 log; returns their relative paths."""
    t = result.truth
    subject, session, trial = t["subject"], t["session"], t["trial"]
    file_c2 = ads_name(subject, session, trial, compress)
    file_c1 = ads_name(subject, session, trial, compress, suffix=".c1.txt")
    write_ads(Path(out_dir) / file_c2, {"subject": subject, "session": session, "trial": trial,
                                        "rate_hz": int(C2_RATE_HZ), "time0_s": float(result.c2_time0_s)},
              C2_CHANNELS, result.c2_counts, compress)
    write_c1(Path(out_dir) / file_c1, subject, trial, result.c1_time_ms, result.c1_columns, compress)
    return file_c2, file_c1


# --------------------------------------------------------------------------------------------
# Sessions and the subject
# --------------------------------------------------------------------------------------------

#: Searching strategy (003 §4.4.3), relative to the operator's guess of the best angle, in order.
#: Positive = later (retarded). Onsets start retarded, are advanced past the peak and retarded back;
#: offsets start early, are extended past the peak and brought back.
ONSET_SWEEP = {"full": [30, 25, 20, 15, 10, 5, 0, -5, -10, -15, -20, -15, -10, -5, 0, 5],
               "small": [15, 0, -15]}
OFFSET_SWEEP = {"full": [-30, -25, -20, -15, -10, -5, 0, 5, 10, 15, 20, 15, 10, 5, 0],
                "small": [-15, 15]}
SESSION1_MINUTES = (0, 1, 2, 3, 4, 5)
SESSION1_SAMPLE_S = 20.0
STIM_PERIOD_S = 10.0
POOR_CALIBRATION = {"subject_index": 1, "session": "cycling3", "channel": "normal_r", "r2": 0.97}

FORCE_KNOWNS_N = [0.0, 2 * G, 5 * G, 10 * G, 15 * G, 20 * G]   # calibration weights, kg × g
PEDAL_KNOWNS_DEG = [45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]


def _subject_muscles(rng, geom: LegGeometry) -> dict[str, MuscleParams]:
    """Per-subject muscle groups (quadriceps strength 10.5–22.8 N·m, peak at 45–60°: seed 000)."""
    d_on, t_r = rng.uniform(0.04, 0.08), rng.uniform(0.08, 0.14)
    d_off, t_f = rng.uniform(0.05, 0.10), rng.uniform(0.12, 0.20)
    kin = _kin_cache(geom, 720)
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


def _session_transducers(rng, poor: str | None):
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


def simulate_subject(spec: SubjectSpec, rng: np.random.Generator, out_dir: Path, scale: str,
                     compress: bool, muscle_model: str = DEFAULT_MUSCLE_MODEL,
                     noise_scale: float = 1.0, passive_drift_scale: float = 1.0) -> SimOutput:
    """Simulate and write the three cycling sessions of one subject (see module docstring).

    ``muscle_model``: ``"hill"`` (default, the bundled muscle model) or ``"static"``; the random
    draws are the same for both, so the two differ only in the muscles' force. ``noise_scale``
    multiplies every white noise of :data:`WHITE_NOISE_FIELDS`, ``passive_drift_scale`` the
    trial-to-trial wander of the passive leg (same draws at any scale)."""
    _check_model(muscle_model)
    out = SimOutput()
    out_dir = Path(out_dir)
    base = LegGeometry(spec.thigh_length_m, spec.shank_length_m, spec.crank_length_m,
                       spec.hip_x_m, spec.hip_y_m)
    geom0 = feasible_hip(base)
    hip_fixed = geom0 != base
    muscles0 = _subject_muscles(rng, geom0)
    passive_r0, passive_l0 = _passive(rng, spec, geom0), _passive(rng, spec, geom0)
    ref_current = {m: float(min(140, 5 * round(rng.uniform(95, 140) / 5))) for m in MUSCLES}
    passive_method = "trial" if spec.index < 2 else "last_revolution"   # 003 §4.4.4
    # "one subject in particular": the second
    drift_sd = (1.0 if spec.index == 1 else 0.3) * passive_drift_scale

    # mains hum on one or two of the three days (seed 003 §4.3.6 note 2: "on a few testing days")
    hum_days = set(rng.choice(SESSIONS, size=int(rng.integers(1, 3)), replace=False))
    sessions, trials_t, optimum, profiles, bursts, calib = [], [], [], [], [], []
    for session in SESSIONS:
        geom = geom0
        shift = 0.0
        if session == "cycling3":   # seat moved back 3–5 cm, less if the legs would not reach
            shift = rng.uniform(0.03, 0.05)
            while shift > 0.0 and not (min_knee_flexion_deg(replace(geom0, hip_x_m=geom0.hip_x_m - shift)) >= 15.0):
                shift -= 0.005
            geom = replace(geom0, hip_x_m=round(geom0.hip_x_m - shift, 3))
        clock = {"ref_c1_s": round(float(rng.uniform(300, 3000)), 3)}
        offset = float(rng.uniform(-150, 150))
        if clock["ref_c1_s"] + offset < 50:
            offset = -offset
        clock["ref_c2_s"] = round(clock["ref_c1_s"] + offset, 6)
        clock["clock_drift_ppm"] = float(rng.choice([-1, 1]) * rng.uniform(10, 60))
        hum = float(rng.uniform(0.01, 0.03)) if session in hum_days else 0.0
        poor = POOR_CALIBRATION["channel"] if (spec.index == POOR_CALIBRATION["subject_index"]
                                               and session == POOR_CALIBRATION["session"]) else None
        trans, pots, table, r2 = _session_transducers(rng, poor)
        cal_rel = calibration_name(spec.subject, session)
        table.write(out_dir / cal_rel)
        for ch, tr in trans.items():
            calib.append({"subject": spec.subject, "session": session, "channel": ch,
                          "slope": tr.slope, "intercept": tr.intercept, "r2": r2[ch],
                          "poor": ch == poor})
        day = {m: replace(p, strength_nm=p.strength_nm * rng.uniform(0.9, 1.1)) for m, p in muscles0.items()}
        levels = {"switch_high_v": float(rng.uniform(4.8, 5.1)), "stim_high_v": float(rng.uniform(4.9, 5.1))}

        # Optimum firing angles of the day (at this seat position and strength).
        lag = expected_switch_lag_deg()
        opt = {}
        for m, mp in day.items():
            arc_a, arc_b = positive_arc(geom, mp, passive_r0, muscle_model)
            off0 = onset_sweep_offset_deg(arc_b, mp, muscle_model)
            # Computer 1 switches ~lag° after the set angle, so the sweep's held angle is set + lag.
            first = best_onset_deg(geom, mp, passive_r0, off0 + lag, model=muscle_model)
            chosen_on = float(round5(first[0] - lag + rng.normal(0, 4)))
            res = optimum_firing_angles(geom, mp, passive_r0, off0 + lag, chosen_on + lag, best_onset=first,
                                        model=muscle_model)
            opt[m] = dict(res, onset_sweep_offset_deg=off0, offset_sweep_onset_set_deg=chosen_on,
                          arc_start_deg=arc_a, arc_end_deg=arc_b)
            optimum.append({
                "subject": spec.subject, "session": session, "muscle": m,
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
                "tau_fall_s": mp.tau_fall_s, "reference_current_ma": ref_current[m],
                "hip_x_m": geom.hip_x_m, "hip_y_m": geom.hip_y_m, "muscle_model": muscle_model,
            })

        # Trial plan: (muscle or None, onset_set, offset_set, kind)
        plan = []
        method = "trial" if session == "cycling1" else passive_method
        if session == "cycling1":
            plan.append((None, None, None, "passive"))
            plan += [("quadriceps", 300.0, 20.0, f"minute{m}") for m in SESSION1_MINUTES]
        else:
            for i, m in enumerate(MUSCLES):
                if method == "trial" and (scale == "full" or i == 0):
                    plan.append((None, None, None, "passive"))
                o = opt[m]
                centre_on = round5((o["best_onset_deg"] - lag) + rng.normal(0, 6))
                plan += [(m, float((centre_on + r) % 360), o["onset_sweep_offset_deg"], "onset")
                         for r in ONSET_SWEEP[scale]]
                centre_off = round5((o["best_offset_deg"] - lag) + rng.normal(0, 6))
                plan += [(m, o["offset_sweep_onset_set_deg"], float((centre_off + r) % 360), "offset")
                         for r in OFFSET_SWEEP[scale]]

        fat_rate = float(rng.uniform(0.002, 0.005))
        fat_inf, fat_tau = float(rng.uniform(0.45, 0.65)), float(rng.uniform(90, 180))
        t = clock["ref_c1_s"] + float(rng.uniform(20, 120))
        cycling_start = None
        knee_rest, stiff = passive_r0.knee_rest_deg, passive_r0.knee_stiffness_nm_per_deg
        for n, (m, on, off, kind) in enumerate(plan, start=1):
            # passive levels wander a little as the subject moves in the chair
            knee_rest += rng.normal(0, drift_sd)
            stiff *= math.exp(rng.normal(0, 0.03 * drift_sd))
            pr = replace(passive_r0, knee_rest_deg=knee_rest, knee_stiffness_nm_per_deg=stiff)
            extra = {"passive_method": method, "kind": kind}
            if session == "cycling1":
                if kind == "passive":
                    rec0, dur = t, SESSION1_SAMPLE_S
                    gate = (None, None)
                    cycling_start = t + dur + float(rng.uniform(30, 60))
                    fat = (1.0, 1.0, math.inf, 0.0)
                else:
                    minute = int(kind[6:])
                    rec0, dur = cycling_start + 60.0 * minute, SESSION1_SAMPLE_S
                    gate = (cycling_start - 1.0, cycling_start + 60.0 * SESSION1_MINUTES[-1] + dur + 2.0)
                    fat = (1.0, fat_inf, fat_tau, cycling_start)
                    extra["time_min"] = minute
            else:
                rec0 = t
                fat = (math.exp(-fat_rate * (n - 1)),) * 2 + (math.inf, 0.0)
                if m is None:
                    dur, gate = STIM_PERIOD_S, (None, None)
                else:
                    lead = float(rng.uniform(0.8, 1.5))
                    tail = 2.0 if method == "last_revolution" else float(rng.uniform(0.2, 0.5))
                    gate = (rec0 + lead, rec0 + lead + STIM_PERIOD_S)
                    dur = lead + STIM_PERIOD_S + tail
                t += float(rng.uniform(40, 50))
            rec0 = round(rec0, 4)
            rec1 = round(rec0 + dur, 4)
            stall = float(rng.uniform(rec0 + 1, rec1 - 1)) if rng.random() < 0.08 else None
            tspec = TrialSpec(
                subject=spec.subject, session=session, trial=n, geometry=geom, passive_r=pr,
                passive_l=passive_l0, muscle=day[m] if m else None, onset_deg=on, offset_deg=off,
                rec_start_c1_s=rec0, rec_end_c1_s=rec1,
                c2_start_c1_s=rec0 + float(rng.uniform(-0.4, 0.4)),
                c2_end_c1_s=rec1 + float(rng.uniform(-0.4, 0.4)),
                clock=clock,
                crank={"crank_theta0_deg": float(rng.uniform(0, 360)),
                       "crank_omega0_dps": NOMINAL_RPM * 6.0 * float(rng.uniform(0.995, 1.005)),
                       "ripple2_frac": float(rng.uniform(0.015, 0.03)),
                       "ripple2_phase_deg": float(rng.uniform(0, 360))},
                transducers=trans, pot_volts=pots, gate_on_c1_s=gate[0], gate_off_c1_s=gate[1],
                fatigue=fat, drop_prob=float(rng.uniform(0.002, 0.012)), stall_at_c1_s=stall,
                stall_ms=float(rng.uniform(100, 200)), hum_amplitude_v=hum,
                n_spikes=int(rng.integers(1, 3)) if rng.random() < 0.15 else 0,
                extra=extra, muscle_model=muscle_model,
                **{k: getattr(TrialSpec, k) * noise_scale for k in WHITE_NOISE_FIELDS}, **levels)
            res = simulate_trial(tspec, rng)
            file_c2, file_c1 = write_trial(res, out_dir, compress)
            row = trial_row(subject=spec.subject, session=session, trial=n, file=file_c2,
                            file_c1=file_c1, calibration=cal_rel, active=int(m is not None),
                            muscle=m or "", onset_deg=int(on) if m else "",
                            offset_deg=int(off) if m else "",
                            reference_current_ma=ref_current[m] if m else "",
                            duration_s=round(dur, 2),
                            sweep=kind if kind in ("onset", "offset") else "")
            if session == "cycling1":
                row["time_min"] = extra.get("time_min", "")
            if session == "cycling3" or hip_fixed:
                row["hip_x_m"], row["hip_y_m"] = geom.hip_x_m, geom.hip_y_m
            out.trials.append(row)
            trials_t.append(res.truth)
            if len(res.bursts):
                bursts.append(res.bursts)
            if res.profile is not None:
                profiles.append(pd.DataFrame({
                    "subject": spec.subject, "session": session, "trial": n,
                    "angle_deg": np.arange(res.profile.size) * PROFILE_BIN_DEG,
                    "net_torque_nm": res.profile}))
        sessions.append({
            "subject": spec.subject, "session": session, "ref_c1_s": clock["ref_c1_s"],
            "ref_c2_s": clock["ref_c2_s"],
            "c2_minus_c1_offset_s": clock["ref_c2_s"] - clock["ref_c1_s"],
            "clock_drift_ppm": clock["clock_drift_ppm"], "hum": hum > 0, "hum_amplitude_v": hum,
            "passive_method": method, "hip_x_m": geom.hip_x_m, "hip_y_m": geom.hip_y_m,
            "hip_shift_back_m": round(shift, 4), "hip_adjusted_from_subjects_csv": hip_fixed,
            "fatigue_rate_per_trial": fat_rate if session != "cycling1" else math.nan,
            "fatigue_inf": fat_inf if session == "cycling1" else math.nan,
            "fatigue_tau_s": fat_tau if session == "cycling1" else math.nan,
            "cycling_start_c1_s": cycling_start if cycling_start is not None else math.nan,
            "n_trials": len(plan), "poor_calibration_channel": poor or "",
        })
    out.add_truth("cycling_sessions", pd.DataFrame(sessions))
    out.add_truth("cycling_trials", pd.DataFrame(trials_t))
    out.add_truth("cycling_optimum", pd.DataFrame(optimum))
    out.add_truth("cycling_bursts", pd.concat(bursts, ignore_index=True))
    out.add_truth("cycling_profiles", pd.concat(profiles, ignore_index=True))
    out.add_truth("cycling_calibration", pd.DataFrame(calib))
    return out


def default_trial_spec(muscle: str | None = "quadriceps", onset_deg: float | None = 300.0,
                       offset_deg: float | None = 20.0, **overrides) -> TrialSpec:
    """A fixed, plausible trial (no randomness) for building edge cases in tests.

    Quadriceps at 300–20° by default, 1 s lead, 10 s stimulation period and a 2 s passive tail
    (the ``last_revolution`` protocol), C2 starting 0.2 s after C1. Any :class:`TrialSpec` field
    can be overridden, e.g. ``muscle=None`` (passive), ``gate_off_c1_s=math.inf`` (stimulation
    that never ends), ``drop_switch_edges=(3,)`` (a missing switch edge).
    """
    geom = feasible_hip(LegGeometry(0.43, 0.50, 0.145, -0.70, 0.20))
    passive = PassiveParams(65.0, 0.06, 0.45, 70.0, 0.045, 0.3, 6.4, 0.186, 4.5, 0.25)
    mp = {
        "quadriceps": MuscleParams("quadriceps", 18.0, 55.0, 52.0, 0.06, 0.11, 0.07, 0.16),
        "hamstrings": MuscleParams("hamstrings", 9.0, 60.0, 60.0, 0.06, 0.11, 0.07, 0.16, hip_ratio=1.4),
        "gluteals": MuscleParams("gluteals", 12.0, 98.0, 58.0, 0.066, 0.13, 0.077, 0.19),
    }
    t0 = 1000.0
    trans = {"shear_r": Transducer(80.0, -8.0), "normal_r": Transducer(120.0, 12.0),
             "shear_l": Transducer(79.0, 5.0), "normal_l": Transducer(121.0, -10.0)}
    pots = {"r": (0.3, 9.2), "l": (0.25, 9.3)}
    for side, (v_lo, v_hi) in pots.items():
        sl = -(360.0 - POT_GAP_DEG) / (v_hi - v_lo)
        trans[f"pedal_{side}"] = Transducer(sl, POT_GAP_DEG - sl * v_hi)
    values = dict(
        subject="S01", session="cycling2", trial=1, geometry=geom, passive_r=passive,
        passive_l=passive, muscle=mp[muscle] if muscle else None,
        onset_deg=onset_deg if muscle else None, offset_deg=offset_deg if muscle else None,
        rec_start_c1_s=t0, rec_end_c1_s=t0 + 13.0, c2_start_c1_s=t0 + 0.2, c2_end_c1_s=t0 + 13.1,
        clock={"ref_c1_s": 900.0, "ref_c2_s": 840.0, "clock_drift_ppm": 30.0},
        crank={"crank_theta0_deg": 123.0, "crank_omega0_dps": 300.0, "ripple2_frac": 0.02,
               "ripple2_phase_deg": 40.0},
        transducers=trans, pot_volts=pots,
        gate_on_c1_s=t0 + 1.0 if muscle else None, gate_off_c1_s=t0 + 11.0 if muscle else None,
    )
    values.update(overrides)
    return TrialSpec(**values)
