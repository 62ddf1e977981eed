"""The Biodex stage: every knee-extension trial of a study → contraction, trial and result tables.

003 §4.3.6–4.3.7 and 000 §3, per subject:

1. each trial's torque is cleared of mains hum where there is some (a notch, reported in QA)
   and of single-sample spikes (replaced by interpolation, reported in QA);
2. stimulation events come from the current monitor (:mod:`.events`);
3. weight torque: isometric, the mean torque of the passive trial at that angle; isokinetic, the fit
   ``a + b·cos θ`` to the passive 10 °/s trial (:mod:`.isokinetic`);
4. isometric and fatigue contractions get the timing parameters of Tables 4.3.6.1–4.3.6.2
   (:mod:`.isometric`); isokinetic contractions the torque where the knee extends through 60°;
5. trials whose current deviates from the subject's reference by more than the QA limit are
   excluded from the results (kept, flagged, in the trial and contraction tables and in ``qa``).

Tables written: ``biodex_contractions``, ``biodex_trials``, ``biodex_isokinetic``,
``biodex_weight``, ``biodex_torque_angle``, ``biodex_fatigue``, ``biodex_trace``; see
docs/methods.md §5 for every column.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ..io import RawFormatError
from ..qa import TRIAL_KEYS, check, qa_rows, where, where_study
from ..runner import Context, carry_trial_columns
from ..signal import despike, hum_amplitude, remove_mains, typical_step
from ..study import BIODEX_SESSIONS, BiodexSettings
from .events import stimulation_events
from .isokinetic import (WeightFit, extension_velocity_dps, fit_weight, movement_phases,
                         reference_samples)
from .isometric import TIMING_COLUMNS, timing_parameters

__all__ = ["SPIKE_GUARD_S", "STAGE_TABLES", "WEIGHT_FIT_VELOCITY_DPS", "PreparedTrial",
           "analyse_subject", "analyse_subject_trials", "current_qa", "inspect_trial", "isokinetic_contractions",
           "isometric_contractions", "isometric_weights", "passive_reference", "prepare_trial",
           "run", "weight_for"]

#: torque samples this close to a stimulation on/off are not despiked (s): the rise and fall
#: measured there can be faster than a noise-free recording's sample-to-sample steps
SPIKE_GUARD_S = 0.3
WEIGHT_FIT_VELOCITY_DPS = 10.0  # 003 §4.3.7: the slowest, least viscous passive trial


@dataclass
class PreparedTrial:
    """One Biodex trial's calibrated signals, cleared of hum, with its stimulation events."""

    row: pd.Series
    time_s: np.ndarray
    torque_nm: np.ndarray
    knee_deg: np.ndarray
    current_ma: np.ndarray
    rate_hz: float
    hum_nm: float
    events: pd.DataFrame
    torque_spikes: int = 0
    ext_velocity_dps: np.ndarray | None = None
    qa: list[dict] = field(default_factory=list)

    @property
    def isokinetic(self) -> bool:
        v = self.row["velocity_dps"]
        return bool(np.isfinite(v) and v > 0)


def prepare_trial(row: pd.Series, recording, settings: BiodexSettings, mains_hz: float,
                  spike_threshold_mad: float = 10.0) -> PreparedTrial:
    """Signals of one trial ready for analysis: hum removed from torque and angle if present,
    then torque spikes (``filter.spike_threshold_mad``; after the notch, so that hum does not
    widen the robust scale)."""
    rec = recording
    for channel in ("torque", "current", "angle"):
        if channel not in rec.channels:
            raise RawFormatError(rec.source, f"has no '{channel}' channel (channels: "
                                             f"{' '.join(rec.channels)})")
    t = rec.time_s
    fs = rec.rate_hz
    torque = rec.data["torque"].to_numpy()
    angle = rec.data["angle"].to_numpy()
    # Hum is measured on what a 10 Hz low-pass leaves, so contractions do not count as hum.
    hum = hum_amplitude(torque, fs, mains_hz)
    qa = []
    step = rec.resolution("torque")    # one A/D count: the scale's floor, also after a notch
    if not np.isfinite(step):
        step = typical_step(torque)
    if hum > settings.hum_threshold_nm:
        torque = remove_mains(torque, fs, mains_hz)
        angle = remove_mains(angle, fs, mains_hz)
        qa.append(check(where(row, "biodex"), "mains_hum", "warn", hum, settings.hum_threshold_nm,
                        f"{mains_hz:g} Hz hum of {hum:.2f} N·m on torque, removed by a notch "
                        "filter before analysis"))
    current = rec.data["current"].to_numpy()
    events = stimulation_events(t, current, settings.current_threshold_ma,
                                settings.current_rise_ma)
    # the torque's rise and fall around stimulation on/off are measured, never "spikes"
    edges = events[["stim_on_s", "stim_off_s"]].to_numpy(float).ravel()
    near = np.zeros(t.size, dtype=bool)
    for edge in edges[np.isfinite(edges)]:          # a few trains per trial
        near |= np.abs(t - edge) <= SPIKE_GUARD_S
    torque, n_spikes = despike(torque, spike_threshold_mad, min_scale=step, protect=near)
    if n_spikes:
        qa.append(check(where(row, "biodex"), "spikes_torque", "warn", float(n_spikes), 0.0,
                        f"{n_spikes} spike sample(s) on torque replaced by interpolation"))
    prepared = PreparedTrial(row, t, torque, angle, current, fs, hum, events,
                             torque_spikes=n_spikes, qa=qa)
    if prepared.isokinetic:
        prepared.ext_velocity_dps = extension_velocity_dps(t, angle)
    return prepared


# ---------------------------------------------------------------------------------------------
# Weight torque


def isometric_weights(trials: list[PreparedTrial]) -> dict[tuple[str, float], float]:
    """(session, angle) → mean torque of the passive trial at that angle (003 Table 4.3.6.1)."""
    weights = {}
    for p in trials:
        if p.row["active"] == 0 and not p.isokinetic:
            weights[(p.row["session"], float(p.row["angle_deg"]))] = float(p.torque_nm.mean())
    return weights


def weight_for(p: PreparedTrial, weights: dict, fit: WeightFit | None) -> tuple[float, str]:
    """The weight torque for an isometric contraction and where it came from."""
    angle = float(p.row["angle_deg"])
    for session in (p.row["session"], "isometric"):
        if (session, angle) in weights:
            return weights[(session, angle)], f"passive trial, {session} {angle:g}°"
    if fit is not None:
        return float(fit(np.mean(p.knee_deg))), "weight fit a + b·cos θ"
    return np.nan, "none"


# ---------------------------------------------------------------------------------------------
# Contractions


def isometric_contractions(p: PreparedTrial, weight_nm: float, settings: BiodexSettings
                           ) -> list[dict]:
    rows = []
    ev = p.events
    n = p.torque_nm.size
    for k, e in ev.iterrows():
        row = _contraction_base(p, e)
        row["knee_angle_deg"] = float(np.mean(p.knee_deg))
        row["weight_torque_nm"] = weight_nm
        reasons = []
        if e["stim_never_stops"]:
            reasons.append("stimulation never stops before the end of the file")
            row.update(dict.fromkeys(TIMING_COLUMNS, np.nan))
        else:
            next_on = int(ev["stim_on_idx"].iloc[k + 1]) if k + 1 < len(ev) else n
            first = int(ev["release_idx"].iloc[k - 1]) if k > 0 else 0
            params, flags = timing_parameters(p.time_s, p.torque_nm, int(e["stim_on_idx"]),
                                              int(e["stim_off_idx"]), next_on, first, settings)
            row.update(params)
            reasons += flags
        row["net_torque_nm"] = row["active_torque_nm"] - weight_nm
        if not np.isfinite(weight_nm):
            reasons.append("no passive trial or weight fit for the weight torque")
        row["contraction_flags"] = "; ".join(reasons)
        rows.append(row)
    return rows


def isokinetic_contractions(p: PreparedTrial, passive_ref: dict, settings: BiodexSettings
                            ) -> list[dict]:
    """One row per stimulated extension: torque as the knee extends through the reference."""
    rows = []
    velocity = float(p.row["velocity_dps"])
    phases = [ph for ph in movement_phases(p.ext_velocity_dps, velocity, p.time_s)
              if ph[2] == "extension"]
    for _, e in p.events.iterrows():
        row = _contraction_base(p, e)
        on_t = e["stim_on_s"]
        stop_idx = p.torque_nm.size if e["stim_never_stops"] else int(e["release_idx"])
        # The extension this train overlaps most.
        overlap = [min(stop_idx, s1) - max(int(e["stim_on_idx"]), s0) for s0, s1, _ in phases]
        reasons = []
        if e["stim_never_stops"]:
            reasons.append("stimulation never stops before the end of the file")
        if not phases or max(overlap) <= 0:
            reasons.append("stimulation not during a knee extension")
            row.update(_reference_nan())
            row["contraction_flags"] = "; ".join(reasons)
            rows.append(row)
            continue
        s0, s1, _ = phases[int(np.argmax(overlap))]
        window = reference_samples(p.knee_deg, p.ext_velocity_dps, s0, s1,
                                   settings.reference_angle_deg, settings.reference_window_deg)
        if window.size == 0:
            reasons.append(f"the knee did not extend through {settings.reference_angle_deg:g}°")
            row.update(_reference_nan())
        else:
            t_in, t_out = p.time_s[window[0]], p.time_s[window[-1]]
            off_t = np.inf if e["stim_never_stops"] else e["stim_off_s"]
            lead_ms = 1000 * (t_in - on_t)
            through = on_t <= t_in and off_t >= t_out
            active = float(p.torque_nm[window].mean())
            ref = passive_ref.get(velocity, {})
            row.update(reference_entry_s=t_in, reference_exit_s=t_out, stim_lead_ms=lead_ms,
                       reference_samples=int(window.size),
                       reference_velocity_dps=float(p.ext_velocity_dps[window].mean()),
                       active_torque_nm=active,
                       weight_torque_nm=ref.get("weight_torque_nm", np.nan),
                       passive_torque_nm=ref.get("passive_torque_nm", np.nan),
                       net_torque_nm=active - ref.get("measured_torque_nm", np.nan))
            if not through:
                reasons.append(f"stimulation not on through the {settings.reference_angle_deg:g}° "
                               "window")
            elif lead_ms < settings.min_stim_lead_ms:
                reasons.append(f"stimulation began {lead_ms:.0f} ms before the reference window, "
                               f"less than {settings.min_stim_lead_ms:g} ms "
                               "(biodex.min_stim_lead_ms)")
            if not ref:
                reasons.append(f"no passive trial at {velocity:g} °/s")
        row["contraction_flags"] = "; ".join(reasons)
        rows.append(row)
    return rows


def _reference_nan() -> dict:
    return dict(reference_entry_s=np.nan, reference_exit_s=np.nan, stim_lead_ms=np.nan,
                reference_samples=0, reference_velocity_dps=np.nan, active_torque_nm=np.nan,
                weight_torque_nm=np.nan, passive_torque_nm=np.nan, net_torque_nm=np.nan)


def _contraction_base(p: PreparedTrial, e: pd.Series) -> dict:
    return {**{k: p.row[k] for k in TRIAL_KEYS}, "contraction": int(e["contraction"]),
            "stim_on_s": e["stim_on_s"], "stim_off_s": e["stim_off_s"],
            "stim_duration_ms": 1000 * (e["stim_off_s"] - e["stim_on_s"]),
            "current_ma": e["current_ma"], "n_pulses": int(e["n_pulses"]),
            "stim_never_stops": bool(e["stim_never_stops"])}


def passive_reference(p: PreparedTrial, fit: WeightFit | None, settings: BiodexSettings
                      ) -> dict | None:
    """Weight and passive torque where a passive trial's knee extends through the reference."""
    velocity = float(p.row["velocity_dps"])
    idx = np.concatenate([reference_samples(p.knee_deg, p.ext_velocity_dps, s0, s1,
                                            settings.reference_angle_deg,
                                            settings.reference_window_deg)
                          for s0, s1, d in movement_phases(p.ext_velocity_dps, velocity,
                                                           p.time_s) if d == "extension"]
                         or [np.array([], dtype=int)])
    if idx.size == 0:
        return None
    measured = float(p.torque_nm[idx].mean())
    weight = float(fit(p.knee_deg[idx]).mean()) if fit is not None else np.nan
    return {"measured_torque_nm": measured, "weight_torque_nm": weight,
            "passive_torque_nm": measured - weight, "reference_samples": int(idx.size)}


# ---------------------------------------------------------------------------------------------
# The stage


def _weight_fit(subject_trials: list[PreparedTrial], settings: BiodexSettings, qa: list
                ) -> WeightFit | None:
    candidates = [p for p in subject_trials if p.isokinetic and p.row["active"] == 0
                  and float(p.row["velocity_dps"]) == WEIGHT_FIT_VELOCITY_DPS]
    if not candidates:
        return None
    p = candidates[0]
    moving = np.abs(p.ext_velocity_dps) > 0.5 * WEIGHT_FIT_VELOCITY_DPS
    try:
        fit = fit_weight(p.knee_deg, p.torque_nm, moving, settings.weight_fit_range_deg)
        return replace(fit, trial_id=p.row["trial_id"])
    except ValueError as exc:
        qa.append(check(where(p.row, "biodex"), "weight_fit", "fail", message=str(exc)))
        return None


def analyse_subject(trials: list[PreparedTrial], settings: BiodexSettings, qa: list
                    ) -> tuple[list[dict], dict, WeightFit | None]:
    """Contractions of one subject's Biodex trials, the passive references and the weight fit."""
    fit = _weight_fit(trials, settings, qa)
    weights = isometric_weights(trials)
    passive_ref = {}
    for p in trials:
        if p.isokinetic and p.row["active"] == 0:
            ref = passive_reference(p, fit, settings)
            if ref is not None:
                passive_ref[float(p.row["velocity_dps"])] = ref | {"trial_id": p.row["trial_id"]}
    contractions = []
    for p in trials:
        if p.row["active"] != 1:
            continue
        if p.isokinetic:
            contractions += isokinetic_contractions(p, passive_ref, settings)
        else:
            weight, _ = weight_for(p, weights, fit)
            contractions += isometric_contractions(p, weight, settings)
    return contractions, passive_ref, fit


def current_qa(trial_rows: pd.DataFrame, limit_pct: float) -> pd.DataFrame:
    """Each active trial's mean pulse current against the subject's reference (000 §3)."""
    out = trial_rows.copy()
    ref = out["reference_current_ma"]
    out["current_deviation_pct"] = 100 * (out["current_ma"] - ref) / ref
    out["current_excluded"] = out["current_deviation_pct"].abs() > limit_pct
    return out


def analyse_subject_trials(ctx: Context, unit: tuple[str, pd.DataFrame]) -> dict:
    """One subject's Biodex trials read, prepared and analysed: QA rows, contraction, trial,
    passive and weight rows, and the subject's candidate for the example trace. A unit of
    :meth:`Context.map <pipeline.runner.Context.map>` (the weight fit and the passive
    references join a subject's trials)."""
    study = ctx.study
    settings = study.settings.biodex
    subject, subject_trials = unit
    qa: list[dict] = []
    prepared = []
    for _, row in subject_trials.iterrows():
        try:
            prepared.append(prepare_trial(row, ctx.recordings(row)["main"], settings,
                                          study.settings.filter.mains_hz,
                                          study.settings.filter.spike_threshold_mad))
        except RawFormatError as exc:
            ctx.report_failure(row["trial_id"], str(exc))
            qa.append(check(where(row, "biodex"), "read", "fail", message=str(exc)))
    for p in prepared:
        qa += p.qa
    rows, passive_ref, fit = analyse_subject(prepared, settings, qa)
    passive_rows = [{"subject": subject, "velocity_dps": velocity, **ref}
                    for velocity, ref in sorted(passive_ref.items())]
    trial_rows, trace = [], None
    by_trial = pd.DataFrame(rows)
    for p in prepared:
        own = by_trial[by_trial["trial_id"] == p.row["trial_id"]] if len(by_trial) else by_trial
        trial_rows.append(_trial_row(p, own))
        if p.row["active"] == 0 or not len(p.events):
            if p.row["active"] == 1:
                qa.append(check(where(p.row, "biodex"), "stimulation", "fail", message=(
                    f"no stimulation found (no current above "
                    f"{settings.current_threshold_ma:g} mA) in an active trial")))
            continue
        if trace is None and not p.isokinetic and p.row["session"] == "isometric":
            trace = _trace(p, own)
    return {"qa": qa, "contractions": rows, "trial_rows": trial_rows, "passive": passive_rows,
            "weight": {"subject": subject, **_fit_columns(fit)}, "trace": trace}


def run(ctx: Context) -> dict[str, pd.DataFrame]:
    study = ctx.study
    limit = study.settings.qa.current_deviation_limit_pct
    trials = study.valid_trials
    trials = trials[trials["session"].isin(BIODEX_SESSIONS)]
    failed = set(ctx.failed_trials)
    qa: list[dict] = []
    contractions: list[dict] = []
    trial_rows: list[dict] = []
    weight_rows: list[dict] = []
    passive_rows: list[dict] = []
    trace = None
    units = []
    for subject, group in trials.groupby("subject", sort=True):
        readable = group[~group["trial_id"].isin(failed)]
        units.append(ctx.unit(readable, (subject, readable)))
    results = ctx.map(analyse_subject_trials, units, "Biodex")
    for result in results:
        if result is None:      # its worker died: its trials are failed, said in qa
            continue
        qa += result["qa"]
        contractions += result["contractions"]
        trial_rows += result["trial_rows"]
        passive_rows += result["passive"]
        weight_rows.append(result["weight"])
        if trace is None:
            trace = result["trace"]

    if not trial_rows:  # no readable Biodex trial: empty tables, and the reasons are in qa
        empty = {name: pd.DataFrame() for name in STAGE_TABLES}
        return empty | {"qa": qa_rows(qa)}
    contraction_table = pd.DataFrame(contractions)
    trial_table = current_qa(pd.DataFrame(trial_rows), limit)
    contraction_table, trial_table, more_qa = _include(contraction_table, trial_table, limit)
    qa += more_qa
    contraction_table = carry_trial_columns(contraction_table, study.trials)
    trial_table = carry_trial_columns(trial_table, study.trials)
    passive_table = pd.DataFrame(passive_rows)
    results = _results(contraction_table, passive_table, trial_table)
    results["biodex_contractions"] = contraction_table
    results["biodex_trials"] = trial_table
    results["biodex_weight"] = _weight_calibration(pd.DataFrame(weight_rows), ctx, qa)
    results["biodex_trace"] = trace if trace is not None else pd.DataFrame(
        columns=["trial_id", "time_s", "torque_nm", "current_ma", "knee_deg"])
    results["qa"] = qa_rows(qa)
    return results


def _weight_calibration(weights: pd.DataFrame, ctx: Context, qa: list) -> pd.DataFrame:
    """The torque-calibration R² of the trial each weight fit came from, and whether it passed."""
    inventory = ctx.tables.get("inventory")
    floor = ctx.study.settings.qa.calibration_r2_biodex
    if inventory is None or "r2_torque" not in inventory or weights.empty:
        return weights
    r2 = weights["fit_trial_id"].map(
        inventory.drop_duplicates("trial_id").set_index("trial_id")["r2_torque"])
    weights["calibration_r2_torque"] = r2
    weights["calibration_ok"] = r2 >= floor
    for _, w in weights[r2 < floor].iterrows():
        session = w["fit_trial_id"].split("/")[1]
        fit_trial = {"trial_id": w["fit_trial_id"], "subject": w["subject"], "session": session,
                     "trial": int(w["fit_trial_id"].split("/")[2]), "stage": "biodex"}
        qa.append(check(fit_trial, "weight_fit_calibration", "warn", w["calibration_r2_torque"],
                        floor, f"the weight fit of {w['subject']} comes from a session whose "
                               f"torque calibration R² ({w['calibration_r2_torque']:.5f}) is "
                               f"below {floor}: its a and b are as good as that calibration"))
    return weights


def _fit_columns(fit: WeightFit | None) -> dict:
    if fit is None:
        return dict(fit_trial_id="", weight_a_nm=np.nan, weight_b_nm=np.nan, weight_a_se_nm=np.nan,
                    weight_b_se_nm=np.nan, r_squared=np.nan, rms_residual_nm=np.nan,
                    n_samples=0, fit_min_deg=np.nan, fit_max_deg=np.nan)
    return dict(fit_trial_id=fit.trial_id, weight_a_nm=fit.a_nm, weight_b_nm=fit.b_nm, weight_a_se_nm=fit.a_se_nm,
                weight_b_se_nm=fit.b_se_nm, r_squared=fit.r_squared, rms_residual_nm=fit.rms_nm,
                n_samples=fit.n_samples, fit_min_deg=fit.range_deg[0],
                fit_max_deg=fit.range_deg[1])


def _trial_row(p: PreparedTrial, own: pd.DataFrame) -> dict:
    row = {k: p.row[k] for k in TRIAL_KEYS}
    row.update(active=int(p.row["active"]), angle_deg=p.row["angle_deg"],
               velocity_dps=p.row["velocity_dps"], rate_hz=p.rate_hz,
               knee_angle_mean_deg=float(np.mean(p.knee_deg)), hum_nm=p.hum_nm,
               torque_spikes=p.torque_spikes,
               n_contractions=len(p.events),
               reference_current_ma=p.row["reference_current_ma"],
               current_ma=float(p.events["current_ma"].mean()) if len(p.events) else np.nan,
               torque_mean_nm=float(p.torque_nm.mean()))
    # Means over the trial's contractions that have no flag of their own.
    clean = own[own["contraction_flags"] == ""] if len(own) else own
    for column in ("net_torque_nm", "rise_delay_ms", "fall_delay_ms", "rt50_ms", "rt95_ms",
                   "ft50_ms", "ft95_ms"):
        row[column] = float(clean[column].mean()) if column in clean and len(clean) else np.nan
    return row


def _include(contractions: pd.DataFrame, trials: pd.DataFrame, limit: float):
    """Exclusion reasons: current deviation (whole trial), then each contraction's own flags."""
    qa = []
    trials["exclusion_reason"] = ""
    active = trials["active"] == 1
    dev = trials["current_excluded"] & active
    trials.loc[dev, "exclusion_reason"] = trials.loc[dev, "current_deviation_pct"].map(
        lambda d: f"current deviates {d:+.1f} % from the reference (limit {limit:g} %)")
    trials["included"] = active & ~dev & trials["current_ma"].notna()
    for _, t in trials[active & trials["current_ma"].notna()].iterrows():
        qa.append(check(where(t, "biodex"), "current_deviation",
                        "fail" if t["current_excluded"] else "pass", t["current_deviation_pct"],
                        limit, t["exclusion_reason"]))
    measured = trials.loc[active & trials["current_ma"].notna(), "current_deviation_pct"]
    if len(measured):
        mean_abs = float(measured.abs().mean())
        qa.append(check(where_study("biodex"), "current_deviation_mean_abs", "pass", mean_abs,
                        limit, f"mean absolute current deviation of {len(measured)} active trials "
                        f"from their reference: {mean_abs:.2f} % (seed 000 §3 reports 1.4 %)"))
    if contractions.empty:
        return contractions, trials, qa
    reason = contractions["trial_id"].map(trials.set_index("trial_id")["exclusion_reason"])
    own = contractions["contraction_flags"]
    contractions["exclusion_reason"] = [r if r else o for r, o in zip(reason.fillna(""), own)]
    contractions["included"] = contractions["exclusion_reason"] == ""
    for _, c in contractions[own != ""].iterrows():
        qa.append(check(where(c, "biodex"), f"contraction_{int(c['contraction'])}", "fail",
                        message=c["contraction_flags"]))
    return contractions, trials, qa


def _results(contractions: pd.DataFrame, passive: pd.DataFrame, trials: pd.DataFrame
             ) -> dict[str, pd.DataFrame]:
    """Per subject: torque–angle, torque–velocity at the reference angle, fatigue course."""
    empty = pd.DataFrame()
    if contractions.empty:
        return {"biodex_torque_angle": empty, "biodex_isokinetic": empty,
                "biodex_fatigue": empty}
    kept = contractions[contractions["included"]]
    iso = kept[kept["session"] == "isometric"]
    max_torque = iso.groupby("subject")["net_torque_nm"].max().rename("max_torque_nm")
    # Table 4.3.6.2 "Max Torque": the subject's largest net torque at any knee angle.
    contractions["max_torque_nm"] = contractions["subject"].map(max_torque)
    contractions["net_torque_normalised"] = (contractions["net_torque_nm"]
                                             / contractions["max_torque_nm"])
    angle = (iso.groupby(["subject", "angle_deg"])["net_torque_nm"].agg(["mean", "count"])
             .rename(columns={"mean": "net_torque_nm", "count": "n_contractions"})
             .reset_index().merge(max_torque.reset_index(), on="subject", how="left"))
    angle["net_torque_normalised"] = angle["net_torque_nm"] / angle["max_torque_nm"]

    dyn = kept[kept["session"] == "isokinetic"].copy()
    dyn["velocity_dps"] = dyn["velocity_dps"].fillna(0.0)
    dyn = dyn[(dyn["velocity_dps"] > 0) | (dyn["angle_deg"] == 60)]
    vel = dyn.groupby(["subject", "velocity_dps"]).agg(
        active_torque_nm=("active_torque_nm", "mean"), net_torque_nm=("net_torque_nm", "mean"),
        n_contractions=("net_torque_nm", "size")).reset_index()
    all_dyn = contractions[contractions["session"] == "isokinetic"].copy()
    all_dyn["velocity_dps"] = all_dyn["velocity_dps"].fillna(0.0)
    excluded = (all_dyn[~all_dyn["included"]].groupby(["subject", "velocity_dps"]).size()
                .rename("n_excluded").reset_index())
    vel = vel.merge(excluded, on=["subject", "velocity_dps"], how="outer")
    if len(passive):
        vel = vel.merge(passive[["subject", "velocity_dps", "weight_torque_nm",
                                 "passive_torque_nm", "measured_torque_nm"]].rename(
            columns={"measured_torque_nm": "passive_measured_torque_nm"}),
            on=["subject", "velocity_dps"], how="outer")
    vel["n_excluded"] = vel["n_excluded"].fillna(0).astype(int)
    vel = vel.sort_values(["subject", "velocity_dps"]).reset_index(drop=True)

    first = (iso[iso["angle_deg"] == 60].sort_values("trial").groupby("subject")["trial"].min())
    first_rows = iso.merge(first.rename("first").reset_index(), on="subject")
    first_rows = first_rows[first_rows["trial"] == first_rows["first"]].assign(
        fatigue_point="first 60° test", time_min=np.nan, point=0)
    fat = kept[kept["session"] == "fatigue"].copy()
    if "time_min" not in fat.columns:
        fat["time_min"] = np.nan
    fat = fat.assign(fatigue_point=fat["time_min"].map(lambda m: f"{m:g} min"),
                     point=fat["time_min"].rank(method="dense").fillna(0).astype(int))
    both = pd.concat([first_rows, fat], ignore_index=True)
    metrics = ["net_torque_nm", "rise_delay_ms", "rt50_ms", "rt95_ms", "rr50_nm_per_s",
               "rr95_nm_per_s", "fall_delay_ms", "ft50_ms", "ft95_ms", "fr50_nm_per_s",
               "fr95_nm_per_s"]
    fatigue = (both.groupby(["subject", "point", "fatigue_point"], dropna=False)
               .agg(time_min=("time_min", "first"), n_contractions=("net_torque_nm", "size"),
                    **{m: (m, "mean") for m in metrics}).reset_index()
               .sort_values(["subject", "point"]).reset_index(drop=True)) if len(both) else empty
    return {"biodex_torque_angle": angle, "biodex_isokinetic": vel, "biodex_fatigue": fatigue}


def _trace(p: PreparedTrial, own: pd.DataFrame) -> pd.DataFrame:
    """Samples of one trial for the report's annotated figure (every 2nd sample at 1 kHz)."""
    step = max(1, int(p.rate_hz // 500))
    raw = p.row["trial_id"]
    return pd.DataFrame({"trial_id": raw, "time_s": p.time_s[::step],
                         "torque_nm": p.torque_nm[::step],
                         "current_ma": p.current_ma[::step], "knee_deg": p.knee_deg[::step]})


STAGE_TABLES = ("biodex_contractions", "biodex_trials", "biodex_isokinetic", "biodex_weight",
                "biodex_torque_angle", "biodex_fatigue", "biodex_trace")


def inspect_trial(ctx: Context, trial_id: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The samples and detected events of one Biodex trial, for ``nmes inspect``.

    Runs the subject's analysis (its passive trials give the weight torque) and returns the
    trial's trace at full rate and its rows of the contraction table.
    """
    study = ctx.study
    trials = study.valid_trials
    row = trials[trials["trial_id"] == trial_id]
    if row.empty:
        raise KeyError(f"no valid trial {trial_id!r} in {study.root}")
    subject_trials = trials[(trials["subject"] == row["subject"].iloc[0])
                            & trials["session"].isin(BIODEX_SESSIONS)]
    settings = study.settings.biodex
    prepared = [prepare_trial(r, ctx.recordings(r)["main"], settings,
                              study.settings.filter.mains_hz,
                              study.settings.filter.spike_threshold_mad)
                for _, r in subject_trials.iterrows()]
    rows, _, _ = analyse_subject(prepared, settings, [])
    contractions = pd.DataFrame(rows)
    p = next(p for p in prepared if p.row["trial_id"] == trial_id)
    trace = pd.DataFrame({"trial_id": trial_id, "time_s": p.time_s, "torque_nm": p.torque_nm,
                          "current_ma": p.current_ma, "knee_deg": p.knee_deg})
    own = contractions[contractions["trial_id"] == trial_id] if len(contractions) else contractions
    return trace, own
