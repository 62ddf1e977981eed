"""Measured curves against the model, with literature and with fitted constants (issue 5 item 6).

The computations behind ``nmes model compare`` and the ``model`` stage of ``nmes run``; both feed
the same tables in and get the same tables out (``docs/model.md`` lists every column).

Inputs are the Biodex and cycling stages' tables:

* ``biodex_torque_angle``: ``subject, angle_deg, net_torque_nm`` — the isometric torque–angle
  curve (000 §4, Fig. 3);
* ``biodex_isokinetic``: ``subject, velocity_dps, net_torque_nm`` at 60°, velocity 0 = the
  isometric torque at 60° (000 Fig. 5);
* ``cycling_profiles`` (optional): ``trial_id, subject, session, trial, angle_deg,
  net_torque_nm, muscle, onset_deg, offset_deg`` (+ the trial's ``hip_x_m, hip_y_m``) — net crank
  torque in 2° bins (003 §4.4.4).

Variants. ``literature``: every constant as published (seed 000 App. A, Table 1 slack lengths,
Kellis & Baltzopoulos arm, Pierrynowski–Morrison Hill constants, 400 N total strength).
``fitted``: per subject, slack lengths to the normalised torque–angle curve (000 §5.1), then
strength to the absolute curve, then Hill a and b to the normalised torque–velocity curve
(000 §5.3), each starting from the previous step. Subject ``pooled`` (``pooled=True``, the
``nmes model fit`` command): the same fits to every subject's normalised points together, as
000 §5 did.

Failed fits (:func:`.fitting.assess_fit`: optimiser status, a parameter at a bound, a singular
Jacobian or infinite standard error, RMS above the limit — after the retry) are marked
``failed`` with the reason in ``model_parameters`` and ``model_fit_summary``, and a subject with
any failed fit has no ``fitted`` model downstream: no fitted crank-torque variant, no fitted
model curve, no fitted torque–velocity prediction (the torque–angle prediction, which does not
use Hill's constants, stays when the torque–angle fits passed). A failed torque–angle fit also
skips that subject's Hill fit (it would start from a model that is not a result).

Normalised curves (as :mod:`.fitting` does): measured torque–angle ÷ the subject's maximum, the
model put on that scale by the least-squares factor; torque–velocity ÷ the torque at
velocity 0 (measured) or ÷ the model's isometric torque at 60° (model). RMS errors are % of the
normalised maximum (000 Fig. 3, 5). Per-subject rows are descriptive: the points of one
subject's curve are not independent units, so no test is made on them. The literature-vs-fitted
test (rows of subject ``all``) pairs, over subjects, each subject's mean squared normalised
error under the two variants (:func:`.fitting.paired_test`; ``unit = "subject"``).

Crank torque: each active cycling trial is simulated with the subject's geometry (trial
override of the hip position), its stimulated muscle group and firing angles, once with
literature and (quadriceps, subjects whose fits all passed) once with the subject's fitted
quadriceps; agreement with the measured profile is Pearson's r and the RMS difference over the
2° bins.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from ..muscle import cycling as C
from ..muscle.curves import delp_force_length, sarcomere_force_length
from ..muscle.fitting import (FitResult, fit_hill_constants, fit_slack_lengths, fit_strength,
                      normalise_isometric, paired_test)
from ..muscle.interaction import parameter_interaction
from ..muscle.params import CyclingParams, MomentArmQuadratic, QuadricepsParams
from ..muscle.quadriceps import isokinetic_torque, isometric_torque_nm, knee_moment_arm_m

__all__ = ["biodex_inputs", "fit_subject", "fit_verdicts", "summary_notes", "compare_biodex", "compare_cycling",
           "model_curves", "interaction_tables", "compare_all", "PREDICTION_COLUMNS",
           "AGREEMENT_COLUMNS", "SUMMARY_COLUMNS", "PARAMETER_COLUMNS", "CYCLING_PROFILE_COLUMNS",
           "CURVE_COLUMNS", "CURVE_LABEL", "SUMMARY_BRIEF", "POOLED", "OVER_SUBJECTS",
           "CYCLING_REVOLUTIONS"]

PREDICTION_COLUMNS = ["subject", "curve", "angle_deg", "velocity_dps", "measured_torque_nm",
                      "measured_normalised", "literature_torque_nm", "literature_normalised",
                      "fitted_torque_nm", "fitted_normalised"]
SUMMARY_COLUMNS = ["subject", "curve", "n_points", "rms_literature_percent", "rms_fitted_percent",
                   "fit_status", "fit_reason", "fit_method", "unit", "n_units",
                   "mean_sq_literature", "mean_sq_fitted", "t", "df", "p", "test_status",
                   "test_reason", "report"]
PARAMETER_COLUMNS = ["subject", "variant", "parameter", "value", "stderr", "fit", "fit_status",
                     "fit_reason"]
AGREEMENT_COLUMNS = ["trial_id", "subject", "session", "trial", "muscle", "onset_deg",
                     "offset_deg", "variant", "n_bins", "pearson_r", "rms_nm", "rms_percent",
                     "measured_mean_nm", "model_mean_nm", "measured_peak_deg", "model_peak_deg"]
CYCLING_PROFILE_COLUMNS = ["trial_id", "subject", "session", "trial", "muscle", "onset_deg",
                           "offset_deg", "angle_deg", "measured_torque_nm", "literature_torque_nm",
                           "fitted_torque_nm"]
CURVE_COLUMNS = ["curve", "subject", "variant", "x", "y"]
#: the curve each per-subject fit belongs to, for messages
CURVE_LABEL = {"torque_angle": "torque–angle (slack lengths, strength)",
               "torque_velocity": "torque–velocity (Hill a, b)"}
#: the columns of model_fit_summary the command line prints (the reasons follow as lines)
SUMMARY_BRIEF = ["subject", "curve", "n_points", "rms_literature_percent", "rms_fitted_percent",
                 "fit_status", "unit", "n_units", "t", "df", "p", "test_status"]
#: subject label of the pooled fit and of the tests over subjects
POOLED, OVER_SUBJECTS = "pooled", "all"

#: slack-length start grid per fit (000 §5.1 surface: see fitting.fit_slack_lengths); 9×9
#: was measured to miss the global minimum on noise-free data that 15×15 finds exactly
SLACK_GRID = 15
#: fewest distinct angles / moving velocities a subject's curve needs to be fitted
MIN_ANGLES, MIN_VELOCITIES = 3, 2
#: revolutions simulated per cycling trial; the first is discarded as the transient (003 §4.2.2).
#: Keeping one revolution or two changes r and RMS on the bundled study by < 1e-5 (measured).
CYCLING_REVOLUTIONS = 2
#: tolerances of the batched crank-torque solve (cycling.crank_torque_profiles): crank torque
#: within 3e-5 N·m of the Radau rtol-1e-10 reference on the full-scale study (50 trials checked);
#: rtol 1e-6 gave up to 1.5e-3 N·m, and one trial alone at rtol 1e-6 up to 0.2 N·m
CYCLING_RTOL, CYCLING_ATOL = 1e-7, 1e-10
#: units (muscle–tendon units of the simulated trials) per batch of crank-torque simulations,
#: the batches being what map_fn runs: larger batches cost less per trial (numpy's per-call
#: cost is shared; batches per subject, ~250 units, took 2× the CPU time of one batch of 1,600
#: and 800-unit halves the same), and a split fixed by the trials alone keeps the result
#: independent of how the batches run
CYCLING_CHUNK_UNITS = 800


# ---------------------------------------------------------------------------------------------
# Biodex
# ---------------------------------------------------------------------------------------------

def biodex_inputs(torque_angle: pd.DataFrame | None, isokinetic: pd.DataFrame | None
                  ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The fitting module's long tables from the Biodex stage's results.

    Returns ``(isometric, isokinetic)``: ``subject, knee_angle_deg, torque_nm`` and ``subject,
    velocity_dps, torque_nm`` (net torques; rows without a value dropped; isokinetic subjects
    without a velocity-0 reference dropped, as their curve cannot be normalised).
    """
    iso = pd.DataFrame(columns=["subject", "knee_angle_deg", "torque_nm"])
    kin = pd.DataFrame(columns=["subject", "velocity_dps", "torque_nm"])
    if torque_angle is not None and len(torque_angle) and {"subject", "angle_deg", "net_torque_nm"} <= set(torque_angle):
        iso = (torque_angle.rename(columns={"angle_deg": "knee_angle_deg", "net_torque_nm": "torque_nm"})
               [["subject", "knee_angle_deg", "torque_nm"]].dropna().reset_index(drop=True))
    if isokinetic is not None and len(isokinetic) and {"subject", "velocity_dps", "net_torque_nm"} <= set(isokinetic):
        kin = (isokinetic.rename(columns={"net_torque_nm": "torque_nm"})
               [["subject", "velocity_dps", "torque_nm"]].dropna().reset_index(drop=True))
        has_ref = kin[kin["velocity_dps"] == 0].groupby("subject").size()
        has_ref = has_ref[has_ref > 0].index
        kin = kin[kin["subject"].isin(has_ref)].reset_index(drop=True)
    return iso, kin


def fit_subject(iso: pd.DataFrame, kin: pd.DataFrame, base: QuadricepsParams | None = None
                ) -> tuple[QuadricepsParams, dict[str, FitResult | None], pd.DataFrame | None]:
    """Slack lengths → strength → Hill constants for one subject (or the pooled fit).

    Returns the fitted parameters, the two fits (``"isometric"``, ``"isokinetic"``; ``None``
    where the data are too few, or — isokinetic — where the torque–angle fits failed) and the
    strength table of :func:`fitting.fit_strength` (its ``fit_status``). :func:`fit_verdicts`
    turns these into one status per curve.
    """
    p = base or QuadricepsParams()
    fits: dict[str, FitResult | None] = {"isometric": None, "isokinetic": None}
    strength = None
    if iso["knee_angle_deg"].nunique() >= MIN_ANGLES:
        # the normalised shape depends a little on strength (tendon stretch ∝ force), so
        # strength and slack lengths alternate: strength, slack (grid + local), strength, slack
        # (local, from there), strength
        for grid in (SLACK_GRID, 0):
            # intermediate strengths are judged only on being positive: their RMS is that of a
            # shape not yet fitted (the final strength, below, is judged in full)
            strength = fit_strength(iso, p, rms_limit=np.inf)
            if not (strength["fit_status"] == "ok").all():
                break
            p = p.with_strength(float(strength["max_isometric_force_n"].mean()))
            fits["isometric"] = fit_slack_lengths(iso, p, grid=grid, n_starts=3 if grid else 1)
            p = fits["isometric"].params
        if (strength["fit_status"] == "ok").all():
            strength = fit_strength(iso, p)
            if (strength["fit_status"] == "ok").all():
                p = p.with_strength(float(strength["max_isometric_force_n"].mean()))
    iso_ok = len(iso) == 0 or (fits["isometric"] is not None and fits["isometric"].ok
                               and strength is not None and (strength["fit_status"] == "ok").all())
    moving = kin[kin["velocity_dps"] > 0]
    if iso_ok and moving["velocity_dps"].nunique() >= MIN_VELOCITIES:
        fits["isokinetic"] = fit_hill_constants(kin, p)
        p = replace(p, hill=fits["isokinetic"].params.hill)
    return p, fits, strength


def fit_verdicts(iso: pd.DataFrame, kin: pd.DataFrame, fits: dict, strength: pd.DataFrame | None
                 ) -> dict[str, tuple[str, str, str]]:
    """``curve → (status, reason, method)`` for the curves the subject has data for.

    ``torque_angle`` fails when the slack-length fit or the strength fit failed, or when there are
    fewer than :data:`MIN_ANGLES` angles; ``torque_velocity`` when the Hill fit failed, when
    there are fewer than :data:`MIN_VELOCITIES` moving velocities, or when the torque–angle fits
    failed (the Hill fit is then not run).
    """
    out = {}
    if len(iso):
        f = fits.get("isometric")
        reasons = []
        if f is None and strength is None:
            reasons.append(f"{iso['knee_angle_deg'].nunique()} angles: too few to fit (need ≥ {MIN_ANGLES})")
        else:
            if strength is not None:
                reasons += [f"strength{'' if len(strength) == 1 else ' of ' + str(r['subject'])}: "
                            f"{r['fit_reason']}" for _, r in strength.iterrows() if r["fit_status"] != "ok"]
            if f is None:
                reasons.append("slack lengths: not fitted (the strength fit failed)")
            elif not f.ok:
                reasons.append(f"slack lengths: {f.reason}")
        out["torque_angle"] = ("failed" if reasons else "ok", "; ".join(reasons),
                               f.method if f is not None else "")
    moving = kin[kin["velocity_dps"] > 0] if len(kin) else kin
    if len(moving):
        f = fits.get("isokinetic")
        if "torque_angle" in out and out["torque_angle"][0] != "ok":
            out["torque_velocity"] = ("failed", "not fitted: the torque–angle fit failed", "")
        elif f is None:
            out["torque_velocity"] = ("failed", f"{moving['velocity_dps'].nunique()} velocities: too few "
                                      f"to fit a and b (need ≥ {MIN_VELOCITIES})", "")
        else:
            out["torque_velocity"] = (f.status, f.reason, f.method)
    return out


def summary_notes(summary: pd.DataFrame) -> list[str]:
    """One line per failed fit and per test that is not estimable (for the command line)."""
    lines = []
    for _, r in summary.iterrows():
        if r["subject"] != OVER_SUBJECTS and r["fit_status"] != "ok":
            lines.append(f"{r['subject']}: {CURVE_LABEL.get(r['curve'], r['curve'])} fit failed: "
                         f"{r['fit_reason']}")
        elif r["subject"] == OVER_SUBJECTS and r["test_status"] != "ok":
            lines.append(f"{r['curve']} literature vs fitted over subjects: not estimable: {r['test_reason']}")
    return lines


def _iso_rows(subject, d: pd.DataFrame, lit: QuadricepsParams, fit: QuadricepsParams | None):
    """Torque–angle predictions at the measured angles (``fit`` None: fitted columns empty);
    returns rows, the squared errors per variant and the measured normalised torque."""
    dn = normalise_isometric(d)
    ang = dn["knee_angle_deg"].to_numpy(float)
    meas = dn["torque_norm"].to_numpy(float)
    out = {"subject": subject, "curve": "torque_angle", "angle_deg": ang, "velocity_dps": np.nan,
           "measured_torque_nm": dn["torque_nm"].to_numpy(float), "measured_normalised": meas}
    sq = {}
    for name, p in (("literature", lit), ("fitted", fit)):
        if p is None:
            out[f"{name}_torque_nm"] = out[f"{name}_normalised"] = np.full(ang.size, np.nan)
            sq[name] = np.full(ang.size, np.nan)
            continue
        torque = isometric_torque_nm(p, ang)
        scaled = torque * (torque @ meas / (torque @ torque))       # least-squares factor
        out[f"{name}_torque_nm"] = torque
        out[f"{name}_normalised"] = scaled
        sq[name] = (scaled - meas) ** 2
    return pd.DataFrame(out), sq, meas


def _kin_rows(subject, d: pd.DataFrame, lit: QuadricepsParams, fit: QuadricepsParams | None):
    ref = d.loc[d["velocity_dps"] == 0, "torque_nm"].mean()
    dm = d[d["velocity_dps"] > 0]
    vel = dm["velocity_dps"].to_numpy(float)
    meas = dm["torque_nm"].to_numpy(float) / ref
    out = {"subject": subject, "curve": "torque_velocity", "angle_deg": 60.0, "velocity_dps": vel,
           "measured_torque_nm": dm["torque_nm"].to_numpy(float), "measured_normalised": meas}
    sq = {}
    uv, inv = np.unique(vel, return_inverse=True)
    for name, p in (("literature", lit), ("fitted", fit)):
        if p is None:
            out[f"{name}_torque_nm"] = out[f"{name}_normalised"] = np.full(vel.size, np.nan)
            sq[name] = np.full(vel.size, np.nan)
            continue
        torque = isokinetic_torque(p, uv)[inv]
        out[f"{name}_torque_nm"] = torque
        out[f"{name}_normalised"] = torque / isometric_torque_nm(p, 60.0)
        sq[name] = (out[f"{name}_normalised"] - meas) ** 2
    return pd.DataFrame(out), sq, meas


def _rms(sq, meas) -> float:
    sq, meas = np.asarray(sq, float), np.asarray(meas, float)
    if not sq.size or not np.all(np.isfinite(sq)):
        return np.nan
    return float(np.sqrt(np.mean(sq)) / np.max(np.abs(meas)) * 100.0)


def _summary_row(subject, curve, sq, meas, verdict) -> dict:
    """A descriptive row (RMS errors, the fit's verdict; no test: see the module docstring)."""
    status, reason, method = verdict
    return {"subject": subject, "curve": curve, "n_points": len(meas),
            "rms_literature_percent": _rms(sq["literature"], meas),
            "rms_fitted_percent": _rms(sq["fitted"], meas) if status == "ok" else np.nan,
            "fit_status": status, "fit_reason": reason, "fit_method": method,
            "unit": "", "n_units": np.nan, "mean_sq_literature": float(np.mean(sq["literature"])),
            "mean_sq_fitted": float(np.mean(sq["fitted"])) if status == "ok" else np.nan,
            "t": np.nan, "df": np.nan, "p": np.nan, "test_status": "descriptive",
            "test_reason": "the points of one curve are not independent units: no test"}


def _over_subjects_row(curve, per_subject: list) -> dict:
    """The literature-vs-fitted test over subjects: ``per_subject`` holds ``(subject, verdict,
    sq, meas)``; subjects whose fit failed are left out and named."""
    used = [(s, sq, m) for s, v, sq, m in per_subject if v[0] == "ok"]
    excluded = [s for s, v, _, _ in per_subject if v[0] != "ok"]
    lit = [float(np.mean(sq["literature"])) for _, sq, _ in used]
    fit = [float(np.mean(sq["fitted"])) for _, sq, _ in used]
    test = paired_test(lit, fit, "subject")
    reason = test["test_reason"]
    if excluded:
        note = f"left out (fit failed): {', '.join(map(str, excluded))}"
        reason = f"{reason}; {note}" if reason else note
    sq_l = np.concatenate([sq["literature"] for _, sq, _ in used]) if used else np.array([])
    sq_f = np.concatenate([sq["fitted"] for _, sq, _ in used]) if used else np.array([])
    meas = np.concatenate([m for _, _, m in used]) if used else np.array([])
    return {"subject": OVER_SUBJECTS, "curve": curve, "n_points": int(meas.size),
            "rms_literature_percent": _rms(sq_l, meas), "rms_fitted_percent": _rms(sq_f, meas),
            "fit_status": "", "fit_reason": "", "fit_method": "", "unit": test["unit"],
            "n_units": test["n_units"], "mean_sq_literature": test["mean_a"],
            "mean_sq_fitted": test["mean_b"], "t": test["t"], "df": test["df"], "p": test["p"],
            "test_status": test["test_status"], "test_reason": reason, "report": test["report"]}


#: parameter → (the fit it comes from, the curve whose verdict it carries)
_PARAM_SOURCE = {"strength_n": ("strength", "torque_angle"),
                 "vastus_slack_m": ("slack_lengths", "torque_angle"),
                 "rectus_slack_m": ("slack_lengths", "torque_angle"),
                 "a_rel": ("hill", "torque_velocity"), "b_rel_per_s": ("hill", "torque_velocity"),
                 "c0_m": ("", ""), "c1_m_per_rad": ("", ""), "c2_m_per_rad2": ("", "")}


def _parameter_rows(subject, variant, p: QuadricepsParams, fits: dict | None = None,
                    strength: pd.DataFrame | None = None, verdicts: dict | None = None,
                    pooled: bool = False) -> list[dict]:
    """One row per parameter. Fitted variant: ``fit`` (the fit that gave it, empty for constants
    kept at their literature value), ``fit_status`` (``ok``, ``failed``, or ``not fitted``) and
    ``fit_reason``; a fit that was not run although its curve has data leaves the value empty."""
    se = {}
    for f in (fits or {}).values():
        if f is not None:
            se.update(f.stderr)
    if strength is not None and len(strength) == 1:
        se["strength_n"] = float(strength["stderr_n"].iloc[0])
    values = {"strength_n": p.strength_n, "vastus_slack_m": p.vastus.tendon_slack_length_m,
              "rectus_slack_m": p.rectus.tendon_slack_length_m, "a_rel": p.hill.a_rel,
              "b_rel_per_s": p.hill.b_rel_per_s, "c0_m": p.moment_arm.c0_m,
              "c1_m_per_rad": p.moment_arm.c1_m_per_rad, "c2_m_per_rad2": p.moment_arm.c2_m_per_rad2}
    rows = []
    for k, v in values.items():
        row = {"subject": subject, "variant": variant, "parameter": k, "value": float(v),
               "stderr": float(se.get(k, np.nan)), "fit": "", "fit_status": "", "fit_reason": ""}
        if variant == "fitted" and pooled and k == "strength_n":
            row.update(fit_status="not fitted",
                       fit_reason="literature value (a strength pooled over subjects is no subject's)")
        elif variant == "fitted":
            source, curve = _PARAM_SOURCE[k]
            ran = {"strength": strength is not None,
                   "slack_lengths": (fits or {}).get("isometric") is not None,
                   "hill": (fits or {}).get("isokinetic") is not None}.get(source, False)
            if curve in (verdicts or {}):
                status, reason, _ = verdicts[curve]
                row.update(fit=source, fit_status=status, fit_reason=reason)
                if not ran:
                    row["value"] = np.nan
            else:
                row.update(fit_status="not fitted",
                           fit_reason="literature value (no data for this fit)" if source else
                           "literature value (the moment arm is refitted only in the interaction experiment)")
        rows.append(row)
    return rows


def _fit_task(task: tuple):
    """One independent unit of the model stage's work, for ``map_fn`` (top-level, picklable
    argument and result): ``("fit", d_iso, d_kin, base)`` → :func:`fit_subject`'s result;
    ``("interaction", iso, kin, base, n_starts)`` → :func:`interaction_tables`."""
    if task[0] == "fit":
        return fit_subject(*task[1:])
    if task[0] == "interaction":
        return interaction_tables(*task[1:])
    raise ValueError(f"unknown task {task[0]!r}")


def _biodex_groups(iso: pd.DataFrame, kin: pd.DataFrame, pooled: bool) -> list[tuple]:
    """``(subject, isometric rows, isokinetic rows)`` per subject (sorted), then the pooled data."""
    subjects = sorted(set(iso["subject"]) | set(kin["subject"]))
    groups = [(s, iso[iso["subject"] == s], kin[kin["subject"] == s]) for s in subjects]
    if pooled and len(subjects) > 1:
        groups.append((POOLED, iso, kin))
    return groups


def compare_biodex(iso: pd.DataFrame, kin: pd.DataFrame, base: QuadricepsParams | None = None,
                   pooled: bool = True, map_fn=None, results: list | None = None) -> dict:
    """Per subject (and, with ``pooled``, the pooled fit): fits with their verdicts, predictions
    at the measured points, RMS errors, and the literature-vs-fitted tests over subjects.

    Returns ``{"predictions", "parameters", "summary"}`` tables, ``"fitted"``: subject → fitted
    :class:`QuadricepsParams` for the subjects (and pooled fit) whose fits all passed — the only
    fitted models used downstream — and ``"verdicts"``: subject → curve → (status, reason,
    method).

    The fits of each subject (and the pooled fit) are independent: they are submitted as
    :func:`_fit_task` items ``("fit", d_iso, d_kin, base)`` through ``map_fn(fn, items)``
    (default: in order, in this process) and their results taken in input order. ``results``:
    those results already computed (:func:`compare_all` submits them together with the
    interaction experiment).
    """
    lit = base or QuadricepsParams()
    preds, params, summary, fitted, verdicts = [], [], [], {}, {}
    per_curve: dict[str, list] = {"torque_angle": [], "torque_velocity": []}
    groups = _biodex_groups(iso, kin, pooled)
    if results is None:
        results = (map_fn or _serial_map)(_fit_task,
                                          [("fit", d_iso, d_kin, lit) for _, d_iso, d_kin in groups])
    for (subject, d_iso, d_kin), (p, fits, strength) in zip(groups, list(results)):
        if subject == POOLED:
            # pooled strength is not one subject's: keep the fitted shape, literature strength
            p = p.with_strength(lit.strength_n)
        verdict = fit_verdicts(d_iso, d_kin, fits, strength)
        verdicts[subject] = verdict
        usable = bool(verdict) and all(v[0] == "ok" for v in verdict.values())
        if usable:
            fitted[subject] = p
        params += _parameter_rows(subject, "literature", lit)
        params += _parameter_rows(subject, "fitted", p, fits, strength if subject != POOLED else None,
                                  verdict, pooled=subject == POOLED)
        ta_ok = verdict.get("torque_angle", ("failed",))[0] == "ok"

        def add_curve(curve, parts):
            """One curve's predictions, its summary row and its squared errors per subject."""
            rows = pd.concat(parts, ignore_index=True)
            preds.append(rows)
            sq = {k: (rows[f"{k}_normalised"] - rows["measured_normalised"]).to_numpy() ** 2
                  for k in ("literature", "fitted")}
            meas = rows["measured_normalised"].to_numpy()
            summary.append(_summary_row(subject, curve, sq, meas, verdict[curve]))
            if subject != POOLED:
                per_curve[curve].append((subject, verdict[curve], sq, meas))

        if len(d_iso):
            parts = []
            for s, g in d_iso.groupby("subject"):
                rows, _, _ = _iso_rows(s, g, lit, p if ta_ok else None)
                rows["subject"] = subject
                parts.append(rows)
            add_curve("torque_angle", parts)
        if "torque_velocity" in verdict:
            parts = []
            for s, g in d_kin.groupby("subject"):
                if (g["velocity_dps"] > 0).any():
                    rows, _, _ = _kin_rows(s, g, lit, p if usable else None)
                    rows["subject"] = subject
                    parts.append(rows)
            add_curve("torque_velocity", parts)
    for curve, rows in per_curve.items():
        if rows:
            summary.append(_over_subjects_row(curve, rows))
    pred = (pd.concat(preds, ignore_index=True)[PREDICTION_COLUMNS] if preds
            else pd.DataFrame(columns=PREDICTION_COLUMNS))
    return {"predictions": pred, "parameters": pd.DataFrame(params, columns=PARAMETER_COLUMNS),
            "summary": pd.DataFrame(summary, columns=SUMMARY_COLUMNS), "fitted": fitted,
            "verdicts": verdicts}


# ---------------------------------------------------------------------------------------------
# Cycling
# ---------------------------------------------------------------------------------------------

def _cycling_params(quad: QuadricepsParams | None, base: CyclingParams) -> CyclingParams:
    if quad is None:
        return base
    return replace(base, muscles=replace(base.muscles, quadriceps=quad))


def _serial_map(fn, items):
    """The default ``map_fn``: ``fn`` over ``items`` in order, in this process."""
    return [fn(x) for x in items]


def _cycling_chunk(jobs: tuple) -> np.ndarray:
    """One chunk of crank-torque simulations (:func:`cycling.crank_torque_profiles`): ``jobs`` a
    tuple of ``(geometry, stimulation, params)``; returns the (n_jobs, bins) torques. Top-level
    and picklable in and out, for ``map_fn``."""
    return C.crank_torque_profiles(jobs, CYCLING_RTOL, CYCLING_ATOL)[1]


def _cycling_chunks(jobs: list) -> list[list[int]]:
    """The simulations split into consecutive runs (in trial order) of about equal numbers of
    units, about :data:`CYCLING_CHUNK_UNITS` each (at least one run). A split fixed by the
    trials, so a trial's profile (which depends, within the solver's tolerance, on the trials
    sharing its batch's steps) does not depend on how the runs are executed."""
    if not jobs:
        return []
    units = np.array([sum(2 if g == "quadriceps" else 1 for g in stim) for _, stim, _ in jobs], float)
    n = max(1, int(round(units.sum() / CYCLING_CHUNK_UNITS)))
    edges = np.searchsorted(np.cumsum(units), units.sum() * np.arange(1, n) / n)
    return [c.tolist() for c in np.split(np.arange(len(jobs)), edges) if c.size]


def _reach_problem(geom, params: CyclingParams) -> str:
    """Why the pedal is out of reach of this leg (the message the simulation would raise), or ""."""
    omega = params.rpm * 6.0
    per_rev = int(round(360.0 / params.bin_deg))
    for crank in (np.arange(C.HERMITE_POINTS) * 360.0 / C.HERMITE_POINTS,
                  np.mod(omega * np.linspace(0.0, params.n_revolutions * 360.0 / omega,
                                             params.n_revolutions * per_rev + 1), 360.0)):
        try:
            C.leg_kinematics(geom, crank, params.trunk_recline_deg)
        except ValueError as exc:
            return str(exc)
    return ""


def compare_cycling(profiles: pd.DataFrame | None, subjects: pd.DataFrame,
                    fitted: dict | None = None, base: CyclingParams | None = None,
                    n_revolutions: int = CYCLING_REVOLUTIONS, map_fn=None) -> dict:
    """Model crank-torque profile of every active cycling trial beside the measured one.

    ``fitted``: subject → fitted quadriceps (from :func:`compare_biodex`); quadriceps trials of
    those subjects get a ``fitted`` variant, other trials only ``literature`` (hamstrings and
    gluteals have no Biodex data to fit). Trials without muscle/firing angles, with a muscle the
    model lacks, or whose geometry puts the pedal out of reach are skipped and listed in
    ``"skipped"`` (trial_id, reason). Returns ``{"profiles", "agreement", "skipped"}``.

    Identical settings are simulated once. The simulations are solved in batches of about
    :data:`CYCLING_CHUNK_UNITS` units (:func:`cycling.crank_torque_profiles`;
    :func:`_cycling_chunks` fixes them from the trials alone), submitted as
    :func:`_cycling_chunk` items through ``map_fn(fn, items)`` (default: in order, in this
    process) and combined in chunk order, so the tables do not depend on how ``map_fn`` runs
    them.
    """
    map_fn = map_fn or _serial_map
    base = replace(base or CyclingParams(), n_revolutions=n_revolutions,
                   discard_revolutions=min(1, n_revolutions - 1))
    fitted = fitted or {}
    empty = {"profiles": pd.DataFrame(columns=CYCLING_PROFILE_COLUMNS),
             "agreement": pd.DataFrame(columns=AGREEMENT_COLUMNS),
             "skipped": pd.DataFrame(columns=["trial_id", "reason"])}
    need = {"trial_id", "subject", "angle_deg", "net_torque_nm", "muscle", "onset_deg", "offset_deg"}
    if profiles is None or profiles.empty or not need <= set(profiles.columns):
        return empty
    cols = {c: profiles[c].to_numpy() for c in
            ["trial_id", "subject", "session", "trial", "angle_deg", "net_torque_nm", "muscle",
             "onset_deg", "offset_deg", "hip_x_m", "hip_y_m"] if c in profiles.columns}
    # pass 1: what each trial needs simulated (identical settings once)
    geoms: dict = {}
    reach: dict = {}
    sims: dict = {}                     # key → job index
    jobs: list = []
    plan, skipped = [], []
    for trial_id, rows in sorted(profiles.groupby("trial_id", sort=True).indices.items()):
        first = {c: v[rows[0]] for c, v in cols.items()}
        muscle = first["muscle"]
        onset, offset = first["onset_deg"], first["offset_deg"]
        if not isinstance(muscle, str) or muscle not in C.MUSCLE_GROUPS or pd.isna(onset) or pd.isna(offset):
            skipped.append({"trial_id": trial_id, "reason": f"no modelled muscle/firing angles ({muscle!r})"})
            continue
        gkey = (first["subject"],) + tuple(
            None if k not in first or first[k] in ("", None) or pd.isna(first[k]) else float(first[k])
            for k in ("hip_x_m", "hip_y_m"))
        if gkey not in geoms:
            try:
                geoms[gkey] = C.geometry_from_subjects(subjects, first["subject"], first)
            except KeyError as exc:
                geoms[gkey] = exc
        geom = geoms[gkey]
        if isinstance(geom, KeyError):
            skipped.append({"trial_id": trial_id, "reason": str(geom)})
            continue
        stim = {muscle: (float(onset), float(offset))}
        variants = {"literature": None}
        if muscle == "quadriceps" and first["subject"] in fitted:
            variants["fitted"] = fitted[first["subject"]]
        if geom not in reach:
            reach[geom] = _reach_problem(geom, base)
        if reach[geom]:
            skipped.append({"trial_id": trial_id, "reason": reach[geom]})
            continue
        keys = {}
        for name, quad in variants.items():
            key = (geom, muscle, stim[muscle], name, first["subject"] if quad is not None else None)
            if key not in sims:
                sims[key] = len(jobs)
                jobs.append((geom, stim, _cycling_params(quad, base)))
            keys[name] = key
        plan.append((trial_id, rows, first, muscle, stim, keys))
    # the simulations, one chunk per subject
    chunks = _cycling_chunks(jobs)
    torque = np.empty((len(jobs), int(round(360.0 / base.bin_deg))))
    for idx, res in zip(chunks, map_fn(_cycling_chunk, [tuple(jobs[j] for j in idx) for idx in chunks])):
        torque[idx] = res
    bins = np.arange(torque.shape[1]) * base.bin_deg
    # pass 2: the tables
    prof_parts, agree = [], []
    for trial_id, rows, first, muscle, stim, keys in plan:
        order = rows[np.argsort(cols["angle_deg"][rows], kind="stable")]
        ang = cols["angle_deg"][order].astype(float)
        meas = cols["net_torque_nm"][order].astype(float)
        where = np.searchsorted(bins, ang)
        hit = (where < bins.size) & (bins[np.minimum(where, bins.size - 1)] == ang)
        keys_ = {k: first[k] for k in ("trial_id", "subject", "session", "trial") if k in first}
        frame = {**keys_, "muscle": muscle, "onset_deg": stim[muscle][0], "offset_deg": stim[muscle][1],
                 "angle_deg": ang, "measured_torque_nm": meas}
        mods = {}
        for name, key in keys.items():
            row = torque[sims[key]]
            mods[name] = np.where(hit, row[np.minimum(where, bins.size - 1)], np.nan)
        for name in ("literature", "fitted"):
            frame[f"{name}_torque_nm"] = mods.get(name, np.full(ang.size, np.nan))
        prof_parts.append(frame)
        for name, mod in mods.items():
            agree.append({**keys_, "muscle": muscle, "onset_deg": stim[muscle][0],
                          "offset_deg": stim[muscle][1], "variant": name,
                          **_profile_agreement(ang, meas, mod)})
    return {"profiles": _profile_table(prof_parts) if prof_parts else empty["profiles"],
            "agreement": pd.DataFrame(agree, columns=AGREEMENT_COLUMNS),
            "skipped": pd.DataFrame(skipped, columns=["trial_id", "reason"])}


def _profile_agreement(ang: np.ndarray, meas: np.ndarray, mod: np.ndarray) -> dict:
    """One modelled crank-torque profile against the measured one, over the 2° bins where both
    are finite: Pearson r, RMS difference (N·m, and % of the measured peak), the means and the
    angles of the two peaks."""
    ok = np.isfinite(meas) & np.isfinite(mod)
    m, y = meas[ok], mod[ok]
    r = float(np.corrcoef(m, y)[0, 1]) if ok.sum() >= 3 and np.std(m) > 0 and np.std(y) > 0 else np.nan
    rms = float(np.sqrt(np.mean((y - m) ** 2))) if ok.any() else np.nan
    peak = float(np.max(np.abs(m))) if ok.any() else np.nan
    return {"n_bins": int(ok.sum()), "pearson_r": r, "rms_nm": rms,
            "rms_percent": rms / peak * 100.0 if ok.any() and peak > 0 else np.nan,
            "measured_mean_nm": float(m.mean()) if ok.any() else np.nan,
            "model_mean_nm": float(y.mean()) if ok.any() else np.nan,
            "measured_peak_deg": float(ang[ok][np.argmax(m)]) if ok.any() else np.nan,
            "model_peak_deg": float(ang[ok][np.argmax(y)]) if ok.any() else np.nan}


def _profile_column(frame: dict, column: str) -> np.ndarray:
    """One column of one trial's profile frame, the trial's scalars repeated for each bin."""
    v = frame[column]
    return np.asarray(v, dtype=float) if np.ndim(v) else np.full(len(frame["angle_deg"]), v, dtype=object)


def _profile_table(frames: list[dict]) -> pd.DataFrame:
    """``model_cycling_profiles`` from the trials' profile frames (bins in rows)."""
    table = pd.DataFrame({c: np.concatenate([_profile_column(f, c) for f in frames])
                          for c in CYCLING_PROFILE_COLUMNS if c in frames[0]}).infer_objects()
    return table.reindex(columns=CYCLING_PROFILE_COLUMNS)


# ---------------------------------------------------------------------------------------------
# Curves for the report, the interaction experiment
# ---------------------------------------------------------------------------------------------

def _curve(curve, subject, variant, x, y) -> pd.DataFrame:
    return pd.DataFrame({"curve": curve, "subject": subject, "variant": variant,
                         "x": np.asarray(x, float), "y": np.asarray(y, float)})


def model_curves(fitted: dict, base: QuadricepsParams | None = None, steps: pd.DataFrame | None = None
                 ) -> pd.DataFrame:
    """Dense model curves the report plots (it reads processed tables only).

    ``curve``: ``moment_arm`` (x knee flexion °, y m; 000 Fig. 4), ``force_length`` (x
    normalised fibre length, y normalised force; Fig. 6), ``torque_angle`` (x knee flexion °, y
    torque ÷ the curve's maximum; Fig. 3), ``torque_velocity`` (x °/s, y torque at 60° ÷
    isometric; Fig. 5) per ``subject`` and ``variant`` (literature, fitted, or an interaction
    step, subject ``all``). ``fitted`` holds only models whose fits passed; an interaction step
    whose ``fit_status`` is not ``ok`` has no curve.
    """
    lit = base or QuadricepsParams()
    knee = np.arange(0.0, 101.0, 2.0)
    lf = np.linspace(0.35, 1.7, 136)
    vel = np.array([0.0, 10, 20, 30, 45, 60, 75, 90, 105, 120, 150, 180, 210, 240])
    parts = [_curve("force_length", "", "delp", lf, delp_force_length(lf)),
             _curve("force_length", "", "sarcomere", lf, sarcomere_force_length(lf, lit.sarcomere))]
    sets = [("", "literature", lit)] + [(s, "fitted", p) for s, p in fitted.items()]
    if steps is not None and len(steps):
        for _, row in steps.iterrows():
            if row.get("fit_status", "ok") != "ok":
                continue
            sets.append(("all", row["step"], _step_params(row, lit)))
    for subject, variant, p in sets:
        parts.append(_curve("moment_arm", subject, variant, knee, knee_moment_arm_m(knee, p.moment_arm)))
        ta = isometric_torque_nm(p, knee)
        parts.append(_curve("torque_angle", subject, variant, knee, ta / ta.max()))
        tv = isokinetic_torque(p, vel)
        parts.append(_curve("torque_velocity", subject, variant, vel, tv / isometric_torque_nm(p, 60.0)))
    return pd.concat(parts, ignore_index=True)[CURVE_COLUMNS]


def _step_params(row, lit: QuadricepsParams) -> QuadricepsParams:
    p = lit.with_slack_lengths(float(row["vastus_slack_m"]), float(row["rectus_slack_m"]))
    return replace(p, force_length=row["force_length"],
                   moment_arm=MomentArmQuadratic(float(row["c0_m"]), float(row["c1_m_per_rad"]),
                                                 float(row["c2_m_per_rad2"])),
                   hill=replace(p.hill, a_rel=float(row["a_rel"]), b_rel_per_s=float(row["b_rel_per_s"])))


def interaction_tables(iso: pd.DataFrame, kin: pd.DataFrame, base: QuadricepsParams | None = None,
                       n_starts: int = 4, seed: int = 0) -> dict[str, pd.DataFrame]:
    """000 §5.4 on the pooled measured curves (:func:`interaction.parameter_interaction`) as
    flat tables: ``steps`` (with each step's ``fit_status``/``fit_reason``), ``moves``,
    ``correlation`` (long: ``matrix, parameter, other, r``; only from fits that passed) and
    ``tests`` (over subjects). Empty tables when either curve is missing."""
    if iso.empty or kin.empty or iso["knee_angle_deg"].nunique() < 3 or (kin["velocity_dps"] > 0).sum() < 2:
        return {k: pd.DataFrame() for k in ("steps", "moves", "correlation", "tests")}
    res = parameter_interaction(iso, kin, base, n_starts=n_starts, seed=seed)
    corr = []
    ok = res["steps"].set_index("step")["fit_status"] == "ok"
    for name, key, step in (("isometric", "correlation_iso", "sarcomere_arm"),
                            ("hill", "correlation_hill", "sarcomere_arm_hill")):
        if not ok[step]:
            continue
        m = res[key]
        for a in m.index:
            for b in m.columns:
                corr.append({"matrix": name, "parameter": a, "other": b, "r": float(m.loc[a, b])})
    return {"steps": res["steps"], "moves": res["moves"],
            "correlation": pd.DataFrame(corr, columns=["matrix", "parameter", "other", "r"]),
            "tests": res["tests"]}


def compare_all(tables: dict, subjects: pd.DataFrame, base: QuadricepsParams | None = None,
                interaction: bool = True, n_starts: int = 4, map_fn=None) -> dict[str, pd.DataFrame]:
    """Everything the ``model`` stage writes, from the earlier stages' tables (see the stage).

    ``map_fn(fn, items)`` (default: ``[fn(x) for x in items]``) runs the independent work; it is
    called twice, with top-level functions of one picklable argument: first :func:`_fit_task`
    over the interaction experiment (``("interaction", iso, kin, base, n_starts)``, when it
    runs) and every subject's fits (``("fit", d_iso, d_kin, base)``, subjects sorted; then the
    pooled fit when ``interaction`` is off), then :func:`_cycling_chunk` over the crank-torque
    simulations in batches (:func:`compare_cycling`, :func:`_cycling_chunks`). Results are
    taken in input order, so the tables do not depend on how ``map_fn`` runs the items (a
    process pool's ``map`` will do).
    """
    map_fn = map_fn or _serial_map
    lit = base or QuadricepsParams()
    iso, kin = biodex_inputs(tables.get("biodex_torque_angle"), tables.get("biodex_isokinetic"))
    # the pooled fits are the interaction experiment's first two steps when it runs
    groups = _biodex_groups(iso, kin, pooled=not interaction)
    # the interaction experiment (the longest item) first, so a pool starts it first
    tasks = [("interaction", iso, kin, base, n_starts)] if interaction else []
    tasks += [("fit", d_iso, d_kin, lit) for _, d_iso, d_kin in groups]
    done = list(map_fn(_fit_task, tasks))
    inter = (done.pop(0) if interaction else
             {k: pd.DataFrame() for k in ("steps", "moves", "correlation", "tests")})
    bio = compare_biodex(iso, kin, base, pooled=not interaction, results=done)
    # only subjects whose every fit passed (compare_biodex leaves the others out of "fitted")
    quad_fitted = {s: p for s, p in bio["fitted"].items() if s not in (POOLED, OVER_SUBJECTS)}
    cyc = compare_cycling(tables.get("cycling_profiles"), subjects, quad_fitted, map_fn=map_fn)
    return {
        "model_predictions": bio["predictions"],
        "model_parameters": bio["parameters"],
        "model_fit_summary": bio["summary"],
        "model_cycling_profiles": cyc["profiles"],
        "model_cycling_agreement": cyc["agreement"],
        "model_curves": model_curves(bio["fitted"], base, inter["steps"]),
        "model_interaction": inter["steps"],
        "model_interaction_moves": inter["moves"],
        "model_interaction_correlation": inter["correlation"],
        "model_interaction_tests": inter["tests"],
        "_skipped": cyc["skipped"],
        "_verdicts": bio["verdicts"],
    }
