"""The MuJoCo cell model: same kinematics as Pinocchio's, clear errors on bad config."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from sim.config import (
    LEFT_ARM_JOINTS,
    ArmConfig,
    LiquidConfig,
    ScaleConfig,
    SimConfig,
)
from sim.errors import SimConfigError, SimError
from sim.model import baxter_urdf_path, build_model
from sim.pour import PourSim


def test_mujoco_and_pinocchio_forward_kinematics_agree() -> None:
    cm = build_model(SimConfig())
    m = cm.model
    d = mujoco.MjData(m)
    pm = pin.buildModelFromUrdf(str(baxter_urdf_path()))
    pd = pm.createData()
    frame = pm.getFrameId("left_gripper")
    rng = np.random.default_rng(1)
    lo = m.jnt_range[[m.joint(j).id for j in LEFT_ARM_JOINTS], 0]
    hi = m.jnt_range[[m.joint(j).id for j in LEFT_ARM_JOINTS], 1]
    worst_pos, worst_rot = 0.0, 0.0
    for _ in range(20):
        q7 = rng.uniform(lo, hi)
        d.qpos[:] = 0.0
        d.qpos[cm.arm_qpos] = q7
        mujoco.mj_kinematics(m, d)
        qp = pin.neutral(pm)
        for name, value in zip(LEFT_ARM_JOINTS, q7, strict=True):
            qp[pm.joints[pm.getJointId(name)].idx_q] = value
        pin.framesForwardKinematics(pm, pd, qp)
        pose = pd.oMf[frame]
        body = cm.gripper_body
        worst_pos = max(worst_pos, float(np.linalg.norm(pose.translation - d.xpos[body])))
        rot = pose.rotation.T @ d.xmat[body].reshape(3, 3)
        worst_rot = max(worst_rot, math.acos(max(-1.0, min(1.0, (np.trace(rot) - 1) / 2))))
    assert worst_pos < 1e-6, f"gripper position differs by {worst_pos} m"
    assert worst_rot < 1e-6, f"gripper orientation differs by {worst_rot} rad"


def test_model_keeps_urdf_inertias_and_touches_only_cup() -> None:
    cm = build_model(SimConfig())
    m = cm.model
    assert m.body("left_upper_shoulder").mass[0] == pytest.approx(5.70044)
    assert m.opt.timestep == pytest.approx(0.002)
    for g in range(m.ngeom):
        name = m.geom(g).name
        body = m.body(int(m.geom_bodyid[g])).name
        if name.startswith("cup_") and name != "cup_liquid_level":
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (2, 0)
        elif body.startswith("particle"):
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (0, 2)
        else:
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (0, 0), name or body


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: SimConfig(timestep_s=0.02), "timestep_s=0.02"),
        (lambda: SimConfig(timestep_s=float("nan")), "timestep_s=nan"),
        (lambda: LiquidConfig(particle_mass_g=5.0), "particle_mass_g=5.0"),
        (lambda: LiquidConfig(fill_g=-1.0), "fill_g=-1.0"),
        (lambda: LiquidConfig(pool_size=0), "pool_size=0"),
        (lambda: replace(SimConfig().bottle, neck_radius_m=0.05), "neck_radius_m=0.05"),
        (lambda: replace(SimConfig().cell, cup_circle_radius_m=0.5), "cup_circle_radius_m=0.5"),
        (lambda: ArmConfig(kp_nm_per_rad=(1.0, 2.0)), "kp_nm_per_rad=(1.0, 2.0)"),
        (lambda: SimConfig(command_rate_hz=2000.0), "command_rate_hz=2000.0"),
    ],
)
def test_bad_configuration_raises_clear_errors(make: object, needle: str) -> None:
    with pytest.raises(SimConfigError) as info:
        make()  # type: ignore[operator]
    assert needle in str(info.value)
    assert isinstance(info.value, SimError)


def test_bad_seed_and_closed_sim_raise_clear_errors() -> None:
    with pytest.raises(SimConfigError, match="seed=-1"):
        PourSim(SimConfig(), seed=-1)
    sim = PourSim(SimConfig(scale=ScaleConfig(interface=None)))
    with pytest.raises(SimError, match="not open"):
        sim.state()
