"""Parameter interaction (seed 000 §5.4): the paper's experiment as one function.

Steps, each refit starting from the previous step's model:

1. ``delp``: Delp force–length, Kellis & Baltzopoulos arm, slack lengths fitted (000 Fig. 7B),
   Hill constants of Pierrynowski & Morrison (Fig. 5).
2. ``delp_hill``: step 1 with Hill a, b refitted (000 Table 2, row 2).
3. ``sarcomere``: force–length swapped for the narrower sarcomere curve, slack lengths refitted,
   moment arm unchanged (Fig. 7C).
4. ``sarcomere_arm``: moment-arm quadratic + slack lengths refitted (Fig. 7D, Fig. 4B).
5. ``sarcomere_arm_pm``: step 4 on the isokinetic data with P&M Hill constants (Fig. 8A).
6. ``sarcomere_arm_hill``: Hill a, b refitted (Fig. 8B, Table 2 row 3).

Returns tables for the thin CLI/report layers: ``steps`` (one row per step: force–length,
arm constants, arm at 60°, slack lengths, a, b, isometric and isokinetic RMS %, and
``fit_status``/``fit_reason``), ``moves`` (change of each parameter from the step before),
``correlation_iso`` (correlation matrix of the five parameters of step 4) and
``correlation_hill`` (a, b of step 6), and ``tests`` (000 §5.2–5.3's comparisons of consecutive
variants, made over subjects).

Failure (:func:`.fitting.assess_fit`, after its retry): a step is ``ok`` only when its own fit
and every fit whose parameters it carries passed (``delp_hill`` carries ``delp``'s slack
lengths, ``sarcomere_arm_pm`` and ``sarcomere_arm_hill`` the arm fit of ``sarcomere_arm``).
A failed step has no moves, and a test involving it is not estimable.

Tests. 000 §5.2–5.3 paired the squared errors of two variants over the points of the curves;
points are not independent units, so that test is not reported. Instead each subject's squared
errors are averaged under each variant and the per-subject means paired over subjects
(:func:`.fitting.compare_variants`; ``unit = "subject"``), not estimable with fewer than
two residual degrees of freedom or no spread in the differences.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from .fitting import (compare_variants, fit_hill_constants, fit_moment_arm_and_slack,
                      fit_slack_lengths, normalise_isokinetic, rms_percent)
from .params import HillParams, QuadricepsParams
from .quadriceps import isokinetic_torque, isometric_torque_nm, knee_moment_arm_m

__all__ = ["parameter_interaction", "TEST_COLUMNS"]

TEST_COLUMNS = ["comparison", "unit", "n_units", "n", "mean_sq_a", "mean_sq_b", "mean_difference",
                "t", "df", "p", "test_status", "test_reason", "report"]


def _isokinetic_eval(params: QuadricepsParams, data: pd.DataFrame, start_deg: float):
    """RMS %, squared errors and subject of each moving point (the order of the Hill fit's table)."""
    d = normalise_isokinetic(data)
    d = d[d["velocity_dps"] != 0]
    uv, inv = np.unique(d["velocity_dps"].to_numpy(float), return_inverse=True)
    pred = isokinetic_torque(params, uv, start_deg)[inv] / isometric_torque_nm(params, 60.0)
    meas = d["torque_norm"].to_numpy()
    units = d["subject"].to_numpy() if "subject" in d else np.zeros(len(d))
    return rms_percent(pred, meas), (pred - meas) ** 2, units


def _row(step, p: QuadricepsParams, rms_iso, rms_kin):
    a = p.moment_arm
    return {"step": step, "force_length": p.force_length, "c0_m": a.c0_m, "c1_m_per_rad": a.c1_m_per_rad,
            "c2_m_per_rad2": a.c2_m_per_rad2, "moment_arm_60_m": float(knee_moment_arm_m(60.0, a)),
            "vastus_slack_m": p.vastus.tendon_slack_length_m, "rectus_slack_m": p.rectus.tendon_slack_length_m,
            "a_rel": p.hill.a_rel, "b_rel_per_s": p.hill.b_rel_per_s,
            "rms_isometric_percent": rms_iso, "rms_isokinetic_percent": rms_kin}


def parameter_interaction(isometric: pd.DataFrame, isokinetic: pd.DataFrame,
                          params: QuadricepsParams | None = None, n_starts: int = 8, seed: int = 0,
                          start_deg: float = 90.0) -> dict[str, pd.DataFrame]:
    """Run 000 §5.4's sequence of refits on measured (or simulated) curves; see module docstring.

    ``isometric``: ``subject, knee_angle_deg, torque_nm``; ``isokinetic``: ``subject,
    velocity_dps, torque_nm`` at 60° with velocity-0 rows as the isometric reference.
    """
    base = params or QuadricepsParams()
    rows = []
    iso_units = isometric["subject"].to_numpy() if "subject" in isometric else np.zeros(len(isometric))

    f1 = fit_slack_lengths(isometric, base, n_starts=max(1, n_starts // 4), seed=seed)
    p1 = f1.params
    r1, sq1, kin_units = _isokinetic_eval(p1, isokinetic, start_deg)
    rows.append(_row("delp", p1, f1.rms_percent, r1))

    h2 = fit_hill_constants(isokinetic, p1, start_deg=start_deg)
    rows.append(_row("delp_hill", h2.params, f1.rms_percent, h2.rms_percent))

    p3 = replace(p1, force_length="sarcomere")
    f3 = fit_slack_lengths(isometric, p3, n_starts=max(1, n_starts // 4), seed=seed)
    r3, _, _ = _isokinetic_eval(f3.params, isokinetic, start_deg)
    rows.append(_row("sarcomere", f3.params, f3.rms_percent, r3))

    f4 = fit_moment_arm_and_slack(isometric, f3.params, n_starts=n_starts, seed=seed)
    r4, _, _ = _isokinetic_eval(f4.params, isokinetic, start_deg)
    rows.append(_row("sarcomere_arm", f4.params, f4.rms_percent, r4))

    p5 = replace(f4.params, hill=HillParams(**{**base.hill.__dict__}))
    r5, sq5, _ = _isokinetic_eval(p5, isokinetic, start_deg)
    rows.append(_row("sarcomere_arm_pm", p5, f4.rms_percent, r5))

    h6 = fit_hill_constants(isokinetic, p5, start_deg=start_deg)
    rows.append(_row("sarcomere_arm_hill", h6.params, f4.rms_percent, h6.rms_percent))

    # each step's verdict: its own fit and the fits whose parameters it carries
    fits = {"delp": f1, "delp_hill": h2, "sarcomere": f3, "sarcomere_arm": f4, "sarcomere_arm_hill": h6}
    carries = {"delp": ["delp"], "delp_hill": ["delp", "delp_hill"], "sarcomere": ["sarcomere"],
               "sarcomere_arm": ["sarcomere_arm"], "sarcomere_arm_pm": ["sarcomere_arm"],
               "sarcomere_arm_hill": ["sarcomere_arm", "sarcomere_arm_hill"]}
    verdict = {}
    for step, deps in carries.items():
        bad = [f"{'' if d == step else 'carries step ' + d + ': '}{fits[d].reason}" for d in deps
               if not fits[d].ok]
        verdict[step] = ("failed" if bad else "ok", "; ".join(bad))
    for r in rows:
        r["fit_status"], r["fit_reason"] = verdict[r["step"]]

    def test(comparison, a, b, units, steps):
        bad = [s for s in steps if verdict[s][0] != "ok"]
        if bad:
            return {"comparison": comparison, "unit": "subject", "n_units": int(pd.unique(units).size),
                    "n": int(np.size(a)), "test_status": "not estimable",
                    "test_reason": "; ".join(f"step {s} failed ({verdict[s][1]})" for s in bad)}
        return {"comparison": comparison, **compare_variants(a, b, units)}

    tests = [
        test("delp_hill vs delp (isokinetic)", sq1, h2.table["squared_error"].to_numpy(), kin_units,
             ["delp", "delp_hill"]),
        test("sarcomere vs delp (isometric)", f1.table["squared_error"].to_numpy(),
             f3.table["squared_error"].to_numpy(), iso_units, ["delp", "sarcomere"]),
        test("sarcomere_arm vs sarcomere (isometric)", f3.table["squared_error"].to_numpy(),
             f4.table["squared_error"].to_numpy(), iso_units, ["sarcomere", "sarcomere_arm"]),
        test("sarcomere_arm_hill vs sarcomere_arm_pm (isokinetic)", sq5,
             h6.table["squared_error"].to_numpy(), kin_units, ["sarcomere_arm_pm", "sarcomere_arm_hill"]),
    ]

    steps = pd.DataFrame(rows)
    num = steps.select_dtypes("number")
    moves = pd.concat([steps[["step"]], num.diff()], axis=1)
    ok = (steps["fit_status"] == "ok").to_numpy()
    # a move from or to a failed step is not a result
    moves.loc[~(ok & np.r_[True, ok[:-1]]), num.columns] = np.nan
    moves = moves.iloc[1:].reset_index(drop=True)
    return {"steps": steps, "moves": moves, "correlation_iso": f4.correlation,
            "correlation_hill": h6.correlation, "tests": pd.DataFrame(tests, columns=TEST_COLUMNS),
            "fits": pd.concat([f1.summary().assign(step="delp"), h2.summary().assign(step="delp_hill"),
                               f3.summary().assign(step="sarcomere"), f4.summary().assign(step="sarcomere_arm"),
                               h6.summary().assign(step="sarcomere_arm_hill")], ignore_index=True)}
