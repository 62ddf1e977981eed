"""One Biodex trial: its plan and its noise-free signals (torque components and the monitor)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fatigue import capacity
from .leg import BiodexSubject, inertial_torque_nm, passive_torque_nm, weight_torque_nm
from .model_torque import model_torque_nm
from .motion import IsokineticMotion
from .stimulation import StimTrain, sample_and_hold
from .torque_generator import TorqueModel, activation

__all__ = ["TrialPlan", "TrialSignals", "default_torque_model", "simulate_trial"]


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
