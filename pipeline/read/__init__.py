"""The reading stage: every trial read and calibrated, the inventory and the raw-signal previews.

:mod:`.stage` (the stage), :mod:`.checks` (its QA checks: calibration R², saturation, recordings
cut short), :mod:`.report` (the raw signals and the inventory, the report's appendix).
"""

from ..registry import Stage, register
from . import report, stage

__all__ = ["STAGE"]

STAGE = register(Stage(
    name="read", run=stage.run, provides=("inventory", "signal_previews"), settings=("qa",),
    appendix=(report.signals_section, report.inventory_section),
    summary="read and calibrate every recording; inventory, raw-signal previews"))
