"""The scale driver on canopen against a bare CANopen transmitter serving the EDS.

Configuration and read-back, NMT, heartbeat, EMCY, the optional frame counter and the
tare, each against :class:`scale_device.BareTransmitter` (canopen's local node serving the
emulated transmitter's EDS, frames sent when the test says), polled on an injected clock
unless the behaviour is the receive thread's. Issue 14's "what it must show" against this
node and the emulator: test_scale_contract.py.
"""

from __future__ import annotations

import itertools
import logging
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from scale_device import BareTransmitter

from drivers.errors import ScaleConfigError, TareRefused
from drivers.link.messages import ScaleState, WeightReading
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.eds import PC6D_EDS, TRANSMITTER_EDS
from drivers.scale.profile import ScaleCommand

_channels = itertools.count()
PERIOD = 0.01


class Clock:
    """The driver's stamps (ns) on a time line the test moves."""

    def __init__(self) -> None:
        self.t_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, s: float) -> None:
        self.t_ns += round(s * 1e9)


@pytest.fixture
def channel() -> str:
    return f"scale-canopen-{next(_channels)}"


@pytest.fixture
def dev(channel: str) -> Iterator[BareTransmitter]:
    with BareTransmitter(channel) as d:
        yield d


@pytest.fixture
def clock() -> Clock:
    return Clock()


class Polled:
    """A polled driver and the readings it made."""

    def __init__(self, dev: BareTransmitter, channel: str, clock: Clock,
                 **config: Any) -> None:
        self.dev = dev
        self.readings: list[WeightReading] = []
        self.driver = ScaleDriver(
            ScaleConfig(interface="virtual", channel=channel, **{"period_s": PERIOD, **config}),
            on_reading=self.readings.append, receive_thread=False, stamp_ns=clock)
        with dev.background():
            self.driver.connect()
        dev.serve()  # the NMT start

    def frame(self, grams: float | None = None) -> WeightReading:
        """The device sends one frame (of ``grams``), the driver polls: its reading."""
        if grams is not None:
            self.dev.load_g = grams
        self.dev.serve()
        assert self.dev.send_weight(), "the device is not operational"
        assert self.driver.poll() == 1
        return self.readings[-1]

    def close(self) -> None:
        self.driver.close()


@pytest.fixture
def polled(dev: BareTransmitter, channel: str, clock: Clock) -> Iterator[Polled]:
    p = Polled(dev, channel, clock)
    yield p
    p.close()


# -- the receive thread (the robot cell's mode) -------------------------------------
def test_a_reboot_under_the_receive_thread_resumes_with_nothing_lost_or_invented(
        dev: BareTransmitter, channel: str) -> None:
    got: list[WeightReading] = []
    driver = ScaleDriver(ScaleConfig(interface="virtual", channel=channel, period_s=1.0,
                                     weight="real32"), on_reading=got.append)
    with dev.background():
        driver.connect()
    try:
        with dev.background():
            assert dev.started.wait(5.0)
        sent = []
        for grams in (10.0, 20.0):
            dev.load_g = grams
            sent.append(grams)
            dev.send_weight()
            assert driver.wait_reading(lambda r, g=grams: r.grams == g, 5.0) is not None
        tare_seq = driver.tare_seq
        dev.started.clear()
        with dev.background():
            dev.boot()  # power cycle: defaults again (a counts mapping), pre-operational
            assert dev.started.wait(5.0), "the driver did not start the device again"
        assert dev.node.sdo[0x1A00][1].raw == 0x64030020  # configured again before start
        for grams in (30.0, 40.0):
            dev.load_g = grams
            sent.append(grams)
            dev.send_weight()
            assert driver.wait_reading(lambda r, g=grams: r.grams == g, 5.0) is not None
    finally:
        driver.close()
    assert [r.grams for r in got if r.usable] == sent  # none lost, none invented
    states = [r.state for r in got]
    assert ScaleState.NOT_OPERATIONAL in states
    reboot = got[states.index(ScaleState.NOT_OPERATIONAL)]
    assert "booted" in reboot.detail
    assert not reboot.usable
    assert reboot.tare_seq == tare_seq + 1  # the tare is lost: a new tare identity
    assert driver.boots == 1


def test_the_dropped_second_tare_is_refused_by_tare_too(dev: BareTransmitter,
                                                        channel: str) -> None:
    """The same through :meth:`ScaleDriver.tare` (receive thread, device streaming)."""
    driver = ScaleDriver(ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD,
                                     confirm_timeout_s=0.3))
    with dev.background():
        driver.connect()
    try:
        dev.load_g = 200.0
        with dev.streaming(PERIOD):
            assert driver.wait_reading(lambda r: r.state == ScaleState.OK, 5.0) is not None
            assert driver.tare().grams == 0.0
            dev.load_g = 300.0
            assert driver.wait_reading(lambda r: r.grams == 100.0, 5.0) is not None
            dev.drop_commands = True
            with pytest.raises(TareRefused, match="SET_TARE not confirmed"):
                driver.tare()
    finally:
        driver.close()


# -- configuration --------------------------------------------------------------------
def test_connect_configures_by_sdo_and_reads_back(dev: BareTransmitter, channel: str,
                                                  clock: Clock) -> None:
    p = Polled(dev, channel, clock, decimals=1, heartbeat_ms=100, period_s=0.02)
    try:
        assert dev.node.sdo[0x1800][5].raw == 20  # event timer = the period
        assert dev.node.sdo[0x1017].raw == 100
        assert dev.decimals == 1
        assert dev.nmt_state == "OPERATIONAL"
        assert p.frame(12.3).grams == pytest.approx(12.3)
        assert struct.unpack_from("<i", dev.send_weight())[0] == 123  # one decimal
    finally:
        p.close()


def test_a_value_the_device_does_not_report_back_is_a_typed_error(
        dev: BareTransmitter, channel: str, clock: Clock) -> None:
    def heartbeat_stays_off(index: int, subindex: int, od: Any) -> int | None:
        return 0 if index == 0x1017 else None

    dev.node.add_read_callback(heartbeat_stays_off)
    with pytest.raises(ScaleConfigError,
                       match=r"heartbeat time \(ms\) 0x1017sub0: wanted 100, read 0"):
        Polled(dev, channel, clock, heartbeat_ms=100)


def test_a_mapping_the_eds_cannot_hold_is_refused_before_the_bus(channel: str) -> None:
    cfg = ScaleConfig(interface="virtual", channel=channel, eds=PC6D_EDS, frame_counter=True)
    with pytest.raises(ScaleConfigError, match="frame counter 0x2106sub0 is not in the EDS"):
        ScaleDriver(cfg, receive_thread=False).connect()


@pytest.mark.parametrize(("field", "value"), [
    ("weight", "float"), ("decimals", 12), ("sync_every", 241), ("heartbeat_ms", -1),
    ("period_s", 0.0), ("zero_band_g", float("nan")), ("stale_periods", 0)])
def test_config_rejects_out_of_range_settings(field: str, value: object) -> None:
    with pytest.raises(ScaleConfigError, match=field):
        ScaleConfig(**{field: value})  # type: ignore[arg-type]


def test_configure_false_writes_nothing_and_decodes_the_eds_default(
        dev: BareTransmitter, channel: str, clock: Clock) -> None:
    p = Polled(dev, channel, clock, configure=False)
    try:
        assert dev.node.data_store == {}  # not one SDO write
        assert p.frame(1.5).grams == 1.5
    finally:
        p.close()


# -- NMT, heartbeat, EMCY, counter --------------------------------------------------
def test_heartbeat_loss_is_stale_on_the_injected_clock(dev: BareTransmitter, channel: str,
                                                       clock: Clock) -> None:
    p = Polled(dev, channel, clock, heartbeat_ms=100)
    try:
        dev.heartbeat()
        p.frame(5.0)
        clock.advance(0.14)
        assert p.driver.poll() == 0
        assert p.readings[-1].state == ScaleState.OK
        clock.advance(0.02)  # 1.5 heartbeat periods without one
        p.driver.poll()
        stale = p.readings[-1]
        assert stale.state == ScaleState.STALE
        assert "heartbeat lost" in stale.detail
        assert stale.grams == 5.0
        dev.heartbeat()
        assert p.frame(6.0).state == ScaleState.OK
    finally:
        p.close()


def test_a_boot_up_with_configure_off_restarts_at_once(dev: BareTransmitter, channel: str,
                                                       clock: Clock) -> None:
    p = Polled(dev, channel, clock, configure=False)
    try:
        p.frame(7.0)
        dev.boot()
        assert p.driver.poll() == 0
        assert p.readings[-1].state == ScaleState.NOT_OPERATIONAL
        dev.serve()  # the driver's NMT start
        assert dev.nmt_state == "OPERATIONAL"
        assert p.frame(8.0).state == ScaleState.OK
        assert [r.grams for r in p.readings if r.usable] == [7.0, 8.0]
    finally:
        p.close()


def test_a_pre_operational_heartbeat_is_reported_and_the_device_started(
        polled: Polled) -> None:
    dev, driver = polled.dev, polled.driver
    polled.frame(1.0)
    dev.node.nmt.on_command(0, bytes([0x80, dev.node_id]), 0.0)  # someone: pre-op
    dev.heartbeat()
    driver.poll()
    assert polled.readings[-1].state == ScaleState.NOT_OPERATIONAL
    assert "pre_operational" in polled.readings[-1].detail
    dev.serve()
    assert polled.frame(1.0).state == ScaleState.OK


def test_emcy_is_a_device_fault_until_its_reset(polled: Polled,
                                               caplog: pytest.LogCaptureFixture) -> None:
    dev, driver = polled.dev, polled.driver
    polled.frame(2.0)
    caplog.set_level(logging.WARNING, logger="drivers.scale.driver")
    dev.emcy(0xFF01)
    driver.poll()
    fault = polled.readings[-1]
    assert fault.state == ScaleState.DEVICE_FAULT
    assert "EMCY 0xFF01 load cell broken wire" in fault.detail
    assert not fault.usable
    assert "device_fault" in caplog.text
    assert polled.frame(2.0).state == ScaleState.DEVICE_FAULT  # until the reset
    assert driver.fault is not None
    dev.emcy(0x0000, 0)
    driver.poll()
    assert polled.frame(2.0).state == ScaleState.OK
    assert driver.fault is None


def test_the_frame_counter_is_an_optional_feature(dev: BareTransmitter, channel: str,
                                                  clock: Clock) -> None:
    p = Polled(dev, channel, clock, frame_counter=True)
    try:
        assert dev.node.sdo[0x1A00][4].raw == 0x21060008
        assert [p.frame(1.0).source_seq for _ in range(2)] == [0, 1]
        dev.frame_counter += 2  # two frames lost on the bus
        gap = p.frame(1.0)
        assert gap.state == ScaleState.COUNTER_GAP
        assert "2 frame(s) lost" in gap.detail
        assert p.frame(1.0).state == ScaleState.OK
    finally:
        p.close()


# -- tare ------------------------------------------------------------------------------
def _tare(p: Polled) -> WeightReading:
    pending = p.driver.begin_tare()
    for _ in range(5):
        p.frame()
        if (reading := pending.confirmation()) is not None:
            return reading
    raise AssertionError(f"tare not confirmed; last {p.readings[-1]}")


def test_a_tare_is_an_sdo_write_confirmed_by_a_fresh_acknowledged_zero(
        polled: Polled) -> None:
    polled.frame(250.0)
    seq = polled.driver.tare_seq
    reading = _tare(polled)
    assert reading.grams == 0.0
    assert reading.tared
    assert reading.tare_seq == seq + 1
    assert polled.dev.node.data_store[0x2111][0] == bytes([ScaleCommand.SET_TARE])


def test_a_refused_sdo_tare_names_the_abort(polled: Polled) -> None:
    polled.frame(250.0)
    polled.dev.refuse_commands = True
    pending = polled.driver.begin_tare()
    polled.dev.serve()
    polled.driver.poll()
    with pytest.raises(TareRefused, match=r"SDO abort Code 0x08000022"):
        pending.confirmation()


def test_a_tare_by_command_frame_where_sdo_is_off(dev: BareTransmitter, channel: str,
                                                  clock: Clock) -> None:
    p = Polled(dev, channel, clock, sdo_tare=False)
    try:
        p.frame(40.0)
        assert _tare(p).grams == 0.0
        assert 0x2111 not in dev.node.data_store
        assert dev.commands == [ScaleCommand.SET_TARE]
    finally:
        p.close()


def test_an_acknowledged_tare_whose_net_is_not_zero_is_not_confirmed(
        polled: Polled) -> None:
    """The device acknowledges, but the fresh readings are not net zero (it tared
    something else): never confirmed."""
    polled.frame(80.0)
    pending = polled.driver.begin_tare()
    polled.dev.serve()
    polled.dev.tare_g = 50.0  # what it really subtracts
    for _ in range(5):
        polled.frame()
        assert pending.confirmation() is None
    assert polled.readings[-1].grams == pytest.approx(30.0)


def test_a_tare_is_confirmed_by_a_reading_after_its_acknowledge_never_before(
        polled: Polled) -> None:
    """A second tare at the same load: the frame the device sent before it carried out
    the command already reads net 0 with the tare bit set (the first tare's). Taking it,
    with the acknowledge that follows it, as the confirmation would give the trial the
    old tare identity, and its next reading the new one ("re-tared during the trial")."""
    dev, driver = polled.dev, polled.driver
    polled.frame(212.0)
    _tare(polled)
    pending = driver.begin_tare()
    dev.send_weight()  # the frame before the command: net 0, tared (the first tare)
    dev.serve()  # the command carried out: its acknowledge follows that frame
    assert driver.poll() == 1
    assert polled.readings[-1].grams == 0.0
    assert polled.readings[-1].tared
    assert pending.confirmation() is None
    reading = polled.frame()
    assert pending.confirmation() == reading
    assert reading.tare_seq == driver.tare_seq == 2


def _eds_without_tare_acknowledge(tmp_path: Path) -> Path:
    """The transmitter's EDS without TPDO3 (0x1802/0x1A02) and without the SDO tare."""
    text = TRANSMITTER_EDS.read_text()
    kept, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.startswith(("[1802", "[1A02", "[2111"))
        if not skip and line.strip() not in ("5=0x1802", "7=0x1A02", "9=0x2111"):
            kept.append(line)
    path = tmp_path / "no-ack.eds"
    path.write_text("\n".join(kept).replace("SupportedObjects=9\n1=0x1017",
                                            "SupportedObjects=6\n1=0x1017") + "\n")
    return path


def test_without_a_tare_acknowledge_a_second_tare_clears_first_then_sees_the_bit_set(
        channel: str, clock: Clock, tmp_path: Path) -> None:
    eds = _eds_without_tare_acknowledge(tmp_path)
    with BareTransmitter(channel, eds=eds) as dev:
        p = Polled(dev, channel, clock, eds=eds)
        try:
            assert p.driver.layout is not None
            assert p.driver.layout.tare is None
            assert not p.driver.layout.sdo_tare
            p.frame(200.0)
            assert _tare(p).grams == 0.0  # untared before: the bit goes on
            p.frame(300.0)
            assert _tare(p).grams == 0.0
            assert dev.commands == [ScaleCommand.SET_TARE, ScaleCommand.CLEAR_TARE,
                                    ScaleCommand.SET_TARE]
            dev.drop_commands = True  # now the clear is lost: never confirmed
            p.frame(350.0)
            pending = p.driver.begin_tare()
            for _ in range(5):
                p.frame()
                assert pending.confirmation() is None
            assert p.readings[-1].tared
        finally:
            p.close()


def test_a_polled_driver_whose_owner_serves_the_device_reconfigures_within_the_poll(
        dev: BareTransmitter, channel: str, clock: Clock) -> None:
    """The simulated cell's way: ``serve_device`` (the transmitter's background service)
    around the SDO exchanges; a boot-up is answered inside the poll that saw it, so no
    time passes on the owner's clock and the next frame is a measurement again."""
    got: list[WeightReading] = []
    driver = ScaleDriver(ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD,
                                     weight="real32"), on_reading=got.append,
                         receive_thread=False, stamp_ns=clock, serve_device=dev.background)
    with driver:
        dev.serve()
        dev.load_g = 5.5
        dev.send_weight()
        driver.poll()
        dev.boot()
        driver.poll()  # boot-up: configured (REAL32 again) and started, in this poll
        assert got[-1].state == ScaleState.NOT_OPERATIONAL
        assert dev.node.sdo[0x1A00][1].raw == 0x64030020
        dev.serve()
        assert dev.nmt_state == "OPERATIONAL"
        dev.send_weight()
        driver.poll()
    assert [(r.state, r.grams) for r in got if r.usable] == [("ok", 5.5), ("ok", 5.5)]
