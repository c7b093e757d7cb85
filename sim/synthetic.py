"""A stand-in pour planner, kept only as a fixture of the simulator's own tests.

The project's planner is ``trajectories.plan.plan_pour``; this module only makes
smooth joint trajectories of the same layout (``t (N,)``, ``q, qd (N, 7)``) without it:
the planner's tilt profile of the paper's five parameters (:mod:`trajectories.tilt`: forward
tilt at a rate for a time, hold, reverse at a rate for a time), from upright, with the
bottle's mouth held at a fixed offset above the moving cup and the bottle's axis tilted
by θ(t) away from the robot, solved by
damped-least-squares IK on the MuJoCo model itself (warm-started sample to sample).
It is not time-optimal and checks no velocity limits: good enough to pour, nothing more.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.config import LEFT_ARM_JOINTS, SimConfig
from sim.errors import PlanError
from sim.model import build_model
from trajectories.limits import urdf_joint_limits
from trajectories.tilt import TiltParams, TiltProfile, tilt_profile

__all__ = ["SyntheticPlan", "synthetic_pour_plan", "synthetic_tilt_profile"]

logger = logging.getLogger(__name__)


def synthetic_tilt_profile(params: TiltParams) -> TiltProfile:
    """The planner's tilt profile of ``params`` (:func:`trajectories.tilt.tilt_profile`),
    from upright (θ = 0 rad) with 0.3 s before and after the tilt, corners within the
    default tilt acceleration and jerk limits; τ in s from the plan's start."""
    limits = urdf_joint_limits()
    return tilt_profile(params, start_tilt_rad=0.0, max_tilt_rad=math.pi * 0.95,
                        min_tilt_rad=0.0, track_before_s=0.3, track_after_s=0.3,
                        tilt_accel_rad_s2=limits.tilt_accel_rad_s2,
                        tilt_jerk_rad_s3=limits.tilt_jerk_rad_s3)


@dataclass(frozen=True)
class SyntheticPlan:
    """Same layout as the planner's ``PourPlan`` (the fields the simulator reads)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tilt: np.ndarray
    geometry_digest: str
    joint_names: tuple[str, ...] = LEFT_ARM_JOINTS


def synthetic_pour_plan(config: SimConfig, params: TiltParams, *, rate_hz: float = 100.0,
                        clearance_m: float = 0.07, back_m: float = 0.03) -> SyntheticPlan:
    """A joint trajectory pouring with :func:`synthetic_tilt_profile` of ``params`` over the
    cup of ``config``'s cell (world frame = the robot's base, m, rad, s).

    The mouth stays ``clearance_m`` above the rim and ``back_m`` behind the cup's centre
    (on the robot's side); the axis tilts away from the robot's shoulder.
    """
    cm = build_model(config)
    m = cm.model
    d = mujoco.MjData(m)
    site = m.site("bottle_mouth").id
    profile = synthetic_tilt_profile(params)
    n = math.ceil(profile.duration_s * rate_hz) + 1
    t = np.arange(n) / rate_hz
    theta = profile.evaluate(t)[0]
    shoulder = np.array([0.06, 0.26])
    q = np.asarray(config.initial_q_rad, dtype=float).copy()
    lo = m.jnt_range[[m.joint(j).id for j in LEFT_ARM_JOINTS], 0] + 0.02
    hi = m.jnt_range[[m.joint(j).id for j in LEFT_ARM_JOINTS], 1] - 0.02
    out = np.zeros((n, 7))
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    for i in range(n):
        cx, cy, cz = config.cell.cup_centre_m(float(t[i]))
        u = np.array([cx, cy]) - shoulder
        u = np.array([*(u / np.linalg.norm(u)), 0.0])
        p_goal = np.array([cx, cy, cz + clearance_m]) - back_m * u
        a_goal = math.cos(theta[i]) * np.array([0.0, 0.0, 1.0]) + math.sin(theta[i]) * u
        for _ in range(400 if i == 0 else 15):
            d.qpos[cm.arm_qpos] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            axis = d.xmat[cm.bottle_body].reshape(3, 3)[:, 2]
            e = np.concatenate([p_goal - d.site_xpos[site], np.cross(axis, a_goal)])
            if np.linalg.norm(e) < 1e-6:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            jac = np.vstack([jacp[:, cm.arm_dof], jacr[:, cm.arm_dof]])
            lam = 1e-3
            dq = jac.T @ np.linalg.solve(jac @ jac.T + lam * np.eye(6), e)
            step = float(np.abs(dq).max())
            if step > 0.2:
                dq *= 0.2 / step
            q = np.clip(q + dq, lo, hi)
        if np.linalg.norm(e[:3]) > 0.02:
            raise PlanError(
                f"synthetic plan: IK misses the mouth goal by {np.linalg.norm(e[:3]):.3f} m "
                f"at t={t[i]:.2f} s (tilt {theta[i]:.2f} rad)"
            )
        out[i] = q
    qd = np.asarray(np.gradient(out, t, axis=0))
    logger.debug("synthetic plan: %d samples over %.2f s", n, float(t[-1]))
    return SyntheticPlan(t=t, q=out, qd=qd, tilt=theta, geometry_digest=config.geometry_digest)
