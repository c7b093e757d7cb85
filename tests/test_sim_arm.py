"""The simulated arm: tracks streamed commands, holds after Baxter's 0.2 s timeout."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.errors import PlanError
from sim.pour import PourSim
from sim.synthetic import synthetic_pour_plan
from trajectories.tilt import TiltParams

_QUIET = SimConfig(liquid=LiquidConfig(enabled=False), scale=ScaleConfig(interface=None))


def test_tracking_error_on_a_synthetic_pour_is_small() -> None:
    plan = synthetic_pour_plan(_QUIET, TiltParams(1.5, 1.0, 0.5, 1.5, 1.0))
    with PourSim(_QUIET) as sim:
        outcome = sim.run(plan)
    peak_speed = np.abs(plan.qd).max(axis=0)
    assert peak_speed.max() > 0.5  # the plan really moves
    # Position servos with velocity feed-forward: well under 2 degrees everywhere.
    assert outcome.tracking_error_rad.max() < 0.035, outcome.tracking_error_rad


def test_arm_holds_position_when_commands_stop_for_the_timeout() -> None:
    with PourSim(_QUIET) as sim:
        q0 = sim.state().q_rad
        qd = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8])  # w2 keeps moving
        sim.command(q0, qd)
        sim.step(0.15)
        moving = sim.state()
        assert not moving.holding
        sim.step(0.1)  # 0.25 s since the last command: past the 0.2 s timeout
        held = sim.state()
        assert held.holding
        sim.step(0.5)
        later = sim.state()
        assert later.holding
        np.testing.assert_allclose(later.q_rad, held.q_rad, atol=2e-3)
        np.testing.assert_allclose(later.qd_rad_s, 0.0, atol=2e-2)
        # A new command resumes tracking.
        target = later.q_rad + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0])
        sim.command(target)
        sim.step(0.15)
        resumed = sim.state()
        assert not resumed.holding
        assert abs(resumed.q_rad[5] - target[5]) < 0.01


def test_commands_beyond_limits_or_malformed_are_rejected() -> None:
    with PourSim(_QUIET) as sim:
        q = sim.state().q_rad
        bad = q.copy()
        bad[3] = 3.5
        with pytest.raises(PlanError, match=r"left_e1=3\.5"):
            sim.command(bad)
        with pytest.raises(PlanError, match="7 finite"):
            sim.command(q[:6])
        with pytest.raises(PlanError, match="increase strictly"):
            sim.run((np.array([0.0, 0.0]), np.vstack([q, q])))
        with pytest.raises(PlanError, match=r"shape \(2, 6\)"):
            sim.run((np.array([0.0, 1.0]), np.zeros((2, 6))))
