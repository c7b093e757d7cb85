"""Joint limits as a small injectable object.

TEMPORARY HOME of Baxter's arm limits: ``trajectories/limits.py`` (built from the URDF in
parallel) is meant to become the single source; the lead unifies them at merge. Code in
``drivers/`` takes a :class:`JointLimits` argument and never reads these constants
directly, so the swap is one import.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errors import LimitViolation

__all__ = ["BAXTER_LEFT_ARM_LIMITS", "BAXTER_LEFT_JOINTS", "JointLimits"]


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

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise LimitViolation(f"unknown joint {name!r}; limits know {self.names}") from None

    def check(self, names: Sequence[str], positions_rad: Sequence[float]) -> None:
        """Raise :class:`LimitViolation` naming the first joint outside its limits."""
        for name, q in zip(names, positions_rad, strict=True):
            i = self.index(name)
            if not (math.isfinite(q) and self.lower_rad[i] <= q <= self.upper_rad[i]):
                raise LimitViolation(
                    f"joint {name} = {q!r} rad is outside "
                    f"[{self.lower_rad[i]}, {self.upper_rad[i]}] rad"
                )


BAXTER_LEFT_JOINTS = tuple(f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))

#: Baxter's left arm (DESIGN.md; baxter_description URDF). TEMPORARY: see module docstring.
BAXTER_LEFT_ARM_LIMITS = JointLimits(
    names=BAXTER_LEFT_JOINTS,
    lower_rad=(-1.7017, -2.147, -3.0542, -0.05, -3.059, -1.5708, -3.059),
    upper_rad=(1.7017, 1.047, 3.0542, 2.618, 3.059, 2.094, 3.059),
    velocity_rad_s=(1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0),
)
