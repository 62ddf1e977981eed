"""nmes: a data-processing pipeline for NMES/FES experiments in people with spinal cord injury.

The import name is ``pipeline``; the command is ``nmes``. Data flow one way:
raw files (:mod:`pipeline.io`) → recordings → calibrated recordings → per-trial features → study
tables → statistics and model comparisons → report (:mod:`pipeline.report`).
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
