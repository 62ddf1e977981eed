"""The study simulator: a complete raw study in the lab's formats, with the ground truth it used.

``simulate_study`` writes ``study.toml``, ``subjects.csv``, ``trials.csv``, ``calibration/`` and the
recordings (raw-formats §1–6), and ``truth/`` with one Parquet table per recovered quantity plus
``truth/manifest.json``. The pipeline never reads ``truth/`` except in ``nmes validate``.

Each subject and protocol draws from its own random stream,
``SeedSequence([seed, subject_index, protocol])``, so the same seed always gives the same bytes and
adding a subject does not change the others.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .common import TRIAL_COLUMNS, SimOutput, SubjectSpec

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
    from . import biodex, cycling  # imported here: they import this package's common module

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
