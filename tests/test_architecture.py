"""The structure: a stage is added by one register() call; the layers hold; `nmes stages`."""

from __future__ import annotations

import ast
import json
import tomllib
from pathlib import Path

import click
import pandas as pd
import pytest

from pipeline import registry
from pipeline.render import Report
from pipeline.stages import PACKAGES, all_stages

from .conftest import run_cli

PIPELINE = Path(__file__).resolve().parents[1] / "pipeline"


# --- a toy stage, registered the way a new stage's package does it ------------------------------

def _count_sessions(ctx) -> dict[str, pd.DataFrame]:
    inventory = ctx.tables["inventory"]
    counts = inventory.groupby("session", sort=True).size().rename("n_trials").reset_index()
    return {"toy_session_counts": counts}


def _toy_section(report: Report) -> str | None:
    counts = report.get("toy_session_counts")
    return None if counts is None else "<h2>Toy sessions</h2>" + report.table(
        counts, name="toy_session_counts")


@click.command("toy")
def _toy_command():
    """Say hello from the toy stage."""
    click.echo("hello from the toy stage")


@pytest.fixture
def toy_stage():
    stage = registry.register(registry.Stage(
        name="toy", run=_count_sessions, requires=("inventory",),
        provides=("toy_session_counts",), report=(_toy_section,), commands=(_toy_command,),
        summary="trials per session"))
    yield stage
    registry.unregister("toy")


def test_a_registered_stage_runs_reports_and_adds_its_command(toy_stage, tiny_study, tmp_path):
    result = run_cli(["run", str(tiny_study), "--quiet"], tmp_path)
    assert result.exit_code == 1, result.output     # its cycling trial has no switch edges
    assert "stage toy" not in result.stderr
    counts = pd.read_parquet(tmp_path / "processed" / "tiny" / "toy_session_counts.parquet")
    # the tiny study (conftest.write_tiny_study): two isometric trials and one cycling trial,
    # all in the inventory (the cycling one is read; only its synchronisation fails)
    trials = pd.read_csv(tiny_study / "trials.csv")
    expected = trials["session"].value_counts().sort_index()
    assert dict(zip(counts["session"], counts["n_trials"])) == expected.to_dict()
    assert expected.to_dict() == {"cycling2": 1, "isometric": 2}
    page = (tmp_path / "reports" / "tiny" / "index.html").read_text()
    assert "<h2 id='toy-sessions'>Toy sessions</h2>" in page
    assert "<a href='#toy-sessions'>Toy sessions</a>" in page          # in the contents
    # after every built-in stage's section, before the appendix (raw signals)
    assert page.index(">Toy sessions</h2>") > page.index(">Quality checks</h2>")
    assert page.index(">Toy sessions</h2>") < page.index(">Raw signals</h2>")
    assert "toy" in run_cli(["--help"], tmp_path).output
    assert run_cli(["toy"], tmp_path).output == "hello from the toy stage\n"
    listed = json.loads(run_cli(["stages", "--json"], tmp_path).output)
    assert listed[-1] == {"stage": "toy", "summary": "trials per session",
                          "requires": ["inventory"], "optional": [],
                          "provides": ["toy_session_counts"], "settings": [], "after": ["read"],
                          "report": ["_toy_section"], "appendix": [], "commands": ["toy"]}


def test_register_refuses_a_second_stage_of_a_name_or_a_table(toy_stage):
    with pytest.raises(ValueError, match="already registered"):
        registry.register(registry.Stage(name="toy", run=_count_sessions))
    with pytest.raises(ValueError, match="toy_session_counts"):
        registry.register(registry.Stage(name="toy2", run=_count_sessions,
                                         provides=("toy_session_counts",)))
    with pytest.raises(ValueError, match="qa"):
        registry.register(registry.Stage(name="toy3", run=_count_sessions, provides=("qa",)))


# --- `nmes stages` ------------------------------------------------------------------------------

def test_nmes_stages_prints_the_declared_graph(tmp_path):
    text = run_cli(["stages"], tmp_path).output
    names = [line.split(":")[0] for line in text.splitlines() if not line.startswith(" ")]
    assert names == [s.name for s in all_stages()]
    assert names[:5] == ["read", "biodex", "cycling", "model", "stats"]      # the built-ins' order
    graph = {row["stage"]: row for row in json.loads(run_cli(["stages", "--json"], tmp_path).output)}
    # what each stage reads, from its code (docs/architecture.md): the model fits the Biodex
    # torque–angle and isokinetic tables and the cycling profiles; the statistics read both
    # stages' tables and the modelled cycling profiles
    assert graph["biodex"]["requires"] == graph["cycling"]["requires"] == ["inventory"]
    assert graph["model"]["after"] == ["biodex", "cycling"]
    assert graph["stats"]["after"] == ["biodex", "cycling", "model"]
    assert "model_cycling_profiles" in graph["stats"]["optional"]
    assert graph["biodex"]["settings"] == ["biodex", "filter", "qa"]
    assert graph["stats"]["commands"] == ["stats"] and graph["model"]["commands"] == ["model"]
    assert "nmes residuals" in text


def test_every_table_read_is_declared_and_made_earlier():
    made: set[str] = set()
    for stage in all_stages():
        assert set(stage.requires) | set(stage.optional) <= made, stage.name
        made |= set(stage.provides)


def test_declared_inputs_match_the_tables_the_code_reads():
    """A table a stage's code names (outside its report section, which reads processed/ as the
    report does) is one it declares or provides."""
    for stage in all_stages():
        package = PIPELINE / {"model": "models"}.get(stage.name, stage.name)
        declared = {*stage.requires, *stage.optional, *stage.provides, "qa"}
        all_tables = {t for s in all_stages() for t in s.provides}
        read = set()
        for path in set(package.glob("*.py")) - {package / "report.py"}:
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and node.value in all_tables:
                    read.add(node.value)
        assert read - declared == set(), stage.name


# --- layers -------------------------------------------------------------------------------------

#: Function-level imports allowed: heavy third-party libraries, imported where they are used so
#: that ``nmes`` starts fast (issue 13; docs/performance.md). Never nmes's own modules: a lazy
#: import of a sibling would hide a layer violation from import-linter.
LAZY_IMPORTS_ALLOWED = ("scipy", "statsmodels", "pingouin", "matplotlib", "distributed", "dask",
                        "PIL")


def test_every_stage_package_is_in_the_layers_contract():
    """import-linter checks only the packages a contract names: a stage package left out of the
    stage layer would be free to import another stage."""
    config = tomllib.loads((PIPELINE.parent / "pyproject.toml").read_text())
    layers = next(c for c in config["tool"]["importlinter"]["contracts"] if c["id"] == "layers")
    stage_layer = next(layer for layer in layers["layers"] if "pipeline.biodex" in layer)
    named = {part.strip() for part in stage_layer.split("|")}
    assert {package.__name__ for package in PACKAGES} <= named


def test_no_import_inside_a_function():
    found = set()
    for path in PIPELINE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for func in ast.walk(tree):
            if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(func):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        module = node.module if isinstance(node, ast.ImportFrom) else \
                            node.names[0].name
                        found.add((path.relative_to(PIPELINE).as_posix(), module or "."))
    assert {(path, module) for path, module in found
            if module.split(".")[0] not in LAZY_IMPORTS_ALLOWED} == set()


def test_only_validation_and_the_simulator_know_truth():
    """``truth/`` is the simulator's output and validation's input: no stage reads it."""
    for path in PIPELINE.rglob("*.py"):
        rel = path.relative_to(PIPELINE).as_posix()
        if rel.startswith(("simulate/", "validation/")) or rel == "cli.py":
            continue
        assert '"truth"' not in path.read_text() and "'truth'" not in path.read_text(), rel
