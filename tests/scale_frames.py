"""The frames a test exchanges with a scale transmitter on the bus, from the documents:
CiA 301 for NMT and error control (:mod:`drivers.cia301.cob`: NMT ``[command, node]`` on
0x000, boot-up/heartbeat ``[state]`` on 0x700 + node, TPDO1 on 0x180 + node, RPDO1 on
0x200 + node), the PC6D's command frame ``[channel, command]`` (:class:`ScaleCommand`),
and TPDO1's layout compiled (:class:`drivers.cia301.PdoCodec`) from the default mapping
0x1A00 in the transmitter's EDS, the contract between the device and its readers.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen

from drivers.cia301 import HEARTBEAT_BASE, NMT_COB_ID, RPDO_BASES, TPDO_BASES, PdoCodec
from drivers.cia301.cob import TPDO_MAP_INDEX, NmtCommand, NmtState
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.profile import ScaleCommand, ScaleObjects, StatusBits

_OBJECTS = ScaleObjects()
_BITS = StatusBits()


def _frame(cob_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob_id, is_extended_id=False, data=data)


def nmt_frame(command: NmtCommand, node_id: int) -> can.Message:
    """An NMT command for ``node_id`` (0: every node)."""
    return _frame(NMT_COB_ID, bytes([int(command), node_id]))


@contextlib.contextmanager
def scale_stopped_at_step(cell: Any, step: int) -> Iterator[None]:
    """While open, ``cell`` (a :class:`~baxter_pour.cell.SimCell`) has its emulated
    transmitter sent the standard NMT stop on its CAN bus at streamed sample ``step``: the
    scale goes silent mid-pour (its ``on_step`` hook)."""
    bus = can.Bus(interface="virtual", channel=cell.can_channel)

    def stop_scale(k: int, _state: object) -> None:
        if k == step:
            bus.send(nmt_frame(NmtCommand.STOP, 1))

    cell.on_step = stop_scale
    try:
        yield
    finally:
        bus.shutdown()


def command_frame(command: ScaleCommand, node_id: int, channel: int = 0) -> can.Message:
    """The PC6D's RPDO1 command frame ``[channel, command]``."""
    return _frame(RPDO_BASES[0] + node_id, bytes([channel, int(command)]))


def heartbeat_state(msg: can.Message, node_id: int) -> NmtState:
    """The NMT state of a boot-up/heartbeat frame of ``node_id`` (toggle bit off)."""
    assert msg.arbitration_id == HEARTBEAT_BASE + node_id, msg
    assert len(msg.data) == 1, msg
    return NmtState(msg.data[0] & 0x7F)


@functools.cache
def tpdo1_codec(eds: Path = TRANSMITTER_EDS, *, frame_counter: bool = False) -> PdoCodec:
    """TPDO1's layout as the EDS maps it by default; with ``frame_counter`` the optional
    frame counter 0x2106 in the zero byte's place (as a driver remaps it)."""
    od = canopen.import_od(str(eds), 1)
    mapping = od[TPDO_MAP_INDEX]
    values = [int(mapping[sub].default) for sub in range(1, int(mapping[0].default) + 1)]
    if frame_counter:
        zero = _OBJECTS.zero_byte << 16
        values = [(_OBJECTS.frame_counter << 16) | (v & 0xFFFF) if v & 0xFFFF0000 == zero
                  else v for v in values]
    return PdoCodec.from_mapping(od, values)


@dataclass(frozen=True)
class Tpdo1:
    """One TPDO1 frame decoded: ``last`` is the zero byte, or the frame counter where
    it is mapped."""

    grams: float
    status: int
    channel: int
    last: int

    @property
    def stable(self) -> bool:
        return bool(self.status & _BITS.stable)

    @property
    def tare_active(self) -> bool:
        return bool(self.status & _BITS.tare_active)


def decode_tpdo1(msg: can.Message, node_id: int, *, decimals: int = 2,
                 codec: PdoCodec | None = None) -> Tpdo1:
    """A TPDO1 frame of ``node_id`` with the EDS's default mapping (or ``codec``); the
    counts are grams * 10**decimals (0x2107, the EDS's default 2)."""
    codec = tpdo1_codec() if codec is None else codec
    assert msg.arbitration_id == TPDO_BASES[0] + node_id, msg
    assert len(msg.data) == codec.size, msg
    fields = dict(zip(((e.index, e.subindex) for e in codec.entries),
                      codec.decode(msg.data), strict=True))
    last = fields.get((_OBJECTS.frame_counter, 0), fields.get((_OBJECTS.zero_byte, 0), 0))
    return Tpdo1(grams=fields[(_OBJECTS.net_counts, 0)] / 10.0 ** decimals,
                 status=fields[(_OBJECTS.status, 0)], channel=fields[(_OBJECTS.channel, 0)],
                 last=last)
