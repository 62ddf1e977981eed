"""The one exception every reader raises for a file that does not follow raw-formats.md."""

from __future__ import annotations

from pathlib import Path

__all__ = ["RawFormatError"]


class RawFormatError(ValueError):
    """A raw file that does not match the format: names the file, the line and what was expected.

    The message is ``"<path>: <problem>"`` or ``"<path>, line <line>: <problem>"``, one line, so
    that it can be reported without a traceback.

    Parameters
    ----------
    path : pathlib.Path or str
        The offending file.
    problem : str
        What is wrong, and what was expected.
    line : int, optional
        File line number (1-based) where the problem is, if it has one.
    """

    def __init__(self, path: Path | str, problem: str, line: int | None = None):
        self.path = Path(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}" if line is None else f"{self.path}, line {line}"
        super().__init__(f"{where}: {problem}")
