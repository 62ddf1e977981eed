"""The cycling stage's vocabulary and each step's frozen result (seed 003 §4.4.4).

The Computer 2 channels the stage reads, the two legs (:class:`Side`), :class:`TrialError`, the
result of each step (the steps are listed in the package docstring, :mod:`pipeline.cycling`) and
:class:`TrialState`, a trial's results so far.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ..qa import check, where
from . import sync
from .pedal import PedalAngle

__all__ = [
    "C2_CHANNELS", "FORCE_CHANNELS", "LEFT", "RIGHT", "SIDES", "STAGE_NAME", "BinnedForces",
    "ChannelFilter", "CrankSpeed", "FiringAngles", "LoadedTrial", "MergedSignals", "NetSide",
    "NetSignals", "PassiveChoice", "PassiveProfile", "PowerWindow", "Side", "SideSignals",
    "TrialAlignments", "TrialAnalysis", "TrialError", "TrialState", "TrialSync", "is_active",
    "stimulated_and_other"]

STAGE_NAME = "cycling"         # the stage's name in its QA rows
FORCE_CHANNELS = ("shear_r", "normal_r", "shear_l", "normal_l")
C2_CHANNELS = (*FORCE_CHANNELS, "pedal_r", "pedal_l", "stim", "switch")


@dataclass(frozen=True)
class Side:
    """One leg: its Computer 2 channels, its crank's phase and its table columns' suffix."""

    suffix: str                # "r" / "l", as in ``fx_r_n``
    shear: str
    normal: str
    pedal: str
    phase_deg: float           # its crank's angle minus the right crank's [deg]


RIGHT = Side("r", "shear_r", "normal_r", "pedal_r", 0.0)
LEFT = Side("l", "shear_l", "normal_l", "pedal_l", 180.0)
SIDES = (RIGHT, LEFT)


def stimulated_and_other(stimulated_side: str) -> tuple[Side, Side]:
    """The stimulated side and the other, from ``cycling.stimulated_side``."""
    return (RIGHT, LEFT) if stimulated_side == "right" else (LEFT, RIGHT)


def is_active(row: pd.Series) -> bool:
    """Whether a trials.csv row is an active (stimulated) trial."""
    return int(row["active"]) == 1


class TrialError(Exception):
    """A trial that cannot go through the stage; the message says why."""


# ---------------------------------------------------------------------------------------------
# the steps' results


@dataclass(frozen=True, eq=False)
class LoadedTrial:
    """A trial's two recordings: Computer 1's crank and Computer 2's channels."""

    c1: sync.C1Crank
    time_s: np.ndarray               # Computer 2 sample times [s]
    fs_hz: float                     # Computer 2 sampling rate [Hz]
    channels: Mapping[str, np.ndarray]   # C2_CHANNELS, calibrated
    stim: np.ndarray                 # Computer 2's stimulation flag (bool)


@dataclass(frozen=True, eq=False)
class TrialAlignments:
    """A trial's switch events and its whole-revolution alignments, before the session."""

    crossings_s: np.ndarray          # Computer 1 switch-angle crossings [s]
    crossing_usable: np.ndarray      # bool per crossing: not inside a stall
    edges_s: np.ndarray              # Computer 2 switch edges [s]
    options: tuple[sync.Alignment, ...]
    by_stim: sync.Alignment | None   # the alternative the stimulation flag singles out
    problem: str = ""                # why the trial cannot be synchronised ("" if it can)


@dataclass(frozen=True)
class TrialSync:
    """A trial's synchronisation: the alignment used, its own, how and with which drift."""

    alignment: sync.Alignment        # the offset used
    own: sync.Alignment              # the trial's own least-squares offset under the drift
    resolution: str                  # "stimulation", "session" or "recording_overlap"
    offset_source: str               # "trial" or "session_clock"
    drift: float                     # the session's clock drift [s/s]
    n_options: int                   # whole-revolution alternatives


@dataclass(frozen=True)
class ChannelFilter:
    """What filtering found on one force channel."""

    n_spikes: int
    hum_n: float                     # mains hum amplitude before the notch [N]
    cutoff_hz: float                 # low-pass cut-off used [Hz]


@dataclass(frozen=True, eq=False)
class SideSignals:
    """One leg's merged signals at Computer 2's samples."""

    pedal: PedalAngle                # potentiometer angle, gap filled, and its gap statistics
    pedal_abs_deg: np.ndarray        # absolute pedal angle [deg]
    fx_n: np.ndarray                 # horizontal pedal force, forward positive [N]
    fy_n: np.ndarray                 # vertical pedal force, downward positive [N]
    torque_nm: np.ndarray            # gross crank torque [N·m]


@dataclass(frozen=True, eq=False)
class MergedSignals:
    """Computer 1's crank resampled at Computer 2's samples, with both legs' signals."""

    time_c2_s: np.ndarray
    time_c1_s: np.ndarray            # the same instants on Computer 1's clock [s]
    crank_deg: np.ndarray            # cumulative crank angle, NaN outside Computer 1's log [deg]
    omega_dps: np.ndarray            # crank angular velocity for power [deg/s]
    erg_velocity_dps: np.ndarray     # the ergometer's velocity channel [deg/s]
    in_stall: np.ndarray             # bool: inside a Computer 1 stall
    stim: np.ndarray                 # Computer 2's stimulation flag (bool)
    right: SideSignals
    left: SideSignals
    filters: Mapping[str, ChannelFilter]     # by force channel

    def side(self, side: Side) -> SideSignals:
        """The signals of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True, eq=False)
class BinnedForces:
    """One leg's passive forces and gross torque in crank-angle bins."""

    fx_n: np.ndarray
    fy_n: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, eq=False)
class PassiveProfile:
    """Binned passive forces and torque (:func:`.passive.passive_profile`)."""

    angle_deg: np.ndarray            # bin centres [deg]
    right: BinnedForces
    left: BinnedForces
    n_revolutions: int               # complete revolutions behind it
    power_rev_sd_w: float            # revolution-to-revolution SD of mean power [W]

    def side(self, side: Side) -> BinnedForces:
        """The binned forces of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True)
class PassiveChoice:
    """The passive profile a trial's net forces subtract, and where it came from."""

    profile: PassiveProfile | None
    method: str                      # "trial", "last_revolution" or "" (none)
    source: str                      # passive trial id, "last revolution", ... or ""


@dataclass(frozen=True, eq=False)
class NetSide:
    """One leg's forces and torque net of the passive profile."""

    fx_n: np.ndarray
    fy_n: np.ndarray
    torque_nm: np.ndarray            # net crank torque [N·m]
    passive_torque_nm: np.ndarray    # the passive profile's torque [N·m]


@dataclass(frozen=True, eq=False)
class NetSignals:
    """Both legs' net forces and torque, and the stimulated side's instantaneous power."""

    right: NetSide
    left: NetSide
    power_w: np.ndarray              # stimulated side's net torque × ω [W]

    def side(self, side: Side) -> NetSide:
        """The net signals of ``side``."""
        return self.right if side is RIGHT else self.left


@dataclass(frozen=True, eq=False)
class PowerWindow:
    """The power window's samples and the mean powers over it (NaN without a window)."""

    in_window: np.ndarray            # bool per Computer 2 sample
    power_window_start_c2_s: float
    power_window_end_c2_s: float
    mean_power_w: float
    mean_power_se_w: float
    mean_power_ci95_w: float
    mean_power_other_side_w: float
    mean_passive_power_w: float
    mean_gross_power_w: float
    problem: str = ""                # why there is no window ("" if there is one)


@dataclass(frozen=True)
class CrankSpeed:
    """Mean crank speed and the crank's travel between stimulation pulses."""

    mean_crank_rpm: float
    mean_ergometer_rpm: float
    pulse_uncertainty_deg: float


@dataclass(frozen=True)
class FiringAngles:
    """Stimulation onset and offset angles, from Computer 1 (primary) and Computer 2 (check)."""

    n_bursts: int
    n_onsets_used: int
    n_offsets_used: int
    stim_on_deg: float
    stim_off_deg: float
    stim_on_c2_deg: float
    stim_off_c2_deg: float
    stim_on_lag_deg: float
    stim_off_lag_deg: float


@dataclass(frozen=True, eq=False)
class TrialAnalysis:
    """Step 5: a trial's net signals, power, speed, firing angles and profile."""

    passive: PassiveChoice
    net: NetSignals
    power: PowerWindow
    speed: CrankSpeed
    angles: FiringAngles
    profile: pd.DataFrame | None     # the stimulated side's profile (active trials)


@dataclass(frozen=True, eq=False)
class TrialState:
    """A trial's results so far: one per step, None where the step was not reached."""

    row: pd.Series                   # its trials.csv row
    loaded: LoadedTrial | None = None
    alignments: TrialAlignments | None = None
    sync: TrialSync | None = None
    signals: MergedSignals | None = None
    analysis: TrialAnalysis | None = None
    error: str = ""
    qa: tuple[dict, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the trial has not failed."""
        return not self.error

    def failed(self, message: str) -> TrialState:
        """The trial, failed with ``message`` (and its QA row)."""
        return replace(self, error=message, qa=self.qa + (
            check(where(self.row, STAGE_NAME), "cycling_trial", "fail", message=message),))

    def with_qa(self, rows) -> TrialState:
        """The trial with QA ``rows`` added."""
        return replace(self, qa=self.qa + tuple(rows))
