"""Rapid learning of task parameters from local models (Langsfeld, Kaipa, Gupta 2015).

Pure numpy/scipy/clarabel (and scikit-learn for the GP baselines); knows nothing of
robots.

>>> from learner import LocalModelLearner, search
>>> from learner.functions import schwefel
"""

import logging

from learner._validate import min_samples
from learner.errors import (
    BoundsError,
    DegenerateSamplesError,
    InsufficientSamplesError,
    LearnerError,
    NonFiniteInputError,
    ShapeMismatchError,
    TargetOutOfRangeError,
)
from learner.local import LocalModelLearner, Move, NoMoveError
from learner.search import (
    BatchLearner,
    BatchSearchResult,
    Learner,
    SearchResult,
    search,
    search_batch,
)

TYPE_CHECKING = False
if TYPE_CHECKING:
    from learner.gpr import GreedyGPRLearner, SingleParameterGPRLearner


def __getattr__(name: str) -> object:
    # The GP baselines pull in scikit-learn (about a second to import): load on first use.
    if name in ("GreedyGPRLearner", "SingleParameterGPRLearner"):
        from learner import gpr

        return getattr(gpr, name)
    raise AttributeError(f"module 'learner' has no attribute {name!r}")


__all__ = [
    "BatchLearner",
    "BatchSearchResult",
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
    "min_samples",
    "search",
    "search_batch",
]

logger = logging.getLogger(__name__)
