"""A non-blocking expedited SDO download (write of up to 4 bytes), for a polled owner.

``canopen``'s ``SdoClient`` blocks its caller until the answer arrives, which in a polled
owner (a simulated cell's single thread that also ticks the device) cannot happen. A
one-shot command write (a tare) needs no segmented transfer: the owner sends the request
frame (:func:`expedited_download`) and recognises the answer among its received frames
(:func:`download_answer`). Frame layout (CiA 301 §7.2.4.3.3/§7.2.4.3.17), with
``canopen``'s own constants (``canopen.sdo.constants``): byte 0 the command specifier, 1-2
the index (little-endian), 3 the sub-index, 4-7 the data (or the abort code).

:func:`decode_int`: an uploaded (or locally stored) value of an integer object, decoded as
the object dictionary types it.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass

from canopen.objectdictionary import ObjectDictionary
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_DOWNLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)
from canopen.sdo.exceptions import SdoAbortedError

from drivers.errors import Cia301Error

__all__ = [
    "SDO_ABORT_DEVICE_STATE",
    "SdoAnswer",
    "decode_int",
    "download_answer",
    "expedited_download",
]

logger = logging.getLogger(__name__)

#: CiA 301 abort code "data cannot be transferred or stored to the application because of
#: the present device state" (a device refusing a command it cannot carry out now).
SDO_ABORT_DEVICE_STATE = 0x08000022
_ABORT = struct.Struct("<L")
_COMMAND_MASK = 0xE0


@dataclass(frozen=True)
class SdoAnswer:
    """The answer to a download: ``abort`` is None when the device accepted it."""

    index: int
    subindex: int
    abort: int | None

    @property
    def text(self) -> str:
        """The abort's code and canopen's description of it ("" when accepted)."""
        return "" if self.abort is None else str(SdoAbortedError(self.abort))


def expedited_download(index: int, subindex: int, data: bytes) -> bytes:
    """The 8 data bytes of an expedited download request writing ``data`` (1..4 bytes)."""
    if not 1 <= len(data) <= 4:
        raise Cia301Error(f"expedited SDO download of {len(data)} bytes (1..4)")
    command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | ((4 - len(data)) << 2)
    return SDO_STRUCT.pack(command, index, subindex) + data.ljust(4, b"\x00")


def download_answer(data: bytes | bytearray) -> SdoAnswer | None:
    """The download answer (or abort) a server frame carries, None for any other frame."""
    if len(data) != 8:
        return None
    command, index, subindex = SDO_STRUCT.unpack_from(data)
    kind = command & _COMMAND_MASK
    if kind == RESPONSE_DOWNLOAD:
        return SdoAnswer(index, subindex, None)
    if kind == RESPONSE_ABORTED:
        return SdoAnswer(index, subindex, _ABORT.unpack_from(data, 4)[0])
    return None


def decode_int(od: ObjectDictionary, index: int, sub: int, data: bytes) -> int:
    """The value ``data`` of integer object ``index``:``sub`` of ``od``, decoded as ``od``
    types it (Cia301Error if ``od`` has no such object or it is not an integer)."""
    var = od.get_variable(index, sub)
    value = var.decode_raw(data) if var is not None else None
    if not isinstance(value, int):
        raise Cia301Error(f"0x{index:04X}:{sub} is not an integer object of the EDS "
                          f"(got {value!r})")
    return value
