"""The incremental cache: a unit of work's result, stored under the hash of everything it reads.

A key is the SHA-256 of a JSON document of the unit's inputs: the content hashes of its raw
files or input tables, the settings sections its stage declares (:attr:`Stage.settings
<pipeline.registry.Stage.settings>`), the function that computes it and :func:`code_hash` (every
source file of nmes and the versions of the libraries that compute numbers). Two runs that agree
on all of these compute the same bytes, so a stored result is reused; anything else is a new key.

Entries are pickles written atomically (a temporary file and a rename), so an interrupted run
leaves whole entries or none; a damaged entry is a miss, never an error. The cache is safe to
delete. Its size is limited (:data:`DEFAULT_LIMIT_BYTES`): after a run the least recently used
entries (by modification time, touched on every hit) are removed until it fits.
docs/performance.md describes it for users.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import pickle
import tempfile
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from .tables import file_sha256

__all__ = ["CACHE_FOLDER", "DEFAULT_LIMIT_BYTES", "Cache", "CacheStats", "code_hash", "file_hash",
           "frame_hash", "key_of"]

CACHE_FOLDER = ".nmes-cache"         # in the processed root, beside the study folders
DEFAULT_LIMIT_BYTES = 2 * 1024**3
_MARKER = "CACHEDIR.TAG"             # https://bford.info/cachedir/: backup tools skip the folder
_TAG = ("Signature: 8a477f597d28d172789f06886806bc55\n"
        "# This folder is nmes's incremental cache (docs/performance.md); safe to delete.\n")
_LIBRARIES = ("numpy", "scipy", "pandas", "pyarrow", "statsmodels", "pingouin", "matplotlib")


@lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of every file of the ``pipeline`` package (paths and bytes, sorted) and of the
    versions of the libraries that compute numbers: a commit that changes any of them changes
    every key (the version string does not change between commits)."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.suffix in (".py", ".json") and "__pycache__" not in path.parts:
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes() + b"\0")
    for name in _LIBRARIES:
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "-"
        digest.update(f"{name}={version}\0".encode())
    return digest.hexdigest()


def file_hash(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    return file_sha256(path)


def frame_hash(frame: pd.DataFrame | None) -> str:
    """SHA-256 of a table's columns, dtypes and values (``"absent"`` for ``None``)."""
    if frame is None:
        return "absent"
    digest = hashlib.sha256()
    digest.update(json.dumps([[str(c), str(t)] for c, t in frame.dtypes.items()]).encode())
    digest.update(str(len(frame)).encode())
    if len(frame.columns):
        try:
            rows = pd.util.hash_pandas_object(frame, index=False, categorize=False)
            digest.update(np.ascontiguousarray(rows.to_numpy()).tobytes())
        except TypeError:                   # unhashable cells (lists): their text
            digest.update(frame.to_csv(index=False).encode())
    return digest.hexdigest()


def _plain(value):
    """JSON for a key: tuples as lists, paths as text, numpy scalars as numbers, NaN as text."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return value.as_posix()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return repr(value)
    if value is pd.NA or value is pd.NaT:
        return repr(value)
    return value


def key_of(**parts) -> str:
    """The cache key of a unit: SHA-256 of its parts as canonical JSON, with :func:`code_hash`."""
    text = json.dumps(_plain({"code": code_hash(), **parts}), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class CacheStats:
    """What one run took from the cache and what it computed, by kind of unit."""

    hits: dict[str, int] = field(default_factory=dict)
    misses: dict[str, int] = field(default_factory=dict)

    def count(self, kind: str, hit: bool) -> None:
        table = self.hits if hit else self.misses
        table[kind] = table.get(kind, 0) + 1


class Cache:
    """Results by key in ``folder`` (created on first write, with a ``CACHEDIR.TAG``).

    ``enabled=False`` is ``--no-cache``: nothing is read, and results are still stored so that
    the next run can use them.
    """

    def __init__(self, folder: Path, limit_bytes: int = DEFAULT_LIMIT_BYTES,
                 enabled: bool = True):
        self.folder = Path(folder)
        self.limit_bytes = int(limit_bytes)
        self.enabled = enabled
        self.stats = CacheStats()
        self._checked: bool | None = None       # the folder is someone else's: never used

    def is_nmes_cache(self) -> bool:
        """The folder is absent, empty, or nmes's (it holds nmes's ``CACHEDIR.TAG``): nmes
        writes and deletes only there."""
        if not self.folder.exists():
            return True
        if not self.folder.is_dir() or self.folder.is_symlink():
            return False
        tag = self.folder / _MARKER
        if tag.is_file():
            try:
                return tag.read_text() == _TAG
            except (OSError, UnicodeDecodeError):
                return False
        return not any(self.folder.iterdir())

    def _path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.pkl"

    def get(self, key: str, kind: str | None = "unit"):
        """The stored result, or ``None`` (a miss; also for a damaged entry); counted in
        :attr:`stats` under ``kind`` (``None``: not counted)."""
        if not self.enabled or self._foreign():
            self._count(kind, False)
            return None
        path = self._path(key)
        try:
            with open(path, "rb") as f:
                value = pickle.load(f)
            os.utime(path)                  # least recently used = oldest modification time
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError,
                IndexError, TypeError, ValueError):
            self._count(kind, False)
            return None
        self._count(kind, True)
        return value

    def _count(self, kind: str | None, hit: bool) -> None:
        if kind is not None:
            self.stats.count(kind, hit)

    def put(self, key: str, value) -> None:
        """Store ``value`` under ``key`` atomically; a cache that cannot be written is skipped
        (the run's outputs do not depend on it)."""
        path = self._path(key)
        if self._foreign():
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tag = self.folder / _MARKER
            if not tag.exists():
                tag.write_text(_TAG)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as f:
                    pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        except OSError:
            return

    def _foreign(self) -> bool:
        if self._checked is None:
            self._checked = not self.is_nmes_cache()
        return self._checked

    def entries(self) -> list[tuple[Path, int, float]]:
        """Every entry: path, bytes, last use (modification time)."""
        found = []
        if not self.folder.is_dir() or self._foreign():
            return found
        for path in self.folder.glob("??/*.pkl"):
            try:
                st = path.stat()
            except OSError:
                continue
            found.append((path, st.st_size, st.st_mtime))
        return found

    def size_bytes(self) -> int:
        return sum(size for _, size, _ in self.entries())

    def evict(self) -> int:
        """Remove least recently used entries until the cache is within its limit, and stale
        temporary files of interrupted writes; returns the entries removed."""
        if self._foreign():
            return 0
        now = time.time()
        for tmp in self.folder.glob("??/.*.tmp") if self.folder.is_dir() else ():
            try:
                if now - tmp.stat().st_mtime > 3600:       # an interrupted write, not a live one
                    tmp.unlink()
            except OSError:
                pass
        entries = sorted(self.entries(), key=lambda e: (e[2], e[0].name))
        total = sum(size for _, size, _ in entries)
        removed = 0
        for path, size, _ in entries:
            if total <= self.limit_bytes:
                break
            try:
                path.unlink()
            except OSError:
                continue
            total -= size
            removed += 1
        return removed

    def clear(self) -> int:
        """Delete every entry (only nmes's own files: entries, temporaries, the tag, then the
        emptied folders); returns the entries removed. Raises :class:`ValueError` for a folder
        that is not nmes's cache."""
        if not self.folder.is_dir():
            return 0
        if self._foreign():
            raise ValueError(f"{self.folder} is not an nmes cache (no nmes CACHEDIR.TAG in it): "
                             "nothing deleted")
        removed = 0
        for sub in self.folder.glob("??"):
            if not sub.is_dir():
                continue
            for path in [*sub.glob("*.pkl"), *sub.glob(".*.tmp")]:
                path.unlink(missing_ok=True)
                removed += path.suffix == ".pkl"
            try:
                sub.rmdir()
            except OSError:
                pass
        (self.folder / _MARKER).unlink(missing_ok=True)
        try:
            self.folder.rmdir()
        except OSError:
            pass
        return removed
