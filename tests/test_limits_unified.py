"""One source of joint limits: the URDF, read once by ``trajectories.limits``; the planner,
the arm endpoints' watchdog and the simulated arm all use it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import drivers.limits
import trajectories.limits
from drivers.arm.watchdog import WatchdogConfig
from drivers.baxter.arm import BaxterConfig
from drivers.errors import LimitViolation
from drivers.limits import (
    BAXTER_COMMAND_TIMEOUT_S,
    BAXTER_LEFT_JOINTS,
    baxter_left_arm_limits,
    check_positions,
    known_joint,
)
from sim.config import LEFT_ARM_JOINTS as SIM_JOINTS
from sim.config import ArmConfig, LiquidConfig, ScaleConfig, SimConfig
from sim.pour import PourSim
from trajectories.limits import LEFT_ARM_JOINTS, urdf_joint_limits
from trajectories.robot import load_arm

ROOT = Path(__file__).resolve().parents[1]


def test_endpoints_and_planner_use_the_same_limits() -> None:
    planner = load_arm().limits
    endpoint = baxter_left_arm_limits()
    assert endpoint.joint_names == planner.joint_names == BAXTER_LEFT_JOINTS == LEFT_ARM_JOINTS
    assert tuple(endpoint.lower_rad.tolist()) == tuple(planner.lower_rad.tolist())
    assert tuple(endpoint.upper_rad.tolist()) == tuple(planner.upper_rad.tolist())
    assert tuple(endpoint.velocity_rad_s.tolist()) == tuple(planner.velocity_rad_s.tolist())
    # the documented Baxter values (DESIGN.md) really are what the URDF says
    assert endpoint.lower_rad[3] == -0.05
    assert endpoint.upper_rad[3] == 2.618


def test_the_simulated_arm_compiles_the_same_limits() -> None:
    limits = urdf_joint_limits()
    quiet = SimConfig(liquid=LiquidConfig(enabled=False), scale=ScaleConfig(interface=None))
    with PourSim(quiet) as sim:
        m = sim.model
        ids = [m.joint(n).id for n in SIM_JOINTS]
        np.testing.assert_allclose(m.jnt_range[ids, 0], limits.lower_rad, atol=1e-9)
        np.testing.assert_allclose(m.jnt_range[ids, 1], limits.upper_rad, atol=1e-9)
    assert limits.joint_names == SIM_JOINTS


def test_urdf_limits_are_fresh_objects() -> None:
    a = urdf_joint_limits()
    a.lower_rad[0] = 99.0
    assert urdf_joint_limits().lower_rad[0] != 99.0


def test_no_limit_value_is_typed_by_hand_outside_the_urdf() -> None:
    # Baxter's distinctive limit values; any of them in code would be a second source.
    values = ("1.7017", "3.0542", "2.147", "3.059")
    offenders = [
        f"{p.relative_to(ROOT)}: {v}"
        for pkg in ("drivers", "sim", "trajectories", "baxter_pour")
        for p in (ROOT / pkg).rglob("*.py")
        for v in values
        if v in p.read_text()
    ]
    assert offenders == []


def test_one_limits_type_one_joint_list_one_command_timeout() -> None:
    assert drivers.limits.JointLimits is trajectories.limits.JointLimits
    assert SIM_JOINTS is LEFT_ARM_JOINTS
    assert BAXTER_LEFT_JOINTS is LEFT_ARM_JOINTS
    assert BAXTER_COMMAND_TIMEOUT_S == 0.2  # Baxter SDK's joint_command_timeout default
    assert WatchdogConfig().timeout_s == BAXTER_COMMAND_TIMEOUT_S
    assert BaxterConfig().command_timeout_s == BAXTER_COMMAND_TIMEOUT_S
    assert ArmConfig().command_timeout_s == BAXTER_COMMAND_TIMEOUT_S


def test_the_watchdog_check_names_the_joint_value_and_range() -> None:
    limits = baxter_left_arm_limits()
    lo, hi = float(limits.lower_rad[3]), float(limits.upper_rad[3])
    check_positions(limits, LEFT_ARM_JOINTS, [float(v) for v in limits.lower_rad])
    q = [float(v) for v in limits.lower_rad]
    q[3] = hi + 0.5
    with pytest.raises(LimitViolation) as info:
        check_positions(limits, LEFT_ARM_JOINTS, q)
    assert str(info.value) == f"joint left_e1 = {hi + 0.5!r} rad is outside [{lo}, {hi}] rad"
    q[3] = float("nan")
    with pytest.raises(LimitViolation, match="left_e1 = nan"):
        check_positions(limits, LEFT_ARM_JOINTS, q)
    with pytest.raises(LimitViolation, match="unknown joint 'right_s0'"):
        known_joint(limits, "right_s0")
    with pytest.raises(LimitViolation, match="unknown joint 'right_s0'"):
        check_positions(limits, ("right_s0",), [0.0])
