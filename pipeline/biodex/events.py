"""Stimulation events from the stimulator's sample-and-hold current monitor (003 §4.3.6).

The monitor (Figure 4.3.6.1) updates at each 35 Hz pulse to that pulse's current and holds it
until the next; after the last pulse it holds once more and is then released. Hence:

* stimulation on  = the first sample above the current threshold (5 mA, Table 4.3.6.1);
* stimulation off = the row of the *last rise* of the staircase, not the end of its final plateau;
* the stimulation current = the mean of the values the monitor rose to, i.e. the pulse currents
  (the hold circuit's droop between pulses is not the stimulus, so it is not averaged in).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..signal import merge_runs, runs, sample_rate_hz

__all__ = ["EVENT_COLUMNS", "stimulation_events"]

EVENT_COLUMNS = ["contraction", "stim_on_idx", "stim_off_idx", "release_idx", "stim_on_s",
                 "stim_off_s", "current_ma", "n_pulses", "stim_never_stops"]


def stimulation_events(time_s: np.ndarray, current_ma: np.ndarray, threshold_ma: float = 5.0,
                       rise_ma: float = 0.5, min_gap_s: float = 0.2) -> pd.DataFrame:
    """One row per stimulation train found in the current monitor.

    Trains are runs of samples above ``threshold_ma``; runs closer than ``min_gap_s`` are one
    train. Within a train a *rise* is a sample-to-sample increase of more than ``rise_ma`` (each
    pulse restores the held value; quantisation steps are smaller). ``stim_off_idx`` is the sample
    at the top of the last rise. ``stim_never_stops`` marks a train still on at the end of the
    file, whose off time is then unknown (NaN).
    """
    t = np.asarray(time_s, dtype=float)
    i = np.asarray(current_ma, dtype=float)
    rate = sample_rate_hz(t) if t.size > 1 else 1.0
    starts, stops = runs(i > threshold_ma)
    starts, stops = merge_runs(starts, stops, max(1, int(round(min_gap_s * rate))))
    rises = np.flatnonzero(np.diff(i) > rise_ma) + 1  # index of the sample after the jump
    rows = []
    for n, (start, stop) in enumerate(zip(starts, stops), start=1):
        inside = rises[(rises >= start) & (rises < stop)]
        tops = np.union1d([start], inside)  # the first sample above threshold is the first pulse
        never_stops = bool(stop >= i.size)
        off = int(tops[-1])
        rows.append({
            "contraction": n, "stim_on_idx": int(start),
            "stim_off_idx": -1 if never_stops else off,
            "release_idx": int(stop), "stim_on_s": t[start],
            "stim_off_s": np.nan if never_stops else t[off],
            "current_ma": float(i[tops].mean()), "n_pulses": int(tops.size),
            "stim_never_stops": never_stops})
    return pd.DataFrame(rows, columns=EVENT_COLUMNS)
