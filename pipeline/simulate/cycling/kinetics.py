"""Kinetics (003 §4.2.3, no segment inertia): generalised forces, pedal forces, crank torque."""

from __future__ import annotations

import numpy as np

from .constants import G
from .muscles import PassiveParams

__all__ = ["generalised_forces", "pedal_forces", "shear_normal"]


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
