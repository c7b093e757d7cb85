"""The arm endpoints' limits and Baxter's command timeout, each defined once.

Joint limits: one type, :class:`trajectories.limits.JointLimits` (the lowest layer), with
the values from one place, the URDF (:func:`trajectories.limits.urdf_joint_limits`, what
the planner plans within). :func:`baxter_left_arm_limits` is that object for the
watchdog, and :func:`check_positions` its check with the drivers' typed error. Code in
``drivers/`` takes a :class:`JointLimits` argument; nothing here types a limit by hand.

Timing limits, also once: Baxter's command timeout (the watchdog, the bridge's setting on
the robot, the simulated arm) and the settle window after a pour (the trial executor's and
the simulator's plan runner's defaults).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence

from drivers.errors import LimitViolation
from trajectories.limits import LEFT_ARM_JOINTS, JointLimits, urdf_joint_limits

__all__ = [
    "BAXTER_COMMAND_TIMEOUT_S",
    "BAXTER_DEFAULT_SPEED_RATIO",
    "BAXTER_LEFT_JOINTS",
    "SETTLE_MAX_S",
    "SETTLE_MIN_S",
    "JointLimits",
    "baxter_left_arm_limits",
    "check_positions",
    "known_joint",
]

logger = logging.getLogger(__name__)

#: Baxter drops out of command mode and holds when no joint command arrives for this long:
#: the default of its SDK's ``joint_command_timeout`` (``robot/limb/<side>/
#: joint_command_timeout``, baxter_interface ``Limb``; RSDK 1.x default 0.2 s). The
#: watchdog, the bridge's setting on Baxter and the simulated arm all use this one value.
BAXTER_COMMAND_TIMEOUT_S = 0.2

#: Baxter's POSITION_MODE speed ratio when nobody set one: the SDK's documented default
#: (baxter_interface ``Limb.set_joint_position_speed``: "The default ratio is 0.3"). The
#: ratio is robot-global and persists after the program that set it ends, so the Baxter
#: driver puts it back on close.
BAXTER_DEFAULT_SPEED_RATIO = 0.3

#: After a pour's motion, wait at least this long for the liquid and the scale (s) ...
SETTLE_MIN_S = 1.0
#: ... and at most this long for the scale to read stable (s), then give up.
SETTLE_MAX_S = 6.0

#: Baxter's left-arm joints in command order (the planner's order; the same tuple).
BAXTER_LEFT_JOINTS: tuple[str, ...] = LEFT_ARM_JOINTS


def check_positions(limits: JointLimits, names: Sequence[str],
                    positions_rad: Sequence[float]) -> None:
    """Raise :class:`LimitViolation` naming the first joint outside its limits (NaN and
    infinities are outside; an unknown joint too)."""
    why = limits.violation(names, positions_rad)
    if why is not None:
        raise LimitViolation(why)


def known_joint(limits: JointLimits, name: str) -> int:
    """The index of ``name`` in ``limits``; :class:`LimitViolation` if it has none."""
    i = limits.index(name)
    if i is None:
        raise LimitViolation(f"unknown joint {name!r}; limits know {limits.joint_names}")
    return i


@functools.lru_cache(maxsize=1)
def baxter_left_arm_limits() -> JointLimits:
    """Baxter's left-arm limits, from the URDF (the planner's). Shared: do not mutate."""
    return urdf_joint_limits()
