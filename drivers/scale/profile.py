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

CiA 301's own numbers (NMT, heartbeat, EMCY, the pre-defined connection set) are in
:mod:`drivers.cia301.cob`; :class:`NmtCommand`/:class:`NmtState` are re-exported here.

LEGACY (until :mod:`drivers.scale.emulator` is rebuilt on ``canopen``'s local node, issue
14): the fixed-layout encoders/decoders below (``encode_weight``, ``decode_weight``,
``encode_tare``…, ``counts_per_gram``, ``byteorder``, the COB-ID bases) are the old
emulator's; the driver no longer uses them. Remove them with it. Decoders never raise
anything but :class:`~drivers.errors.FrameError`.
"""

from __future__ import annotations

import copy
import logging
import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal, TypeVar

import can

from drivers.cia301.cob import NmtCommand, NmtState
from drivers.errors import FrameError

__all__ = [
    "DEFAULT_PROFILE",
    "CanFrame",
    "CommandFrame",
    "FrameError",
    "NmtCommand",
    "NmtFrame",
    "NmtState",
    "ScaleCommand",
    "ScaleObjects",
    "ScaleProfile",
    "StatusBits",
    "TareFrame",
    "WeightFrame",
    "decode_command",
    "decode_heartbeat",
    "decode_nmt",
    "decode_tare",
    "decode_weight",
    "encode_command",
    "encode_heartbeat",
    "encode_nmt",
    "encode_tare",
    "encode_weight",
    "grams_to_counts",
]

logger = logging.getLogger(__name__)

WEIGHT_FRAME_LENGTH = 8
COMMAND_FRAME_LENGTH = 2
NMT_FRAME_LENGTH = 2
HEARTBEAT_FRAME_LENGTH = 1
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


class CanFrame(can.Message):
    """The frames this profile encodes: a :class:`can.Message` that deep-copies cheaply.

    python-can's ``virtual`` bus deep-copies every frame once per receiver, and
    ``can.Message.__deepcopy__`` copies the data ``bytearray`` through
    :func:`copy.deepcopy`'s generic reduce machinery. In a simulated trial (a weight
    frame per 20 ms of sim time, read by the driver) that copy cost about 5% of the whole
    trial; this one makes the same copy (every field, a new ``bytearray`` of the same
    bytes) directly.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> CanFrame:
        return CanFrame(
            timestamp=self.timestamp,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended_id,
            is_remote_frame=self.is_remote_frame,
            is_error_frame=self.is_error_frame,
            channel=copy.deepcopy(self.channel, memo),
            dlc=self.dlc,
            data=bytearray(self.data),
            is_fd=self.is_fd,
            is_rx=self.is_rx,
            bitrate_switch=self.bitrate_switch,
            error_state_indicator=self.error_state_indicator,
        )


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

    ``objects``: what the manufacturer objects mean; ``status_bits``: the status word;
    ``emcy_texts``: the device's own EMCY code texts, ``(code, text)`` pairs.

    Legacy (the old emulator's fixed layout): ``counts_per_gram``: weight counts per gram
    (default 100, i.e. 1 count = 0.01 g).
    ``byteorder``: of the multi-byte fields of the weight frame.
    ``weight_base``/``command_base``/``tare_base``: COB-ID bases, the node id is added.
    ``nmt_cob_id``: the NMT frame's COB-ID (CANopen: 0x000).
    """

    node_id: int = 1
    counts_per_gram: float = 100.0
    byteorder: Literal["little", "big"] = "little"
    weight_base: int = 0x180
    command_base: int = 0x200
    tare_base: int = 0x380
    nmt_cob_id: int = 0x000
    heartbeat_base: int = 0x700
    status_bits: StatusBits = field(default_factory=StatusBits)
    objects: ScaleObjects = field(default_factory=ScaleObjects)
    emcy_texts: tuple[tuple[int, str], ...] = EMCY_TEXTS

    def __post_init__(self) -> None:
        if not isinstance(self.node_id, int) or not 1 <= self.node_id <= 127:
            raise FrameError(f"node_id={self.node_id!r} is not a CANopen node id (1..127)")
        if not math.isfinite(self.counts_per_gram) or self.counts_per_gram <= 0:
            raise FrameError(f"counts_per_gram={self.counts_per_gram!r} must be finite and > 0")
        if self.byteorder not in ("little", "big"):
            raise FrameError(f"byteorder={self.byteorder!r} is not 'little' or 'big'")
        for name in ("weight_cob_id", "command_cob_id", "tare_cob_id", "nmt_cob_id",
                     "heartbeat_cob_id"):
            cob = getattr(self, name)
            if not 0 <= cob <= 0x7FF:
                raise FrameError(f"{name}=0x{cob:X} is not an 11-bit CAN id")

    @property
    def weight_cob_id(self) -> int:
        """COB-ID of the weight frame (scale → driver)."""
        return self.weight_base + self.node_id

    @property
    def command_cob_id(self) -> int:
        """COB-ID of the command frame (driver → scale)."""
        return self.command_base + self.node_id

    @property
    def tare_cob_id(self) -> int:
        """COB-ID of the tare-change frame (the transmitter's acknowledge; scale → anyone)."""
        return self.tare_base + self.node_id

    @property
    def heartbeat_cob_id(self) -> int:
        """COB-ID of the NMT error-control frame (boot-up, heartbeat; scale → anyone)."""
        return self.heartbeat_base + self.node_id

    @property
    def _weight_struct(self) -> struct.Struct:
        return _WEIGHT_STRUCTS[self.byteorder]


#: The weight / tare-change frame layout (int32 counts, uint16 status, channel, seq) in
#: each byte order: built once, not per frame.
_WEIGHT_STRUCTS = {"little": struct.Struct("<iHBB"), "big": struct.Struct(">iHBB")}

DEFAULT_PROFILE = ScaleProfile()


@dataclass(frozen=True)
class WeightFrame:
    """One decoded weight frame. ``grams`` is counts / counts_per_gram (gross or net, as the
    transmitter reports it: net when ``tare_active``)."""

    counts: int
    grams: float
    status: int
    channel: int
    seq: int
    underload: bool
    overload: bool
    at_zero: bool
    stable: bool
    tare_active: bool
    invalid: bool
    cold_start: bool
    timestamp: float = 0.0
    """python-can's receive timestamp, seconds (``can.Message.timestamp``)."""


@dataclass(frozen=True)
class TareFrame:
    """One decoded tare-change frame: the transmitter changed its tare or zero.
    ``tare_g``: the tare now in effect (0 after a zero or clear); ``seq``: the device's
    tare-change counter (0..255)."""

    tare_g: float
    status: int
    channel: int
    seq: int
    tare_active: bool


@dataclass(frozen=True)
class CommandFrame:
    """One decoded command frame."""

    channel: int
    command: ScaleCommand


@dataclass(frozen=True)
class NmtFrame:
    """One decoded NMT frame; ``node_id`` 0 addresses every node."""

    command: NmtCommand
    node_id: int

    def addresses(self, node_id: int) -> bool:
        return self.node_id in (0, node_id)


def grams_to_counts(grams: float, profile: ScaleProfile = DEFAULT_PROFILE) -> int:
    """Weight in grams → int32 counts (rounded), raising FrameError outside int32."""
    if not math.isfinite(grams):
        raise FrameError(f"weight {grams!r} g is not finite")
    counts = round(grams * profile.counts_per_gram)
    if not _INT32_MIN <= counts <= _INT32_MAX:
        raise FrameError(f"weight {grams!r} g = {counts} counts does not fit an int32")
    return counts


def _byte(name: str, value: int) -> int:
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise FrameError(f"{name}={value!r} is not a byte (0..255)")
    return value


def _pdo_data(grams: float, status: int, channel: int, seq: int,
              profile: ScaleProfile) -> bytes:
    """The 8 bytes of a weight or tare-change frame (the same layout)."""
    if not isinstance(status, int) or not 0 <= status <= 0xFFFF:
        raise FrameError(f"status=0x{status:X} is not a 16-bit word")
    return profile._weight_struct.pack(
        grams_to_counts(grams, profile), status, _byte("channel", channel), _byte("seq", seq)
    )


def encode_weight(
    grams: float,
    *,
    status: int,
    seq: int,
    channel: int = 0,
    profile: ScaleProfile = DEFAULT_PROFILE,
    timestamp: float = 0.0,
) -> can.Message:
    """A weight frame for ``grams`` with the raw 16-bit ``status`` word (see
    :meth:`StatusBits.word`) and sequence byte ``seq`` (0..255; the sender wraps it)."""
    return _frame(profile.weight_cob_id, _pdo_data(grams, status, channel, seq, profile),
                  timestamp)


def encode_tare(tare_g: float, *, status: int, seq: int, channel: int = 0,
                profile: ScaleProfile = DEFAULT_PROFILE) -> can.Message:
    """A tare-change frame: tare ``tare_g`` now in effect, ``status`` after the change,
    tare-change counter ``seq`` (0..255)."""
    return _frame(profile.tare_cob_id, _pdo_data(tare_g, status, channel, seq, profile))


def _frame(cob_id: int, data: bytes, timestamp: float = 0.0) -> CanFrame:
    """A standard-id data frame of this profile."""
    return CanFrame(arbitration_id=cob_id, is_extended_id=False, data=data,
                    timestamp=timestamp)


_E = TypeVar("_E", bound=IntEnum)


def _member(enum: type[_E], value: int, what: str) -> _E:
    """``enum(value)``, or FrameError naming ``what`` and the byte."""
    try:
        return enum(value)
    except ValueError:
        raise FrameError(f"{what} 0x{value:02X}") from None


def _check_standard(msg: can.Message, cob_id: int, length: int, what: str) -> bytes:
    if msg.is_error_frame or msg.is_remote_frame:
        raise FrameError(f"{what}: got an error/remote frame {msg!r}")
    if msg.is_extended_id:
        raise FrameError(f"{what}: extended id 0x{msg.arbitration_id:X}, expected standard")
    if msg.arbitration_id != cob_id:
        raise FrameError(f"{what}: id 0x{msg.arbitration_id:X}, expected 0x{cob_id:X}")
    data = bytes(msg.data)
    if len(data) != length:
        raise FrameError(f"{what}: {len(data)} data bytes {data.hex()}, expected {length}")
    return data


def decode_weight(msg: can.Message, profile: ScaleProfile = DEFAULT_PROFILE) -> WeightFrame:
    """Decode a weight frame; anything else raises :class:`FrameError`."""
    data = _check_standard(msg, profile.weight_cob_id, WEIGHT_FRAME_LENGTH, "weight frame")
    counts, status, channel, seq = profile._weight_struct.unpack(data)
    bits = profile.status_bits
    # Positional, in WeightFrame's field order (one frame per scale period per reader).
    return WeightFrame(
        counts, counts / profile.counts_per_gram, status, channel, seq,
        bool(status & bits.underload), bool(status & bits.overload),
        bool(status & bits.at_zero), bool(status & bits.stable),
        bool(status & bits.tare_active), bool(status & bits.invalid),
        bool(status & bits.cold_start), float(msg.timestamp),
    )


def decode_tare(msg: can.Message, profile: ScaleProfile = DEFAULT_PROFILE) -> TareFrame:
    """Decode a tare-change frame; anything else raises :class:`FrameError`."""
    data = _check_standard(msg, profile.tare_cob_id, WEIGHT_FRAME_LENGTH, "tare frame")
    counts, status, channel, seq = profile._weight_struct.unpack(data)
    return TareFrame(counts / profile.counts_per_gram, status, channel, seq,
                     bool(status & profile.status_bits.tare_active))


def encode_command(
    command: ScaleCommand, *, channel: int = 0, profile: ScaleProfile = DEFAULT_PROFILE
) -> can.Message:
    """A command frame ``[channel, command]``."""
    return _frame(profile.command_cob_id,
                  bytes([_byte("channel", channel), int(ScaleCommand(command))]))


def decode_command(msg: can.Message, profile: ScaleProfile = DEFAULT_PROFILE) -> CommandFrame:
    """Decode a command frame; anything else (unknown command byte too) raises FrameError."""
    data = _check_standard(msg, profile.command_cob_id, COMMAND_FRAME_LENGTH, "command frame")
    command = _member(ScaleCommand, data[1], "command frame: unknown command byte")
    return CommandFrame(channel=data[0], command=command)


def encode_nmt(
    command: NmtCommand, *, node_id: int | None = None, profile: ScaleProfile = DEFAULT_PROFILE
) -> can.Message:
    """An NMT frame for ``node_id`` (default: the profile's node; 0 = all nodes)."""
    node = profile.node_id if node_id is None else _byte("node_id", node_id)
    return _frame(profile.nmt_cob_id, bytes([int(NmtCommand(command)), node]))


def decode_nmt(msg: can.Message, profile: ScaleProfile = DEFAULT_PROFILE) -> NmtFrame:
    """Decode an NMT frame; anything else raises FrameError."""
    data = _check_standard(msg, profile.nmt_cob_id, NMT_FRAME_LENGTH, "NMT frame")
    command = _member(NmtCommand, data[0], "NMT frame: unknown command specifier")
    return NmtFrame(command=command, node_id=data[1])


def encode_heartbeat(state: NmtState, profile: ScaleProfile = DEFAULT_PROFILE) -> can.Message:
    """The node's NMT error-control frame: ``NmtState.BOOT_UP`` once after a (re)boot."""
    return _frame(profile.heartbeat_cob_id, bytes([int(NmtState(state))]))


def decode_heartbeat(msg: can.Message, profile: ScaleProfile = DEFAULT_PROFILE) -> NmtState:
    """The NMT state of an error-control frame; anything else raises FrameError. The top
    bit is CiA 301's node-guarding toggle bit, not part of the state."""
    data = _check_standard(msg, profile.heartbeat_cob_id, HEARTBEAT_FRAME_LENGTH,
                           "heartbeat frame")
    return _member(NmtState, data[0] & 0x7F, "heartbeat frame: unknown NMT state")
