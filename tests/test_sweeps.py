"""Sweeps of the searching strategy from the set firing angles (seed 003 §4.4.3; issue 10 item 4).

Hand-built trial tables whose sweeps are known from the protocol (an onset sweep holds the offset
while the onset varies, an offset sweep holds the onset), and a simulated study whose trials.csv
has its ``sweep`` column removed, against the simulator's own plan.
"""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline.cycling.sweeps import assign_sweeps, infer_sweeps
from pipeline.stats.stage import peak_data

P = None     # a passive trial: no muscle, no angles


def table(rows, subject="S01", session="cycling2", start=1):
    """trials.csv rows from (muscle, onset, offset) in trial order; ``P`` is a passive trial."""
    out = []
    for k, r in enumerate(rows, start=start):
        muscle, on, off = ("", np.nan, np.nan) if r is P else r
        out.append({"trial_id": f"{subject}/{session}/{k}", "subject": subject,
                    "session": session, "trial": k, "active": 0 if r is P else 1,
                    "muscle": muscle, "onset_deg": on, "offset_deg": off})
    return pd.DataFrame(out)


def sweeps_of(frame):
    return infer_sweeps(frame)["sweep"].tolist()


Q, H, G = "quadriceps", "hamstrings", "gluteals"


def test_small_example_pattern():
    """raw/example S01 cycling2: the quadriceps' first offset-sweep trial (240/20°) has the onset
    sweep's held offset — it is where the sweeps meet; the hamstrings' (305/105°) changes both
    angles and only starts the offset sweep."""
    t = table([P, (Q, 255, 20), (Q, 240, 20), (Q, 225, 20), (Q, 240, 20), (Q, 240, 50),
               (H, 320, 110), (H, 305, 110), (H, 290, 110), (H, 305, 105), (H, 305, 135),
               (G, 285, 35), (G, 270, 35), (G, 255, 35), (G, 270, 45), (G, 270, 75)])
    assert sweeps_of(t) == ["", "onset", "onset", "onset", "onset+offset", "offset",
                            "onset", "onset", "onset", "offset", "offset",
                            "onset", "onset", "onset", "offset", "offset"]
    assert (infer_sweeps(t)["reason"] == "").all()


def test_full_scale_pattern_with_revisits():
    """The full searching strategy: onsets 280 → 230 → 255 at offset 20 (every onset but the
    extremes visited twice), then offsets 10 → 60 → 40 at onset 245 (revisits too)."""
    onsets = [250 + r for r in (30, 25, 20, 15, 10, 5, 0, -5, -10, -15, -20, -15, -10, -5, 0, 5)]
    offsets = [40 + r for r in (-30, -25, -20, -15, -10, -5, 0, 5, 10, 15, 20, 15, 10, 5, 0)]
    rows = [P] + [(Q, on, 20) for on in onsets] + [P] + [(Q, 245, off) for off in offsets]
    got = sweeps_of(table(rows))
    assert got == [""] + ["onset"] * 16 + [""] + ["offset"] * 15
    # the same with the offset sweep starting at the held offset (20°): its first trial (245/20°)
    # follows 255/20° holding the offset, so it closes the onset sweep and opens the offset sweep
    offsets2 = [20, 25, 30, 35, 40, 35, 30]
    got = sweeps_of(table([(Q, on, 20) for on in onsets] + [(Q, 245, off) for off in offsets2]))
    assert got == ["onset"] * 16 + ["onset+offset"] + ["offset"] * 6


def test_junction_where_the_last_onset_is_the_held_onset():
    """The onset sweep ends at the offset sweep's held onset: only the offset changes at the
    step, so the onset sweep's last trial is also the offset sweep's first point."""
    got = sweeps_of(table([(Q, 260, 30), (Q, 245, 30), (Q, 230, 30), (Q, 230, 15), (Q, 230, 45)]))
    assert got == ["onset", "onset", "onset+offset", "offset", "offset"]


def test_repeated_angle_pairs_stay_in_the_sweep():
    # a repeat inside an onset sweep, and one inside an offset sweep
    got = sweeps_of(table([(Q, 250, 20), (Q, 240, 20), (Q, 240, 20), (Q, 230, 20),
                           (H, 300, 100), (H, 300, 120), (H, 300, 120), (H, 300, 140)]))
    assert got == ["onset"] * 4 + ["offset"] * 4
    # simulated S02 (small, seed 11): the onset sweep's last pair repeated as the offset sweep's
    # first: both copies hold the offset (onset curve) and the onset (offset curve)
    got = sweeps_of(table([(Q, 260, 30), (Q, 245, 30), (Q, 230, 30), (Q, 230, 30), (Q, 230, 60)]))
    assert got == ["onset", "onset", "onset+offset", "onset+offset", "offset"]


def test_both_angles_changing_starts_a_new_run_and_an_isolated_trial_is_reported():
    t = table([(Q, 250, 20), (Q, 240, 20), (Q, 230, 20), (Q, 200, 90), (Q, 235, 30),
               (Q, 235, 60)])
    res = infer_sweeps(t)
    assert res["sweep"].tolist() == ["onset", "onset", "onset", "", "offset", "offset"]
    reason = res["reason"].tolist()
    assert reason[:3] == ["", "", ""] and reason[4:] == ["", ""]
    assert "S01/cycling2/4" in reason[3] and "no sweep" in reason[3]
    assert "S01/cycling2/3" in reason[3] and "S01/cycling2/5" in reason[3]   # its neighbours
    # through assign_sweeps: one QA warning naming the trial
    tab, qa = assign_sweeps(t)
    assert len(qa) == 1
    assert qa[0]["trial_id"] == "S01/cycling2/4" and qa[0]["trial"] == 4
    assert (qa[0]["stage"], qa[0]["check"], qa[0]["status"]) == ("cycling", "sweep", "warn")
    assert tab["sweep_source"].tolist() == ["inferred"] * 3 + [""] + ["inferred"] * 2


def test_passive_trials_other_muscles_and_missing_angles_do_not_break_a_run():
    t = table([(Q, 250, 20), P, (H, 300, 100), (Q, 240, 20), (Q, np.nan, np.nan), P,
               (Q, 230, 20), (H, 290, 100), (Q, 230, 50), (H, 280, 100)])
    assert sweeps_of(t) == ["onset", "", "onset", "onset", "", "", "onset+offset", "onset",
                            "offset", "onset"]
    assert not assign_sweeps(t)[1]           # nothing to warn about


def test_order_is_the_trial_number_not_the_row_order():
    t = table([(Q, 255, 20), (Q, 240, 20), (Q, 225, 20), (Q, 240, 20), (Q, 240, 50)])
    shuffled = t.iloc[[3, 0, 4, 2, 1]]
    assert infer_sweeps(shuffled)["sweep"].loc[t.index].tolist() == \
        ["onset", "onset", "onset", "onset+offset", "offset"]


def test_angles_equal_modulo_360():
    """Onsets around TDC (350° … 5°) and an offset entered as 360 or 0 are one held angle."""
    got = sweeps_of(table([(G, 350, 0), (G, 355, 360), (G, 0, 0), (G, 5, 0)]))
    assert got == ["onset"] * 4


def test_fixed_angle_session_is_not_searched_and_sessions_and_subjects_stay_apart():
    fatigue = table([P] + [(Q, 300, 20)] * 6, session="cycling1")
    # S01 cycling2 ends at 230/20 and cycling3 starts at 230/50: across sessions this would look
    # like an offset sweep; S02's first trial likewise continues nothing of S01's
    day2 = table([(Q, 250, 20), (Q, 240, 20), (Q, 230, 20)], session="cycling2")
    day3 = table([(Q, 230, 50), (Q, 200, 10), (Q, 190, 10)], session="cycling3")
    other = table([(Q, 220, 20), (Q, 220, 35)], subject="S02")
    res = infer_sweeps(pd.concat([fatigue, day2, day3, other], ignore_index=True))
    assert res["sweep"].tolist() == [""] * 7 + ["onset"] * 3 + ["", "onset", "onset"] + \
        ["offset"] * 2
    assert (res["reason"].iloc[:7] == "").all()                  # cycling1: not searched
    assert "S01/cycling3/1" in res["reason"].iloc[10]            # searched, fits no sweep


def test_explicit_sweep_column_overrides():
    t = table([(Q, 255, 20), (Q, 240, 20), (Q, 225, 20), (Q, 240, 20), (Q, 240, 50),
               (Q, 200, 90), (Q, 180, 90)])
    t["sweep"] = ["", "onset", " Onset ", "offset", np.nan, "sideways", "onset"]
    tab, qa = assign_sweeps(t)
    assert tab["sweep"].tolist() == ["onset", "onset", "onset", "offset", "offset", "onset",
                                     "onset"]
    assert tab["sweep_source"].tolist() == ["inferred", "trials.csv", "trials.csv", "trials.csv",
                                            "inferred", "inferred", "trials.csv"]
    # "sideways" is reported and ignored (200/90 → 180/90 is an onset sweep of two trials)
    assert len(qa) == 1 and qa[0]["trial_id"] == "S01/cycling2/6"
    assert "sideways" in qa[0]["message"] and qa[0]["status"] == "warn"
    # an explicit value on a trial that fits no sweep silences that warning
    iso = table([(Q, 250, 20), (Q, 240, 20), (Q, 200, 90), (Q, 235, 30), (Q, 235, 60)])
    assert len(assign_sweeps(iso)[1]) == 1
    iso["sweep"] = ["", "", "onset", "", ""]
    tab, qa = assign_sweeps(iso)
    assert not qa and tab["sweep"].tolist() == ["onset", "onset", "onset", "offset", "offset"]


def test_peak_data_takes_a_junction_into_both_regressions():
    t = pd.DataFrame({"trial_id": ["a", "b", "c", "d", "e"], "subject": "S01",
                      "session": "cycling2", "trial": [1, 2, 3, 4, 5], "muscle": Q,
                      "active": 1, "included": True,
                      "sweep": ["onset", "onset", "onset+offset", "offset", ""],
                      "stim_on_deg": [250.0, 240.0, 230.0, 230.0, 230.0],
                      "stim_off_deg": [20.0, 20.0, 20.0, 40.0, 60.0],
                      "mean_power_w": [1.0, 2.0, 3.0, 4.0, 5.0]})
    on, _ = peak_data(t, Q, "onset", "measured")
    off, _ = peak_data(t, Q, "offset", "measured")
    assert on["trial_id"].tolist() == ["a", "b", "c"]
    assert off["trial_id"].tolist() == ["c", "d"]
    assert off["angle_deg"].tolist() == [20.0, 40.0]


# ---------------------------------------------------------------------------------------------
# Through the stage, on a simulated study without the sweep column


SEED = 11


@pytest.fixture(scope="module")
def nosweep(tmp_path_factory):
    """A simulated study (3 subjects, small) whose trials.csv lost its ``sweep`` column and one
    junction trial's Computer 2 file, processed by the cycling stage."""
    from pipeline import read
    from pipeline import cycling
    from pipeline.runner import run_stages
    from pipeline.simulate import simulate_study
    from pipeline.study import require_study

    base = tmp_path_factory.mktemp("sweeps")
    sim = simulate_study(base / "sim", n_subjects=3, seed=SEED, scale="small")
    study = base / "nosweep"
    shutil.copytree(sim, study, ignore=shutil.ignore_patterns("truth"))
    plan = pd.read_csv(sim / "trials.csv", dtype=str, keep_default_na=False)
    cyc = plan[plan["session"].str.startswith("cycling")]
    cyc.drop(columns=["sweep"]).to_csv(study / "trials.csv", index=False)
    # a junction whose offset sweep has one more trial, which changes the onset from the onset
    # sweep's: without the junction that trial would be isolated
    a = cyc.assign(on=cyc["onset_deg"], off=cyc["offset_deg"])
    victim = None
    for i in range(1, len(a) - 2):
        prev, j, nxt, after = a.iloc[i - 1], a.iloc[i], a.iloc[i + 1], a.iloc[i + 2]
        if (j["sweep"] == "offset" and prev["sweep"] == "onset" and prev["off"] == j["off"]
                and prev["on"] != j["on"] and nxt["sweep"] == "offset" and nxt["on"] == j["on"]
                and after["sweep"] != "offset" and prev["muscle"] == j["muscle"] == nxt["muscle"]):
            victim, orphan = j, nxt
            break
    assert victim is not None, "the simulated study has no junction to remove"
    (study / victim["file"]).unlink()
    ctx, processed = run_stages(require_study(study), [read.STAGE, cycling.STAGE],
                                base / "processed")
    trials = pd.read_parquet(processed / "cycling_trials.parquet")
    qa = pd.read_parquet(processed / "qa.parquet")
    return dict(sim=sim, plan=plan, trials=trials, qa=qa, ctx=ctx,
                victim=f"{victim['subject']}/{victim['session']}/{victim['trial']}",
                orphan=f"{orphan['subject']}/{orphan['session']}/{orphan['trial']}")


def _truth_sweeps(plan):
    p = plan[plan["session"].str.startswith("cycling")]
    return pd.Series(p["sweep"].to_numpy(), index=p["subject"] + "/" + p["session"] + "/"
                     + p["trial"])


def test_stage_infers_the_simulators_sweeps(nosweep):
    t = nosweep["trials"].set_index("trial_id")
    truth = _truth_sweeps(nosweep["plan"]).reindex(t.index)
    assert nosweep["victim"] in nosweep["ctx"].failed_trials      # its file is gone
    assert nosweep["victim"] not in t.index
    assert len(t) == len(truth) and truth.notna().all()
    same = t["sweep"] == truth
    junction = t["sweep"] == "onset+offset"
    # everywhere the simulator's label, except at junctions, which the simulator calls "offset"
    # (or, with the pair repeated, the onset sweep's copy "onset")
    assert (same | junction).all()
    assert truth[junction].isin(["onset", "offset"]).all() and junction.sum() >= 1
    assert ((t["sweep"] != "") == (t["sweep_source"] == "inferred")).all()
    assert (t.loc[t["session"] == "cycling1", "sweep"] == "").all()
    # every active trial of sessions 2 and 3 is in a sweep, the failed junction's neighbour too
    act = t[(t["active"] == 1) & (t["session"] != "cycling1")]
    assert (act["sweep"] != "").all()
    assert t.at[nosweep["orphan"], "sweep"] == "offset"
    # ... which needs the failed trial's trials.csv row: without it the neighbour fits no sweep
    plan = nosweep["plan"]
    plan = plan[plan["session"].str.startswith("cycling")].assign(
        trial_id=lambda p: p["subject"] + "/" + p["session"] + "/" + p["trial"])
    alone = infer_sweeps(plan[plan["trial_id"] != nosweep["victim"]])
    assert alone.loc[plan["trial_id"] == nosweep["orphan"], "sweep"].item() == ""
    qa = nosweep["qa"]
    assert not (qa["check"] == "sweep").any()


def test_stage_peak_angles_without_the_sweep_column(nosweep):
    """The pooled regressions from the inferred sweeps against the simulator's truth (the mean of
    the subject-days' optima), beside the same regressions from the simulator's own labels (what
    the explicit column gave): as many maxima, and errors no larger (pipeline/cycling/sweeps.py)."""
    from pipeline.stats.settings import StatsSettings
    from pipeline.stats.stage import peak_angles

    trials = nosweep["trials"]
    opt = pd.read_parquet(nosweep["sim"] / "truth" / "cycling_optimum.parquet")
    truth = {(m, "onset"): g["best_onset_deg"].mean() for m, g in opt.groupby("muscle")}
    truth |= {(m, "offset"): g["best_offset_deg"].mean() for m, g in opt.groupby("muscle")}
    explicit = trials.assign(sweep=trials["trial_id"].map(_truth_sweeps(nosweep["plan"])))
    errors = {}
    for label, frame in (("inferred", trials), ("explicit", explicit)):
        peaks, _, _ = peak_angles({"cycling_trials": frame}, StatsSettings(), [])
        pooled = peaks[peaks["scope"] == "pooled"].set_index(["muscle", "sweep"])
        assert len(pooled) == 6
        errors[label] = pd.Series({k: abs((pooled.at[k, "peak_mod360_deg"] - v + 180) % 360 - 180)
                                   for k, v in truth.items()})
    print(pd.DataFrame(errors).round(2))
    inferred, explicit = errors["inferred"], errors["explicit"]
    assert inferred.notna().sum() >= explicit.notna().sum() >= 3
    both = inferred.notna() & explicit.notna()
    assert inferred[both].mean() <= explicit[both].mean() + 1.0
