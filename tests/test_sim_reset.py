"""``PourSim.reset(seed)`` is a freshly opened sim of that seed, over whole pours.

Every number a pour gives (the scale's reading, the sim's own count, the spill, the whole
recorded series, the tracking error, the frames on the CAN bus) is compared for exact
equality: the simulation is deterministic arithmetic on the same inputs, so any
difference at all — not only one of a gram — means reset missed some state.
"""

from __future__ import annotations

import dataclasses
import uuid

import can
import numpy as np
import pytest
from scale_frames import command_frame, nmt_frame

from drivers.cia301 import NmtCommand
from drivers.scale.profile import ScaleCommand
from sim.config import NoiseConfig, ScaleConfig, SimConfig
from sim.outcome import PourOutcome
from sim.pour import PourSim
from sim.synthetic import synthetic_pour_plan
from trajectories.tilt import TiltParams

_NOISE = NoiseConfig(discharge_rel_std=0.1, jet_angle_std_rad=0.05, jet_speed_rel_std=0.05,
                     phase_std_rad=0.05)
_TILTS = (TiltParams(1.8, 1.0, 1.0, 1.8, 1.0), TiltParams(1.5, 1.0, 0.8, 1.0, 0.6),
          TiltParams(2.0, 0.8, 1.5, 1.5, 0.8))


def _config() -> SimConfig:
    """Every noise source on, and the scale on a CAN bus of its own."""
    return SimConfig(noise=_NOISE, scale=ScaleConfig(
        noise_std_g=0.3, can_channel=f"i12-reset-{uuid.uuid4().hex[:8]}"))


def _assert_same_pour(got: PourOutcome, want: PourOutcome) -> None:
    for f in dataclasses.fields(PourOutcome):
        a, b = getattr(got, f.name), getattr(want, f.name)
        if f.name == "series":
            for g in dataclasses.fields(a):
                np.testing.assert_array_equal(getattr(a, g.name), getattr(b, g.name),
                                              err_msg=f"series.{g.name}")
        else:
            np.testing.assert_array_equal(a, b, err_msg=f.name)


def _start_streaming(bus: can.BusABC, sim: PourSim) -> None:
    """The driver's part: an NMT start, so that weight frames go out on the bus."""
    bus.send(nmt_frame(NmtCommand.START, sim.scale.node_id))


@pytest.mark.parametrize("k", range(len(_TILTS)))
def test_a_reset_sim_pours_exactly_what_a_fresh_sim_of_that_seed_pours(k: int) -> None:
    cfg = _config()
    plan = synthetic_pour_plan(cfg, _TILTS[k])
    before = synthetic_pour_plan(cfg, _TILTS[(k + 1) % len(_TILTS)])
    with PourSim(cfg, seed=7) as fresh, can.Bus(interface="virtual",
                                                channel=cfg.scale.can_channel) as bus:
        _start_streaming(bus, fresh)
        want = fresh.run(plan)
        want_frames, want_seq = fresh.scale_frames_sent, fresh.scale.reading
    with PourSim(cfg, seed=0) as sim, can.Bus(interface="virtual",
                                              channel=cfg.scale.can_channel) as bus:
        _start_streaming(bus, sim)
        sim.run(before)  # another pour, on another seed
        sim.reset(seed=7)
        _start_streaming(bus, sim)
        got = sim.run(plan)
        got_frames, got_seq = sim.scale_frames_sent, sim.scale.reading
    assert want.cup_g > 20.0  # a real pour, with liquid in the cup, to compare
    _assert_same_pour(got, want)
    assert (got_frames, got_seq) == (want_frames, want_seq)


def test_a_reset_in_the_middle_of_a_pour_leaves_nothing_of_it_behind() -> None:
    """Cut off while particles fly and the arm tracks, with a scale command waiting on
    the bus and faults injected into the scale: the next pour still is a fresh sim's."""
    cfg = _config()
    cut, plan = (synthetic_pour_plan(cfg, t) for t in _TILTS[:2])
    with PourSim(cfg, seed=4) as fresh:
        want = fresh.run(plan)
    with PourSim(cfg, seed=1) as sim, can.Bus(interface="virtual",
                                              channel=cfg.scale.can_channel) as bus:
        sim.set_joint_positions(cut.q[0])
        sim.start_trial()
        k = 0
        while sim.state().in_flight_g == 0.0:
            sim.command(cut.q[k], cut.qd[k])
            sim.step(0.01)
            k += 1
        assert not sim.state().holding
        bus.send(command_frame(ScaleCommand.CLEAR_TARE, sim.scale.node_id))
        sim.scale.stable = False
        sim.scale.silent = True
        sim.scale.skip_next = 2
        sim.reset(seed=4)
        assert sim.scale.commands == []
        got = sim.run(plan)
    _assert_same_pour(got, want)


def test_a_reset_sim_cell_keeps_its_scale_powered() -> None:
    """Between pours a cell's transmitter stays powered and configured, as a lab's does:
    the reset starts its weighing over (tare cleared and acknowledged: a new tare
    identity), without a boot-up for the driver to handle."""
    from baxter_pour.cell import SimCell
    from drivers.cia301 import NmtState
    from drivers.link.messages import ScaleState

    with SimCell("reset-powered") as cell:
        booted, driver_boots = cell.sim.scale.boots, cell.reader.driver.boots
        before = cell.reader.latest()
        assert before is not None
        assert before.tared
        cell.reset()
        assert cell.sim.scale.boots == booted
        assert cell.reader.driver.boots == driver_boots
        assert cell.sim.scale.nmt_state == NmtState.OPERATIONAL
        latest = cell.reader.latest()
        assert latest is not None
        assert latest.state == ScaleState.OK.value
        assert latest.tare_seq > before.tare_seq
        assert latest.grams == pytest.approx(0.0, abs=0.5)


def test_a_sim_cell_restarts_a_rebooted_scale_within_the_poll() -> None:
    """A transmitter power-cycled between pours (the fault injected): the driver's poll
    that sees the boot-up configures and starts it again (no wall-clock wait, no sim
    time), so the warm-up reads it OK and the reset cell stands at the sim time a fresh
    one does."""
    from baxter_pour.cell import SimCell
    from drivers.cia301 import NmtState
    from drivers.link.messages import ScaleState

    with SimCell("reset-scale-fresh") as fresh:
        t_fresh_s = fresh.arm.sim_time_s()
    with SimCell("reset-scale") as cell:
        booted = cell.sim.scale.boots
        cell.sim.scale.reboot()
        cell.reset()
        assert cell.sim.scale.boots == booted + 1
        assert cell.sim.scale.nmt_state == NmtState.OPERATIONAL
        latest = cell.reader.latest()
        assert latest is not None
        assert latest.state == ScaleState.OK.value
        assert cell.arm.sim_time_s() == pytest.approx(t_fresh_s)
