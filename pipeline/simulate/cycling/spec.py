"""One trial's parameters (:class:`TrialSpec`) and result (:class:`TrialResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..common import Transducer
from .constants import POT_GAP_DEG
from .hill import DEFAULT_MUSCLE_MODEL
from .leg import LegGeometry, feasible_hip
from .muscles import MuscleParams, PassiveParams

__all__ = ["WHITE_NOISE_FIELDS", "TrialSpec", "TrialResult", "fatigue_at", "default_trial_spec"]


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
