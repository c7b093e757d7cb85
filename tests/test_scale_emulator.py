"""The one emulated transmitter model (drivers.scale.emulator), on a virtual bus and
ticked by hand (simulated time): each decision a real transmitter makes.

The frames are read here as the PC6D's manual lays them out (DESIGN.md "The CAN scale":
TPDO1 = int32 weight, uint16 status, uint8 source, uint8 zero; status bits below), and
the object dictionary through ``canopen``'s own SDO client: nothing of the project's
driver judges its own fake."""

from __future__ import annotations

import itertools
import logging
import struct
import threading
from collections.abc import Iterator
from typing import Any, NamedTuple

import can
import canopen
import pytest

from drivers import resources
from drivers.errors import ScaleConfigError, ScaleError
from drivers.link.messages import WeightReading
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.emulator import (
    EMCY_BROKEN_WIRE,
    Command,
    EmulatedTransmitter,
    NmtState,
    TransmitterConfig,
)

_channels = itertools.count()

# PC6D status bits (its CANopen manual, via DESIGN.md).
UNDERLOAD, OVERLOAD, AT_ZERO, STABLE, TARE_ACTIVE, INVALID = (
    0x0001, 0x0002, 0x0008, 0x0010, 0x0020, 0x0080)
# CiA 301 pre-defined connection set, node 1.
NMT, TPDO1, RPDO1, TPDO3, HEARTBEAT, EMCY = 0x000, 0x181, 0x201, 0x381, 0x701, 0x081
START, STOP, RESET_NODE, RESET_COMM = 0x01, 0x02, 0x81, 0x82
PC6D = struct.Struct("<iHBB")


class Frame(NamedTuple):
    counts: int
    status: int
    channel: int
    last: int

    @property
    def grams(self) -> float:
        return self.counts / 100.0  # 0x2107 = 2 decimals by default

    def has(self, bit: int) -> bool:
        return bool(self.status & bit)


@pytest.fixture
def channel() -> str:
    return f"emulator-test-{next(_channels)}"


@pytest.fixture
def bus(channel: str) -> Iterator[can.BusABC]:
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as b:
        yield b


def _tx(channel: str, **overrides: Any) -> EmulatedTransmitter:
    """A transmitter ticked by hand (``with`` opens and closes it), with the contract's
    default mapping (the PC6D's zero byte, no frame counter) unless told otherwise."""
    return EmulatedTransmitter(TransmitterConfig.exact(
        can_channel=channel, **overrides))


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def _frames(bus: can.BusABC, cob_id: int = TPDO1) -> list[Frame]:
    return [Frame(*PC6D.unpack(m.data)) for m in _drain(bus) if m.arbitration_id == cob_id]


def _ticks(tx: EmulatedTransmitter, n: int, grams: float | None = None,
           t0_s: float = 0.0) -> None:
    for k in range(n):
        if grams is not None:
            tx.add_sample(grams)
        tx.tick(t0_s + k * tx.period_s)


def _send(bus: can.BusABC, cob_id: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=cob_id, is_extended_id=False, data=data))


@pytest.fixture
def sdo(channel: str) -> Iterator[canopen.RemoteNode]:
    """canopen's own SDO client for node 1 (a network with its receive thread)."""
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        node = network.add_node(1, str(TRANSMITTER_EDS))
        node.sdo.RESPONSE_TIMEOUT = 2.0
        yield node
    finally:
        network.disconnect()


def test_boot_up_then_pre_operational_until_an_nmt_start(channel: str,
                                                        bus: can.BusABC) -> None:
    with _tx(channel) as tx:
        boot = bus.recv(timeout=1.0)
        assert boot is not None
        assert (boot.arbitration_id, bytes(boot.data)) == (HEARTBEAT, b"\x00")
        _ticks(tx, 5, 10.0)
        assert _frames(bus) == []  # pre-operational: no PDOs
        assert tx.reading is not None  # the reading is still measured
        _send(bus, NMT, bytes([START, 1]))
        _ticks(tx, 3, 10.0)
        frames = _frames(bus)
        assert len(frames) == 3
        assert [f.last for f in frames] == [0, 0, 0]  # the PC6D's zero byte: no counter
        assert frames[0].grams == pytest.approx(10.0)
        _send(bus, NMT, bytes([STOP, 1]))
        _ticks(tx, 3, 10.0)
        assert _frames(bus) == []
        assert tx.nmt_state == NmtState.STOPPED
        for reboot in (tx.restart, tx.reboot, lambda: _send(bus, NMT, bytes([RESET_NODE, 1]))):
            _send(bus, NMT, bytes([START, 0]))  # node 0: every node
            _ticks(tx, 1, 10.0)
            assert tx.streaming
            reboot()
            _ticks(tx, 1, 10.0)  # serves the reset (if it came over the bus)
            msgs = _drain(bus)
            assert [(m.arbitration_id, bytes(m.data)) for m in msgs[-1:]] == [
                (HEARTBEAT, b"\x00")]
            assert not tx.streaming


def test_the_optional_frame_counter_starts_at_zero_after_boot(channel: str,
                                                             bus: can.BusABC) -> None:
    """0x2106 mapped instead of the zero byte (a lab asked for it): counts frames from 0
    after each boot, wraps at 256; ``skip_next`` skips values (a lost frame)."""
    with _tx(channel, autostart=True, frame_counter=True) as tx:
        _ticks(tx, 3, 1.0)
        tx.skip_next = 2
        _ticks(tx, 2, 1.0)
        assert [f.last for f in _frames(bus)] == [0, 1, 2, 3, 6]
        tx.reboot()
        _send(bus, NMT, bytes([START, 1]))
        _ticks(tx, 2, 1.0)
        assert [f.last for f in _frames(bus)] == [0, 1]


def test_autostart_streams_without_an_nmt_start(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True) as tx:
        _ticks(tx, 2, 1.0)
        assert len(_frames(bus)) == 2


def test_at_zero_is_judged_on_the_gross_weight(channel: str, bus: can.BusABC) -> None:
    """PC6D: the at-zero bit follows the gross weight; a tare zeroes the net only."""
    with _tx(channel, autostart=True, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 120.0)
        assert tx.set_tare()
        _ticks(tx, 1, 120.0)
        tared = _frames(bus)[-1]
        assert tared.has(TARE_ACTIVE)
        assert tared.grams == pytest.approx(0.0)
        assert not tared.has(AT_ZERO)  # net 0, gross 120 g
        assert tx.set_zero()
        _ticks(tx, 1, 120.0)
        zeroed = _frames(bus)[-1]
        assert zeroed.has(AT_ZERO)
        assert not zeroed.has(TARE_ACTIVE)  # setting zero clears the tare


def test_commands_for_another_channel_are_ignored(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, channel_number=1, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 50.0)
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        _ticks(tx, 1, 50.0)
        assert not _frames(bus)[-1].has(TARE_ACTIVE)
        assert tx.commands == []
        _send(bus, RPDO1, bytes([1, Command.SET_TARE]))
        _ticks(tx, 1, 50.0)
        assert _frames(bus)[-1].has(TARE_ACTIVE)
        assert tx.commands == [Command.SET_TARE]


def test_commands_are_obeyed_only_when_operational(channel: str, bus: can.BusABC) -> None:
    """CiA 301: a pre-operational node neither sends nor receives PDOs."""
    with _tx(channel, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 50.0)
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        _ticks(tx, 1, 50.0)
        assert tx.commands == []
        assert tx.tare_changes == 0


def test_a_tare_is_refused_while_the_signal_moves(channel: str, bus: can.BusABC) -> None:
    """Motion is judged from the signal (band over the window), not only forced."""
    with _tx(channel, autostart=True, stable_window_s=0.1, stable_band_g=0.5) as tx:
        for k in range(10):
            tx.add_sample(10.0 * k)  # filling: 10 g a period
            tx.tick(k * tx.period_s)
        assert not tx.stable
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        tx.add_sample(100.0)
        tx.tick(0.5)
        assert not _frames(bus)[-1].has(TARE_ACTIVE)
        assert tx.refused_commands == 1
        _ticks(tx, 6, 100.0, t0_s=0.55)
        assert tx.stable
        assert tx.set_tare()


def test_faults_refuse_a_tare_and_set_their_bits(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, capacity_g=500.0, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 600.0)
        assert not tx.set_tare()
        frame = _frames(bus)[-1]
        assert frame.has(OVERLOAD)
        assert not frame.has(TARE_ACTIVE)
        tx.invalid = True
        _ticks(tx, 1, 100.0)
        assert _frames(bus)[-1].has(INVALID)


def test_every_tare_change_is_acknowledged_on_tpdo3(channel: str, bus: can.BusABC) -> None:
    """PC6D: TPDO3 on every tare change, whoever asked; the counter counts every change
    (one made while not operational shows as a skip)."""
    with _tx(channel, autostart=True, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 200.0)
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        _ticks(tx, 1, 200.0)
        assert tx.set_tare()  # the button: a second tare at the same load
        tx.streaming = False
        assert tx.clear_tare()  # not sent: pre-operational
        tx.streaming = True
        assert tx.set_zero()
        acks = _frames(bus, TPDO3)
        assert [a.last for a in acks] == [1, 2, 4]
        assert acks[0].grams == pytest.approx(200.0)
        assert acks[0].has(TARE_ACTIVE)
        assert not acks[2].has(TARE_ACTIVE)


def test_a_dropped_command_is_received_not_obeyed_nor_acknowledged(
        channel: str, bus: can.BusABC) -> None:
    """The issue's second tare: tare at 200 g, load 300 g, the transmitter drops the
    command: nothing changes, no acknowledge, the tare bit stays on from the old tare."""
    with _tx(channel, autostart=True, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 200.0)
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        _ticks(tx, 4, 200.0)
        _ticks(tx, 4, 300.0)
        _drain(bus)
        tx.drop_commands = 1
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        _ticks(tx, 2, 300.0)
        msgs = _drain(bus)
        assert [m for m in msgs if m.arbitration_id == TPDO3] == []
        last = Frame(*PC6D.unpack(msgs[-1].data))
        assert last.has(TARE_ACTIVE)
        assert last.grams == pytest.approx(100.0)  # still net of the first tare
        assert tx.commands == [Command.SET_TARE, Command.SET_TARE]
        assert tx.dropped_commands == 1
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))  # the count is used up
        _ticks(tx, 1, 300.0)
        assert len(_frames(bus, TPDO3)) == 1
        tx.drop_commands = True  # every one from now on
        for _ in range(3):
            _send(bus, RPDO1, bytes([0, Command.CLEAR_TARE]))
        _ticks(tx, 1, 300.0)
        assert tx.dropped_commands == 4
        assert tx.reading is not None
        assert tx.reading.tare_active


def test_reset_communication_keeps_the_tare_reset_node_loses_it(channel: str,
                                                               bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 50.0)
        assert tx.set_tare()
        _send(bus, NMT, bytes([RESET_COMM, 1]))
        _ticks(tx, 1, 50.0)
        assert tx.nmt_state == NmtState.OPERATIONAL  # autostart
        assert tx.reading is not None
        assert tx.reading.tare_active
        _send(bus, NMT, bytes([RESET_NODE, 1]))
        _ticks(tx, 1, 50.0)
        assert not tx.reading.tare_active
        assert tx.boots == 2


def test_the_device_can_go_pre_operational_on_its_own(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, heartbeat_ms=100) as tx:
        _ticks(tx, 2, 1.0)
        assert len(_frames(bus)) == 2
        tx.go_pre_operational()
        _ticks(tx, 20, 1.0, t0_s=0.1)
        msgs = _drain(bus)
        assert tx.nmt_state == NmtState.PRE_OPERATIONAL
        beats = [bytes(m.data) for m in msgs if m.arbitration_id == HEARTBEAT]
        assert beats
        assert set(beats) == {bytes([NmtState.PRE_OPERATIONAL])}
        assert len([m for m in msgs if m.arbitration_id == TPDO1]) == 0


def test_the_heartbeat_follows_0x1017_on_the_tick_clock(channel: str,
                                                       bus: can.BusABC) -> None:
    """CiA 301: every 0x1017 ms, the NMT state; 0 (the PC6D's default) sends none."""
    with _tx(channel, rate_hz=50.0) as tx:
        _drain(bus)  # the boot-up
        _ticks(tx, 50, 1.0)  # 1 s of sim time
        assert [m for m in _drain(bus) if m.arbitration_id == HEARTBEAT] == []
        tx.set_heartbeat_ms(100)
        _send(bus, NMT, bytes([START, 1]))
        _ticks(tx, 51, 1.0, t0_s=1.0)  # 1 s more: the first beat 100 ms after the start
        beats = [m for m in _drain(bus) if m.arbitration_id == HEARTBEAT]
        assert len(beats) == 10
        assert {bytes(m.data) for m in beats} == {bytes([NmtState.OPERATIONAL])}


def test_node_guarding_answers_with_the_state_and_a_toggle(channel: str,
                                                          bus: can.BusABC) -> None:
    """PC6D: node guarding by default; CiA 301: the answer's top bit toggles from 0."""
    with _tx(channel) as tx:
        _drain(bus)
        for _ in range(2):
            bus.send(can.Message(arbitration_id=HEARTBEAT, is_extended_id=False,
                                 is_remote_frame=True, dlc=1))
        tx.tick(0.0)
        answers = [bytes(m.data)[0] for m in _drain(bus) if m.arbitration_id == HEARTBEAT]
        assert answers == [0x7F, 0x80 | 0x7F]


def test_emcy_and_its_reset(channel: str, bus: can.BusABC, sdo: canopen.RemoteNode) -> None:
    """CiA 301 EMCY: error code, error register (0x1001), then 0x0000 when cleared."""
    with _tx(channel) as tx:
        _drain(bus)
        tx.emcy(EMCY_BROKEN_WIRE)
        with tx.background_service():
            register = sdo.sdo[0x1001].raw
        tx.clear_emcy()
        emcys = [struct.unpack("<HB5s", m.data)[:2] for m in _drain(bus)
                 if m.arbitration_id == EMCY]
        assert emcys == [(EMCY_BROKEN_WIRE, 0x81), (0x0000, 0x00)]
        assert register == 0x81


def test_sdo_reads_the_identity_and_writes_the_configuration(
        channel: str, bus: can.BusABC, sdo: canopen.RemoteNode) -> None:
    """The SDO server answers the EDS' objects; writes change what the device does."""
    with _tx(channel, rate_hz=20.0) as tx:
        with tx.background_service():
            assert sdo.sdo[0x1000].raw == 0x00040191
            assert sdo.sdo[0x1018][2].raw == 0x42500001
            assert sdo.sdo[0x1800][5].raw == 50
            assert sdo.sdo[0x1017].raw == 0
            sdo.sdo[0x1800][5].raw = 20  # 50 Hz
            sdo.sdo[0x1017].raw = 200
            sdo.sdo[0x2107].raw = 1
        assert tx.period_s == pytest.approx(0.02)
        _send(bus, NMT, bytes([START, 1]))
        _drain(bus)
        _ticks(tx, 3, 12.34)
        assert _frames(bus)[-1].counts == 123  # one decimal now
        with tx.background_service():
            assert sdo.sdo[0x1800][5].raw == 20  # read back
            with pytest.raises(canopen.SdoAbortedError) as info:
                sdo.sdo[0x1800][5].raw = 5  # 200 Hz: out of range
            assert info.value.code == 0x06090030
            with pytest.raises(canopen.SdoAbortedError):
                sdo.sdo[0x1000].raw = 1  # read-only
        tx.reboot()  # every SDO setting lost
        assert tx.period_s == pytest.approx(0.05)
        with tx.background_service():
            assert sdo.sdo[0x1017].raw == 0


def test_tpdo1_follows_a_remapping_to_real32(channel: str, bus: can.BusABC,
                                            sdo: canopen.RemoteNode) -> None:
    """The mapping is the device's, changed over SDO (canopen's own PDO save): REAL32
    grams of 0x6403 and the status; an unmappable object is refused."""
    with _tx(channel, autostart=True) as tx:
        with tx.background_service():
            sdo.tpdo.read()
            sdo.tpdo[1].clear()
            sdo.tpdo[1].add_variable(0x6403)
            sdo.tpdo[1].add_variable(0x2101)
            sdo.tpdo[1].save()
            assert [sdo.sdo[0x1A00][i].raw for i in (1, 2)] == [0x64030020, 0x21010010]
        _drain(bus)
        _ticks(tx, 2, 432.1)
        msg = [m for m in _drain(bus) if m.arbitration_id == TPDO1][-1]
        grams, status = struct.unpack("<fH", msg.data)
        assert not status & TARE_ACTIVE
        assert len(msg.data) == 6
        assert grams == pytest.approx(432.1, abs=1e-3)
        with tx.background_service():
            sdo.sdo[0x1A00][0].raw = 0
            sdo.sdo[0x1A00][1].raw = 0x21070008  # decimals: not mappable
            with pytest.raises(canopen.SdoAbortedError) as info:
                sdo.sdo[0x1A00][0].raw = 1
            assert info.value.code == 0x06040041


def test_the_sdo_tare_command_is_refused_with_an_abort(channel: str, bus: can.BusABC,
                                                      sdo: canopen.RemoteNode) -> None:
    with _tx(channel, autostart=True, stable_window_s=0.1) as tx:
        _ticks(tx, 4, 80.0)
        tx.stable = False
        with tx.background_service():
            with pytest.raises(canopen.SdoAbortedError) as info:
                sdo.sdo[0x2111].raw = Command.SET_TARE
            assert info.value.code == 0x08000022
            tx.stable = True
            sdo.sdo[0x2111].raw = Command.SET_TARE
            assert sdo.sdo[0x2105].raw == 1  # tare-change counter
            tx.drop_commands = 1
            sdo.sdo.RESPONSE_TIMEOUT = 0.2
            with pytest.raises(canopen.SdoCommunicationError):
                sdo.sdo[0x2111].raw = Command.SET_TARE  # lost: no answer
            assert sdo.sdo[0x2105].raw == 1  # nor a tare
            assert tx.commands == [Command.SET_TARE] * 3
        assert tx.reading is not None
        _ticks(tx, 1, 80.0)
        assert tx.reading.tare_active


def test_sync_transmission_sends_on_every_nth_sync(channel: str, bus: can.BusABC,
                                                   sdo: canopen.RemoteNode) -> None:
    with _tx(channel, autostart=True) as tx:
        with tx.background_service():
            sdo.sdo[0x1800][2].raw = 2
        _ticks(tx, 3, 5.0)
        assert _frames(bus) == []  # no longer on the event timer
        for _ in range(4):
            _send(bus, 0x080, b"")
        tx.tick(1.0)
        assert len(_frames(bus)) == 2


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: TransmitterConfig(rate_hz=500.0), "rate_hz=500.0"),
        (lambda: TransmitterConfig(rate_hz=30.0), "rate_hz=30.0"),
        (lambda: TransmitterConfig(interface="pcan"), "interface='pcan'"),  # type: ignore[arg-type]
        (lambda: TransmitterConfig(interface="kvaser"),  # type: ignore[arg-type]
         "interface='kvaser'"),
        (lambda: TransmitterConfig(noise_std_g=-1.0), "noise_std_g=-1.0"),
        (lambda: TransmitterConfig(channel_number=256), "channel_number=256"),
        (lambda: TransmitterConfig(node_id=0), "node_id=0"),
        (lambda: TransmitterConfig(decimals=9), "decimals=9"),
        (lambda: TransmitterConfig(heartbeat_ms=-1), "heartbeat_ms=-1"),
        (lambda: TransmitterConfig(eds="/nonexistent.eds"),  # type: ignore[arg-type]
         "/nonexistent.eds"),
    ],
)
def test_bad_settings_raise_clear_errors(make: object, needle: str) -> None:
    with pytest.raises(ScaleConfigError) as info:
        make()  # type: ignore[operator]
    assert needle in str(info.value)
    assert isinstance(info.value, ScaleError)
    assert isinstance(info.value, ValueError)


def test_without_a_bus_readings_are_still_measured() -> None:
    with EmulatedTransmitter(TransmitterConfig.exact(interface=None)) as tx:
        _ticks(tx, 2, 5.0)
        assert tx.reading is not None
        assert tx.reading.net_g == pytest.approx(5.0)
        assert tx.frames_sent == 0
        assert resources.open_resources() == []


def test_the_driver_config_is_derived_from_the_transmitter(channel: str) -> None:
    from drivers.scale.driver import ScaleDriver

    cfg = TransmitterConfig.exact(node_id=9, can_channel=channel, rate_hz=25.0)
    drv = cfg.driver_config(stale_periods=5)
    assert (drv.interface, drv.channel, drv.profile.node_id, drv.period_s,
            drv.stale_periods) == ("virtual", channel, 9, 0.04, 5)
    got: list[WeightReading] = []
    driver = ScaleDriver(drv, on_reading=got.append, receive_thread=False)
    with EmulatedTransmitter(cfg) as tx:
        with tx.background_service():  # the driver's SDO configuration blocks
            driver.connect()
        with driver:
            tx.add_sample(3.0)
            tx.tick(0.0)  # serves the driver's NMT start, then sends
            assert driver.poll() == 1
    assert got[0].grams == pytest.approx(3.0)
    with pytest.raises(ScaleConfigError, match="interface=None"):
        TransmitterConfig(interface=None).driver_config()


_FOREIGN = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8)


def test_a_flood_cannot_hold_up_a_tick(channel: str, bus: can.BusABC,
                                       caplog: pytest.LogCaptureFixture) -> None:
    """Issue 12: a tick serves at most ``serve_max_frames`` waiting frames, so under any
    bus load every period still sends its frame; a command behind the flood is served at
    a later tick, in order; one warning per flood."""
    with _tx(channel, autostart=True, serve_max_frames=100) as tx:
        _ticks(tx, 12, 5.0)  # stable, so that a tare is obeyed
        for _ in range(250):
            bus.send(_FOREIGN)
        _send(bus, RPDO1, bytes([0, Command.SET_TARE]))
        sent = tx.frames_sent
        with caplog.at_level(logging.WARNING, logger="drivers.scale.emulator"):
            for k in range(3):
                tx.add_sample(5.0)
                tx.tick(1.0 + k * tx.period_s)
                assert tx.frames_sent == sent + k + 1  # one frame per period, flood or not
                assert tx.frames_served == min(100 * (k + 1), 251)
                assert tx.commands == ([Command.SET_TARE] if k == 2 else [])
        assert tx.reading is not None
        assert tx.reading.tare_active
    assert sum("serve_max_frames = 100" in r.getMessage() for r in caplog.records) == 1
    with pytest.raises(ScaleConfigError, match="serve_max_frames=0"):
        TransmitterConfig(serve_max_frames=0)


def test_in_real_time_the_period_is_kept_while_a_backlog_is_served(channel: str,
                                                                   bus: can.BusABC) -> None:
    """The real-time loop serves frames one at a time between its deadlines: weight
    frames go out while thousands of foreign frames still wait (a tick used to drain the
    whole bus first)."""
    backlog = 20_000
    served_at_send: list[int] = []
    done = threading.Event()
    cfg = TransmitterConfig.exact(can_channel=channel, autostart=True, rate_hz=100.0)
    tx = EmulatedTransmitter(cfg)
    with tx:
        for _ in range(backlog):  # waiting before the loop starts
            bus.send(_FOREIGN)
        send = tx._send

        def spy(msg: can.Message) -> None:
            if msg.arbitration_id == TPDO1:
                served_at_send.append(tx.frames_served)
                if tx.frames_served >= backlog:
                    done.set()
            send(msg)

        tx._send = spy  # type: ignore[method-assign]
        tx.real_time = True
        tx.open()  # starts the real-time loop on the waiting backlog
        assert done.wait(30.0), f"served {tx.frames_served} of {backlog}"
    assert any(n < backlog for n in served_at_send), served_at_send


def test_in_real_time_sdo_and_heartbeat_are_served_by_the_loop(
        channel: str, bus: can.BusABC, sdo: canopen.RemoteNode) -> None:
    cfg = TransmitterConfig.exact(can_channel=channel, rate_hz=50.0)
    with EmulatedTransmitter(cfg, real_time=True) as tx:
        sdo.sdo[0x1017].raw = 20
        assert sdo.sdo[0x1000].raw == 0x00040191
        state = sdo.nmt.wait_for_heartbeat(timeout=5.0)
        assert state == "PRE-OPERATIONAL"
        assert tx.nmt_state == NmtState.PRE_OPERATIONAL
