"""Rapid learning of a task parameter set from local models (Langsfeld, Kaipa, Gupta 2015).

Pure numpy/scipy/clarabel; knows nothing of robots. See :class:`LocalModelLearner`.
"""

from learner.errors import (
    BoundsError,
    DegenerateSamplesError,
    InsufficientSamplesError,
    LearnerError,
    NonFiniteInputError,
    ShapeMismatchError,
    TargetOutOfRangeError,
)

__all__ = [
    "BoundsError",
    "DegenerateSamplesError",
    "InsufficientSamplesError",
    "LearnerError",
    "NonFiniteInputError",
    "ShapeMismatchError",
    "TargetOutOfRangeError",
]
