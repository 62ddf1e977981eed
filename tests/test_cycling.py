"""Cycling stage units: filter, residual analysis, pedal gap, synchronisation edge cases.

Edge-case trials come from the simulator's building blocks (``default_trial_spec``), calibrated
with their own known transducers, so every expected value is the simulator's truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import signal as sps

from pipeline.cycling import sync
from pipeline.cycling.pedal import fill_potentiometer_gap
from pipeline.cycling.alignment import start_trial, synchronise_session
from pipeline.cycling.analysis import analyse_trial
from pipeline.cycling.passive import last_revolution_mask, passive_profile
from pipeline.cycling.results import PassiveChoice
from pipeline.cycling.signals import merge_trial
from pipeline.io.calibration import ChannelFit
from pipeline.io.recording import Recording
from pipeline.signal import butterworth_zero_lag, despike, residual_analysis
from pipeline.simulate import cycling as simc
from pipeline.study import Settings

PEZZACK = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pezzack.txt"


# ---------------------------------------------------------------------------------------------
# zero-lag Butterworth (Winter's double-pass correction)

def test_filter_zero_lag_on_a_step():
    fs = 250.0
    x = np.r_[np.zeros(500), np.ones(500)]
    y = butterworth_zero_lag(x, fs, 10.0, 4)
    # the 50 % point of the filtered step stays half-way between samples 499 and 500
    k = np.flatnonzero(y >= 0.5)[0]
    t50 = (k - 1) + (0.5 - y[k - 1]) / (y[k] - y[k - 1])
    assert t50 == pytest.approx(499.5, abs=0.01)
    # symmetric response: no phase lag
    assert np.allclose(y[:500], 1 - y[500:][::-1], atol=1e-9)


@pytest.mark.parametrize("cutoff, order", [(10.0, 4), (6.0, 2), (20.0, 4)])
def test_filter_minus_3db_at_stated_cutoff(cutoff, order):
    fs = 250.0
    t = np.arange(20000) / fs
    x = np.sin(2 * np.pi * cutoff * t)
    y = butterworth_zero_lag(x, fs, cutoff, order)
    mid = slice(5000, 15000)
    gain = np.sqrt(np.mean(y[mid] ** 2) / np.mean(x[mid] ** 2))
    assert 20 * np.log10(gain) == pytest.approx(-3.0103, abs=0.02)


# ---------------------------------------------------------------------------------------------
# spikes

@pytest.mark.parametrize("noise_n", [0.0, 0.2, 1.2])
def test_despike_finds_spikes_in_a_quantised_low_pass_recording(noise_n):
    """Pedal forces as Computer 2 records them: a smooth force, noise through the 25 Hz analogue
    filter and 12-bit steps of 0.59 N (the normal channel). Most samples then equal their
    running median exactly, which once left the robust scale at 0 and every spike in place."""
    rng = np.random.default_rng(4)
    fs = 250.0
    t = np.arange(3000) / fs
    b, a = sps.butter(2, 25.0, fs=fs)
    force = 60 + 25 * np.sin(2 * np.pi * 0.83 * t) + noise_n * sps.lfilter(b, a, rng.normal(0, 2.4, t.size))
    step = 0.59
    x = np.round(force / step) * step
    spiked = x.copy()
    where = [400, 1234, 2801]
    spiked[where] += [300.0, -150.0, 120.0]
    y, n = despike(spiked, 10.0)
    assert n == 3
    assert np.abs(y[where] - x[where]).max() < 2 * step + 3 * noise_n     # interpolated back
    assert np.array_equal(np.delete(y, where), np.delete(x, where))      # nothing else touched
    assert despike(x, 10.0)[1] == 0


def test_despike_keeps_a_sharp_genuine_turn():
    """A dynamometer reversing at its range end at 200 Hz (the torque of a simulated isokinetic
    trial at 30 °/s, 11 samples, ×1.2): its lowest sample departs from the 5-sample median by 1.1 N·m,
    over 10 A/D steps, but little from its neighbours' mean; not a spike. A single-sample spike
    of 1.5 N·m elsewhere is one."""
    turn = [2.01, -0.33, -2.46, -3.38, -4.24, -4.34, -3.40, -1.98, 0.06, 2.09, 3.03]
    step = 0.093                                                  # 12-bit torque steps
    x = np.round(np.r_[np.full(1000, 2.0), 1.2 * np.array(turn), np.full(989, 3.6)] / step) * step
    y, n = despike(x, 10.0, min_scale=step)      # the Biodex stage passes the A/D step
    assert n == 0
    spiked = x.copy()
    spiked[1500] += 1.5
    y, n = despike(spiked, 10.0, min_scale=step)
    assert n == 1 and y[1500] == pytest.approx(x[1500], abs=0.1)


# ---------------------------------------------------------------------------------------------
# residual analysis (Winter 1990)

def test_residual_analysis_on_a_known_band_plus_white_noise():
    rng = np.random.default_rng(3)
    fs = 250.0
    t = np.arange(5000) / fs
    clean = sum(a * np.sin(2 * np.pi * f * t + p)
                for a, f, p in ((10, 0.8, 0.1), (6, 2.0, 1.0), (4, 3.5, 2.0), (2, 5.0, 0.5)))
    sigma = 1.0
    noisy = clean + rng.normal(0, sigma, t.size)
    ra = residual_analysis(noisy, fs)
    a, _ = ra.noise_line
    assert a == pytest.approx(sigma, rel=0.1)        # the line's intercept is the noise RMS
    assert 5.0 < ra.cutoff_hz < 12.0                 # above the band, well below Nyquist
    err = butterworth_zero_lag(noisy, fs, ra.cutoff_hz) - clean
    assert np.sqrt(np.mean(err[100:-100] ** 2)) < 0.35 * sigma


def _read_pezzack(path: Path) -> pd.DataFrame:
    rows = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 4:
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                continue
    return pd.DataFrame(rows, columns=["time", "raw", "noisy", "accel"])


#: RMS error (rad/s²) of the Pezzack acceleration from the residual-analysis cut-off, measured
#: with this code (see the module docstring's note); the limit leaves a margin for platform noise.
PEZZACK_RMS_LIMIT = 6.0


@pytest.mark.skipif(not PEZZACK.is_file(), reason=f"external benchmark not found at {PEZZACK} "
                                                  "(../shared/data/ beside the repository)")
def test_residual_analysis_on_the_pezzack_benchmark():
    d = _read_pezzack(PEZZACK)
    assert len(d) == 142
    dt = float(np.median(np.diff(d["time"])))
    fs = 1.0 / dt
    ra = residual_analysis(d["noisy"].to_numpy(), fs)
    assert 2.0 < ra.cutoff_hz < 10.0
    smooth = butterworth_zero_lag(d["noisy"].to_numpy(), fs, ra.cutoff_hz)
    acc = np.gradient(np.gradient(smooth, dt), dt)
    inner = slice(5, -5)       # the first and last samples carry the filter's end effects
    rms = float(np.sqrt(np.mean((acc[inner] - d["accel"].to_numpy()[inner]) ** 2)))
    raw_acc = np.gradient(np.gradient(d["noisy"].to_numpy(), dt), dt)
    rms_raw = float(np.sqrt(np.mean((raw_acc[inner] - d["accel"].to_numpy()[inner]) ** 2)))
    print(f"Pezzack: cut-off {ra.cutoff_hz:.2f} Hz, acceleration RMS error {rms:.2f} rad/s² "
          f"(unfiltered {rms_raw:.1f})")
    assert rms < PEZZACK_RMS_LIMIT
    assert rms < 0.5 * rms_raw


# ---------------------------------------------------------------------------------------------
# pedal potentiometer gap

def _pot(beta_true, gap, rng):
    """Calibrated potentiometer reading: the angle where valid, garbage in the gap."""
    b = np.mod(beta_true, 360.0)
    garbage = 360.0 - b / gap * 350.0 + rng.uniform(-39, 39, b.size)
    return np.where(b >= gap, b, garbage) + rng.normal(0, 0.1, b.size)


def test_potentiometer_gap_at_the_start_of_the_file():
    rng = np.random.default_rng(5)
    fs = 250.0
    t = np.arange(3000) / fs
    # pedal-to-crank angle falls at the crank's rate with a pedal wobble; starts inside the gap
    beta = 5.0 - 300.0 * t + 15.0 * np.sin(2 * np.pi * 0.83 * t)
    reading = _pot(beta, 10.0, rng)
    p = fill_potentiometer_gap(reading, 10.0)
    in_gap = np.mod(beta, 360.0) < 10.0
    assert p.gap_mask[0] and in_gap[0]
    # the gap samples are found (one at a gap's edge may pass as valid: the wiper's return starts
    # from the true value) and valid samples are kept
    assert p.gap_mask[in_gap].mean() > 0.95
    assert (p.gap_mask & ~in_gap).sum() <= 2 * p.n_gaps
    err = (p.beta_deg - beta + 180.0) % 360.0 - 180.0
    assert np.abs(err - np.median(err)).max() < 1.5
    assert np.sqrt(np.mean((err - np.median(err))[in_gap] ** 2)) < 0.5
    assert abs(np.median(err)) < 0.2 or abs(abs(np.median(err)) - 360) < 0.2
    revs = 300.0 * t[-1] / 360.0
    assert abs(p.n_gaps - revs) <= 1.5


# ---------------------------------------------------------------------------------------------
# simulated single trials through the stage's functions

def _recordings(res: simc.TrialResult, spec: simc.TrialSpec) -> dict:
    volts = res.c2_volts
    data, units, fits = {}, {}, {}
    for j, ch in enumerate(simc.C2_CHANNELS):
        tr = spec.transducers.get(ch)
        if tr is None:
            data[ch], units[ch] = volts[:, j], "V"
        else:
            data[ch], units[ch] = tr.slope * volts[:, j] + tr.intercept, "N" if "pedal" not in ch else "deg"
            fits[ch] = ChannelFit(ch, tr.slope, tr.intercept, 1.0, 6)
    n2 = volts.shape[0]
    main = Recording(Path("c2"), "ads", res.c2_time0_s + np.arange(n2) / 250.0,
                     pd.DataFrame(data), units, {}, rate_hz=250.0, fits=fits)
    c = res.c1_columns
    c1 = Recording(Path("c1"), "c1", res.c1_time_ms / 1e3, pd.DataFrame({
        "crank": c["crank"] * simc.CRANK_DEG_PER_COUNT,
        "velocity": simc.VELOCITY_TRANSDUCER.slope * c["velocity"] + simc.VELOCITY_TRANSDUCER.intercept,
        "motor_current": c["motor_current"] * 1.0,
        "stim_q": c["stim_q"] * 1.0, "stim_h": c["stim_h"] * 1.0, "stim_g": c["stim_g"] * 1.0}),
        {"crank": "deg", "velocity": "rpm", "motor_current": "A", "stim_q": "count",
         "stim_h": "count", "stim_g": "count"}, {},
        fits={"crank": ChannelFit("crank", simc.CRANK_DEG_PER_COUNT, 0.0, 1.0, 4)})
    return {"main": main, "c1": c1}


def _row(spec, active=True):
    return pd.Series({"trial_id": f"{spec.subject}/{spec.session}/{spec.trial}",
                      "subject": spec.subject, "session": spec.session, "trial": spec.trial,
                      "active": int(active), "muscle": "quadriceps" if active else "",
                      "onset_deg": spec.onset_deg if active else np.nan,
                      "offset_deg": spec.offset_deg if active else np.nan})


def _process(spec, seed=1, edit=None, settings=None):
    """Simulate, (optionally) edit the C2 signals, and run the stage's steps on one trial."""
    settings = settings or Settings()
    res = simc.simulate_trial(spec, np.random.default_rng(seed))
    recs = _recordings(res, spec)
    if edit is not None:
        edit(recs["main"].data)
    tr = start_trial(_row(spec, spec.muscle is not None), recs, settings.cycling)
    return res, tr, settings


def _synchronise(trials, settings):
    cs = settings.cycling
    return synchronise_session(trials, drift_fit=cs.drift_fit, session_clock=cs.session_clock,
                               min_drift_trials=cs.min_drift_trials,
                               max_sync_residual_ms=settings.qa.max_sync_residual_ms)[0]


def _finish(tr, settings):
    [tr] = _synchronise([tr], settings)
    return merge_trial(tr, settings, 0.145)


def _passive(tr, settings, mask=None):
    return passive_profile(tr.signals, bin_deg=settings.cycling.profile_bin_deg,
                           stimulated_side=settings.cycling.stimulated_side, mask=mask)


def _last_revolution(tr, settings):
    return last_revolution_mask(tr.signals, passive_settle_s=settings.cycling.passive_settle_s)


def _analyse(tr, settings, passive, source, method, crank_m):
    cs = settings.cycling
    return analyse_trial(tr.row, tr.loaded.c1, tr.signals, PassiveChoice(passive, method, source),
                         crank_m=crank_m, stimulated_side=cs.stimulated_side,
                         power_revolutions=cs.power_revolutions,
                         profile_bin_deg=cs.profile_bin_deg, pulse_rate_hz=cs.pulse_rate_hz)


def _offset_error_ms(res, tr):
    t2, a = tr.loaded.time_s, tr.sync.alignment
    t1 = sync.c2_to_c1(t2[0], a.offset_s, tr.sync.drift, a.t_ref_s)
    return (t2[0] - t1 - res.truth["c2_minus_c1_s"]) * 1e3


def test_missing_switch_edge():
    spec = simc.default_trial_spec(drop_switch_edges=(3,))
    res, tr, st = _process(spec)
    assert tr.ok and tr.alignments.by_stim is not None       # resolved by the stimulation flag
    tr = _finish(tr, st)
    assert tr.sync.resolution == "stimulation"
    gaps = np.diff(tr.alignments.edges_s)
    assert gaps.max() > 1.8 * np.median(gaps)          # one revolution has no edge
    assert tr.sync.alignment.n_pairs <= tr.alignments.crossing_usable.sum() - 1
    assert abs(_offset_error_ms(res, tr)) < 1.0


def test_spurious_switch_edge():
    spec = simc.default_trial_spec()

    def glitch(data):
        v = data["switch"].to_numpy().copy()
        high = np.flatnonzero(v > 4.0)
        k = high[len(high) // 2]
        v[k:k + 2] = 0.02           # an 8 ms drop far from any true edge
        data["switch"] = v
    res, tr, st = _process(spec, edit=glitch)
    assert tr.ok
    tr = _finish(tr, st)
    assert abs(_offset_error_ms(res, tr)) < 1.0
    assert tr.sync.alignment.max_ms < 3.0    # the glitch is not paired


def test_computer1_stall_of_200_ms():
    spec = simc.default_trial_spec(stall_at_c1_s=1005.0, stall_ms=200.0)
    res, tr, st = _process(spec)
    assert res.truth["n_stalls"] == 1
    assert tr.ok and tr.loaded.c1.n_stalls == 1 and tr.loaded.c1.max_gap_ms >= 200.0
    tr = _finish(tr, st)
    assert abs(_offset_error_ms(res, tr)) < 1.0
    crank = tr.signals.crank_deg
    true = simc.true_crank_angle_deg({**res.truth}, res.arrays["t_c1_s"])
    err = crank - true
    ok = np.isfinite(err)
    assert np.sqrt(np.mean(err[ok] ** 2)) < 0.5
    assert tr.signals.in_stall.sum() >= 45        # 200 ms of Computer 2 samples flagged


def test_trial_with_no_switch_edges_is_a_clear_error():
    spec = simc.default_trial_spec()

    def no_switch(data):
        data["switch"] = np.full(len(data), 5.0)
    _, tr, _ = _process(spec, edit=no_switch)
    assert not tr.ok
    assert "no falling switch edges" in tr.error
    assert tr.qa and tr.qa[0]["status"] == "fail"


def test_hum_on_the_pedal_channels_is_removed():
    base = simc.default_trial_spec()
    hum = simc.default_trial_spec(hum_amplitude_v=0.03)
    out = {}
    for name, spec in (("clean", base), ("hum", hum)):
        res, tr, st = _process(spec, seed=4)
        tr = _finish(tr, st)
        p = tr.signals.right.pedal_abs_deg
        true = res.arrays["pedal_abs_r"]
        ok = np.isfinite(p)
        out[name] = (tr, float(np.sqrt(np.mean(((p - true + 180) % 360 - 180)[ok] ** 2))), res)
    tr_h, err_h, res_h = out["hum"]
    assert tr_h.signals.filters["shear_r"].hum_n > 1.0   # 0.03 V × 80 N/V ≈ 2.4 N before the notch
    assert tr_h.signals.right.pedal.hum_deg > 0.5       # 0.03 V × ~39°/V ≈ 1.2°
    assert err_h < 0.5                             # absolute pedal angle after the notch
    # forces after the notch and 10 Hz filter match the noise-free ones as well as without hum
    for name in ("clean", "hum"):
        tr, _, res = out[name]
        fx = tr.signals.right.fx_n
        ok = np.isfinite(fx)
        rms = np.sqrt(np.mean((fx - res.arrays["fx_r"])[ok][50:-50] ** 2))
        assert rms < 3.0, name


def test_passive_trial_gives_zero_net_power_and_active_power_matches_truth():
    st = Settings()
    res_p, tr_p, _ = _process(simc.default_trial_spec(muscle=None, trial=1), seed=7)
    res_a, tr_a, _ = _process(simc.default_trial_spec(trial=2), seed=8)
    tr_p, tr_a = (merge_trial(tr, st, 0.145) for tr in _synchronise([tr_p, tr_a], st))
    prof = _passive(tr_p, st)
    out_p = _analyse(tr_p, st, prof, "1", "trial", 0.145)
    out_a = _analyse(tr_a, st, prof, "1", "trial", 0.145)
    assert abs(out_p.power.mean_power_w) < 0.1
    truth = res_a.truth["mean_power_w"]
    # A whole passive trial subtracted: ≈0.1 W of measurement noise in the mean power (the noise-free
    # test below shows the computation itself is within 0.5 %).
    assert out_a.power.mean_power_w == pytest.approx(truth, abs=0.1)
    # the quadriceps in its firing window propels the crank
    assert truth > 0 and out_a.power.mean_power_w > 0
    on_err = (out_a.angles.stim_on_deg - res_a.truth["stim_on_true_deg"] + 180) % 360 - 180
    assert abs(on_err) <= out_a.speed.pulse_uncertainty_deg


@pytest.mark.parametrize("muscle, onset, offset", [("quadriceps", 300.0, 20.0),
                                                   ("hamstrings", 20.0, 120.0),
                                                   ("gluteals", 330.0, 80.0)])
def test_noise_free_power_matches_truth_with_either_passive_method(muscle, onset, offset):
    """Without measurement noise the computation itself must recover the truth's mean power.

    With the simulator's 1–1.5 N of pedal-force noise, a single passive revolution carries
    ~0.1 W of noise into every trial's mean power, so weak trials cannot all be within 2 %;
    this isolates the pipeline's own error (sync, resampling, gap fill, forces, torque, window).
    """
    st = Settings()
    quiet = dict(force_noise_v=0.0, pot_noise_v=0.0, n_spikes=0, drop_prob=0.0)
    res_p, tr_p, _ = _process(simc.default_trial_spec(muscle=None, trial=1, **quiet), seed=7)
    res_a, tr_a, _ = _process(simc.default_trial_spec(muscle=muscle, onset_deg=onset,
                                                      offset_deg=offset, trial=2, **quiet),
                              seed=8)
    tr_p, tr_a = (merge_trial(tr, st, 0.145) for tr in _synchronise([tr_p, tr_a], st))
    truth = res_a.truth["mean_power_w"]
    for method, passive in (("trial", _passive(tr_p, st)),
                            ("last_revolution",
                             _passive(tr_a, st, _last_revolution(tr_a, st)))):
        out_a = _analyse(tr_a, st, passive, "1", method, 0.145)
        # "trial": measured ≤ 0.1 %. "last_revolution": the muscle's force is still decaying in
        # the 12 s protocol's last revolution (0.5–1.2 s after the last pulse), and the method
        # takes that as passive: measured up to 0.62 % (weak hamstrings, 0.95 W).
        limit = 0.005 if method == "trial" else 0.01
        assert out_a.power.mean_power_w == pytest.approx(truth, rel=limit), method


def test_mean_power_standard_error_matches_the_scatter_over_noise_draws():
    """The per-trial SE of mean power (from the six revolutions' scatter and the passive
    profile's) against the SD of the mean power over independent noise draws of the same trial."""
    st = Settings()
    powers = {"trial": [], "last_revolution": []}
    ses = {"trial": [], "last_revolution": []}
    for k in range(12):
        res_p, tr_p, _ = _process(simc.default_trial_spec(muscle=None, trial=1), seed=100 + k)
        res_a, tr_a, _ = _process(simc.default_trial_spec(trial=2), seed=200 + k)
        tr_p, tr_a = (merge_trial(tr, st, 0.145) for tr in _synchronise([tr_p, tr_a], st))
        for method, passive in (("trial", _passive(tr_p, st)),
                                ("last_revolution",
                                 _passive(tr_a, st, _last_revolution(tr_a, st)))):
            out_a = _analyse(tr_a, st, passive, "1", method, 0.145)
            powers[method].append(out_a.power.mean_power_w - res_a.truth["mean_power_w"])
            ses[method].append(out_a.power.mean_power_se_w)
    for method in powers:
        sd = np.std(powers[method], ddof=1)
        ratio = np.median(ses[method]) / sd
        # 12 draws: the SD itself is known to about ±20 %; the SE from 6 revolutions to ±30 %
        assert 0.6 < ratio < 1.6, (method, ratio, sd)
    # one revolution of passive noise weighs more than a whole passive trial's
    assert np.median(ses["last_revolution"]) > 1.5 * np.median(ses["trial"])
