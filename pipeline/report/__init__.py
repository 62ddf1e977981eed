"""The HTML report: ``reports/<study>/index.html``, built from ``processed/<study>/`` only.

Each section is a function of a :class:`Tables` reader returning HTML, or ``None`` when the tables
it needs were not written; a stage's section lives beside the stage and is listed in
:func:`sections`. Figures are PNG
embedded as base64, so the report is one self-contained file; PNG metadata is stripped so that the
same tables give the same bytes.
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

from ..tables import (atomic_write_text, check_output_folder, claim_output_folder,  # noqa: E402
                      output_errors, read_table)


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
        path = self.directory / "settings.json"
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


def overview_section(tables: Tables) -> str | None:
    inventory = tables.get("inventory")
    if inventory is None:
        return None
    settings = tables.settings()
    counts = inventory.groupby("session", sort=False)["read_status"].value_counts().unstack(
        fill_value=0).reset_index()
    desc = settings.get("study", {}).get("description", "") if isinstance(
        settings.get("study"), dict) else ""
    return (f"<h2>Overview</h2><p>{html.escape(desc)}</p>"
            f"<p>{len(inventory)} trials from {inventory['subject'].nunique()} subjects; "
            f"{int((inventory['read_status'] == 'ok').sum())} read.</p>" + table_html(counts))


def inventory_section(tables: Tables) -> str | None:
    inventory = tables.get("inventory")
    if inventory is None:
        return None
    columns = [c for c in ("trial_id", "file", "read_status", "rate_hz", "n_samples",
                           "duration_s", "channels", "c1_packets", "c1_mean_interval_ms",
                           "c1_max_interval_ms", "saturated_samples", "error")
               if c in inventory.columns]
    columns += [c for c in inventory.columns if c.startswith("r2_")]
    return "<h2>Inventory</h2>" + table_html(inventory[columns])


def qa_section(tables: Tables) -> str | None:
    qa = tables.get("qa")
    if qa is None:
        return None
    summary = qa.groupby(["stage", "check"])["status"].value_counts().unstack(
        fill_value=0).reset_index()
    problems = qa[qa["status"] != "pass"]
    body = "<h2>Quality checks</h2>" + table_html(summary)
    if len(problems):
        body += f"<h3>{len(problems)} warnings and failures</h3>" + table_html(
            problems[["trial_id", "subject", "session", "stage", "check", "status", "value",
                      "limit", "message"]])
    else:
        body += "<p>Every check passed.</p>"
    return body


def signals_section(tables: Tables) -> str | None:
    previews = tables.get("signal_previews")
    if previews is None or previews.empty:
        return None
    parts = ["<h2>Raw signals</h2><p>One trial per subject and session, calibrated, decimated "
             "for display.</p>"]
    for trial_id, trial in previews.groupby("trial_id", sort=False):
        keys = list(dict.fromkeys(zip(trial["computer"], trial["channel"])))
        n_rows = (len(keys) + 1) // 2
        # one time axis (only the bottom row labelled) and few y ticks: text is what costs
        fig, axes = plt.subplots(n_rows, 2, figsize=(10, 1.15 * n_rows + 0.5), squeeze=False,
                                 sharex=True)
        # Fixed margins: tight_layout on a dozen axes costs seconds per figure.
        fig.subplots_adjust(left=0.08, right=0.98, top=1 - 0.35 / (1.15 * n_rows + 0.5),
                            bottom=0.45 / (1.15 * n_rows + 0.5), hspace=0.45, wspace=0.22)
        for ax, (computer, channel) in zip(axes.ravel(), keys):
            part = trial[(trial["computer"] == computer) & (trial["channel"] == channel)]
            ax.plot(part["time_s"].to_numpy(), part["value"].to_numpy(), lw=0.6,
                    color="#1f4e79")
            label = channel if computer == "main" else f"C1 {channel}"
            ax.set_ylabel(f"{label} [{part['unit'].iloc[0]}]", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.locator_params(axis="y", nbins=3)
        for ax in axes.ravel()[len(keys):]:
            ax.set_visible(False)
        for ax in axes.ravel()[len(keys) - 2:len(keys)]:    # the lowest drawn axes of each column
            ax.set_xlabel("time from first sample [s]", fontsize=7)
            ax.xaxis.set_tick_params(labelbottom=True)
        fig.suptitle(trial_id, fontsize=9)
        parts.append(f"<h3>{html.escape(trial_id)}</h3>" + figure_html(fig, trial_id))
    return "".join(parts)


def sections() -> list:
    """The report's sections in order; each stage's section lives beside the stage."""
    from ..biodex.report import biodex_section
    from ..cycling.report import cycling_section
    from ..models.report import model_section
    from ..stats.report import stats_section

    return [overview_section, qa_section, biodex_section, cycling_section, model_section,
            stats_section, signals_section, inventory_section]

STYLE = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
table.data{border-collapse:collapse;font-size:12px;margin:.5em 0}
table.data td,table.data th{border-bottom:1px solid #ddd;padding:2px 6px;text-align:right}
table.data th{background:#f3f3f3}
img{max-width:100%} .note{color:#666;font-size:12px}
"""


def build_report(processed_dir: Path, reports_dir: Path, study_name: str) -> Path:
    """Write ``reports_dir/index.html`` from the tables in ``processed_dir``.

    ``reports_dir`` must be absent or a reports folder nmes owns (docs/output-layout.md); it is
    created and marked as one. Raises :class:`~pipeline.tables.UserError` otherwise, or when it
    cannot be written."""
    check_output_folder(reports_dir, "reports")     # refuse before the work, not after
    tables = Tables(processed_dir)
    body = "".join(s for s in (section(tables) for section in sections()) if s)
    page = (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>nmes report: {html.escape(study_name)}</title><style>{STYLE}</style></head>"
            f"<body><h1>nmes report: {html.escape(study_name)}</h1>{body}</body></html>\n")
    path = Path(reports_dir) / "index.html"
    claim_output_folder(reports_dir, "reports")
    with output_errors(reports_dir):
        atomic_write_text(path, page)
    return path
