"""The Biodex stage on a freshly simulated study (fixed seed) against the simulator's truth."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.validation.biodex import match_contractions

KEYS = ["subject", "session", "trial"]


@pytest.fixture(scope="module")
def tables(simulated_processed):
    return {name: pd.read_parquet(simulated_processed / f"{name}.parquet")
            for name in ("biodex_contractions", "biodex_trials", "biodex_weight",
                         "biodex_isokinetic", "qa")}


@pytest.fixture(scope="module")
def truth(simulated_study):
    return {name: pd.read_parquet(simulated_study / "truth" / f"{name}.parquet")
            for name in ("biodex_contractions", "biodex_trials", "biodex_weight",
                         "biodex_calibration")}


@pytest.fixture(scope="module")
def isometric(tables, truth):
    paired = match_contractions(tables["biodex_contractions"], truth["biodex_contractions"])
    return paired[paired["velocity_dps"].fillna(0) == 0]


def test_rise_and_fall_delays(isometric):
    rise = isometric["rise_delay_ms"] - 1000 * (isometric["time_torque_on_s_true"]
                                                - isometric["stim_on_s_true"])
    fall = isometric["fall_delay_ms"] - 1000 * (isometric["time_torque_declined_s_true"]
                                                - isometric["stim_off_s_true"])
    for err in (rise.dropna().abs(), fall.dropna().abs()):
        assert len(err) > 50
        assert np.median(err) <= 1.0 + 1e-6
        assert np.percentile(err, 95) <= 2.0 + 1e-6  # whole samples, up to float round-off


def test_active_torque_within_0p1_nm(isometric, truth):
    cal = truth["biodex_calibration"]
    poor = set(map(tuple, cal.loc[cal["poor_calibration"], ["subject", "session"]].values))
    good = [(s, t) not in poor for s, t in zip(isometric["subject"], isometric["session"])]
    err = (isometric.loc[good, "active_torque_nm"]
           - isometric.loc[good, "active_torque_nm_true"]).abs()
    assert len(err) > 50 and err.max() <= 0.1


def test_weight_fit_recovers_a_and_b_within_2_percent(tables, truth):
    w = tables["biodex_weight"].merge(truth["biodex_weight"], on="subject", suffixes=("", "_t"))
    cal = truth["biodex_calibration"]
    poor = set(cal.loc[cal["poor_calibration"] & (cal["session"] == "isokinetic"), "subject"])
    # The pipeline itself flags the fits that come from a poorly calibrated session.
    assert set(w.loc[~w["calibration_ok"], "subject"]) == poor
    w = w[~w["subject"].isin(poor)]
    assert len(w) >= 1
    assert ((w["weight_a_nm"] / w["weight_a_nm_t"] - 1).abs() <= 0.02).all()
    assert ((w["weight_b_nm"] / w["weight_b_nm_t"] - 1).abs() <= 0.02).all()


def test_current_exclusions_are_exactly_the_pushed_trials(tables, truth):
    t = tables["biodex_trials"]
    found = set(map(tuple, t.loc[t["current_excluded"] & (t["active"] == 1), KEYS]
                    .astype({"trial": int}).values.tolist()))
    tt = truth["biodex_trials"]
    expected = set(map(tuple, tt.loc[(tt["active"] == 1) & tt["beyond_limit"], KEYS]
                       .values.tolist()))
    assert expected and found == expected
    qa = tables["qa"]
    failed = qa[(qa["check"] == "current_deviation") & (qa["status"] == "fail")]
    assert set(failed["trial_id"]) == {f"{s}/{x}/{n}" for s, x, n in expected}
    assert failed["message"].str.contains("deviates").all()


def test_late_contractions_excluded_with_reason(tables, truth):
    paired = match_contractions(tables["biodex_contractions"], truth["biodex_contractions"])
    dyn = paired[paired["velocity_dps"].fillna(0) > 0]
    late = ~(dyn["lead_ge_300ms"].astype(bool) & dyn["stim_on_through_window"].astype(bool))
    assert late.sum() >= 2 and (~late).sum() >= 2
    assert (~dyn.loc[late, "included"]).all()
    reasons = dyn.loc[late, "exclusion_reason"]
    assert reasons.str.contains("biodex.min_stim_lead_ms|not on through|deviates").all()
    own = dyn.loc[~late, "contraction_flags"]
    assert not own.str.contains("began").any()


def test_torque_spikes_found_exactly(tables, simulated_study):
    """The simulator's single-sample torque spikes (truth/biodex_spikes) are the ones replaced,
    each reported in QA."""
    spikes = pd.read_parquet(simulated_study / "truth" / "biodex_spikes.parquet")
    expected = spikes.groupby(KEYS).size()
    t = tables["biodex_trials"].astype({"trial": int}).set_index(KEYS)
    found = t.loc[t["torque_spikes"] > 0, "torque_spikes"]
    assert len(expected) > 0
    assert found.sort_index().to_dict() == expected.sort_index().to_dict()
    qa = tables["qa"]
    assert (qa["check"] == "spikes_torque").sum() == len(expected)
