"""The simulator's exceptions: one root, one subclass per kind of failure.

Every message names the offending value so that a caller sees what to fix.
"""

from __future__ import annotations

import logging

__all__ = [
    "GeometryMismatch",
    "ModelBuildError",
    "NotOpenError",
    "PlanError",
    "RenderBackendError",
    "SimConfigError",
    "SimError",
]

logger = logging.getLogger(__name__)


class SimError(Exception):
    """Root of every error the simulated cell raises."""


class SimConfigError(SimError, ValueError):
    """A configuration value that is out of range, non-finite or inconsistent."""


class ModelBuildError(SimError):
    """The MuJoCo model could not be built (URDF missing, MjSpec compile failure)."""


class NotOpenError(SimError):
    """An operation needs an open simulator (``with PourSim(...) as sim``) or was closed."""


class PlanError(SimError, ValueError):
    """A plan or joint command with the wrong shape, non-finite values or bad timing."""


class GeometryMismatch(PlanError):
    """A plan made for another cell (its geometry digest is not the simulator's)."""


class RenderBackendError(SimError):
    """No usable offscreen OpenGL backend (EGL or OSMesa) for rendering."""
