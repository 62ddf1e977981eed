"""Writing and reading the named tables of ``processed/<study>/``: Parquet and CSV, atomically.

Every table is written to a temporary file beside its target and renamed into place, so an
interrupted run never leaves a half-written table; the same frame always gives the same bytes.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pandas as pd


def _umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, payload) -> None:
    """Write ``payload`` (bytes, or a function that writes to a binary file) to ``path`` via a
    temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            if callable(payload):
                payload(handle)
            else:
                handle.write(payload)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def write_table(directory: Path, name: str, frame: pd.DataFrame) -> list[Path]:
    """``<name>.parquet`` and ``<name>.csv`` in ``directory``; returns both paths."""
    import io

    frame = frame.reset_index(drop=True)
    # text columns as plain objects, whether built in memory or read back (pandas' "str"
    # dtype), so that a table rewritten from processed/ has the same schema and bytes
    frame = frame.astype({c: object for c in frame.columns
                          if pd.api.types.is_string_dtype(frame[c].dtype)
                          and frame[c].dtype != object})
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False)
    parquet = directory / f"{name}.parquet"
    atomic_write_bytes(parquet, buffer.getvalue())
    csv = directory / f"{name}.csv"
    # streamed to the file: a large table's CSV never exists as one string in memory
    atomic_write_bytes(csv, lambda handle: frame.to_csv(handle, index=False, lineterminator="\n",
                                                        encoding="utf-8"))
    return [parquet, csv]


def read_table(directory: Path, name: str) -> pd.DataFrame | None:
    """A table written by :func:`write_table`, or ``None`` when the stage did not write it."""
    path = directory / f"{name}.parquet"
    return pd.read_parquet(path) if path.is_file() else None


def write_json(path: Path, payload: dict) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=True, default=str) + "\n")
