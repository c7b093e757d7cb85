"""The CiA 402 objects the turntable's drive source reads and the emulated drive serves,
and the emulated drive's EDS: the one place that names them (CiA 301's communication
objects are :mod:`drivers.cia301`'s)."""

from __future__ import annotations

import logging
from pathlib import Path

__all__ = [
    "CIA402_PROFILE",
    "EMULATED_DRIVE_EDS",
    "ENCODER_RESOLUTION",
    "GEAR_RATIO",
    "MODES_DISPLAY",
    "POSITION_ACTUAL",
    "STATUSWORD",
    "SW_FAULT",
    "VELOCITY_ACTUAL",
]

logger = logging.getLogger(__name__)

#: The emulated drive's object dictionary (drivers/turntable/eds/).
EMULATED_DRIVE_EDS = Path(__file__).resolve().parent / "eds" / "baxter-pour-turntable-drive.eds"

# CiA 402 objects (the indices of canopen's profiles/p402.py) used here; CiA 301's
# communication objects are drivers.cia301's.
STATUSWORD = 0x6041
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
ENCODER_RESOLUTION = 0x608F
GEAR_RATIO = 0x6091
#: 0x1000's low 16 bits: the device profile number.
CIA402_PROFILE = 402
#: Statusword bit 3: fault (CiA 402).
SW_FAULT = 0x0008
