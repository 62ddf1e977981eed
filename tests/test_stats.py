"""Statistics stage (issue 6): parity with direct pingouin/statsmodels/scipy calls, and the
clear outcomes of the awkward cases (seed 003 §4.3.8, §4.4.4; seed 000 §3)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
import statsmodels.api as sm
from scipy import stats as sps

from pipeline.stats import agreement as agr
from pipeline.stats.anova import contrasts, rm_anova
from pipeline.stats.peaks import fit_eq_4443, peak_regression, unwrap_deg
from pipeline.stats.regression import forward_stepwise
from pipeline.stats.settings import StatsSettings
from pipeline.stats.stage import compute, stats_json

TOL = 1e-10


def long_table(y: np.ndarray, levels) -> pd.DataFrame:
    n, k = y.shape
    return pd.DataFrame([(f"S{s:02d}", levels[j], y[s, j]) for s in range(n) for j in range(k)],
                        columns=["subject", "level", "y"])


def gg_epsilon(y: np.ndarray) -> float:
    """Greenhouse–Geisser ε from the double-centred covariance matrix (textbook formula)."""
    k = y.shape[1]
    S = np.cov(y, rowvar=False)
    C = np.eye(k) - np.ones((k, k)) / k
    D = C @ S @ C
    return float(np.trace(D) ** 2 / ((k - 1) * np.sum(D * D)))


@pytest.fixture
def violated():
    """12 subjects × 4 levels; the last level has a huge, subject-specific spread, so the
    variances of the differences are very unequal: sphericity is violated."""
    rng = np.random.default_rng(11)
    n, k = 12, 4
    subj = rng.normal(0, 1, (n, 1))
    y = subj + np.array([0.0, 0.5, 1.0, 1.5]) + rng.normal(0, 0.3, (n, k))
    y[:, 3] += rng.normal(0, 4.0, n)
    y[:, 2] += 0.9 * (y[:, 3] - y[:, 3].mean())
    return y


# ---------------------------------------------------------------------------------------------
# ANOVA


def test_anova_parity_with_sphericity_violated(violated):
    levels = [10, 20, 30, 40]
    data = long_table(violated, levels)
    row, d, excluded = rm_anova(data, "y", "level", "subject", levels, analysis="t")
    direct = pg.rm_anova(data=data, dv="y", within="level", subject="subject", correction=True,
                         detailed=True, effsize="np2")
    sph = pg.sphericity(data, dv="y", within="level", subject="subject")
    assert sph.pval < 0.05                       # violated, by pingouin's own Mauchly test
    assert excluded == []
    assert row["F"] == pytest.approx(direct["F"].iloc[0], abs=TOL)
    assert row["p_unc"] == pytest.approx(direct["p_unc"].iloc[0], abs=TOL)
    assert row["p_gg"] == pytest.approx(direct["p_GG_corr"].iloc[0], abs=TOL)
    assert row["mauchly_p"] == pytest.approx(sph.pval, abs=TOL)
    assert row["np2"] == pytest.approx(direct["np2"].iloc[0], abs=TOL)
    # independently: ε by the textbook formula and the corrected p from the F distribution
    eps = gg_epsilon(violated)
    assert row["eps_gg"] == pytest.approx(eps, abs=1e-10)
    assert row["df1_gg"] == pytest.approx(3 * eps, abs=1e-10)
    assert row["df2_gg"] == pytest.approx(33 * eps, abs=1e-10)
    assert row["p_gg"] == pytest.approx(sps.f.sf(row["F"], 3 * eps, 33 * eps), abs=1e-10)
    # the correction is used, and it matters
    assert row["sphericity_violated"] and row["correction"] == "Greenhouse–Geisser"
    assert row["p"] == row["p_gg"]
    assert row["p_unc"] < 0.05 < row["p_gg"] and not row["significant"]   # it changes the result


def test_anova_sphericity_holds_uses_uncorrected():
    rng = np.random.default_rng(5)
    y = rng.normal(0, 1, (15, 1)) + np.array([0, 0.4, 0.8]) + rng.normal(0, 0.5, (15, 3))
    data = long_table(y, ["a", "b", "c"])
    row, _, _ = rm_anova(data, "y", "level", "subject", ["a", "b", "c"], analysis="t")
    direct = pg.rm_anova(data=data, dv="y", within="level", subject="subject", correction=True)
    assert direct["p_spher"].iloc[0] >= 0.05
    assert row["p"] == pytest.approx(direct["p_unc"].iloc[0], abs=TOL)
    assert row["correction"] == "none" and not row["sphericity_violated"]
    assert row["ng2"] == pytest.approx(direct["ng2"].iloc[0], abs=TOL)


def test_contrasts_equal_paired_t_tests(violated):
    levels = [0, 10, 30, 60]
    data = long_table(violated, levels)
    _, d, _ = rm_anova(data, "y", "level", "subject", levels, analysis="t")
    simple = contrasts(d, "y", "level", "subject", levels, "simple", 0, analysis="t")
    rep = contrasts(d, "y", "level", "subject", levels, "repeated", analysis="t")
    assert list(simple["contrast"]) == ["10 vs 0", "30 vs 0", "60 vs 0"]
    assert list(rep["contrast"]) == ["10 vs 0", "30 vs 10", "60 vs 30"]
    for j, (i_lv, i_ref) in enumerate([(1, 0), (2, 0), (3, 0)]):
        direct = pg.ttest(violated[:, i_lv], violated[:, i_ref], paired=True)
        scipy_t = sps.ttest_rel(violated[:, i_lv], violated[:, i_ref])
        assert simple["t"].iloc[j] == pytest.approx(direct["T"].iloc[0], abs=TOL)
        assert simple["p"].iloc[j] == pytest.approx(scipy_t.pvalue, abs=TOL)
        assert simple["F"].iloc[j] == pytest.approx(scipy_t.statistic ** 2, abs=1e-9)
    scipy_t = sps.ttest_rel(violated[:, 3], violated[:, 2])
    assert rep["p"].iloc[2] == pytest.approx(scipy_t.pvalue, abs=TOL)


def test_anova_subject_missing_a_level_is_excluded_and_reported(violated):
    levels = [1, 2, 3, 4]
    data = long_table(violated, levels)
    data = data[~((data["subject"] == "S03") & (data["level"] == 2))]
    row, d, excluded = rm_anova(data, "y", "level", "subject", levels, analysis="t")
    assert row["status"] == "ok"
    assert row["n_subjects"] == 11 and row["n_excluded"] == 1
    assert [e["subject"] for e in excluded] == ["S03"]
    assert excluded[0]["missing_levels"] == "2"
    assert "S03" in row["excluded_subjects"]
    direct = pg.rm_anova(data=long_table(np.delete(violated, 3, axis=0), levels), dv="y",
                         within="level", subject="subject", correction=True)
    assert row["F"] == pytest.approx(direct["F"].iloc[0], abs=TOL)


def test_anova_with_too_few_complete_subjects_is_a_reported_outcome():
    data = pd.DataFrame({"subject": ["S1", "S1", "S2"], "level": [0, 10, 0], "y": [1.0, 2.0, 3.0]})
    row, _, excluded = rm_anova(data, "y", "level", "subject", [0, 10], analysis="t")
    assert row["status"] == "not estimable" and "1 subject" in row["reason"]
    assert excluded[0]["subject"] == "S2"
    assert math.isnan(row["F"])


def test_fewer_subjects_than_levels_uses_the_correction():
    rng = np.random.default_rng(2)
    y = rng.normal(0, 1, (3, 6)) + np.arange(6)
    data = long_table(y, list(range(6)))
    row, _, _ = rm_anova(data, "y", "level", "subject", list(range(6)), analysis="t")
    assert not row["sphericity_testable"] and math.isnan(row["mauchly_p"])
    assert row["p"] == row["p_gg"] and row["correction"] == "Greenhouse–Geisser"
    assert row["mauchly_status"].startswith("not estimable: 3 subjects for 6 levels")


# ---------------------------------------------------------------------------------------------
# Stepwise regression


def _iso_data(rng, n=60, noise=0.5, effect=True):
    angle = rng.choice([15.0, 30, 45, 60, 75, 90], n) + rng.normal(0, 0.5, n)
    max_t = rng.uniform(10, 23, n)
    y = (20 + 0.25 * angle - 0.002 * angle**2 if effect else np.full(n, 20.0)) + \
        rng.normal(0, noise, n)
    return pd.DataFrame({"y": y, "knee_angle_deg": angle, "knee_angle_sq": angle**2,
                         "max_torque_nm": max_t})


def test_stepwise_parity_and_order():
    rng = np.random.default_rng(11)
    d = _iso_data(rng)
    steps, model = forward_stepwise(d, "y", form="thesis")
    preds = ["knee_angle_deg", "knee_angle_sq", "max_torque_nm"]
    r = {p: abs(np.corrcoef(d[p], d["y"])[0, 1]) for p in preds}
    assert list(steps["predictor"]) [:2] == sorted(preds, key=lambda p: -r[p])[:2]
    entered = list(steps.loc[steps["entered"], "predictor"])
    assert entered and "max_torque_nm" not in entered
    direct = sm.OLS(d["y"], sm.add_constant(d[entered])).fit()
    assert np.allclose(model["coef"].to_numpy(), direct.params.to_numpy(), atol=TOL, rtol=0)
    assert np.allclose(model["se"].to_numpy(), direct.bse.to_numpy(), atol=TOL, rtol=0)
    assert np.allclose(model["p"].to_numpy(), direct.pvalues.to_numpy(), atol=TOL, rtol=0)
    assert model["r2"].iloc[0] == pytest.approx(direct.rsquared, abs=TOL)
    # every step's p equals the OLS of the predictors entered so far plus the candidate
    for i, st in steps.iterrows():
        cand = entered[:i] + [st["predictor"]] if st["predictor"] not in entered[:i] else entered[:i + 1]
        fit = sm.OLS(d["y"], sm.add_constant(d[cand])).fit()
        assert st["p"] == pytest.approx(fit.pvalues[st["predictor"]], abs=TOL)


def test_stepwise_with_no_significant_predictor():
    rng = np.random.default_rng(6)
    d = _iso_data(rng, n=40, effect=False)
    steps, model = forward_stepwise(d, "y", entry_p=0.05, form="thesis")
    assert steps["p"].iloc[0] >= 0.05 and not steps["entered"].any()
    assert len(steps) == 1 and "stepping stops" in steps["note"].iloc[0]
    assert model["status"].iloc[0].startswith("no predictor entered")
    assert list(model["term"]) == ["const"]
    assert model["coef"].iloc[0] == pytest.approx(d["y"].mean(), abs=1e-12)   # intercept = mean
    assert model["r2"].iloc[0] == 0.0


def _clustered_iso_data(rng, n_subjects=6):
    """Six trials per subject at the six knee angles, each subject with its own level."""
    rows = []
    for s_ in range(n_subjects):
        level = rng.normal(0, 3)
        for angle in (15.0, 30, 45, 60, 75, 90):
            rows.append({"subject": f"S{s_}", "knee_angle_deg": angle, "knee_angle_sq": angle**2,
                         "max_torque_nm": rng.uniform(10, 23),
                         "y": 20 + level + 0.1 * angle + rng.normal(0, 0.5)})
    return pd.DataFrame(rows)


def test_stepwise_subject_form_is_cluster_robust_over_subjects():
    d = _clustered_iso_data(np.random.default_rng(3))
    steps, model = forward_stepwise(d, "y")                 # the default form
    assert set(model["form"]) == {"subject"} and set(model["unit"]) == {"subject"}
    assert set(model["n_units"]) == {6} and set(model["df"]) == {5.0}
    assert list(model["term"]) == ["const", "knee_angle_deg"]
    # CR1 sandwich by hand: (X'X)^-1 (sum_g X_g'e_g e_g'X_g) (X'X)^-1 · G/(G-1) · (N-1)/(N-K)
    X = np.column_stack([np.ones(len(d)), d["knee_angle_deg"]])
    y = d["y"].to_numpy()
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    e = y - X @ beta
    bread = np.linalg.inv(X.T @ X)
    meat = sum(np.outer(X[g].T @ e[g], X[g].T @ e[g])
               for g in (d["subject"] == s_ for s_ in d["subject"].unique()))
    G, N, K = 6, len(d), 2
    V = bread @ meat @ bread * G / (G - 1) * (N - 1) / (N - K)
    se = np.sqrt(np.diag(V))
    assert model["coef"].to_numpy() == pytest.approx(beta, abs=1e-10)
    assert model["se"].to_numpy() == pytest.approx(se, rel=1e-10)
    t = beta / se
    assert model["p"].to_numpy() == pytest.approx(2 * sps.t.sf(np.abs(t), G - 1), rel=1e-8)
    # the thesis form on the same data counts 36 trials
    _, thesis = forward_stepwise(d, "y", form="thesis")
    assert set(thesis["unit"]) == {"trial"} and set(thesis["df"]) == {34.0}
    assert thesis["reason"].str.contains("as in the thesis").all()


def test_stepwise_subject_form_with_two_subjects_is_not_estimable():
    d = _clustered_iso_data(np.random.default_rng(4), n_subjects=2)
    steps, model = forward_stepwise(d, "y")
    assert steps.empty and len(model) == 1
    row = model.iloc[0]
    assert row["status"] == "not estimable" and "2 subject(s)" in row["reason"]
    assert math.isnan(row["p"]) and math.isnan(row["coef"])


# ---------------------------------------------------------------------------------------------
# Peak firing angles


def _sweep_frame(angles, power, trial, group="S1/cycling2", subject="S1"):
    return pd.DataFrame({"angle_deg": angles, "power_w": power, "trial": trial, "group": group,
                         "subject": subject, "session": group.split("/")[-1]})


def test_peak_exact_for_noise_free_data_and_unwrapping():
    # multiplicative model, true peak at 355° (onset near TDC: angles 330°–20°)
    frames = []
    rng = np.random.default_rng(0)
    for s, (c, d) in enumerate([(3.0, -0.004), (5.0, -0.002), (4.0, -0.003)]):
        off = rng.permutation(np.arange(-25, 26, 5))
        x = (355 + off) % 360
        u = unwrap_deg(x, 355.0)[0]
        t = 10 + np.arange(x.size)      # the day's trial numbers; the model counts from the first
        p = (c - 0.002 * (u - 355) ** 2) * np.exp(d * (t - t[0]))
        frames.append(_sweep_frame(x, p, t, f"S{s}/cycling2", f"S{s}"))
    f = pd.concat(frames, ignore_index=True)
    row, terms, points = peak_regression(f, muscle="hamstrings", sweep="onset")
    assert row["status"] == "peak"
    assert row["peak_mod360_deg"] == pytest.approx(355.0, abs=1e-6)
    assert row["b"] == pytest.approx(-0.002, rel=1e-6)
    assert sorted(t["d_per_trial"] for t in terms) == pytest.approx([-0.004, -0.003, -0.002], abs=1e-7)
    assert np.allclose(points["fitted_w"], points["power_w"], atol=1e-7)


def test_peak_fit_parity_with_ols_when_linear():
    """With no fatigue constants (every subject-day below min_trials_for_fatigue) Eq. 4.4.4.3
    is linear: a, b and their covariance must equal statsmodels OLS with subject-day dummies."""
    rng = np.random.default_rng(8)
    frames = []
    for s in range(4):
        x = 240 + rng.uniform(-25, 25, 8)
        p = 2.0 + s + 0.8 * (x - 240) / 10 - 0.3 * ((x - 240) / 10) ** 2 + rng.normal(0, 0.1, 8)
        frames.append(_sweep_frame(x, p, np.arange(8) + 1.0, f"S{s}/d", f"S{s}"))
    f = pd.concat(frames, ignore_index=True)
    fit = fit_eq_4443(f["angle_deg"], f["power_w"], f["trial"], f["group"],
                      form="multiplicative", min_trials_for_fatigue=1000)
    X = pd.get_dummies(f["group"], dtype=float)
    X["x"], X["x2"] = f["angle_deg"], f["angle_deg"] ** 2
    ols = sm.OLS(f["power_w"], X).fit()
    assert fit["a"] == pytest.approx(ols.params["x"], rel=1e-8)
    assert fit["b"] == pytest.approx(ols.params["x2"], rel=1e-8)
    cov = ols.cov_params().loc[["x", "x2"], ["x", "x2"]].to_numpy()
    assert np.allclose(fit["cov_ab"], cov, rtol=1e-6, atol=0)
    # pooled over 4 subjects: the interval's covariance is cluster-robust by subject (CR1) with
    # G − 1 = 3 degrees of freedom — statsmodels' OLS cov_type="cluster" on the same design
    row, _, _ = peak_regression(f, muscle="quadriceps", sweep="onset", min_trials_for_fatigue=1000)
    clustered = sm.OLS(f["power_w"], X).fit(cov_type="cluster", use_t=True,
                                            cov_kwds={"groups": pd.factorize(f["subject"])[0]})
    cov = clustered.cov_params().loc[["x", "x2"], ["x", "x2"]].to_numpy()
    a, b = ols.params["x"], ols.params["x2"]
    g = np.array([-1 / (2 * b), a / (2 * b * b)])
    assert row["unit"] == "subject" and row["n_units"] == 4 and row["df_inference"] == 3
    assert row["peak_deg"] == pytest.approx(-a / (2 * b), rel=1e-9)
    assert row["se_delta_deg"] == pytest.approx(math.sqrt(g @ cov @ g), rel=1e-6)
    # the thesis's error terms (Eq. 4.4.4.5–4.4.4.6) ignore the a–b covariance
    assert row["error_a_deg"] == pytest.approx(abs(g[0]) * math.sqrt(cov[0, 0]), rel=1e-6)
    assert row["error_b_deg"] == pytest.approx(abs(g[1]) * math.sqrt(cov[1, 1]), rel=1e-6)
    assert row["error_a_deg"] > 5 * row["se_delta_deg"]
    t = sps.t.ppf(0.975, 3)
    assert row["ci_high_deg"] - row["peak_deg"] == pytest.approx(t * row["se_delta_deg"], rel=1e-9)
    # two subjects: the interval is not estimable (G − 1 = 1), the peak itself is still reported
    two = f[f["subject"].isin(["S0", "S1"])]
    row2, _, _ = peak_regression(two, muscle="quadriceps", sweep="onset",
                                 min_trials_for_fatigue=1000)
    assert np.isfinite(row2["peak_deg"]) and row2["interval_status"].startswith("not estimable")
    assert math.isnan(row2["ci_low_deg"]) and math.isnan(row2["se_delta_deg"])


def test_firing_angle_fit_with_no_maximum_is_reported():
    x = np.arange(200.0, 260.0, 5.0)
    p = 3.0 + 0.002 * (x - 230) ** 2                   # convex: a minimum, no maximum
    f = _sweep_frame(x, p, np.arange(x.size) + 1.0)
    row, _, _ = peak_regression(f, muscle="gluteals", sweep="onset")
    assert row["status"] == "no maximum" and row["b"] > 0
    assert math.isnan(row["peak_deg"]) and math.isnan(row["ci_low_deg"])
    assert "no maximum" in row["message"]
    # through the stage: a warn QA row, no exception
    trials = pd.DataFrame({"trial_id": [f"S1/cycling2/{i}" for i in range(x.size)],
                           "subject": "S1", "session": "cycling2", "trial": np.arange(x.size) + 1,
                           "active": 1, "muscle": "gluteals", "sweep": "onset", "included": True,
                           "stim_on_deg": x, "stim_off_deg": 90.0, "mean_power_w": p})
    out = compute({"cycling_trials": trials}, StatsSettings(bootstrap_resamples=0))
    pooled = out["stats_peak_angles"].query("scope == 'pooled'")
    assert list(pooled["status"]) == ["no maximum"]
    assert ((out["qa"]["check"] == "peak_angle") & (out["qa"]["status"] == "warn")).any()


def test_too_few_trials_is_not_estimable():
    f = _sweep_frame([200.0, 210.0], [1.0, 2.0], [1.0, 2.0])
    row, _, _ = peak_regression(f, muscle="quadriceps", sweep="offset")
    assert row["status"] == "not estimable" and "distinct angle" in row["message"]


# ---------------------------------------------------------------------------------------------
# Agreement, the stage, stats.json


def _model_tables():
    rng = np.random.default_rng(1)
    ang = np.arange(0, 360, 2.0)
    rows = []
    for k in range(4):
        meas = 3 * np.sin(np.deg2rad(ang + 10 * k)) + rng.normal(0, 0.2, ang.size)
        rows.append(pd.DataFrame({
            "trial_id": f"S{k % 2 + 1}/cycling2/{k}", "subject": f"S{k % 2 + 1}",
            "session": "cycling2", "trial": k, "muscle": "quadriceps", "onset_deg": 300.0,
            "offset_deg": 20.0 + 10 * (k // 2), "angle_deg": ang, "measured_torque_nm": meas,
            "literature_torque_nm": 2.5 * np.sin(np.deg2rad(ang)),
            "fitted_torque_nm": 3 * np.sin(np.deg2rad(ang + 5 * k))}))
    return pd.concat(rows, ignore_index=True)


def test_agreement_r_rms_and_paired_tests():
    prof = _model_tables()
    long, why = agr.modelled_profiles({"model_cycling_profiles": prof})
    assert why == ""
    a = agr.agreement(long)
    one = prof[prof["trial_id"] == "S1/cycling2/0"]
    r = np.corrcoef(one["measured_torque_nm"], one["literature_torque_nm"])[0, 1]
    rms = np.sqrt(np.mean((one["literature_torque_nm"] - one["measured_torque_nm"]) ** 2))
    got = a[(a["trial_id"] == "S1/cycling2/0") & (a["variant"] == "literature")].iloc[0]
    assert got["pearson_r"] == pytest.approx(r, abs=TOL)
    assert got["rms_nm"] == pytest.approx(rms, abs=TOL)
    assert got["n_bins"] == 180
    tests = agr.variant_tests(long)
    # the test is over subjects: each subject's mean squared difference under each variant
    row = tests[tests["muscle"] == "all"].iloc[0]
    assert row["unit"] == "subject" and row["n_units"] == 2 and row["n_trials"] == 4
    sq = prof.assign(f=(prof["fitted_torque_nm"] - prof["measured_torque_nm"]) ** 2,
                     l=(prof["literature_torque_nm"] - prof["measured_torque_nm"]) ** 2)
    per_subject = sq.groupby("subject")[["f", "l"]].mean()
    assert row["mean_sq_a"] == pytest.approx(per_subject["f"].mean(), abs=TOL)
    assert row["mean_sq_b"] == pytest.approx(per_subject["l"].mean(), abs=TOL)
    # two subjects leave one degree of freedom: not estimable, with no t or p
    assert row["status"] == "not estimable" and "2 subject(s)" in row["reason"]
    assert math.isnan(row["t"]) and math.isnan(row["p"])
    assert "pearson_p" not in a.columns                   # bins are not units: no p per trial


def test_stage_without_model_tables_skips_agreement_with_reason():
    out = compute({}, StatsSettings(bootstrap_resamples=0))
    assert out["stats_agreement"].empty
    qa = out["qa"]
    assert (qa["check"] == "agreement_input").any()
    assert "no modelled crank-torque profiles" in qa.loc[qa["check"] == "agreement_input",
                                                         "message"].iloc[0]
    json.dumps(stats_json(out))


def test_stage_end_to_end_on_small_tables(violated):
    velocities = [0.0, 10, 30, 60, 90, 120, 240]
    rng = np.random.default_rng(9)
    n = 8
    iso = []
    for s in range(n):
        for j, v in enumerate(velocities):
            iso.append({"subject": f"S{s}", "velocity_dps": v, "net_torque_nm": 15 - 0.04 * v
                        + rng.normal(0, 1), "passive_torque_nm": np.nan if v == 0 else
                        -0.2 - 0.008 * v + rng.normal(0, 0.05)})
    iso = pd.DataFrame(iso)
    iso = iso[~((iso["subject"] == "S7") & (iso["velocity_dps"] == 120))]   # a missing cell
    out = compute({"biodex_isokinetic": iso, "model_cycling_profiles": _model_tables()},
                  StatsSettings(bootstrap_resamples=0))
    an = out["stats_anova"].set_index("analysis")
    assert an.loc["active_torque_velocity", "n_levels"] == 7
    assert an.loc["passive_torque_velocity", "n_levels"] == 6
    assert an.loc["active_torque_velocity", "n_subjects"] == 7
    assert (out["stats_exclusions"]["subject"] == "S7").all()
    con = out["stats_contrasts"]
    assert set(con.loc[con["analysis"] == "active_torque_velocity", "reference"]) == {"0"}
    assert set(con.loc[con["analysis"] == "passive_torque_velocity", "reference"]) == {"10"}
    d = iso[iso["subject"] != "S7"]
    direct = pg.rm_anova(data=d, dv="net_torque_nm", within="velocity_dps", subject="subject",
                         correction=True)
    assert an.loc["active_torque_velocity", "F"] == pytest.approx(direct["F"].iloc[0], abs=TOL)
    assert len(out["stats_agreement"]) == 8
    blob = json.dumps(stats_json(out))
    assert "active_torque_velocity" in blob


def test_nmes_stats_command_rewrites_tables(tmp_path):
    from click.testing import CliRunner

    from pipeline.stats.commands import stats
    from pipeline.tables import read_table, write_table

    from pathlib import Path

    study_dir = Path(__file__).resolve().parents[1] / "raw" / "example"   # the bundled study
    if not (study_dir / "study.toml").is_file():
        pytest.skip("the bundled example study is not here")
    processed = tmp_path / "processed" / "example"
    processed.mkdir(parents=True)
    write_table(processed, "inventory", pd.DataFrame({"trial_id": []}))
    x = np.arange(200.0, 260.0, 5.0)
    trials = pd.DataFrame({"trial_id": [f"S1/cycling2/{i}" for i in range(x.size)],
                           "subject": "S1", "session": "cycling2", "trial": np.arange(x.size) + 1,
                           "active": 1, "muscle": "quadriceps", "sweep": "onset", "included": True,
                           "stim_on_deg": x, "stim_off_deg": 90.0,
                           "mean_power_w": 5 - 0.001 * (x - 231) ** 2})
    write_table(processed, "cycling_trials", trials)
    res = CliRunner().invoke(stats, [str(study_dir), "--processed", str(tmp_path / "processed")])
    assert res.exit_code == 0, res.output
    peaks = read_table(processed, "stats_peak_angles")
    pooled = peaks[peaks["scope"] == "pooled"].iloc[0]
    assert pooled["peak_deg"] == pytest.approx(231.0, abs=1e-6)
    assert (processed / "stats.json").is_file()
    assert (read_table(processed, "qa")["stage"] == "stats").any()
