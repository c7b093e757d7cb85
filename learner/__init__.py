"""Rapid learning of task parameters from local models (Langsfeld, Kaipa, Gupta 2015).

Pure numpy/scipy/clarabel (and scikit-learn for the GP baselines); knows nothing of
robots.

>>> from learner import LocalModelLearner, search
>>> from learner.functions import schwefel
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
from learner.gpr import GreedyGPRLearner, SingleParameterGPRLearner
from learner.local import LocalModelLearner, Move, NoMoveError
from learner.search import Learner, SearchResult, search

__all__ = [
    "BoundsError",
    "DegenerateSamplesError",
    "GreedyGPRLearner",
    "InsufficientSamplesError",
    "Learner",
    "LearnerError",
    "LocalModelLearner",
    "Move",
    "NoMoveError",
    "NonFiniteInputError",
    "SearchResult",
    "ShapeMismatchError",
    "SingleParameterGPRLearner",
    "TargetOutOfRangeError",
    "search",
]
