"""The CAN scale's profile: what the transmitter's EDS does not say.

The EDS (``ScaleConfig.eds``, :mod:`drivers.scale.eds`) describes the objects: their
types, defaults, access and the default PDO mappings; the driver configures and reads back
the actual mapping over SDO and decodes with a codec compiled from it
(:class:`drivers.cia301.PdoCodec`). What an EDS cannot say lives here, once
(:class:`ScaleProfile`), every parameter configurable for another transmitter:

- the node id;
- what the manufacturer-specific objects MEAN (:class:`ScaleObjects`: which index is the
  net weight in counts, the status word, the weight decimals, the SDO tare command…; the
  defaults are the emulated transmitter's EDS, modelled on the Flintec PC6D);
- the status word's bits (:class:`StatusBits`, the PC6D's manual): 0x0001 underload,
  0x0002 overload, 0x0008 at zero, 0x0010 stable (no motion), 0x0020 tare active, 0x0080
  invalid (e.g. broken wire), 0x8000 cold start;
- the command byte of the RPDO command frame ``[channel, command]`` (:class:`ScaleCommand`,
  the PC6D's): 0x02 set zero, 0x08 set tare, 0x04 clear tare; the same codes written to the
  SDO tare command object where the device has one;
- the texts of the device-specific EMCY codes (``emcy_texts``).

CiA 301's own numbers (NMT, heartbeat, EMCY, the pre-defined connection set's COB-IDs)
are in :mod:`drivers.cia301.cob`; the frame layouts come from the EDS and the device's
mapping, through :class:`drivers.cia301.PdoCodec`. A profile that is not valid raises
:class:`~drivers.errors.FrameError`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import IntEnum

from drivers.errors import FrameError

__all__ = [
    "DEFAULT_PROFILE",
    "EMCY_TEXTS",
    "ScaleCommand",
    "ScaleObjects",
    "ScaleProfile",
    "StatusBits",
]

logger = logging.getLogger(__name__)


class ScaleCommand(IntEnum):
    """Command byte of the command frame (``[channel, command]``)."""

    SET_ZERO = 0x02
    CLEAR_TARE = 0x04
    SET_TARE = 0x08


@dataclass(frozen=True)
class StatusBits:
    """Bit masks of the 16-bit status word; each configurable for another transmitter."""

    underload: int = 0x0001
    overload: int = 0x0002
    at_zero: int = 0x0008
    stable: int = 0x0010
    tare_active: int = 0x0020
    invalid: int = 0x0080
    cold_start: int = 0x8000

    def __post_init__(self) -> None:
        for name in ("underload", "overload", "at_zero", "stable", "tare_active", "invalid",
                     "cold_start"):
            mask = getattr(self, name)
            if not isinstance(mask, int) or not 0 < mask <= 0xFFFF:
                raise FrameError(f"status bit {name}={mask!r} is not a 16-bit mask")

    def word(
        self,
        *,
        underload: bool = False,
        overload: bool = False,
        at_zero: bool = False,
        stable: bool = False,
        tare_active: bool = False,
        invalid: bool = False,
        cold_start: bool = False,
    ) -> int:
        """The status word with the named flags set."""
        value = 0
        for name, on in (("underload", underload), ("overload", overload),
                         ("at_zero", at_zero), ("stable", stable),
                         ("tare_active", tare_active), ("invalid", invalid),
                         ("cold_start", cold_start)):
            if on:
                value |= getattr(self, name)
        return value


@dataclass(frozen=True)
class ScaleObjects:
    """The meaning of the transmitter's objects: their indices (sub-index 0 each but the
    command record's). The EDS has their types and defaults; the defaults here are the
    emulated transmitter's EDS (``drivers/scale/eds/baxter-pour-transmitter.eds``)."""

    net_counts: int = 0x2100
    """Net weight, INTEGER32 counts (counts = grams * 10**decimals)."""
    status: int = 0x2101
    channel: int = 0x2102
    zero_byte: int = 0x2103
    """Always 0 (the PC6D's last TPDO1 byte: no sequence counter)."""
    tare_counts: int = 0x2104
    tare_counter: int = 0x2105
    """The tare-change counter of the tare acknowledge (TPDO3), wraps at 256."""
    frame_counter: int = 0x2106
    """Optional: a frame counter (wraps at 256), mapped instead of the zero byte."""
    decimals: int = 0x2107
    unit: int = 0x2108
    tare_command: int = 0x2111
    """SDO tare command (write a :class:`ScaleCommand` byte; abort = refused)."""
    net_real32: int = 0x6403
    """Net weight, REAL32 grams."""

    def __post_init__(self) -> None:
        for name, index in vars(self).items():
            if not isinstance(index, int) or not 0x1000 <= index <= 0xFFFF:
                raise FrameError(f"object {name}=0x{index:X} is not an object index "
                                 "(0x1000..0xFFFF)")


#: Device-specific EMCY texts of the emulated transmitter's EDS family (issue 14's list;
#: the CiA 301 classes' texts come from canopen).
EMCY_TEXTS: tuple[tuple[int, str], ...] = ((0xFF01, "load cell broken wire"),)


@dataclass(frozen=True)
class ScaleProfile:
    """Everything about the scale that differs between transmitters and is not in the EDS.

    ``node_id``: its CANopen node id (1..127); ``objects``: what the manufacturer objects
    mean; ``status_bits``: the status word; ``emcy_texts``: the device's own EMCY code
    texts, ``(code, text)`` pairs.
    """

    node_id: int = 1
    status_bits: StatusBits = field(default_factory=StatusBits)
    objects: ScaleObjects = field(default_factory=ScaleObjects)
    emcy_texts: tuple[tuple[int, str], ...] = EMCY_TEXTS

    def __post_init__(self) -> None:
        if not isinstance(self.node_id, int) or not 1 <= self.node_id <= 127:
            raise FrameError(f"node_id={self.node_id!r} is not a CANopen node id (1..127)")


DEFAULT_PROFILE = ScaleProfile()
