"""The statistics report section (issue 12): compact tables with the not-estimable reasons in
them, the peak figure's legends outside the data and points in the subjects' colours, and the
key results, on small hand-built tables whose every value is set here."""

from __future__ import annotations

import math
import re

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgba

from pipeline.render import Report, slug

from .conftest import FakeTables
from pipeline.stats import report as stats_report

NAN = math.nan



def _anova_rows():
    ok = dict(analysis="active_torque_velocity", dv="net_torque_nm", n_units=4, n_excluded=1,
              status="ok", reason="", report="F(6, 18) = 3.10, p = .029, n = 4 subjects",
              F=3.1, p=0.029, np2=0.51)
    bad = dict(analysis="passive_torque_velocity", dv="passive_torque_nm", n_units=1,
               n_excluded=3, status="not estimable",
               reason="1 × 6 levels leave 0 residual degree(s) of freedom", report="",
               F=NAN, p=NAN, np2=NAN)
    return pd.DataFrame([ok, bad])


def _peak_row(muscle, sweep, **values):
    row = dict(muscle=muscle, sweep=sweep, scope="pooled", group="all", status="peak",
               message="", n_trials=12, n_units=4, a=NAN, b=NAN, peak_deg=NAN,
               peak_mod360_deg=NAN, ci_low_deg=NAN, ci_high_deg=NAN, boot_ci_low_deg=NAN,
               boot_ci_high_deg=NAN, interval_status="ok", angle_min_deg=NAN,
               angle_max_deg=NAN, c_mean_w=1.0, confidence=0.95)
    row.update(values)
    return row


def _peaks():
    # a = 2, b = −0.05: peak −a/(2b) = 20°, the interval set to 20 ± 5°
    quad_on = _peak_row("quadriceps", "onset", a=2.0, b=-0.05, peak_deg=20.0,
                        peak_mod360_deg=20.0, ci_low_deg=15.0, ci_high_deg=25.0,
                        angle_min_deg=0.0, angle_max_deg=40.0)
    # unwrapped −10° is 350° mod 360; its interval −20…0° moves with it to 340…360°
    quad_off = _peak_row("quadriceps", "offset", a=-1.0, b=-0.05, peak_deg=-10.0,
                         peak_mod360_deg=350.0, ci_low_deg=-20.0, ci_high_deg=0.0,
                         angle_min_deg=-30.0, angle_max_deg=10.0)
    ham_on = _peak_row("hamstrings", "onset", status="no maximum", a=-1.0, b=0.01,
                       message="b = 0.01 ≥ 0: the fitted quadratic has no maximum")
    ham_off = _peak_row("hamstrings", "offset", status="not estimable",
                        message="2 distinct angle(s): a quadratic needs 3")
    return pd.DataFrame([quad_on, quad_off, ham_on, ham_off])


def _points():
    rows = []
    for subject, session, angle in (("S02", "cycling2", 10.0), ("S01", "cycling2", 20.0),
                                    ("S02", "cycling3", 30.0), ("S01", "cycling3", 35.0)):
        for muscle, sweep in (("quadriceps", "onset"), ("hamstrings", "onset")):
            rows.append(dict(muscle=muscle, sweep=sweep, trial_id=f"{subject}/{session}/1",
                             subject=subject, session=session, group=f"{subject}/{session}",
                             angle_deg=angle, adjusted_w=1.0 + angle / 100))
    return pd.DataFrame(rows)


@pytest.fixture
def report():
    inventory = pd.DataFrame({"subject": ["S01", "S02"]})
    return Report(FakeTables({"inventory": inventory, "stats_anova": _anova_rows(),
                              "stats_peak_angles": _peaks(), "stats_peak_points": _points()}))


def _headers(table_html: str) -> list[str]:
    return re.findall(r"<th [^>]*>(.*?)</th>", table_html)


def test_anova_table_is_compact_with_the_not_estimable_reason_in_the_report_column(report):
    html = stats_report.stats_section(report)
    table = html.split("<h3>Repeated-measures ANOVAs</h3>")[1].split("</table>")[0]
    assert _headers(table) == ["analysis", "dv", "n subjects", "report", "status"]
    assert "F(6, 18) = 3.10, p = .029, n = 4 subjects" in table
    assert "not estimable: 1 × 6 levels leave 0 residual degree(s) of freedom" in table
    assert "seed 003 §4.3.8 and §4.4.4" in html and "Seed 003" not in html


def test_peak_table_angles_to_a_tenth_of_a_degree(report):
    html = stats_report.stats_section(report)
    table = html.split(f"<h3>{stats_report.PEAK_HEADING}</h3>")[1].split("</table>")[0]
    assert ">20.0</td>" in table and ">15.0</td>" in table and ">350.0</td>" in table


def test_key_results_quote_the_tables_and_link_to_headings_of_the_section(report):
    results = stats_report.key_results(report)
    html = stats_report.stats_section(report)
    headings = re.findall(r"<h[23]>(.*?)</h[23]>", html)
    assert all(k.heading in headings for k in results)
    by_name = {k.analysis: k.finding for k in results}
    assert by_name["Active torque–velocity ANOVA"] == (
        "<code>net_torque_nm</code>: F(6, 18) = 3.10, p = .029, n = 4 subjects "
        "(1 excluded listwise for a missing level)")
    assert by_name["Passive torque–velocity ANOVA"] == (
        "<code>passive_torque_nm</code>: not estimable: 1 × 6 levels leave 0 residual "
        "degree(s) of freedom, n = 1 subjects (3 excluded listwise for a missing level)")
    quad = by_name["Peak firing angle, quadriceps"]
    assert "onset: 20.0° (95 % CI 15.0° to 25.0°; n = 4 subjects, 12 trials)" in quad
    assert "offset: 350.0° (95 % CI 340.0° to 360.0°;" in quad
    ham = by_name["Peak firing angle, hamstrings"]
    assert "onset: no maximum (b = 0.01 W/deg² ≥ 0;" in ham
    assert "offset: not estimable: 2 distinct angle(s): a quadratic needs 3" in ham
    assert slug(stats_report.PEAK_HEADING) == "peak-firing-angles-eq-4-4-4-3-to-4-4-4-6"


def test_peak_figure_legends_outside_the_panels_points_in_subject_colours(report):
    fig, missing = stats_report.peak_figure(report, _peaks(), _points())
    try:
        assert sorted(missing) == ["hamstrings offset", "quadriceps offset"]
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        visible = [ax for ax in fig.axes if ax.get_visible()]
        assert len(visible) == 2 and all(ax.get_legend() is None for ax in visible)
        assert len(fig.legends) == 2
        for legend in fig.legends:
            box = legend.get_window_extent(renderer)
            assert not any(box.overlaps(ax.get_window_extent(renderer)) for ax in visible)
        colour = {s: to_rgba(report.subject_colour(s)) for s in ("S01", "S02")}
        assert colour["S01"] != colour["S02"]
        ax, checked = visible[0], 0
        for collection in ax.collections:
            if collection.get_offsets().shape[0] == 0 or collection.get_array() is not None:
                continue
            faces = collection.get_facecolors()
            angles = collection.get_offsets()[:, 0]
            # S01 was drawn at 20° and 35°, S02 at 10° and 30°
            for angle, face in zip(angles, faces):
                subject = "S01" if angle in (20.0, 35.0) else "S02"
                assert np.allclose(face[:3], colour[subject][:3])
                checked += 1
        assert checked == 4
        legend_labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert legend_labels[:2] == ["S01", "S02"]
    finally:
        plt.close(fig)


def test_a_panel_without_trials_is_named_in_a_sentence(report):
    html = stats_report.stats_section(report)
    assert "No trials, not drawn: quadriceps offset, hamstrings offset." in html
    assert "n = 2 subjects, 4 trials." in html         # two subjects × two sessions, one trial
    assert len(report.figures) == 1


def test_an_interval_wider_than_a_revolution_is_called_uninformative():
    row = pd.Series(_peak_row("hamstrings", "offset", a=1.0, b=-0.001, peak_deg=162.3,
                              peak_mod360_deg=162.3, ci_low_deg=-1058.2, ci_high_deg=1382.9))
    text = stats_report.peak_finding(row)
    assert text.startswith("162.3° (95 % CI wider than a full revolution (2441°)")
    assert "not informative" in text and "1382.9" not in text
