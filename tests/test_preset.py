"""`[study] preset = "thesis"`: every deliberate departure from seed 003 goes back to the thesis."""

from __future__ import annotations

from click.testing import CliRunner

from pipeline.cli import main
from pipeline.study import Settings, parse_settings

#: the thesis's choices, typed from seed 003 (and seed 000 for the lead), not from the code
THESIS = {
    ("biodex", "min_stim_lead_ms"): 100.0,        # 003 §4.3.7
    ("cycling", "velocity_source"): "ergometer",  # 003 §4.4.4: interpolated velocity signal
    ("cycling", "session_clock"): "trial",        # 003 §4.4.3: each trial on its own pulses
    ("cycling", "drift_fit"): "none",             # no clock drift in the thesis
    ("stats", "fatigue_form"): "additive",        # Eq. 4.4.4.3 as printed
    ("stats", "trial_count_from"): "day",         # "each trial throughout a day's experiment"
    ("stats", "angle_source"): "set",             # the panel's firing angles
    ("stats", "regression_unit"): "trial",        # 003 §4.3.8 SPSS on trials
}


def test_thesis_preset_sets_every_thesis_choice():
    settings, problems = parse_settings({"study": {"preset": "thesis"}})
    assert problems == []
    default = Settings()
    for (section, key), value in THESIS.items():
        assert getattr(getattr(settings, section), key) == value, (section, key)
        assert getattr(getattr(default, section), key) != value, f"{section}.{key} already thesis"
    # nothing else changes
    changed = {(sec, k) for sec, body in settings.as_dict().items() for k, v in body.items()
               if v != default.as_dict()[sec][k] and (sec, k) != ("study", "preset")}
    assert changed == set(THESIS)


def test_a_key_in_study_toml_wins_over_the_preset():
    settings, problems = parse_settings({"study": {"preset": "thesis"},
                                         "biodex": {"min_stim_lead_ms": 250.0}})
    assert problems == []
    assert settings.biodex.min_stim_lead_ms == 250.0
    assert settings.stats.fatigue_form == "additive"


def test_unknown_preset_is_an_error_naming_the_key():
    _, problems = parse_settings({"study": {"preset": "thesys"}})
    assert len(problems) == 1 and problems[0].key == "study.preset"
    assert "did you mean 'thesis'" in problems[0].message


def test_nmes_settings_marks_every_departure():
    out = CliRunner().invoke(main, ["settings"]).output
    lines = out.splitlines()
    for (section, key), value in THESIS.items():
        at = next(i for i, line in enumerate(lines) if line.startswith(f"{key} = "))
        shown = f'"{value}"' if isinstance(value, str) else str(value)
        assert f'thesis (preset = "thesis"): {shown} — ' in lines[at + 1], key
    assert sum('thesis (preset = "thesis")' in line for line in lines) == len(THESIS)
