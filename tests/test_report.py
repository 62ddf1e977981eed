"""The report's building blocks (pipeline.render, pipeline.report): readable headers, numbers to
their precision, decimation that keeps spikes, headings with ids in a contents list, numbered
figures with vector files, byte-identical pages whatever the worker count."""

from __future__ import annotations

import hashlib
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from pipeline.render import (Report, Tables, column_label, display_points, format_p,
                             format_values, number_figures, slug)
from pipeline.report import _prose, _structure, build_report
from pipeline.tables import UserError

from .conftest import run_cli


def test_heading_ids_treat_dashes_and_accents_as_text():
    assert slug("Peak firing angles (Eq. 4.4.4.3–4.4.4.6)") == \
        "peak-firing-angles-eq-4-4-4-3-4-4-4-6"
    assert slug("Torque–angle: <em>measured</em>") == "torque-angle-measured"
    assert slug("Généralisé") == "generalise" and slug("—") == "section"


def test_headers_carry_units_from_the_column_names():
    assert column_label("net_torque_nm") == "net torque [N·m]"
    assert column_label("rr50_nm_per_s") == "rr50 [N·m/s]"      # the longest suffix wins
    assert column_label("rise_delay_ms") == "rise delay [ms]"
    assert column_label("velocity_dps") == "velocity [°/s]"
    assert column_label("subject") == "subject"
    assert column_label("n") == "n"                                 # a bare unit is no suffix
    assert column_label("time_min") == "time [min]"                 # minutes here …
    assert column_label("pearson_r_min") == "pearson r min"         # … a minimum there


@pytest.mark.parametrize("p, text", [(0.0362, ".036"), (0.0004, "< .001"), (0.001, ".001"),
                                     (0.5, ".500"), (1.0, "1.000"), (np.nan, "")])
def test_p_in_apa_style(p, text):
    assert format_p(p) == text


def test_numbers_are_rounded_to_their_precision_and_missing_is_blank():
    # 1 kHz sampling: integer ms; angles to 0.1°; p APA; r to 2 decimals; missing blank
    assert format_values(pd.Series([38.83, np.nan]), "rise_delay_ms") == ["39", ""]
    assert format_values(pd.Series([187.26]), "peak_deg") == ["187.3"]
    assert format_values(pd.Series([0.163]), "drift_rms_ms") == ["0.16"]   # sub-millisecond
    assert format_values(pd.Series([0.0362]), "p_holm") == [".036"]
    assert format_values(pd.Series([0.9123]), "pearson_r") == ["0.91"]
    assert format_values(pd.Series([-2.5]), "net_torque_nm") == ["−2.50"]
    assert format_values(pd.Series([8.724e-05]), "ratio") == ["0.0000872"]   # no e-notation
    assert format_values(pd.Series([1.37e-31]), "ratio") == ["1.37e-31"]     # … but for noise
    assert format_values(pd.Series([1, None], dtype="Int64"), "n_units") == ["1", ""]
    assert format_values(pd.Series(["a", None, pd.NA], dtype=object), "x") == ["a", "", ""]


def test_display_points_keep_the_envelope():
    x = np.arange(100_000, dtype=float)
    y = np.zeros_like(x)
    y[31_337], y[77_000] = 9.0, -4.0                  # single-sample spikes
    dx, dy = display_points(x, y, 1000)
    assert len(dx) == 1000 and np.all(np.diff(dx) >= 0)
    assert dy.max() == 9.0 and dy.min() == -4.0 and 31_337.0 in dx
    short = np.arange(10.0)
    assert np.array_equal(display_points(short, short)[1], short)


def test_sections_get_ids_details_and_a_contents_list():
    parts = ["<h2>Biodex knee extension</h2><p>a</p><h3>Torque–angle</h3><p>b</p>"
             "<h3>Torque–angle</h3>", "<h2>Statistics</h2>"]
    main, nav = _structure(parts)
    assert "<h2 id='biodex-knee-extension'>" in main
    assert "<h3 id='torque-angle'>" in main and "<h3 id='torque-angle-2'>" in main
    assert main.count("<details open") == 4          # two sections, two subsections
    for anchor in ("biodex-knee-extension", "torque-angle", "torque-angle-2", "statistics"):
        assert f"href='#{anchor}'" in nav


def test_backticks_and_seed_citations_become_code_and_links_outside_code():
    out = _prose("<p>see `nmes inspect` and seed 003 §4.4.4</p><code>seed 000</code>")
    assert "<code>nmes inspect</code>" in out
    assert "href='#ref-seed-003'" in out or 'href="#ref-seed-003"' in out
    assert "<code>seed 000</code>" in out and "ref-seed-000" not in out


def test_figures_are_renumbered_in_document_order():
    report = Report(Tables(Path(".")), "x")
    html = "".join(report.figure(plt.figure(figsize=(2, 1)), f"f{k}", f"caption {k}")
                   for k in (1, 2))
    body, figures = number_figures(html, report.figures, 4)
    assert "<b>Figure 5.</b> caption 1" in body and "<b>Figure 6.</b>" in body
    assert "figures/06-f2.svg" in body and [f.stem for f in figures] == ["05-f1", "06-f2"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The simulated study's report built twice, with one and with two worker processes."""
    from pipeline.runner import run_stages
    from pipeline.simulate import simulate_study
    from pipeline.stages import all_stages
    from pipeline.study import require_study

    root = tmp_path_factory.mktemp("report")
    simulate_study(root / "study", n_subjects=2, seed=5, scale="small")
    _, processed = run_stages(require_study(root / "study"), all_stages(), root / "processed")
    pages = {jobs: build_report(processed, root / f"reports{jobs}" / "study", "study", jobs=jobs)
             for jobs in (1, 2)}
    return processed, pages


def _digest(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_page_and_figures_are_the_same_bytes_whatever_the_worker_count(built):
    _, pages = built
    assert _digest(pages[1].parent) == _digest(pages[2].parent)


def test_every_figure_is_captioned_and_written_as_svg_and_pdf(built):
    _, pages = built
    page = pages[1].read_text()
    numbers = [int(n) for n in re.findall(r"<b>Figure (\d+)\.</b>", page)]
    assert numbers == list(range(1, len(numbers) + 1)) and len(numbers) >= 10
    figures = pages[1].parent / "figures"
    svgs, pdfs = sorted(figures.glob("*.svg")), sorted(figures.glob("*.pdf"))
    assert len(svgs) == len(pdfs) == len(numbers)
    for svg in svgs:
        root = ET.parse(svg).getroot()                # well-formed SVG
        assert root.tag.endswith("svg")
        assert f"figures/{svg.name}" in page
    for pdf in pdfs:
        data = pdf.read_bytes()
        assert data.startswith(b"%PDF") and b"%%EOF" in data[-64:]
        assert b"CreationDate" not in data            # no wall-clock time without the epoch


def test_source_date_epoch_dates_the_page_and_pdfs(built, tmp_path, monkeypatch):
    processed, pages = built
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    page = build_report(processed, tmp_path / "r" / "study", "study", jobs=1)
    assert "Built 2023-11-14 22:13 UTC" in page.read_text()
    assert "Built " not in pages[1].read_text()
    pdf = next((page.parent / "figures").glob("*.pdf")).read_bytes()
    assert b"D:20231114221320" in pdf


def test_a_foreign_file_in_figures_is_refused_and_stale_figures_are_removed(built, tmp_path):
    processed, _ = built
    reports = tmp_path / "r" / "study"
    build_report(processed, reports, "study", jobs=1)
    stale = reports / "figures" / "99-gone.svg"
    stale.write_text("<svg/>")
    build_report(processed, reports, "study", jobs=1)
    assert not stale.exists()
    (reports / "figures" / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="figures/"):
        build_report(processed, reports, "study", jobs=1)
    assert (reports / "figures" / "notes.txt").read_text() == "mine"


def test_reruns_of_nmes_run_give_identical_reports(tiny_study, tmp_path):
    digests = []
    for _ in range(2):
        assert run_cli(["run", str(tiny_study), "--quiet"], tmp_path).exit_code == 1
        digests.append(_digest(tmp_path / "reports" / "tiny"))
    drop = {"run.json"}                               # the command and timings: not promised
    assert {k: v for k, v in digests[0].items() if k not in drop} == \
        {k: v for k, v in digests[1].items() if k not in drop}
    assert any(k.startswith("figures/") for k in digests[0])


def test_table_links_are_quoted_for_any_study_name():
    report = Report(Tables(Path(".")), "../../processed/Tom's study #2")
    page = report.table(pd.DataFrame({"x": [1]}), name="qa")
    assert "href='../../processed/Tom%27s%20study%20%232/qa.csv'" in page
