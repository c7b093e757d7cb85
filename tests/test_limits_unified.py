"""One source of joint limits: the URDF, read once by ``trajectories.limits``; the planner,
the arm endpoints' watchdog and the simulated arm all use it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.limits import BAXTER_LEFT_JOINTS, baxter_left_arm_limits
from sim.config import LEFT_ARM_JOINTS as SIM_JOINTS
from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.pour import PourSim
from trajectories.limits import LEFT_ARM_JOINTS, urdf_joint_limits
from trajectories.robot import load_arm

ROOT = Path(__file__).resolve().parents[1]


def test_endpoints_and_planner_use_the_same_limits() -> None:
    planner = load_arm().limits
    endpoint = baxter_left_arm_limits()
    assert endpoint.names == planner.joint_names == BAXTER_LEFT_JOINTS == LEFT_ARM_JOINTS
    assert endpoint.lower_rad == tuple(planner.lower_rad.tolist())
    assert endpoint.upper_rad == tuple(planner.upper_rad.tolist())
    assert endpoint.velocity_rad_s == tuple(planner.velocity_rad_s.tolist())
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
