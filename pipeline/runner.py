"""The stage runner: each stage reads named tables and writes named tables.

A stage (:class:`pipeline.registry.Stage`) declares the tables it ``requires``, reads when present
(``optional``) and ``provides``, and is a plain function of a :class:`Context`. The stages are
listed once, in :data:`pipeline.stages.PACKAGES`; :func:`run_stages` runs whichever list it is
given, in order. Every stage may also return a ``qa`` table (:mod:`pipeline.qa`): the runner
concatenates them all into ``processed/<study>/qa``.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
import traceback
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np
import pandas as pd

from . import io as rawio
from .provenance import provenance
from .qa import check, qa_rows, where_study
from .registry import Stage
from .study import Study
from .tables import (UserError, current_umask, check_output_folder, claim_output_folder,
                     is_nmes_file, output_errors, read_table, write_json, write_marker,
                     write_table)

__all__ = ["Context", "RunResult", "carry_trial_columns", "output_folders", "rewrite_stage_tables",
           "run_stages"]


def rewrite_stage_tables(processed: Path, stage: str, tables: dict[str, pd.DataFrame]) -> None:
    """Write one stage's recomputed tables into an existing processed folder (``nmes stats``,
    ``nmes model compare``): each table replaced atomically, and that stage's rows of ``qa``
    (``tables["qa"]``) replacing the ones the last run wrote. ``processed`` must be a folder nmes
    owns (an earlier version's is adopted and marked): otherwise :class:`UserError`."""
    claim_output_folder(processed, "processed")   # an nmes folder, or a refusal (UserError)
    tables = dict(tables)
    qa_new = tables.pop("qa", qa_rows([]))
    with output_errors(processed):
        for name, frame in tables.items():
            write_table(processed, name, frame)
        qa = read_table(processed, "qa")
        if qa is not None and "stage" in qa.columns:
            mine = (qa["stage"] == stage).to_numpy()
            at = int(np.argmax(mine)) if mine.any() else len(qa)     # where the run put them
            keep = qa[~mine]
            before, after = keep[keep.index < at], keep[keep.index >= at]
            parts = [p for p in (before, qa_new, after) if len(p)]
            qa = pd.concat(parts, ignore_index=True) if parts else qa_rows([])
        else:
            qa = qa_new
        write_table(processed, "qa", qa)


INTERNAL_TRIAL_COLUMNS = ("path", "path_c1", "path_calibration", "valid")


def carry_trial_columns(table: pd.DataFrame, trials: pd.DataFrame) -> pd.DataFrame:
    """``table`` with the trials.csv columns it lacks, joined on ``trial_id`` (raw-formats §4:
    extra columns are carried through to every output table)."""
    if table.empty or "trial_id" not in table.columns:
        return table
    extra = [c for c in trials.columns if c not in table.columns
             and c not in INTERNAL_TRIAL_COLUMNS]
    # A duplicated trial id (both rows set aside) must not multiply the table's rows.
    source = trials[["trial_id", *extra]].drop_duplicates("trial_id")
    return table.merge(source, on="trial_id", how="left")


@dataclass
class Context:
    """What a stage sees: the study, the tables so far, and loaders for its recordings."""

    study: Study
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    progress: bool = False
    failed_trials: dict[str, str] = field(default_factory=dict)
    stage_errors: dict[str, str] = field(default_factory=dict)
    _calibrations: dict[Path, rawio.Calibration] = field(default_factory=dict)
    _recordings: OrderedDict = field(default_factory=OrderedDict)
    _repeats: dict[str, int] = field(default_factory=dict)
    cache_size: int = 8
    timings_s: dict[str, float] = field(default_factory=dict)   # for run.json, never the tables

    def report_failure(self, trial_id: str, message: str) -> None:
        """One clear line on stderr and a record for the exit status. The same message for
        further trials (one bad calibration row fails every trial of its session) is counted,
        not repeated: :meth:`print_repeats` says how many."""
        if trial_id not in self.failed_trials:
            self.failed_trials[trial_id] = message
            if message in self._repeats:
                self._repeats[message] += 1
            else:
                self._repeats[message] = 0
                print(f"nmes: {trial_id}: {message}", file=sys.stderr)

    def print_repeats(self) -> None:
        """One line per failure message that more trials than the first one shared."""
        for message, more in self._repeats.items():
            if more:
                print(f"nmes: ... and {more} more trial(s) with the same problem: {message}",
                      file=sys.stderr)

    def calibration(self, path: Path) -> rawio.Calibration:
        if path not in self._calibrations:
            self._calibrations[path] = rawio.read_calibration(path)
        return self._calibrations[path]

    def recordings(self, trial: pd.Series) -> dict[str, rawio.Recording]:
        """The trial's calibrated recordings: ``{"main": ...}`` plus ``"c1"`` for cycling.

        Raises :class:`~pipeline.io.RawFormatError` for a bad file. A few recent trials are
        cached so that consecutive stages do not read the same files twice.
        """
        key = trial["trial_id"]
        if key in self._recordings:
            self._recordings.move_to_end(key)
            return self._recordings[key]
        calibration = self.calibration(trial["path_calibration"])
        result = {"main": rawio.calibrate(rawio.read_ads(trial["path"]), calibration)}
        if trial.get("path_c1") is not None and not pd.isna(trial.get("path_c1")):
            result["c1"] = rawio.calibrate(rawio.read_c1(trial["path_c1"]), calibration)
        self._recordings[key] = result
        while len(self._recordings) > self.cache_size:
            self._recordings.popitem(last=False)
        return result

    def iterate(self, items, label: str):
        """``items`` (a table's rows, or any sequence) with click's progress bar on a terminal,
        quietly otherwise."""
        rows = [row for _, row in items.iterrows()] if isinstance(items, pd.DataFrame) else list(
            items)
        if self.progress and sys.stderr.isatty():
            with click.progressbar(rows, label=label, file=sys.stderr) as bar:
                yield from bar
        else:
            yield from rows


@dataclass
class RunResult:
    processed_dir: Path
    report_path: Path | None
    tables: dict[str, pd.DataFrame]
    failed_trials: dict[str, str]

    @property
    def ok(self) -> bool:
        return not self.failed_trials


def output_folders(study: Study, processed_root: Path, reports_root: Path) -> tuple[Path, Path]:
    """``processed_root/<study>/`` and ``reports_root/<study>/``, checked before anything runs.

    Raises :class:`~pipeline.tables.UserError` (one line, exit status 2) when either cannot be
    used: an existing folder nmes does not own (:func:`~pipeline.tables.check_output_folder`), a
    root that is a file, the two being the same folder or one inside the other, or a folder inside
    the study folder (nmes never writes under it).
    """
    folders = {"processed": Path(processed_root) / study.name,
               "reports": Path(reports_root) / study.name}
    study_root = Path(study.root).resolve()
    for kind, folder in folders.items():
        root = folder.parent
        if root.exists() and not root.is_dir():
            raise UserError(f"cannot use {root} as the --{kind} folder: it is a file")
        if folder.resolve().is_relative_to(study_root):
            raise UserError(f"{folder} is inside the study folder {study_root}, which nmes never "
                            f"writes into; pass --{kind} with a folder outside it")
        check_output_folder(folder, kind)
    a, b = (f.resolve() for f in folders.values())
    if a.is_relative_to(b) or b.is_relative_to(a):         # the same folder, or one in the other
        raise UserError(f"--processed and --reports give overlapping folders "
                        f"({folders['processed']} and {folders['reports']}); each must be a "
                        "folder of its own")
    return folders["processed"], folders["reports"]


def run_stages(study: Study, stages: Sequence[Stage], processed_root: Path,
               progress: bool = False) -> tuple[Context, Path]:
    """Run ``stages`` in order and write their tables to ``processed_root/<study>/``.

    Everything is written into a fresh temporary folder beside the target, which replaces the
    previous run's folder only when the run is complete: an interrupted run leaves the last
    complete set of tables, never a mixture. A stage that raises (a bug, not bad data: bad data is
    reported per trial) is reported on stderr and in ``qa``; later stages that need its tables are
    skipped, the others still run, and ``ctx.stage_errors`` says what happened.

    The target must be absent or a folder nmes owns (docs/output-layout.md); otherwise, and when
    the outputs cannot be written (permission denied, a root that is a file, a full disk), this
    raises :class:`~pipeline.tables.UserError` and leaves the target as it was.
    """
    if Path(study.name).name != study.name or study.name in ("", ".", ".."):
        # load_study refuses such names (a Problem on study.name); a Study built otherwise is a bug
        raise ValueError(f"study name {study.name!r} is not one folder name")
    final = Path(processed_root) / study.name
    with output_errors(final):
        check_output_folder(final, "processed")     # before the work, so a refusal costs nothing
        final.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{study.name}.", suffix=".tmp", dir=final.parent))
        try:
            os.chmod(work, 0o777 & ~current_umask())
            write_marker(work, "processed")
            ctx = _run_into(study, stages, work, progress)
            _replace_folder(work, final)
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)   # made by mkdtemp above: all of it is ours
            raise
    return ctx, final


def _run_into(study: Study, stages: Sequence[Stage], out_dir: Path, progress: bool) -> Context:
    ctx = Context(study=study, progress=progress)
    qa_parts = []
    for problem in study.problems:
        if problem.trial_id is not None:
            ctx.report_failure(problem.trial_id, str(problem))
        elif problem.warning:
            print(f"nmes: {study.root}/{problem}", file=sys.stderr)
            qa_parts.append(qa_rows([check(where_study("study"), "study_warning", "warn",
                                           message=str(problem))]))
    for stage in stages:
        missing = [t for t in stage.requires if t not in ctx.tables]
        if missing:
            message = (f"stage {stage.name} skipped: it needs table(s) {', '.join(missing)}, "
                       "which no earlier stage produced")
            ctx.stage_errors[stage.name] = message
            print(f"nmes: {message}", file=sys.stderr)
            continue
        started = time.perf_counter()
        try:
            produced = stage.run(ctx)
        except Exception as exc:  # noqa: BLE001 - one stage's bug must not lose the others' work
            where = traceback.extract_tb(exc.__traceback__)[-1]
            message = (f"stage {stage.name} failed with {type(exc).__name__}: {exc} "
                       f"({Path(where.filename).name}:{where.lineno}); this is a bug in nmes, "
                       "please report it with the study's files")
            ctx.stage_errors[stage.name] = message
            print(f"nmes: {message}", file=sys.stderr)
            # trial_id "" but subject and session empty (NaN): the row of a stage, not a trial
            qa_parts.append(qa_rows([check({"trial_id": "", "stage": stage.name}, "stage",
                                           "fail", message=message)]))
            continue
        ctx.timings_s[stage.name] = time.perf_counter() - started
        unexpected = set(produced) - set(stage.provides) - {"qa"}
        if unexpected:
            raise RuntimeError(f"stage {stage.name} returned undeclared table(s) {unexpected}")
        if "qa" in produced:
            qa_parts.append(produced.pop("qa"))
        for name, frame in produced.items():
            ctx.tables[name] = frame
            write_table(out_dir, name, frame)
    qa = pd.concat([p for p in qa_parts if len(p)], ignore_index=True) if any(
        len(p) for p in qa_parts) else qa_rows([])
    qa["trial"] = qa["trial"].astype("Int64")
    ctx.tables["qa"] = qa
    write_table(out_dir, "qa", qa)
    write_json(out_dir / "settings.json", {"study": study.name, **study.settings.as_dict()})
    write_json(out_dir / "provenance.json", provenance(study))
    for stage in stages:
        if stage.finish is not None and stage.name not in ctx.stage_errors:
            stage.finish(ctx, out_dir)
    return ctx


def _replace_folder(new: Path, final: Path) -> None:
    """``new`` takes ``final``'s place; the old folder is removed only after the rename.

    ``final`` is checked again first (a file saved into it during the run is refused, not lost).
    The old folder is moved to a fresh ``.<study>.old-XXXXXXXX`` beside it and put back if the
    second rename fails, so the previous complete outputs are never lost; it is then emptied of
    nmes's files only (:func:`_remove_old`).
    """
    if not check_output_folder(final, "processed"):
        os.replace(new, final)
        return
    # a fresh empty folder reserves the name; rename() replaces an empty folder atomically (POSIX)
    old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
    os.rename(final, old)
    try:
        os.replace(new, final)
    except BaseException:
        os.rename(old, final)
        raise
    _remove_old(old)


def _remove_old(old: Path) -> None:
    """Delete the files nmes wrote in ``old`` (a replaced processed folder), then ``old`` itself;
    anything else (only possible if added between the check and the rename) is kept, and said."""
    for entry in os.scandir(old):
        if is_nmes_file("processed", entry.name) and entry.is_file(follow_symlinks=False):
            os.unlink(entry.path)
    try:
        os.rmdir(old)
    except OSError:
        print(f"nmes: kept {old}: it holds files nmes did not write", file=sys.stderr)
