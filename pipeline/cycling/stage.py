"""The FES-cycling stage: every cycling trial of a study → synchronised, resampled, forces, torque,
power (seed 003 §4.4.4; synchronisation beyond the thesis in :mod:`.sync`).

Per session (subject × cycling session):

1. Computer 1: calibrated crank angle made cumulative, velocity, dropped packets and stalls
   (:func:`.sync.prepare_c1`); the switch-angle crossings; Computer 2's switch edges; every
   whole-revolution alignment, resolved by the stimulation flag, the session or the overlap.
2. Session clock: drift (ppm ± SE) from the trend of the offsets; each trial's final offset.
3. Resampling (§4.4.4): cubic splines of Computer 1's angle and velocity against its time,
   evaluated at Computer 2's corrected sample times.
4. Pedal angle: potentiometer gap found and filled (:mod:`.pedal`), hum notched, absolute angle.
5. Forces: spikes removed, mains notched, zero-lag Butterworth low-pass (``filter.*``); Fx, Fy
   (Eq. 4.4.4.1–2), crank torque (Eq. 4.2.3.9), passive subtraction (whole passive trial or last
   revolution), instantaneous and mean power over six complete revolutions, firing angles.

Tables: ``cycling_trials``, ``cycling_profiles``, ``cycling_sessions``, ``cycling_fatigue``,
``cycling_crank``, ``cycling_trace`` and ``qa`` rows; docs/methods.md §6 lists every column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.stats import t as t_dist

from ..io import RawFormatError
from ..runner import Context, Stage, carry_trial_columns, qa_rows
from ..signal import butterworth_zero_lag, despike, mains_amplitude, remove_mains, residual_analysis
from ..study import Settings, is_cycling
from . import kinetics as kin
from . import sync
from .pedal import absolute_pedal_deg, prepare_pedal
from .sweeps import assign_sweeps

TRIAL_KEYS = ["trial_id", "subject", "session", "trial"]
FORCE_CHANNELS = ("shear_r", "normal_r", "shear_l", "normal_l")
C2_CHANNELS = (*FORCE_CHANNELS, "pedal_r", "pedal_l", "stim", "switch")
CRANK_TABLE_STEP = 25          # cycling_crank keeps every 25th Computer 2 sample (10 Hz)
SESSION_LIMIT_S = 0.3          # a session prediction must fall within a quarter revolution


def _where(row) -> dict:
    return {k: row[k] for k in TRIAL_KEYS} | {"stage": "cycling"}


@dataclass
class Trial:
    """One cycling trial as it moves through the stage."""

    row: pd.Series
    c1: sync.C1Crank | None = None
    t2: np.ndarray | None = None
    fs: float = np.nan
    c2: dict = field(default_factory=dict)
    stim2: np.ndarray | None = None
    crossings: np.ndarray | None = None
    crossings_usable: np.ndarray | None = None
    edges: np.ndarray | None = None
    options: list = field(default_factory=list)
    chosen: sync.Alignment | None = None
    own: sync.Alignment | None = None
    resolution: str = ""
    offset_source: str = ""
    drift: float = 0.0
    error: str = ""
    qa: list = field(default_factory=list)
    out: dict = field(default_factory=dict)          # the cycling_trials row
    arrays: dict = field(default_factory=dict)       # merged signals at Computer 2's samples

    @property
    def ok(self) -> bool:
        return not self.error

    @property
    def t_ref(self) -> float:
        return self.chosen.t_ref_s if self.chosen is not None else np.nan

    def fail(self, message: str) -> None:
        self.error = message
        self.qa.append(_where(self.row) | {"check": "cycling_trial", "status": "fail",
                                           "message": message})


# ---------------------------------------------------------------------------------------------
# 1. reading and per-trial alignment


def load_trial(row: pd.Series, recordings: dict, settings: Settings) -> Trial:
    cs = settings.cycling
    tr = Trial(row=row)
    main = recordings["main"]
    if "c1" not in recordings:
        tr.fail("no Computer 1 log (file_c1) for a cycling trial")
        return tr
    missing = [c for c in C2_CHANNELS if c not in main.channels]
    if missing:
        tr.fail(f"Computer 2 file lacks channel(s) {', '.join(missing)}")
        return tr
    try:
        tr.c1 = sync.prepare_c1(recordings["c1"], cs)
    except sync.SyncError as exc:
        tr.fail(str(exc))
        return tr
    tr.t2 = np.asarray(main.time_s, dtype=float)
    tr.fs = float(main.rate_hz)
    tr.c2 = {c: main.data[c].to_numpy(dtype=float) for c in C2_CHANNELS}
    tr.stim2 = tr.c2["stim"] > cs.stim_threshold_v
    tr.crossings, tr.crossings_usable = sync.c1_switch_crossings(tr.c1, cs)
    tr.edges = sync.c2_switch_edges(tr.t2, tr.c2["switch"], cs)
    if tr.edges.size == 0:
        tr.fail(f"no {cs.switch_edge} switch edges on Computer 2's 'switch' channel (threshold "
                f"{cs.switch_threshold_v:g} V): the trial cannot be synchronised")
        return tr
    if tr.crossings.size == 0:
        tr.fail(f"Computer 1's crank never passes the switch angle {cs.switch_angle_deg:g}°")
        return tr
    tr.options = sync.alignments(tr.crossings[tr.crossings_usable], tr.edges, cs)
    if not tr.options:
        tr.fail(f"no alignment pairs {cs.min_sync_pairs} or more of Computer 2's "
                f"{tr.edges.size} switch edges with Computer 1's {tr.crossings.size} "
                f"switch-angle crossings within {cs.sync_tolerance_ms:g} ms")
        return tr
    best = sync.resolve_by_stim(tr.c1, tr.t2, tr.stim2, tr.options)
    if best is not None:
        tr.chosen, tr.resolution = best, "stimulation"
    return tr


# ---------------------------------------------------------------------------------------------
# 2. the session clock


def synchronise_session(trials: list[Trial], settings: Settings) -> dict:
    """Resolve the remaining trials from the session, fit the drift, set each final offset.

    Returns the ``cycling_sessions`` row (without the identity columns).
    """
    cs = settings.cycling
    live = [t for t in trials if t.ok]
    anchors = [t for t in live if t.chosen is not None]

    def predict_from(group):
        if len(group) >= cs.min_drift_trials:
            fit = sync.fit_drift([t.t_ref for t in group], [t.chosen.offset_s for t in group],
                                 cs.min_drift_trials)
            if fit is not None:
                return fit.offset_s, fit.t_ref_s, fit.drift_ppm * 1e-6
        ref = group[0]
        return ref.chosen.offset_s, ref.t_ref, 0.0

    for t in live:
        if t.chosen is not None:
            continue
        if anchors:
            o, tref, d = predict_from(anchors)
            pick = sync.nearest_option(t.options, o, tref, d, SESSION_LIMIT_S)
            if pick is not None:
                t.chosen, t.resolution = pick, "session"
                continue
        t.chosen = sync.resolve_by_overlap(t.c1, t.t2, t.options)
        t.resolution = "recording_overlap"
    overlap = [t for t in live if t.resolution == "recording_overlap"]
    if overlap and not anchors and len(overlap) >= cs.min_drift_trials:
        # no trial is resolved by the flag: make the overlap choices agree with each other
        o, tref, d = predict_from(overlap)
        for t in overlap:
            pick = sync.nearest_option(t.options, o, tref, d, SESSION_LIMIT_S)
            if pick is not None:
                t.chosen = pick

    row = {"n_trials": len(trials), "n_synchronised": len(live),
           "n_resolved_stimulation": sum(t.resolution == "stimulation" for t in live),
           "n_resolved_session": sum(t.resolution == "session" for t in live),
           "n_resolved_overlap": sum(t.resolution == "recording_overlap" for t in live),
           "drift_ppm": np.nan, "drift_se_ppm": np.nan, "drift_trials": 0,
           "drift_rms_ms": np.nan, "offset_at_ref_s": np.nan, "ref_c1_s": np.nan}
    fit = None
    if cs.drift_fit == "session" and len(live) >= cs.min_drift_trials:
        good = [t for t in live if t.chosen.rms_ms <= settings.qa.max_sync_residual_ms]
        fit = sync.fit_drift([t.t_ref for t in good], [t.chosen.offset_s for t in good],
                             cs.min_drift_trials)
    drift = fit.drift_ppm * 1e-6 if fit is not None else 0.0
    if fit is not None:
        row.update(drift_ppm=fit.drift_ppm, drift_se_ppm=fit.se_ppm, drift_trials=fit.n_trials,
                   drift_rms_ms=fit.rms_ms, offset_at_ref_s=fit.offset_s, ref_c1_s=fit.t_ref_s)
    for t in live:
        t.drift = drift
        t.own = sync.refit_offset(t.chosen, drift)
        t.chosen = t.own
        t.offset_source = "trial"
        if fit is not None and cs.session_clock == "line":
            line = fit.offset_s + drift * (t.t_ref - fit.t_ref_s)
            # the line is used only where the trial agrees with it (the clocks were not reset)
            if abs(line - t.own.offset_s) * 1e3 <= max(3.0, 3 * t.own.rms_ms / math.sqrt(t.own.n_pairs)):
                c1d = t.own.pairs_c1 + drift * (t.own.pairs_c1 - t.own.t_ref_s)
                res = (t.own.pairs_c2 - c1d - line) * 1e3
                t.chosen = sync.Alignment(line, t.own.t_ref_s, t.own.pairs_c1, t.own.pairs_c2,
                                          float(np.sqrt(np.mean(res**2))),
                                          float(np.max(np.abs(res))), t.own.stim_mismatch)
                t.offset_source = "session_clock"
    return row


# ---------------------------------------------------------------------------------------------
# 3–5. merged signals, forces, torque


def _filter_forces(tr: Trial, settings: Settings) -> dict:
    fset = settings.filter
    out, info = {}, {}
    for ch in FORCE_CHANNELS:
        x, n_spikes = despike(tr.c2[ch], fset.spike_threshold_mad)
        hum = mains_amplitude(x - butterworth_zero_lag(x, tr.fs, min(10.0, 0.4 * tr.fs)), tr.fs,
                              fset.mains_hz)
        x = remove_mains(x, tr.fs, fset.mains_hz)
        if fset.cutoff_hz == "residual":
            cutoff = residual_analysis(x, tr.fs, np.arange(1.0, min(40.0, 0.4 * tr.fs) + 1e-9, 0.5),
                                       fset.order).cutoff_hz
            if not np.isfinite(cutoff):
                cutoff = 10.0
        else:
            cutoff = float(fset.cutoff_hz)
        out[ch] = butterworth_zero_lag(x, tr.fs, cutoff, fset.order)
        info[ch] = (n_spikes, hum, cutoff)
    return out, info


def merge_signals(tr: Trial, settings: Settings, crank_m: float) -> None:
    """Crank angle at Computer 2's samples, pedal angles, filtered forces and gross torque."""
    cs = settings.cycling
    a = tr.chosen
    t1 = sync.c2_to_c1(tr.t2, a.offset_s, tr.drift, a.t_ref_s)
    inside = (t1 >= tr.c1.time_s[0]) & (t1 <= tr.c1.time_s[-1])
    crank = np.full(t1.size, np.nan)
    crank[inside] = tr.c1.angle_spline(t1[inside])
    omega = np.full(t1.size, np.nan)
    if cs.velocity_source == "angle":
        omega[inside] = tr.c1.angle_spline.derivative()(t1[inside])
    else:
        omega[inside] = tr.c1.velocity_spline(t1[inside])
    erg = np.full(t1.size, np.nan)
    erg[inside] = tr.c1.velocity_spline(t1[inside])
    in_stall = np.zeros(t1.size, dtype=bool)
    for lo, hi in tr.c1.stall_spans_s:
        in_stall |= (t1 > lo) & (t1 < hi)
    forces, info = _filter_forces(tr, settings)
    arrays = {"t_c2_s": tr.t2, "t_c1_s": t1, "crank_deg": crank, "omega_dps": omega,
              "erg_velocity_dps": erg, "in_stall": in_stall, "stim": tr.stim2}
    qa = []
    for side, phase in (("r", 0.0), ("l", 180.0)):
        ped = prepare_pedal(tr.c2[f"pedal_{side}"], cs.pedal_gap_deg, tr.fs,
                            settings.filter.mains_hz)
        phi = crank + phase
        p_abs = absolute_pedal_deg(ped.beta_deg, phi)
        fx, fy = kin.pedal_forces(forces[f"shear_{side}"], forces[f"normal_{side}"], p_abs)
        arrays.update({f"pedal_abs_{side}_deg": p_abs, f"pedal_gap_{side}": ped.gap_mask,
                       f"fx_{side}_n": fx, f"fy_{side}_n": fy,
                       f"torque_{side}_nm": kin.crank_torque(fx, fy, phi, crank_m)})
        tr.out[f"n_pedal_gaps_{side}"] = ped.n_gaps
        tr.out[f"pedal_gap_max_samples_{side}"] = ped.longest_gap_samples
        tr.out[f"pedal_hum_{side}_deg"] = ped.hum_deg
        revs = np.nanmax(crank) / 360.0 - np.nanmin(crank) / 360.0 if inside.any() else 0.0
        expected = tr.t2.size / tr.fs * np.nanmedian(omega) / 360.0 if inside.any() else 0.0
        if inside.any() and abs(ped.n_gaps - expected) > 2:
            qa.append(_where(tr.row) | {
                "check": f"pedal_gap_{side}", "status": "warn", "value": float(ped.n_gaps),
                "limit": float(round(expected)),
                "message": f"pedal_{side}: {ped.n_gaps} potentiometer gaps found where about "
                           f"{expected:.0f} revolutions were recorded ({revs:.1f} with crank)"})
    for ch, (n_spikes, hum, cutoff) in info.items():
        tr.out[f"spikes_{ch}"] = n_spikes
        tr.out[f"hum_{ch}_n"] = hum
        tr.out[f"cutoff_{ch}_hz"] = cutoff
        if hum > settings.filter.hum_threshold_n:
            qa.append(_where(tr.row) | {
                "check": f"mains_hum_{ch}", "status": "warn", "value": hum,
                "limit": settings.filter.hum_threshold_n,
                "message": f"{settings.filter.mains_hz:g} Hz hum of {hum:.2f} N on {ch}, "
                           "removed by a notch filter"})
        if n_spikes:
            qa.append(_where(tr.row) | {
                "check": f"spikes_{ch}", "status": "warn", "value": float(n_spikes), "limit": 0.0,
                "message": f"{n_spikes} spike sample(s) on {ch} replaced by interpolation"})
    tr.qa += qa
    tr.arrays = arrays


def _sides(settings: Settings) -> tuple[str, str]:
    return ("r", "l") if settings.cycling.stimulated_side == "right" else ("l", "r")


def passive_profile(tr: Trial, settings: Settings, mask=None) -> dict:
    """Binned passive forces and torque of ``tr`` (all of it, or the samples in ``mask``), with
    ``n_revolutions`` complete revolutions behind it and ``power_rev_sd_w``, the revolution-to-
    revolution SD of the stimulated side's mean power over them (NaN from one revolution): what
    its noise puts into a trial's mean power (:func:`power_standard_error`)."""
    a = tr.arrays
    values = {f"{q}_{s}": a[f"{q}_{s}_{u}"] for s in ("r", "l")
              for q, u in (("fx", "n"), ("fy", "n"), ("torque", "nm"))}
    profile = kin.binned_mean(a["crank_deg"], values, settings.cycling.profile_bin_deg, mask)
    crank = a["crank_deg"]
    use = np.flatnonzero(np.isfinite(crank) if mask is None else (mask & np.isfinite(crank)))
    n_revs = int((crank[use[-1]] - crank[use[0]]) // 360.0) if use.size else 0
    rev_sd = np.nan
    if mask is None and n_revs >= 2:
        win = kin.revolution_window(crank, int(use[0]), n_revs - 1)
        if win is not None:
            side = _sides(settings)[0]
            power = a[f"torque_{side}_nm"] * np.deg2rad(a["omega_dps"])
            rev_sd = kin.successive_difference_sd(kin.per_revolution_means(crank, power, *win))
            n_revs -= 1                      # complete revolutions from the first TDC
    profile.update(n_revolutions=max(n_revs, 1) if use.size else 0, power_rev_sd_w=rev_sd)
    return profile


def power_standard_error(rev_power_w: np.ndarray, passive: dict) -> float:
    """Standard error of a trial's mean power from the scatter of its revolutions' mean powers.

    The n power revolutions each carry measurement noise of SD σ (estimated from their
    successive differences, so that fatigue's slow trend does not count); the passive profile
    subtracted from all of them carries the noise of its own m revolutions, SD σ_p (a passive
    trial's own scatter; for the trial's last revolution, σ_p = σ and m = 1):
    SE = √(σ²/n + σ_p²/m). Not included: the subject moving between a passive trial and this
    one, and muscle force not yet decayed in a last revolution."""
    sigma = kin.successive_difference_sd(rev_power_w)
    n = int(np.isfinite(rev_power_w).sum())
    m = int(passive.get("n_revolutions", 0))
    sigma_p = passive.get("power_rev_sd_w", np.nan)
    if not np.isfinite(sigma_p):
        sigma_p = sigma
    if n < 2 or m < 1:
        return float("nan")
    return float(np.sqrt(sigma**2 / n + sigma_p**2 / m))


def last_revolution_mask(tr: Trial, settings: Settings) -> np.ndarray | None:
    """The last complete revolution of the trial, if it starts ``passive_settle_s`` after the
    last stimulation (003 §4.4.4: the 12 s protocol's final 2 s are unstimulated)."""
    a = tr.arrays
    crank = a["crank_deg"]
    finite = np.flatnonzero(np.isfinite(crank))
    if finite.size < 2:
        return None
    end = finite[-1]
    start_angle = crank[end] - 360.0
    if crank[finite[0]] > start_angle:
        return None
    i0 = finite[np.searchsorted(crank[finite], start_angle)]
    on = np.flatnonzero(tr.stim2)
    if on.size and tr.t2[i0] < tr.t2[on[-1]] + settings.cycling.passive_settle_s:
        return None
    mask = np.zeros(crank.size, dtype=bool)
    mask[i0:end + 1] = True
    return mask


def analyse_trial(tr: Trial, settings: Settings, passive: dict | None, passive_label: str,
                  method: str, crank_m: float) -> pd.DataFrame | None:
    """Net forces and torque, power, firing angles; returns the trial's 2° profile."""
    cs = settings.cycling
    a = tr.arrays
    stim_side, other = _sides(settings)
    crank = a["crank_deg"]
    omega = np.deg2rad(a["omega_dps"])
    out = tr.out
    out.update(passive_method=method, passive_source=passive_label)
    if passive is not None:
        for s, phase in (("r", 0.0), ("l", 180.0)):
            phi = crank + phase
            fxn = a[f"fx_{s}_n"] - kin.periodic_profile(passive, crank, f"fx_{s}")
            fyn = a[f"fy_{s}_n"] - kin.periodic_profile(passive, crank, f"fy_{s}")
            a[f"net_fx_{s}_n"], a[f"net_fy_{s}_n"] = fxn, fyn
            a[f"net_torque_{s}_nm"] = kin.crank_torque(fxn, fyn, phi, crank_m)
            a[f"passive_torque_{s}_nm"] = kin.periodic_profile(passive, crank, f"torque_{s}")
    else:
        for s in ("r", "l"):
            for q in ("net_fx", "net_fy"):
                a[f"{q}_{s}_n"] = np.full(crank.size, np.nan)
            a[f"net_torque_{s}_nm"] = np.full(crank.size, np.nan)
            a[f"passive_torque_{s}_nm"] = np.full(crank.size, np.nan)
    a["power_w"] = a[f"net_torque_{stim_side}_nm"] * omega

    # the power window: six complete revolutions from the first TDC after the first onset
    finite = np.isfinite(crank)
    rise = np.flatnonzero(tr.stim2[1:] & ~tr.stim2[:-1] & finite[1:]) + 1
    first = np.flatnonzero(finite)
    start = None
    if int(tr.row["active"]) == 1:
        start = int(rise[0]) if rise.size else None
    elif first.size:
        start = int(first[0])
    win = kin.revolution_window(crank, start, cs.power_revolutions) if start is not None else None
    a["in_power_window"] = np.zeros(crank.size, dtype=bool)
    profile = None
    if win is None:
        out.update(power_window_start_c2_s=np.nan, power_window_end_c2_s=np.nan,
                   mean_power_w=np.nan, mean_power_se_w=np.nan, mean_power_ci95_w=np.nan,
                   mean_power_other_side_w=np.nan,
                   mean_passive_power_w=np.nan, mean_gross_power_w=np.nan)
        why = ("no stimulation onset with crank data after it" if start is None else
               f"fewer than {cs.power_revolutions} complete revolutions after the first "
               "stimulation onset")
        tr.qa.append(_where(tr.row) | {"check": "power_revolutions", "status": "fail",
                                       "message": why})
    else:
        i0, i1 = win
        a["in_power_window"][i0:i1] = True
        w = omega[i0:i1]
        rev_power = kin.per_revolution_means(crank, a["power_w"], i0, i1)
        se = (power_standard_error(rev_power, passive)
              if passive is not None and int(tr.row["active"]) == 1 else np.nan)
        out.update(power_window_start_c2_s=float(tr.t2[i0]), power_window_end_c2_s=float(tr.t2[i1]),
                   mean_power_w=float(np.mean(a[f"net_torque_{stim_side}_nm"][i0:i1] * w)),
                   mean_power_se_w=se,
                   mean_power_ci95_w=se * float(t_dist.ppf(0.975, max(rev_power.size - 1, 1))),
                   mean_power_other_side_w=float(np.mean(a[f"net_torque_{other}_nm"][i0:i1] * w)),
                   mean_passive_power_w=float(np.mean(a[f"passive_torque_{stim_side}_nm"][i0:i1] * w)),
                   mean_gross_power_w=float(np.mean(a[f"torque_{stim_side}_nm"][i0:i1] * w)))
        if int(tr.row["active"]) == 1:
            b = kin.binned_mean(crank, {
                "net_torque_nm": a[f"net_torque_{stim_side}_nm"],
                "torque_nm": a[f"torque_{stim_side}_nm"],
                "passive_torque_nm": a[f"passive_torque_{stim_side}_nm"],
                "net_fx_n": a[f"net_fx_{stim_side}_n"], "net_fy_n": a[f"net_fy_{stim_side}_n"]},
                cs.profile_bin_deg, a["in_power_window"])
            profile = pd.DataFrame({**{k: tr.row[k] for k in TRIAL_KEYS}, **b})
    out["mean_crank_rpm"] = float(np.nanmean(a["omega_dps"]) / 6.0) if finite.any() else np.nan
    out["mean_ergometer_rpm"] = float(np.nanmean(a["erg_velocity_dps"]) / 6.0) if finite.any() else np.nan
    out["pulse_uncertainty_deg"] = float(np.nanmean(a["omega_dps"]) / cs.pulse_rate_hz) if finite.any() else np.nan
    # firing angles: Computer 1's switching packets (primary) and Computer 2's stim edges (check)
    on_set = float(tr.row["onset_deg"]) if pd.notna(tr.row.get("onset_deg")) else np.nan
    off_set = float(tr.row["offset_deg"]) if pd.notna(tr.row.get("offset_deg")) else np.nan
    on_deg, off_deg, n_bursts = kin.burst_angles(tr.c1.time_s, tr.c1.stim, tr.c1.angle_deg,
                                                 on_set, off_set)
    on_c2, off_c2, _ = kin.burst_angles(tr.t2[finite], tr.stim2[finite], crank[finite],
                                        on_set, off_set)
    out.update(n_bursts=n_bursts, n_onsets_used=int(on_deg.size), n_offsets_used=int(off_deg.size),
               stim_on_deg=kin.circular_mean_deg(on_deg), stim_off_deg=kin.circular_mean_deg(off_deg),
               stim_on_c2_deg=kin.circular_mean_deg(on_c2), stim_off_c2_deg=kin.circular_mean_deg(off_c2))
    out["stim_on_lag_deg"] = float(kin.angle_difference_deg(out["stim_on_deg"], on_set))
    out["stim_off_lag_deg"] = float(kin.angle_difference_deg(out["stim_off_deg"], off_set))
    if int(tr.row["active"]) == 1 and n_bursts == 0:
        tr.qa.append(_where(tr.row) | {"check": "stimulation", "status": "fail",
                                       "message": "no stimulation flag in an active trial"})
    return profile


# ---------------------------------------------------------------------------------------------
# the session and the stage


@dataclass
class SessionResult:
    trials: list
    session_row: dict
    profiles: list


def _crank_length(study, row) -> float:
    subj = study.subjects.set_index("subject")
    if "crank_length_m" in subj.columns and row["subject"] in subj.index:
        v = subj.loc[row["subject"], "crank_length_m"]
        if pd.notna(v):
            return float(v)
    return np.nan


def analyse_session(ctx: Context, rows: pd.DataFrame) -> SessionResult:
    """Every trial of one subject × session through the stage (also used by ``nmes inspect``)."""
    study = ctx.study
    settings = study.settings
    cs = settings.cycling
    trials: list[Trial] = []
    for _, row in rows.sort_values("trial").iterrows():
        try:
            recs = ctx.recordings(row)
        except RawFormatError as exc:
            tr = Trial(row=row)
            tr.fail(str(exc))
            trials.append(tr)
            continue
        trials.append(load_trial(row, recs, settings))
    session_row = synchronise_session(trials, settings)
    for tr in trials:
        if not tr.ok:
            continue
        crank_m = _crank_length(study, tr.row)
        if not np.isfinite(crank_m):
            tr.fail(f"subjects.csv gives no crank_length_m for {tr.row['subject']}")
            continue
        merge_signals(tr, settings, crank_m)
    live = [t for t in trials if t.ok]
    passive_trials = [t for t in live if int(t.row["active"]) == 0]
    profiles = []
    passive_profiles = {id(t): passive_profile(t, settings) for t in passive_trials}
    for tr in live:
        method, profile, label = cs.passive_subtraction, None, ""
        own_last = last_revolution_mask(tr, settings) if int(tr.row["active"]) == 1 else None

        def from_trial():
            if not passive_trials:
                return None, ""
            if int(tr.row["active"]) == 0:
                return passive_profiles[id(tr)], tr.row["trial_id"]
            # the nearest passive trial, an earlier one on a tie
            p = min(passive_trials, key=lambda q: (abs(int(q.row["trial"]) - int(tr.row["trial"])),
                                                   int(q.row["trial"]) > int(tr.row["trial"])))
            return passive_profiles[id(p)], p.row["trial_id"]

        def from_last():
            if int(tr.row["active"]) == 0:
                return passive_profile(tr, settings), "whole trial (passive)"
            if own_last is None:
                return None, ""
            return passive_profile(tr, settings, own_last), "last revolution"

        first, second = (from_trial, from_last) if method == "trial" else (from_last, from_trial)
        profile, label = first()
        if profile is None and cs.passive_fallback == "other":
            profile, label = second()
            if profile is not None:
                method = "last_revolution" if method == "trial" else "trial"
                if int(tr.row["active"]) == 1:
                    tr.qa.append(_where(tr.row) | {
                        "check": "passive_method", "status": "warn",
                        "message": f"passive_subtraction = {cs.passive_subtraction!r} is not "
                                   f"possible for this trial; used {method!r} ({label})"})
        if profile is None:
            tr.qa.append(_where(tr.row) | {
                "check": "passive_method", "status": "fail",
                "message": "no passive trial in the session and no stimulation-free last "
                           "revolution: net forces and power left empty"})
        prof = analyse_trial(tr, settings, profile, label, method if profile is not None else "",
                             _crank_length(study, tr.row))
        if prof is not None:
            profiles.append(prof)
    return SessionResult(trials, session_row, profiles)


def _trial_row(tr: Trial, settings: Settings) -> dict:
    r = tr.row
    row = {k: r[k] for k in TRIAL_KEYS}
    row.update(active=int(r["active"]) if pd.notna(r["active"]) else np.nan,
               muscle=r.get("muscle", ""),
               onset_set_deg=r.get("onset_deg", np.nan), offset_set_deg=r.get("offset_deg", np.nan),
               status="ok" if tr.ok else "failed", error=tr.error)
    if tr.c1 is not None:
        row.update(c1_packets=int(tr.c1.time_s.size), c1_dropped_packets=tr.c1.n_dropped,
                   c1_stalls=tr.c1.n_stalls, c1_max_gap_ms=tr.c1.max_gap_ms)
    if tr.edges is not None:
        row.update(switch_edges=int(tr.edges.size), c1_crossings=int(tr.crossings.size),
                   c1_crossings_in_stalls=int((~tr.crossings_usable).sum()))
    if tr.chosen is not None and tr.t2 is not None:
        a = tr.chosen
        t1_first = sync.c2_to_c1(tr.t2[0], a.offset_s, tr.drift, a.t_ref_s)
        row.update(sync_offset_s=float(tr.t2[0] - t1_first), sync_t_ref_c1_s=a.t_ref_s,
                   sync_offset_trial_s=tr.own.offset_s if tr.own is not None else np.nan,
                   sync_offset_source=tr.offset_source,
                   sync_pairs=a.n_pairs, sync_rms_ms=a.rms_ms, sync_max_ms=a.max_ms,
                   sync_trial_rms_ms=tr.own.rms_ms if tr.own is not None else np.nan,
                   sync_resolution=tr.resolution, sync_alternatives=len(tr.options),
                   stim_mismatch_samples=a.stim_mismatch, drift_ppm=tr.drift * 1e6)
    row.update(tr.out)
    return row


def _sync_qa(tr: Trial, settings: Settings) -> list[dict]:
    if not tr.ok or tr.chosen is None:
        return []
    limit = settings.qa.max_sync_residual_ms
    a = tr.chosen
    rows = [_where(tr.row) | {
        "check": "sync_residual", "status": "pass" if a.rms_ms <= limit else "fail",
        "value": a.rms_ms, "limit": limit,
        "message": "" if a.rms_ms <= limit else
        f"switch pairing RMS residual {a.rms_ms:.2f} ms exceeds qa.max_sync_residual_ms "
        f"({limit:g} ms): the trial is excluded"}]
    if tr.resolution == "recording_overlap":
        rows.append(_where(tr.row) | {
            "check": "sync_revolution", "status": "warn",
            "message": "neither the stimulation flag nor the session's other trials fix which "
                       "revolution the switch edges belong to; chose the alignment whose "
                       "recordings start and end together"})
    if tr.c1.n_stalls:
        rows.append(_where(tr.row) | {
            "check": "c1_stall", "status": "warn", "value": tr.c1.max_gap_ms,
            "limit": settings.cycling.max_packet_gap_ms,
            "message": f"{tr.c1.n_stalls} Computer 1 stall(s), longest {tr.c1.max_gap_ms:.0f} ms: "
                       "crank angle interpolated across; crossings inside not used for sync"})
    return rows


def _fatigue(trials: pd.DataFrame) -> pd.DataFrame:
    """Session 1 (003 §4.4.3): mean power of each 20 s sample against time, per subject."""
    s1 = trials[(trials["session"] == "cycling1") & (trials["active"] == 1)].copy()
    cols = ["subject", "trial_id", "trial", "time_min", "mean_power_w", "power_pct_first",
            "decline_pct"]
    if s1.empty:
        return pd.DataFrame(columns=cols)
    if "time_min" not in s1.columns or s1["time_min"].isna().all():
        s1["time_min"] = np.nan
    parts = []
    for subject, g in s1.sort_values("trial").groupby("subject", sort=True):
        g = g.copy()
        if g["time_min"].isna().all() and "sync_t_ref_c1_s" in g:
            g["time_min"] = (g["sync_t_ref_c1_s"] - g["sync_t_ref_c1_s"].min()) / 60.0
        ok = g[g["included"] & g["mean_power_w"].notna()]
        first = ok["mean_power_w"].iloc[0] if len(ok) else np.nan
        g["power_pct_first"] = 100.0 * g["mean_power_w"] / first
        last = ok["mean_power_w"].iloc[-1] if len(ok) else np.nan
        g["decline_pct"] = 100.0 * (1.0 - last / first)
        parts.append(g[cols])
    return pd.concat(parts, ignore_index=True)


def _trace(tr: Trial) -> pd.DataFrame:
    a = tr.arrays
    frame = pd.DataFrame({
        "trial_id": tr.row["trial_id"], "time_s": a["t_c2_s"] - a["t_c2_s"][0],
        "crank_deg": np.mod(a["crank_deg"], 360.0), "stim": a["stim"].astype(int),
        "switch_v": tr.c2["switch"], "pedal_abs_r_deg": a["pedal_abs_r_deg"],
        "fx_r_n": a["fx_r_n"], "fy_r_n": a["fy_r_n"], "torque_r_nm": a["torque_r_nm"],
        "passive_torque_r_nm": a["passive_torque_r_nm"], "net_torque_r_nm": a["net_torque_r_nm"],
        "power_w": a["power_w"], "in_power_window": a["in_power_window"],
        "pedal_gap_r": a["pedal_gap_r"], "in_stall": a["in_stall"]})
    c1_times = tr.chosen.pairs_c1 if tr.chosen is not None else np.empty(0)
    c2_of_c1 = c1_times + tr.chosen.offset_s + tr.drift * (c1_times - tr.chosen.t_ref_s)
    k = np.clip(np.round((c2_of_c1 - a["t_c2_s"][0]) * tr.fs).astype(int), 0, len(frame) - 1)
    frame["c1_switch_crossing"] = False
    frame.loc[k, "c1_switch_crossing"] = True
    return frame


def _with_sweeps(table: pd.DataFrame, sweeps: pd.DataFrame) -> pd.DataFrame:
    """``table`` with ``sweep`` and ``sweep_source`` (:func:`.sweeps.assign_sweeps`) after
    ``offset_set_deg``, in place of trials.csv's own ``sweep`` if it was carried."""
    if table.empty or "trial_id" not in table.columns:
        return table
    table = table.drop(columns=["sweep", "sweep_source"], errors="ignore")
    by_id = sweeps.set_index("trial_id")
    at = (table.columns.get_loc("offset_set_deg") + 1 if "offset_set_deg" in table
          else len(table.columns))
    table.insert(at, "sweep", table["trial_id"].map(by_id["sweep"]).fillna("").astype(object))
    table.insert(at + 1, "sweep_source",
                 table["trial_id"].map(by_id["sweep_source"]).fillna("").astype(object))
    return table


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    study = ctx.study
    settings = study.settings
    trials = study.valid_trials
    trials = trials[trials["session"].map(is_cycling)]
    failed = set(ctx.failed_trials)
    trials = trials[~trials["trial_id"].isin(failed)]
    rows, qa, profiles, sessions, crank_parts = [], [], [], [], []
    trace = None
    sessions_in_order = list(trials.groupby(["subject", "session"], sort=True))
    for (subject, session), group in ctx.iterate(sessions_in_order, "Cycling sessions"):
        res = analyse_session(ctx, group)
        for tr in res.trials:
            if not tr.ok:
                ctx.report_failure(tr.row["trial_id"], tr.error)
            qa += tr.qa + _sync_qa(tr, settings)
            row = _trial_row(tr, settings)
            flags = [q["check"] for q in tr.qa + _sync_qa(tr, settings)
                     if q["status"] in ("fail", "warn")]
            row["qa_flags"] = "; ".join(dict.fromkeys(flags))
            sync_ok = tr.ok and tr.chosen is not None and \
                tr.chosen.rms_ms <= settings.qa.max_sync_residual_ms
            row["sync_ok"] = bool(sync_ok)
            row["included"] = bool(sync_ok and np.isfinite(row.get("mean_power_w", np.nan)))
            rows.append(row)
            if tr.ok and tr.arrays:
                idx = np.arange(0, tr.t2.size, CRANK_TABLE_STEP)
                crank_parts.append(pd.DataFrame({
                    **{k: tr.row[k] for k in TRIAL_KEYS}, "sample": idx,
                    "c2_time_s": tr.t2[idx], "crank_deg": tr.arrays["crank_deg"][idx]}))
                if trace is None and int(tr.row["active"]) == 1 and sync_ok and \
                        np.isfinite(row.get("mean_power_w", np.nan)):
                    trace = _trace(tr)
        sessions.append({"subject": subject, "session": session, **res.session_row})
        if res.session_row["drift_trials"] == 0 and res.session_row["n_synchronised"]:
            qa.append({"trial_id": f"{subject}/{session}", "subject": subject, "session": session,
                       "stage": "cycling", "check": "clock_drift", "status": "warn",
                       "message": "too few synchronised trials to estimate the clock drift; "
                                  "none applied"})
        profiles += [p for p in res.profiles]
        for tr in res.trials:           # free the session's signals before the next
            tr.arrays, tr.c2 = {}, {}
    trial_table = carry_trial_columns(pd.DataFrame(rows), study.trials)
    # each trial's sweep of the searching strategy (003 §4.4.3), from trials.csv's rows (also
    # those set aside), so that a failed trial leaves its neighbours' runs intact; computed
    # after the carry so it replaces trials.csv's own `sweep` column, which it takes into account
    sweeps, sweep_qa = assign_sweeps(study.trials[study.trials["session"].map(is_cycling)])
    qa += sweep_qa
    trial_table = _with_sweeps(trial_table, sweeps)
    profile_table = (_with_sweeps(carry_trial_columns(pd.concat(profiles, ignore_index=True),
                                                      study.trials), sweeps)
                     if profiles else pd.DataFrame(columns=[*TRIAL_KEYS, "angle_deg",
                                                            "net_torque_nm"]))
    empty_trace = pd.DataFrame(columns=["trial_id", "time_s", "crank_deg"])
    return {
        "cycling_trials": trial_table,
        "cycling_profiles": profile_table,
        "cycling_sessions": pd.DataFrame(sessions),
        "cycling_fatigue": _fatigue(trial_table) if len(trial_table) else pd.DataFrame(),
        "cycling_crank": pd.concat(crank_parts, ignore_index=True) if crank_parts else
        pd.DataFrame(columns=[*TRIAL_KEYS, "sample", "c2_time_s", "crank_deg"]),
        "cycling_trace": trace if trace is not None else empty_trace,
        "qa": qa_rows(qa),
    }


STAGE = Stage(name="cycling", requires=("inventory",),
              provides=("cycling_trials", "cycling_profiles", "cycling_sessions",
                        "cycling_fatigue", "cycling_crank", "cycling_trace"),
              run=run)
