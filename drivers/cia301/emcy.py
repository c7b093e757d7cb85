"""CiA 301 EMCY frames (``0x080 + node``) as typed faults.

The frame (CiA 301 §7.2.7.3.1): 8 bytes, the 16-bit emergency error code, the 8-bit error
register (object 0x1001) and 5 manufacturer-specific bytes; code 0x0000 is "error reset /
no error", sent when the fault has cleared. The text is ``canopen``'s own description of
the code's class (``canopen.emcy.EmcyError.DESCRIPTIONS``), or the device's own words for
a device-specific code when the caller passes them (``descriptions``, e.g. from the
device's manual).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from canopen.emcy import EmcyError

from drivers.errors import Cia301Error

__all__ = ["EMCY_FRAME_LENGTH", "EMCY_RESET", "EmcyFault", "decode_emcy", "encode_emcy"]

logger = logging.getLogger(__name__)

EMCY_FRAME_LENGTH = 8
EMCY_RESET = 0x0000
_EMCY = struct.Struct("<HB5s")


@dataclass(frozen=True)
class EmcyFault:
    """One EMCY: ``code``, ``register`` (0x1001), manufacturer ``data``, ``text``."""

    code: int
    register: int
    data: bytes = b"\x00" * 5
    text: str = ""
    timestamp: float = 0.0

    @property
    def is_reset(self) -> bool:
        """The "error reset / no error" EMCY: the device's fault has cleared."""
        return self.code == EMCY_RESET

    def __str__(self) -> str:
        text = f" {self.text}" if self.text else ""
        return f"EMCY 0x{self.code:04X}{text} (error register 0x{self.register:02X})"


def decode_emcy(data: bytes | bytearray, timestamp: float = 0.0,
                descriptions: Mapping[int, str] | None = None) -> EmcyFault:
    """An EMCY frame's data → :class:`EmcyFault` (Cia301Error if it is not 8 bytes).
    ``descriptions``: device-specific texts by code, preferred over canopen's classes."""
    if len(data) != EMCY_FRAME_LENGTH:
        raise Cia301Error(f"EMCY frame of {len(data)} bytes {bytes(data).hex()}, "
                          f"expected {EMCY_FRAME_LENGTH}")
    code, register, extra = _EMCY.unpack(bytes(data))
    text = (descriptions or {}).get(code) or EmcyError(code, register, extra,
                                                        timestamp).get_desc()
    return EmcyFault(code, register, extra, text, timestamp)


def encode_emcy(code: int, register: int = 0, data: bytes = b"") -> bytes:
    """The 8 data bytes of an EMCY (``data``: up to 5 manufacturer bytes, zero-padded)."""
    if not 0 <= code <= 0xFFFF:
        raise Cia301Error(f"EMCY code 0x{code:X} is not 16 bits")
    if not 0 <= register <= 0xFF:
        raise Cia301Error(f"EMCY error register 0x{register:X} is not a byte")
    if len(data) > 5:
        raise Cia301Error(f"EMCY manufacturer data {data.hex()} is longer than 5 bytes")
    return _EMCY.pack(code, register, data.ljust(5, b"\x00"))
