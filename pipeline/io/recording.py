"""The recording: what every reader returns and every later stage starts from.

A :class:`Recording` holds one trial's samples on one computer's time axis, with channel names,
units and the file's header metadata (raw-formats §2, §6). :func:`calibrate` turns a recording of
volts (or Computer 1 counts) into one of physical units using the session's calibration table
(raw-formats §3), keeping the fits that were applied.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .calibration import Calibration, ChannelFit
from .errors import RawFormatError

__all__ = ["Recording", "calibrate", "as_frame", "CHANNEL_UNITS", "REQUIRED_CALIBRATION"]

#: Physical units of each calibrated channel (raw-formats §3). Uncalibrated channels keep "V" (ADS)
#: or "count" (Computer 1).
CHANNEL_UNITS = {
    "torque": "N·m", "angle": "deg", "current": "mA", "voltage": "V",
    "shear_r": "N", "normal_r": "N", "shear_l": "N", "normal_l": "N",
    "pedal_r": "deg", "pedal_l": "deg",
    "crank": "deg", "velocity": "rpm", "motor_current": "A",
}


#: Channels whose volts (or counts) mean nothing without their calibration line: a recording that
#: has one of these and a calibration table without it cannot be used (raw-formats §3).
REQUIRED_CALIBRATION = frozenset({"torque", "angle", "current", "shear_r", "normal_r", "pedal_r",
                                  "shear_l", "normal_l", "pedal_l", "crank"})


@dataclass(frozen=True)
class Recording:
    """Samples of one trial from one computer.

    ``data`` has one float column per channel; ``time_s`` is that computer's clock in seconds.
    ``counts`` keeps the A/D counts of an ADS file (for saturation checks); ``adc_max_count`` is
    2**bits − 1 there. ``fits`` holds the calibration lines applied, by channel.

    Parameters
    ----------
    source : pathlib.Path
        The raw file read.
    kind : str
        ``"ads"`` (ADS export) or ``"c1"`` (Computer 1 log).
    time_s : numpy.ndarray
        That computer's clock [s]; shape (n,).
    data : pandas.DataFrame
        One float column per channel, n rows, in the units of ``units``.
    units : dict of str to str
        Unit of each channel: ``"V"`` or ``"count"`` before calibration, then
        :data:`CHANNEL_UNITS`.
    meta : dict of str to str
        The file's header, key → value.
    rate_hz : float, optional
        Nominal sampling rate [Hz] (ADS); None for Computer 1.
    counts : numpy.ndarray, optional
        The A/D counts of an ADS file; int64, shape (n, channels).
    adc_max_count : int, optional
        The converter's last count, 2**bits − 1 (ADS).
    fits : dict of str to ChannelFit, optional
        The calibration lines applied, by channel; empty before :func:`calibrate`.
    """

    source: Path
    kind: str  # "ads" or "c1"
    time_s: np.ndarray
    data: pd.DataFrame
    units: dict[str, str]
    meta: dict[str, str]
    rate_hz: float | None = None
    counts: np.ndarray | None = None
    adc_max_count: int | None = None
    fits: dict[str, ChannelFit] = field(default_factory=dict)

    @property
    def channels(self) -> list[str]:
        """Channel names, in file order."""
        return list(self.data.columns)

    @property
    def n_samples(self) -> int:
        """Number of samples (rows)."""
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample [s]; 0 for fewer than two samples."""
        return float(self.time_s[-1] - self.time_s[0]) if self.n_samples > 1 else 0.0

    @property
    def calibrated(self) -> bool:
        """Whether calibration lines have been applied (:func:`calibrate`)."""
        return bool(self.fits)

    def resolution(self, channel: str) -> float:
        """One A/D count of ``channel`` in its (calibrated) units.

        NaN without counts or when the channel never changes. Exact: volts and calibration are
        linear in the counts.

        Parameters
        ----------
        channel : str
            A channel of the recording.

        Returns
        -------
        float
            The value of one count, in the channel's unit (``units[channel]``); NaN for a
            recording without counts (Computer 1) or a channel that never changes.
        """
        if self.counts is None:
            return float("nan")
        c = self.counts[:, self.channels.index(channel)]
        span = float(np.ptp(c))
        return float(np.ptp(self.data[channel].to_numpy()) / span) if span > 0 else float("nan")

    def saturated_samples(self) -> dict[str, int]:
        """Samples per channel at the converter's first or last count (clipped signal).

        Returns
        -------
        dict of str to int
            Channel → number of samples at count 0 or ``adc_max_count``; empty for a recording
            without counts (Computer 1).
        """
        if self.counts is None:
            return {}
        hit = (self.counts == 0) | (self.counts == self.adc_max_count)
        return {c: int(n) for c, n in zip(self.channels, hit.sum(axis=0))}


def calibrate(recording: Recording, calibration: Calibration) -> Recording:
    """Apply the session's calibration lines to every channel they cover (raw-formats §3).

    The angle channel is reported anatomically, from the table's ``anatomical`` row:
    anatomical angle = calibrated angle − calibrated angle at the anatomical reading + stated angle.
    A channel of :data:`REQUIRED_CALIBRATION` without a line, or an angle channel without the
    anatomical row, is a :class:`RawFormatError` naming the calibration file.

    Parameters
    ----------
    recording : Recording
        An uncalibrated recording ([V] or [count]).
    calibration : Calibration
        The session's calibration table.

    Returns
    -------
    Recording
        A copy with every covered channel in its physical unit (:data:`CHANNEL_UNITS`; the knee
        angle anatomical [deg]), ``units`` updated and the applied lines in ``fits``; channels
        without a line keep their values and unit.

    Raises
    ------
    RawFormatError
        If a channel of :data:`REQUIRED_CALIBRATION` has no line, or the recording has an angle
        channel and the table no ``anatomical`` row.
    """
    missing = [c for c in recording.channels if c in REQUIRED_CALIBRATION
               and c not in calibration.fits]
    if missing:
        raise RawFormatError(calibration.source, f"has no calibration rows for channel(s) "
                                                 f"{', '.join(missing)} of {recording.source.name}")
    if "angle" in recording.channels and calibration.anatomical is None:
        raise RawFormatError(calibration.source, "has no 'anatomical' row (the goniometer check) "
                                                 f"for the knee angle of {recording.source.name}")
    values = recording.data.to_numpy(dtype=float, copy=True)
    units = dict(recording.units)
    fits = {}
    for j, channel in enumerate(recording.channels):
        fit = calibration.fits.get(channel)
        if fit is None:
            continue
        column = fit.slope * values[:, j] + fit.intercept
        if channel == "angle":
            stated_deg, reading = calibration.anatomical
            column -= float(fit.apply(reading)) - stated_deg
        values[:, j] = column
        units[channel] = CHANNEL_UNITS.get(channel, "")
        fits[channel] = fit
    data = pd.DataFrame(values, columns=recording.data.columns, copy=False)
    return replace(recording, data=data, units=units, fits=fits)


def as_frame(recording: Recording) -> pd.DataFrame:
    """The samples with their time axis as the first column ``time_s``.

    Parameters
    ----------
    recording : Recording
        Any recording.

    Returns
    -------
    pandas.DataFrame
        ``time_s`` [s], then one column per channel in the recording's units; a copy.
    """
    frame = recording.data.copy()
    frame.insert(0, "time_s", recording.time_s)
    return frame
