"""The study simulator: a complete raw study in the lab's formats, with the ground truth it used.

``simulate_study`` writes ``study.toml``, ``subjects.csv``, ``trials.csv``, ``calibration/`` and the
recordings (raw-formats §1–6), and ``truth/`` with one Parquet table per recovered quantity plus
``truth/manifest.json``. The pipeline never reads ``truth/`` except in ``nmes validate``.

Each subject and protocol draws from its own random stream,
``SeedSequence([seed, subject_index, protocol])``, so the same seed always gives the same bytes and
adding a subject does not change the others.

Layout: :mod:`.common` (transducers, A/D counts, calibration tables, trials.csv rows; the raw files
are written by :func:`pipeline.io.write_ads` and :func:`pipeline.io.write_c1`, beside their
readers), :mod:`.biodex` (the three Biodex sessions) and :mod:`.cycling` (the three FES-cycling
sessions), each a package split by subsystem (its docstring lists the modules). The simulator
imports only :mod:`pipeline.io` and the muscle-model library :mod:`pipeline.muscle`, never a stage.

Truth helpers kept as the simulator's own copies
------------------------------------------------
The truth is what the pipeline's results are validated against, so every helper that turns the
noise-free signals into a truth value is the simulator's own, written from the seed's definition,
not imported from the code it checks: a shared helper would put the same mistake on both sides of
``nmes validate`` and hide it. They are:

* :func:`.biodex.truth.isometric_timing_parameters` and :func:`.biodex.truth.stim_samples` — the
  Biodex timing of 003 Table 4.3.6.1 (rest, stimulation on/off, torque on, 50 %/95 % up and down,
  torque declined) on the noise-free torque; the stage's own is
  :func:`pipeline.biodex.isometric.timing_parameters` with
  :func:`pipeline.biodex.events.stimulation_events`.
* :func:`.biodex.truth.reference_window` and :func:`.biodex.truth.reference_angle_parameters` —
  the 60° ± 0.5° extension window and the stimulation lead of 003 §4.3.7, from the dynamometer's
  exact motion; the stage's own is :func:`pipeline.biodex.isokinetic.reference_samples`, on the
  measured angle.
* :func:`.biodex.measurement.r_squared` and the R² in :func:`.cycling.calibration._add_calibration`
  (``np.corrcoef``) — the calibration R² behind the deliberately poor calibrations; the reader
  fits with ``scipy.stats.linregress`` (:func:`pipeline.io.calibration.fit_line`).
* :func:`.cycling.truth._circ_mean_deg` — the circular mean of the bursts' true crank angles
  (``stim_on_true_deg``, ``stim_off_true_deg``); the pipeline's is
  :func:`pipeline.signal.circular_mean_deg`.
* :func:`.cycling.truth._tdc_times` — the true crank's TDC crossings (Newton-refined on the
  closed-form angle) that bound the six revolutions of the true ``mean_power_w``; the stage counts
  revolutions on the measured crank (:func:`pipeline.cycling.kinetics.revolution_window`).
* :func:`.cycling.truth.power_revolutions` — the true mean power (trapezoid over ~1.2 ms steps of
  the exact crank motion) and the 2° net-torque profile; the stage's are built from the measured
  pedal forces (:func:`pipeline.cycling.kinetics.binned_mean`).
* :func:`.cycling.clocks.true_crank_angle_deg` — the closed form of the crank motion the
  recordings were generated from; only validation reads it (to compare the stage's synchronised
  crank angle with it), the stage reconstructs the angle from Computer 1's counts.

The generators themselves may use the model library: the default Biodex torque generator
(:mod:`.biodex.model_torque`) and the cycling Hill generator (:mod:`.cycling.hill`) use
:mod:`pipeline.muscle`, so that simulated studies are consistent with the model the pipeline
compares against; the activation dynamics (003 Eq. 4.2.2.4) are solved in closed form here
(:func:`.biodex.torque_generator.activation`, :func:`.cycling.muscles.activation`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from . import biodex, cycling
from .common import TRIAL_COLUMNS, SimOutput, SubjectSpec

__all__ = ["simulate_study", "make_subjects", "protocol_rng", "SCALES", "DEFAULT_SUBJECTS",
           "PROTOCOL_SUBJECTS", "PROTOCOL_BIODEX", "PROTOCOL_CYCLING", "SESSION_ORDER", "biodex",
           "cycling"]

SCALES = ("small", "full")
DEFAULT_SUBJECTS = {"small": 2, "full": 7}
PROTOCOL_SUBJECTS, PROTOCOL_BIODEX, PROTOCOL_CYCLING = 0, 1, 2

SESSION_ORDER = ["isometric", "isokinetic", "fatigue", "cycling1", "cycling2", "cycling3"]


def protocol_rng(seed: int, subject_index: int, protocol: int) -> np.random.Generator:
    """The random stream of one subject and protocol."""
    return np.random.default_rng(np.random.SeedSequence([seed, subject_index, protocol]))


def make_subjects(n_subjects: int, seed: int) -> list[SubjectSpec]:
    """Plausible anthropometry for adults with thoracic SCI (seed 003 §4.3.2, §4.4.2).

    Segment lengths scale with stature; the hip sits behind and above the crank axle so that the
    knee is about 45° flexed at its most extended (§4.4.3).
    """
    subjects = []
    for i in range(n_subjects):
        rng = protocol_rng(seed, i, PROTOCOL_SUBJECTS)
        sex = "F" if rng.random() < 0.25 else "M"
        stature = rng.normal(1.66 if sex == "F" else 1.78, 0.06)
        thigh = round(0.245 * stature, 3)
        shank = round(0.285 * stature, 3)  # knee to pedal axle, braced shank and foot
        crank = 0.145
        # Seat set so the knee is 45° flexed at its most extended (003 §4.4.3): the hip-to-pedal
        # distance is then sqrt(lt² + ls² + 2·lt·ls·cos 45°) with the pedal at its farthest,
        # i.e. one crank length beyond the axle.
        reach = np.sqrt(thigh**2 + shank**2 + 2 * thigh * shank * np.cos(np.deg2rad(45.0)))
        hip_axle = reach - crank
        hip_y = round(float(rng.uniform(0.17, 0.24)), 3)
        hip_x = -round(float(np.sqrt(hip_axle**2 - hip_y**2)), 3)
        subjects.append(SubjectSpec(
            index=i,
            subject=f"S{i + 1:02d}",
            sex=sex,
            body_mass_kg=round(float(rng.normal(62 if sex == "F" else 75, 8)), 1),
            thigh_length_m=thigh,
            shank_length_m=shank,
            crank_length_m=crank,
            hip_x_m=hip_x,
            hip_y_m=hip_y,
            lesion=f"T{int(rng.integers(4, 9))}",
            asia="B" if rng.random() < 0.15 else "A",
        ))
    return subjects


STUDY_TOML = """\
# Study settings (raw-formats §5). Every key left out takes the seed's default;
# `nmes settings` prints them all.
[study]
description = "Simulated by `nmes simulate` (seed {seed}, scale {scale}, {n} subjects)."
"""


README = """\
# A simulated study

Made by the `nmes` study simulator, not by an instrument:

    nmes simulate <this folder> --subjects {n} --seed {seed} --scale {scale}{compress}

The same command always writes the same bytes. {trials} trials of {n} subjects, every protocol of
seed 003 §4.3–4.4 (isometric, isokinetic and fatigue Biodex sessions; three FES-cycling sessions),
in exactly the formats of the lab's raw-format specification. `truth/` holds the ground truth the
simulator used (docs/simulator_biodex.md and docs/simulator_cycling.md describe the model and every
column); the pipeline reads it only in `nmes validate`.
"""


def simulate_study(out_dir: Path, n_subjects: int | None = None, seed: int = 0,
                   scale: str = "small", compress: bool = True, noise_scale: float = 1.0,
                   passive_drift_scale: float = 1.0) -> Path:
    """Write a simulated raw study to ``out_dir`` and return it.

    ``noise_scale`` multiplies every white measurement noise (Biodex torque, angle, current and
    voltage; pedal forces, potentiometers, stim and switch channels; Computer 1's velocity and
    motor current). The random draws are the same at any scale, so a
    study simulated at 0 is the same study as at 1 without that noise: mains hum, spikes, dropped
    packets, stalls, calibration errors and quantisation are unchanged. ``passive_drift_scale``
    likewise multiplies the cyclists' trial-to-trial passive drift (the subject moving in the
    chair, 003 §4.4.3). Both at 0 give an idealised study that isolates the pipeline's own error."""
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {SCALES}, not {scale!r}")
    n_subjects = DEFAULT_SUBJECTS[scale] if n_subjects is None else int(n_subjects)
    if n_subjects < 1:
        raise ValueError("at least one subject is needed")
    for name, value in (("noise_scale", noise_scale), ("passive_drift_scale", passive_drift_scale)):
        if not 0 <= value < math.inf:
            raise ValueError(f"{name} must be a finite number ≥ 0, not {value!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    subjects = make_subjects(n_subjects, seed)
    result = SimOutput()
    for spec in subjects:
        result.extend(biodex.simulate_subject(
            spec, protocol_rng(seed, spec.index, PROTOCOL_BIODEX), out_dir, scale, compress,
            noise_scale=noise_scale))
        result.extend(cycling.simulate_subject(
            spec, protocol_rng(seed, spec.index, PROTOCOL_CYCLING), out_dir, scale, compress,
            noise_scale=noise_scale, passive_drift_scale=passive_drift_scale))

    pd.DataFrame([s.row() for s in subjects]).to_csv(out_dir / "subjects.csv", index=False)
    trials = pd.DataFrame(result.trials)
    extra = [c for c in trials.columns if c not in TRIAL_COLUMNS]
    trials = trials[TRIAL_COLUMNS + extra]
    order = {s: i for i, s in enumerate(SESSION_ORDER)}
    trials = trials.sort_values(["subject", "session", "trial"],
                                key=lambda c: c.map(order) if c.name == "session" else c,
                                kind="stable")
    trials.to_csv(out_dir / "trials.csv", index=False)
    (out_dir / "study.toml").write_text(
        STUDY_TOML.format(seed=seed, scale=scale, n=n_subjects))

    options = {"noise_scale": noise_scale, "passive_drift_scale": passive_drift_scale}
    (out_dir / "README.md").write_text(README.format(
        seed=seed, scale=scale, n=n_subjects,
        compress=("" if compress else " --no-compress")
        + "".join(f" --{k.replace('_', '-')} {v:g}" for k, v in options.items() if v != 1.0),
        trials=len(trials)))

    truth_dir = out_dir / "truth"
    truth_dir.mkdir(exist_ok=True)
    tables = {}
    for name, frames in sorted(result.truth.items()):
        frame = pd.concat(frames, ignore_index=True)
        frame.to_parquet(truth_dir / f"{name}.parquet", index=False)
        tables[name] = {"rows": len(frame), "columns": list(frame.columns)}
    manifest = {"seed": seed, "scale": scale, "subjects": n_subjects,
                "compress": compress, "tables": tables}
    manifest.update({k: v for k, v in options.items() if v != 1.0})
    (truth_dir / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return out_dir
