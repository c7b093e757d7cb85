"""The CAN scale frame profile: golden frames, round trips, and a decoder that never crashes."""

from __future__ import annotations

import contextlib
import copy

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.scale.profile import (
    DEFAULT_PROFILE,
    FrameError,
    NmtCommand,
    ScaleCommand,
    ScaleProfile,
    StatusBits,
    decode_command,
    decode_nmt,
    decode_weight,
    encode_command,
    encode_nmt,
    encode_weight,
)


def test_golden_weight_frame_default_profile() -> None:
    # 123.45 g = 12345 counts = 0x00003039, status stable|tare = 0x0030, channel 0, seq 7.
    msg = encode_weight(123.45, status=0x0030, seq=7)
    assert msg.arbitration_id == 0x181
    assert not msg.is_extended_id
    assert bytes(msg.data) == bytes.fromhex("39300000" "3000" "00" "07")
    frame = decode_weight(msg)
    assert frame.counts == 12345
    assert frame.grams == pytest.approx(123.45)
    assert frame.stable
    assert frame.tare_active
    assert not (frame.overload)
    assert not (frame.underload)
    assert not (frame.invalid)
    assert not (frame.at_zero)
    assert frame.seq == 7


def test_golden_negative_weight_and_fault_bits() -> None:
    # -1.00 g = -100 counts; underload | invalid | cold start.
    data = bytes.fromhex("9cffffff" "8180" "02" "ff")
    frame = decode_weight(can.Message(arbitration_id=0x181, is_extended_id=False, data=data))
    assert frame.counts == -100
    assert frame.grams == pytest.approx(-1.0)
    assert frame.underload
    assert frame.invalid
    assert frame.cold_start
    assert not frame.stable
    assert frame.channel == 2
    assert frame.seq == 255


def test_golden_command_and_nmt_frames() -> None:
    tare = encode_command(ScaleCommand.SET_TARE)
    assert (tare.arbitration_id, bytes(tare.data)) == (0x201, b"\x00\x08")
    assert decode_command(tare).command is ScaleCommand.SET_TARE
    zero = encode_command(ScaleCommand.SET_ZERO, profile=ScaleProfile(node_id=5))
    assert (zero.arbitration_id, bytes(zero.data)) == (0x205, b"\x00\x02")
    clear = encode_command(ScaleCommand.CLEAR_TARE, channel=1)
    assert bytes(clear.data) == b"\x01\x04"
    start = encode_nmt(NmtCommand.START)
    assert (start.arbitration_id, bytes(start.data)) == (0x000, b"\x01\x01")
    assert decode_nmt(start).addresses(1)
    assert decode_nmt(encode_nmt(NmtCommand.STOP, node_id=0)).addresses(42)


def test_every_parameter_is_configurable() -> None:
    bits = StatusBits(stable=0x0100, overload=0x0004)
    profile = ScaleProfile(
        node_id=9, counts_per_gram=10.0, byteorder="big", weight_base=0x280, status_bits=bits
    )
    msg = encode_weight(12.3, status=bits.word(stable=True), seq=1, profile=profile)
    assert msg.arbitration_id == 0x289
    assert bytes(msg.data) == bytes.fromhex("0000007b" "0100" "00" "01")
    frame = decode_weight(msg, profile)
    assert frame.stable
    assert not frame.overload
    assert frame.grams == pytest.approx(12.3)
    with pytest.raises(FrameError, match="0x289"):
        decode_weight(msg)  # default profile expects 0x181


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x00" * 7), "7 data bytes"),
        (can.Message(arbitration_id=0x182, is_extended_id=False, data=b"\x00" * 8), "0x182"),
        (can.Message(arbitration_id=0x181, is_extended_id=True, data=b"\x00" * 8), "extended"),
        (can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True), "remote"),
    ],
)
def test_malformed_weight_frames_are_typed_errors(msg: can.Message, match: str) -> None:
    with pytest.raises(FrameError, match=match):
        decode_weight(msg)


def test_encoder_rejects_unrepresentable_values() -> None:
    with pytest.raises(FrameError, match="int32"):
        encode_weight(3e7, status=0, seq=0)
    with pytest.raises(FrameError, match="finite"):
        encode_weight(float("nan"), status=0, seq=0)
    with pytest.raises(FrameError, match="seq=256"):
        encode_weight(1.0, status=0, seq=256)
    with pytest.raises(FrameError, match="node_id"):
        ScaleProfile(node_id=0)
    with pytest.raises(FrameError, match="unknown command byte 0x09"):
        decode_command(can.Message(arbitration_id=0x201, is_extended_id=False, data=b"\x00\x09"))


@given(
    grams=st.floats(-20_000_000, 20_000_000, allow_nan=False),
    status=st.integers(0, 0xFFFF),
    seq=st.integers(0, 255),
    channel=st.integers(0, 255),
    big=st.booleans(),
)
def test_weight_round_trip(grams: float, status: int, seq: int, channel: int, big: bool) -> None:
    profile = ScaleProfile(byteorder="big") if big else DEFAULT_PROFILE
    frame = decode_weight(
        encode_weight(grams, status=status, seq=seq, channel=channel, profile=profile), profile
    )
    assert abs(frame.grams - grams) <= 0.5 / profile.counts_per_gram + 1e-9
    assert (frame.status, frame.seq, frame.channel) == (status, seq, channel)


@given(
    arbitration_id=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
)
def test_no_byte_sequence_crashes_the_decoders(
    arbitration_id: int, data: bytes, extended: bool, remote: bool
) -> None:
    msg = can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        data=b"" if remote else data,
    )
    for decode in (decode_weight, decode_command, decode_nmt):
        with contextlib.suppress(FrameError):
            decode(msg)


def test_frames_deep_copy_exactly_and_independently_over_the_virtual_bus() -> None:
    """python-can's virtual bus delivers a deep copy per receiver: every field survives,
    the copy owns its bytes, and a receiver decodes what was sent."""
    for msg in (encode_weight(-12.34, status=0x0031, seq=7, channel=1),
                encode_command(ScaleCommand.SET_TARE, channel=2),
                encode_nmt(NmtCommand.START)):
        msg.channel = "vcan0"
        dup = copy.deepcopy(msg)
        assert type(dup) is type(msg)
        assert dup.equals(msg, timestamp_delta=None)
        assert (dup.channel, dup.is_rx, dup.dlc) == (msg.channel, msg.is_rx, msg.dlc)
        dup.data[0] ^= 0xFF
        assert dup.data[0] != msg.data[0]
    with can.Bus(interface="virtual", channel="profile-copy") as tx, \
            can.Bus(interface="virtual", channel="profile-copy") as rx:
        sent = encode_weight(250.5, status=0x0010, seq=200)
        tx.send(sent)
        got = rx.recv(timeout=1.0)
        assert got is not None
        assert got.equals(sent, timestamp_delta=None, check_channel=False)
        assert decode_weight(got).grams == pytest.approx(250.5)
