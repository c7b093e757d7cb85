"""The one emulated transmitter model (drivers.scale.emulator), on a virtual bus and
ticked by hand (simulated time): each decision a real transmitter makes."""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Iterator
from typing import Any

import can
import pytest

from drivers import resources
from drivers.errors import ScaleConfigError, ScaleError
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.profile import (
    NmtCommand,
    NmtState,
    ScaleCommand,
    WeightFrame,
    decode_heartbeat,
    decode_weight,
    encode_command,
    encode_nmt,
)

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"emulator-test-{next(_channels)}"


@pytest.fixture
def bus(channel: str) -> Iterator[can.BusABC]:
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as b:
        yield b


def _tx(channel: str, **overrides: Any) -> EmulatedTransmitter:
    """A transmitter ticked by hand (``with`` opens and closes it)."""
    return EmulatedTransmitter(TransmitterConfig.exact(can_channel=channel, **overrides))


def _frames(bus: can.BusABC, tx: EmulatedTransmitter) -> list[WeightFrame]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        if msg.arbitration_id == tx.profile.weight_cob_id:
            out.append(decode_weight(msg, tx.profile))
    return out


def _ticks(tx: EmulatedTransmitter, n: int, grams: float | None = None) -> None:
    for k in range(n):
        if grams is not None:
            tx.add_sample(grams)
        tx.tick(k * tx.period_s)


def test_boot_up_then_pre_operational_until_an_nmt_start(channel: str,
                                                        bus: can.BusABC) -> None:
    with _tx(channel) as tx:
        boot = bus.recv(timeout=1.0)
        assert boot is not None
        assert decode_heartbeat(boot, tx.profile) == NmtState.BOOT_UP
        _ticks(tx, 5, 10.0)
        assert _frames(bus, tx) == []  # pre-operational: no PDOs
        assert tx.reading is not None  # the reading is still measured
        bus.send(encode_nmt(NmtCommand.START, profile=tx.profile))
        _ticks(tx, 3, 10.0)
        frames = _frames(bus, tx)
        assert [f.seq for f in frames] == [0, 1, 2]  # the counter starts at 0 after boot
        assert frames[0].cold_start
        assert not frames[1].cold_start
        bus.send(encode_nmt(NmtCommand.STOP, profile=tx.profile))
        _ticks(tx, 3, 10.0)
        assert _frames(bus, tx) == []
        for reboot in (tx.restart,
                       lambda: bus.send(encode_nmt(NmtCommand.RESET_NODE, profile=tx.profile))):
            bus.send(encode_nmt(NmtCommand.START, profile=tx.profile))
            _ticks(tx, 1, 10.0)
            assert tx.streaming
            reboot()
            _ticks(tx, 1, 10.0)  # serves the reset (if it came over the bus)
            msgs = []
            while (msg := bus.recv(timeout=0.0)) is not None:
                msgs.append(msg)
            assert [decode_heartbeat(m, tx.profile) for m in msgs[-1:]] == [NmtState.BOOT_UP]
            assert not tx.streaming


def test_autostart_streams_without_an_nmt_start(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True) as tx:
        _ticks(tx, 2, 1.0)
        assert len(_frames(bus, tx)) == 2


def test_at_zero_is_judged_on_the_gross_weight(channel: str, bus: can.BusABC) -> None:
    """PC6D: the at-zero bit follows the gross weight; a tare zeroes the net only."""
    with _tx(channel, autostart=True, stable_window_s=0.04) as tx:
        _ticks(tx, 4, 120.0)
        assert tx.set_tare()
        _ticks(tx, 1, 120.0)
        tared = _frames(bus, tx)[-1]
        assert tared.tare_active
        assert tared.grams == pytest.approx(0.0)
        assert not tared.at_zero  # net 0, gross 120 g
        assert tx.set_zero()
        _ticks(tx, 1, 120.0)
        zeroed = _frames(bus, tx)[-1]
        assert zeroed.at_zero
        assert not zeroed.tare_active  # setting zero clears the tare


def test_commands_for_another_channel_are_ignored(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, channel_number=1, stable_window_s=0.04) as tx:
        _ticks(tx, 4, 50.0)
        bus.send(encode_command(ScaleCommand.SET_TARE, channel=0, profile=tx.profile))
        _ticks(tx, 1, 50.0)
        assert not _frames(bus, tx)[-1].tare_active
        assert tx.commands == []
        bus.send(encode_command(ScaleCommand.SET_TARE, channel=1, profile=tx.profile))
        _ticks(tx, 1, 50.0)
        assert _frames(bus, tx)[-1].tare_active
        assert tx.commands == [ScaleCommand.SET_TARE]


def test_a_tare_is_refused_while_the_signal_moves(channel: str, bus: can.BusABC) -> None:
    """Motion is judged from the signal (band over the window), not only forced."""
    with _tx(channel, autostart=True, stable_window_s=0.1, stable_band_g=0.5) as tx:
        for k in range(10):
            tx.add_sample(10.0 * k)  # filling: 10 g a period
            tx.tick(k * tx.period_s)
        assert not tx.stable
        bus.send(encode_command(ScaleCommand.SET_TARE, profile=tx.profile))
        tx.add_sample(100.0)
        tx.tick(0.2)
        assert not _frames(bus, tx)[-1].tare_active
        assert tx.refused_commands == 1
        _ticks(tx, 6, 100.0)
        assert tx.stable
        assert tx.set_tare()


def test_faults_refuse_a_tare_and_set_their_bits(channel: str, bus: can.BusABC) -> None:
    with _tx(channel, autostart=True, capacity_g=500.0, stable_window_s=0.04) as tx:
        _ticks(tx, 4, 600.0)
        assert not tx.set_tare()
        frame = _frames(bus, tx)[-1]
        assert frame.overload
        assert not frame.tare_active


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: TransmitterConfig(rate_hz=500.0), "rate_hz=500.0"),
        (lambda: TransmitterConfig(interface="pcan"), "interface='pcan'"),  # type: ignore[arg-type]
        (lambda: TransmitterConfig(interface="kvaser"),  # type: ignore[arg-type]
         "interface='kvaser'"),
        (lambda: TransmitterConfig(noise_std_g=-1.0), "noise_std_g=-1.0"),
        (lambda: TransmitterConfig(channel_number=256), "channel_number=256"),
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
    from drivers.scale.profile import ScaleProfile

    cfg = TransmitterConfig.exact(ScaleProfile(node_id=9), can_channel=channel, rate_hz=25.0)
    drv = cfg.driver_config(stale_periods=5)
    assert (drv.interface, drv.channel, drv.profile, drv.period_s, drv.stale_periods) == (
        "virtual", channel, cfg.profile, 0.04, 5)
    got = []
    with EmulatedTransmitter(cfg) as tx, \
            ScaleDriver(drv, on_reading=got.append, receive_thread=False) as driver:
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
        bus.send(encode_command(ScaleCommand.SET_TARE, profile=tx.profile))
        sent = tx.frames_sent
        with caplog.at_level(logging.WARNING, logger="drivers.scale.emulator"):
            for k in range(3):
                tx.add_sample(5.0)
                tx.tick(1.0 + k * tx.period_s)
                assert tx.frames_sent == sent + k + 1  # one frame per period, flood or not
                assert tx.frames_served == min(100 * (k + 1), 251)
                assert tx.commands == ([ScaleCommand.SET_TARE] if k == 2 else [])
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
            if msg.arbitration_id == tx.profile.weight_cob_id:
                served_at_send.append(tx.frames_served)
                if tx.frames_served >= backlog:
                    done.set()
            send(msg)

        tx._send = spy  # type: ignore[method-assign]
        tx.real_time = True
        tx.open()  # starts the real-time loop on the waiting backlog
        assert done.wait(30.0), f"served {tx.frames_served} of {backlog}"
    assert any(n < backlog for n in served_at_send), served_at_send
