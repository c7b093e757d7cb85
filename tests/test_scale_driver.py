"""The CAN scale driver on python-can's virtual bus against the emulated transmitter
(the driver's CANopen behaviour against a bare canopen node: test_scale_canopen.py)."""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from drivers.errors import ScaleError, TareRefused
from drivers.link import keys
from drivers.link.messages import (
    ScaleState,
    TareReply,
    TareRequest,
    WeightReading,
    decode,
    encode,
)
from drivers.link.session import (
    MULTICAST_SCOUTING,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
)
from drivers.resources import opened
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.node import ScaleNode
from drivers.scale.profile import ScaleProfile

_channels = itertools.count()
PERIOD = 0.01


def _weight(driver: ScaleDriver, grams: float, status: int = 0x0010) -> can.Message:
    """A TPDO1 frame of the EDS's default layout (net counts, status, channel, zero)."""
    layout = driver.layout
    assert layout is not None
    return can.Message(arbitration_id=layout.weight_cob_id, is_extended_id=False,
                       data=layout.weight.encode(round(grams * layout.divisor), status, 0, 0))


def _transmitter(channel: str, **overrides: Any) -> EmulatedTransmitter:
    """The emulated transmitter in real time, without noise: frames carry the load."""
    return EmulatedTransmitter(
        TransmitterConfig.exact(can_channel=channel, rate_hz=1.0 / PERIOD, **overrides),
        real_time=True)


@pytest.fixture
def channel() -> str:
    return f"scale-test-{next(_channels)}"


@pytest.fixture
def device(channel: str) -> Iterator[EmulatedTransmitter]:
    with _transmitter(channel) as d:
        yield d


@pytest.fixture
def readings() -> queue.Queue[WeightReading]:
    return queue.Queue()


@pytest.fixture
def scale(channel: str, device: EmulatedTransmitter,
          readings: queue.Queue[WeightReading]) -> Iterator[ScaleDriver]:
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD,
                      confirm_timeout_s=1.0)
    with ScaleDriver(cfg, on_reading=readings.put) as s:
        yield s


def _wait_state(scale: ScaleDriver, state: ScaleState, timeout_s: float = 2.0) -> WeightReading:
    r = scale.wait_reading(lambda r: r.state == state, timeout_s)
    assert r is not None, f"no {state} reading within {timeout_s} s; last {scale.latest()}"
    return r


def test_nmt_start_then_ok_readings_with_grams(device: EmulatedTransmitter,
                                               scale: ScaleDriver) -> None:
    device.set_load(123.45)
    r = scale.wait_reading(lambda r: r.grams == pytest.approx(123.45), 2.0)
    assert r is not None
    assert r.state == ScaleState.OK
    assert r.stable
    assert r.source_seq == -1  # the PC6D's layout: no frame counter


def test_unstable_load_is_its_own_state(device: EmulatedTransmitter, scale: ScaleDriver) -> None:
    device.set_load(10.0, stable=False)
    assert not _wait_state(scale, ScaleState.UNSTABLE).stable


@pytest.mark.parametrize(("attr", "state"), [("overload", ScaleState.OVERLOAD),
                                             ("underload", ScaleState.UNDERLOAD),
                                             ("invalid", ScaleState.INVALID)])
def test_fault_bits_are_states(device: EmulatedTransmitter, scale: ScaleDriver, attr: str,
                               state: ScaleState) -> None:
    _wait_state(scale, ScaleState.OK)
    setattr(device, attr, True)
    r = _wait_state(scale, state)
    assert getattr(r, attr)
    assert not r.usable


def test_silence_is_stale_after_three_periods(device: EmulatedTransmitter,
                                              scale: ScaleDriver) -> None:
    device.set_load(50.0)
    _wait_state(scale, ScaleState.OK)
    device.silent = True
    r = _wait_state(scale, ScaleState.STALE)
    assert r.stale
    assert r.grams == pytest.approx(50.0)  # the last value, flagged
    assert r.source_seq == -1
    assert "no weight frame" in r.detail
    device.silent = False
    _wait_state(scale, ScaleState.OK)


def test_lost_frames_are_a_counter_gap(channel: str, device: EmulatedTransmitter) -> None:
    """Only where the lab maps the (optional) frame counter."""
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD,
                      frame_counter=True)
    with ScaleDriver(cfg) as scale:
        _wait_state(scale, ScaleState.OK)
        device.skip_next = 3
        r = _wait_state(scale, ScaleState.COUNTER_GAP)
        assert "3 frame(s) lost" in r.detail


def test_tare_zero_and_clear_are_confirmed(device: EmulatedTransmitter, scale: ScaleDriver) -> None:
    device.set_load(200.0)
    _wait_state(scale, ScaleState.OK)
    r = scale.tare()
    assert r.tared
    assert r.grams == pytest.approx(0.0)
    device.set_load(250.0)
    assert scale.wait_reading(lambda r: r.grams == pytest.approx(50.0), 2.0) is not None
    r = scale.clear_tare()
    assert not r.tared
    device.set_load(3.0)
    scale.wait_reading(lambda r: r.grams == pytest.approx(3.0), 2.0)
    scale.zero()
    assert scale.wait_reading(lambda r: r.grams == pytest.approx(0.0), 2.0) is not None


def test_every_tare_change_moves_the_tare_identity(device: EmulatedTransmitter,
                                                   scale: ScaleDriver) -> None:
    """The driver's own tare, a button on the device, changes it made while it sent
    nothing (a skip of its counter) and a reboot: each moves ``tare_seq`` on."""
    device.set_load(200.0)
    _wait_state(scale, ScaleState.OK)
    t0 = scale.latest().tare_seq  # type: ignore[union-attr]
    assert scale.tare().tare_seq == t0 + 1
    assert device.set_tare()  # the device's own button: no command frame on the bus
    assert scale.wait_reading(lambda r: r.tare_seq == t0 + 2, 2.0) is not None
    device.streaming = False
    assert device.set_zero()  # acknowledged by no frame
    assert device.clear_tare()
    device.streaming = True
    assert device.clear_tare()
    assert scale.wait_reading(lambda r: r.tare_seq == t0 + 5, 2.0) is not None
    device.restart()  # the tare is lost with a reboot; the driver starts it again
    assert scale.wait_reading(lambda r: r.tare_seq == t0 + 6 and r.usable, 2.0) is not None
    assert scale.tare().tare_seq == t0 + 7


def test_tare_is_refused_while_unstable(device: EmulatedTransmitter, scale: ScaleDriver) -> None:
    device.set_load(80.0, stable=False)
    _wait_state(scale, ScaleState.UNSTABLE)
    with pytest.raises(TareRefused, match="unstable"):
        scale.tare()
    assert device.commands == []  # refused before anything went on the bus


def test_tare_without_confirmation_is_refused(device: EmulatedTransmitter,
                                              scale: ScaleDriver) -> None:
    _wait_state(scale, ScaleState.OK)
    device.invalid = False
    device.stable = True
    # the transmitter turns unstable after the driver checked: it refuses, no bit follows
    real = device._handle

    def refuse(msg: can.Message) -> None:
        device.stable = False
        real(msg)

    device._handle = refuse  # type: ignore[method-assign]
    with pytest.raises(TareRefused, match=r"SET_TARE (refused by the scale|not confirmed)"):
        scale.tare(timeout_s=0.2)


def test_bus_error_is_a_state(channel: str) -> None:
    class FailingBus(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="failing")
            self.failures = 0

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            self.failures += 1
            raise can.CanOperationError("bus off")

    bus = FailingBus()
    try:
        with ScaleDriver(ScaleConfig(period_s=PERIOD, configure=False), bus=bus) as s:
            r = _wait_state(s, ScaleState.BUS_ERROR)
            assert "bus off" in r.detail
    finally:
        bus.shutdown()


def test_malformed_frame_on_the_weight_id_is_invalid(
        channel: str, scale: ScaleDriver, readings: queue.Queue[WeightReading]) -> None:
    with can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x01\x02"))
        # Every reading, not the first after a wait: the frame may be handled before it.
        deadline = time.monotonic() + 2.0
        r = readings.get(timeout=2.0)
        while r.state != ScaleState.INVALID and time.monotonic() < deadline:
            r = readings.get(timeout=2.0)
    assert r.state == ScaleState.INVALID
    assert "of 2 bytes 0102, the mapping has 8" in r.detail


def test_poll_stops_after_the_weight_frames_asked_for(channel: str) -> None:
    """``poll(max_frames=n)`` handles exactly n waiting weight frames, leaving the rest
    for the next poll; ``poll()`` drains the bus."""
    got: list[WeightReading] = []
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD, configure=False)
    with ScaleDriver(cfg, on_reading=got.append, receive_thread=False) as driver, \
            can.Bus(interface="virtual", channel=channel) as tx:
        for seq in range(5):
            tx.send(_weight(driver, 10.0 * seq))
        assert driver.poll(max_frames=2) == 2
        assert [r.grams for r in got] == [0.0, 10.0]
        assert driver.poll(max_frames=0) == 0
        assert driver.poll() == 3
        assert [r.grams for r in got] == [0.0, 10.0, 20.0, 30.0, 40.0]
        assert driver.poll() == 0


def test_config_passes_only_what_is_set_to_python_can() -> None:
    assert ScaleConfig().can_kwargs() == {}  # python-can's config files / env decide
    assert ScaleConfig(interface="socketcan", channel="can0", bitrate=500_000).can_kwargs() == {
        "interface": "socketcan", "channel": "can0", "bitrate": 500_000}
    with pytest.raises(ScaleError, match="cannot open CAN bus"):
        ScaleDriver(ScaleConfig(interface="no-such-interface")).connect()


def test_env_vars_choose_the_bus(monkeypatch: pytest.MonkeyPatch, channel: str) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    with _transmitter(channel) as dev, \
            ScaleDriver(ScaleConfig(period_s=PERIOD)) as s:
        dev.set_load(7.0)
        assert s.wait_reading(lambda r: r.grams == pytest.approx(7.0), 2.0) is not None


def test_other_node_id_and_decimals(channel: str) -> None:
    """Node 7, one decimal: the device's 0x2107 read back by SDO scales the counts."""
    prof = ScaleProfile(node_id=7)
    with _transmitter(channel, node_id=7, decimals=1) as dev, \
            ScaleDriver(ScaleConfig(interface="virtual", channel=channel, profile=prof,
                                    period_s=PERIOD)) as s:
        assert s.layout is not None
        assert s.layout.divisor == 10.0
        assert s.layout.weight_cob_id == 0x187
        dev.set_load(12.3)
        assert s.wait_reading(lambda r: r.grams == pytest.approx(12.3), 2.0) is not None


def test_node_publishes_readings_and_serves_tare(channel: str,
                                                 device: EmulatedTransmitter) -> None:
    """A reading crosses from the scale node's session to another over loopback TCP (the
    cross-process path: no CAN bus between processes, no multicast)."""
    port = free_port()
    got: queue.Queue[WeightReading] = queue.Queue()
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD)
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell="sc",
                     node="scale") as s_node, LinkSession(
        SessionConfig(listen=(loopback_endpoint(free_port()),),
                      connect=(loopback_endpoint(port),)), cell="sc", node="client"
    ) as client:
        client.subscribe(keys.scale_weight("sc"),
                         lambda smp: got.put(decode(smp.payload.to_bytes(), WeightReading)))
        with ScaleNode(cfg, s_node, "sc"):
            device.set_load(42.0)
            while True:
                r = got.get(timeout=5.0)
                if r.state == ScaleState.OK and r.grams == pytest.approx(42.0):
                    break
            reply = decode(client.query(keys.scale_tare("sc"), encode(TareRequest("tare")),
                                        timeout_s=5.0), TareReply)
            assert reply.ok, reply.detail
            device.set_load(42.0, stable=False)
            while got.get(timeout=5.0).state != ScaleState.UNSTABLE:
                pass
            reply = decode(client.query(keys.scale_tare("sc"), encode(TareRequest("zero")),
                                        timeout_s=5.0), TareReply)
            assert not reply.ok
            assert "unstable" in reply.detail
    sessions = {r.description: r.settings for r in opened("zenoh-session")[-2:]}
    assert sessions["sc/client"]["connect/endpoints"] == [loopback_endpoint(port)]
    assert sessions["sc/scale"]["listen/endpoints"] == [loopback_endpoint(port)]
    assert not any(st[MULTICAST_SCOUTING] for st in sessions.values())


@pytest.mark.socketcan
def test_real_socketcan_round_trip() -> None:
    """Opt-in (--socketcan): a vcan/can interface in BAXTER_POUR_CAN_CHANNEL (default vcan0),
    the emulated transmitter and the driver on two socketcan buses of it."""
    import os

    chan = os.environ.get("BAXTER_POUR_CAN_CHANNEL", "vcan0")
    with _transmitter(chan, interface="socketcan") as dev, \
            ScaleDriver(ScaleConfig(interface="socketcan", channel=chan,
                                    period_s=PERIOD)) as s:
        dev.set_load(99.0)
        assert s.wait_reading(lambda r: r.grams == pytest.approx(99.0), 2.0) is not None
        assert s.tare().tared


def test_a_fault_is_one_log_line_with_its_reason(device: EmulatedTransmitter,
                                                 scale: ScaleDriver,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    device.set_load(50.0)
    _wait_state(scale, ScaleState.OK)
    with caplog.at_level(logging.INFO, logger="drivers.scale.driver"):
        device.silent = True
        _wait_state(scale, ScaleState.STALE)
        # several STALE readings (one a period) while silent...
        assert scale.wait_reading(lambda r: r.state == ScaleState.STALE, 2.0) is not None
        device.silent = False
        _wait_state(scale, ScaleState.OK)
    stale = [r for r in caplog.records if "fault: stale" in r.getMessage()]
    assert len(stale) == 1  # ...but one line
    assert stale[0].levelno == logging.WARNING
    assert "no weight frame for" in stale[0].getMessage()
    back = [r for r in caplog.records if r.getMessage().endswith("ok (was stale)")]
    assert len(back) == 1
    assert back[0].levelno == logging.INFO


_FOREIGN = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8)


def test_poll_drains_the_weight_frames_behind_foreign_ones(channel: str) -> None:
    """Issue 12: a foreign frame first on the bus used to end the poll (a bus filter makes
    python-can's ``recv(timeout=0)`` answer None); every waiting frame is received."""
    got: list[WeightReading] = []
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD, configure=False)
    with ScaleDriver(cfg, on_reading=got.append, receive_thread=False) as driver, \
            can.Bus(interface="virtual", channel=channel) as tx:
        for seq in range(5):
            for _ in range(400):  # 2000 foreign frames, the weight frames between them
                tx.send(_FOREIGN)
            tx.send(_weight(driver, 10.0 * seq))
        tx.send(_FOREIGN)
        assert driver.poll() == 5
        assert [r.grams for r in got] == [0.0, 10.0, 20.0, 30.0, 40.0]
        assert {r.state for r in got} == {ScaleState.OK.value}
        assert driver.foreign_frames == 2001
        # With the number of weight frames given, it stops right after the last of them.
        for _ in range(5, 7):
            tx.send(_FOREIGN)
            tx.send(_weight(driver, 1.0))
        assert driver.poll(max_frames=2) == 2
        assert driver.foreign_frames == 2003


def test_a_poll_is_bounded_under_a_flood(channel: str,
                                         caplog: pytest.LogCaptureFixture) -> None:
    """At most ``poll_max_frames`` frames per poll (so a flood cannot keep it from
    returning), the rest at the next polls; one warning per flood, one line when drained."""
    got: list[WeightReading] = []
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD,
                      poll_max_frames=100, configure=False)
    with ScaleDriver(cfg, on_reading=got.append, receive_thread=False) as driver, \
            can.Bus(interface="virtual", channel=channel) as tx:
        for _ in range(250):
            tx.send(_FOREIGN)
        tx.send(_weight(driver, 7.0))
        with caplog.at_level(logging.INFO, logger="drivers.scale.driver"):
            assert [driver.poll(), driver.poll(), driver.poll(), driver.poll()] == [0, 0, 1, 0]
        assert driver.foreign_frames == 250
        assert got[0].grams == pytest.approx(7.0)
    lines = [r for r in caplog.records if "poll_max_frames = 100" in r.getMessage()]
    assert len(lines) == 1
    assert lines[0].levelno == logging.WARNING
    assert sum("drained again" in r.getMessage() for r in caplog.records) == 1
    with pytest.raises(ScaleError, match="poll_max_frames=0"):
        ScaleConfig(poll_max_frames=0)


def test_a_tare_begun_on_a_stepped_transmitter_is_confirmed_without_waiting(
        channel: str) -> None:
    """``begin_tare`` sends the command at once and ``confirmation()`` never blocks: an
    owner that steps the transmitter itself (a simulated clock) runs it until the tare is
    confirmed, with no helper thread and the same number of frame periods every time."""
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD)

    def periods_to_confirm() -> tuple[int, WeightReading]:
        device = EmulatedTransmitter(
            TransmitterConfig.exact(can_channel=channel, rate_hz=1.0 / PERIOD),
            real_time=False)
        driver = ScaleDriver(cfg, receive_thread=False)
        with device:
            with device.background_service():
                driver.connect()
            with driver:
                device.set_load(250.0)
                t = 0.0
                for _ in range(int(device.config.stable_window_s / PERIOD) + 2):
                    t += PERIOD
                    device.tick(t)
                    driver.poll()
                threads = threading.active_count()
                pending = driver.begin_tare()
                assert device.commands == []  # sent, not yet served: the device runs on ticks
                n = 0
                while (reading := pending.confirmation()) is None:
                    assert n < 20, f"tare not confirmed after {n} periods: {driver.latest()}"
                    t += PERIOD
                    device.tick(t)
                    driver.poll()
                    n += 1
                assert threading.active_count() == threads
                return n, reading

    n1, r1 = periods_to_confirm()
    n2, r2 = periods_to_confirm()
    assert n1 == n2 >= 1
    assert r1.tared
    assert r1.grams == pytest.approx(0.0)
    assert r1.tare_seq == r2.tare_seq >= 1


def test_a_begun_tare_is_refused_at_once_while_unstable_and_names_why(channel: str) -> None:
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD)
    device = EmulatedTransmitter(
        TransmitterConfig.exact(can_channel=channel, rate_hz=1.0 / PERIOD), real_time=False)
    driver = ScaleDriver(cfg, receive_thread=False)
    with device:
        with device.background_service():
            driver.connect()
        with driver:
            device.set_load(300.0, stable=False)  # moving
            device.tick(PERIOD)
            driver.poll()
            with pytest.raises(TareRefused, match="SET_TARE refused: scale is unstable"):
                driver.begin_tare()
            assert device.commands == []  # refused before anything went on the bus


def test_readings_are_stamped_by_the_given_clock(channel: str) -> None:
    """``stamp_ns``: the readings' stamps come from the owner's clock (a simulated cell's
    time line), not the wall clock."""
    got: list[WeightReading] = []
    ticks = iter(range(1_000, 10_000, 10))
    cfg = ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD, configure=False)
    with ScaleDriver(cfg, on_reading=got.append, receive_thread=False,
                     stamp_ns=lambda: next(ticks)) as driver, \
            can.Bus(interface="virtual", channel=channel) as tx:
        start = next(ticks)  # (the heartbeat tracker's own clock read at connect)
        for _ in range(3):
            tx.send(_weight(driver, 5.0))
        assert driver.poll() == 3
    assert [r.stamp_ns for r in got] == [start + 10, start + 20, start + 30]
