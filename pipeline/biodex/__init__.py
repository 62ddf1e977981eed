"""Biodex knee extension: stimulation events, timing, weight/passive/net torque (003 §4.3.6–4.3.7).

:mod:`.events` (stimulation trains), :mod:`.isometric` (rise and fall delays),
:mod:`.isokinetic` (cycles and net torque), :mod:`.stage` (the stage), :mod:`.report` (its
report section).
"""

from ..registry import Stage, register
from . import report, stage

__all__ = ["STAGE"]

STAGE = register(Stage(
    name="biodex", run=stage.run, requires=("inventory",), provides=stage.STAGE_TABLES,
    settings=("biodex", "filter", "qa"), report=(report.biodex_section,),
    key_results=(report.key_results,),
    summary="Biodex trials: timing, weight and passive torque, net torque, fatigue"))
