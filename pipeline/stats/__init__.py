"""The statistics stage (issue 6; seed 003 §4.3.8, §4.4.4; seed 000 §3–5): repeated-measures
ANOVAs with sphericity correction and planned contrasts (:mod:`.anova`), forward stepwise
regression (:mod:`.regression`), peak firing angles with their uncertainty (:mod:`.peaks`),
model–measurement agreement (:mod:`.agreement`); the stage in :mod:`.stage`, ``nmes stats`` in
:mod:`.commands`, the report section in :mod:`.report`. docs/methods.md §7 describes every
output column and setting."""

from ..registry import Stage, register
from . import commands, report, stage

__all__ = ["STAGE"]

STAGE = register(Stage(
    name="stats", run=stage.run, optional=stage.INPUTS, provides=stage.TABLES,
    settings=("stats",), finish=stage.write_stats_json, report=(report.stats_section,),
    key_results=(report.key_results,),
    commands=(commands.stats,),
    summary="repeated-measures ANOVAs, regressions, peak firing angles, model agreement"))
