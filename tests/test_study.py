"""Study validation: settings, tables, paths; every problem reported at once with file and line."""

from __future__ import annotations

import pytest

from pipeline.study import Settings, load_study, parse_settings, require_study, StudyError


def test_tiny_study_loads_with_defaults(tiny_study):
    study = require_study(tiny_study)
    assert study.name == "tiny"
    assert study.problems == []
    s = study.settings
    # Seed defaults (raw-formats §5; seed 003 Table 4.3.6.1, §4.4.4).
    assert s.biodex.current_threshold_ma == 5.0
    assert s.biodex.torque_onset_threshold_nm == 0.1
    assert s.biodex.plateau_window_s == (0.5, 1.5)
    assert s.biodex.reference_angle_deg == 60.0 and s.biodex.reference_window_deg == 0.5
    assert s.qa.current_deviation_limit_pct == 7.0
    assert s.filter.order == 4 and s.filter.cutoff_hz == 10.0
    assert s.cycling.switch_angle_deg == 320.0
    assert s.cycling.power_revolutions == 6
    trials = study.trials
    assert list(trials["trial_id"]) == ["S01/isometric/1", "S01/isometric/2", "S01/cycling2/1"]
    assert trials["trial"].tolist() == [1, 2, 1]
    assert trials["active"].tolist() == [1, 0, 1]
    assert trials["angle_deg"].iloc[0] == 60.0
    assert trials["path"].iloc[0] == (tiny_study / "S01" / "iso_1.ads.gz").resolve()
    assert trials["path_c1"].iloc[0] is None
    assert trials["note"].tolist() == ["a", "b", "c"]  # extra columns carried
    assert trials["valid"].all()


def test_settings_override_and_cutoff_residual():
    settings, problems = parse_settings({"filter": {"cutoff_hz": "residual"},
                                         "biodex": {"min_stim_lead_ms": 100}})
    assert problems == []
    assert settings.filter.cutoff_hz == "residual"
    assert settings.biodex.min_stim_lead_ms == 100.0


def test_near_miss_names_suggest_the_key():
    _, problems = parse_settings({"biodex": {"current_threshold": 5}, "bidoex": {}})
    messages = [p.message for p in problems]
    assert any("did you mean 'current_threshold_ma'?" in m for m in messages)
    assert any("did you mean 'biodex'?" in m for m in messages)


def test_retired_setting_is_a_warning():
    settings, problems = parse_settings({"cycling": {"resample_hz": 250.0}})
    assert [p.key for p in problems] == ["cycling.resample_hz"]
    assert problems[0].warning and not problems[0].fatal
    assert "no longer used" in problems[0].message


@pytest.mark.parametrize("raw,key,fragment", [
    ({"biodex": {"treshold": 1}}, "biodex.treshold", "unknown key"),
    ({"bidoex": {}}, "bidoex", "unknown section"),
    ({"biodex": {"current_threshold_ma": "five"}}, "biodex.current_threshold_ma",
     "expected a number"),
    ({"biodex": {"rest_min_samples": 2.5}}, "biodex.rest_min_samples", "whole number"),
    ({"qa": {"current_deviation_limit_pct": -1}}, "qa.current_deviation_limit_pct",
     "below the minimum"),
    ({"cycling": {"passive_subtraction": "average"}}, "cycling.passive_subtraction",
     "is not one of"),
    ({"filter": {"cutoff_hz": "auto"}}, "filter.cutoff_hz", "neither a number nor 'residual'"),
    ({"biodex": {"plateau_window_s": [1.5, 0.5]}}, "biodex.plateau_window_s", "increasing"),
    ({"biodex": {"plateau_window_s": 0.5}}, "biodex.plateau_window_s", "a list of 2"),
    ({"cycling": {"switch_angle_deg": 400}}, "cycling.switch_angle_deg", "above the maximum"),
    ({"filter": {"order": True}}, "filter.order", "whole number"),
])
def test_bad_settings_name_the_key(raw, key, fragment):
    settings, problems = parse_settings(raw)
    assert len(problems) == 1
    assert problems[0].key == key and fragment in problems[0].message
    assert isinstance(settings, Settings)


def test_all_problems_reported_at_once(tiny_study):
    (tiny_study / "study.toml").write_text(
        '[biodex]\nnope = 1\ncurrent_threshold_ma = "x"\n[qa]\ncurrent_deviation_limit_pct = -3\n')
    text = (tiny_study / "trials.csv").read_text().splitlines()
    text[1] = text[1].replace("S01/iso_1.ads.gz", "S01/missing.ads")
    text[2] = text[2].replace(",0,60,", ",maybe,sixty,")
    text.append(text[3])  # duplicate of the cycling trial
    text.append("S01,isometric,9,../outside.ads,,calibration/S01_isometric.csv,1,60,0,,,,50,x")
    text.append("S09,isometric,3,/etc/passwd,,calibration/S01_isometric.csv,1,60,0,,,,50,x")
    (tiny_study / "trials.csv").write_text("\n".join(text) + "\n")
    study = load_study(tiny_study)
    messages = [str(p) for p in study.problems]
    expected = [
        ("study.toml", "unknown key 'biodex.nope'"),
        ("study.toml", "biodex.current_threshold_ma: expected a number"),
        ("study.toml", "qa.current_deviation_limit_pct: -3 is below the minimum"),
        ("trials.csv, line 2", "column 'file' 'S01/missing.ads' does not exist"),
        ("trials.csv, line 3", "column 'active': 'maybe' is not a whole number"),
        ("trials.csv, line 3", "column 'angle_deg': 'sixty' is not a number"),
        ("trials.csv, line 5", "duplicate trial S01/cycling2/1 (also on line 4)"),
        ("trials.csv, line 6", "'../outside.ads' resolves outside the study folder"),
        ("trials.csv, line 7", "subject 'S09' is not in subjects.csv"),
        ("trials.csv, line 7", "'/etc/passwd' is an absolute path"),
    ]
    for where, what in expected:
        assert any(m.startswith(where) and what in m for m in messages), (where, what, messages)
    assert len(study.fatal_problems) == 3  # the settings; the rest set single trials aside
    # Both rows of a duplicated trial are set aside: which one is right cannot be known.
    assert study.trials["valid"].tolist() == [False, False, False, False, False, False]
    with pytest.raises(StudyError):
        require_study(tiny_study)


def test_missing_required_column_is_fatal(tiny_study):
    text = (tiny_study / "trials.csv").read_text().replace("calibration,", "calib,", 1)
    (tiny_study / "trials.csv").write_text(text)
    study = load_study(tiny_study)
    assert [str(p) for p in study.fatal_problems] == [
        "trials.csv, line 1: missing required column(s) calibration"]


def test_cycling_trial_needs_computer1_log_and_muscle(tiny_study):
    text = (tiny_study / "trials.csv").read_text().replace(
        "S01/cyc_1.c1.txt", "").replace("quadriceps", "")
    (tiny_study / "trials.csv").write_text(text)
    study = load_study(tiny_study)
    messages = [str(p) for p in study.problems]
    assert "trials.csv, line 4: an active cycling trial needs 'muscle'" in messages
    assert "trials.csv, line 4: column 'file_c1' is empty" in messages


def test_missing_study_toml_and_bad_toml(tiny_study):
    (tiny_study / "study.toml").write_text("[study\n")
    assert "is not valid TOML" in str(load_study(tiny_study).fatal_problems[0])
    (tiny_study / "study.toml").unlink()
    assert "file not found" in str(load_study(tiny_study).fatal_problems[0])


def test_impossible_numbers_set_their_trial_aside_with_the_line(tiny_study):
    """Infinite and physically impossible values are per-row problems, not a stage's crash."""
    from pipeline.study import load_study

    path = tiny_study / "trials.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[1].split(",")
    row[header.index("angle_deg")] = "1e999"
    row[header.index("reference_current_ma")] = "0"
    lines[1] = ",".join(row)
    row = lines[2].split(",")
    row[header.index("velocity_dps")] = "-60"
    lines[2] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    study = load_study(tiny_study)
    messages = {(p.line, p.message) for p in study.problems}
    assert (2, "column 'angle_deg': '1e999' is not a finite number") in messages
    assert (2, "column 'reference_current_ma': '0' is outside the range of a stimulation current "
               "in mA (above 0 and at most 1000)") in messages
    assert (3, "column 'velocity_dps': '-60' is outside the range of a set speed in °/s "
               "(0 to 1000)") in messages
    assert not study.fatal_problems
    assert list(study.trials["valid"]) == [False, False, True]
