"""Muscles, activation and passive joint moments (003 §4.2.2), and Computer 1's switching rule."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MuscleParams", "PassiveParams", "length_proxy_deg", "activation", "joint_moments",
           "stimulation_flags"]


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


def stimulation_flags(crank_deg, onset_deg: float, offset_deg: float, gate=None) -> np.ndarray:
    """Computer 1's decision per packet: on iff the crank angle is in [onset, offset) (wrapping
    through TDC) and the stimulation period ``gate`` (bool array) is open."""
    c = np.mod(np.asarray(crank_deg, dtype=float), 360.0)
    width = (offset_deg - onset_deg) % 360.0
    on = np.mod(c - onset_deg, 360.0) < width
    return on if gate is None else on & gate
