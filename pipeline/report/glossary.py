"""Column definitions for the report's table headers, parsed from docs/methods.md.

``python -m pipeline.report.glossary docs/methods.md`` (``make glossary``) writes
``column_definitions.json`` beside this module; :func:`definition` reads that file, so the report
needs no docs/ folder. ``tests/test_glossary.py`` fails when the file is stale.

The forms of docs/methods.md that define columns (names in backticks)::

    | column | meaning |                    a markdown table whose header starts with "column":
    | `a`, `b` | definition |               every name of the first cell gets the second cell
    `T` columns (note): LIST                a column list, after "`T` columns:", "Columns of `T`:",
    Columns of `T`: LIST                    "Columns:", or a paragraph or bullet opening with a
    Columns: LIST                           table's name, "`T`:", "`T` (note):" or "**`T`**:"
    **`T`** (note): LIST
    * `col`: definition                     a bullet defining columns; "`a, b`" groups and
    * `col` — definition                    "`name = formula`" (the formula kept) allowed

A LIST is comma- or semicolon-separated items "`a, b` (definition)" or "`a` definition": a
group's definition belongs to every name in it, a name with none gets none, and the list ends at
the first sentence end outside brackets. A name may hold ``{r,l}`` (expanded), ``*`` or
``<channel>`` (wildcards). A definition belongs to the table its block names (a markdown table:
the one the paragraph just before it opens with), else to the one its heading names (the first
backticked name in a heading holding an underscore or followed by the word "table"). A column
defined for several tables with different texts keeps the first as ``column`` and gets
``table.column`` for each table.
"""

from __future__ import annotations

import functools
import json
import re
import sys
from pathlib import Path

__all__ = ["JSON_PATH", "MAX_CHARS", "column_definitions", "definition", "lookup", "main"]

#: Where :func:`main` writes the definitions and :func:`definition` reads them.
JSON_PATH = Path(__file__).with_name("column_definitions.json")
#: Longest definition kept (cut at the last sentence end before it).
MAX_CHARS = 300

_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_NAME = re.compile(r"[A-Za-z](?:[A-Za-z0-9_*]|<[A-Za-z_]+>"
                   r"|\{[A-Za-z0-9_]+(?:,[A-Za-z0-9_]+)+\})*\Z")
_FORMULA = re.compile(r"([A-Za-z][A-Za-z0-9_]*)\s*=\s*\S")
_HEADING = re.compile(r"(#{1,6})\s+(.*)")
_BULLET = re.compile(r"\s*[*-]\s+")
# a line after a sentence's end that opens a new block: `T`: …, `T` (note…, **`T`** …
_OPENER = re.compile(r"(\*\*)?`[A-Za-z][A-Za-z0-9_]*`(\*\*)?\s*[(:—]")
_TRIGGER = re.compile(r"`([A-Za-z][A-Za-z0-9_]*)` columns(?:\s*\([^()]*\))?:\s*"
                      r"|Columns of `([A-Za-z][A-Za-z0-9_]*)`:\s*|\bColumns:?\s*(?=`)")
_ABBREVIATIONS = ("e.g", "i.e", "Eq", "Fig", "vs", "cf", "etc", "approx", "no")


# --- markdown to plain text ------------------------------------------------------------------
def _code_spans(text: str) -> list[tuple[bool, str]]:
    """``text`` split into (is_code, part) pieces at its backticks."""
    parts = text.split("`")
    return [(i % 2 == 1, part) for i, part in enumerate(parts)]


def plain(text: str) -> str:
    """Markdown to one line of plain text: code spans kept verbatim, emphasis and links removed."""
    out = []
    for is_code, part in _code_spans(text):
        if not is_code:
            part = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", part)
            part = re.sub(r"\*\*|__|(?<![\w*])\*(?=\S)|(?<=\S)\*(?![\w*])", "", part)
            part = part.replace("\\|", "|")
        out.append(part)
    return re.sub(r"\s+", " ", "".join(out)).strip()


def _shorten(text: str, limit: int = MAX_CHARS) -> str:
    """``text`` cut to at most ``limit`` characters.

    At its last sentence end there, else at its last clause (a semicolon) in the second half,
    else at a word, with an ellipsis.
    """
    if len(text) <= limit:
        return text
    best = -1
    for match in re.finditer(r"\.(?=\s)", text[:limit + 1]):
        before = text[:match.start()]
        if before.endswith(_ABBREVIATIONS) or re.search(r"(\s|^)\w\Z", before):
            continue
        if _depth(before) == 0:
            best = match.start()
    if best >= 40:
        return text[:best + 1]
    clauses = [m.start() for m in re.finditer(r";(?=\s)", text[:limit])
               if _depth(text[:m.start()]) == 0]
    if clauses and clauses[-1] >= limit // 2:
        return text[:clauses[-1]]
    cut = text[:limit].rsplit(" ", 1)[0].rstrip(",;:")
    return cut + " …"


def _depth(text: str) -> int:
    """Parenthesis depth at the end of ``text``, code spans not counted."""
    depth = 0
    for is_code, part in _code_spans(text):
        if not is_code:
            depth += part.count("(") - part.count(")")
    return depth


def _clean(text: str) -> str:
    """A definition: plain text, without leading separators or one pair of enclosing brackets."""
    text = plain(text).strip()
    text = re.sub(r"^(?:[:=—–,;]\s*)+", "", text).strip()
    if text.startswith("(") and text.endswith(")") and _matching_close(text, 0) == len(text) - 1:
        text = text[1:-1].strip()
    return _shorten(text.rstrip(";,").strip())


def _matching_close(text: str, start: int) -> int:
    """Index of the bracket closing the one at ``start`` (backticked text skipped), or -1."""
    depth, code = 0, False
    for i in range(start, len(text)):
        ch = text[i]
        if ch == "`":
            code = not code
        elif not code and ch == "(":
            depth += 1
        elif not code and ch == ")":
            depth -= 1
            if depth == 0:
                return i
    return -1


# --- names ---------------------------------------------------------------------------------
def _names(group: str) -> list[str] | None:
    """The column names in a backticked group (``a, b``, ``x_{r,l}``), or None if it is none."""
    parts = [p.strip() for p in re.split(r",(?![^{]*\})", group)]
    if not parts or not all(_NAME.match(p) for p in parts):
        return None
    names = []
    for part in parts:
        brace = re.search(r"\{([^}]*)\}", part)
        if brace:
            names += [part[:brace.start()] + alt + part[brace.end():]
                      for alt in brace.group(1).split(",")]
        else:
            names.append(part)
    return names


def _pattern(name: str) -> re.Pattern | None:
    """The regular expression of a wildcard name (``spikes_*``, ``r2_<channel>``), else None."""
    if "*" not in name and "<" not in name:
        return None
    pieces = re.split(r"(\*|<[A-Za-z_]+>)", name)
    return re.compile("".join("[A-Za-z0-9_]+" if p == "*" or p.startswith("<") else re.escape(p)
                              for p in pieces) + r"\Z")


# --- blocks ----------------------------------------------------------------------------------
def _heading_table(title: str) -> str | None:
    """The table a heading names, or None.

    Its first backticked name that holds an underscore or is followed by the word "table".
    """
    for match in re.finditer(r"`([^`]*)`", title):
        name = match.group(1)
        if _IDENT.match(name) and ("_" in name or title[match.end():].lstrip().startswith("table")):
            return name
    return None


def _blocks(markdown: str):
    """(kind, text, heading table) per paragraph, bullet, list-opening line or markdown table."""
    table, kind, lines, fenced = None, None, [], False
    for raw in markdown.splitlines():
        line = raw.rstrip()
        if line.lstrip().startswith("```"):
            fenced = not fenced
            if lines:
                yield kind, lines, table
            kind, lines = None, []
            continue
        if fenced:
            continue
        heading = _HEADING.match(line)
        starts = (not line.strip() or heading or line.startswith("|") != (kind == "table")
                  or _BULLET.match(line)
                  or (lines and lines[-1].endswith(".") and _OPENER.match(line))
                  or (not lines and line.startswith("    ")))
        if starts and lines:
            yield kind, lines, table
            kind, lines = None, []
        if heading:
            table = _heading_table(heading.group(2))
            yield "heading", [line], table
            continue
        if not line.strip():
            continue
        if not lines:
            kind = ("table" if line.startswith("|") else "code" if line.startswith("    ")
                    else "bullet" if _BULLET.match(line) else "text")
            if kind == "bullet":
                line = line[_BULLET.match(line).end():]
        lines.append(line.strip())
    if lines:
        yield kind, lines, table


def _cells(row: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", row.strip().strip("|"))]


def _table_entries(lines: list[str], table: str | None):
    header = _cells(lines[0])
    if header[0].strip("* ").lower() not in ("column", "columns"):
        return
    for row in lines[2:]:
        cells = _cells(row)
        if len(cells) < 2:
            continue
        groups = re.findall(r"`([^`]*)`", cells[0])
        names = [_names(g) for g in groups]
        if not groups or None in names:
            continue
        text = _clean(cells[1])
        if text:
            for group in names:
                for name in group:
                    yield table, name, text


def _list_entries(text: str, table: str | None):
    """Entries of a column list: ``text`` starts at its first item."""
    items, start, depth, code, i = [], 0, 0, False, 0
    while i < len(text):
        ch = text[i]
        if ch == "`":
            code = not code
        elif not code:
            if ch == "(":
                depth += 1
            elif ch == ")":
                depth -= 1
                if depth < 0:  # the list was inside brackets that close here
                    break
            elif depth == 0 and ch in ",;":
                items.append(text[start:i])
                start = i + 1
            elif depth == 0 and ch == "." and re.match(r"\.(\s+[A-Z`]|\s*$)", text[i:]):
                break
        i += 1
    items.append(text[start:i])
    for item in items:
        spans = list(re.finditer(r"`([^`]*)`", item))
        # the item's names: the backticked groups before its definition starts
        names, end = [], None
        for span in spans:
            if _depth(item[:span.start()]) != 0:
                break
            between = item[end:span.start()] if end is not None else ""
            if end is not None and between.strip() not in ("", "/", "and", "or"):
                break
            group = _names(span.group(1))
            if group is None:
                break
            names += group
            end = span.end()
        if not names:
            continue
        definition = _clean(item[end:])
        if definition:
            for name in names:
                yield table, name, definition


def _lead(text: str):
    """A block's opening names, or None.

    The opening is backticked groups (a formula group "name = f" allowed), an optional note in
    brackets and ":" or a dash. Returns (names, formula groups, bold, note, rest of the text).
    """
    bold = text.startswith("**`")
    pos = 2 if bold else 0
    names, formulas = [], []
    while text.startswith("`", pos):
        close = text.find("`", pos + 1)
        if close < 0:
            return None
        group = text[pos + 1:close]
        found = _names(group)
        if found is None:
            found = []
            for part in group.split(","):
                formula = _FORMULA.match(part.strip())
                if not formula:
                    return None
                found.append(formula.group(1))
            formulas.append(group)
        names += found
        pos = close + 1
        if bold and text.startswith("**", pos):
            pos += 2
        sep = re.match(r"\s*(,|/|and)\s*(?=`)", text[pos:])
        if not sep:
            break
        pos += sep.end()
    if not names:
        return None
    note = None
    after = re.match(r"\s*\(", text[pos:])
    if after:
        open_at = pos + after.end() - 1
        close = _matching_close(text, open_at)
        if close < 0:
            return None
        note, pos = text[open_at + 1:close], close + 1
    sep = re.match(r"\s*(:|—|–)\s*", text[pos:])
    if not sep:
        return None
    return names, formulas, bold, note, text[pos + sep.end():]


def _text_entries(kind: str, lines: list[str], heading_table: str | None
                  ) -> tuple[list[tuple[str | None, str, str]], str | None]:
    """A paragraph's or bullet's entries, and the table it opens with (None if none)."""
    text = " ".join(lines)
    table, opened = heading_table, None
    label = re.match(r"\*\*[^*`]+\*\*\s*\(`([A-Za-z][A-Za-z0-9_]*)`", text)
    if label:
        table = label.group(1)
    entries: list[tuple[str | None, str, str]] = []
    lead = _lead(text)
    if lead:
        names, formulas, bold, note, rest = lead
        if bold or kind != "bullet" or rest.startswith("`"):
            table = opened = names[0]
            if rest.startswith("`"):
                entries += _list_entries(rest, table)
        else:
            definition = _clean(", ".join(formulas) + ": " + rest if formulas else rest)
            if note:
                stop = "." if definition.endswith(".") else ""
                definition = _shorten(f"{definition.removesuffix('.')} ({plain(note)}){stop}")
            if definition:
                entries += [(table, name, definition) for name in names]
            return entries, None
    for match in _TRIGGER.finditer(text):
        named = match.group(1) or match.group(2)
        entries += _list_entries(text[match.end():], named or table)
    return entries, opened


# --- the definitions -------------------------------------------------------------------------
def column_definitions(methods_markdown: str) -> dict[str, str]:
    """Every column definition of docs/methods.md.

    Parameters
    ----------
    methods_markdown : str
        The text of docs/methods.md (the forms it uses are listed in the module docstring).

    Returns
    -------
    dict of str to str
        ``{column: definition}`` (one line of plain text, at most :data:`MAX_CHARS` characters),
        the first definition of each name; plus ``{"table.column": definition}`` for every table
        of a column that the document defines differently for different tables.
    """
    entries = []
    opened = None   # the table a paragraph just named ("**`T`** (…):"), for a markdown table
    for kind, lines, table in _blocks(methods_markdown):
        if kind == "table":
            entries += _table_entries(lines, opened or table)
            opened = None
        elif kind in ("text", "bullet"):
            found, opened = _text_entries(kind, lines, table)
            entries += found
        else:
            opened = None
    first: dict[str, str] = {}
    per_table: dict[str, dict[str, str]] = {}
    for table, name, text in entries:
        first.setdefault(name, text)
        if table:
            per_table.setdefault(name, {}).setdefault(table, text)
    result = dict(first)
    for name, tables in per_table.items():
        texts = {text for t, n, text in entries if n == name}
        if len(texts) > 1:
            for table, text in tables.items():
                result[f"{table}.{name}"] = text
    return dict(sorted(result.items()))


def lookup(definitions: dict[str, str], table: str | None, column: str) -> str | None:
    """``column``'s definition in ``definitions``, or None when there is none.

    ``table.column`` is looked up first, then ``column``; each exactly, then by wildcard
    (``r2_<channel>``, ``spikes_*``).
    """
    keys = ([f"{table}.{column}"] if table else []) + [column]
    for key in keys:
        if key in definitions:
            return definitions[key]
        prefix, _, name = key.rpartition(".")
        for pattern_key, text in definitions.items():
            pattern_prefix, _, pattern_name = pattern_key.rpartition(".")
            if pattern_prefix != prefix:
                continue
            pattern = _pattern(pattern_name)
            if pattern is not None and pattern.match(name):
                return text
    return None


@functools.lru_cache(maxsize=1)
def _installed() -> dict[str, str]:
    return json.loads(JSON_PATH.read_text(encoding="utf-8"))


def definition(table: str | None, column: str) -> str | None:
    """The definition of ``table``'s ``column`` from the packaged ``column_definitions.json``.

    Parameters
    ----------
    table : str or None
        The processed table's name (``stats_anova``), or None for the column's first definition.
    column : str
        The column's name.

    Returns
    -------
    str or None
        One line of plain text, or None when docs/methods.md does not define the column.
    """
    return lookup(_installed(), table, column)


def to_json(definitions: dict[str, str]) -> str:
    """The committed JSON's text: sorted keys, indent 1, a trailing newline."""
    return json.dumps(definitions, sort_keys=True, indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.report.glossary docs/methods.md``: write :data:`JSON_PATH`."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m pipeline.report.glossary docs/methods.md", file=sys.stderr)
        return 2
    definitions = column_definitions(Path(args[0]).read_text(encoding="utf-8"))
    JSON_PATH.write_text(to_json(definitions), encoding="utf-8")
    _installed.cache_clear()
    print(f"{len(definitions)} definitions written to {JSON_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
