"""Isokinetic trials: knee motion, the weight-torque fit, and torque at the reference angle.

003 §4.3.7 and 000 §3: the weight torque is ``y = a + b·cos θ`` (Eq. 4.3.7.1) fitted to the
passive 10 °/s trial over mid-range angles, flexion and extension together; torques are read where
the knee *extends* through the reference angle (60° ± 0.5°).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..signal import butterworth_zero_lag, runs, sample_rate_hz

__all__ = ["ANGLE_CUTOFF_HZ", "WeightFit", "extension_velocity_dps", "fit_weight",
           "movement_phases", "reference_samples"]

#: Low-pass cut-off for the angle before it is differentiated (quantisation at 1 kHz would
#: otherwise give ±100 °/s steps); knee motion on the Biodex has no content near it.
ANGLE_CUTOFF_HZ = 10.0


def extension_velocity_dps(time_s: np.ndarray, knee_deg: np.ndarray) -> np.ndarray:
    """Knee extension velocity (°/s, positive while the flexion angle decreases)."""
    t = np.asarray(time_s, dtype=float)
    rate = sample_rate_hz(t)
    cutoff = min(ANGLE_CUTOFF_HZ, 0.4 * rate)
    smooth = butterworth_zero_lag(np.asarray(knee_deg, dtype=float), rate, cutoff)
    return -np.gradient(smooth, t)


def movement_phases(ext_velocity_dps: np.ndarray, nominal_dps: float, time_s: np.ndarray,
                    min_duration_s: float = 0.05) -> list[tuple[int, int, str]]:
    """(start, stop, "extension"|"flexion") runs where the knee moves at over half ``nominal``."""
    t = np.asarray(time_s, dtype=float)
    rate = sample_rate_hz(t)
    level = 0.5 * abs(nominal_dps)
    phases = []
    for direction, mask in (("extension", ext_velocity_dps > level),
                            ("flexion", ext_velocity_dps < -level)):
        starts, stops = runs(mask)
        for s, e in zip(starts, stops):
            if e - s >= min_duration_s * rate:
                phases.append((int(s), int(e), direction))
    return sorted(phases)


@dataclass(frozen=True)
class WeightFit:
    """``weight(θ) = a + b·cos θ`` with its standard errors, R², RMS residual and points used."""

    a_nm: float
    b_nm: float
    a_se_nm: float
    b_se_nm: float
    r_squared: float
    rms_nm: float
    n_samples: int
    range_deg: tuple[float, float]
    trial_id: str = ""  # the passive trial it was fitted to

    def __call__(self, knee_deg) -> np.ndarray:
        return self.a_nm + self.b_nm * np.cos(np.deg2rad(np.asarray(knee_deg, dtype=float)))


def fit_weight(knee_deg: np.ndarray, torque_nm: np.ndarray, moving: np.ndarray,
               range_deg: tuple[float, float]) -> WeightFit:
    """Least squares of Eq. 4.3.7.1 on samples that move (either way) within ``range_deg``.

    Only mid-range angles are used (003 §4.3.7): passive resistance rises at the ends of range
    and the dynamometer decelerates there, with inertial torques.
    """
    theta = np.asarray(knee_deg, dtype=float)
    use = moving & (theta >= range_deg[0]) & (theta <= range_deg[1])
    if use.sum() < 10:
        raise ValueError(f"only {int(use.sum())} moving samples between {range_deg[0]}° and "
                         f"{range_deg[1]}° to fit the weight torque")
    import statsmodels.api as sm    # slow to import (~0.5 s): imported when a weight is fitted
    design = sm.add_constant(np.cos(np.deg2rad(theta[use])))
    result = sm.OLS(np.asarray(torque_nm, dtype=float)[use], design).fit()
    return WeightFit(float(result.params[0]), float(result.params[1]), float(result.bse[0]),
                     float(result.bse[1]), float(result.rsquared),
                     float(np.sqrt(np.mean(result.resid**2))), int(use.sum()),
                     (float(range_deg[0]), float(range_deg[1])))


def reference_samples(knee_deg: np.ndarray, ext_velocity_dps: np.ndarray, start: int, stop: int,
                      angle_deg: float, window_deg: float) -> np.ndarray:
    """Indices in [start, stop) where the knee extends within ``angle ± window``."""
    idx = np.arange(start, stop)
    theta = np.asarray(knee_deg)[start:stop]
    keep = (np.abs(theta - angle_deg) <= window_deg) & (np.asarray(ext_velocity_dps)[start:stop]
                                                        > 0)
    return idx[keep]
