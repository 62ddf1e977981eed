"""Issue 10: every test is over independent units, and what the data cannot support is "not
estimable" — with planted data whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from pipeline.stats import agreement as agr
from pipeline.stats.anova import contrasts, rm_anova
from pipeline.inference import apa_p, f_report, t_report
from pipeline.stats.settings import StatsSettings
from pipeline.stats.stage import compute

#: units a test may be computed over; a trial only nested in its subject (within one subject-day,
#: or the thesis's labelled trial-level form)
FORBIDDEN_UNITS = ("bin", "sample", "revolution", "point", "curve point")


def _profiles(n_subjects: int, trials: int, rng) -> pd.DataFrame:
    """Modelled crank-torque profiles where variant ``a`` beats ``b`` in every bin of half the
    subjects and loses in every bin of the other half, by a subject-specific amount: thousands of
    bins agree within a subject, but the subjects disagree."""
    ang = np.arange(0, 360, 2.0)
    rows = []
    for s in range(n_subjects):
        shift = (0.6 if s % 2 == 0 else -0.5) * (1 + 0.2 * s)
        for k in range(trials):
            meas = 3 * np.sin(np.deg2rad(ang)) + rng.normal(0, 0.05, ang.size)
            base = meas + 1.0
            rows.append(pd.DataFrame({
                "trial_id": f"S{s}/cycling2/{k}", "subject": f"S{s}", "session": "cycling2",
                "trial": k, "muscle": "quadriceps", "onset_deg": 300.0, "offset_deg": 20.0,
                "angle_deg": ang, "measured_torque_nm": meas,
                "a_torque_nm": base + shift * (1 + rng.normal(0, 0.01, ang.size)),
                "b_torque_nm": base}))
    return pd.concat(rows, ignore_index=True)


def test_bin_level_significance_is_not_reported_only_the_subject_level_test():
    prof = _profiles(6, 4, np.random.default_rng(5))
    sq_a = (prof["a_torque_nm"] - prof["measured_torque_nm"]) ** 2
    sq_b = (prof["b_torque_nm"] - prof["measured_torque_nm"]) ** 2
    # what the paper's per-point test would say: 4,320 "independent" bins
    assert sps.ttest_rel(sq_a, sq_b).pvalue < 1e-10
    long, _ = agr.modelled_profiles({"model_cycling_profiles": prof})
    tests = agr.variant_tests(long)
    assert set(tests["unit"]) == {"subject"}
    row = tests[tests["muscle"] == "all"].iloc[0]
    assert row["n_units"] == 6 and row["df"] == 5
    per_subject = pd.DataFrame({"s": prof["subject"], "a": sq_a, "b": sq_b}).groupby("s").mean()
    assert row["p"] == pytest.approx(sps.ttest_rel(per_subject["a"], per_subject["b"]).pvalue,
                                     rel=1e-9)
    assert row["p"] > 0.05 and not row["significant"]
    assert "df" in tests and (tests["df"].dropna() <= tests["n_units"] - 1).all()


def test_zero_variance_contrast_is_not_estimable():
    # every subject's value rises by exactly 1 ms from 0 to 1 min, up to floating-point noise:
    # the pattern that gave t = 8.8e8 on the example
    base = np.array([40.0, 52.0, 47.0, 61.0])
    x0 = base / 3.0 * 3.0
    x1 = (base + 1.0) + np.array([0.0, 7e-15, -7e-15, 1.4e-14])
    data = pd.DataFrame({"subject": [f"S{i}" for i in range(4)] * 2,
                         "time": ["0 min"] * 4 + ["1 min"] * 4, "y": np.r_[x0, x1]})
    row, d, _ = rm_anova(data, "y", "time", "subject", ["0 min", "1 min"], analysis="fatigue")
    assert row["status"] == "not estimable" and "rounding noise" in row["reason"]
    assert math.isnan(row["F"]) and math.isnan(row["p"])
    con = contrasts(d, "y", "time", "subject", ["0 min", "1 min"], "repeated",
                    analysis="fatigue")
    c = con.iloc[0]
    assert c["status"] == "not estimable" and "same for every subject" in c["reason"]
    assert math.isnan(c["t"]) and math.isnan(c["p"])
    assert c["mean_difference"] == pytest.approx(1.0, abs=1e-12)   # the effect itself is kept


def test_two_subjects_mauchly_and_contrasts_are_not_estimable():
    rng = np.random.default_rng(3)
    levels = [0, 10, 30, 60]
    data = pd.DataFrame([(f"S{s}", v, 20 - 0.05 * v + rng.normal(0, 1)) for s in range(2)
                         for v in levels], columns=["subject", "v", "y"])
    row, d, _ = rm_anova(data, "y", "v", "subject", levels, analysis="t")
    assert row["mauchly_status"].startswith("not estimable: 2 subjects for 4 levels")
    assert math.isnan(row["mauchly_w"]) and math.isnan(row["mauchly_p"])
    assert row["unit"] == "subject" and row["n_units"] == 2
    con = contrasts(d, "y", "v", "subject", levels, "simple", 0, analysis="t")
    assert (con["status"] == "not estimable").all() and con["p"].isna().all()
    assert con["reason"].str.contains("2 complete subject").all()
    # two subjects × two levels: one residual degree of freedom
    two = data[data["v"].isin([0, 10])]
    row2, _, _ = rm_anova(two, "y", "v", "subject", [0, 10], analysis="t")
    assert row2["status"] == "not estimable" and "1 residual degree" in row2["reason"]


def test_apa_strings():
    assert apa_p(0.0004) == "p < .001" and apa_p(0.0312) == "p = .031" and apa_p(1.0) == "p = 1.000"
    text = f_report(12.3149, 1.5512, 6.2048, 0.0042, correction="Greenhouse–Geisser", eps=0.517,
                    effects={"partial η²": 0.7512}, n=5)
    assert text == ("F(1.55, 6.20) = 12.31, p = .004, ε = 0.52 (Greenhouse–Geisser), "
                    "partial η² = 0.75, n = 5 subjects")
    assert f_report(4.2, 3.0, 12.0, 0.03) == "F(3, 12) = 4.20, p = .030"
    assert t_report(3.1, 4.0, 0.036, p_holm=0.072, d=1.391, n=5) == \
        "t(4) = 3.10, p = .036 (Holm: p = .072), Cohen's d_av = 1.39, n = 5 subjects"


def _study_tables(n_subjects: int, rng) -> dict:
    """Biodex and model tables of ``n_subjects`` with known effects (velocity lowers torque)."""
    iso, fat, con = [], [], []
    for s in range(n_subjects):
        level = rng.normal(0, 2)
        for v in (0.0, 10, 30, 60, 90, 120, 240):
            iso.append({"subject": f"S{s}", "velocity_dps": v,
                        "net_torque_nm": 15 + level - 0.04 * v + rng.normal(0, 0.5),
                        "passive_torque_nm": np.nan if v == 0 else -0.2 - 0.008 * v
                        + rng.normal(0, 0.05)})
        for i, point in enumerate(("first 60° test", "0 min", "1 min", "2 min")):
            fat.append({"subject": f"S{s}", "point": i, "fatigue_point": point,
                        "net_torque_nm": 15 + level - i + rng.normal(0, 0.3),
                        "rise_delay_ms": 40 + rng.normal(0, 2)})
        for trial, angle in enumerate((15.0, 30, 45, 60, 75, 90), start=1):
            con.append({"subject": f"S{s}", "session": "isometric", "trial": trial,
                        "included": True, "velocity_dps": 0.0, "knee_angle_deg": angle,
                        "max_torque_nm": 20 + level,
                        "net_torque_nm": 10 + level + 0.2 * angle - 0.002 * angle**2
                        + rng.normal(0, 0.3), "rise_delay_ms": 40 + rng.normal(0, 1)})
    return {"biodex_isokinetic": pd.DataFrame(iso), "biodex_fatigue": pd.DataFrame(fat),
            "biodex_contractions": pd.DataFrame(con),
            "model_cycling_profiles": _profiles(n_subjects, 2, rng)}


def assert_tests_on_independent_units(tables: dict) -> int:
    """Every table with a p carries unit and n_units; every finite p is over subjects (or a trial
    nested in its subject, or the thesis's labelled form) and has no more residual degrees of
    freedom than its units allow. Returns how many p values were checked."""
    checked = 0
    for name, t in tables.items():
        if t is None or not len(t) or not any(c == "p" or c.startswith("p_") for c in t.columns):
            continue
        assert {"unit", "n_units"} <= set(t.columns), f"{name} has a p but no unit/n_units"
        p_cols = [c for c in t.columns if c == "p" or c.startswith("p_")]
        has_p = t[p_cols].apply(pd.to_numeric, errors="coerce").notna().any(axis=1)
        for _, r in t[has_p].iterrows():
            checked += 1
            unit = str(r["unit"])
            assert not any(unit.startswith(u) for u in FORBIDDEN_UNITS), (name, unit)
            if unit.startswith("trial"):
                thesis = str(r.get("form", "")) == "thesis"
                assert thesis or "within" in unit, f"{name}: trials outside their subject"
                continue
            assert unit == "subject", (name, unit)
            n = int(r["n_units"])
            assert n - 1 >= 2, f"{name}: a p from {n} subjects"
            for df_col in ("df", "df_resid", "df_inference"):
                if df_col in t.columns and pd.notna(r.get(df_col)):
                    assert float(r[df_col]) <= n - 1 + 1e-9, (name, df_col, r[df_col], n)
            if "df2" in t.columns and pd.notna(r.get("df2")):
                assert float(r["df2"]) <= (n - 1) * (int(r["n_levels"]) - 1) + 1e-9
                used = r["df2_gg"] if r["correction"] != "none" else r["df2"]
                assert float(used) >= 2 - 1e-9, f"{name}: a p on {used} residual df"
    return checked


@pytest.mark.parametrize("n_subjects", [2, 6])
def test_stage_tables_test_only_independent_units(n_subjects):
    out = compute(_study_tables(n_subjects, np.random.default_rng(n_subjects)),
                  StatsSettings(bootstrap_resamples=0))
    checked = assert_tests_on_independent_units(out)
    an = out["stats_anova"].set_index(["analysis", "dv"])
    if n_subjects == 2:
        # with 2 subjects no test is estimable: contrasts and the regressions over subjects have
        # 1 df; the ANOVAs' Greenhouse–Geisser ε is its lower bound 1/(k − 1), leaving 1 df
        assert out["stats_anova"]["p"].isna().all()
        assert out["stats_anova"]["reason"].str.contains("degree").all()
        assert out["stats_contrasts"]["p"].isna().all()
        sub = out["stats_regression"][out["stats_regression"]["form"] == "subject"]
        assert (sub["status"] == "not estimable").all() and sub["p"].isna().all()
        assert out["stats_agreement_tests"]["p"].isna().all()
    else:
        assert checked > 20
        row = an.loc[("active_torque_velocity", "net_torque_nm")]
        assert row["status"] == "ok" and row["p"] < 0.001 and row["report"].startswith("F(")
        assert "partial η²" in row["report"] and "n = 6 subjects" in row["report"]
        con = out["stats_contrasts"]
        ok = con[con["status"] == "ok"]
        assert len(ok) and ok["report"].str.contains("Holm: p ").all()
        reg = out["stats_regression"]
        assert set(reg["form"]) == {"subject", "thesis"}
        assert (reg.loc[reg["form"] == "subject", "n_units"] == 6).all()
        assert (reg.loc[reg["form"] == "thesis", "n_units"] == 36).all()


def test_processed_study_tables_test_only_independent_units(simulated_processed):
    """Over every table ``nmes run`` wrote (statistics and model stages alike)."""
    from pipeline.tables import read_table

    names = sorted(p.stem for p in simulated_processed.glob("*.parquet"))
    tables = {n: read_table(simulated_processed, n) for n in names}
    assert_tests_on_independent_units(tables)


def test_a_subject_without_a_fitted_profile_is_absent_from_every_statistic():
    """The model stage leaves a subject whose fit failed without a fitted profile (NaN): the
    statistics neither list it under that variant nor count it in a test."""
    prof = _profiles(5, 2, np.random.default_rng(8))
    failed = prof["subject"] == "S3"
    prof.loc[failed, "a_torque_nm"] = np.nan
    out = compute({"model_cycling_profiles": prof}, StatsSettings(bootstrap_resamples=0))
    agree = out["stats_agreement"]
    assert not ((agree["subject"] == "S3") & (agree["variant"] == "a")).any()
    assert ((agree["subject"] == "S3") & (agree["variant"] == "b")).any()
    row = out["stats_agreement_tests"].query("muscle == 'all'").iloc[0]
    assert row["n_units"] == 4 and row["df"] == 3


def test_two_subjects_three_levels_is_not_estimable_not_a_crash():
    # (2 − 1)(3 − 1) = 2 residual df before correction, but the correction leaves 1 (and
    # pingouin's Mauchly test divides by zero there)
    data = pd.DataFrame([(f"S{s}", v, 10.0 + s + 0.3 * v + 0.1 * s * v) for s in range(2)
                         for v in (0, 1, 2)], columns=["subject", "v", "y"])
    row, _, _ = rm_anova(data, "y", "v", "subject", [0, 1, 2], analysis="t")
    assert row["status"] == "not estimable" and "1 residual degree" in row["reason"]
    assert math.isnan(row["p"])


def test_a_regression_that_fits_exactly_is_not_estimable():
    from pipeline.stats.regression import forward_stepwise

    rows = [{"subject": f"S{s}", "knee_angle_deg": a, "knee_angle_sq": a * a,
             "max_torque_nm": 10.0 + s + 0.01 * a, "y": 3 + 0.5 * a}
            for s in range(4) for a in (15.0, 30, 45, 60, 75, 90)]
    for form in ("subject", "thesis"):
        steps, model = forward_stepwise(pd.DataFrame(rows), "y", form=form)
        assert (model["status"] == "not estimable").all() and model["p"].isna().all()
        assert "exactly" in model["reason"].iloc[0]


def test_contrast_effect_size_is_signed_d_av():
    x = np.array([10.0, 12.0, 11.5, 13.0, 12.2])
    y = x - np.array([1.0, 1.4, 0.7, 1.2, 0.9])            # every subject lower at "b"
    data = pd.DataFrame({"subject": [f"S{i}" for i in range(5)] * 2,
                         "lv": ["a"] * 5 + ["b"] * 5, "y": np.r_[x, y]})
    con = contrasts(data, "y", "lv", "subject", ["a", "b"], "repeated", analysis="t").iloc[0]
    d_av = (y.mean() - x.mean()) / math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    assert con["mean_difference"] < 0 and con["cohen_d"] == pytest.approx(d_av, rel=1e-9)
    assert f"Cohen's d_av = {d_av:.2f}" in con["report"]
