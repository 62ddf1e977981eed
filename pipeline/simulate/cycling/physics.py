"""The legs' noise-free state at given times: kinematics, joint moments, pedal forces, torque."""

from __future__ import annotations

import numpy as np

from .clocks import true_crank_angle_deg, true_crank_velocity_dps
from .hill import HillTrial
from .kinetics import generalised_forces, pedal_forces
from .leg import leg_kinematics
from .muscles import activation, joint_moments
from .spec import TrialSpec, fatigue_at

__all__ = ["leg_forces"]


def leg_forces(spec: TrialSpec, crank_row: dict, t_c1, bursts_on, bursts_off,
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
