"""A jerk-limited, time-optimal joint move between two poses at rest (Ruckig), sampled
for the streaming loop: the cell's move home between pours and its retreat after an
aborted pour (``baxter_pour.trial``, ``baxter_pour.cell.robot``).

The same Ruckig set-up as the pour's approach and return (:mod:`trajectories.plan`):
the left arm's velocity, acceleration and jerk limits, positions kept inside the limits'
safe range. Samples every ``1 / rate_hz`` s from the start (t = 0, the start pose) to the
first grid instant at or after the end (the target pose, at rest).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trajectories.errors import InfeasiblePour
from trajectories.limits import JointLimits, urdf_joint_limits
from trajectories.plan import _ruckig, _sample_ruckig

__all__ = ["JointMove", "plan_joint_move"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class JointMove:
    """A sampled move: ``t_s[k]`` (s from its start), ``q_rad[k]`` and ``qd_rad_s[k]``
    (one value per joint, in the limits' joint order), plain lists for the stream loop."""

    t_s: list[float]
    q_rad: list[list[float]]
    qd_rad_s: list[list[float]]
    duration_s: float

    @property
    def end_rad(self) -> list[float]:
        return self.q_rad[-1]


def plan_joint_move(start_rad: Sequence[float], target_rad: Sequence[float],
                    limits: JointLimits | None = None, *, rate_hz: float = 100.0) -> JointMove:
    """The time-optimal jerk-limited move from ``start_rad`` to ``target_rad`` (both at
    rest, rad, in ``limits.joint_names`` order), sampled at ``rate_hz``.

    :class:`~trajectories.errors.InfeasiblePour` when a pose is outside the safe range or
    Ruckig finds no trajectory (the message names the pose)."""
    lim = limits if limits is not None else urdf_joint_limits()
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InfeasiblePour(f"joint move: rate_hz = {rate_hz!r} must be positive")
    q0 = np.asarray(start_rad, dtype=np.float64)
    q1 = np.asarray(target_rad, dtype=np.float64)
    n = len(lim.joint_names)
    for what, q in (("start", q0), ("target", q1)):
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise InfeasiblePour(f"joint move: {what} pose {q.tolist()} must be {n} finite "
                                 "numbers")
    # A start a little outside the safe range (the arm stopped near a limit) is clipped
    # into it for Ruckig, which refuses a start outside its position bounds; the first
    # sample is still the start itself.
    q0_in = np.clip(q0, lim.lower_safe_rad, lim.upper_safe_rad)
    zeros = np.zeros(n)
    traj = _ruckig(lim, q0_in, zeros, zeros, q1, zeros, zeros, what="joint move")
    dt = 1.0 / rate_hz
    k_end = max(1, math.ceil(traj.duration * rate_hz - 1e-9))
    t = np.arange(k_end + 1, dtype=np.float64) * dt
    q, qd, _ = _sample_ruckig(traj, np.minimum(t, traj.duration))
    q[0] = q0
    q[-1] = q1
    qd[-1] = 0.0
    logger.debug("joint move: %.3f s, %d samples", traj.duration, len(t))
    return JointMove(t_s=t.tolist(), q_rad=q.tolist(), qd_rad_s=qd.tolist(),
                     duration_s=float(traj.duration))
