"""The EDS files the scale ships: the one place that names them.

- :data:`TRANSMITTER_EDS`: the emulated transmitter's object dictionary (the contract between
  :mod:`drivers.scale.emulator` and the driver), a PC6D-like CiA 401 device.
- :data:`PC6D_EDS`: the Flintec PC6D family, written from its CANopen manual's facts (the
  file's [Comments] name the source and mark what is inferred).

:func:`check_eds` says whether a file is an EDS ``canopen`` reads with the objects a user of
it needs (the message names the file and what is missing).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from pathlib import Path

import canopen

from drivers.cia301.cob import DEVICE_TYPE_INDEX, TPDO_COMM_INDEX, TPDO_MAP_INDEX
from drivers.errors import ScaleConfigError

__all__ = ["EDS_DIR", "PC6D_EDS", "SCALE_OBJECTS", "TRANSMITTER_EDS", "check_eds"]

logger = logging.getLogger(__name__)

EDS_DIR = Path(__file__).resolve().parent
TRANSMITTER_EDS = EDS_DIR / "baxter-pour-transmitter.eds"
PC6D_EDS = EDS_DIR / "flintec-pc6d.eds"
#: What every scale's EDS must have (CiA 301): device type, TPDO1 communication and mapping.
SCALE_OBJECTS = ((DEVICE_TYPE_INDEX, 0), (TPDO_COMM_INDEX, 1), (TPDO_COMM_INDEX, 2),
                 (TPDO_MAP_INDEX, 0))


@functools.lru_cache(maxsize=16)
def _missing(path: str, objects: tuple[tuple[int, int], ...]) -> tuple[tuple[int, int], ...]:
    od = canopen.import_od(path, 1)
    return tuple(o for o in objects if od.get_variable(*o) is None)


def check_eds(path: str | Path, objects: Iterable[tuple[int, int]] = SCALE_OBJECTS) -> None:
    """Raise :class:`~drivers.errors.ScaleConfigError` unless ``path`` is an EDS/DCF file
    ``canopen`` imports with every ``(index, subindex)`` of ``objects``."""
    p = Path(path)
    if not p.is_file():
        raise ScaleConfigError(f"EDS {str(p)!r} is not a file")
    try:
        missing = _missing(str(p.resolve()), tuple(objects))
    except Exception as exc:  # canopen raises whatever its parser met
        raise ScaleConfigError(f"EDS {str(p)!r} does not read as an EDS: {exc}") from exc
    if missing:
        raise ScaleConfigError(
            f"EDS {str(p)!r} lacks " + ", ".join(f"0x{i:04X}sub{s}" for i, s in missing))
