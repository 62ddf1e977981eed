"""The QA table: one row per check, written by every stage into ``processed/<study>/qa``.

A row says where the check was made (a trial, a subject-session, the study), which check it was,
``pass``/``warn``/``fail``, the value found, the limit it was held against and a message a
researcher can act on (docs/methods.md §QA). Stages build rows with :func:`check` and a ``where``
from :func:`where`, :func:`where_session` or :func:`where_study`, and return them as one table
(:func:`qa_rows`) under the key ``"qa"``; the runner concatenates the stages' tables in run order.
"""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

__all__ = ["QA_COLUMNS", "TRIAL_KEYS", "check", "qa_rows", "where", "where_session",
           "where_study"]

#: The columns identifying a trial, in every per-trial table and QA row.
TRIAL_KEYS = ["trial_id", "subject", "session", "trial"]

#: The QA table's columns, in order.
QA_COLUMNS = [*TRIAL_KEYS, "stage", "check", "status", "value", "limit", "message"]


def where(trial: Mapping, stage: str) -> dict:
    """The QA location of one trial: its :data:`TRIAL_KEYS` and the stage that checked it."""
    return {k: trial[k] for k in TRIAL_KEYS} | {"stage": stage}


def where_session(subject: str, session: str, stage: str) -> dict:
    """The QA location of a subject-session as a whole (no trial): e.g. its calibration."""
    return {"trial_id": "", "subject": subject, "session": session, "trial": pd.NA,
            "stage": stage}


def where_study(stage: str) -> dict:
    """The QA location of the study as a whole: a check across subjects."""
    return where_session("", "", stage)


def check(where: Mapping, name: str, status: str, value: float | None = None,
          limit: float | None = None, message: str | None = None) -> dict:
    """One QA row: check ``name`` at ``where`` gave ``status`` (``pass``, ``warn`` or ``fail``).

    ``value`` and ``limit`` are what was measured and what it was held against (same unit);
    left out (``None``) they are empty in the table, as is a ``message`` left out.
    """
    row = {**where, "check": name, "status": status}
    for key, given in (("value", value), ("limit", limit), ("message", message)):
        if given is not None:
            row[key] = given
    return row


def qa_rows(rows: list[dict]) -> pd.DataFrame:
    """A QA table with the standard columns (:data:`QA_COLUMNS`), whatever subset each row gives."""
    frame = pd.DataFrame(rows, columns=QA_COLUMNS)
    if not len(frame):
        return frame
    frame["trial"] = pd.to_numeric(frame["trial"], errors="coerce").astype("Int64")
    return frame.astype({"value": float, "limit": float})
