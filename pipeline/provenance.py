"""Provenance: what made a study's outputs, written as ``provenance.json`` by every run.

The nmes version and, where nmes runs from a git checkout, its source commit; the versions of
Python and of the libraries whose numbers reach the tables; every setting in force, the ones that
differ from nmes's defaults marked; the size and SHA-256 of every input file. Nothing in it
depends on where or when nmes ran (no paths outside the study, no clock), so the same inputs and
settings in the same environment give the same bytes; the command line, paths and timings are
``run.json``'s (:func:`run_record`), outside that promise.
"""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path

import pandas as pd

from . import __version__
from .study import Study, settings_reference
from .tables import file_sha256

__all__ = ["LIBRARIES", "input_files", "provenance", "run_record", "settings_record", "sha256",
           "source_commit"]

#: The libraries whose versions are recorded: every one that computes a number in the outputs.
LIBRARIES = ("numpy", "scipy", "pandas", "pyarrow", "statsmodels", "pingouin", "matplotlib",
             "click")

def sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, as hex."""
    return file_sha256(path)


def input_files(study: Study) -> list[Path]:
    """Every file the study's outputs are computed from: study.toml, subjects.csv, trials.csv
    and each trial's recordings and calibration table, sorted, each once."""
    root = Path(study.root).resolve()
    files = {root / name for name in ("study.toml", "subjects.csv", "trials.csv")}
    for column in ("path", "path_c1", "path_calibration"):
        if column in study.trials.columns:
            files |= {Path(p).resolve() for p in study.trials[column] if not pd.isna(p)}
    return sorted(p for p in files if p.is_file())


def source_commit() -> str | None:
    """The git commit nmes runs from (``+dirty`` when the checkout has changes), or ``None`` for
    an installed copy or where git is not available."""
    package = Path(__file__).resolve().parent
    if not (package.parent / ".git").exists():
        return None
    try:
        commit = subprocess.run(["git", "-C", str(package.parent), "rev-parse", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(package.parent), "status", "--porcelain",
                                "--untracked-files=no", "--", "pipeline"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+dirty" if dirty else "")


def _versions() -> dict[str, str]:
    found = {}
    for name in LIBRARIES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = "not installed"
    return found


def settings_record(study: Study) -> list[dict]:
    """Every setting in force, ``changed`` where it differs from nmes's default."""
    def plain(v):                          # JSON has lists, not tuples
        return list(v) if isinstance(v, tuple) else v

    values = study.settings.as_dict()
    rows = []
    for row in settings_reference():
        section, key = row["key"].split(".", 1)
        value, default = plain(values[section][key]), plain(row["default"])
        rows.append({"key": row["key"], "value": value, "default": default,
                     "changed": value != default})
    return rows


def provenance(study: Study) -> dict:
    """The provenance record of a run on ``study`` (module docstring); JSON-serialisable."""
    root = Path(study.root).resolve()
    return {
        "study": study.name,
        "nmes_version": __version__,
        "source_commit": source_commit(),
        "python": platform.python_version(),
        "libraries": _versions(),
        "settings": settings_record(study),
        "inputs": [{"file": p.relative_to(root).as_posix() if p.is_relative_to(root) else str(p),
                    "bytes": p.stat().st_size, "sha256": sha256(p)}
                   for p in input_files(study)],
    }


def run_record(command: list[str], study: Study, processed: Path, reports: Path,
               timings_s: dict[str, float], cache_stats=None,
               cpu_s: dict[str, float] | None = None) -> dict:
    """What ``run.json`` holds: how this run was made (not part of the reproducible outputs):
    the command, with every option spelled out, the folders, each stage's wall and CPU seconds
    (CPU: this process and its worker pools) and what the
    cache gave (hits and misses by kind: ``unit:<stage>``, ``stage:<stage>``, ``section``)."""
    record = {"command": command, "cwd": str(Path.cwd()),
              "study_dir": str(Path(study.root).resolve()),
              "processed": str(Path(processed).resolve()), "reports": str(Path(reports).resolve()),
              "stage_seconds": {k: round(v, 3) for k, v in timings_s.items()}}
    if cpu_s is not None:
        record["stage_cpu_seconds"] = {k: round(v, 3) for k, v in cpu_s.items()}
    if cache_stats is not None:
        record["cache"] = {"hits": dict(sorted(cache_stats.hits.items())),
                           "misses": dict(sorted(cache_stats.misses.items()))}
    return record
