"""``sim.arm.SimArm``: the arm interface over PourSim, in both clock modes.

The link contract (watchdog, limits, jumps, liveliness) runs against it through
``tests/test_arm_contract.py``; these tests cover what is particular to the sim: the clock
modes and the pacing seam.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from drivers.arm.guarded import GuardedArm
from drivers.errors import ArmError, JumpTooLarge, LimitViolation, NotConnected
from drivers.limits import baxter_left_arm_limits
from drivers.link.messages import ArmStatus
from sim.arm import ClockMode, ClockModeError, SimArm, SimClock, WallClock
from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.pour import PourSim

_QUIET = SimConfig(liquid=LiquidConfig(enabled=False), scale=ScaleConfig(interface=None))


def test_sim_time_moves_only_when_advanced_and_tracks_a_stream() -> None:
    with PourSim(_QUIET) as sim, SimArm(sim, ClockMode.SIM_TIME) as arm:
        arm.enable()
        clock = arm.clock()
        assert isinstance(clock, SimClock)
        t0 = clock.now_s()
        q0 = np.asarray(arm.read_state().positions_rad)
        assert clock.now_s() == t0  # reading does not move time
        goal = q0.copy()
        goal[0] += 0.1
        rate_hz = 100.0
        n = 50
        for k in range(1, n + 1):
            clock.sleep_until(t0 + k / rate_hz)
            arm.send((q0 + (goal - q0) * k / n).tolist())
        clock.sleep_until(t0 + (n + 30) / rate_hz)  # 0.3 s after the last command
        assert clock.now_s() == pytest.approx(t0 + (n + 30) / rate_hz, abs=sim.model.opt.timestep)
        s = arm.read_state()
        np.testing.assert_allclose(s.positions_rad, goal, atol=1e-3)
        # 0.3 s of silence: the sim held after Baxter's 0.2 s timeout, and says so
        assert s.status == ArmStatus.HOLDING
        assert s.stamp_ns == round(clock.now_s() * 1e9)


def test_real_time_follows_the_wall_clock() -> None:
    with PourSim(_QUIET) as sim, SimArm(sim, ClockMode.REAL_TIME) as arm:
        clock = arm.clock()
        assert isinstance(clock, WallClock)
        sim_t0, wall_t0 = arm.sim_time_s(), clock.now_s()
        clock.sleep_until(wall_t0 + 0.3)
        sim_dt = arm.sim_time_s() - sim_t0
        wall_dt = clock.now_s() - wall_t0
        assert wall_dt - 0.05 <= sim_dt <= wall_dt + 0.01, (sim_dt, wall_dt)
        assert arm.max_lag_s < 0.05
        with pytest.raises(ClockModeError, match="real_time"):
            arm.advance(0.1)


def test_send_needs_connect_and_enable() -> None:
    with PourSim(_QUIET) as sim:
        arm = SimArm(sim)
        with pytest.raises(NotConnected):
            arm.send([0.0] * 7)
        with arm:
            q = arm.read_state().positions_rad
            assert arm.read_state().status == ArmStatus.DISABLED
            with pytest.raises(ArmError, match="disabled"):
                arm.send(q)
            arm.enable()
            bad = list(q)
            bad[3] = 10.0
            with pytest.raises(ArmError, match="left_e1"):
                arm.send(bad)


def test_connect_needs_an_open_sim() -> None:
    with pytest.raises(NotConnected, match="PourSim"):
        SimArm(PourSim(_QUIET)).connect()


def test_hold_stops_tracking_at_once() -> None:
    with PourSim(_QUIET) as sim, SimArm(sim) as arm:
        arm.enable()
        q = np.asarray(arm.read_state().positions_rad)
        qd = np.zeros(7)
        qd[6] = 0.8
        arm.send(q.tolist(), qd.tolist())
        arm.advance(0.05)
        assert arm.read_state().status == ArmStatus.TRACKING
        arm.hold()
        held = np.asarray(arm.read_state().positions_rad)
        assert arm.read_state().status == ArmStatus.HOLDING
        arm.advance(0.1)  # still inside the 0.2 s timeout: only hold() stops it
        np.testing.assert_allclose(arm.read_state().positions_rad, held, atol=2e-3)


def test_a_failing_stepping_thread_is_reported() -> None:
    with PourSim(_QUIET) as sim:
        arm = SimArm(sim, ClockMode.REAL_TIME)
        failed = threading.Event()
        real = sim.advance_to

        def broken(t_s: float) -> None:
            failed.set()
            raise RuntimeError("physics exploded")

        sim.advance_to = broken  # type: ignore[method-assign]
        try:
            with arm:
                assert failed.wait(2.0)
                assert arm._thread is not None
                arm._thread.join(timeout=2.0)  # the thread ends on the failure
                with pytest.raises(ArmError, match="physics exploded"):
                    arm.read_state()
        finally:
            sim.advance_to = real  # type: ignore[method-assign]


def _guarded(sim: PourSim) -> tuple[SimArm, GuardedArm]:
    arm = SimArm(sim, ClockMode.SIM_TIME)
    return arm, GuardedArm(arm, baxter_left_arm_limits(), clock=arm.sim_time_s)


def test_in_process_watchdog_holds_on_sim_time_silence() -> None:
    with PourSim(_QUIET) as sim:
        arm, guarded = _guarded(sim)
        with guarded:
            guarded.enable()
            q = guarded.read_state().positions_rad
            q[1] += 0.01
            guarded.send(q)
            arm.advance(0.15)
            assert guarded.read_state().status == ArmStatus.TRACKING
            arm.advance(0.1)  # 0.25 s of *sim* time without a command
            s = guarded.read_state()
            assert s.status == ArmStatus.HOLDING
            assert "no command" in s.reason
            assert s.command_seq == 1


@pytest.mark.parametrize("joint", [0, 3, 6])
def test_in_process_watchdog_rejects_limits_and_jumps(joint: int) -> None:
    limits = baxter_left_arm_limits()
    with PourSim(_QUIET) as sim:
        _, guarded = _guarded(sim)
        with guarded:
            guarded.enable()
            home = guarded.read_state().positions_rad
            outside = list(home)
            outside[joint] = float(limits.upper_rad[joint]) + 0.01
            with pytest.raises(LimitViolation, match=limits.joint_names[joint]):
                guarded.send(outside)
            assert guarded.status == ArmStatus.HOLDING
            jump = list(home)
            jump[joint] += guarded.watchdog.config.max_step_rad * 3
            with pytest.raises(JumpTooLarge, match=limits.joint_names[joint]):
                guarded.send(jump)
            np.testing.assert_allclose(guarded.read_state().positions_rad, home, atol=1e-3)
