"""Tests of the FES-cycling simulator (pipeline/simulate/cycling/).

Values asserted are known independently of the code under test: hand-derived mechanics
(virtual work, moments about the knee, conservative gravity), the generative parameters in the
truth tables, the formats of raw-formats.md parsed here with numpy/pandas, and signal-level
recomputation of the noise-free truth.
"""

from __future__ import annotations

import gzip
import hashlib
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.simulate import PROTOCOL_CYCLING, make_subjects, protocol_rng
from pipeline.simulate import cycling as c

SEED = 11


# ------------------------------------------------------------------ helpers (readers of the spec)

def _text(path: Path) -> str:
    raw = path.read_bytes()
    return (gzip.decompress(raw) if path.suffix == ".gz" else raw).decode()


def read_ads(path: Path):
    """Minimal ADS reader per raw-formats §2: header dict, counts (n, channels)."""
    lines = _text(path).splitlines()
    assert lines[0] == "; ADS ASCII"
    header, k = {}, 1
    while k < len(lines) and lines[k].startswith("; "):
        key, value = lines[k][2:].split(": ", 1)
        header[key] = value
        k += 1
    counts = np.loadtxt(lines[k:], dtype=np.int64, ndmin=2)
    return header, counts


def read_c1(path: Path) -> pd.DataFrame:
    lines = _text(path).splitlines()
    assert lines[0] == "# MOTOmed log"
    assert lines[1].startswith("# subject\t") and lines[2].startswith("# trial\t")
    names = lines[3].split("\t")
    data = np.loadtxt(lines[4:], delimiter="\t", ndmin=2)
    return pd.DataFrame(data, columns=names)


def fit_calibration(path: Path) -> dict:
    """Least-squares ``value = slope·reading + intercept`` per channel, with R² (raw-formats §3)."""
    frame = pd.read_csv(path)
    assert list(frame.columns) == ["channel", "known", "reading"]
    out = {}
    for ch, g in frame.groupby("channel"):
        slope, intercept = np.polyfit(g["reading"], g["known"], 1)
        r2 = np.corrcoef(g["reading"], g["known"])[0, 1] ** 2
        out[ch] = (slope, intercept, r2)
    return out


def volts(counts):
    return -10.0 + counts * 20.0 / 4096


# ------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """S02 (second subject: whole passive trials, poor calibration in cycling3), small scale."""
    out_dir = tmp_path_factory.mktemp("cyc")
    spec = make_subjects(2, SEED)[1]
    result = c.simulate_subject(spec, protocol_rng(SEED, 1, PROTOCOL_CYCLING), out_dir, "small", True)
    truth = {k: pd.concat(v, ignore_index=True) for k, v in result.truth.items()}
    return out_dir, spec, pd.DataFrame(result.trials), truth


@pytest.fixture(scope="module")
def trial():
    spec = c.default_trial_spec()
    return spec, c.simulate_trial(spec, np.random.default_rng(5))


# ------------------------------------------------------------------ determinism

def test_same_seed_same_bytes(tmp_path):
    digests = []
    for run in ("a", "b"):
        res = c.simulate_trial(c.default_trial_spec(), np.random.default_rng(42))
        f2, f1 = c.write_trial(res, tmp_path / run, True)
        digests.append([hashlib.sha256((tmp_path / run / f).read_bytes()).hexdigest() for f in (f2, f1)])
    assert digests[0] == digests[1]
    other = c.simulate_trial(c.default_trial_spec(), np.random.default_rng(43))
    assert not np.array_equal(other.c2_counts, c.simulate_trial(c.default_trial_spec(),
                                                                np.random.default_rng(42)).c2_counts)


def test_noise_scale_changes_only_the_white_noise(tmp_path):
    """The same draws at any noise scale: truth identical; Computer 1's packet times, crank and
    stimulation columns identical; the rest differ by about the stated white noise."""
    spec = make_subjects(1, SEED)[0]
    runs = {}
    for scale in (1.0, 0.0):
        out = tmp_path / f"n{scale:g}"
        result = c.simulate_subject(spec, protocol_rng(SEED, 0, PROTOCOL_CYCLING), out, "small",
                                    False, muscle_model="static", noise_scale=scale)
        runs[scale] = (out, pd.DataFrame(result.trials),
                       {k: pd.concat(v, ignore_index=True) for k, v in result.truth.items()})
    (noisy, trials, truth1), (quiet, _, truth0) = runs[1.0], runs[0.0]
    assert truth1.keys() == truth0.keys()
    for name in truth1:
        pd.testing.assert_frame_equal(truth1[name], truth0[name])
    pedal = [c.C2_CHANNELS.index(ch) for ch in
             ("shear_r", "normal_r", "shear_l", "normal_l", "pedal_r", "pedal_l", "stim", "switch")]
    for _, row in trials.iterrows():
        c1n, c1q = read_c1(noisy / row["file_c1"]), read_c1(quiet / row["file_c1"])
        for col in ("time_ms", "crank", "stim_q", "stim_h", "stim_g"):
            assert np.array_equal(c1n[col], c1q[col]), col
        # velocity 0.15 rpm and motor current 0.02 A of noise, in their calibrated counts
        assert 0 < np.mean(c1n["velocity"] != c1q["velocity"]) and \
            0 < np.mean(c1n["motor_current"] != c1q["motor_current"])
        _, n1 = read_ads(noisy / row["file"])
        _, n0 = read_ads(quiet / row["file"])
        dv = volts(n1[:, pedal]) - volts(n0[:, pedal])
        rms = np.sqrt(np.mean(dv ** 2, axis=0))
        # 0.012 V on the forces, 0.003 V on the potentiometers, 0.01 V on stim/switch (there
        # the noise rarely crosses a 4.9 mV step of a flat level), plus 12-bit steps
        assert np.all(rms[:4] > 0.008) and np.all(rms[:4] < 0.016)
        assert np.all(rms[4:6] < 0.006) and np.all(rms[6:] < 0.016)


# ------------------------------------------------------------------ files follow raw-formats

def test_trials_table_and_files_parse(study):
    out_dir, spec, trials, truth = study
    assert set(trials["session"]) == {"cycling1", "cycling2", "cycling3"}
    assert (trials["file"].str.endswith(".ads.gz")).all()
    assert (trials["file_c1"].str.endswith(".c1.txt.gz")).all()
    s1 = trials[trials["session"] == "cycling1"]
    # session 1: one whole passive trial + a 20 s sample at 0..5 min at 300–20°
    assert (s1["active"] == 0).sum() == 1
    act = s1[s1["active"] == 1]
    assert sorted(act["time_min"].astype(int)) == [0, 1, 2, 3, 4, 5]
    assert set(act["onset_deg"].astype(int)) == {300} and set(act["offset_deg"].astype(int)) == {20}
    assert set(trials.loc[trials["active"] == 1, "muscle"]) == set(c.MUSCLES)
    for s in ("cycling2", "cycling3"):
        n = (trials["session"] == s).sum()
        assert 10 <= n <= 16
    # session 3 carries the moved seat: 3–5 cm further back than session 2
    hip3 = trials.loc[trials["session"] == "cycling3", "hip_x_m"].astype(float)
    sess = truth["cycling_sessions"].set_index("session")
    assert np.allclose(hip3, sess.loc["cycling3", "hip_x_m"])
    assert 0.0 < sess.loc["cycling2", "hip_x_m"] - sess.loc["cycling3", "hip_x_m"] <= 0.0505

    for row in trials.itertuples():
        header, counts = read_ads(out_dir / row.file)
        assert header["channels"].split() == c.C2_CHANNELS
        assert header["rate_hz"] == "250" and header["adc_bits"] == "12"
        assert header["adc_range_v"] == "-10 10"
        assert counts.shape[1] == 8 and counts.min() >= 0 and counts.max() <= 4095
        c1 = read_c1(out_dir / row.file_c1)
        assert list(c1.columns) == ["time_ms", "crank", "velocity", "motor_current",
                                    "stim_q", "stim_h", "stim_g"]
        assert (np.diff(c1["time_ms"]) > 0).all()
        assert c1["crank"].between(0, 2159).all()


def test_c1_packet_timing(study):
    out_dir, spec, trials, truth = study
    tt = truth["cycling_trials"].set_index(["session", "trial"])
    all_gaps = []
    for row in trials.itertuples():
        gaps = np.diff(read_c1(out_dir / row.file_c1)["time_ms"].to_numpy())
        t = tt.loc[(row.session, row.trial)]
        all_gaps.append(gaps)
        if t["n_stalls"] == 0 and t["n_dropped"] == 0:
            assert gaps.max() <= 26.0 + 1e-9
        if t["n_stalls"]:
            assert gaps.max() >= 100.0
    gaps = np.concatenate(all_gaps)
    assert 15.0 < np.median(gaps) < 16.5           # ~16 ms, ~64 Hz (003 §4.4.1)


def test_calibration_tables(study):
    out_dir, spec, trials, truth = study
    cal = truth["cycling_calibration"]
    for session in c.SESSIONS:
        fits = fit_calibration(out_dir / f"calibration/{spec.subject}_{session}.csv")
        assert set(fits) == {"shear_r", "normal_r", "pedal_r", "shear_l", "normal_l", "pedal_l",
                             "crank", "velocity", "motor_current"}
        # Computer 1 channels map counts to the documented units (2160 counts/rev; 409 ↔ 50 rpm)
        assert fits["crank"][0] == pytest.approx(360 / 2160) and abs(fits["crank"][1]) < 1e-9
        assert fits["velocity"][0] * 409 + fits["velocity"][1] == pytest.approx(50.0, abs=0.1)
        for ch, (slope, intercept, r2) in fits.items():
            row = cal[(cal["session"] == session) & (cal["channel"] == ch)]
            if row.empty:
                continue
            assert r2 == pytest.approx(float(row["r2"].iloc[0]), abs=1e-9)
            if bool(row["poor"].iloc[0]):
                # the deliberately poor session (S02 cycling3) fails the lab's R² > 0.99
                assert (session, ch) == ("cycling3", "normal_r") and r2 < 0.99
            else:
                assert r2 > 0.9999
                assert slope == pytest.approx(float(row["slope"].iloc[0]), rel=5e-3)


# ------------------------------------------------------------------ mechanics (hand-derived)

def test_eq_4_2_3_9_sign_and_virtual_work():
    """Eq. 4.2.3.9 in the down-positive convention equals Q·dq/dphi, and at phi = 90° a pure
    downward push is propulsive."""
    g = c.default_trial_spec().geometry
    phi = np.arange(0.0, 360.0, 7.5)
    kin = c.leg_kinematics(g, phi)
    m = c.MuscleParams("hamstrings", 10.0, 60.0, 60.0, 0.05, 0.1, 0.05, 0.1, hip_ratio=1.3)
    passive = c.default_trial_spec().passive_r
    act, _ = c.joint_moments(m, np.ones_like(phi), kin, passive, 0.0)
    q_t, q_s = c.generalised_forces(act, kin, None, g.thigh_m)
    f = c.pedal_forces(kin, q_t, q_s, phi, g.crank_m)
    assert np.allclose(f["crank_torque_nm"], q_t * kin["dq_t"] + q_s * kin["dq_s"], atol=1e-9)
    # downward 100 N at phi = 90°: tau = (0·cos 90 + 100·sin 90)·l_c = 100·l_c
    tau = (0.0 * math.cos(math.pi / 2) + 100.0 * math.sin(math.pi / 2)) * g.crank_m
    assert tau == pytest.approx(100 * 0.145)


def test_pedal_force_reproduces_knee_moment():
    """Statics of the massless shank: the pedal force's moment about the knee equals the knee
    extension moment (computed with cross products, independently of the Jacobian)."""
    g = c.default_trial_spec().geometry
    phi = np.array([10.0, 100.0, 200.0, 300.0])
    kin = c.leg_kinematics(g, phi)
    m_ke = np.array([5.0, -3.0, 12.0, 7.0])
    q_t, q_s = c.generalised_forces({"knee_ext": m_ke, "hip_ext": np.zeros(4)}, kin, None, g.thigh_m)
    f = c.pedal_forces(kin, q_t, q_s, phi, g.crank_m)
    fy_up = -f["fy_down"]
    # pedal relative to knee = l_s (cos alpha_s, sin alpha_s); the leg feels -F at the pedal
    rx, ry = g.shank_m * np.cos(kin["alpha_s"]), g.shank_m * np.sin(kin["alpha_s"])
    moment_of_reaction = rx * (-fy_up) - ry * (-f["fx"])          # counter-clockwise on the shank
    # knee extension rotates the shank counter-clockwise (alpha_s up); equilibrium of the shank:
    assert np.allclose(m_ke + moment_of_reaction, 0.0, atol=1e-9)
    # no hip moment: the whole leg is in equilibrium about the hip pin, so the pedal force's
    # moment about the hip vanishes (the force points along the hip–pedal line)
    px, py = g.crank_m * np.sin(np.deg2rad(phi)), g.crank_m * np.cos(np.deg2rad(phi))
    hx, hy = px - g.hip_x_m, py - g.hip_y_m
    assert np.allclose(hx * fy_up - hy * f["fx"], 0.0, atol=1e-9)


def test_gravity_and_elastic_torques_do_no_work_over_a_revolution():
    g = c.default_trial_spec().geometry
    p = c.default_trial_spec().passive_r
    no_damping = c.PassiveParams(p.knee_rest_deg, p.knee_stiffness_nm_per_deg, 0.0, p.hip_rest_deg,
                                 p.hip_stiffness_nm_per_deg, 0.0, p.thigh_mass_kg, p.thigh_com_m,
                                 p.shank_mass_kg, p.shank_com_m)
    phi = np.arange(0.0, 360.0, 0.25)
    kin = c.leg_kinematics(g, phi)
    _, pas = c.joint_moments(None, 0.0, kin, no_damping, 5.0)
    tau = c.pedal_forces(kin, *c.generalised_forces(pas, kin, no_damping, g.thigh_m), phi, g.crank_m)
    assert abs(tau["crank_torque_nm"].mean()) < 1e-3            # conservative: zero mean torque
    assert np.ptp(tau["crank_torque_nm"]) > 5.0                 # but the leg weight is felt
    _, pas = c.joint_moments(None, 0.0, kin, p, 5.0)
    tau_d = c.pedal_forces(kin, *c.generalised_forces(pas, kin, p, g.thigh_m), phi, g.crank_m)
    assert tau_d["crank_torque_nm"].mean() < 0                  # damping only dissipates


def test_activation_closed_form():
    mp = c.MuscleParams("quadriceps", 10, 55, 50, delay_on_s=0.05, tau_rise_s=0.1,
                        delay_off_s=0.08, tau_fall_s=0.2)
    t = np.array([0.9, 1.05, 1.15, 1.3, 1.38, 1.58])
    a = c.activation(t, [1.0], [1.3], mp)
    a_off = 1 - math.exp(-(1.38 - 1.05) / 0.1)                  # level when the fall begins
    expected = [0.0, 0.0, 1 - math.exp(-1.0), 1 - math.exp(-2.5), a_off,
                a_off * math.exp(-1.0)]
    assert np.allclose(a, expected, atol=1e-12)
    # stimulation that never ends: activation tends to 1
    assert c.activation([5.0], [1.0], [math.inf], mp)[0] == pytest.approx(1.0)


def test_shear_normal_inverts_eq_4_4_4():
    fx, fy, p = np.array([30.0, -12.0]), np.array([80.0, 150.0]), np.array([-25.0, -5.0])
    shear, normal = c.shear_normal(fx, fy, p)
    r = np.deg2rad(p)
    assert np.allclose(-normal * np.sin(r) + shear * np.cos(r), fx)     # Eq. 4.4.4.1
    assert np.allclose(normal * np.cos(r) + shear * np.sin(r), fy)      # Eq. 4.4.4.2


def test_crank_velocity_is_derivative_of_angle(trial):
    spec, res = trial
    row = res.truth
    t = np.linspace(row["c1_start_s"], row["c1_end_s"], 5000)
    h = 1e-5
    num = (c.true_crank_angle_deg(row, t + h) - c.true_crank_angle_deg(row, t - h)) / (2 * h)
    inside = ~((np.abs(t - row["ripple1_start_c1_s"]) < 2 * h) | (np.abs(t - row["ripple1_end_c1_s"]) < 2 * h))
    assert np.allclose(num[inside], c.true_crank_velocity_dps(row, t)[inside], rtol=1e-6)
    assert c.true_crank_angle_deg(row, row["crank_t0_c1_s"]) == pytest.approx(123.0)
    # 50 rpm with a few % ripple
    w = c.true_crank_velocity_dps(row, t) / 6.0
    assert 49.0 < w.mean() < 51.0 and 0.01 < (w.max() - w.min()) / 100 < 0.1


# ------------------------------------------------------------------ signals vs truth

def test_switch_and_c1_crank_match_true_angle(study):
    out_dir, spec, trials, truth = study
    tt = truth["cycling_trials"].set_index(["session", "trial"])
    sess = truth["cycling_sessions"].set_index("session")
    for row in trials.iloc[::4].itertuples():
        t = tt.loc[(row.session, row.trial)].to_dict()
        s = sess.loc[row.session]
        header, counts = read_ads(out_dir / row.file)
        time0 = float(header["time0_s"])
        assert time0 == pytest.approx(t["c2_time0_s"], abs=1e-6)
        # clock model from the session truth: C2 = ref_c2 + (C1 − ref_c1)(1 + drift)
        k = 1 + s["clock_drift_ppm"] * 1e-6
        t_c1 = s["ref_c1_s"] + (time0 + np.arange(len(counts)) / 250.0 - s["ref_c2_s"]) / k
        assert time0 - t_c1[0] == pytest.approx(t["c2_minus_c1_s"], abs=1e-9)
        sw = volts(counts[:, 7])
        fall = np.nonzero((sw[1:] < 2.5) & (sw[:-1] >= 2.5))[0] + 1
        assert len(fall) >= 7
        ang = np.mod(c.true_crank_angle_deg(t, t_c1[fall]), 360.0)
        # the first low sample is within one sample (≤ 1.3° at 50 rpm + ripple) after 320°
        assert ((ang >= 320.0 - 1e-9) & (ang < 321.4)).all()
        c1 = read_c1(out_dir / row.file_c1)
        true = np.mod(c.true_crank_angle_deg(t, c1["time_ms"].to_numpy() / 1e3), 360.0)
        err = np.mod(true - c1["crank"].to_numpy() * 360 / 2160 + 180, 360) - 180
        assert ((err >= -1e-6) & (err < 360 / 2160 + 1e-6)).all()


def test_stim_edges_at_c1_packets_and_angles(study):
    out_dir, spec, trials, truth = study
    tt = truth["cycling_trials"].set_index(["session", "trial"])
    bursts = truth["cycling_bursts"]
    act = trials[trials["active"] == 1]
    for row in act.iloc[::3].itertuples():
        t = tt.loc[(row.session, row.trial)].to_dict()
        c1 = read_c1(out_dir / row.file_c1)
        col = c.STIM_COLUMNS[row.muscle]
        flag = c1[col].to_numpy().astype(bool)
        assert c1[[x for x in c.STIM_COLUMNS.values() if x != col]].to_numpy().sum() == 0
        on_times = c1["time_ms"].to_numpy()[1:][flag[1:] & ~flag[:-1]] / 1e3
        b = bursts[(bursts["session"] == row.session) & (bursts["trial"] == row.trial)
                   & bursts["in_recording"]]
        assert np.allclose(np.sort(on_times), np.sort(b["on_c1_s"].to_numpy())[-len(on_times):], atol=1e-9)
        # angle-triggered onsets happen at the first packet past the set angle: 0 < lag < 1 gap
        lag = np.mod(b.loc[~b["on_by_gate"], "on_true_deg"] - row.onset_deg, 360.0)
        assert (lag > 0).all() and (lag < 45.0).all()          # < a 150 ms stall at 300°/s
        assert 0.5 < t["stim_on_lag_deg"] < 8.0                 # typically ~2.5° (half a packet)
        # stim channel on Computer 2 agrees with the bursts, mapped through the clock truth
        header, counts = read_ads(out_dir / row.file)
        t_c1 = t["c2_start_c1_s"] + np.arange(len(counts)) / 250.0 / (1 + 1e-6 * truth[
            "cycling_sessions"].set_index("session").loc[row.session, "clock_drift_ppm"])
        high = volts(counts[:, 6]) > 2.5
        expect = np.zeros(len(counts), bool)
        for on, off in zip(b["on_c1_s"], b["off_c1_s"]):
            expect |= (t_c1 >= on) & (t_c1 < off)
        assert (high == expect).mean() > 0.999


def test_pedal_channels_recalibrated_reproduce_noise_free_forces(trial):
    spec, res = trial
    cal_v = {ch: res.c2_volts[:, c.C2_CHANNELS.index(ch)] for ch in c.C2_CHANNELS}
    counts_v = volts(res.c2_counts)
    a = res.arrays
    for side in ("r", "l"):
        for kind in ("shear", "normal"):
            tr = spec.transducers[f"{kind}_{side}"]
            value = tr.slope * counts_v[:, c.C2_CHANNELS.index(f"{kind}_{side}")] + tr.intercept
            rms = np.sqrt(np.mean((value - a[f"{kind}_{side}"]) ** 2))
            assert rms < 0.03 * tr.slope                        # noise ≈ 0.012 V + quantisation
        # potentiometer outside its gap: calibrated angle = (p − phi) mod 360
        tr = spec.transducers[f"pedal_{side}"]
        ang = tr.slope * cal_v[f"pedal_{side}"] + tr.intercept
        ok = a[f"beta_{side}"] >= c.POT_GAP_DEG + 1
        phi = np.mod(a["crank_deg"] + (0 if side == "r" else 180), 360)
        assert np.allclose(ang[ok], np.mod(a[f"pedal_abs_{side}"][ok] - phi[ok], 360), atol=0.6)
    # right: Eq. 4.4.4.1–2 then Eq. 4.2.3.9 from the noise-free shear/normal gives the torque
    p = np.deg2rad(a["pedal_abs_r"])
    fx = -a["normal_r"] * np.sin(p) + a["shear_r"] * np.cos(p)
    fy = a["normal_r"] * np.cos(p) + a["shear_r"] * np.sin(p)
    phi = np.deg2rad(a["crank_deg"])
    assert np.allclose((fx * np.cos(phi) + fy * np.sin(phi)) * 0.145, a["torque_r"], atol=1e-9)
    # the pedal is always inclined backward (003 Figure 4.4.4.1)
    assert (a["pedal_abs_r"] < 0).all() and (a["pedal_abs_l"] < 0).all()


def test_mean_power_truth_matches_samples(trial):
    """Six complete revolutions from the first TDC after the first onset: the 250 Hz samples of
    net torque × angular velocity average to the truth's mean power."""
    spec, res = trial
    t = res.truth
    a = res.arrays
    sel = (a["t_c1_s"] >= t["power_rev_start_c1_s"]) & (a["t_c1_s"] < t["power_rev_end_c1_s"])
    p = a["net_torque_r"][sel] * np.deg2rad(a["omega_dps"][sel])
    assert p.mean() == pytest.approx(t["mean_power_w"], rel=0.01)
    assert t["mean_power_w"] > 1.0                              # quadriceps 300–20° propel
    # the window spans exactly six revolutions and starts at a TDC after stimulation onset
    th0 = c.true_crank_angle_deg(t, t["power_rev_start_c1_s"])
    th1 = c.true_crank_angle_deg(t, t["power_rev_end_c1_s"])
    assert th1 - th0 == pytest.approx(6 * 360.0, abs=1e-6)
    assert th0 / 360 == pytest.approx(round(th0 / 360), abs=1e-8)
    assert t["power_rev_start_c1_s"] >= t["first_stim_on_c1_s"]
    assert t["power_rev_end_c1_s"] <= spec.gate_off_c1_s       # all six inside the 10 s period
    # profile: mean of 2° bins (equal time per bin at near-constant speed) ≈ mean torque
    assert res.profile.size == 180
    assert res.profile.mean() * 300 * math.pi / 180 == pytest.approx(t["mean_power_w"], rel=0.05)


def test_last_revolution_tail_is_passive(trial):
    spec, res = trial
    a = res.arrays
    tail = a["t_c1_s"] > spec.gate_off_c1_s + 0.8
    assert tail.sum() > 250
    assert not a["stim_on"][tail].any()
    assert np.abs(a["net_torque_r"][tail]).max() < 0.05         # activation has decayed
    # left leg stays passive throughout
    assert np.allclose(a["net_torque_l"], 0.0)


def test_edge_cases_building_blocks():
    rng = np.random.default_rng(0)
    never = c.simulate_trial(c.default_trial_spec(gate_off_c1_s=math.inf), rng)
    assert never.arrays["stim_on"][-200:].any()
    passive = c.simulate_trial(c.default_trial_spec(muscle=None), rng)
    assert not passive.arrays["stim_on"].any() and passive.truth["mean_power_w"] == 0.0
    assert passive.c1_columns["stim_q"].sum() == 0
    missing = c.simulate_trial(c.default_trial_spec(drop_switch_edges=(2,)), np.random.default_rng(1))
    full = c.simulate_trial(c.default_trial_spec(), np.random.default_rng(1))
    def n_edges(r):
        low = r.arrays["switch_low"]
        return int((low[1:] & ~low[:-1]).sum())
    assert n_edges(missing) == n_edges(full) - 1


# ------------------------------------------------------------------ study-level truth

def test_truth_tables(study):
    out_dir, spec, trials, truth = study
    tt, sess, opt = truth["cycling_trials"], truth["cycling_sessions"], truth["cycling_optimum"]
    assert len(tt) == len(trials)
    assert set(sess["passive_method"]) == {"trial"}             # S02: whole passive trials
    assert (sess["clock_drift_ppm"].abs().between(10, 60)).all()
    # fatigue: sessions 2–3 decline exponentially with trial number at the session's rate
    for s in ("cycling2", "cycling3"):
        rate = float(sess.loc[sess["session"] == s, "fatigue_rate_per_trial"].iloc[0])
        d = tt[tt["session"] == s]
        assert np.allclose(d["fatigue_factor"], np.exp(-rate * (d["trial"] - 1)))
    s1 = tt[(tt["session"] == "cycling1") & (tt["active"] == 1)].sort_values("trial")
    assert (np.diff(s1["mean_power_w"]) < 0).all()                # session-1 power declines
    # the clock offset grows by the drift across a session (C1 times of each C2 start)
    for s, d in tt.groupby("session"):
        r = sess[sess["session"] == s].iloc[0]
        expect = r["c2_minus_c1_offset_s"] + r["clock_drift_ppm"] * 1e-6 * (d["c2_start_c1_s"] - r["ref_c1_s"])
        assert np.allclose(d["c2_minus_c1_s"], expect, atol=1e-9)
    assert len(opt) == 9
    for r in opt.itertuples():
        assert r.power_at_best_onset_w > 0 and r.power_at_best_offset_w > 0
        if r.session == "cycling1":
            continue
        # the searching strategy brackets the best set angles (onset, then offset)
        d = tt[(tt["session"] == r.session) & (tt["muscle"] == r.muscle)]
        on = d[d["kind"] == "onset"]
        assert (on["offset_set_deg"] == r.onset_sweep_offset_set_deg).all()
        rel = (on["onset_set_deg"] - r.best_onset_set_deg + 180) % 360 - 180
        assert rel.min() < 0 < rel.max()
        off = d[d["kind"] == "offset"]
        assert (off["onset_set_deg"] == r.offset_sweep_onset_set_deg).all()
        rel = (off["offset_set_deg"] - r.best_offset_set_deg + 180) % 360 - 180
        assert rel.min() < 0 < rel.max()
    # size budget: ≤ 2 MB per subject at --scale small
    size = sum(f.stat().st_size for f in (out_dir / spec.subject).rglob("*") if f.is_file())
    assert size < 2_000_000


def test_optimum_is_a_maximum():
    spec = c.default_trial_spec()
    g, m, p = spec.geometry, spec.muscle, spec.passive_r
    res = c.optimum_firing_angles(g, m, p, 60.0)
    for d in (-4.0, 4.0):
        assert c.steady_state_power_w(g, m, p, res["best_onset_deg"] + d, 60.0) < res["power_at_best_onset_w"]
        assert (c.steady_state_power_w(g, m, p, res["best_onset_deg"], res["best_offset_deg"] + d)
                < res["power_at_best_offset_w"])
    # power at a much too early onset is lower still (eccentric, negative torque at first)
    early = c.steady_state_power_w(g, m, p, res["best_onset_deg"] - 60.0, 60.0)
    assert early < res["power_at_best_onset_w"] - 0.5


# ------------------------------------------------------------------ the Hill generator (issue 5 item 7)

def test_simulator_leg_closes_on_the_pedal_and_dq_dphi_is_the_derivative():
    """Independent of the closed form: the segments keep their lengths, the shank ends on the
    pedal, knee flexion is the angle between the segment vectors, and dq/dφ equals the finite
    difference of the segment angles."""
    g = c.default_trial_spec().geometry
    phi = np.arange(0.0, 360.0, 5.0)
    k = c.leg_kinematics(g, phi)
    knee = np.c_[g.hip_x_m + g.thigh_m * np.cos(k["alpha_t"]), g.hip_y_m + g.thigh_m * np.sin(k["alpha_t"])]
    pedal = np.c_[g.crank_m * np.sin(np.deg2rad(phi)), g.crank_m * np.cos(np.deg2rad(phi))]
    assert np.allclose(np.hypot(*(pedal - knee).T), g.shank_m, atol=1e-9)
    thigh_dir = knee - [g.hip_x_m, g.hip_y_m]
    shank_dir = pedal - knee
    cos_k = (thigh_dir * shank_dir).sum(1) / (g.thigh_m * g.shank_m)
    assert np.allclose(np.abs(k["knee_flexion_deg"]), np.rad2deg(np.arccos(np.clip(cos_k, -1, 1))),
                       atol=1e-7)
    h = 1e-4
    up, dn = c.leg_kinematics(g, phi + h), c.leg_kinematics(g, phi - h)
    for q, dq in (("alpha_t", "dq_t"), ("alpha_s", "dq_s")):
        fd = np.unwrap(up[q] - dn[q]) / np.deg2rad(2 * h)
        assert np.allclose(k[dq], fd, atol=1e-6), q


@pytest.mark.parametrize("muscle,angles", [("quadriceps", (300.0, 20.0)), ("hamstrings", (20.0, 120.0)),
                                           ("gluteals", (0.0, 110.0))])
def test_hill_generator_is_the_bundled_cycling_model(muscle, angles):
    """At constant cadence with ideal switching, the generator's crank torque is
    pipeline.models.crank_torque_profile's for the same activation constants, with the group's
    strength set to the model's literature strength (scale factor 1)."""
    import dataclasses

    from pipeline.muscle import cycling as mc
    from pipeline.muscle.params import ActivationParams, default_cycling

    g = c.default_trial_spec().geometry
    m = c.default_trial_spec(muscle=muscle).muscle
    m1 = dataclasses.replace(m, strength_nm=c.hill._hill_group(muscle)[3])
    ours = c.hill_steady_state_profile(g, m1, *angles, n_per_rev=180)
    p = default_cycling()
    act = ActivationParams(m.delay_on_s, m.tau_rise_s, m.delay_off_s, m.tau_fall_s, a_min=c.HILL_A_MIN)
    p = dataclasses.replace(p, muscles=dataclasses.replace(p.muscles, activation=act))
    mg = mc.CyclingGeometry(g.thigh_m, g.shank_m, g.crank_m, g.hip_x_m, g.hip_y_m)
    model = mc.crank_torque_profile(mg, {muscle: angles}, p)["crank_torque_nm"].to_numpy()
    assert np.abs(model).max() > 1.0
    assert np.abs(ours - model).max() < 2e-3 * np.abs(model).max() + 1e-4


def test_hill_generator_strength_and_fatigue_scale_torque_exactly():
    """The normalised Hill dynamics do not depend on F0: doubling strength or halving the fatigue
    factor scales the net torque exactly, with the same random stream."""
    import dataclasses

    base = c.default_trial_spec()
    # the muscle ripple of the crank depends on the torque: hold it fixed for the comparison
    crank = {**base.crank, "ripple1_frac": 0.004, "ripple1_phase_deg": 30.0,
             "ripple1_start_c1_s": base.gate_on_c1_s, "ripple1_end_c1_s": base.gate_off_c1_s}
    fresh = c.simulate_trial(dataclasses.replace(base, crank=crank), np.random.default_rng(3))
    tired = c.simulate_trial(dataclasses.replace(base, crank=crank, fatigue=(0.5, 0.5, math.inf, 0.0)),
                             np.random.default_rng(3))
    strong = c.simulate_trial(dataclasses.replace(
        base, crank=crank, muscle=dataclasses.replace(base.muscle, strength_nm=2 * base.muscle.strength_nm)),
        np.random.default_rng(3))
    f = fresh.arrays["net_torque_r"]
    assert np.abs(f).max() > 1.0
    assert np.allclose(tired.arrays["net_torque_r"], 0.5 * f, rtol=1e-9, atol=1e-12)
    assert np.allclose(strong.arrays["net_torque_r"], 2.0 * f, rtol=1e-9, atol=1e-12)
    assert tired.truth["mean_power_w"] == pytest.approx(0.5 * fresh.truth["mean_power_w"], rel=1e-9)


def test_static_generator_still_selectable():
    """``muscle_model="static"`` is the former generator: torque = strength · activation ·
    force–length, checked against joint_moments at the samples."""
    import dataclasses

    spec = dataclasses.replace(c.default_trial_spec(), muscle_model="static")
    res = c.simulate_trial(spec, np.random.default_rng(5))
    a = res.arrays
    g = spec.geometry
    kin = c.leg_kinematics(g, np.mod(a["crank_deg"], 360.0))
    bursts = res.bursts
    level = c.activation(a["t_c1_s"], bursts["on_c1_s"], bursts["off_c1_s"], spec.muscle)
    act, _ = c.joint_moments(spec.muscle, level, kin, spec.passive_r, 0.0)
    q = c.generalised_forces(act, kin, None, g.thigh_m)
    tau = c.pedal_forces(kin, *q, np.mod(a["crank_deg"], 360.0), g.crank_m)["crank_torque_nm"]
    assert np.allclose(a["net_torque_r"], tau, atol=1e-9)
    hill = c.simulate_trial(c.default_trial_spec(), np.random.default_rng(5))
    assert not np.allclose(hill.arrays["net_torque_r"], a["net_torque_r"], atol=0.1)
    with pytest.raises(ValueError):
        c.simulate_trial(dataclasses.replace(spec, muscle_model="nope"), np.random.default_rng(5))


def test_hill_generator_uses_the_trials_bursts():
    """Activation follows the trial's actual switching packets: a burst that never ends keeps the
    muscle active, and moving the onset moves the torque."""
    import dataclasses

    never = c.simulate_trial(c.default_trial_spec(gate_off_c1_s=math.inf), np.random.default_rng(0))
    tail = never.arrays["t_c1_s"] > never.arrays["t_c1_s"][-1] - 1.2
    assert np.abs(never.arrays["net_torque_r"][tail]).max() > 1.0
    a = c.simulate_trial(c.default_trial_spec(), np.random.default_rng(0))
    b = c.simulate_trial(dataclasses.replace(c.default_trial_spec(), onset_deg=320.0), np.random.default_rng(0))
    assert a.truth["mean_power_w"] != pytest.approx(b.truth["mean_power_w"], rel=1e-3)
