"""The simulator's shared pieces: transducers, A/D conversion, calibration tables, trials.csv.

The raw files are written by the writers beside their readers, :func:`pipeline.io.write_ads`
(raw-formats §2) and :func:`pipeline.io.write_c1` (§6); the calibration table (§3) is written
here, so that the readers in :mod:`pipeline.io` are exercised on files that look like the lab's.
The session-specific physiology lives in :mod:`pipeline.simulate.biodex` and
:mod:`pipeline.simulate.cycling`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..io.ads import ADC_BITS, ADC_RANGE_V     # the lab's converter: 12 bits, -10 ... 10 V

__all__ = ["ADC_BITS", "ADC_RANGE_V", "TRIAL_COLUMNS", "Transducer", "volts_to_counts",
           "values_to_counts", "CalibrationTable", "SubjectSpec", "SimOutput", "trial_row",
           "ads_name", "calibration_name"]

#: Columns of trials.csv in the order the simulator writes them (raw-formats §4); extras follow.
TRIAL_COLUMNS = [
    "subject", "session", "trial", "file", "file_c1", "calibration", "active", "angle_deg",
    "velocity_dps", "muscle", "onset_deg", "offset_deg", "reference_current_ma",
]


@dataclass(frozen=True)
class Transducer:
    """A linear analogue transducer: ``value = slope * volts + intercept`` (raw-formats §3).

    For Computer 1's digital channels the "volts" are the ergometer's raw counts.
    """

    slope: float
    intercept: float

    def to_reading(self, value):
        """The instrument reading (volts, or C1 counts) that a physical value produces."""
        return (np.asarray(value, dtype=float) - self.intercept) / self.slope


def volts_to_counts(volts, bits: int = ADC_BITS, range_v=ADC_RANGE_V) -> np.ndarray:
    """Quantise volts to A/D counts, the inverse of ``volts = lo + count*(hi-lo)/2**bits``.

    Values beyond the range saturate at 0 and ``2**bits - 1`` as a real converter does.
    """
    lo, hi = range_v
    counts = np.floor((np.asarray(volts, dtype=float) - lo) * (2**bits) / (hi - lo) + 0.5)
    return np.clip(counts, 0, 2**bits - 1).astype(np.int64)


def values_to_counts(values, transducer: Transducer | None, bits: int = ADC_BITS,
                     range_v=ADC_RANGE_V) -> np.ndarray:
    """Physical values through a transducer to A/D counts (``None``: values already in volts)."""
    volts = values if transducer is None else transducer.to_reading(values)
    return volts_to_counts(volts, bits, range_v)


@dataclass
class CalibrationTable:
    """Rows of a calibration CSV being assembled (raw-formats §3)."""

    rows: list[tuple[str, float, float]] = field(default_factory=list)

    def add(self, channel: str, transducer: Transducer, knowns, rng: np.random.Generator,
            reading_noise: float, decimals: int = 3) -> None:
        """Log the readings the instrument gives in known states (plus reading noise)."""
        for known in knowns:
            reading = float(transducer.to_reading(known)) + rng.normal(0.0, reading_noise)
            self.rows.append((channel, float(known), round(reading, decimals)))

    def add_row(self, channel: str, known: float, reading: float) -> None:
        self.rows.append((channel, float(known), float(reading)))

    def write(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        frame = pd.DataFrame(self.rows, columns=["channel", "known", "reading"])
        text = "channel,known,reading\n" + "".join(
            f"{c},{k:g},{r:g}\n" for c, k, r in frame.itertuples(index=False))
        path.write_text(text)
        return path


@dataclass(frozen=True)
class SubjectSpec:
    """One simulated subject: the row of subjects.csv plus the index used to derive RNG streams."""

    index: int
    subject: str
    sex: str
    body_mass_kg: float
    thigh_length_m: float
    shank_length_m: float
    crank_length_m: float
    hip_x_m: float
    hip_y_m: float
    lesion: str
    asia: str

    def row(self) -> dict:
        return {k: getattr(self, k) for k in (
            "subject", "sex", "lesion", "asia", "body_mass_kg", "thigh_length_m",
            "shank_length_m", "crank_length_m", "hip_x_m", "hip_y_m")}


@dataclass
class SimOutput:
    """What a protocol simulator returns: trials.csv rows and named ground-truth tables."""

    trials: list[dict] = field(default_factory=list)
    truth: dict[str, list[pd.DataFrame]] = field(default_factory=dict)

    def add_truth(self, name: str, frame: pd.DataFrame) -> None:
        self.truth.setdefault(name, []).append(frame)

    def extend(self, other: "SimOutput") -> None:
        self.trials.extend(other.trials)
        for name, frames in other.truth.items():
            self.truth.setdefault(name, []).extend(frames)


def trial_row(**values) -> dict:
    """A trials.csv row with every required column present (empty where not applicable)."""
    row = {c: "" for c in TRIAL_COLUMNS}
    row.update(values)
    return row


def ads_name(subject: str, session: str, trial: int, compress: bool, suffix: str = ".ads") -> str:
    """Relative path of a trial's file inside the study folder."""
    name = f"{subject}/{session}/{subject}_{session}_t{trial:03d}{suffix}"
    return name + (".gz" if compress else "")


def calibration_name(subject: str, session: str) -> str:
    return f"calibration/{subject}_{session}.csv"
