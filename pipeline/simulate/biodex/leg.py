"""The subject's leg on the Biodex: its constants and the passive torques W(θ), P(θ, ω), I·θ̈.

θ is knee flexion (deg), torque knee extension positive (N·m), ω the extension velocity −dθ/dt
(°/s); ``docs/simulator_biodex.md`` §2 derives each term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..common import SubjectSpec
from .constants import GRAVITY, REFERENCE_ANGLE_DEG

__all__ = ["BiodexSubject", "draw_subject", "weight_torque_nm", "passive_torque_nm",
           "inertial_torque_nm"]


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
