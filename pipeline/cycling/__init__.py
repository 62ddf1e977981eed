"""FES-cycling stage (seed 003 §4.4.4): synchronisation, resampling, pedal forces, torque, power.

:mod:`.sync` (the two computers' clocks), :mod:`.pedal` (pedal angle), :mod:`.kinetics` (forces,
torque, power, firing angles), :mod:`.sweeps` (firing-angle sweeps), :mod:`.stage` (the stage),
:mod:`.report` (its report section), :mod:`.commands` (``nmes residuals``).
"""

from ..registry import Stage, register
from . import commands, report, stage

STAGE = register(Stage(
    name="cycling", run=stage.run, requires=("inventory",), provides=stage.TABLES,
    settings=("cycling", "filter", "qa"), report=(report.cycling_section,),
    commands=(commands.residuals,),
    summary="FES cycling: clock sync, pedal forces, crank torque, power, firing angles"))
