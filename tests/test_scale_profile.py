"""The CAN scale profile (what the EDS cannot say) and the PC6D's frames: golden TPDO1
frames decoded with the layout the EDS maps (cia301's PdoCodec), the status bits, the
profile's validation, and frames that deep-copy exactly over the virtual bus."""

from __future__ import annotations

import copy

import can
import pytest
from scale_frames import command_frame, decode_tpdo1, nmt_frame, tpdo1_codec

from drivers.cia301 import CanFrame, NmtCommand
from drivers.errors import FrameError
from drivers.scale.eds import PC6D_EDS
from drivers.scale.profile import ScaleCommand, ScaleObjects, ScaleProfile, StatusBits

_BITS = StatusBits()


def test_golden_weight_frame_default_mapping() -> None:
    # 123.45 g = 12345 counts = 0x00003039, status stable|tare = 0x0030, channel 0, the
    # PC6D's zero byte: the EDS's default TPDO1 mapping is its 8 bytes.
    codec = tpdo1_codec()
    data = codec.encode(12345, 0x0030, 0, 0)
    assert data == bytes.fromhex("39300000" "3000" "00" "00")
    assert tpdo1_codec(PC6D_EDS).encode(12345, 0x0030, 0, 0) == data
    frame = decode_tpdo1(can.Message(arbitration_id=0x181, is_extended_id=False, data=data), 1)
    assert frame.grams == pytest.approx(123.45)
    assert frame.stable
    assert frame.tare_active
    assert not frame.status & (_BITS.overload | _BITS.underload | _BITS.invalid | _BITS.at_zero)
    assert frame.last == 0


def test_golden_negative_weight_and_fault_bits() -> None:
    # -1.00 g = -100 counts; underload | invalid | cold start; channel 2; the optional
    # frame counter mapped in the last byte.
    data = bytes.fromhex("9cffffff" "8180" "02" "ff")
    frame = decode_tpdo1(can.Message(arbitration_id=0x181, is_extended_id=False, data=data), 1,
                         codec=tpdo1_codec(frame_counter=True))
    assert frame.grams == pytest.approx(-1.0)
    assert frame.status & _BITS.underload
    assert frame.status & _BITS.invalid
    assert frame.status & _BITS.cold_start
    assert not frame.stable
    assert frame.channel == 2
    assert frame.last == 255


def test_every_status_bit_is_configurable() -> None:
    bits = StatusBits(stable=0x0100, overload=0x0004)
    assert bits.word(stable=True) == 0x0100
    assert bits.word(overload=True, tare_active=True) == 0x0004 | 0x0020
    assert ScaleProfile(node_id=9, status_bits=bits).status_bits.stable == 0x0100
    with pytest.raises(FrameError, match="stable=65536"):
        StatusBits(stable=0x10000)


def test_the_profile_rejects_what_is_not_a_node_or_an_object() -> None:
    with pytest.raises(FrameError, match="node_id"):
        ScaleProfile(node_id=0)
    with pytest.raises(FrameError, match="node_id"):
        ScaleProfile(node_id=128)
    with pytest.raises(FrameError, match=r"net_counts=0x10 "):
        ScaleObjects(net_counts=0x10)


def test_frames_deep_copy_exactly_and_independently_over_the_virtual_bus() -> None:
    """python-can's virtual bus delivers a deep copy per receiver: every field survives,
    the copy owns its bytes, and a receiver decodes what was sent."""
    weight = tpdo1_codec().encode(-1234, 0x0031, 1, 0)
    for base in (can.Message(arbitration_id=0x181, is_extended_id=False, data=weight),
                 command_frame(ScaleCommand.SET_TARE, 1, channel=2),
                 nmt_frame(NmtCommand.START, 1)):
        msg = CanFrame(arbitration_id=base.arbitration_id, is_extended_id=False,
                       data=base.data)
        msg.channel = "vcan0"
        dup = copy.deepcopy(msg)
        assert type(dup) is type(msg)
        assert dup.equals(msg, timestamp_delta=None)
        assert (dup.channel, dup.is_rx, dup.dlc) == (msg.channel, msg.is_rx, msg.dlc)
        dup.data[0] ^= 0xFF
        assert dup.data[0] != msg.data[0]
    with can.Bus(interface="virtual", channel="profile-copy") as tx, \
            can.Bus(interface="virtual", channel="profile-copy") as rx:
        sent = CanFrame(arbitration_id=0x181, is_extended_id=False,
                        data=tpdo1_codec().encode(25050, 0x0010, 0, 0))
        tx.send(sent)
        got = rx.recv(timeout=1.0)
        assert got is not None
        assert got.equals(sent, timestamp_delta=None, check_channel=False)
        assert decode_tpdo1(got, 1).grams == pytest.approx(250.5)
