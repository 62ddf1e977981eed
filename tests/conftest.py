"""Shared fixtures: a tiny hand-built study whose every number is known, and a simulated one."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.io import write_ads, write_c1
from pipeline.simulate.common import CalibrationTable, Transducer, values_to_counts

ADS_HEADER = ("; ADS ASCII\n; subject: S01\n; session: isometric\n; trial: 1\n; rate_hz: 1000\n"
              "; adc_bits: 12\n; adc_range_v: -10 10\n; time0_s: 12.5\n"
              "; channels: torque current voltage angle\n")

C1_HEADER = ("# MOTOmed log\n# subject\tS01\n# trial\t17\n"
             "time_ms\tcrank\tvelocity\tmotor_current\tstim_q\tstim_h\tstim_g\n")

TORQUE = Transducer(slope=20.0, intercept=0.0)   # N·m per V
ANGLE = Transducer(slope=20.0, intercept=80.0)   # deg per V
CURRENT = Transducer(slope=50.0, intercept=0.0)  # mA per V
CRANK = Transducer(slope=360.0 / 1024.0, intercept=0.0)


def run_cli(args, cwd: Path):
    """``nmes ARGS`` run from ``cwd`` through click's test runner (stdout and stderr apart)."""
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    finally:
        os.chdir(old)


def write_tiny_study(root: Path) -> Path:
    """Two Biodex trials and one cycling trial of S01, with exactly known contents."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "study.toml").write_text('[study]\nname = "tiny"\n')
    (root / "subjects.csv").write_text(
        "subject,sex,thigh_length_m,shank_length_m,crank_length_m,hip_x_m,hip_y_m\n"
        "S01,M,0.44,0.50,0.145,-0.60,0.20\n")
    rng = np.random.default_rng(1)
    cal = CalibrationTable()
    cal.add("torque", TORQUE, [0, 20, 40, 60], rng, 0.0005)
    cal.add("angle", ANGLE, [0, 45, 90], rng, 0.0005)
    cal.add("current", CURRENT, [0, 100], rng, 0.0)
    cal.add_row("anatomical", 60, float(ANGLE.to_reading(62.0)))  # arm reads 62 at 60° knee
    cal.write(root / "calibration" / "S01_isometric.csv")
    n = 2000
    t = np.arange(n) / 1000.0
    torque = 10.0 * np.sin(2 * np.pi * t)
    counts = np.column_stack([values_to_counts(torque, TORQUE),
                              values_to_counts(np.full(n, 50.0), CURRENT),
                              np.full(n, 2048), values_to_counts(np.full(n, 62.0), ANGLE)])
    for trial in (1, 2):
        write_ads(root / "S01" / f"iso_{trial}.ads.gz",
                  {"subject": "S01", "session": "isometric", "trial": trial, "rate_hz": 1000,
                   "time0_s": 100.0 * trial}, ["torque", "current", "voltage", "angle"], counts)
    ccal = CalibrationTable()
    ccal.add("crank", CRANK, [0, 90, 180, 270], rng, 0.0)
    for channel in ("shear_r", "normal_r", "shear_l", "normal_l"):
        ccal.add(channel, Transducer(100.0, 0.0), [0, 98.1, 196.2], rng, 0.0005)
    for channel in ("pedal_r", "pedal_l"):
        ccal.add(channel, Transducer(-38.0, 350.0), [45, 180, 315], rng, 0.0005)
    ccal.write(root / "calibration" / "S01_cycling2.csv")
    m = 500
    c2 = np.column_stack([np.full(m, 2048)] * 6 + [np.full(m, 2048), np.full(m, 3072)])
    write_ads(root / "S01" / "cyc_1.ads", {"subject": "S01", "session": "cycling2", "trial": 1,
                                           "rate_hz": 250, "time0_s": 5.0},
              ["shear_r", "normal_r", "pedal_r", "shear_l", "normal_l", "pedal_l", "stim",
               "switch"], c2, compress=False)
    tm = 1000.0 + 16.0 * np.arange(120)
    write_c1(root / "S01" / "cyc_1.c1.txt", "S01", 1, tm,
             {"crank": (np.arange(120) * 14) % 1024, "velocity": np.full(120, 409),
              "motor_current": np.full(120, 377), "stim_q": np.zeros(120), "stim_h": np.zeros(120),
              "stim_g": np.zeros(120)}, compress=False)
    header = ("subject,session,trial,file,file_c1,calibration,active,angle_deg,velocity_dps,"
              "muscle,onset_deg,offset_deg,reference_current_ma,note\n")
    rows = ["S01,isometric,1,S01/iso_1.ads.gz,,calibration/S01_isometric.csv,1,60,0,,,,50,a",
            "S01,isometric,2,S01/iso_2.ads.gz,,calibration/S01_isometric.csv,0,60,0,,,,50,b",
            "S01,cycling2,1,S01/cyc_1.ads,S01/cyc_1.c1.txt,calibration/S01_cycling2.csv,1,,,"
            "quadriceps,300,20,80,c"]
    (root / "trials.csv").write_text(header + "\n".join(rows) + "\n")
    return root


@pytest.fixture(autouse=True)
def _cache_outside(tmp_path_factory, monkeypatch):
    """Each test's ``nmes run`` caches in a folder of its own, outside the folders it inspects
    (tests of the cache pass ``--cache`` or unset ``NMES_CACHE``)."""
    monkeypatch.setenv("NMES_CACHE", str(tmp_path_factory.mktemp("cache")))


@pytest.fixture
def tiny_study(tmp_path) -> Path:
    return write_tiny_study(tmp_path / "tiny")


@pytest.fixture(scope="session")
def simulated_study(tmp_path_factory) -> Path:
    """A freshly simulated small study (not the committed example), shared by the session."""
    from pipeline.simulate import simulate_study

    root = tmp_path_factory.mktemp("sim") / "simstudy"
    simulate_study(root, n_subjects=2, seed=11, scale="small")
    return root


@pytest.fixture(scope="session")
def simulated_processed(simulated_study, tmp_path_factory) -> Path:
    """``nmes run`` on the simulated study, once per test session: its processed/ folder."""
    from pipeline.runner import run_stages
    from pipeline.stages import all_stages
    from pipeline.study import require_study

    out = tmp_path_factory.mktemp("sim-processed")
    _, processed = run_stages(require_study(simulated_study), all_stages(), out)
    return processed


@pytest.fixture
def copy_study(tmp_path):
    def _copy(source: Path) -> Path:
        target = tmp_path / source.name
        shutil.copytree(source, target)
        return target
    return _copy


class FakeTables:
    """The :class:`pipeline.render.Tables` interface over a dict of hand-made frames."""

    def __init__(self, frames: dict):
        self.frames = frames

    def get(self, name):
        return self.frames.get(name)

    def settings(self):
        return {}

    def document(self, name):
        return {}
