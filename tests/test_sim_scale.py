"""The emulated scale: real CAN frames, read with the layout the transmitter's EDS maps."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest
from scale_frames import (
    command_frame,
    decode_tpdo1,
    heartbeat_state,
    nmt_frame,
    tpdo1_codec,
)

from drivers.cia301 import NmtCommand, NmtState
from drivers.link.messages import ScaleState, WeightReading
from drivers.resources import track, untrack
from drivers.scale.driver import ScaleDriver
from drivers.scale.profile import ScaleCommand
from sim.config import ScaleConfig, SimConfig
from sim.pour import PourSim
from sim.synthetic import synthetic_pour_plan
from trajectories.tilt import TiltParams

_CHANNEL = "test-sim-scale"


@pytest.fixture
def listener() -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=_CHANNEL, receive_own_messages=False)
    track(bus, "can-bus", "test listener")
    try:
        yield bus
    finally:
        bus.shutdown()
        untrack(bus)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def test_frames_decode_to_the_simulated_weight_within_noise(listener: can.BusABC) -> None:
    cfg = SimConfig(scale=ScaleConfig(can_channel=_CHANNEL, rate_hz=50.0, noise_std_g=0.2,
                                      frame_counter=True))  # to count lost frames
    plan = synthetic_pour_plan(cfg, TiltParams(1.8, 1.0, 1.0, 2.0, 1.0))
    node = cfg.scale.node_id
    counting = tpdo1_codec(frame_counter=True)
    with PourSim(cfg, seed=1) as sim:
        _drain(listener)
        listener.send(nmt_frame(NmtCommand.START, node))
        outcome = sim.run(plan)
        frames = [decode_tpdo1(m, node, codec=counting) for m in _drain(listener)]
        state = sim.state()
    assert len(frames) == pytest.approx(outcome.duration_s * 50.0, abs=3)
    seqs = [f.last for f in frames]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    last = frames[-1]
    assert last.tare_active
    assert last.stable
    assert last.grams == pytest.approx(state.scale.net_g if state.scale else 0.0, abs=1e-9)
    # The settled reading is the liquid in the cup, within the noise and quantisation.
    assert last.grams == pytest.approx(outcome.cup_true_g, abs=1.0)
    assert outcome.cup_true_g > 20.0


def test_tare_and_zero_commands_over_can(listener: can.BusABC) -> None:
    cfg = SimConfig(scale=ScaleConfig(can_channel=_CHANNEL, tare_on_open=False))
    node = cfg.scale.node_id
    with PourSim(cfg) as sim:
        listener.send(nmt_frame(NmtCommand.START, node))
        sim.step(0.5)
        gross = decode_tpdo1(_drain(listener)[-1], node)
        assert not gross.tare_active
        assert gross.grams == pytest.approx(cfg.cell.cup_mass_kg * 1000.0, abs=0.5)
        listener.send(command_frame(ScaleCommand.SET_TARE, node))
        sim.step(0.1)
        net = decode_tpdo1(_drain(listener)[-1], node)
        assert net.tare_active
        assert net.grams == pytest.approx(0.0, abs=0.3)
        listener.send(command_frame(ScaleCommand.CLEAR_TARE, node))
        sim.step(0.1)
        back = decode_tpdo1(_drain(listener)[-1], node)
        assert not back.tare_active
        assert back.grams == pytest.approx(gross.grams, abs=0.5)


def test_the_scale_boots_pre_operational_until_started(listener: can.BusABC) -> None:
    """CiA 301: a boot-up frame, then no weight frames until an NMT start; a reset of the
    sim reboots the transmitter (boot-up again, pre-operational again)."""
    cfg = SimConfig(scale=ScaleConfig(can_channel=_CHANNEL, frame_counter=False))
    node = cfg.scale.node_id
    with PourSim(cfg) as sim:
        sim.step(0.2)
        boot = _drain(listener)
        assert [heartbeat_state(m, node) for m in boot] == [NmtState.BOOT_UP]
        listener.send(nmt_frame(NmtCommand.START, node))
        sim.step(0.2)
        frames = [decode_tpdo1(m, node) for m in _drain(listener)]
        assert len(frames) == pytest.approx(0.2 * cfg.scale.rate_hz, abs=1)
        assert {f.last for f in frames} == {0}  # the PC6D's zero byte: no frame counter
        sim.reset()
        sim.step(0.2)
        assert [heartbeat_state(m, node) for m in _drain(listener)] == [NmtState.BOOT_UP]


def test_a_bus_that_cannot_open_is_a_clear_sim_error() -> None:
    """The emulator's ScaleError reaches the simulator's callers as a SimError naming the
    bus (a SocketCAN interface that does not exist: nothing is sent anywhere)."""
    from sim.errors import SimError

    cfg = SimConfig(scale=ScaleConfig(interface="socketcan", can_channel="no-such-can9"))
    with pytest.raises(SimError, match=r"interface='socketcan' channel='no-such-can9'"):
        PourSim(cfg).open()


def test_a_foreign_flood_does_not_make_the_polled_reading_stale(listener: can.BusABC) -> None:
    """Issue 12: 2000 foreign frames per (sim) second on the scale's bus, read by a
    polled driver as the sim cell reads it (a poll after every step, told how many
    frames were sent): every weight frame becomes a reading, in order, none lost."""
    cfg = SimConfig(scale=ScaleConfig(can_channel=_CHANNEL, rate_hz=50.0))
    foreign = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8)
    got: list[WeightReading] = []
    # The frame counter mapped (an optional feature) to see that none is lost; the
    # driver's SDO configuration inside the transmitter's background service.
    driver = ScaleDriver(cfg.scale.driver_config(frame_counter=True), on_reading=got.append,
                         receive_thread=False)
    with PourSim(cfg, seed=1) as sim:
        with sim.scale.background_service():
            driver.connect()
        with driver:
            polled = sim.scale_frames_sent
            for _ in range(500):  # 1 s of sim time in 2 ms steps, 4 foreign frames per step
                for _ in range(4):
                    listener.send(foreign)
                sim.step(0.002)
                sent = sim.scale_frames_sent
                if sent != polled:
                    driver.poll(max_frames=sent - polled)
                    polled = sent
            driver.poll()
            assert driver.foreign_frames == 2000
            assert len(got) == sim.scale_frames_sent >= 49
    assert [r.source_seq for r in got] == list(range(len(got)))
    assert {r.state for r in got} <= {ScaleState.OK.value, ScaleState.UNSTABLE.value}


def test_a_simulated_trial_under_a_foreign_flood_measures_instead_of_going_stale() -> None:
    """Issue 12, end to end: 2000 foreign frames per second of the trial (20 per streamed
    sample at 100 Hz) on the sim cell's CAN bus used to abort it as "scale stale"."""
    from baxter_pour.cell import SimCell

    foreign = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8)
    with SimCell("flooded") as cell, can.Bus(interface="virtual",
                                            channel=cell.can_channel) as bus:
        def flood(_k: int, _state: object) -> None:
            for _ in range(20):
                bus.send(foreign)

        cell.on_step = flood
        out = cell.run_trial((1.2, 0.9, 0.3, 1.0, 0.9))
        truth = cell.sim.state()
        driver = cell.reader.driver
        assert driver is not None
        flooded = driver.foreign_frames
    assert out.ok, out.reason
    assert out.measured_g == pytest.approx(truth.cup_g, abs=1.0)
    assert flooded >= 20 * out.samples_streamed > 0
