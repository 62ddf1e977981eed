"""The Biodex part of the study simulator (pipeline/simulate/biodex/).

Values asserted here come from hand calculation or from the generative parameters (seed 003
§4.3, seed 000), never from the simulator's own output.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.simulate import PROTOCOL_BIODEX, make_subjects, protocol_rng
from pipeline.simulate import biodex as bd
from pipeline.simulate.common import SimOutput

SEED = 7


def _simulate(root: Path, seed: int = SEED, n: int = 2, scale: str = "small",
              compress: bool = False) -> SimOutput:
    out = SimOutput()
    for spec in make_subjects(n, seed):
        out.extend(bd.simulate_subject(spec, protocol_rng(seed, spec.index, PROTOCOL_BIODEX),
                                       root, scale, compress))
    return out


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("biodex") / "study"
    out = _simulate(root)
    truth = {k: pd.concat(v, ignore_index=True) for k, v in out.truth.items()}
    return root, pd.DataFrame(out.trials), truth


def read_ads(path: Path):
    """Independent minimal ADS parser (raw-formats §2) for the tests."""
    raw = path.read_bytes()
    text = (gzip.decompress(raw) if path.suffix == ".gz" else raw).decode()
    lines = text.splitlines()
    head = [ln for ln in lines if ln.startswith(";")]
    meta = {}
    for ln in head[1:]:
        key, value = ln[1:].split(":", 1)
        meta[key.strip()] = value.strip()
    body = " ".join(lines[len(head):]).split()
    counts = np.array(body, dtype=np.int64).reshape(-1, len(meta["channels"].split()))
    return head[0], meta, counts


def fit_calibration(path: Path) -> dict:
    cal = pd.read_csv(path)
    fits = {}
    for channel, rows in cal.groupby("channel"):
        if channel == "anatomical":
            fits[channel] = float(rows.reading.iloc[0])
        else:
            slope, intercept = np.polyfit(rows.reading, rows.known, 1)
            r2 = np.corrcoef(rows.reading, rows.known)[0, 1] ** 2
            fits[channel] = (slope, intercept, r2)
    return fits


def decode(path: Path, cal_path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    _, meta, counts = read_ads(path)
    lo, hi = (float(v) for v in meta["adc_range_v"].split())
    volts = lo + counts * (hi - lo) / 2 ** int(meta["adc_bits"])
    fits = fit_calibration(cal_path)
    out = {}
    for i, ch in enumerate(meta["channels"].split()):
        slope, intercept, _ = fits[ch]
        out[ch] = slope * volts[:, i] + intercept
    slope, intercept, _ = fits["angle"]
    out["knee"] = out["angle"] - (slope * fits["anatomical"] + intercept) + 60.0
    return meta, out


# ---------------------------------------------------------------------------------- determinism

def test_same_seed_same_bytes(tmp_path, study):
    root, trials, truth = study
    again = _simulate(tmp_path / "again")
    files = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    second = tmp_path / "again"
    assert files == sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file())
    for rel in files:
        assert (root / rel).read_bytes() == (tmp_path / "again" / rel).read_bytes(), rel
    for name, frames in again.truth.items():
        pd.testing.assert_frame_equal(pd.concat(frames, ignore_index=True), truth[name])
    other = _simulate(tmp_path / "other", seed=SEED + 1, n=1)
    first = Path("S01/isometric/S01_isometric_t001.ads")
    assert (tmp_path / "other" / first).read_bytes() != (root / first).read_bytes()
    assert len(other.trials) > 0


def test_compressed_files_hold_the_same_text(tmp_path, study, monkeypatch):
    """gzip output: same text as the plain run, reproducible bytes (first trial per session)."""
    root, _, _ = study
    full_plan = bd.plan_subject

    def first_trials(*args):
        return {k: v[:1] for k, v in full_plan(*args).items()}

    monkeypatch.setattr(bd.subject, "plan_subject", first_trials)
    spec = make_subjects(1, SEED)[0]
    runs = []
    for name in ("a", "b"):
        out = bd.simulate_subject(spec, protocol_rng(SEED, 0, PROTOCOL_BIODEX), tmp_path / name,
                                  "small", True)
        runs.append(out)
    files = [row["file"] for row in runs[0].trials]
    assert len(files) == 3 and all(f.endswith(".ads.gz") for f in files)
    for f in files:
        data = (tmp_path / "a" / f).read_bytes()
        assert data == (tmp_path / "b" / f).read_bytes()
        assert data[4:8] == b"\0\0\0\0"                       # gzip mtime 0
    # Planning draws the same numbers either way and the isometric session's first trial is
    # simulated first in both runs, so its text equals the plain run's file.
    assert gzip.decompress((tmp_path / "a" / files[0]).read_bytes()) == \
        (root / files[0].removesuffix(".gz")).read_bytes()


def test_noise_scale_changes_only_the_white_noise(tmp_path, monkeypatch):
    """``noise_scale=0``: the same draws, so the truth is identical but for the noise SDs it
    reports, and the counts differ by about the day's white noise (torque 0.08–0.12 N·m)."""
    full_plan = bd.plan_subject
    monkeypatch.setattr(bd.subject, "plan_subject",
                        lambda *a: {k: v[:2] for k, v in full_plan(*a).items()})
    spec = make_subjects(1, SEED)[0]
    runs = {}
    for scale in (1.0, 0.0):
        out = bd.simulate_subject(spec, protocol_rng(SEED, 0, PROTOCOL_BIODEX),
                                  tmp_path / f"n{scale:g}", "small", False, noise_scale=scale)
        runs[scale] = (out.trials, {k: pd.concat(v, ignore_index=True)
                                    for k, v in out.truth.items()})
    (trials, t1), (_, t0) = runs[1.0], runs[0.0]
    noise_cols = {"torque_noise_nm", "angle_noise_deg"}
    for name in t1:
        keep = [c for c in t1[name].columns if c not in noise_cols]
        pd.testing.assert_frame_equal(t1[name][keep], t0[name][keep])
    assert (t0["biodex_calibration"]["torque_noise_nm"] == 0).all()
    cal = t1["biodex_calibration"].set_index("session")
    for row in trials:
        _, _, c1 = read_ads(tmp_path / "n1" / row["file"])
        _, _, c0 = read_ads(tmp_path / "n0" / row["file"])
        slope = cal.loc[row["session"], "torque_slope_nm_per_v"] * 20.0 / 4096   # N·m per count
        torque_diff = (c1[:, 0] - c0[:, 0]) * slope
        sd = cal.loc[row["session"], "torque_noise_nm"]
        assert np.std(torque_diff) == pytest.approx(sd, rel=0.25)


# -------------------------------------------------------------------------------- raw formats

def test_files_follow_the_spec(study):
    root, trials, truth = study
    assert set(trials.session) == set(bd.SESSIONS)
    for (subject, session), rows in trials.groupby(["subject", "session"]):
        assert rows.trial.tolist() == list(range(1, len(rows) + 1))
        assert set(rows.calibration) == {f"calibration/{subject}_{session}.csv"}
        time0 = []
        for row in rows.itertuples():
            title, meta, counts = read_ads(root / row.file)
            assert title == "; ADS ASCII"
            assert meta["channels"] == "torque current voltage angle"
            assert meta["adc_bits"] == "12" and meta["adc_range_v"] == "-10 10"
            assert meta["subject"] == subject and meta["session"] == session
            assert int(meta["trial"]) == row.trial
            rate = int(meta["rate_hz"])
            slow = session == "isokinetic" and row.velocity_dps in (10, 30)
            assert rate == (200 if slow else 1000)               # 003 §4.3.5
            assert counts.shape[1] == 4 and counts.min() >= 0 and counts.max() <= 4095
            assert counts.shape[0] / rate >= 15.0                 # 15 s records, longer if slow
            time0.append((float(meta["time0_s"]), counts.shape[0] / rate))
        # The acquisition clock runs on through a session: each file starts after the last ended.
        for (t_a, d_a), (t_b, _) in zip(time0, time0[1:]):
            assert t_b > t_a + d_a
        if session == "fatigue":
            t0 = np.array([t for t, _ in time0])
            assert np.all(np.abs(np.diff(t0) - 60.0) < 3.5)      # samples 1 min apart (§4.3.4)
            assert rows.time_min.tolist() == [0, 1, 2, 3, 4, 5]
    iso = trials[trials.session == "isometric"]
    assert set(iso.angle_deg) == {15.0, 30.0, 45.0, 60.0, 75.0, 90.0}
    assert (iso.velocity_dps == 0).all()
    assert set(iso[iso.active == 0].angle_deg) == set(iso.angle_deg)   # passive at every angle
    # Table 4.3.4.1: 60° first and repeated twice more (small scale).
    for _, rows in iso[iso.active == 1].groupby("subject"):
        assert rows.angle_deg.iloc[0] == 60.0 and (rows.angle_deg == 60.0).sum() == 3
    kin = trials[(trials.session == "isokinetic") & (trials.velocity_dps > 0)]
    for _, rows in kin.groupby("subject"):
        assert sorted(rows.velocity_dps.unique()) == [10, 30, 60, 90, 120, 240]
        assert sorted(rows.active) == [0] * 6 + [1] * 6
    ref = trials.groupby("subject").reference_current_ma.unique()
    assert all(len(v) == 1 and 35 <= v[0] <= 140 for v in ref)   # 003 §4.3.4


def test_calibration_tables(study):
    root, trials, truth = study
    cal = truth["biodex_calibration"]
    for row in cal.itertuples():
        fits = fit_calibration(root / f"calibration/{row.subject}_{row.session}.csv")
        assert set(fits) == {"torque", "angle", "current", "voltage", "anatomical"}
        assert fits["angle"][2] > 0.9999 and fits["current"][2] > 0.9999
        # Gains near the lab's: ~0.1 N·m per count, ~19.8 °/V, 50 mA/V.
        assert 19.0 < fits["torque"][0] < 20.4 and 19.5 < fits["angle"][0] < 20.1
        assert 49.0 < fits["current"][0] < 51.0
        poor = (row.subject, row.session) == ("S02", "isokinetic")  # bd.POOR_CALIBRATION
        assert row.poor_calibration == poor
        assert (fits["torque"][2] < 0.999) if poor else (fits["torque"][2] > 0.9999)
    same_day = cal.set_index(["subject", "session"])
    for subject in cal.subject.unique():
        assert (root / f"calibration/{subject}_fatigue.csv").read_text() == \
            (root / f"calibration/{subject}_isometric.csv").read_text()
        assert same_day.loc[(subject, "fatigue"), "hum"] == same_day.loc[(subject, "isometric"),
                                                                          "hum"]


# ----------------------------------------------------------------------- signals versus truth

def test_decoded_isometric_trial_matches_truth(study):
    root, trials, truth = study
    c = truth["biodex_contractions"]
    row = trials[(trials.subject == "S01") & (trials.session == "isometric")
                 & (trials.active == 1)].iloc[1]
    meta, sig = decode(root / row.file, root / row.calibration)
    rate, t0 = int(meta["rate_hz"]), float(meta["time0_s"])
    rows = c[(c.subject == "S01") & (c.session == "isometric") & (c.trial == row.trial)]
    assert len(rows) == 3 and rows.complete.all()
    on = np.flatnonzero((sig["current"] > 5.0) & (np.r_[0, sig["current"][:-1]] <= 5.0))
    assert np.allclose(t0 + on / rate, rows.stim_on_s, atol=1e-9)      # first sample > 5 mA
    # 2 s on / 2 s off, 35 Hz: 70 pulses from first to last = 69/35 s (003 §4.3.4).
    assert np.allclose(rows.stim_off_s - rows.stim_on_s, 69 / 35, atol=1.5e-3)
    assert np.allclose(np.diff(rows.stim_on_s), 4.0, atol=1e-3)
    cur = sig["current"]
    for r in rows.itertuples():
        k_on, k_off = round((r.stim_on_s - t0) * rate), round((r.stim_off_s - t0) * rate)
        # The last rise: the sample-and-hold jumps up at k_off, then holds ~1 period and drops.
        jumps = np.flatnonzero(np.diff(cur[k_on:k_off + 40]) > 0.5) + k_on + 1
        assert jumps[-1] == k_off
        released = np.flatnonzero(cur[k_off:] < 5.0)[0]
        assert abs(released - rate / 35) <= 1.5
        plateau = sig["torque"][k_on + 500:k_on + 1500].mean()
        assert plateau == pytest.approx(r.active_torque_nm, abs=0.06)
        rest = sig["torque"][max(0, k_on - 1000):k_on].mean()
        assert rest == pytest.approx(r.torque_rest_nm, abs=0.06)
        assert abs(cur[k_on:k_off + 1].mean() - r.monitor_current_ma) < 0.3
    knee = truth["biodex_trials"].set_index(["subject", "session", "trial"]).loc[
        ("S01", "isometric", row.trial), "knee_angle_deg"]
    assert sig["knee"].mean() == pytest.approx(knee, abs=0.06)
    assert abs(knee - row.angle_deg) < 1.5


def test_noise_free_truth_recomputed_from_arrays(study):
    """Rebuild one trial's arrays from its plan and re-derive Table 4.3.6.1 by hand."""
    spec = make_subjects(1, 3)[0]
    rng = np.random.default_rng(3)
    p = bd.draw_subject(spec, rng)
    plan = bd.plan_subject(spec, p, rng, "small")["isometric"][0]
    sig = bd.simulate_trial(plan, p)
    rows = bd.contraction_truth(plan, sig, spec.subject)
    assert len(rows) == 3
    rate = plan.rate_hz
    starts = np.flatnonzero((sig.current_ma > 5.0) & (np.r_[0, sig.current_ma[:-1]] <= 5.0))
    assert len(starts) == 3
    for row, k_on, tr in zip(rows, starts, plan.trains):
        y = sig.torque_nm
        rest = y[max(0, k_on - rate):k_on].mean()
        active = y[k_on + rate // 2:k_on + 3 * rate // 2].mean()
        assert row["stim_on_s"] == pytest.approx(plan.time0_s + k_on / rate)
        assert row["torque_rest_nm"] == pytest.approx(rest, abs=1e-12)
        assert row["active_torque_nm"] == pytest.approx(active, abs=1e-12)
        up = np.flatnonzero(y[k_on:] > rest + 0.1)[0] + k_on
        assert row["time_torque_on_s"] == pytest.approx(plan.time0_s + up / rate)
        # Rise delay measured at 0.1 N·m ≈ the model's EMD plus the first-order toe (≤ 2 ms).
        delay_ms = (up - k_on) / rate * 1e3
        assert -1.0 <= delay_ms - tr.rise_delay_ms <= 2.5
        k_off = round((row["stim_off_s"] - plan.time0_s) * rate)
        t_off = y[k_off - 5:k_off + 6].mean()
        assert row["torque_stim_off_nm"] == pytest.approx(t_off, abs=1e-12)
        d50 = np.flatnonzero(y[k_off:] <= t_off - 0.5 * (t_off - rest))[0] + k_off
        assert row["time_down50_s"] == pytest.approx(plan.time0_s + d50 / rate)
        # Fall: delay then exponential with tau_fall: 50 % at fall delay + tau ln 2.
        expect = tr.fall_delay_ms + p.tau_fall_ms * np.log(2)
        assert (d50 - k_off) / rate * 1e3 == pytest.approx(expect, abs=2.0)
        # Nett torque = Active - Weight (Table 4.3.6.2) ≈ muscle plateau.
        assert row["net_torque_nm"] == pytest.approx(row["muscle_plateau_nm"], abs=1e-9)


def test_isokinetic_reference_angle_truth(study):
    root, trials, truth = study
    c = truth["biodex_contractions"]
    dyn = c[(c.session == "isokinetic") & (c.velocity_dps > 0)]
    # The study holds late trains (< 100 ms and < 300 ms before 60°) and timely ones.
    assert (~dyn.lead_ge_100ms).sum() >= 2
    assert ((dyn.stim_lead_ms >= 100) & (dyn.stim_lead_ms < 300)).sum() >= 2
    assert dyn.lead_ge_300ms.sum() >= 20
    fast = dyn[dyn.velocity_dps == 240]
    assert fast.lead_ge_300ms.any() and (~fast.lead_ge_300ms).any()
    # No lead sits within 10 ms of a threshold, so inclusion is unambiguous.
    lead = dyn.stim_lead_ms.dropna()
    assert (np.abs(lead - 100) >= 9.9).all() and (np.abs(lead - 300) >= 9.9).all()
    # 240 °/s timely trains: Hill (a = 0.35, w_b 219–310 °/s) gives 28–41 % of isometric
    # (seed 000: 35 %), fatigue and current aside.
    iso = c[(c.session == "isokinetic") & (c.velocity_dps == 0) & c.complete]
    for subject, rows in fast[fast.lead_ge_300ms].groupby("subject"):
        ratio = rows.net_torque_60_nm.mean() / iso[iso.subject == subject].net_torque_nm.mean()
        assert 0.2 < ratio < 0.5
    # A train starting after the rise delay has passed 60° produces no torque there.
    late = dyn[dyn.stim_lead_ms + 500.0 / dyn.velocity_dps < dyn.rise_delay_ms]
    assert (late.net_torque_60_nm.abs() < 1e-6).all()
    # Passive torque at 60° (extending): small to 120 °/s, marked at 240 °/s (seed 000 Fig. 2).
    tr = truth["biodex_trials"]
    pas = tr[(tr.session == "isokinetic") & (tr.active == 0)].groupby("velocity_dps") \
        .passive_torque_60_nm.mean()
    assert (pas < 0).all() and abs(pas[120]) < 1.0 and pas[240] < 2 * pas[120]


def test_currents_fatigue_and_hum(study):
    root, trials, truth = study
    tr = truth["biodex_trials"]
    act = tr[tr.active == 1]
    for subject, rows in act.groupby("subject"):
        assert rows.beyond_limit.sum() >= 1                          # ≥ 1 trial beyond 7 %
    normal = act[~act.beyond_limit]
    assert (normal.current_deviation_pct.abs() <= 5.0).all()
    assert (act[act.beyond_limit].current_deviation_pct.abs() >= 8.0).all()
    ref = act.reference_current_ma
    assert np.allclose(act.current_ma, ref * (1 + act.current_deviation_pct / 100))
    # Fatigue protocol: torque at 5 min is 50–75 % of that at 0 min (brief, 003 §4.3.8).
    c = truth["biodex_contractions"]
    f = c[(c.session == "fatigue") & c.complete].merge(tr[["subject", "session", "trial",
                                                           "time_min"]])
    g = f.groupby(["subject", "time_min"]).net_torque_nm.mean().unstack()
    ratio = g[5.0] / g[0.0]
    assert ((ratio > 0.45) & (ratio < 0.8)).all()
    assert (g.diff(axis=1).iloc[:, 1:] < 0).all().all()             # monotonic decline
    assert tr.hum.any() and (~tr.hum).any()


# ----------------------------------------------------------------------- building blocks

def _subject(**over) -> bd.BiodexSubject:
    spec = make_subjects(1, 0)[0]
    p = bd.draw_subject(spec, np.random.default_rng(0))
    base = dict(peak_angle_deg=60.0, fatigue_depth=0.0, rise_delay_ms=40.0, fall_delay_ms=20.0,
                delay_angle_slope_per_deg=0.0, tau_rise_ms=50.0, tau_fall_ms=80.0,
                peak_torque_nm=20.0, hill_omega_dps=258.0)
    base.update(over)
    from dataclasses import replace
    return replace(p, **base)


def test_activation_is_eq_4_2_2_4():
    t = np.array([0.5, 1.04, 1.09, 3.0, 3.02 + 0.08, 10.0])
    a = bd.activation(t, [1.0], [3.0], [0.04], [0.02], 0.05, 0.08)
    assert a[0] == 0.0 and a[1] == 0.0
    assert a[2] == pytest.approx(1 - np.exp(-1))
    a_end = 1 - np.exp(-(3.02 - 1.04) / 0.05)
    assert a[4] == pytest.approx(a_end * np.exp(-1))
    assert a[5] == pytest.approx(a_end * np.exp(-(10 - 3.02) / 0.08))


def test_weight_velocity_and_recruitment_factors():
    p = _subject()
    assert bd.weight_torque_nm(0.0, 3.0, -12.0) == pytest.approx(-9.0)   # a + b
    assert bd.weight_torque_nm(90.0, 3.0, -12.0) == pytest.approx(3.0)   # a: shank vertical
    assert bd.weight_torque_nm(60.0, 3.0, -12.0) == pytest.approx(-3.0)
    assert p.weight_b_nm < 0 < p.weight_a_nm                              # pulls into flexion
    assert bd.torque_velocity_factor(0.0, p) == pytest.approx(1.0)
    assert bd.torque_velocity_factor(240.0, p) == pytest.approx(1.35 / (1 + 240 / 258) - 0.35)
    assert 1.0 < bd.torque_velocity_factor(-100.0, p) < 1.3                # eccentric
    assert bd.torque_angle_factor(60.0, p) == 1.0
    assert bd.recruitment_factor(p.reference_current_ma, p) == pytest.approx(1.0)
    assert bd.recruitment_factor(p.threshold_current_ma, p) == 0.0
    # Passive: extension velocity is resisted (negative), and more so at 240 than at 120 °/s.
    p0 = bd.passive_torque_nm(60.0, 0.0, p)
    p120, p240 = (bd.passive_torque_nm(60.0, w, p) - p0 for w in (120.0, 240.0))
    assert p240 < p120 < 0 and p240 < 3 * p120
    # Hysteresis at 10 °/s: extending and flexing differ by about twice the friction term.
    gap = bd.passive_torque_nm(60.0, -10.0, p) - bd.passive_torque_nm(60.0, 10.0, p)
    viscous = 10 * p.viscous_nm_per_dps + 1e3 * p.viscous_cubic_nm_per_dps3
    assert gap == pytest.approx(2 * p.friction_nm * np.tanh(5.0) + 2 * viscous)


def test_sample_and_hold_monitor():
    period = 1 / 35
    pulses = np.array([0.1, 0.1 + period, 0.1 + 2 * period])
    t = np.arange(0, 0.3, 0.001)
    y = bd.sample_and_hold(t, pulses, [100.0, 100.0, 100.0], droop_per_period=0.02)
    k_on, k_off = bd.stim_samples(t, pulses)
    assert k_on == 100 and k_off == int(np.ceil((0.1 + 2 * period) * 1000 - 1e-9))
    assert y[99] == 0.0 and y[100] == pytest.approx(100.0)
    just_before_next = int(np.ceil((0.1 + period) * 1000)) - 1
    assert y[just_before_next] == pytest.approx(100 * 0.98 ** ((t[just_before_next] - 0.1)
                                                               / period))
    release = np.flatnonzero(y[k_off:] == 0.0)[0] + k_off
    assert t[release] == pytest.approx(0.1 + 3 * period, abs=0.0011)
    tr = bd.StimTrain(1.0, 1.0 + 69 / 35, 80.0, 80.0)
    assert len(tr.pulse_times_s()) == 70


def test_isokinetic_motion():
    m = bd.IsokineticMotion(60.0, flex_deg=90.0, ext_deg=15.0, start_s=1.0, ramp_s=0.1,
                            pause_ext_s=0.3, pause_flex_s=0.6)
    assert m.move_s == pytest.approx(75 / 60 + 0.1)
    # Constant-velocity part: 90 - 3° (ramp) reached at 1.1 s, then 60 °/s.
    assert m.time_at_angle_s(0, 60.0) == pytest.approx(1.0 + 0.1 + 27 / 60)
    knee, dknee, acc = m.evaluate(np.array([0.5, 1.55, m.extension_end_s(0) + 0.1,
                                            m.extension_start_s(1) - 0.01]))
    assert knee[0] == 90.0 and dknee[0] == 0.0
    assert knee[1] == pytest.approx(60.0) and dknee[1] == pytest.approx(-60.0) and acc[1] == 0
    assert knee[2] == 15.0
    assert knee[3] == pytest.approx(90.0)
    t = np.arange(0, m.end_s + 1, 0.001)
    knee, dknee, acc = m.evaluate(t)
    assert knee.min() == pytest.approx(15.0) and knee.max() == pytest.approx(90.0)
    assert np.abs(dknee).max() == pytest.approx(60.0)
    assert np.abs(acc).max() == pytest.approx(np.pi * 60 / (2 * 0.1), rel=1e-3)
    assert np.allclose(np.cumsum(dknee) * 0.001 + 90.0, knee, atol=0.05)


def test_isometric_contraction_with_explicit_parameters():
    """At the peak angle, reference current and no fatigue, Active - Rest = peak torque."""
    p = _subject()
    plan = bd.TrialPlan("isometric", 1, True, 1000, 15.0, 100.0, 60.0, 0.0, knee_deg=60.0,
                        trains=[replace_train(tr, p) for tr in bd.isometric_trains(1.5)])
    sig = bd.simulate_trial(plan, p)
    rows = bd.contraction_truth(plan, sig, p.subject)
    w = bd.weight_torque_nm(60.0, p.weight_a_nm, p.weight_b_nm) + bd.passive_torque_nm(60, 0, p)
    for r in rows:
        assert r["torque_rest_nm"] == pytest.approx(w, abs=1e-4)  # the last fall's tail
        assert r["active_torque_nm"] - r["torque_rest_nm"] == pytest.approx(20.0, abs=1e-3)
        # Torque on: 40 ms delay + 50 ms·ln(1/(1 - 0.1/20)) = 0.25 ms → next sample.
        assert (r["time_torque_on_s"] - r["stim_on_s"]) * 1e3 == pytest.approx(40.25, abs=1.0)
        # Up 95 %: delay + tau·ln 20 = 40 + 149.8 ms.
        assert (r["time_up95_s"] - r["stim_on_s"]) * 1e3 == pytest.approx(189.8, abs=1.0)
        assert r["current_ma"] == pytest.approx(p.reference_current_ma)
    # No stimulation at all: no contraction, a silent monitor.
    quiet = bd.TrialPlan("isometric", 2, False, 1000, 15.0, 200.0, 60.0, 0.0, knee_deg=60.0)
    sq = bd.simulate_trial(quiet, p)
    assert bd.contraction_truth(quiet, sq, p.subject) == []
    assert (sq.current_ma == 0).all() and np.allclose(sq.torque_nm, w)
    # Stimulation that never ends within the file: listed, not complete, no stim-off time.
    never = bd.TrialPlan("isometric", 3, True, 1000, 5.0, 300.0, 60.0, 0.0, knee_deg=60.0,
                         trains=[replace_train(bd.StimTrain(2.0, 9.0, 0, 0), p)])
    rows = bd.contraction_truth(never, bd.simulate_trial(never, p), p.subject)
    assert len(rows) == 1 and not rows[0]["complete"] and np.isnan(rows[0]["stim_off_s"])


def replace_train(tr: bd.StimTrain, p: bd.BiodexSubject) -> bd.StimTrain:
    from dataclasses import replace
    return replace(tr, current_ma=p.reference_current_ma, voltage_v=80.0,
                   rise_delay_ms=p.rise_delay_ms, fall_delay_ms=p.fall_delay_ms)


def test_fatigue_state():
    p = _subject(fatigue_depth=0.6, fatigue_tau_s=120.0, recovery_tau_s=300.0)
    s = bd.FatigueState(p)
    assert s.stimulate(0.0, 150.0) == 0.0
    assert s.phi == pytest.approx(1 - np.exp(-150 / 120))
    phi = s.phi
    assert s.stimulate(450.0, 451.0) == pytest.approx(phi * np.exp(-1.0))


def test_isokinetic_truth_recomputed_from_arrays():
    """One 240 °/s active trial: the 60° window, crossing time and lead, from the arrays."""
    spec = make_subjects(1, 4)[0]
    rng = np.random.default_rng(4)
    p = bd.draw_subject(spec, rng)
    plan = next(pl for pl in bd.plan_subject(spec, p, rng, "small")["isokinetic"]
                if pl.velocity_dps == 240 and pl.active)
    sig = bd.simulate_trial(plan, p)
    rows = bd.contraction_truth(plan, sig, spec.subject)
    assert [r["cycle"] for r in rows] == [1, 2, 3]
    t = sig.t_s
    for r in rows:
        c = r["cycle"] - 1
        ext = (t >= plan.motion.extension_start_s(c)) & (t <= plan.motion.extension_end_s(c))
        win = ext & (np.abs(sig.knee_deg - 60.0) <= 0.5)
        # 1° at 240 °/s and 1000 Hz: 4–5 samples.
        assert 4 <= win.sum() <= 5 and win.sum() == r["n_window_samples"]
        assert np.all(np.abs(-np.gradient(sig.knee_deg, t)[win] - 240.0) < 1e-6)
        assert r["net_torque_60_nm"] == pytest.approx(sig.muscle_nm[win].mean())
        assert r["active_torque_60_nm"] == pytest.approx(sig.torque_nm[win].mean())
        k60 = np.flatnonzero(ext & (sig.knee_deg <= 60.0))[0]
        assert plan.time0_s + t[k60] - r["time_knee_60_s"] == pytest.approx(0.0, abs=1e-3)
        k_on = np.flatnonzero(sig.current_ma > 5.0)
        k_on = k_on[k_on >= round(plan.trains[c].start_s * 1000) - 1][0]
        assert r["stim_lead_ms"] == pytest.approx((r["time_knee_60_s"] - plan.time0_s
                                                   - t[k_on]) * 1e3)
        assert r["lead_ge_300ms"] == (r["stim_lead_ms"] >= 300)
        # Activation at 60° follows Eq. 4.2.2.4 from the lead and the rise delay.
        rise = r["stim_lead_ms"] - r["rise_delay_ms"]
        if rise > 5:
            assert r["activation_60"] == pytest.approx(1 - np.exp(-rise / p.tau_rise_ms),
                                                       abs=0.02)
