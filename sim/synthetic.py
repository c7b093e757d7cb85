"""A stand-in pour planner, kept only as a fixture of the simulator's own tests.

The project's planner is ``trajectories.plan.plan_pour``; this module only makes
smooth joint trajectories of the same layout (``t (N,)``, ``q, qd (N, 7)``) without it:
the tilt profile of the paper's five parameters (forward tilt at a rate for a time,
hold, reverse at a rate for a time), with the bottle's mouth held at a fixed offset above
the moving cup and the bottle's axis tilted by θ(t) away from the robot, solved by
damped-least-squares IK on the MuJoCo model itself (warm-started sample to sample).
It is not time-optimal and checks no velocity limits: good enough to pour, nothing more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.config import LEFT_ARM_JOINTS, SimConfig
from sim.errors import PlanError
from sim.model import build_model

__all__ = ["SyntheticPlan", "TiltProfile", "synthetic_pour_plan", "tilt_angle"]


@dataclass(frozen=True)
class TiltProfile:
    """The paper's five tilt parameters (times in s, rates in rad/s), plus the lead-in
    and the hold afterwards. θ starts at ``start_tilt_rad`` (upright = 0)."""

    t_f: float = 1.6
    rate_f: float = 1.2
    t_s: float = 1.0
    t_r: float = 1.5
    rate_r: float = 1.5
    start_tilt_rad: float = 0.0
    lead_in_s: float = 0.3
    hold_after_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("t_f", "rate_f", "t_s", "t_r", "rate_r", "start_tilt_rad", "lead_in_s",
                     "hold_after_s"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise PlanError(f"{name}={v!r} must be finite and >= 0")

    @property
    def duration_s(self) -> float:
        return self.lead_in_s + self.t_f + self.t_s + self.t_r + self.hold_after_s


def tilt_angle(p: TiltProfile, t_s: np.ndarray) -> np.ndarray:
    """θ(t) in rad for times from the profile's start (never below upright)."""
    t = np.asarray(t_s, dtype=float) - p.lead_in_s
    peak = p.start_tilt_rad + p.rate_f * p.t_f
    theta = np.where(t < 0, p.start_tilt_rad, p.start_tilt_rad + p.rate_f * np.clip(t, 0, p.t_f))
    t_rev = t - p.t_f - p.t_s
    theta = np.where(t_rev > 0, peak - p.rate_r * np.clip(t_rev, 0, p.t_r), theta)
    return np.asarray(np.clip(theta, 0.0, math.pi * 0.95))


@dataclass(frozen=True)
class SyntheticPlan:
    """Same layout as the planner's ``PourPlan`` (the fields the simulator reads)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tilt: np.ndarray
    joint_names: tuple[str, ...] = LEFT_ARM_JOINTS


def _smooth(theta: np.ndarray, dt: float, tau: float = 0.08) -> np.ndarray:
    """Zero-phase first-order smoothing (forward + backward) of the tilt corners."""
    a = dt / (tau + dt)
    out = theta.copy()
    for rng in (range(1, len(out)), range(len(out) - 2, -1, -1)):
        for i in rng:
            j = i - 1 if rng.step == 1 else i + 1
            out[i] = out[j] + a * (out[i] - out[j])
    return out


def synthetic_pour_plan(config: SimConfig, profile: TiltProfile, *, rate_hz: float = 100.0,
                        clearance_m: float = 0.07, back_m: float = 0.03) -> SyntheticPlan:
    """A joint trajectory pouring with ``profile`` over the cup of ``config``'s cell.

    The mouth stays ``clearance_m`` above the rim and ``back_m`` behind the cup's centre
    (on the robot's side); the axis tilts away from the robot's shoulder.
    """
    cm = build_model(config)
    m = cm.model
    d = mujoco.MjData(m)
    site = m.site("bottle_mouth").id
    n = math.ceil(profile.duration_s * rate_hz) + 1
    t = np.arange(n) / rate_hz
    theta = _smooth(tilt_angle(profile, t), 1.0 / rate_hz)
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
    return SyntheticPlan(t=t, q=out, qd=qd, tilt=theta)
