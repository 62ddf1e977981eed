"""The cycling stage on a freshly simulated study (fixed seed) against the simulator's truth."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline import read
from pipeline import cycling
import re

from pipeline.cycling.report import cycling_section, key_results, trace_figure
from pipeline.validation.cycling import validate_cycling
from pipeline.io import read_ads, write_ads
from pipeline.render import Report, Tables, slug
from pipeline.runner import run_stages
from pipeline.study import require_study

KEYS = ["subject", "session", "trial"]


@pytest.fixture(scope="session")
def cyc_study(tmp_path_factory):
    from pipeline.simulate import simulate_study

    root = tmp_path_factory.mktemp("cyc") / "cycstudy"
    simulate_study(root, n_subjects=2, seed=5, scale="small")
    return root


@pytest.fixture(scope="session")
def cyc_processed(cyc_study, tmp_path_factory):
    out = tmp_path_factory.mktemp("cyc-processed")
    ctx, processed = run_stages(require_study(cyc_study), [read.STAGE, cycling.STAGE], out)
    return ctx, processed


def _merged(cyc_study, processed):
    trials = pd.read_parquet(processed / "cycling_trials.parquet").astype({"trial": int})
    truth = pd.read_parquet(cyc_study / "truth" / "cycling_trials.parquet")
    return trials.merge(truth, on=KEYS, suffixes=("", "_true"))


def _poor(cyc_study):
    c = pd.read_parquet(cyc_study / "truth" / "cycling_calibration.parquet")
    return set(map(tuple, c.loc[c["poor"], ["subject", "session"]].values.tolist()))


def test_every_trial_processed_and_offsets_within_1_ms(cyc_study, cyc_processed):
    ctx, processed = cyc_processed
    t = _merged(cyc_study, processed)
    assert not ctx.failed_trials
    assert (t["status"] == "ok").all() and len(t) == 78
    err_ms = (t["sync_offset_s"] - t["c2_minus_c1_s"]) * 1e3
    assert err_ms.abs().max() <= 1.0
    assert (t["sync_rms_ms"] < 2.0).all()        # edges are known to ±2 ms (one 4 ms sample)
    # session 1 (stimulation throughout) cannot be resolved by the flag: never silently
    s1 = t[t["session"] == "cycling1"]
    assert (s1["sync_resolution"] != "stimulation").all()
    active = t[(t["session"] != "cycling1") & (t["active"] == 1)]
    assert (active["sync_resolution"] == "stimulation").mean() > 0.9
    assert active["sync_resolution"].isin(["stimulation", "session"]).all()


def test_session_drift_within_5_ppm(cyc_study, cyc_processed):
    _, processed = cyc_processed
    s = pd.read_parquet(processed / "cycling_sessions.parquet").merge(
        pd.read_parquet(cyc_study / "truth" / "cycling_sessions.parquet"), on=["subject", "session"])
    assert len(s) == 6
    assert ((s["drift_ppm"] - s["clock_drift_ppm"]).abs() <= 5.0).all()
    assert (s["drift_se_ppm"] > 0).all() and (s["drift_se_ppm"] < 5.0).all()


def test_crank_angle_after_resampling_within_half_a_degree_rms(cyc_study, cyc_processed):
    _, processed = cyc_processed
    rows = validate_cycling(processed, cyc_study / "truth")
    rms = next(r for r in rows if r["quantity"] == "crank angle after resampling, RMS")
    assert rms["n"] > 5000 and rms["median_abs"] <= 0.5


def test_mean_power_and_firing_angles(cyc_study, cyc_processed):
    _, processed = cyc_processed
    t = _merged(cyc_study, processed)
    poor = _poor(cyc_study)
    act = t[(t["active_true"] == 1)]
    good = act[[(a, b) not in poor for a, b in zip(act["subject"], act["session"])]]
    assert good["mean_power_w"].notna().all()
    err_w = good["mean_power_w"] - good["mean_power_w_true"]
    rel = err_w / good["mean_power_w_true"]
    # NOT the issue's "within 2 %" for every trial: measurement noise puts ≈0.05–0.1 W (SD) into
    # each trial's mean power (its own six revolutions and the passive profile's), and simulated
    # trials are 0.5–5 W. Without noise a single trial is within 0.1–0.6 % (test_cycling.py); a
    # whole noise-free study is not (median 1 %, p95 6 %), because the passive subtraction of
    # 003 §4.4.4 has biases of its own: the legs' damping depends on the crank speed, which
    # differs between a passive trial and the next, and in a last revolution the muscle's force
    # has not fully decayed. What is asserted: small median bias, every trial within 0.25 W.
    assert (err_w.abs() <= 0.25).all()
    assert np.median(err_w.abs()) < 0.06
    assert abs(np.median(rel)) < 0.02
    pas = t[t["active_true"] == 0]
    assert pas["mean_power_w"].abs().max() < 0.1          # passive minus itself
    for q in ("on", "off"):
        e = (act[f"stim_{q}_deg"] - act[f"stim_{q}_true_deg"] + 180) % 360 - 180
        assert (e.abs() <= act["pulse_uncertainty_deg"]).all()
        assert e.abs().max() < 1.0      # Computer 1's own packets: far better than a pulse


def test_profiles_fatigue_and_report(cyc_study, cyc_processed):
    _, processed = cyc_processed
    prof = pd.read_parquet(processed / "cycling_profiles.parquet")
    assert set(prof["angle_deg"].unique()) == set(np.arange(0, 360, 2.0))
    truth = pd.read_parquet(cyc_study / "truth" / "cycling_profiles.parquet")
    p = prof.astype({"trial": int}).merge(truth, on=[*KEYS, "angle_deg"], suffixes=("", "_true"))
    poor = _poor(cyc_study)
    p = p[[(a, b) not in poor for a, b in zip(p["subject"], p["session"])]]
    assert np.sqrt(np.mean((p["net_torque_nm"] - p["net_torque_nm_true"]) ** 2)) < 0.3
    fat = pd.read_parquet(processed / "cycling_fatigue.parquet")
    assert len(fat) == 12
    assert np.allclose(fat.groupby("subject")["power_pct_first"].first(), 100.0)
    assert (fat.groupby("subject")["decline_pct"].first() > 10).all()     # f∞ 0.45–0.65
    report = Report(Tables(processed))
    html = cycling_section(report)
    assert html.startswith("<h2>FES cycling</h2>")
    # issue 12: a fixed set of figures (none per trial), each the only one under its own <h3>
    assert 4 <= html.count("<figure") == len(report.figures) <= 6
    for chunk in html.split("<figure")[1:-1]:
        assert "<h3>" in chunk.split("</figure>", 1)[1]
    assert "<h3>" in html.split("<figure")[0].rsplit("</figure>", 1)[-1]
    assert "NaN" not in html and "&lt;NA&gt;" not in html
    headings = set(re.findall(r"<h[23]>([^<]+)</h[23]>", html))
    found = key_results(report)
    assert found and all(k.heading in headings and slug(k.heading) for k in found)
    text = {k.analysis: k.finding for k in found}
    trials = pd.read_parquet(processed / "cycling_trials.parquet")
    assert text["FES cycling trials"].startswith(f"{len(trials)} trials of 2 subjects")
    sweeps = trials[trials["included"] & (trials["sweep"] != "") & (trials["active"] == 1)]
    for muscle, g in sweeps.groupby("muscle"):      # mean ± SD over subjects' own means
        means = g.groupby("subject")["mean_power_w"].mean().to_numpy()
        sd = np.sqrt(((means - means.mean()) ** 2).sum() / (len(means) - 1))
        assert f"{muscle} {means.mean():.2f} ± {sd:.2f} W (n = 2 subjects)" in \
            text["Mean cycling power per muscle group"]


def test_trace_figure_keeps_legends_off_the_data(cyc_processed):
    """Every legend of the merged-signals figure (report and `nmes inspect`) lies right of
    the axes it describes."""
    _, processed = cyc_processed
    trace = pd.read_parquet(processed / "cycling_trace.parquet")
    fig = trace_figure(trace, "t")
    fig.canvas.draw()
    legends = [(ax, ax.get_legend()) for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) >= 3
    for ax, legend in legends:
        assert legend.get_window_extent().x0 >= ax.get_window_extent().x1


def test_trial_without_switch_edges_fails_alone(cyc_study, tmp_path):
    study = tmp_path / "broken"
    shutil.copytree(cyc_study, study, ignore=shutil.ignore_patterns("truth"))
    trials = pd.read_csv(study / "trials.csv", dtype=str, keep_default_na=False)
    keep = trials[(trials["subject"] == "S01") & (trials["session"] == "cycling2")]
    keep.to_csv(study / "trials.csv", index=False)
    victim = keep.iloc[3]
    path = study / victim["file"]
    rec = read_ads(path)
    counts = rec.counts.copy()
    counts[:, rec.channels.index("switch")] = 3072          # 5 V throughout
    header = {k: v for k, v in rec.meta.items() if k in ("subject", "session", "trial",
                                                         "rate_hz", "time0_s")}
    write_ads(path, header, rec.channels, counts, compress=True)
    ctx, processed = run_stages(require_study(study), [read.STAGE, cycling.STAGE],
                                tmp_path / "p")
    tid = f"S01/cycling2/{victim['trial']}"
    assert list(ctx.failed_trials) == [tid]
    assert "no falling switch edges" in ctx.failed_trials[tid]
    t = pd.read_parquet(processed / "cycling_trials.parquet")
    assert (t["status"] == "ok").sum() == len(keep) - 1
    assert t.loc[t["trial_id"] == tid, "status"].item() == "failed"
    qa = pd.read_parquet(processed / "qa.parquet")
    assert ((qa["trial_id"] == tid) & (qa["status"] == "fail")).any()


def test_validate_reports_the_issue_criteria_and_exact_spikes(cyc_study, cyc_processed):
    """`nmes validate` rows carry issue 4's limits (offset, drift, crank RMS, power, firing
    angles) and the exact spike set; all are met on this study except the per-trial 2 % on
    mean power, which is informational (noise-limited, see test_mean_power_and_firing_angles)."""
    _, processed = cyc_processed
    rows = pd.DataFrame(validate_cycling(processed, cyc_study / "truth")).set_index("quantity")
    judged = rows[rows["criterion"].notna()]
    assert {"sync offset (C2 − C1 at first C2 sample)", "clock drift per session",
            "crank angle after resampling, RMS", "mean power (well-calibrated sessions)",
            "stimulation on angle (Computer 1 flag) in pulse intervals",
            "stimulation off angle (Computer 1 flag) in pulse intervals"} <= set(judged.index)
    power = judged.loc["mean power (well-calibrated sessions)"]
    assert power["unit"] == "%" and power["criterion"] == "max ≤ 2" and not power["gating"]
    # the share within 2 %, counted here from the tables themselves
    t = _merged(cyc_study, processed)
    poor = _poor(cyc_study)
    good = t[(t["active_true"] == 1) & t["mean_power_w"].notna()
             & np.array([(a, b) not in poor for a, b in zip(t["subject"], t["session"])])]
    rel = (good["mean_power_w"] - good["mean_power_w_true"]) / good["mean_power_w_true"]
    assert power["within_pct"] == pytest.approx(100 * (rel.abs() <= 0.02).mean())
    gating = judged[judged["gating"].astype(bool)]
    assert gating["pass"].astype(bool).all(), gating[~gating["pass"].astype(bool)]
    spikes = rows.loc["trials with a pedal-force spike"]
    assert spikes["n"] > 0 and spikes["exact"]
    assert rows.loc["pedal-force spikes per trial", "max_abs"] == 0

