"""The stage registry: what each stage of ``nmes run`` reads, writes, reports and adds to the CLI.

A stage is one package holding its computation and one call, in its ``__init__``::

    STAGE = register(Stage(name="biodex", run=stage.run, requires=("inventory",),
                           provides=stage.TABLES, settings=("biodex", "filter", "qa"),
                           report=(report.biodex_section,)))

and its package listed once, in :data:`pipeline.stages.PACKAGES` (the run order). The runner,
the report, ``nmes validate``, ``nmes stages`` and the command line iterate over
:func:`pipeline.stages.all_stages`; none of them names a stage. This module imports nothing of
nmes, so that every layer may use it (docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # types only: the registry sits below everything it describes
    from pathlib import Path

    import click
    import pandas as pd

__all__ = ["KeyResult", "Stage", "register", "registered", "table_names", "unregister"]


@dataclass(frozen=True)
class KeyResult:
    """One headline of the report's "Key results": what was analysed, the finding (HTML), and
    the text of the heading where its details are (the link target)."""

    analysis: str
    finding: str
    heading: str


@dataclass(frozen=True)
class Stage:
    """One stage of ``nmes run``.

    Attributes
    ----------
    name : str
        The stage's name: the ``stage`` column of its QA rows.
    run : callable
        ``run(ctx)`` → ``{table name: DataFrame}``, plus an optional ``"qa"`` table
        (:mod:`pipeline.qa`); ``ctx`` is a :class:`pipeline.runner.Context`.
    requires : tuple of str
        Tables the stage cannot run without: it is skipped, and said so, when an earlier stage
        did not produce one.
    optional : tuple of str
        Tables read when present: without them the stage still runs and says in its QA rows what
        it could not compute.
    provides : tuple of str
        Tables it writes into ``processed/<study>/``.
    settings : tuple of str
        The ``study.toml`` sections (:class:`pipeline.study.Settings` fields) it reads.
    finish : callable, optional
        ``finish(ctx, out_dir)`` writes anything else the stage owns (e.g. ``stats.json``) once
        every table is written.
    report : tuple of callable
        Report sections, each ``section(report)`` → HTML or ``None`` (its tables are missing),
        where ``report`` is a :class:`pipeline.render.Report`; shown in stage order. A section
        starts with its ``<h2>`` heading; its ``<h3>`` subsections become collapsible.
    key_results : tuple of callable
        Each ``key_results(report)`` → a list of :class:`KeyResult`: the headline numbers the
        report's first section shows, each linking to the heading it comes from.
    appendix : tuple of callable
        Report sections shown after every stage's ``report`` sections (e.g. raw signals).
    commands : tuple of click.Command
        Commands the stage adds to ``nmes``.
    summary : str
        One line for ``nmes stages``.
    """

    name: str
    run: Callable[[Any], dict[str, pd.DataFrame]]
    requires: tuple[str, ...] = ()
    optional: tuple[str, ...] = ()
    provides: tuple[str, ...] = ()
    settings: tuple[str, ...] = ()
    finish: Callable[[Any, Path], None] | None = None
    report: tuple[Callable[[Any], str | None], ...] = ()
    key_results: tuple[Callable[[Any], list[KeyResult]], ...] = ()
    appendix: tuple[Callable[[Any], str | None], ...] = ()
    commands: tuple[click.Command, ...] = ()
    summary: str = ""


_REGISTERED: dict[str, Stage] = {}


def register(stage: Stage) -> Stage:
    """Add ``stage`` to the registry and return it; a second stage of the same name, or one that
    provides a table another stage provides, is a programming error (:class:`ValueError`)."""
    if stage.name in _REGISTERED:
        raise ValueError(f"a stage named {stage.name!r} is already registered")
    clash = {t for other in _REGISTERED.values() for t in other.provides} & set(stage.provides)
    if clash or "qa" in stage.provides:
        raise ValueError(f"stage {stage.name!r} provides table(s) {sorted(clash or {'qa'})} "
                         "that another stage (or the runner, for qa) already writes")
    _REGISTERED[stage.name] = stage
    return stage


def unregister(name: str) -> None:
    """Remove a registered stage (a test's or a plugin's); unknown names are ignored."""
    _REGISTERED.pop(name, None)


def registered() -> list[Stage]:
    """Every registered stage, in registration order."""
    return list(_REGISTERED.values())


def table_names() -> frozenset[str]:
    """Every table a registered stage provides, and ``qa``."""
    return frozenset({"qa", *(t for stage in _REGISTERED.values() for t in stage.provides)})
