"""Coverage of the peak-firing-angle interval (issue 6 "done when"; seed 003 §4.4.4).

Sixty simulated cycling sessions (subject-days) of the quadriceps, each with an onset sweep and
an offset sweep of the full searching strategy (docs/simulator_cycling.md §3). Power comes
straight from the simulator's generative model — :func:`steady_state_power_w` of that subject's
leg, muscle and passive parameters at the true switching angle (set + the switching lag +
jitter), times the session's fatigue e^(−rate·(trial−1)), plus white noise of 0.14 W, the SD of
the measured minus true mean power found on a full-scale simulated study — so the true optimum
(:func:`best_onset_deg` / :func:`optimum_firing_angles`, golden-section on the noise-free model)
is known independently of the fit. Each sweep is fitted per session with Eq. 4.4.4.3
(multiplicative fatigue, the default); the reported 95 % delta-method interval must contain the
true peak in 90–99 % of the sweeps and the mean error must be small against the SE.

Measured when written (seed 11): all 120 sweeps have a maximum; coverage 0.958 (offset 0.967,
onset 0.950); mean error −1.18° against a median SE of 3.52° (bias/SE −0.34; onset −2.46°
mean but −0.71° median: a few extrapolated onset peaks in the tail), offset +0.09°. The power is
only approximately quadratic in the firing angle, which is why the onset sweeps are a little
biased.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.simulate import cycling as sc
from pipeline.simulate import make_subjects
from pipeline.stats.peaks import peak_regression

N_SESSIONS = 60
NOISE_W = 0.14


#: The generator only has to give power-vs-angle curves with a known optimum; the simulator's
#: static muscle law does that 50× faster than the Hill model, and coverage is a property of the
#: statistics, not of the muscle law.
GENERATOR = "static"


def simulate_sessions(n: int, seed: int = 11):
    lag = sc.expected_switch_lag_deg()
    out = []
    for i, spec in enumerate(make_subjects(n, seed)):
        rng = np.random.default_rng([seed, i])
        geom = sc.feasible_hip(sc.LegGeometry(spec.thigh_length_m, spec.shank_length_m,
                                              spec.crank_length_m, spec.hip_x_m, spec.hip_y_m))
        mp = sc.subject._subject_muscles(rng, geom)["quadriceps"]
        passive = sc.subject._passive(rng, spec, geom)
        _, arc_b = sc.positive_arc(geom, mp, passive, GENERATOR)
        off0 = float(sc.round5(arc_b - 15.0))
        first = sc.best_onset_deg(geom, mp, passive, off0 + lag, model=GENERATOR)
        chosen = float(sc.round5(first[0] - lag + rng.normal(0, 4)))
        best = sc.optimum_firing_angles(geom, mp, passive, off0 + lag, chosen + lag, best_onset=first,
                                        model=GENERATOR)
        rate = rng.uniform(0.002, 0.005)
        trial = 1 + int(rng.integers(0, 10))
        for sweep, truth, offsets, power in (
                ("onset", first[0], sc.ONSET_SWEEP["full"],
                 lambda x: sc.steady_state_power_w(geom, mp, passive, x, off0 + lag,
                                                   model=GENERATOR)),
                ("offset", best["best_offset_deg"], sc.OFFSET_SWEEP["full"],
                 lambda x: sc.steady_state_power_w(geom, mp, passive, chosen + lag, x,
                                                   model=GENERATOR))):
            centre = sc.round5(truth - lag + rng.normal(0, 6))
            rows = []
            for r in offsets:
                x = (centre + r + lag + rng.normal(0, 1.0)) % 360.0
                p = power(x) * math.exp(-rate * (trial - 1)) + rng.normal(0, NOISE_W)
                rows.append({"angle_deg": x, "power_w": p, "trial": float(trial),
                             "group": f"{spec.subject}/cycling2", "subject": spec.subject,
                             "session": "cycling2"})
                trial += 1
            out.append((sweep, truth, pd.DataFrame(rows)))
    return out


def test_peak_interval_coverage():
    results = []
    for sweep, truth, frame in simulate_sessions(N_SESSIONS):
        row, _, _ = peak_regression(frame, muscle="quadriceps", sweep=sweep, scope="subject_day")
        if not np.isfinite(row["peak_deg"]):
            continue
        err = (row["peak_deg"] - truth + 180.0) % 360.0 - 180.0
        half = row["ci_high_deg"] - row["peak_deg"]
        results.append({"sweep": sweep, "err": err, "se": row["se_delta_deg"],
                        "covered": abs(err) <= half})
    res = pd.DataFrame(results)
    for sweep, g in res.groupby("sweep"):
        print(f"\n{sweep}: {len(g)} sweeps, coverage {g['covered'].mean():.3f}, mean error "
              f"{g['err'].mean():+.2f}°, median error {g['err'].median():+.2f}°, median SE "
              f"{g['se'].median():.2f}°", end="")
    coverage = res["covered"].mean()
    bias_over_se = res["err"].mean() / res["se"].median()
    print(f"\npeak-angle coverage {coverage:.3f} over {len(res)} sweeps of {N_SESSIONS} sessions; "
          f"mean error {res['err'].mean():+.2f}°, median SE {res['se'].median():.2f}°, "
          f"bias/SE {bias_over_se:+.3f}")
    assert len(res) >= 100                     # ≥ 50 sessions, nearly every sweep has a peak
    assert 0.90 <= coverage <= 0.99
    assert abs(bias_over_se) < 0.5                         # mean error, outliers included
    assert abs(res["err"].median()) / res["se"].median() < 0.25
    z = res["err"] / res["se"]
    assert 0.7 < z.std() < 1.3                  # the SE is the right size, not just wide
