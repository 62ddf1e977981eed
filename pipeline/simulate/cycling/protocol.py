"""The cycling protocol (003 §4.4.3–4.4.4): each session's trial plan and each trial's timing.

Session 1 records a passive trial and then 20 s samples at 0–5 min of continuous quadriceps
stimulation; sessions 2 and 3 sweep each group's onset (offset held) and offset (onset held)
around the operator's guess of the best angle, with 10 s stimulation periods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constants import MUSCLES
from .optimum import round5

__all__ = ["ONSET_SWEEP", "OFFSET_SWEEP", "SESSION1_MINUTES", "SESSION1_SAMPLE_S",
           "STIM_PERIOD_S", "PlannedTrial", "session_plan", "SessionFatigue", "SessionWalk",
           "TrialWindow", "trial_window"]

#: Searching strategy (003 §4.4.3), relative to the operator's guess of the best angle, in order.
#: Positive = later (retarded). Onsets start retarded, are advanced past the peak and retarded back;
#: offsets start early, are extended past the peak and brought back.
ONSET_SWEEP = {"full": [30, 25, 20, 15, 10, 5, 0, -5, -10, -15, -20, -15, -10, -5, 0, 5],
               "small": [15, 0, -15]}
OFFSET_SWEEP = {"full": [-30, -25, -20, -15, -10, -5, 0, 5, 10, 15, 20, 15, 10, 5, 0],
                "small": [-15, 15]}
SESSION1_MINUTES = (0, 1, 2, 3, 4, 5)
SESSION1_SAMPLE_S = 20.0
STIM_PERIOD_S = 10.0


@dataclass(frozen=True)
class PlannedTrial:
    """One planned trial: the stimulated group (None: passive), its set firing angles (deg) and
    its kind (``passive``, ``onset``/``offset`` sweep, or ``minute<m>`` of session 1)."""

    muscle: str | None
    onset_deg: float | None
    offset_deg: float | None
    kind: str


def session_plan(session: str, scale: str, method: str, optimum: dict, lag_deg: float,
                 rng: np.random.Generator) -> list[PlannedTrial]:
    """The session's trials in order. Sweeps are centred on the true best angle less the switch
    lag, plus the operator's N(0, 6°) error, rounded to 5°; with the ``trial`` passive method a
    passive trial precedes the first group's sweeps (every group's at full scale)."""
    if session == "cycling1":
        return ([PlannedTrial(None, None, None, "passive")]
                + [PlannedTrial("quadriceps", 300.0, 20.0, f"minute{m}") for m in SESSION1_MINUTES])
    plan = []
    for i, m in enumerate(MUSCLES):
        if method == "trial" and (scale == "full" or i == 0):
            plan.append(PlannedTrial(None, None, None, "passive"))
        o = optimum[m]
        centre_on = round5((o["best_onset_deg"] - lag_deg) + rng.normal(0, 6))
        plan += [PlannedTrial(m, float((centre_on + r) % 360), o["onset_sweep_offset_deg"], "onset")
                 for r in ONSET_SWEEP[scale]]
        centre_off = round5((o["best_offset_deg"] - lag_deg) + rng.normal(0, 6))
        plan += [PlannedTrial(m, o["offset_sweep_onset_set_deg"], float((centre_off + r) % 360),
                              "offset") for r in OFFSET_SWEEP[scale]]
    return plan


@dataclass(frozen=True)
class SessionFatigue:
    """A session's fatigue: strength falls by ``rate_per_trial`` (relative, per trial) in sessions
    2–3, and toward ``inf`` with time constant ``tau_s`` during session 1's continuous cycling."""

    rate_per_trial: float
    inf: float
    tau_s: float


@dataclass
class SessionWalk:
    """What carries over from trial to trial of a session: the C1 time of the next recording (s),
    the start of session 1's continuous cycling (s), and the passive knee's drifting rest angle
    (deg) and stiffness (N·m/deg)."""

    t_s: float
    knee_rest_deg: float
    knee_stiffness_nm_per_deg: float
    cycling_start_s: float | None = None


@dataclass(frozen=True)
class TrialWindow:
    """A trial's log on C1's clock (s), stimulation period, fatigue and truth extras."""

    rec_start_s: float
    rec_end_s: float
    duration_s: float
    gate: tuple
    fatigue: tuple
    extra: dict


def trial_window(session: str, method: str, n: int, planned: PlannedTrial, walk: SessionWalk,
                 fatigue: SessionFatigue, rng: np.random.Generator) -> TrialWindow:
    """When trial ``n`` is recorded and stimulated, and its fatigue (``TrialSpec.fatigue``).

    Session 1: a 20 s passive trial, then 30–60 s later continuous cycling sampled for 20 s at
    each minute. Sessions 2–3: a trial every 40–50 s; an active one stimulates for 10 s after a
    0.8–1.5 s lead and a passive tail (2 s for the ``last_revolution`` passive method).
    """
    m, kind = planned.muscle, planned.kind
    extra = {"passive_method": method, "kind": kind}
    t = walk.t_s
    if session == "cycling1":
        if kind == "passive":
            rec0, dur = t, SESSION1_SAMPLE_S
            gate = (None, None)
            walk.cycling_start_s = t + dur + float(rng.uniform(30, 60))
            fat = (1.0, 1.0, math.inf, 0.0)
        else:
            cycling_start = walk.cycling_start_s
            minute = int(kind[6:])
            rec0, dur = cycling_start + 60.0 * minute, SESSION1_SAMPLE_S
            gate = (cycling_start - 1.0, cycling_start + 60.0 * SESSION1_MINUTES[-1] + dur + 2.0)
            fat = (1.0, fatigue.inf, fatigue.tau_s, cycling_start)
            extra["time_min"] = minute
    else:
        rec0 = t
        fat = (math.exp(-fatigue.rate_per_trial * (n - 1)),) * 2 + (math.inf, 0.0)
        if m is None:
            dur, gate = STIM_PERIOD_S, (None, None)
        else:
            lead = float(rng.uniform(0.8, 1.5))
            tail = 2.0 if method == "last_revolution" else float(rng.uniform(0.2, 0.5))
            gate = (rec0 + lead, rec0 + lead + STIM_PERIOD_S)
            dur = lead + STIM_PERIOD_S + tail
        walk.t_s = t + float(rng.uniform(40, 50))
    rec0 = round(rec0, 4)
    return TrialWindow(rec0, round(rec0 + dur, 4), dur, gate, fat, extra)
