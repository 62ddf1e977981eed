"""Bytes in, normalised delimited text out: gzip, CRLF and spacing, shared by the text readers."""

from __future__ import annotations

import gzip
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from .errors import RawFormatError

_SPACES = re.compile(rb"[ \t]+")
_EDGE_SPACES = re.compile(rb"(?m)^ +| +(?=\r?$)")


def read_payload(path: Path) -> bytes:
    """The file's bytes, decompressed when it ends in ``.gz``.

    Parameters
    ----------
    path : pathlib.Path
        The raw file.

    Returns
    -------
    bytes
        The (decompressed) content; never empty or all whitespace.

    Raises
    ------
    RawFormatError
        If the file cannot be read, is not valid gzip though named ``.gz``, or is empty.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RawFormatError(path, f"cannot be read ({exc.strerror or exc})") from None
    if path.suffix == ".gz":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise RawFormatError(path, f"is not a valid gzip file ({exc})") from None
    if not raw.strip():
        raise RawFormatError(path, "the file is empty")
    return raw


def split_header(payload: bytes, prefix: bytes) -> tuple[list[str], int, int]:
    """Leading lines that start with ``prefix``: (their text, how many lines, byte offset after).

    Parameters
    ----------
    payload : bytes
        The file's content, as from :func:`read_payload`.
    prefix : bytes
        The header-line marker, e.g. ``b";"`` (ADS) or ``b"#"`` (Computer 1).

    Returns
    -------
    lines : list of str
        The header lines, decoded as UTF-8 (undecodable bytes replaced), line ends stripped.
    n_lines : int
        How many header lines there are.
    offset : int
        Byte offset of the first line after the header [bytes].
    """
    lines: list[str] = []
    offset = 0
    while payload.startswith(prefix, offset):
        end = payload.find(b"\n", offset)
        end = len(payload) if end < 0 else end + 1
        lines.append(payload[offset:end].decode("utf-8", "replace").rstrip("\r\n"))
        offset = end
    return lines, len(lines), offset


def normalise_whitespace_body(body: bytes) -> bytes:
    """Single-space separated fields: tabs and runs of spaces are folded (raw-formats §2).

    Parameters
    ----------
    body : bytes
        Data lines of a whitespace-delimited file.

    Returns
    -------
    bytes
        ``body`` with every run of tabs and spaces made one space and spaces at line starts and
        ends removed; ``body`` itself when there is nothing to fold.
    """
    if b"\t" in body or b"  " in body:
        body = _SPACES.sub(b" ", body)
    if body.startswith(b" ") or b"\n " in body or b" \n" in body or b" \r" in body:
        body = _EDGE_SPACES.sub(b"", body)
    return body


def parse_columns(body: bytes, kinds: dict[str, str], delimiter: str
                  ) -> dict[str, np.ndarray] | None:
    """Headerless delimited data as numpy columns, by ``pyarrow.csv``.

    ``kinds``: name → "int"/"float", in file order. None when any line does not parse: the
    caller then asks :func:`locate_bad_line` where.

    Parameters
    ----------
    body : bytes
        Data lines, no header.
    kinds : dict of str to str
        Column name → ``"int"`` (int64) or ``"float"`` (float64), in file order.
    delimiter : str
        Field separator, one character: a space or a tab.

    Returns
    -------
    dict of str to numpy.ndarray or None
        One array per column, shape (n,), in the file's units; None if any line does not parse.
    """
    names = list(kinds)
    try:
        table = pacsv.read_csv(
            pa.py_buffer(body),
            read_options=pacsv.ReadOptions(column_names=names),
            parse_options=pacsv.ParseOptions(delimiter=delimiter),
            convert_options=pacsv.ConvertOptions(
                column_types={n: pa.float64() if k == "float" else pa.int64()
                              for n, k in kinds.items()}, null_values=[]))
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    return {n: table.column(n).to_numpy() for n in names}


def locate_bad_line(path: Path, body: bytes, first_line: int, columns: list[str],
                    kinds: dict[str, str], delimiter: str, limits: dict[str, tuple] | None = None
                    ) -> RawFormatError:
    """Find the first line that breaks the table and describe it (the slow path, errors only).

    The fast parse (pyarrow) says that something is wrong; this pass says where and what, with the
    file's own line numbers. ``kinds`` maps a column to ``"int"`` or ``"float"``; ``limits`` maps a
    column to an inclusive (lo, hi) range.

    Parameters
    ----------
    path : pathlib.Path
        The raw file, named in the error.
    body : bytes
        The data lines that failed the fast parse.
    first_line : int
        File line number (1-based) of the first line of ``body``.
    columns : list of str
        Column names, in file order.
    kinds : dict of str to str
        Column name → ``"int"`` or ``"float"``; a column not listed is ``"float"``.
    delimiter : str
        Field separator: ``" "`` (any run of whitespace) or one character.
    limits : dict of str to tuple, optional
        Column name → inclusive ``(lo, hi)`` range, in the file's units.

    Returns
    -------
    RawFormatError
        The error to raise, naming the file, the line and the problem (a wrong number of
        values, a value that is not a number, one out of range), or a general one without a line
        if every line passes.
    """
    limits = limits or {}
    text = body.decode("utf-8", "replace")
    lines = text.split("\n")
    ends_with_newline = text.endswith("\n")
    last_content = max((i for i, s in enumerate(lines) if s.strip()), default=-1)
    for i, line in enumerate(lines):
        line = line.rstrip("\r")
        number = first_line + i
        if not line.strip():
            continue  # the fast parse skips blank lines too
        fields = line.split() if delimiter == " " else line.split(delimiter)
        if len(fields) != len(columns):
            truncated = i == last_content and not ends_with_newline and len(fields) < len(columns)
            what = "is truncated (the file ends mid-line): it has" if truncated else "has"
            return RawFormatError(
                path, f"{what} {len(fields)} values where {len(columns)} were expected "
                      f"({' '.join(columns)})", number)
        for name, value in zip(columns, fields):
            kind = kinds.get(name, "float")
            try:
                parsed = int(value) if kind == "int" else float(value)
            except ValueError:
                expected = "an integer count" if kind == "int" else "a number"
                return RawFormatError(path, f"column '{name}': {value!r} is not {expected}", number)
            if name in limits:
                lo, hi = limits[name]
                if not lo <= parsed <= hi:
                    return RawFormatError(
                        path, f"column '{name}': {parsed} is outside the allowed range {lo}..{hi}",
                        number)
    return RawFormatError(path, "the data could not be parsed", None)


def write_payload(path: Path, payload: bytes, compress: bool) -> None:
    """Write a raw file's bytes, gzip-compressed when asked: the writers' :func:`read_payload`.

    Parameters
    ----------
    path : pathlib.Path
        The file to write; its parent folders are created.
    payload : bytes
        The uncompressed content.
    compress : bool
        Gzip it. The gzip header holds no file name and mtime 0, so the same payload always gives
        the same bytes; level 6 is 3× faster than 9 on these files for 4 % more bytes.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as raw:
        if not compress:
            raw.write(payload)
            return
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=6) as gz:
            gz.write(payload)


def format_columns(columns: dict[str, np.ndarray], delimiter: str) -> bytes:
    r"""Headerless delimited text of columns by ``pyarrow.csv``: the writers' :func:`parse_columns`.

    Parameters
    ----------
    columns : dict of str to numpy.ndarray
        Equal-length columns in file order; integers are written as integers, strings as they are
        (never quoted).
    delimiter : str
        The one character between fields (``" "`` for ADS, ``"\t"`` for Computer 1).

    Returns
    -------
    bytes
        One ``\n``-terminated line per row, no Python loop over the rows.
    """
    table = pa.table({k: pa.array(v) for k, v in columns.items()})
    sink = pa.BufferOutputStream()
    pacsv.write_csv(table, sink, pacsv.WriteOptions(include_header=False, delimiter=delimiter,
                                                     quoting_style="none"))
    return sink.getvalue().to_pybytes()
