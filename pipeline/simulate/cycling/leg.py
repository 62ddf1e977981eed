"""Leg geometry and kinematics (003 §4.2.1): the planar two-segment leg on the crank."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ...muscle.cycling import leg_closed_form

__all__ = ["LegGeometry", "leg_kinematics", "min_knee_flexion_deg", "feasible_hip",
           "cached_kinematics"]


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
    # the model's leg (pipeline.muscle.cycling), unreachable positions masked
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


_KINEMATICS: dict = {}


def cached_kinematics(geom: LegGeometry, n_per_rev: int) -> dict:
    """:func:`leg_kinematics` at ``n_per_rev`` crank angles ``k·360/n_per_rev``, cached per geometry
    (at most 257 tables are kept)."""
    key = (geom, n_per_rev)
    if key not in _KINEMATICS:
        if len(_KINEMATICS) > 256:
            _KINEMATICS.clear()
        _KINEMATICS[key] = leg_kinematics(geom, np.arange(n_per_rev) * (360.0 / n_per_rev))
    return _KINEMATICS[key]
