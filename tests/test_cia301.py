"""drivers.cia301: the compiled PDO codec, NMT tracking, EMCY faults, the network helper."""

from __future__ import annotations

import math
import struct
import uuid
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable, datatypes

from drivers.cia301 import (
    Cia301Network,
    NmtEvent,
    NmtState,
    NmtTracker,
    PdoCodec,
    decode_emcy,
    encode_emcy,
)
from drivers.cia301.codec import mapping_value
from drivers.errors import Cia301Error


def _var(name: str, index: int, data_type: int, subindex: int = 0,
         access: str = "rw", default: int | float = 0) -> ODVariable:
    var = ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = var.value = default  # type: ignore[assignment]
    return var


def _od() -> ObjectDictionary:
    od = ObjectDictionary()
    od.add_object(_var("net weight", 0x2100, datatypes.INTEGER32))
    od.add_object(_var("status", 0x2101, datatypes.UNSIGNED16))
    od.add_object(_var("channel", 0x2102, datatypes.UNSIGNED8))
    od.add_object(_var("zero", 0x2103, datatypes.UNSIGNED8))
    od.add_object(_var("position", 0x2200, datatypes.INTEGER24))
    od.add_object(_var("net weight g", 0x6403, datatypes.REAL32))
    rec = ODRecord("record", 0x2300)
    rec.add_member(_var("count", 0x2300, datatypes.UNSIGNED8, subindex=0))
    rec.add_member(_var("wide", 0x2300, datatypes.UNSIGNED48, subindex=1))
    od.add_object(rec)
    od.add_object(_var("text", 0x2400, datatypes.VISIBLE_STRING))
    return od


# -- codec ----------------------------------------------------------------------------
def test_codec_decodes_the_pc6d_layout_with_one_unpack() -> None:
    od = _od()
    codec = PdoCodec.from_variables([od[0x2100], od[0x2101], od[0x2102], od[0x2103]])
    assert codec.size == 8
    data = struct.pack("<iHBB", -12345, 0x0031, 2, 0)
    assert codec.decode(data) == (-12345, 0x0031, 2, 0)
    assert codec.encode(-12345, 0x0031, 2, 0) == data
    assert codec.position(0x2101) == 1
    assert codec.position(0x2106) is None
    assert codec.mapping_values() == [0x21000020, 0x21010010, 0x21020008, 0x21030008]
    # the plain layout decodes with the Struct's own bound method, nothing in between
    assert codec.decode == codec.struct.unpack


def test_codec_real32_and_odd_widths_round_trip() -> None:
    od = _od()
    codec = PdoCodec.from_variables([od[0x6403], od[0x2200], od[0x2102]])
    assert codec.size == 4 + 3 + 1
    data = codec.encode(123.25, -2, 7)
    grams, pos, channel = codec.decode(data)
    assert math.isclose(grams, 123.25)
    assert pos == -2
    assert channel == 7
    assert data[4:7] == (-2).to_bytes(3, "little", signed=True)
    wide = PdoCodec.from_mapping(od, [mapping_value(0x2300, 1, 48)])
    assert wide.decode(wide.encode(2**47 + 5)) == (2**47 + 5,)
    with pytest.raises(Cia301Error, match="does not fit 24 bits"):
        codec.encode(1.0, 2**23, 0)


def test_codec_from_mapping_reads_the_device_entries() -> None:
    od = _od()
    codec = PdoCodec.from_mapping(od, [0x64030020, 0x21010010])
    assert [(e.index, e.bits) for e in codec.entries] == [(0x6403, 32), (0x2101, 16)]
    assert codec.entries[0].is_float
    assert codec == PdoCodec.from_variables([od[0x6403], od[0x2101]])


@pytest.mark.parametrize(("values", "match"), [
    ([0x21060008], r"0x2106sub0 is not in the object dictionary"),
    ([0x21000010], r"mapped with 16 bits, its type is 32"),
    ([0x24000008], r"cannot be mapped"),
    ([0x21000020, 0x21000020, 0x21010010], r"exceeds 64"),
])
def test_codec_rejects_what_it_cannot_decode(values: list[int], match: str) -> None:
    with pytest.raises(Cia301Error, match=match):
        PdoCodec.from_mapping(_od(), values)


def test_codec_from_a_canopen_pdo_map() -> None:
    node = canopen.LocalNode(1, _od_with_pdo())
    tpdo = node.tpdo[1]
    tpdo.clear()
    tpdo.add_variable(0x2100)
    tpdo.add_variable(0x2101)
    codec = PdoCodec.from_map(tpdo)
    assert codec.mapping_values() == [0x21000020, 0x21010010]


def _od_with_pdo() -> ObjectDictionary:
    od = _od()
    for base in (0x1800, 0x1A00):
        rec = ODRecord(f"pdo 0x{base:X}", base)
        rec.add_member(_var("n", base, datatypes.UNSIGNED8, 0))
        for sub in range(1, 9):
            rec.add_member(_var(f"s{sub}", base, datatypes.UNSIGNED32, sub))
        od.add_object(rec)
    return od


# -- NMT -----------------------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_nmt_tracker_boot_state_and_heartbeat_loss_on_an_injected_clock() -> None:
    clock = FakeClock()
    nmt = NmtTracker(5, now_s=clock, heartbeat_time_s=0.1)
    assert nmt.state is None
    assert nmt.timeout_s == pytest.approx(0.15)
    assert nmt.on_frame(b"\x00") is NmtEvent.BOOT_UP
    assert nmt.state is NmtState.PRE_OPERATIONAL
    assert nmt.boots == 1
    assert nmt.on_frame(b"\x7f") is None          # the same state again: no event
    assert nmt.on_frame(b"\x85") is NmtEvent.STATE  # toggle bit ignored: operational
    assert nmt.state is NmtState.OPERATIONAL
    clock.t += 0.14
    assert nmt.check() is None                   # within the consumer time: not yet
    clock.t += 0.02
    assert nmt.check() is NmtEvent.HEARTBEAT_LOST
    assert nmt.check() is None                   # once per loss
    assert nmt.on_frame(b"\x05") is NmtEvent.HEARTBEAT_BACK
    assert not nmt.lost


def test_nmt_tracker_without_heartbeat_is_never_lost_and_rejects_bad_frames() -> None:
    clock = FakeClock()
    nmt = NmtTracker(5, now_s=clock)
    clock.t += 1e6
    assert nmt.check() is None
    nmt.arm(0.05)
    clock.t += 0.08
    assert nmt.check() is NmtEvent.HEARTBEAT_LOST
    with pytest.raises(Cia301Error, match="2 bytes"):
        nmt.on_frame(b"\x05\x00")
    with pytest.raises(Cia301Error, match="unknown NMT state 0x33"):
        nmt.on_frame(b"\x33")
    with pytest.raises(Cia301Error, match="node_id=0"):
        NmtTracker(0, now_s=clock)
    with pytest.raises(Cia301Error, match=r"tolerance=1\.0"):
        NmtTracker(1, now_s=clock, tolerance=1.0)


# -- EMCY ----------------------------------------------------------------------------
def test_emcy_decodes_to_a_typed_fault_with_canopen_text_or_the_device_s() -> None:
    fault = decode_emcy(encode_emcy(0x5000, 0x81, b"\x01"), timestamp=2.0)
    assert (fault.code, fault.register, fault.data) == (0x5000, 0x81, b"\x01\0\0\0\0")
    assert fault.text == "Device Hardware"
    assert not fault.is_reset
    assert str(fault) == "EMCY 0x5000 Device Hardware (error register 0x81)"
    own = decode_emcy(encode_emcy(0xFF01, 0x01), descriptions={0xFF01: "broken wire"})
    assert own.text == "broken wire"
    assert decode_emcy(encode_emcy(0)).is_reset
    with pytest.raises(Cia301Error, match="3 bytes"):
        decode_emcy(b"\x00\x50\x01")
    with pytest.raises(Cia301Error, match="0x10000"):
        encode_emcy(0x10000)


# -- network -------------------------------------------------------------------------
@pytest.fixture
def channel() -> str:
    return f"cia301-{uuid.uuid4().hex}"


@pytest.fixture
def buses(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    with can.Bus(interface="virtual", channel=channel) as a, \
            can.Bus(interface="virtual", channel=channel) as b:
        yield a, b


def test_network_polled_routes_the_fast_path_and_feeds_canopen_the_rest(
        buses: tuple[can.BusABC, can.BusABC]) -> None:
    master_bus, device_bus = buses
    net = Cia301Network(master_bus)
    got: list[bytes] = []
    net.route(0x181, lambda m: got.append(bytes(m.data)))
    node = net.add_remote(1, _od())
    try:
        device_bus.send(can.Message(arbitration_id=0x181, data=b"\x01\x02",
                                    is_extended_id=False))
        device_bus.send(can.Message(arbitration_id=0x081, data=encode_emcy(0x8110),
                                    is_extended_id=False))
        assert net.poll() == 2
        assert got == [b"\x01\x02"]
        assert node.emcy.active
        assert node.emcy.active[0].code == 0x8110
        with pytest.raises(Cia301Error, match="already routed"):
            net.route(0x181, print)
    finally:
        net.close()


def test_network_background_serves_a_blocking_sdo_exchange_between_polled_ends(
        buses: tuple[can.BusABC, can.BusABC]) -> None:
    master_bus, device_bus = buses
    master, device = Cia301Network(master_bus, "master"), Cia301Network(device_bus, "dev")
    od = _od()
    remote = master.add_remote(1, od)
    local = device.add_local(1, _od())
    try:
        with device.background(), master.background():
            remote.sdo[0x2101].raw = 0x1234
            assert remote.sdo[0x2101].raw == 0x1234
        assert local.sdo[0x2101].raw == 0x1234
        with master.background(), pytest.raises(Cia301Error, match="receive thread runs"):
            master.poll()
    finally:
        master.close()
        device.close()


def test_decode_int_types_an_uploaded_value_by_the_dictionary() -> None:
    """An SDO value decodes as its object is typed (INTEGER32 signed, little-endian); an
    object the dictionary lacks, or one that is not an integer, is a Cia301Error naming it."""
    from drivers.cia301.sdo import decode_int
    from drivers.scale.eds import TRANSMITTER_EDS

    od = canopen.import_od(str(TRANSMITTER_EDS), 1)
    assert decode_int(od, 0x2100, 0, struct.pack("<i", -1234)) == -1234
    with pytest.raises(Cia301Error, match=r"0x6403:0 is not an integer object"):
        decode_int(od, 0x6403, 0, struct.pack("<f", 1.5))  # REAL32
    with pytest.raises(Cia301Error, match=r"0x5FFF:0"):
        decode_int(od, 0x5FFF, 0, b"\x00")
