"""What the report's sections share: read-only access to the processed tables and the HTML of a
table or a figure.

Figures are PNG embedded as base64, so the report is one self-contained file; PNG metadata is
stripped so that the same tables give the same bytes. This module imports no section: every
stage's report section imports it (docs/architecture.md).
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from .tables import read_table  # noqa: E402

__all__ = ["Tables", "figure_html", "table_html"]


class Tables:
    """Read-only access to one study's processed tables, each read once."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self._cache: dict[str, pd.DataFrame | None] = {}

    def get(self, name: str) -> pd.DataFrame | None:
        if name not in self._cache:
            self._cache[name] = read_table(self.directory, name)
        return self._cache[name]

    def settings(self) -> dict:
        return self.document("settings.json")

    def document(self, name: str) -> dict:
        """A JSON file of the processed folder (``settings.json``, ``provenance.json``), or {}."""
        path = self.directory / name
        return json.loads(path.read_text()) if path.is_file() else {}


def figure_html(fig, alt: str) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def table_html(frame: pd.DataFrame, float_format: str = "{:.4g}", max_rows: int = 500) -> str:
    shown = frame.head(max_rows)
    text = shown.to_html(index=False, na_rep="", border=0, classes="data",
                         float_format=lambda v: float_format.format(v), escape=True)
    if len(frame) > max_rows:
        text += f"<p class='note'>First {max_rows} of {len(frame)} rows; the full table is in " \
                "processed/.</p>"
    return text
