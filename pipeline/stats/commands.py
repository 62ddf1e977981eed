"""``nmes stats [STUDY_DIR]``: the statistics stage alone, on a previous ``nmes run``'s tables.

Reads ``<processed>/<study>/*.parquet``, recomputes every ``stats_*`` table (rewritten as Parquet
and CSV), replaces the stats rows of ``qa`` and writes ``stats.json``. The study's settings come
from its study.toml (a ``[stats]`` section when the study module has one).
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..provenance import settings_record
from ..runner import rewrite_stage_tables
from ..study import load_usable_study
from ..tables import check_output_folder, read_table, write_json
from .settings import from_study
from .stage import INPUTS, compute, stats_json

__all__ = ["run_on_processed", "stats"]



def run_on_processed(processed: Path, settings=None) -> dict:
    """Recompute and write the stats tables in ``processed`` (one study's folder)."""
    tables = {n: t for n in INPUTS if (t := read_table(processed, n)) is not None}
    out = compute(tables, settings)
    rewrite_stage_tables(processed, "stats", out)
    out.pop("qa")
    write_json(processed / "stats.json", stats_json(out, settings))
    return out


def _record_stats_settings(processed: Path, study) -> None:
    """settings.json says what made each table: its ``[stats]`` becomes the study's current one;
    other sections that changed since the run are named (they need `nmes run`)."""
    path = processed / "settings.json"
    recorded = json.loads(path.read_text()) if path.is_file() else {}
    current = study.settings.as_dict()
    stale = [name for name, body in current.items()
             if name not in ("stats", "study") and recorded.get(name, body) != body]
    if stale:
        click.echo(f"nmes: warning: study.toml's [{'], ['.join(stale)}] settings differ from those "
                   "the processed tables were made with (settings.json); `nmes stats` reruns only "
                   f"the statistics: run `nmes run {study.root}` to apply them", err=True)
    if recorded and recorded.get("stats") != current["stats"]:
        write_json(path, {**recorded, "stats": current["stats"]})
        record_path = processed / "provenance.json"
        if record_path.is_file():       # its [stats] settings too; the rest is the run's
            record = json.loads(record_path.read_text())
            fresh = {row["key"]: row for row in settings_record(study)}
            record["settings"] = [fresh.get(row["key"], row) if row["key"].startswith("stats.")
                                  else row for row in record["settings"]]
            write_json(record_path, record)


@click.command("stats")
@click.argument("study_dir", type=click.Path(file_okay=False, path_type=Path),
                default=Path("raw/example"))
@click.option("--processed", "processed_root", type=click.Path(file_okay=False, path_type=Path),
              default=Path("processed"), show_default=True,
              help="Folder of processed tables (a subfolder per study).")
def stats(study_dir: Path, processed_root: Path):
    """Run the statistics stage on the processed tables of STUDY_DIR (default raw/example)."""
    study = load_usable_study(study_dir)  # the same messages and exit status as `nmes run`
    processed = Path(processed_root) / study.name
    if not (processed / "inventory.parquet").is_file():
        raise click.UsageError(f"{processed} has no tables: run `nmes run {study_dir}` first")
    check_output_folder(processed, "processed")  # only a folder nmes owns: else UserError, exit 2
    _record_stats_settings(processed, study)
    out = run_on_processed(processed, from_study(study))
    anova = out["stats_anova"]
    peaks = out["stats_peak_angles"]
    pooled = peaks[peaks["scope"] == "pooled"] if len(peaks) else peaks
    if len(pooled):
        shown = pooled[["muscle", "sweep", "status", "peak_deg", "ci_low_deg", "ci_high_deg",
                        "n_trials", "n_subjects"]]
        click.echo("Peak firing angles, all subjects (Eq. 4.4.4.4; 95 % CI by the delta method, "
                   "cluster-robust by subject with subjects − 1 df; "
                   "unwrapped, so −10 is 350; stats_peak_angles has mod 360 too):")
        click.echo(shown.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    click.echo(f"{study.name}: {int((anova['status'] == 'ok').sum()) if len(anova) else 0} "
               f"ANOVA(s), {out['stats_regression']['dv'].nunique() if len(out['stats_regression']) else 0} "
               f"regression(s), {int((pooled['status'] == 'peak').sum()) if len(pooled) else 0} of "
               f"{len(pooled)} pooled peak angle(s); tables in {processed} (the report is rebuilt by "
               "`nmes run`)", err=True)
