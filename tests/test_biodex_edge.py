"""Biodex edge cases through the whole stage: each gives a flagged row and a reason, no crash."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline import biodex
from pipeline import read
from pipeline.runner import run_stages
from pipeline.io import write_ads
from pipeline.simulate.common import CalibrationTable, values_to_counts
from pipeline.study import require_study
from tests.conftest import ANGLE, CURRENT, TORQUE
from tests.test_biodex import PULSE_S, contraction, staircase

CASES = {  # trial: (rate, amplitude N·m, stimulated, hum N·m)
    1: (1000, 0.0, False, 0.0),   # passive at 60°: the weight torque
    2: (1000, 18.0, False, 0.0),  # active trial in which the stimulator never fired
    3: (1000, 0.04, True, 0.0),   # a contraction too weak to cross 0.1 N·m
    4: (200, 18.0, True, 0.0),    # a 200 Hz file
    5: (1000, 18.0, True, 0.8),   # mains hum on torque
}
WEIGHT_NM = -1.5


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    root = tmp_path_factory.mktemp("edge") / "edge"
    root.mkdir()
    (root / "study.toml").write_text("")
    (root / "subjects.csv").write_text("subject\nS01\n")
    rng = np.random.default_rng(3)
    cal = CalibrationTable()
    cal.add("torque", TORQUE, [0, 20, 40, 60], rng, 0.0002)
    cal.add("angle", ANGLE, [0, 45, 90], rng, 0.0002)
    cal.add("current", CURRENT, [0, 100], rng, 0.0)
    cal.add_row("anatomical", 60, float(ANGLE.to_reading(60.0)))
    cal.write(root / "calibration" / "S01_isometric.csv")
    rows = []
    for trial, (rate, amp, stimulated, hum) in CASES.items():
        t = np.arange(int(9 * rate)) / rate
        torque = WEIGHT_NM + contraction(t, 2.0, 4.0, amp, rest_nm=0.0) if stimulated else (
            np.full(t.size, WEIGHT_NM))
        torque = torque + hum * np.sin(2 * np.pi * 50 * t) + rng.normal(0, 0.05, t.size)
        current = (staircase(t, 2.0, 2.0 + 69 * PULSE_S, 70.0)[0] if stimulated
                   else np.zeros(t.size))
        counts = np.column_stack([values_to_counts(torque, TORQUE),
                                  values_to_counts(current, CURRENT), np.full(t.size, 2048),
                                  values_to_counts(np.full(t.size, 60.0), ANGLE)])
        write_ads(root / "S01" / f"t{trial}.ads.gz",
                  {"subject": "S01", "session": "isometric", "trial": trial, "rate_hz": rate,
                   "time0_s": 20.0 * trial}, ["torque", "current", "voltage", "angle"], counts)
        rows.append(f"S01,isometric,{trial},S01/t{trial}.ads.gz,,calibration/S01_isometric.csv,"
                    f"{0 if trial == 1 else 1},60,0,,,,70")
    (root / "trials.csv").write_text(
        "subject,session,trial,file,file_c1,calibration,active,angle_deg,velocity_dps,muscle,"
        "onset_deg,offset_deg,reference_current_ma\n" + "\n".join(rows) + "\n")
    _, out = run_stages(require_study(root), [read.STAGE, biodex.STAGE],
                        tmp_path_factory.mktemp("edge-out"))
    return out


def table(processed, name):
    return pd.read_parquet(processed / f"{name}.parquet")


def test_no_stimulation_is_a_reported_failure(processed):
    qa = table(processed, "qa")
    row = qa[(qa["trial_id"] == "S01/isometric/2") & (qa["check"] == "stimulation")]
    assert row["status"].tolist() == ["fail"]
    assert "no stimulation found" in row["message"].iloc[0]
    trials = table(processed, "biodex_trials").set_index("trial")
    assert trials.loc[2, "n_contractions"] == 0 and not trials.loc[2, "included"]


def test_weak_contraction_flagged_with_reason(processed):
    c = table(processed, "biodex_contractions").set_index("trial")
    assert not c.loc[3, "included"]
    assert "never rose 0.1 N·m above rest" in c.loc[3, "exclusion_reason"]
    assert np.isnan(c.loc[3, "rise_delay_ms"])


def test_200_hz_file_gives_delays_on_its_5_ms_grid(processed):
    c = table(processed, "biodex_contractions").set_index("trial")
    assert c.loc[4, "included"]
    # Torque starts 40 ms after the first pulse at 2.000 s; the next 5 ms sample is above.
    assert c.loc[4, "rise_delay_ms"] == pytest.approx(45.0)
    assert c.loc[4, "net_torque_nm"] == pytest.approx(18.0, abs=0.1)


def test_hum_is_removed_and_flagged(processed):
    qa = table(processed, "qa")
    hum = qa[(qa["trial_id"] == "S01/isometric/5") & (qa["check"] == "mains_hum")]
    assert hum["status"].tolist() == ["warn"] and hum["value"].iloc[0] == pytest.approx(0.8,
                                                                                       abs=0.1)
    c = table(processed, "biodex_contractions").set_index("trial")
    assert c.loc[5, "included"]
    assert c.loc[5, "rise_delay_ms"] == pytest.approx(41.0, abs=2)
    assert c.loc[5, "net_torque_nm"] == pytest.approx(18.0, abs=0.1)
    # Weight torque came from the passive trial at the same angle.
    assert c.loc[5, "weight_torque_nm"] == pytest.approx(WEIGHT_NM, abs=0.05)
