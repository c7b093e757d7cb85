"""The learner's exceptions: one root, one subclass per kind of bad input.

Every message names the offending value, so that a caller (or a person at the command
line) sees what to fix without a debugger.
"""

from __future__ import annotations

import logging

__all__ = [
    "BoundsError",
    "DegenerateSamplesError",
    "InsufficientSamplesError",
    "LearnerError",
    "NonFiniteInputError",
    "ShapeMismatchError",
    "TargetOutOfRangeError",
]

logger = logging.getLogger(__name__)


class LearnerError(ValueError):
    """Root of every error the learner raises on bad input."""


class ShapeMismatchError(LearnerError):
    """Arrays whose shapes do not agree with each other or with the bounds."""


class NonFiniteInputError(LearnerError):
    """NaN or infinity in samples, scores, bounds or the target."""


class InsufficientSamplesError(LearnerError):
    """Fewer than n + 2 samples: no local plane can be cross-validated."""


class BoundsError(LearnerError):
    """Bounds that are not an (n, 2) array of [low, high] with low < high."""


class TargetOutOfRangeError(LearnerError):
    """A target no plausible outcome can reach, judged from the scores seen so far."""


class DegenerateSamplesError(LearnerError):
    """Samples that determine no plane at all (e.g. every sample on one line)."""
