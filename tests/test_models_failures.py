"""Fits that fail loudly, and tests over independent units (issue 10, muscle-model tables).

Planted subjects: ``FLAT`` (torque does not fall with velocity: Hill's curve reaches that only as
b → ∞, so the fit must end at b's upper bound) and ``RANDOM`` (random torque–velocity points,
which no decreasing curve fits to within the RMS limit: the isotonic lower bound below proves
it), beside ``S02`` and ``S03`` whose curves come from the model itself with known constants.
"""

import re
import types
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from pipeline.muscle import cycling as C, fitting as F, params as P, quadriceps as Q
from pipeline.models import stage as S
from pipeline.models.compare import CYCLING_REVOLUTIONS, compare_all
from pipeline.render import Report, Tables
from pipeline.tables import write_table

ANGLES = np.array([15, 30, 45, 60, 75, 90.0])
VELOCITIES = np.array([10, 30, 60, 120, 180, 240.0])
BASE = P.default_quadriceps()
# the constants each model-generated subject is simulated with, and the fit must recover
TRUTH = {
    "S02": replace(BASE.with_slack_lengths(0.150, 0.362).with_strength(520.0),
                   hill=replace(BASE.hill, a_rel=0.42, b_rel_per_s=2.0)),
    "S03": replace(BASE.with_slack_lengths(0.160, 0.342).with_strength(350.0),
                   hill=replace(BASE.hill, a_rel=0.30, b_rel_per_s=2.6)),
    # the planted subjects' torque–angle curves are model curves too (that fit must pass)
    "FLAT": BASE.with_slack_lengths(0.155, 0.355).with_strength(450.0),
    "RANDOM": BASE.with_slack_lengths(0.158, 0.348).with_strength(300.0),
}
RANDOM_TV = np.random.default_rng(7).uniform(0.15, 1.0, VELOCITIES.size)   # ÷ isometric at 60°


def biodex(subject, truth, tv_relative=None, ta_relative=None):
    """``biodex_torque_angle`` and ``biodex_isokinetic`` rows of one subject (velocity 0 = the
    isometric torque at 60°); ``tv_relative``/``ta_relative`` replace the model's curves."""
    iso = Q.isometric_torque_nm(truth, ANGLES)
    if ta_relative is not None:
        iso = iso.max() * np.asarray(ta_relative, float)
    iso60 = float(Q.isometric_torque_nm(truth, 60.0))
    tv = Q.isokinetic_torque(truth, VELOCITIES) if tv_relative is None else iso60 * np.asarray(tv_relative)
    ta = pd.DataFrame({"subject": subject, "angle_deg": ANGLES, "net_torque_nm": iso})
    kin = pd.DataFrame({"subject": subject, "velocity_dps": np.r_[0.0, VELOCITIES],
                        "net_torque_nm": np.r_[iso60, tv]})
    return ta, kin


def subjects_table(names):
    return pd.DataFrame({"subject": names, "thigh_length_m": 0.44, "shank_length_m": 0.50,
                         "crank_length_m": 0.145, "hip_x_m": -0.60, "hip_y_m": 0.20})


def cycling_profile(subjects, subject, quad, stim=(300.0, 20.0)):
    """A quadriceps trial's net crank torque, simulated with ``quad`` (the 'measurement')."""
    geom = C.geometry_from_subjects(subjects, subject, {})
    prm = replace(P.default_cycling(), n_revolutions=CYCLING_REVOLUTIONS)
    prm = replace(prm, muscles=replace(prm.muscles, quadriceps=quad))
    prof = C.crank_torque_profile(geom, {"quadriceps": stim}, prm)
    return pd.DataFrame({"trial_id": f"{subject}/cycling2/1", "subject": subject, "session": "cycling2",
                         "trial": 1, "angle_deg": prof["crank_angle_deg"],
                         "net_torque_nm": prof["crank_torque_nm"], "muscle": "quadriceps",
                         "onset_deg": stim[0], "offset_deg": stim[1]})


def decreasing_fit_rms_lower_bound(y) -> float:
    """RMS (% of max) of the best non-increasing sequence through ``y`` (pool-adjacent-violators):
    no torque–velocity curve that falls with velocity can fit ``y`` better."""
    blocks = []                                       # [mean, weight], non-increasing means
    for v in map(float, y):
        blocks.append([v, 1.0])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            (m2, w2), (m1, w1) = blocks.pop(), blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2])
    fit = np.concatenate([np.full(int(w), m) for m, w in blocks])
    return float(np.sqrt(np.mean((fit - y) ** 2)) / np.max(np.abs(y)) * 100.0)


@pytest.fixture(scope="module")
def staged():
    names = ["FLAT", "RANDOM", "S02", "S03"]
    parts = [biodex("FLAT", TRUTH["FLAT"], tv_relative=np.ones(VELOCITIES.size)),
             biodex("RANDOM", TRUTH["RANDOM"], tv_relative=RANDOM_TV),
             biodex("S02", TRUTH["S02"]), biodex("S03", TRUTH["S03"])]
    subjects = subjects_table(names)
    tables = {"biodex_torque_angle": pd.concat([p[0] for p in parts], ignore_index=True),
              "biodex_isokinetic": pd.concat([p[1] for p in parts], ignore_index=True),
              # FLAT's and S02's measured crank torque: the model with S02's constants
              "cycling_profiles": pd.concat([cycling_profile(subjects, "FLAT", TRUTH["S02"]),
                                             cycling_profile(subjects, "S02", TRUTH["S02"])],
                                            ignore_index=True)}
    trials = pd.DataFrame({"trial_id": ["FLAT/cycling2/1", "S02/cycling2/1"],
                           "subject": ["FLAT", "S02"], "session": "cycling2", "trial": 1})
    return S.compute(tables, types.SimpleNamespace(subjects=subjects, trials=trials))


def _fitted(out, subject):
    par = out["model_parameters"]
    return par[(par["subject"] == subject) & (par["variant"] == "fitted")].set_index("parameter")


# --------------------------------------------------------------------------- planted failures

def test_planted_random_data_cannot_be_fitted_within_the_limit():
    # the premise of RANDOM: even the best decreasing curve misses by more than the limit
    assert decreasing_fit_rms_lower_bound(RANDOM_TV) > F.RMS_LIMIT_PERCENT["isokinetic"]


def test_unfittable_subjects_are_marked_failed_in_model_parameters(staged):
    flat = _fitted(staged, "FLAT")
    assert (flat.loc[["a_rel", "b_rel_per_s"], "fit_status"] == "failed").all()
    # a flat curve is Hill's b → ∞ limit: the optimum is b's upper bound (8), not the data's
    assert "b_rel_per_s at its upper bound 8" in flat.loc["b_rel_per_s", "fit_reason"]
    rnd = _fitted(staged, "RANDOM")
    assert (rnd.loc[["a_rel", "b_rel_per_s"], "fit_status"] == "failed").all()
    assert "RMS error" in rnd.loc["a_rel", "fit_reason"] and "above the limit 15 %" in rnd.loc["a_rel", "fit_reason"]
    # their torque–angle curves are model curves: those fits pass
    for subject in ("FLAT", "RANDOM"):
        f = _fitted(staged, subject)
        assert (f.loc[["strength_n", "vastus_slack_m", "rectus_slack_m"], "fit_status"] == "ok").all()
        assert f.loc["vastus_slack_m", "value"] == pytest.approx(TRUTH[subject].vastus.tendon_slack_length_m, abs=2e-4)
    summ = staged["model_fit_summary"].set_index(["subject", "curve"])
    assert summ.loc[("FLAT", "torque_velocity"), "fit_status"] == "failed"
    assert np.isnan(summ.loc[("FLAT", "torque_velocity"), "rms_fitted_percent"])       # not a result
    assert summ.loc[("RANDOM", "torque_velocity"), "fit_method"] in {"local", "data_start", "differential_evolution"}


def test_a_failing_fit_is_retried_before_it_is_failed():
    _, kin = biodex("FLAT", TRUTH["FLAT"], tv_relative=np.ones(VELOCITIES.size))
    fit = F.fit_hill_constants(kin.rename(columns={"net_torque_nm": "torque_nm"}), TRUTH["FLAT"])
    assert [a.split(":")[0] for a in fit.attempts] == ["local", "data_start", "differential_evolution"]
    assert fit.status == "failed" and "b_rel_per_s at its upper bound 8" in fit.reason


def test_failed_subject_has_no_fitted_variant_downstream(staged):
    agree = staged["model_cycling_agreement"]
    assert set(agree.loc[agree["subject"] == "FLAT", "variant"]) == {"literature"}
    assert set(agree.loc[agree["subject"] == "S02", "variant"]) == {"literature", "fitted"}
    # S02's fitted quadriceps is the one its crank torque was simulated with
    s02 = agree[(agree["subject"] == "S02") & (agree["variant"] == "fitted")].iloc[0]
    assert s02["pearson_r"] > 0.999
    prof = staged["model_cycling_profiles"]
    assert prof.loc[prof["subject"] == "FLAT", "fitted_torque_nm"].isna().all()
    assert prof.loc[prof["subject"] == "S02", "fitted_torque_nm"].notna().all()
    curves = staged["model_curves"]
    fitted_lines = set(curves.loc[curves["variant"] == "fitted", "subject"])
    assert fitted_lines == {"S02", "S03"}
    pred = staged["model_predictions"]
    tv = pred[(pred["curve"] == "torque_velocity") & pred["subject"].isin(["FLAT", "RANDOM"])]
    assert len(tv) == 2 * VELOCITIES.size and tv["fitted_normalised"].isna().all()


def test_failed_fits_are_named_in_qa(staged):
    qa = staged["qa"]
    fails = qa[(qa["stage"] == "model") & (qa["status"] == "fail") & (qa["check"] == "fit_torque_velocity")]
    assert set(fails["subject"]) == {"FLAT", "RANDOM"}
    flat = fails[fails["subject"] == "FLAT"].iloc[0]
    assert flat["message"].startswith("FLAT: torque–velocity") and "upper bound" in flat["message"]
    assert "RMS error" in fails[fails["subject"] == "RANDOM"].iloc[0]["message"]
    ok = qa[(qa["check"] == "fit_torque_velocity") & qa["subject"].isin(["S02", "S03"])]
    assert (ok["status"] == "pass").all() and (ok["limit"] == F.RMS_LIMIT_PERCENT["isokinetic"]).all()


def test_failed_fits_are_named_in_the_report_section(staged, tmp_path):
    from pipeline.models.report import model_section

    for name, frame in staged.items():
        if name != "qa":
            write_table(tmp_path, name, frame)
    html = model_section(Report(Tables(tmp_path)))
    assert "<h3>Failed model fits</h3>" in html
    failed = html[html.index("<h3>Failed model fits</h3>"):html.index("<h3>Model fit errors</h3>")]
    assert "<b>FLAT</b>" in failed and "b_rel_per_s at its upper bound 8" in failed
    assert "<b>RANDOM</b>" in failed and "above the limit 15 %" in failed
    assert "S02" not in failed and "S03" not in failed
    constants = html[html.index("<h3>Fitted model constants</h3>"):]
    constants = constants[:constants.index("<h3>", 1)]
    assert "<td>failed</td>" in constants and "FLAT hill fit failed" in constants
    # the torque–angle fits passed for every subject: those columns stay numeric
    strength = re.search(r"<tr><td>S02</td><td class='num'>([0-9.]+)</td>", constants)
    assert strength and float(strength.group(1)) == pytest.approx(TRUTH["S02"].strength_n, rel=5e-3)
    assert "No fitted variant for FLAT" in html
    # figures without a fitted line name the subjects whose fit failed
    assert "No fitted line for FLAT and RANDOM: the fit failed" in html


def test_key_results_say_which_fits_failed(staged, tmp_path):
    from pipeline.models.report import H_AGREEMENT, H_ERRORS, key_results

    for name, frame in staged.items():
        if name != "qa":
            write_table(tmp_path, name, frame)
    found = {k.analysis: k for k in key_results(Report(Tables(tmp_path)))}
    tv = found["Muscle-model torque–velocity fit"]
    assert tv.heading == H_ERRORS
    # 4 subjects have a literature error, FLAT's and RANDOM's Hill fits failed: 2 fitted
    assert "(n = 4 subjects)" in tv.finding and "fitted" in tv.finding
    assert "fitted " in tv.finding and "(n = 2 subjects)" in tv.finding
    assert "fit failed for FLAT" in tv.finding and "RANDOM" in tv.finding
    crank = found["Muscle model vs crank torque"]
    assert crank.heading == H_AGREEMENT
    # FLAT and S02: one quadriceps trial each; only S02 has a fitted variant, simulated with
    # S02's own constants, so its r is 1.00 to two decimals
    assert "quadriceps, literature constants" in crank.finding and "2 trials, 2 subjects" in crank.finding
    assert "quadriceps, fitted constants: r = 1.00" in crank.finding and "1 trial, 1 subject" in crank.finding
    assert "no fitted variant for FLAT" in crank.finding


def test_well_behaved_subjects_still_recover_their_constants(staged):
    for subject in ("S02", "S03"):
        f = _fitted(staged, subject)
        fitted = f[f["fit"] != ""]
        assert (fitted["fit_status"] == "ok").all() and (fitted["fit_reason"] == "").all()
        t = TRUTH[subject]
        assert f.loc["vastus_slack_m", "value"] == pytest.approx(t.vastus.tendon_slack_length_m, abs=2e-4)
        assert f.loc["rectus_slack_m", "value"] == pytest.approx(t.rectus.tendon_slack_length_m, abs=1e-3)
        assert f.loc["strength_n", "value"] == pytest.approx(t.strength_n, rel=5e-3)
        assert f.loc["a_rel", "value"] == pytest.approx(t.hill.a_rel, rel=3e-2)
        assert f.loc["b_rel_per_s", "value"] == pytest.approx(t.hill.b_rel_per_s, rel=3e-2)


# --------------------------------------------------------------------------- tests over subjects

def test_pooled_test_pairs_subjects_and_leaves_failed_fits_out(staged):
    summ = staged["model_fit_summary"]
    per = summ[summ["subject"] != "all"]
    assert per["t"].isna().all() and per["p"].isna().all()            # descriptive only
    assert (per["test_status"] == "descriptive").all()
    over = summ[summ["subject"] == "all"].set_index("curve")
    ta = over.loc["torque_angle"]
    assert ta["unit"] == "subject" and ta["n_units"] == 4 and ta["test_status"] == "ok" and ta["df"] == 3
    # by hand: one mean squared error per subject and variant, paired t over the 4 subjects
    d = (per[per["curve"] == "torque_angle"]["mean_sq_literature"]
         - per[per["curve"] == "torque_angle"]["mean_sq_fitted"]).to_numpy()
    assert ta["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(4)))
    # torque–velocity: FLAT and RANDOM left out, 2 subjects remain: 1 residual df < 2
    tv = over.loc["torque_velocity"]
    assert tv["test_status"] == "not estimable" and np.isnan(tv["t"]) and np.isnan(tv["p"])
    assert tv["n_units"] == 2 and "2 subjects: 1 residual degrees of freedom" in tv["test_reason"]
    assert "left out (fit failed): FLAT, RANDOM" in tv["test_reason"]


def test_every_row_with_a_p_names_its_unit(staged):
    for name, frame in staged.items():
        if isinstance(frame, pd.DataFrame) and "p" in frame.columns and name.startswith("model_"):
            with_p = frame[frame["p"].notna()]
            assert {"unit", "n_units"} <= set(frame.columns), name
            assert (with_p["unit"] == "subject").all() and (with_p["n_units"] >= 3).all(), name
    tests = staged["model_interaction_tests"]
    assert len(tests) == 4 and (tests["unit"] == "subject").all() and (tests["n_units"] == 4).all()
    estimable = tests["test_status"] == "ok"
    assert (tests.loc[estimable, "df"] == 3).all()
    assert tests.loc[~estimable, "t"].isna().all() and (tests.loc[~estimable, "test_reason"] != "").all()


def test_interaction_steps_carry_their_verdict(staged):
    steps = staged["model_interaction"].set_index("step")
    assert set(steps["fit_status"]) <= {"ok", "failed"}
    assert (steps.loc[steps["fit_status"] == "failed", "fit_reason"] != "").all()
    curves = staged["model_curves"]
    drawn = set(curves.loc[curves["subject"] == "all", "variant"])
    assert drawn == set(steps.index[steps["fit_status"] == "ok"])
    qa = staged["qa"]
    named = qa.loc[qa["check"] == "fit_interaction", "message"]
    assert len(named) == (steps["fit_status"] == "failed").sum()


def test_paired_test_needs_two_residual_df_and_spread_relative_to_scale():
    two = F.paired_test([1.0, 2.0], [0.5, 1.0])
    assert two["test_status"] == "not estimable" and np.isnan(two["p"]) and two["n_units"] == 2
    assert "2 subjects: 1 residual degrees of freedom" in two["test_reason"]
    same = F.paired_test([1.0, 2.0, 4.0], [0.5, 1.5, 3.5])             # every difference 0.5
    assert same["test_status"] == "not estimable" and "no spread" in same["test_reason"]
    # tiny values with real spread are estimable: the threshold is relative, not a fixed epsilon
    a = np.array([1e-14, 3e-14, 2e-14, 5e-14])
    b = np.array([0.5e-14, 2.0e-14, 1.8e-14, 3.0e-14])
    res = F.paired_test(a, b)
    d = a - b
    assert res["test_status"] == "ok" and res["df"] == 3
    assert res["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / 2.0))


def test_compare_variants_averages_points_per_subject():
    units = np.repeat(["A", "B", "C"], 4)
    sa = np.array([1, 2, 3, 4, 2, 2, 2, 2, 5, 1, 1, 1.0])
    sb = np.array([1, 1, 1, 1, 1, 1, 2, 2, 1, 1, 1, 1.0])
    res = F.compare_variants(sa, sb, units)
    d = np.array([2.5 - 1.0, 2.0 - 1.5, 2.0 - 1.0])                     # per-subject means
    assert res["n"] == 12 and res["n_units"] == 3 and res["unit"] == "subject"
    assert res["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(3)))


# --------------------------------------------------------------------------- failure definition

def test_assess_fit_definitions():
    x = np.array([0.005, 5.0])
    J = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    r = np.array([0.1, -0.1, 0.05])
    # 0.005 is 0.05 % of the width 10 from the lower bound (< 0.1 %): at the bound
    c = F.assess_fit(["p", "q"], x, [0, 0], [10, 10], J, r, 1.0, 15.0)
    assert c.status == "failed" and c.reason == "p at its lower bound 0 (0.005)"
    c = F.assess_fit(["p", "q"], [0.02, 5.0], [0, 0], [10, 10], J, r, 1.0, 15.0)
    assert c.status == "ok" and c.reason == ""
    # linear least squares by hand: s² = Σr²/(3 − 2) = 0.0225, (JᵀJ)⁻¹ diagonal 2/3
    assert c.stderr["p"] == pytest.approx(np.sqrt(0.0225 * 2 / 3))
    assert c.correlation.loc["p", "q"] == pytest.approx(-0.5)
    dup = F.assess_fit(["p", "q"], [1.0, 2.0], [0, 0], [10, 10], np.array([[1.0, 2.0], [2.0, 4.0], [1.0, 2.0]]),
                       r, 1.0, 15.0)
    assert dup.status == "failed" and dup.reason.startswith("singular Jacobian")
    flat = F.assess_fit(["p", "q"], [1.0, 2.0], [0, 0], [10, 10], np.array([[1.0, 0.0], [2.0, 0.0], [1.0, 0.0]]),
                        r, 1.0, 15.0)
    assert "q does not change the fit" in flat.reason
    high = F.assess_fit(["p", "q"], [1.0, 2.0], [0, 0], [10, 10], J, r, 16.0, 15.0)
    assert high.reason == "RMS error 16.0 % of max above the limit 15 %"
    stalled = F.assess_fit(["p", "q"], [1.0, 2.0], [0, 0], [10, 10], J, r, 1.0, 15.0, False,
                           "The maximum number of function evaluations is exceeded.")
    assert stalled.reason == ("optimiser did not converge (The maximum number of function "
                              "evaluations is exceeded)")
    exact = F.assess_fit(["p", "q"], [1.0, 2.0], [0, 0], [10, 10], J[:2], r[:2], 1.0, 15.0)
    assert exact.status == "failed" and "no residual degrees of freedom" in exact.reason


def test_retry_finds_the_global_optimum_deterministically():
    t = np.linspace(0.0, 1.0, 25)
    y = np.cos(2 * np.pi * 3.0 * t) + 2.0                 # frequency 3: many local minima in x
    fun = lambda x: np.cos(2 * np.pi * x[0] * t) + 2.0 - y
    cost = lambda xs: np.array([np.sum(fun(x) ** 2) for x in np.asarray(xs).T])
    kw = dict(x_scale="jac")

    def run(data_starts):
        return F._fit_with_retry(fun, ["f"], [0.5], [6.0], 3.0, 5.0,
                                 lambda: F._multistart(fun, [1.0], [0.5], [6.0], 1, 0, **kw),
                                 lambda: data_starts, cost, 0, kw)

    res, check, method, log, _, first_rms = run([])
    assert log[0].startswith("local: RMS error") and first_rms > 5.0   # stuck near the start
    assert method == "differential_evolution" and check.status == "ok"
    assert res.x[0] == pytest.approx(3.0, abs=1e-6)
    assert run([])[0].x[0] == res.x[0]                                  # seeded: identical
    res, check, method, log, _, _ = run([np.array([2.9])])
    assert method == "data_start" and check.status == "ok" and len(log) == 2


def test_failed_isometric_fit_drops_the_whole_fitted_model():
    # a zig-zag torque–angle "curve" is no muscle's; the Hill fit must then not run at all
    names = ["ZIG", "S02"]
    subjects = subjects_table(names)
    parts = [biodex("ZIG", TRUTH["S02"], ta_relative=[1.0, 0.2, 1.0, 0.2, 1.0, 0.2]),
             biodex("S02", TRUTH["S02"])]
    tables = {"biodex_torque_angle": pd.concat([p[0] for p in parts], ignore_index=True),
              "biodex_isokinetic": pd.concat([p[1] for p in parts], ignore_index=True),
              "cycling_profiles": cycling_profile(subjects, "ZIG", TRUTH["S02"])}
    out = compare_all(tables, subjects, interaction=False)
    zig = _fitted(out, "ZIG")
    assert (zig.loc[["vastus_slack_m", "rectus_slack_m", "a_rel", "b_rel_per_s"], "fit_status"] == "failed").all()
    assert zig.loc[["a_rel", "b_rel_per_s"], "value"].isna().all()
    assert zig.loc["a_rel", "fit_reason"] == "not fitted: the torque–angle fit failed"
    pred = out["model_predictions"]
    assert pred.loc[pred["subject"] == "ZIG", "fitted_normalised"].isna().all()
    assert set(out["model_cycling_agreement"]["variant"]) == {"literature"}
    assert set(out["model_curves"].loc[out["model_curves"]["variant"] == "fitted", "subject"]) == {"S02"}


def test_strength_that_is_not_positive_fails():
    data = pd.DataFrame({"subject": "NEG", "knee_angle_deg": ANGLES,
                         "torque_nm": -Q.isometric_torque_nm(BASE, ANGLES)})
    row = F.fit_strength(data, BASE).iloc[0]
    assert row["fit_status"] == "failed" and row["fit_reason"] == "the least-squares strength is not positive"
