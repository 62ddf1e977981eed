"""Step 4 of the cycling stage: the passive profile a trial's net forces subtract (seed 003 §4.4.4).

:func:`passive_profile` bins a trial's forces and gross torque by crank angle (a whole passive
trial, or the samples of :func:`last_revolution_mask`, a trial's stimulation-free last
revolution); :func:`choose_passive` picks the profile each trial subtracts
(``cycling.passive_subtraction``, ``cycling.passive_fallback``); :func:`power_standard_error`
combines the trial's and the profile's noise into the standard error of mean power.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..qa import check, where
from . import kinetics as kin
from .results import (STAGE_NAME, BinnedForces, MergedSignals, PassiveChoice, PassiveProfile,
                      SideSignals, TrialState, is_active, stimulated_and_other)

__all__ = ["choose_passive", "last_revolution_mask", "passive_profile", "power_standard_error"]


def _binned_forces(crank: np.ndarray, side: SideSignals, bin_deg: float,
                   mask) -> tuple[np.ndarray, BinnedForces]:
    """The bin centres [deg] and one leg's binned forces and gross torque."""
    b = kin.binned_mean(crank, {"fx": side.fx_n, "fy": side.fy_n, "torque": side.torque_nm},
                        bin_deg, mask)
    return b["angle_deg"], BinnedForces(b["fx"], b["fy"], b["torque"])


def passive_profile(signals: MergedSignals, *, bin_deg: float, stimulated_side: str,
                    mask: np.ndarray | None = None) -> PassiveProfile:
    """Binned passive forces and torque of a trial (all of it, or the samples in ``mask``).

    With ``n_revolutions`` complete revolutions behind it and ``power_rev_sd_w``, the
    revolution-to-revolution SD of the stimulated side's mean power over them (NaN from one
    revolution, or for a ``mask``): what its noise puts into a trial's mean power
    (:func:`power_standard_error`).
    """
    crank = signals.crank_deg
    use = np.flatnonzero(np.isfinite(crank) if mask is None else (mask & np.isfinite(crank)))
    n_revs = int((crank[use[-1]] - crank[use[0]]) // 360.0) if use.size else 0
    rev_sd = np.nan
    if mask is None and n_revs >= 2:
        win = kin.revolution_window(crank, int(use[0]), n_revs - 1)
        if win is not None:
            torque = signals.side(stimulated_and_other(stimulated_side)[0]).torque_nm
            power = torque * np.deg2rad(signals.omega_dps)
            rev_sd = kin.successive_difference_sd(kin.per_revolution_means(crank, power, *win))
            n_revs -= 1                      # complete revolutions from the first TDC
    angle_deg, right = _binned_forces(crank, signals.right, bin_deg, mask)
    _, left = _binned_forces(crank, signals.left, bin_deg, mask)
    return PassiveProfile(angle_deg, right, left, max(n_revs, 1) if use.size else 0, rev_sd)


def power_standard_error(rev_power_w: np.ndarray, *, passive_revolutions: int,
                         passive_rev_sd_w: float) -> float:
    """Standard error of a trial's mean power from the scatter of its revolutions' mean powers.

    The n power revolutions each carry measurement noise of SD σ (estimated from their
    successive differences, so that fatigue's slow trend does not count); the passive profile
    subtracted from all of them carries the noise of its own m revolutions, SD σ_p (a passive
    trial's own scatter; for the trial's last revolution, σ_p = σ and m = 1):
    SE = √(σ²/n + σ_p²/m). Not included: the subject moving between a passive trial and this
    one, and muscle force not yet decayed in a last revolution.
    """
    sigma = kin.successive_difference_sd(rev_power_w)
    n = int(np.isfinite(rev_power_w).sum())
    m = int(passive_revolutions)
    sigma_p = passive_rev_sd_w
    if not np.isfinite(sigma_p):
        sigma_p = sigma
    if n < 2 or m < 1:
        return float("nan")
    return float(np.sqrt(sigma**2 / n + sigma_p**2 / m))


def last_revolution_mask(signals: MergedSignals, *, passive_settle_s: float) -> np.ndarray | None:
    """The last complete revolution of the trial, if it starts long enough after stimulation.

    It must start ``passive_settle_s`` [s] after the last stimulation sample (003 §4.4.4: the
    12 s protocol's final 2 s are unstimulated). Returns a mask of Computer 2 samples, or None.
    """
    crank, t2 = signals.crank_deg, signals.time_c2_s
    finite = np.flatnonzero(np.isfinite(crank))
    if finite.size < 2:
        return None
    end = finite[-1]
    start_angle = crank[end] - 360.0
    if crank[finite[0]] > start_angle:
        return None
    i0 = finite[np.searchsorted(crank[finite], start_angle)]
    on = np.flatnonzero(signals.stim)
    if on.size and t2[i0] < t2[on[-1]] + passive_settle_s:
        return None
    mask = np.zeros(crank.size, dtype=bool)
    mask[i0:end + 1] = True
    return mask


def _nearest_passive(row: pd.Series, passive: list[tuple[TrialState, PassiveProfile]]):
    """The passive trial nearest in trial order (an earlier one on a tie) and its profile."""
    own = int(row["trial"])
    numbers = [int(st.row["trial"]) for st, _ in passive]
    nearest = min(range(len(passive)), key=lambda k: (abs(numbers[k] - own), numbers[k] > own))
    return passive[nearest]


def choose_passive(state: TrialState, passive: list[tuple[TrialState, PassiveProfile]], *,
                   passive_subtraction: str, passive_fallback: str, profile_bin_deg: float,
                   stimulated_side: str, passive_settle_s: float) -> tuple[PassiveChoice, list]:
    """Step 4: the passive profile a trial subtracts, and its QA rows.

    ``passive`` holds the session's passive trials with their whole-trial profiles. Method
    ``trial``: the nearest passive trial's (a passive trial its own); ``last_revolution``: the
    trial's own last revolution (a passive trial: all of it). Where the method is not possible,
    ``passive_fallback = "other"`` uses the other one (a warning for an active trial).
    """
    active = is_active(state.row)
    own_last = (last_revolution_mask(state.signals, passive_settle_s=passive_settle_s)
                if active else None)
    own = next((p for st, p in passive if st is state), None)

    def from_trial():
        if not passive:
            return None, ""
        if not active:
            return own, state.row["trial_id"]
        nearest, profile = _nearest_passive(state.row, passive)
        return profile, nearest.row["trial_id"]

    def from_last():
        if not active:
            return own, "whole trial (passive)"
        if own_last is None:
            return None, ""
        return passive_profile(state.signals, bin_deg=profile_bin_deg,
                               stimulated_side=stimulated_side, mask=own_last), "last revolution"

    method = passive_subtraction
    first, second = (from_trial, from_last) if method == "trial" else (from_last, from_trial)
    profile, label = first()
    qa = []
    if profile is None and passive_fallback == "other":
        profile, label = second()
        if profile is not None:
            method = "last_revolution" if method == "trial" else "trial"
            if active:
                qa.append(check(where(state.row, STAGE_NAME), "passive_method", "warn",
                                message=f"passive_subtraction = {passive_subtraction!r} is not "
                                        f"possible for this trial; used {method!r} ({label})"))
    if profile is None:
        qa.append(check(where(state.row, STAGE_NAME), "passive_method", "fail",
                        message="no passive trial in the session and no stimulation-free last "
                                "revolution: net forces and power left empty"))
    return PassiveChoice(profile, method if profile is not None else "", label), qa

