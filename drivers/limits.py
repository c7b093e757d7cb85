"""Joint limits as a small injectable object for the arm endpoints' watchdog.

The values come from one place: the URDF through :func:`trajectories.limits.urdf_joint_limits`
(what the planner plans within). :func:`baxter_left_arm_limits` adapts them to
:class:`JointLimits`, the watchdog's check with typed errors. Code in ``drivers/`` takes a
:class:`JointLimits` argument; nothing here types a limit by hand.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

from drivers.errors import LimitViolation
from trajectories import limits as planner_limits

__all__ = ["BAXTER_LEFT_JOINTS", "JointLimits", "baxter_left_arm_limits"]


@dataclass(frozen=True)
class JointLimits:
    """Position (rad) and velocity (rad/s) limits of a set of named joints."""

    names: tuple[str, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.names)
        if not (len(self.lower_rad) == len(self.upper_rad) == len(self.velocity_rad_s) == n):
            raise ValueError(f"JointLimits: lengths differ for {n} joints {self.names}")
        for name, lo, hi in zip(self.names, self.lower_rad, self.upper_rad, strict=True):
            if not lo < hi:
                raise ValueError(f"JointLimits: {name} lower {lo} >= upper {hi}")

    @classmethod
    def from_planner(cls, limits: planner_limits.JointLimits) -> Self:
        """The position and velocity limits of the planner's :class:`trajectories.limits.
        JointLimits` (the full range, not the planner's safety margin)."""
        return cls(
            names=tuple(limits.joint_names),
            lower_rad=tuple(float(v) for v in limits.lower_rad),
            upper_rad=tuple(float(v) for v in limits.upper_rad),
            velocity_rad_s=tuple(float(v) for v in limits.velocity_rad_s),
        )

    @functools.cached_property
    def _index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise LimitViolation(f"unknown joint {name!r}; limits know {self.names}") from None

    def check(self, names: Sequence[str], positions_rad: Sequence[float]) -> None:
        """Raise :class:`LimitViolation` naming the first joint outside its limits (NaN and
        infinities are outside)."""
        lower, upper = self.lower_rad, self.upper_rad
        for name, q in zip(names, positions_rad, strict=True):
            i = self.index(name)
            if not (lower[i] <= q <= upper[i] and math.isfinite(q)):  # NaN fails the test
                raise LimitViolation(
                    f"joint {name} = {q!r} rad is outside [{lower[i]}, {upper[i]}] rad"
                )


#: Baxter's left-arm joints in command order (the planner's order).
BAXTER_LEFT_JOINTS: tuple[str, ...] = planner_limits.LEFT_ARM_JOINTS


@functools.lru_cache(maxsize=1)
def baxter_left_arm_limits() -> JointLimits:
    """Baxter's left-arm position and velocity limits, from the URDF (the planner's)."""
    return JointLimits.from_planner(planner_limits.urdf_joint_limits())
