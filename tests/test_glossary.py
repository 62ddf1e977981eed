"""The report's column definitions (pipeline/report/glossary.py).

The parser of docs/methods.md, the packaged JSON it writes, and that methods.md defines every
column a run writes.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq

from pipeline.report import glossary
from pipeline.report.glossary import MAX_CHARS, column_definitions, definition, lookup, to_json

METHODS = Path(__file__).resolve().parents[1] / "docs" / "methods.md"


# --- the committed JSON --------------------------------------------------------------------
def test_committed_json_is_what_methods_md_gives():
    expected = to_json(column_definitions(METHODS.read_text(encoding="utf-8")))
    committed = glossary.JSON_PATH.read_text(encoding="utf-8")
    assert committed == expected, (
        "pipeline/report/column_definitions.json is stale: docs/methods.md changed without "
        "regenerating it; run `make glossary` (python -m pipeline.report.glossary docs/methods.md)")


def test_json_layout_sorted_indent_1_trailing_newline():
    text = glossary.JSON_PATH.read_text(encoding="utf-8")
    data = json.loads(text)
    assert list(data) == sorted(data)
    assert text.endswith("}\n") and text.startswith('{\n "')


def test_definition_reads_the_packaged_json():
    data = json.loads(glossary.JSON_PATH.read_text(encoding="utf-8"))
    assert definition(None, "trial_id") == data["trial_id"]
    assert definition("inventory", "r2_torque") == data["r2_<channel>"]
    assert definition("no_such_table", "no_such_column") is None


# --- the parser, on hand-written snippets ----------------------------------------------------
def test_markdown_table_whose_header_is_column():
    md = ("## 2. The `inventory` table\n\n"
          "| column | meaning |\n|---|---|\n"
          "| `trial_id` | `subject/session/trial` |\n"
          "| `c1_duration_s`, `c1_time0_s` | cycling: **first** and *last* packet |\n\n"
          "| key | default | meaning |\n|---|---|---|\n| `alpha` | 0.05 | significance |\n")
    d = column_definitions(md)
    assert d == {"trial_id": "subject/session/trial",
                 "c1_duration_s": "cycling: first and last packet",
                 "c1_time0_s": "cycling: first and last packet"}


def test_column_list_groups_and_names_without_definition():
    md = ("`stats_anova` columns: `analysis, dv` (what was tested), `F`, `df1, df2` (uncorrected), "
          "`time_s` from the first sample, `p` (the one used). Later `other` (not a column).\n")
    d = column_definitions(md)
    assert d == {"analysis": "what was tested", "dv": "what was tested",
                 "df1": "uncorrected", "df2": "uncorrected",
                 "time_s": "from the first sample", "p": "the one used"}


def test_a_list_goes_on_over_lines_that_start_with_a_name():
    md = ("`stats_peak_angles` columns: `form` (the fatigue term,\n"
          "`fatigue_form`: `multiplicative` or `additive`), `b` (W/deg²).\n"
          "`stats_peak_terms` (pooled fits): `c_w` (c_i, W).\n")
    d = column_definitions(md)
    assert d == {"form": "the fatigue term, fatigue_form: multiplicative or additive",
                 "b": "W/deg²", "c_w": "c_i, W"}


def test_list_after_columns_of_and_after_columns_colon():
    md = ("### 7.4 Peaks (`stats_peak_angles`, `stats_peak_terms`)\n\n"
          "Columns of `stats_peak_terms`: `c_w` (c_i, W).\n\n"
          "Rows per fit. Columns: `a` (W/deg; see [Kirkup](http://x.org/k)), `b` (W/deg²).\n")
    d = column_definitions(md)
    assert d == {"c_w": "c_i, W", "a": "W/deg; see Kirkup", "b": "W/deg²"}


def test_block_opening_with_a_table_name_and_a_note():
    md = ("**`cycling_sessions`** (one row per session): `n_trials` (trials, also failed ones).\n"
          "`stats_exclusions`: `analysis, dv`, `missing_levels` (levels without a value).\n"
          "* `biodex_trace` (for the figure; every 2nd sample): `knee_deg` (knee angle, deg).\n")
    d = column_definitions(md)
    assert d == {"n_trials": "trials, also failed ones",
                 "missing_levels": "levels without a value",
                 "knee_deg": "knee angle, deg"}


def test_bullets_colon_dash_group_and_formula():
    md = ("### 6.5 Forces (`kinetics`)\n\n"
          "* `mean_power_se_w` (not in the thesis): the standard error of the mean power.\n"
          "* `se_delta_deg` — delta method.\n"
          "* `boot_ci_low_deg, boot_ci_high_deg`: percentile bootstrap over subjects;\n"
          "* `error_a_deg = |1/(2b)|·SE_a`: Eq. 4.4.4.5, a magnitude;\n"
          "* Passive (`cycling.passive_subtraction`): `trial` — binned means.\n")
    d = column_definitions(md)
    assert d == {"mean_power_se_w": "the standard error of the mean power (not in the thesis).",
                 "se_delta_deg": "delta method.",
                 "boot_ci_low_deg": "percentile bootstrap over subjects",
                 "boot_ci_high_deg": "percentile bootstrap over subjects",
                 "error_a_deg": "error_a_deg = |1/(2b)|·SE_a: Eq. 4.4.4.5, a magnitude"}


def test_same_column_in_two_tables_keeps_the_first_and_qualifies_both():
    md = ("## 2. The `inventory` table\n\n| column | meaning |\n|---|---|\n"
          "| `n_samples` | data lines in the ADS file |\n| `trial` | trial number |\n\n"
          "### 5.3 Weight (`biodex_weight`)\n\n| column | meaning |\n|---|---|\n"
          "| `n_samples` | samples fitted |\n| `trial` | trial number |\n\n"
          "`stats_peak_points` (pooled fits): `trial` (the count from the sweep's start).\n")
    d = column_definitions(md)
    assert d == {"n_samples": "data lines in the ADS file",
                 "inventory.n_samples": "data lines in the ADS file",
                 "biodex_weight.n_samples": "samples fitted",
                 "trial": "trial number",
                 "inventory.trial": "trial number",
                 "biodex_weight.trial": "trial number",
                 "stats_peak_points.trial": "the count from the sweep's start"}
    assert lookup(d, "biodex_weight", "n_samples") == "samples fitted"
    assert lookup(d, "cycling_crank", "n_samples") == "data lines in the ADS file"
    assert lookup(d, None, "trial") == "trial number"


def test_a_markdown_table_belongs_to_the_table_the_paragraph_before_names():
    md = ("### 6.6 Tables\n**`cycling_trials`** (one row per trial):\n\n"
          "| column | definition |\n|---|---|\n| `status` | `ok` or `failed` |\n\n"
          "## 3. The `qa` table\n\nColumns: `status` (`pass`, `warn`, `fail`).\n")
    d = column_definitions(md)
    assert d["cycling_trials.status"] == "ok or failed"
    assert d["qa.status"] == "pass, warn, fail"
    assert d["status"] == "ok or failed"


def test_braces_expand_and_wildcards_match():
    md = ("| column | meaning |\n|---|---|\n"
          "| `n_pedal_gaps_{r,l}` | gaps filled |\n| `r2_<channel>` | R² of the line |\n"
          "| `spikes_*` | spikes replaced |\n")
    d = column_definitions(md)
    assert d["n_pedal_gaps_r"] == d["n_pedal_gaps_l"] == "gaps filled"
    assert lookup(d, "inventory", "r2_shear_l") == "R² of the line"
    assert lookup(d, "cycling_trials", "spikes_normal_r") == "spikes replaced"
    assert lookup(d, "inventory", "r2") is None


def test_long_definitions_cut_at_a_sentence_end_and_stay_one_line():
    first = "One sentence of forty characters or so, e.g. this."
    long = first + " " + "Second sentence is long " * 20 + "."
    md = f"| column | meaning |\n|---|---|\n| `x` | {long} |\n* `y`: a\n  wrapped   bullet.\n"
    d = column_definitions(md)
    assert d["x"] == first
    assert d["y"] == "a wrapped bullet."
    words = "word " * 100
    assert len(column_definitions(f"* `z`: {words}\n")["z"]) <= MAX_CHARS + 2


# --- methods.md defines every column a run writes -------------------------------------------
def test_every_column_of_every_table_has_a_definition(simulated_processed):
    definitions = column_definitions(METHODS.read_text(encoding="utf-8"))
    tables = sorted(simulated_processed.glob("*.parquet"))
    assert tables, f"no tables in {simulated_processed}"
    missing = [f"{path.stem}.{column}" for path in tables
               for column in pq.read_schema(path).names
               if lookup(definitions, path.stem, column) is None]
    assert not missing, (f"{len(missing)} columns have no definition in docs/methods.md (add them "
                         "to the section about their table, then run `make glossary`): "
                         + ", ".join(missing))
