"""Isometric timing parameters of one contraction: 003 Tables 4.3.6.1 and 4.3.6.2.

All quantities are on the *net* torque (measured torque − weight torque) in N·m; times are seconds
on the recording's clock; delays and durations are reported in ms, rates in N·m/s.

Readings of the tables where they are not explicit (each is a setting where it is a number):

* *Torque Rest*: mean of the ``rest_window_s`` (1 s) before stimulation on; when the file starts
  later than that, the samples there are, and fewer than ``rest_min_samples`` (300) is a flag.
* *Time Torque On*: the last time the torque rose ``torque_onset_threshold_nm`` (0.1 N·m) above
  rest and stayed above until stimulation off: the sample after the last one at or below
  rest + 0.1 N·m, searched from stimulation on to stimulation off.
* *Active Torque*: mean over [0.5 s, 1.5 s) after stimulation on.
* *Time Torque Up 50 % / 95 %*: first sample from Time Torque On with torque − rest ≥ 50 % / 95 %
  of (active − rest).
* *Torque Stim Off*: mean of the ``stim_off_average_samples`` (5) samples either side of Time
  Stim Off and that sample itself.
* *Time Torque Declined*: the sample after the last one at or above Torque Stim Off − 0.1 N·m,
  searched from stimulation off to the next contraction's onset (or the end of the file).
* *Time Torque Down 50 % / 95 %*: first sample from stimulation off with torque at or below
  Torque Stim Off − 50 % / 95 % of (Torque Stim Off − rest).
* Table 4.3.6.2 prints Fall Time 95 % as "Time Torque Off − Time Torque Declines"; Time Torque Off
  is read as Time Torque Down 95 %, by analogy with the rise.
"""

from __future__ import annotations

import numpy as np

from ..signal import sample_rate_hz
from ..study import BiodexSettings

__all__ = ["TIMING_COLUMNS", "timing_parameters"]

TIMING_COLUMNS = [
    "torque_rest_nm", "rest_samples", "time_torque_on_s", "active_torque_nm", "time_up50_s",
    "time_up95_s", "torque_stim_off_nm", "time_torque_declined_s", "time_down50_s",
    "time_down95_s", "rise_delay_ms", "rt50_ms", "rt95_ms", "rr50_nm_per_s", "rr95_nm_per_s",
    "fall_delay_ms", "ft50_ms", "ft95_ms", "fr50_nm_per_s", "fr95_nm_per_s",
]


def timing_parameters(time_s: np.ndarray, net_torque_nm: np.ndarray, on: int, off: int,
                      next_on: int, first_allowed: int, settings: BiodexSettings
                      ) -> tuple[dict, list[str]]:
    """Table 4.3.6.1/4.3.6.2 for the contraction with stimulation on/off at samples ``on``/``off``.

    ``next_on`` is the next contraction's onset sample (or the number of samples);
    ``first_allowed`` the first sample the rest window may use (the previous contraction's
    release, or 0). Returns the parameters (NaN where not measurable) and the reasons why not.
    """
    y = np.asarray(net_torque_nm, dtype=float)
    t = np.asarray(time_s, dtype=float)
    n = y.size
    rate = sample_rate_hz(t)
    out = dict.fromkeys(TIMING_COLUMNS, np.nan)
    flags: list[str] = []
    threshold = settings.torque_onset_threshold_nm

    wanted = int(round(settings.rest_window_s * rate))
    rest_start = max(first_allowed, on - wanted)
    out["rest_samples"] = on - rest_start
    if on - rest_start < min(settings.rest_min_samples, wanted):
        flags.append(f"only {on - rest_start} rest samples before stimulation "
                     f"(biodex.rest_min_samples = {settings.rest_min_samples})")
        if on - rest_start == 0:
            return out, flags
    rest = float(y[rest_start:on].mean())
    out["torque_rest_nm"] = rest

    p0 = on + int(round(settings.plateau_window_s[0] * rate))
    p1 = on + int(round(settings.plateau_window_s[1] * rate))
    if p1 > min(off, n) + 1:
        flags.append("stimulation shorter than the active-torque window "
                     f"(biodex.plateau_window_s = {list(settings.plateau_window_s)})")
        active = np.nan
    else:
        active = float(y[p0:p1].mean())
    out["active_torque_nm"] = active

    rising = y[on:off + 1]
    below = np.flatnonzero(rising <= rest + threshold)
    k_on = on + (int(below[-1]) + 1 if below.size else 0)
    if k_on > off:
        flags.append(f"torque never rose {threshold} N·m above rest before stimulation off "
                     "(biodex.torque_onset_threshold_nm)")
    else:
        out["time_torque_on_s"] = t[k_on]
        if np.isfinite(active):
            for frac, key in ((0.5, "time_up50_s"), (0.95, "time_up95_s")):
                hit = np.flatnonzero(y[k_on:off + 1] - rest >= frac * (active - rest))
                if hit.size:
                    out[key] = t[k_on + hit[0]]

    half = settings.stim_off_average_samples
    if off + half >= n:
        flags.append("file ends too soon after stimulation off")
        return _derive(out, t[on], t[min(off, n - 1)], settings), flags
    stim_off_torque = float(y[max(off - half, 0):off + half + 1].mean())
    out["torque_stim_off_nm"] = stim_off_torque
    falling = y[off:next_on]
    above = np.flatnonzero(falling >= stim_off_torque - threshold)
    k_decl = off + (int(above[-1]) + 1 if above.size else 0)
    if k_decl >= next_on:
        flags.append(f"torque never declined {threshold} N·m below Torque Stim Off before the "
                     "next contraction")
    else:
        out["time_torque_declined_s"] = t[k_decl]
    for frac, key in ((0.5, "time_down50_s"), (0.95, "time_down95_s")):
        hit = np.flatnonzero(falling <= stim_off_torque - frac * (stim_off_torque - rest))
        if hit.size:
            out[key] = t[off + hit[0]]
    return _derive(out, t[on], t[off], settings), flags


def _derive(out: dict, stim_on_s: float, stim_off_s: float, settings: BiodexSettings) -> dict:
    """Table 4.3.6.2: delays, times (ms) and rates (N·m/s)."""
    thr = settings.torque_onset_threshold_nm
    rise = out["active_torque_nm"] - out["torque_rest_nm"]
    fall = out["torque_stim_off_nm"] - out["torque_rest_nm"]
    out["rise_delay_ms"] = 1000 * (out["time_torque_on_s"] - stim_on_s)
    out["fall_delay_ms"] = 1000 * (out["time_torque_declined_s"] - stim_off_s)
    for p in (50, 95):
        rt = out[f"time_up{p}_s"] - out["time_torque_on_s"]
        ft = out[f"time_down{p}_s"] - out["time_torque_declined_s"]
        out[f"rt{p}_ms"] = 1000 * rt
        out[f"ft{p}_ms"] = 1000 * ft
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"rr{p}_nm_per_s"] = (p / 100 * rise - thr) / rt if rt > 0 else np.nan
            out[f"fr{p}_nm_per_s"] = (p / 100 * fall - thr) / ft if ft > 0 else np.nan
    return out
