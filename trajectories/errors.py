"""The trajectories package's exceptions: one root, one subclass per kind of problem.

Every message names the offending field, value, time, joint or limit, so that a caller
(or a person at the command line) sees what to fix without a debugger.
"""

from __future__ import annotations

import logging

__all__ = [
    "CellConfigError",
    "InfeasiblePour",
    "InvalidTiltParams",
    "PlanningError",
]

logger = logging.getLogger(__name__)


class PlanningError(Exception):
    """Root of every error the trajectories package raises."""


class InvalidTiltParams(PlanningError, ValueError):
    """Tilt parameters that are NaN, negative, or outside their configured range."""


class CellConfigError(PlanningError, ValueError):
    """A cell geometry (or its TOML file) with a missing, unknown or invalid field."""


class InfeasiblePour(PlanningError, ValueError):
    """A pour that cannot be executed: unreachable pose or a joint limit that would break.

    Raised before anything is sent to an arm. The message names the time (s, from the
    start of the plan), the joint and the limit.
    """
