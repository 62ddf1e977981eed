"""The Biodex report section (pipeline/biodex/report.py) on hand-built tables whose summaries are
known, and on a simulated study's processed tables."""

from __future__ import annotations

import re

import matplotlib
import numpy as np
import pandas as pd
import pytest

from pipeline.biodex import report as biodex
from pipeline.registry import KeyResult
from pipeline.render import Report, Tables

from .conftest import FakeTables

matplotlib.use("Agg")



def _contraction(subject, angle_deg, rise_delay_ms, session="isometric", included=True):
    row = {c: 1.0 for c in biodex.TIMING_SUMMARY}
    row.update(subject=subject, angle_deg=angle_deg, rise_delay_ms=rise_delay_ms,
               session=session, included=included)
    return row


def test_timing_summary_is_mean_and_sd_of_subject_means_with_the_unit_last():
    rows = [_contraction("S1", 60.0, 30.0), _contraction("S1", 60.0, 32.0),   # S1 mean 31
            _contraction("S2", 60.0, 40.0),                                   # S2 mean 40
            _contraction("S2", 60.0, 100.0, included=False),                  # excluded
            _contraction("S2", 60.0, 100.0, session="fatigue")]               # not isometric
    summary = biodex.timing_summary(pd.DataFrame(rows)).set_index("angle_deg")
    assert summary.loc[60.0, "n_subjects"] == 2
    assert summary.loc[60.0, "rise_delay_mean_ms"] == pytest.approx(35.5)
    assert summary.loc[60.0, "rise_delay_sd_ms"] == pytest.approx(9.0 / np.sqrt(2.0))  # ddof 1
    assert {"rr50_mean_nm_per_s", "rr50_sd_nm_per_s", "net_torque_mean_nm",
            "fall_delay_sd_ms"} <= set(summary.columns)
    assert not [c for c in summary.columns if c.endswith(("_mean", "_std", "_sd"))]


def _angle_table(values: dict[str, dict[float, float]]) -> pd.DataFrame:
    return pd.DataFrame([{"subject": s, "angle_deg": a, "net_torque_nm": v}
                         for s, by_angle in values.items() for a, v in by_angle.items()])


def _finding(frames) -> KeyResult:
    contractions = pd.DataFrame([_contraction("S1", 60.0, 30.0)])
    results = biodex.key_results(Report(FakeTables({"biodex_contractions": contractions,
                                                    **frames})))
    return next(k for k in results if k.analysis == "Peak isometric net torque")


def test_peak_torque_key_result_is_the_mean_of_subject_maxima():
    # maxima 20 and 30: 25 ± 7.07; across-subject means 20 at 15°, 22 at 45°: peak at 45°
    angle = _angle_table({"S1": {15.0: 10.0, 45.0: 20.0}, "S2": {15.0: 30.0, 45.0: 24.0}})
    result = _finding({"biodex_torque_angle": angle})
    assert "25.0 ± 7.1 N·m" in result.finding and "n = 2 subjects" in result.finding
    assert "peaks at 45° flexion (22.0 N·m, n = 2 subjects)" in result.finding
    assert result.heading == biodex.TORQUE_ANGLE_HEADING


def test_peak_torque_key_result_with_one_subject_or_none():
    one = _finding({"biodex_torque_angle": _angle_table({"S1": {15.0: 10.0, 45.0: 20.0}})})
    assert one.finding.startswith("20.0 N·m (one subject, SD not estimable")
    empty = _angle_table({"S1": {15.0: np.nan}})
    assert _finding({"biodex_torque_angle": empty}).finding.startswith("not estimable")
    # no Biodex section (no contractions): no key result linking to it
    assert biodex.key_results(Report(FakeTables({"biodex_torque_angle": empty}))) == []


def _trace(knee_deg: np.ndarray, rate_hz: float = 1000.0) -> pd.DataFrame:
    t = np.arange(len(knee_deg)) / rate_hz
    current = np.where((t >= 1.0) & (t < 3.0), 70.0, 0.0)
    torque = np.where((t >= 1.03) & (t < 3.03), 8.0, -2.0)
    return pd.DataFrame({"trial_id": "S1/isometric/1", "time_s": 100.0 + t, "torque_nm": torque,
                         "current_ma": current, "knee_deg": knee_deg})


def test_an_isometric_knee_angle_is_named_not_drawn():
    rng = np.random.default_rng(0)
    noisy = 60.3 + rng.uniform(-0.15, 0.15, 5000)                # sensor noise only
    notes = biodex.flat_channels(_trace(noisy))
    assert set(notes) == {"knee_deg"} and "constant at 60.3°" in notes["knee_deg"]
    moving = 55.0 + 35.0 * np.sin(np.linspace(0.0, 6 * np.pi, 5000))  # 20–90° cycles
    assert biodex.flat_channels(_trace(moving)) == {}


def test_trace_figure_labels_every_event_kind_in_its_own_colour_outside_the_data():
    colours = [colour for _c, _l, colour, _s in biodex.EVENT_STYLE]
    assert len(set(colours)) == len(colours) == 8
    c = {"trial_id": "S1/isometric/1", "contraction": 1, "stim_on_s": 101.0, "stim_off_s": 103.0,
         "time_torque_on_s": 101.03, "time_up50_s": 101.031, "time_up95_s": 101.04,
         "time_torque_declined_s": 103.03, "time_down50_s": 103.031, "time_down95_s": 103.04,
         "torque_rest_nm": -2.0, "active_torque_nm": 8.0, "torque_stim_off_nm": 8.0,
         "included": True, "exclusion_reason": ""}
    rng = np.random.default_rng(0)
    fig = biodex.plot_trace(_trace(60.0 + rng.uniform(-0.1, 0.1, 5000)), pd.DataFrame([c]),
                            "S1/isometric/1")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    # torque, current, two zooms: the flat knee angle has no panel
    assert len(fig.axes) == 4
    zooms = [a for a in fig.axes if "time from stim" in a.get_xlabel()]
    assert len(zooms) == 2 and all(a.get_ylabel() == "torque [N·m]" for a in zooms)
    labels = [t.get_text() for a in zooms for t in a.get_legend().get_texts()]
    # each event's time from its stim edge: 101.03 s − 101.0 s = +30 ms, …
    assert "torque on: +30 ms" in labels and "up 50 %: +31 ms" in labels
    assert "down 95 %: +40 ms" in labels
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is None:
            continue
        box, frame = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
        assert box.y0 >= frame.y1 - 1 or box.y1 <= frame.y0 + 1   # above or below the axes


def test_section_on_a_simulated_study(simulated_processed):
    report = Report(Tables(simulated_processed))
    body = biodex.biodex_section(report)
    headings = re.findall(r"<h[23]>(.*?)</h[23]>", body)
    assert headings[:5] == ["Biodex knee extension", biodex.TORQUE_ANGLE_HEADING,
                            biodex.TORQUE_VELOCITY_HEADING, biodex.TIMING_HEADING,
                            biodex.EXCLUDED_HEADING]
    assert headings[5].startswith("Detected events in trial ")
    assert [f.name for f in report.figures] == ["biodex-torque-angle", "biodex-torque-velocity",
                                                "biodex-events"]
    n = pd.read_parquet(simulated_processed / "biodex_torque_angle.parquet")["subject"].nunique()
    assert f"n = {n} subjects" in report.figures[0].caption
    text = re.sub(r"<[^>]+>", " ", body)
    assert "NaN" not in text and "<NA>" not in text and "nan " not in text
    for result in biodex.key_results(report):
        assert result.heading in headings
