"""The HTML report: ``reports/<study>/index.html``, built from ``processed/<study>/`` only.

The report opens with the study overview and the QA table (the runner's), then each stage's
sections in run order, then each stage's appendix sections (:class:`pipeline.registry.Stage`).
Each section is a function of a :class:`~pipeline.render.Tables` reader returning HTML, or
``None`` when the tables it needs were not written; the helpers they share are in
:mod:`pipeline.render`.
"""

from __future__ import annotations

import html
from pathlib import Path

import pandas as pd

from ..render import Tables, table_html
from ..stages import all_stages
from ..tables import atomic_write_text, check_output_folder, claim_output_folder, output_errors

__all__ = ["build_report", "overview_section", "provenance_section", "qa_section", "sections"]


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


def provenance_section(tables: Tables) -> str | None:
    """What made the outputs (``provenance.json``, written by the run): versions, settings that
    differ from the defaults, and the input files."""
    record = tables.document("provenance.json")
    if not record:
        return None
    commit = record.get("source_commit") or "not known (not run from a git checkout)"
    versions = pd.DataFrame([{"software": "nmes", "version": record["nmes_version"]},
                             {"software": "Python", "version": record["python"]},
                             *({"software": k, "version": v}
                               for k, v in record["libraries"].items())])
    settings = pd.DataFrame(record["settings"])
    changed = settings[settings["changed"]][["key", "value", "default"]].astype(str)
    inputs = pd.DataFrame(record["inputs"])
    total = int(inputs["bytes"].sum()) if len(inputs) else 0
    size = f"{total / 1e6:.1f} MB" if total >= 1e5 else f"{total / 1e3:.1f} kB"
    body = (f"<h2>Provenance</h2><p>nmes {html.escape(record['nmes_version'])}, source commit "
            f"{html.escape(commit)}. The same record, with every setting in force and the "
            "SHA-256 of every input file, is in <a href='provenance.json'>provenance.json</a>."
            "</p>" + table_html(versions))
    body += (f"<h3>Settings that differ from nmes's defaults ({len(changed)} of "
             f"{len(settings)})</h3>" + (table_html(changed) if len(changed) else
                                          "<p>None: every setting is nmes's default.</p>"))
    body += (f"<h3>Inputs</h3><p>{len(inputs)} files, {size}: study.toml, "
             "subjects.csv, trials.csv and every recording and calibration table they name "
             "(sizes and SHA-256 in provenance.json).</p>")
    return body


def sections() -> list:
    """The report's sections in order: overview, QA, every stage's sections, every appendix,
    provenance."""
    stages = all_stages()
    return [overview_section, qa_section, *(s for st in stages for s in st.report),
            *(s for st in stages for s in st.appendix), provenance_section]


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
        record = Path(processed_dir) / "provenance.json"
        if record.is_file():       # beside the report, which links to it
            atomic_write_text(Path(reports_dir) / "provenance.json", record.read_text())
    return path
