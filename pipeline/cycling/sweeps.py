"""Which sweep of the searching strategy each cycling trial belongs to (seed 003 §4.4.3).

Sessions two and three searched for the firing angles that maximise power (003 §4.4.3,
"Searching Strategy"): for each muscle in turn the stimulation onset was advanced, then retarded
back over the peak, with the offset held (an *onset sweep*); "the process was then repeated to
find the maximum angle where stimulation could be turned off" (an *offset sweep*: the onset
held, the offset varied). The peak-angle regressions (003 §4.4.4, Eq. 4.4.4.3–4.4.4.6;
:mod:`pipeline.stats.peaks`) need each trial's sweep. trials.csv holds the set angles
(``onset_deg``, ``offset_deg``) in trial order, which is enough to recover it.

The rule (:func:`infer_sweeps`), within one subject, session and muscle, over its active trials
with both set angles in trial order (passive trials, other muscles' trials and trials without set
angles are skipped and do not break a run):

* a **run holding the offset** is a maximal stretch of consecutive trials with the same set
  offset; when its onsets take two or more values it is an onset sweep and each of its trials is
  in the onset sweep;
* a **run holding the onset** likewise: the same set onset, two or more offsets → an offset sweep;
* so a step where only the onset changes continues the onset sweep, a step where only the offset
  changes continues the offset sweep, a step where both angles repeat (a repeated angle pair)
  stays in whichever runs are under way, and a step where both change ends both runs;
* a trial in both an onset and an offset sweep is where the two meet (in the small simulated and
  example studies the first offset-sweep trial often has the onset sweep's held offset): it is a
  valid point of both regressions — its onset lies on the onset curve at the held offset, its
  offset on the offset curve at the held onset — so it enters both, ``sweep = "onset+offset"``.
  The angles cannot tell which sweep the operator meant it for (the simulator labels it
  "offset" in its small plan and "onset" in its full one, with the same angle steps either
  side). Measured on simulated studies (seed 11, 5 subjects, ``nmes run`` with trials.csv's
  ``sweep`` column removed vs kept; mean |peak − truth| over the pooled fits with a maximum): small
  scale 5.0° vs 26.9° (with its junctions the hamstring onset fit finds its maximum inside the
  angles tested; quadriceps onset −7.4° vs −2.0°, SE 6°), full scale 6.9° vs 7.0° (each
  regression within 0.3° of the other run's error or closer to the truth). In a generator
  experiment with a junction in every one of 120 subject-days (static muscle law, as
  tests/test_stats_coverage.py), keeping it out of the onset regression (the small plan's label)
  leaves 3-point onset sweeps whose pooled fits mostly fail (mean error 33–47° vs 4–6°), and
  adding it to the offset regression as well changes the offset errors by less than 0.4°;
* a subject/session/muscle whose trials all have one angle pair (the fatigue session
  ``cycling1``, 300–20°) was not searched: no sweep, no warning;
* a trial of a searched subject/session/muscle that is in no sweep (e.g. an isolated trial whose
  two angles both differ from both neighbours') gets an empty sweep and a QA warning.

:func:`assign_sweeps` adds trials.csv's optional ``sweep`` column: where present and non-empty for
a row it overrides the inference (``onset``, ``offset`` or ``onset+offset``; anything else is a QA
warning and treated as empty), and says where each value came from (``sweep_source``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..qa import check, where

__all__ = ["ANGLE_DECIMALS", "SWEEP_VALUES", "assign_sweeps", "infer_sweeps"]

#: the values of ``sweep``; "onset+offset" is a trial of both regressions
SWEEP_VALUES = ("onset", "offset", "onset+offset")
#: set angles equal to this many decimals (mod 360) are the same angle
ANGLE_DECIMALS = 6


def _fmt(deg: float) -> str:
    return f"{deg:g}°"


def infer_sweeps(trials: pd.DataFrame) -> pd.DataFrame:
    """Each trial's sweep from its set firing angles and trial order (module notes for the rule).

    Parameters
    ----------
    trials
        trials.csv rows: ``subject``, ``session``, ``trial`` (the order of collection),
        ``active`` (1 stimulated), ``muscle``, ``onset_deg``, ``offset_deg`` (set angles, deg);
        ``trial_id`` is used in messages when present.

    Returns
    -------
    DataFrame on ``trials.index`` with ``sweep`` (``"onset"``, ``"offset"``, ``"onset+offset"``
    or ``""``) and ``reason`` (non-empty only for a trial of a searched subject/session/muscle
    that fits no sweep: why, naming its neighbours).
    """
    out = pd.DataFrame({"sweep": "", "reason": ""}, index=trials.index, dtype=object)
    if trials.empty:
        return out
    on = pd.to_numeric(trials["onset_deg"], errors="coerce")
    off = pd.to_numeric(trials["offset_deg"], errors="coerce")
    order = pd.to_numeric(trials["trial"], errors="coerce")
    active = pd.to_numeric(trials["active"], errors="coerce") == 1
    muscle = trials["muscle"].where(trials["muscle"].notna(), "").astype(str)
    use = active & np.isfinite(on) & np.isfinite(off) & order.notna() & (muscle != "")
    if not use.any():
        return out
    ids = (trials["trial_id"].astype(str) if "trial_id" in trials.columns else
           trials["subject"].astype(str) + "/" + trials["session"].astype(str) + "/"
           + order.astype("Int64").astype(str))
    c = pd.DataFrame({
        "key": (trials["subject"].astype(str) + "\x1f" + trials["session"].astype(str) + "\x1f"
                + muscle)[use],
        "order": order[use].astype(float),
        # 360° and 0° are the same crank angle
        "on": np.round(on[use].astype(float) % 360.0, ANGLE_DECIMALS) % 360.0,
        "off": np.round(off[use].astype(float) % 360.0, ANGLE_DECIMALS) % 360.0,
        "id": ids[use], "muscle": muscle[use]})
    c = c.sort_values(["key", "order"], kind="stable")
    new_group = c["key"] != c["key"].shift()
    # maximal runs of consecutive trials holding one offset (onset sweeps) / one onset (offset)
    holds_off = (new_group | (c["off"] != c["off"].shift())).cumsum()
    holds_on = (new_group | (c["on"] != c["on"].shift())).cumsum()
    in_onset = c.groupby(holds_off)["on"].transform("nunique") >= 2
    in_offset = c.groupby(holds_on)["off"].transform("nunique") >= 2
    searched = ((c.groupby("key")["on"].transform("nunique") >= 2)
                | (c.groupby("key")["off"].transform("nunique") >= 2))
    c["sweep"] = np.select([in_onset & in_offset, in_onset, in_offset],
                           ["onset+offset", "onset", "offset"], "")
    out.loc[c.index, "sweep"] = c["sweep"]

    lost = c.index[(searched & (c["sweep"] == "")).to_numpy()]
    if len(lost):
        g = c.groupby("key")
        prev = {k: g[k].shift(1) for k in ("id", "on", "off")}
        nxt = {k: g[k].shift(-1) for k in ("id", "on", "off")}

        def neighbour(side: dict, i, word: str) -> str:
            if pd.isna(side["id"].loc[i]):
                return f"{word}: none"
            return (f"{word}: {side['id'].loc[i]} at {_fmt(side['on'].loc[i])}/"
                    f"{_fmt(side['off'].loc[i])}")

        for i in lost:
            out.at[i, "reason"] = (
                f"{c.at[i, 'id']} ({c.at[i, 'muscle']}, onset/offset {_fmt(c.at[i, 'on'])}/"
                f"{_fmt(c.at[i, 'off'])}) is in no sweep: no consecutive {c.at[i, 'muscle']} trial "
                f"holds its offset at another onset or its onset at another offset "
                f"({neighbour(prev, i, 'before')}; {neighbour(nxt, i, 'after')}); "
                "it enters no peak-angle regression")
    return out


def _explicit(trials: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """trials.csv's own ``sweep`` and the rows whose value is not a sweep.

    The values are normalised; "" where empty or not a sweep.
    """
    if "sweep" not in trials.columns:
        empty = pd.Series("", index=trials.index, dtype=object)
        return empty, pd.Series(False, index=trials.index)
    raw = trials["sweep"]
    text = raw.where(raw.notna(), "").astype(str).str.strip().str.lower()
    bad = (text != "") & ~text.isin(SWEEP_VALUES)
    return text.where(~bad, ""), bad


def assign_sweeps(trials: pd.DataFrame) -> tuple[pd.DataFrame, list[dict]]:
    """``sweep`` and ``sweep_source`` of every trial, with trials.csv's ``sweep`` overriding.

    Parameters
    ----------
    trials
        trials.csv rows with ``trial_id`` (the columns :func:`infer_sweeps` reads, and the
        optional ``sweep``). A repeated ``trial_id`` counts once (its first row).

    Returns
    -------
    table
        ``trial_id``, ``sweep`` (``"onset"``, ``"offset"``, ``"onset+offset"`` or ``""``) and
        ``sweep_source`` (``"trials.csv"``: the row's own non-empty, valid ``sweep``;
        ``"inferred"``: from the set angles; ``""``: no sweep).
    qa
        QA rows (stage ``cycling``, check ``sweep``, status ``warn``): a trials.csv ``sweep``
        that is not a sweep (ignored: the inferred value is used), and a trial of a searched
        subject/session/muscle that fits no sweep and has no trials.csv value.
    """
    t = trials.drop_duplicates("trial_id")
    inferred = infer_sweeps(t)
    given, bad = _explicit(t)
    use_given = given != ""
    sweep = given.where(use_given, inferred["sweep"])
    source = np.where(use_given, "trials.csv", np.where(sweep != "", "inferred", ""))
    table = pd.DataFrame({"trial_id": t["trial_id"].to_numpy(), "sweep": sweep.to_numpy(),
                          "sweep_source": source})
    qa = []
    trial_no = pd.to_numeric(t["trial"], errors="coerce")

    def row(i, message: str) -> dict:
        # the trial number as a number (trials.csv may hold it as text)
        return check(where(t.loc[i], "cycling") | {"trial": trial_no.loc[i]}, "sweep", "warn",
                     message=message)

    for i in t.index[bad.to_numpy()]:
        fallback = inferred.at[i, "sweep"]
        qa.append(row(i, f"{t.at[i, 'trial_id']}: trials.csv column 'sweep' is "
                         f"{str(t.at[i, 'sweep']).strip()!r}, not one of {', '.join(SWEEP_VALUES)} "
                         f"(or empty); ignored, "
                         + (f"inferred from the set angles: {fallback!r}" if fallback else
                            "and none inferred from the set angles")))
    lost = (inferred["reason"] != "") & ~use_given
    for i in t.index[lost.to_numpy()]:
        qa.append(row(i, inferred.at[i, "reason"]))
    return table, qa
