"""The lab's raw formats (raw-formats §2, §3, §6): a reader and a writer for each.

Each reader returns a :class:`Recording` (or a :class:`Calibration`); beside it is its writer
(the simulator's and the tests'), so that a format is defined in one module.
"""

from .ads import read_ads, write_ads
from .c1 import read_c1, write_c1
from .calibration import Calibration, ChannelFit, read_calibration
from .errors import RawFormatError
from .recording import CHANNEL_UNITS, Recording, as_frame, calibrate

__all__ = ["read_ads", "read_c1", "read_calibration", "calibrate", "as_frame", "Calibration",
           "ChannelFit", "Recording", "RawFormatError", "CHANNEL_UNITS", "write_ads", "write_c1"]
