"""Issue 14's "what it must show" for the scale, as contract tests: each runs against the
bare CANopen node serving the EDS (:class:`scale_device.BareTransmitter`) AND the
project's emulated transmitter (:class:`drivers.scale.emulator.EmulatedTransmitter`, ticked
on a simulated time line), with a polled driver as the simulated cell runs it.

On the code before issue 14 each fails: the driver read the PC6D's zero byte as a
sequence counter (every frame after the first a ``counter_gap``), decoded a fixed
``<iHBB`` (no REAL32), left a rebooted node pre-operational (``stale`` forever) and took
the tare bit still set from the first tare as the second's confirmation (net 100 g).
"""

from __future__ import annotations

import itertools
import time
from typing import Any, Protocol

import pytest
from scale_device import BareTransmitter

from drivers.errors import TareRefused
from drivers.link.messages import ScaleState, WeightReading
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig

_channels = itertools.count()
PERIOD = 0.02
#: Wall-clock bound of a loop that waits for the driver's helper thread (the reboot).
_DEADLINE_S = 10.0


class Device(Protocol):
    """What a contract test does to the transmitter."""

    driver: ScaleDriver
    readings: list[WeightReading]

    def step(self, grams: float | None = None) -> bool:
        """One frame period: serve what it received, send a frame of ``grams`` (the load
        stays otherwise) when operational; the driver polls. True if a frame went out."""
        ...

    def drop_commands(self) -> None: ...

    def reboot(self) -> None: ...

    def close(self) -> None: ...


class Bare:
    def __init__(self, channel: str, **config: Any) -> None:
        self.dev = BareTransmitter(channel)
        self.readings: list[WeightReading] = []
        self.driver = ScaleDriver(
            ScaleConfig(interface="virtual", channel=channel, period_s=PERIOD, **config),
            on_reading=self.readings.append, receive_thread=False)
        with self.dev.background():
            self.driver.connect()

    def step(self, grams: float | None = None) -> bool:
        if grams is not None:
            self.dev.load_g = grams
        self.dev.serve()
        sent = bool(self.dev.send_weight())
        self.driver.poll()
        return sent

    def drop_commands(self) -> None:
        self.dev.drop_commands = True

    def reboot(self) -> None:
        self.dev.boot()

    def close(self) -> None:
        self.driver.close()
        self.dev.__exit__()


class Emulated:
    def __init__(self, channel: str, **config: Any) -> None:
        self.dev = EmulatedTransmitter(TransmitterConfig.exact(
            can_channel=channel, rate_hz=1.0 / PERIOD, tare_on_open=False), real_time=False)
        self.dev.open()
        self.t_s = 0.0
        self.readings: list[WeightReading] = []
        self.driver = ScaleDriver(self.dev.config.driver_config(**config),
                                  on_reading=self.readings.append, receive_thread=False)
        with self.dev.background_service():
            self.driver.connect()

    def step(self, grams: float | None = None) -> bool:
        if grams is not None:
            self.dev.set_load(grams, stable=True)
        before = self.dev.frames_sent
        self.t_s += PERIOD
        self.dev.tick(self.t_s)
        self.driver.poll()
        return self.dev.frames_sent > before

    def drop_commands(self) -> None:
        self.dev.drop_commands = True

    def reboot(self) -> None:
        self.dev.reboot()

    def close(self) -> None:
        self.driver.close()
        self.dev.close()


@pytest.fixture(params=[Bare, Emulated], ids=["bare-canopen-node", "emulator"])
def device(request: pytest.FixtureRequest) -> type[Bare] | type[Emulated]:
    kind: type[Bare] | type[Emulated] = request.param
    return kind


def _open(kind: type[Device], **config: Any) -> Device:
    return kind(f"scale-contract-{next(_channels)}", **config)


def _settle(d: Device, grams: float, net_g: float | None = None) -> WeightReading:
    """Frames of a load of ``grams`` until a reading is ok at it (or at ``net_g``)."""
    want = grams if net_g is None else net_g
    for _ in range(50):
        d.step(grams)
        if d.readings and d.readings[-1].state == ScaleState.OK and \
                d.readings[-1].grams == pytest.approx(want, abs=0.01):
            return d.readings[-1]
    raise AssertionError(f"never ok at {want} g: {d.readings[-1:]}")


def test_a_real_layout_tpdo_without_a_counter_reads_ok(device: type[Device]) -> None:
    d = _open(device)
    try:
        _settle(d, 123.45)
        n = len(d.readings)
        for _ in range(10):
            assert d.step(123.45)
        fresh = d.readings[n:]
        assert len(fresh) == 10
        assert {r.state for r in fresh} == {ScaleState.OK}
        assert {r.source_seq for r in fresh} == {-1}
        assert [r.grams for r in fresh] == [pytest.approx(123.45)] * 10
    finally:
        d.close()


def test_a_real32_mapping_reads_the_right_grams(device: type[Device]) -> None:
    d = _open(device, weight="real32")
    try:
        assert d.driver.layout is not None
        assert d.driver.layout.real32
        assert _settle(d, 123.25).grams == pytest.approx(123.25, abs=1e-4)
        assert _settle(d, 0.5).grams == pytest.approx(0.5, abs=1e-4)
    finally:
        d.close()


def test_a_reboot_mid_session_resumes_with_a_state_change_and_nothing_lost_or_invented(
        device: type[Device]) -> None:
    d = _open(device, weight="real32")  # not the power-on mapping: configured again
    try:
        _settle(d, 10.0)
        start = len(d.readings)
        sent = sum(d.step(20.0) for _ in range(3))
        tare_seq = d.driver.tare_seq
        d.reboot()
        deadline = time.monotonic() + _DEADLINE_S
        resumed = 0
        while resumed < 3:  # the driver configures it again from a helper thread
            assert time.monotonic() < deadline, f"never resumed: {d.readings[-3:]}"
            if d.step(30.0):
                sent += 1
                resumed += 1
        after = d.readings[start:]
        usable = [r for r in after if r.usable]
        assert len(usable) == sent  # every frame one measurement: none lost, none invented
        assert [r.grams for r in usable] == [pytest.approx(20.0)] * 3 + \
            [pytest.approx(30.0)] * 3
        changes = [r for r in after if r.state == ScaleState.NOT_OPERATIONAL]
        assert changes
        assert "booted" in changes[0].detail
        assert changes[0].tare_seq == tare_seq + 1
        assert usable[-1].tare_seq == tare_seq + 1
        assert d.driver.boots == 1
    finally:
        d.close()


def test_the_dropped_second_tare_is_refused(device: type[Device]) -> None:
    """Tare at 200 g, load 300 g, the transmitter drops the second tare: refused, not
    "confirmed" by the first tare's bit (net 100 g). The command frame (RPDO1) is the one
    a device can lose without a word (an SDO write is answered)."""
    d = _open(device, sdo_tare=False)
    try:
        _settle(d, 200.0)
        pending = d.driver.begin_tare()
        for _ in range(10):
            d.step()
            if (first := pending.confirmation()) is not None:
                break
        else:
            raise AssertionError(f"first tare not confirmed: {d.readings[-1]}")
        assert first.grams == pytest.approx(0.0, abs=0.01)
        _settle(d, 300.0, net_g=100.0)
        d.drop_commands()
        second = d.driver.begin_tare()
        for _ in range(20):
            d.step()
            assert second.confirmation() is None
        last = d.readings[-1]
        assert last.tared  # still the first tare's bit
        assert last.grams == pytest.approx(100.0, abs=0.01)
        with pytest.raises(TareRefused, match="no new tare acknowledge"):
            raise second.timed_out(20 * PERIOD)
    finally:
        d.close()
