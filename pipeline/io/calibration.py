"""Calibration tables (raw-formats §3; seed 003 §4.3.3, §4.4.1).

Each channel of a session's ``calibration/*.csv`` gets the least-squares line
``value = slope × reading + intercept`` over its rows; its R² is kept so that QA can hold it
against the lab's expectation (> 0.999 Biodex torque and angle, > 0.99 pedal forces).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ._text import read_payload  # gzip and empty-file handling shared with the other readers
from .errors import RawFormatError

__all__ = ["ChannelFit", "Calibration", "fit_line", "read_calibration", "ANATOMICAL",
           "REQUIRED_COLUMNS"]

ANATOMICAL = "anatomical"
REQUIRED_COLUMNS = ("channel", "known", "reading")


@dataclass(frozen=True)
class ChannelFit:
    """A calibration line: ``value = slope * reading + intercept``, with its R² and point count.

    Parameters
    ----------
    channel : str
        Channel name, as in the recording.
    slope : float
        Physical units per reading unit (e.g. [N·m/V] for torque, [deg/count] for the crank).
    intercept : float
        Value at a reading of 0, in the channel's physical unit
        (:data:`~pipeline.io.recording.CHANNEL_UNITS`).
    r_squared : float
        Coefficient of determination of the fit (dimensionless).
    n_points : int
        Number of calibration rows fitted.
    """

    channel: str
    slope: float
    intercept: float
    r_squared: float
    n_points: int

    def apply(self, reading):
        """The calibrated value of a reading.

        Parameters
        ----------
        reading : array_like
            Readings, in the recording's unit ([V] for ADS, [count] for Computer 1).

        Returns
        -------
        numpy.ndarray
            ``slope * reading + intercept``, in the channel's physical unit; float, the shape of
            ``reading``.
        """
        return self.slope * np.asarray(reading, dtype=float) + self.intercept


@dataclass(frozen=True)
class Calibration:
    """One session's calibration: a fit per channel and the goniometer check, if any.

    ``anatomical`` is ``(stated_angle_deg, angle_reading)`` from the ``anatomical`` row.

    Parameters
    ----------
    source : pathlib.Path
        The calibration CSV, named in errors.
    fits : dict of str to ChannelFit
        Calibration line by channel, in first-appearance order.
    anatomical : tuple of float, optional
        ``(stated_angle_deg, angle_reading)``: the goniometer's knee angle [deg] and the angle
        channel's reading there [V]; None without an ``anatomical`` row.
    """

    source: Path
    fits: dict[str, ChannelFit]
    anatomical: tuple[float, float] | None = None


def fit_line(channel: str, known: np.ndarray, reading: np.ndarray) -> ChannelFit:
    """Least-squares calibration line of ``known`` on ``reading`` (scipy.stats.linregress).

    Parameters
    ----------
    channel : str
        Channel name.
    known : numpy.ndarray
        Applied known values, in the channel's physical unit; shape (n,), n ≥ 2.
    reading : numpy.ndarray
        The channel's readings at those values ([V] or [count]); shape (n,), not all equal.

    Returns
    -------
    ChannelFit
        Slope, intercept, R² and ``n``.
    """
    from scipy import stats         # slow to import (~0.7 s): imported when a table is read
    result = stats.linregress(reading, known)
    return ChannelFit(channel, float(result.slope), float(result.intercept),
                      float(result.rvalue**2), int(len(known)))


def read_calibration(path: Path | str) -> Calibration:
    """Read and fit a calibration CSV; a malformed table is a :class:`RawFormatError`.

    Parameters
    ----------
    path : pathlib.Path or str
        The calibration table (``channel,known,reading`` columns; ``.csv``, or ``.gz``
        compressed).

    Returns
    -------
    Calibration
        A :class:`ChannelFit` per channel and the ``anatomical`` row, if any.

    Raises
    ------
    RawFormatError
        If the file cannot be read or is not a CSV table, a column is missing, it has no rows, a
        ``known`` or ``reading`` is not a number, a channel name is empty, a channel has fewer
        than two rows with different readings, there is more than one ``anatomical`` row, or an
        ``anatomical`` row comes without ``angle`` rows (naming the line where there is one).
    """
    path = Path(path)
    payload = read_payload(path)
    try:
        frame = pd.read_csv(io.BytesIO(payload), dtype=str, skip_blank_lines=True,
                            keep_default_na=False)
    except pd.errors.ParserError as exc:
        raise RawFormatError(path, f"is not a valid CSV table ({exc})") from None
    frame.columns = [c.strip() for c in frame.columns]
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise RawFormatError(path, f"missing column(s) {', '.join(missing)}; expected header "
                                   "'channel,known,reading'", 1)
    if frame.empty:
        raise RawFormatError(path, "has a header but no calibration rows")
    numbers = {}
    for column in ("known", "reading"):
        values = pd.to_numeric(frame[column].str.strip(), errors="coerce")
        bad = np.flatnonzero(values.isna().to_numpy())
        if bad.size:
            row = int(bad[0])
            raise RawFormatError(path, f"column '{column}': {frame[column].iloc[row]!r} is not a "
                                       "number", row + 2)
        numbers[column] = values.to_numpy(dtype=float)
    channels = frame["channel"].str.strip().to_numpy()
    empty = np.flatnonzero(channels == "")
    if empty.size:
        raise RawFormatError(path, "empty channel name", int(empty[0]) + 2)

    fits: dict[str, ChannelFit] = {}
    anatomical = anatomical_line = None
    for channel in dict.fromkeys(channels):  # first-appearance order
        rows = np.flatnonzero(channels == channel)
        known, reading = numbers["known"][rows], numbers["reading"][rows]
        if channel == ANATOMICAL:
            if rows.size != 1:
                raise RawFormatError(path, "expected exactly one 'anatomical' row, found "
                                           f"{rows.size}", int(rows[1]) + 2)
            anatomical = (float(known[0]), float(reading[0]))
            anatomical_line = int(rows[0]) + 2
            continue
        if rows.size < 2 or np.ptp(reading) == 0:
            raise RawFormatError(path, f"channel '{channel}' needs at least two rows with "
                                       "different readings to fit a line", int(rows[0]) + 2)
        fits[channel] = fit_line(channel, known, reading)
    if anatomical is not None and "angle" not in fits:
        raise RawFormatError(path, "an 'anatomical' row needs the 'angle' channel calibrated too "
                                   "(no 'angle' rows in the table)", anatomical_line)
    return Calibration(path, fits, anatomical)
