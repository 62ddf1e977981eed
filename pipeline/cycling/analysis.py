"""Step 5 of the cycling stage: net forces and torque, power, crank speed, firing angles.

Seed 003 §4.4.4: the passive profile subtracted at each crank angle (:func:`net_signals`), mean
power over six complete revolutions with its standard error (:func:`power_window`), crank speed
(:func:`crank_speed`), the stimulation onset and offset angles (:func:`firing_angles`) and the
stimulated side's profile; :func:`analyse_trial` runs them, :func:`analysis_qa` checks them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pandas as pd

from ..qa import TRIAL_KEYS, check, where
from ..signal import circular_mean_deg
from . import kinetics as kin
from . import sync
from .passive import power_standard_error
from .results import (LEFT, RIGHT, STAGE_NAME, CrankSpeed, FiringAngles, MergedSignals, NetSide,
                      NetSignals, PassiveChoice, PassiveProfile, PowerWindow, Side, TrialAnalysis,
                      is_active, stimulated_and_other)

__all__ = ["analyse_trial", "analysis_qa", "crank_speed", "firing_angles", "net_signals",
           "power_window"]


def _net_side(side: Side, signals: MergedSignals, passive: PassiveProfile | None,
              crank_m: float) -> NetSide:
    crank = signals.crank_deg
    if passive is None:
        return NetSide(*(np.full(crank.size, np.nan) for _ in range(4)))
    gross, binned = signals.side(side), passive.side(side)
    fx_p, fy_p, torque_p = kin.periodic_profiles(
        passive.angle_deg, [binned.fx_n, binned.fy_n, binned.torque_nm], crank)
    fxn = gross.fx_n - fx_p
    fyn = gross.fy_n - fy_p
    return NetSide(fxn, fyn, kin.crank_torque(fxn, fyn, crank + side.phase_deg, crank_m),
                   torque_p)


def net_signals(signals: MergedSignals, passive: PassiveProfile | None, *, crank_m: float,
                stimulated_side: str) -> NetSignals:
    """Both legs' forces net of the passive profile at each crank angle, net torque, power."""
    right = _net_side(RIGHT, signals, passive, crank_m)
    left = _net_side(LEFT, signals, passive, crank_m)
    stim_net = right if stimulated_and_other(stimulated_side)[0] is RIGHT else left
    return NetSignals(right, left, stim_net.torque_nm * np.deg2rad(signals.omega_dps))


@lru_cache(maxsize=64)
def _t975(dof: int) -> float:
    """Student's t 97.5 % point with ``dof`` degrees of freedom."""
    from scipy.stats import t as t_dist            # slow to import: imported when first needed
    return float(t_dist.ppf(0.975, dof))


def _window_start(signals: MergedSignals, active: bool) -> int | None:
    """First stimulation onset with crank data (active), or first crank sample (passive)."""
    finite = np.isfinite(signals.crank_deg)
    stim = signals.stim
    if active:
        rise = np.flatnonzero(stim[1:] & ~stim[:-1] & finite[1:]) + 1
        return int(rise[0]) if rise.size else None
    first = np.flatnonzero(finite)
    return int(first[0]) if first.size else None


def power_window(signals: MergedSignals, net: NetSignals, passive: PassiveProfile | None, *,
                 active: bool, power_revolutions: int, stimulated_side: str) -> PowerWindow:
    """Mean power over the power window, with its SE and 95 % CI.

    The window is ``power_revolutions`` complete revolutions from the first TDC after the first
    stimulation onset (a passive trial: after its first sample).
    """
    crank = signals.crank_deg
    omega = np.deg2rad(signals.omega_dps)
    start = _window_start(signals, active)
    win = kin.revolution_window(crank, start, power_revolutions) if start is not None else None
    in_window = np.zeros(crank.size, dtype=bool)
    if win is None:
        why = ("no stimulation onset with crank data after it" if start is None else
               f"fewer than {power_revolutions} complete revolutions after the first "
               "stimulation onset")
        return PowerWindow(in_window, *([np.nan] * 8), problem=why)
    i0, i1 = win
    in_window[i0:i1] = True
    w = omega[i0:i1]
    stim_side, other = stimulated_and_other(stimulated_side)
    rev_power = kin.per_revolution_means(crank, net.power_w, i0, i1)
    se = (power_standard_error(rev_power, passive_revolutions=passive.n_revolutions,
                               passive_rev_sd_w=passive.power_rev_sd_w)
          if passive is not None and active else np.nan)
    t2 = signals.time_c2_s
    return PowerWindow(
        in_window, float(t2[i0]), float(t2[i1]),
        mean_power_w=float(np.mean(net.side(stim_side).torque_nm[i0:i1] * w)),
        mean_power_se_w=se,
        mean_power_ci95_w=se * _t975(max(rev_power.size - 1, 1)),
        mean_power_other_side_w=float(np.mean(net.side(other).torque_nm[i0:i1] * w)),
        mean_passive_power_w=float(np.mean(net.side(stim_side).passive_torque_nm[i0:i1] * w)),
        mean_gross_power_w=float(np.mean(signals.side(stim_side).torque_nm[i0:i1] * w)))


def crank_speed(signals: MergedSignals, *, pulse_rate_hz: float) -> CrankSpeed:
    """Mean crank and ergometer speed [rpm] and the crank's travel per pulse [deg]."""
    if not np.isfinite(signals.crank_deg).any():
        return CrankSpeed(np.nan, np.nan, np.nan)
    omega = np.nanmean(signals.omega_dps)
    return CrankSpeed(float(omega / 6.0), float(np.nanmean(signals.erg_velocity_dps) / 6.0),
                      float(omega / pulse_rate_hz))


def firing_angles(c1: sync.C1Crank, signals: MergedSignals, *, onset_set_deg: float,
                  offset_set_deg: float) -> FiringAngles:
    """Stimulation onset and offset angles, each a circular mean (003 §4.4.4).

    From Computer 1's switching packets (primary) and Computer 2's stimulation edges (check).
    """
    finite = np.isfinite(signals.crank_deg)
    on_deg, off_deg, n_bursts = kin.burst_angles(c1.time_s, c1.stim, c1.angle_deg,
                                                 onset_set_deg, offset_set_deg)
    on_c2, off_c2, _ = kin.burst_angles(signals.time_c2_s[finite], signals.stim[finite],
                                        signals.crank_deg[finite], onset_set_deg, offset_set_deg)
    stim_on, stim_off = circular_mean_deg(on_deg), circular_mean_deg(off_deg)
    return FiringAngles(
        n_bursts, int(on_deg.size), int(off_deg.size), stim_on, stim_off,
        circular_mean_deg(on_c2), circular_mean_deg(off_c2),
        float(kin.angle_difference_deg(stim_on, onset_set_deg)),
        float(kin.angle_difference_deg(stim_off, offset_set_deg)))


def _set_angle(row: pd.Series, key: str) -> float:
    return float(row[key]) if pd.notna(row.get(key)) else np.nan


def _trial_profile(row: pd.Series, signals: MergedSignals, net: NetSignals,
                   in_window: np.ndarray, *, bin_deg: float, stimulated_side: str) -> pd.DataFrame:
    """The stimulated side's binned net, gross and passive torque and net forces (power window)."""
    side = stimulated_and_other(stimulated_side)[0]
    n = net.side(side)
    b = kin.binned_mean(signals.crank_deg, {
        "net_torque_nm": n.torque_nm, "torque_nm": signals.side(side).torque_nm,
        "passive_torque_nm": n.passive_torque_nm, "net_fx_n": n.fx_n, "net_fy_n": n.fy_n},
        bin_deg, in_window)
    keys = {k: row[k] for k in TRIAL_KEYS}
    # a text key as a column of its value: pandas infers the dtype it gives the scalar, faster
    n = b["angle_deg"].size
    keys = {k: np.full(n, v, dtype=object) if isinstance(v, str) else v for k, v in keys.items()}
    return pd.DataFrame({**keys, **b})


def analyse_trial(row: pd.Series, c1: sync.C1Crank, signals: MergedSignals,
                  passive: PassiveChoice, *, crank_m: float, stimulated_side: str,
                  power_revolutions: int, profile_bin_deg: float,
                  pulse_rate_hz: float) -> TrialAnalysis:
    """Step 5: net forces and torque, power, crank speed, firing angles and the 2° profile."""
    active = is_active(row)
    net = net_signals(signals, passive.profile, crank_m=crank_m, stimulated_side=stimulated_side)
    power = power_window(signals, net, passive.profile, active=active,
                         power_revolutions=power_revolutions, stimulated_side=stimulated_side)
    profile = (_trial_profile(row, signals, net, power.in_window, bin_deg=profile_bin_deg,
                              stimulated_side=stimulated_side)
               if active and not power.problem else None)
    angles = firing_angles(c1, signals, onset_set_deg=_set_angle(row, "onset_deg"),
                           offset_set_deg=_set_angle(row, "offset_deg"))
    return TrialAnalysis(passive, net, power, crank_speed(signals, pulse_rate_hz=pulse_rate_hz),
                         angles, profile)


def analysis_qa(row: pd.Series, analysis: TrialAnalysis) -> list[dict]:
    """QA of step 5: no power window; an active trial without stimulation."""
    qa = []
    if analysis.power.problem:
        qa.append(check(where(row, STAGE_NAME), "power_revolutions", "fail",
                        message=analysis.power.problem))
    if is_active(row) and analysis.angles.n_bursts == 0:
        qa.append(check(where(row, STAGE_NAME), "stimulation", "fail",
                        message="no stimulation flag in an active trial"))
    return qa

