"""The search loop of Algorithm 1: propose, evaluate, append, until a hit or ``max_iter``."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from learner.errors import LearnerError, NonFiniteInputError

FloatArray = NDArray[np.float64]

__all__ = [
    "BatchLearner",
    "BatchSearchResult",
    "Learner",
    "SearchResult",
    "constant_liar_batch",
    "search",
    "search_batch",
]

logger = logging.getLogger(__name__)


class Learner(Protocol):
    """What :func:`search` needs of a learner."""

    bounds: FloatArray

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray: ...


@dataclass
class SearchResult:
    """Outcome of :func:`search`.

    Attributes:
        iterations: new evaluations made (0 when an initial sample was already a hit).
        success: a sample within ``tol`` of the target was found.
        x, y: the hit (or, on failure, the sample closest to the target).
        X, Y: every sample, initial ones first, in evaluation order.
        proposal_s: wall time of each ``propose`` call, seconds.
        error: the learner's error that ended the search early, if any.
    """

    iterations: int
    success: bool
    x: FloatArray
    y: float
    X: FloatArray
    Y: FloatArray
    target: float
    tol: float
    proposal_s: list[float] = field(default_factory=list)
    error: str | None = None


_R = TypeVar("_R", bound="SearchResult")


def _finish(result: _R, success: bool, hit: int | None) -> _R:
    """``result`` closed: its hit (or, without one, the sample nearest the target)."""
    k = int(np.argmin(np.abs(result.Y - result.target))) if hit is None else hit
    result.success = success
    result.x, result.y = result.X[k].copy(), float(result.Y[k])
    return result


def search(
    f: Callable[[FloatArray], float],
    X0: ArrayLike,
    y0: ArrayLike,
    target: float,
    tol: float,
    learner: Learner,
    max_iter: int = 50,
    *,
    new_only: bool = False,
) -> SearchResult:
    """Look for a point ``x`` with ``|f(x) - target| <= tol``, starting from ``(X0, y0)``.

    ``f`` maps an (n,) point to a float. Each iteration asks ``learner.propose`` for a
    point, evaluates it and appends it; stops at the first hit or after ``max_iter``
    evaluations. A learner error on bad input propagates; a learner that cannot move any
    more (:class:`~learner.local.NoMoveError`) ends the search as a failure.

    ``new_only`` is issue 15's new-pour rule: only a new evaluation within ``tol`` counts,
    never an initial sample (the paper's rule, the default, counts an initial hit as 0).
    """
    if not (np.isfinite(tol) and tol > 0):
        raise LearnerError(f"tol must be a positive finite number, got {tol!r}")
    if int(max_iter) < 0:
        raise LearnerError(f"max_iter must be >= 0, got {max_iter!r}")
    X = np.array(X0, dtype=float)
    Y = np.array(y0, dtype=float)
    if not np.isfinite(target):
        raise NonFiniteInputError(f"target must be finite, got {target!r}")
    result = SearchResult(0, False, X[0] if len(X) else np.zeros(0), np.nan, X, Y, target, tol)

    def finish(success: bool, hit: int | None = None) -> SearchResult:
        return _finish(result, success, hit)

    if not new_only and Y.size and np.min(np.abs(Y - target)) <= tol:
        logger.info("search: a sample already lies within %g of target %g", tol, target)
        return finish(True)
    from learner.local import NoMoveError

    for it in range(1, int(max_iter) + 1):
        t0 = time.perf_counter()
        try:
            x = np.asarray(learner.propose(result.X, result.Y, target), dtype=float)
        except NoMoveError as exc:
            logger.warning("search aborted after %d evaluation(s): %s", it - 1, exc)
            result.error = str(exc)
            return finish(False)
        result.proposal_s.append(time.perf_counter() - t0)
        y = float(f(x))
        if not np.isfinite(y):
            raise NonFiniteInputError(f"f({x.tolist()}) returned {y!r}")
        result.X = np.vstack([result.X, x])
        result.Y = np.append(result.Y, y)
        result.iterations = it
        logger.debug("search evaluation %d: f(%s) = %g (target %g)", it, x.tolist(), y, target)
        if abs(y - target) <= tol:
            logger.info("search: target %g hit within %g after %d evaluation(s)", target, tol, it)
            return finish(True, result.Y.size - 1)
    logger.info("search: target %g not hit within %g in %d evaluation(s)", target, tol,
                result.iterations)
    return finish(False)


class BatchLearner(Learner, Protocol):
    """A learner that proposes several points at once (:meth:`~learner.local.
    LocalModelLearner.propose_batch`)."""

    def propose_batch(self, X: ArrayLike, y: ArrayLike, target: float,
                      k: int) -> FloatArray: ...


@dataclass
class BatchSearchResult(SearchResult):
    """Outcome of :func:`search_batch`: a :class:`SearchResult` whose ``iterations`` are
    the evaluations made (pours spent), and

    Attributes:
        rounds: rounds of (up to) ``k`` simultaneous evaluations (0 when an initial sample
            was already a hit): the wall time with ``k`` cells is proportional to it.
        k: the batch size asked for.
        liar: the batches came from sequential proposals with constant-liar fantasies
            (see :func:`search_batch`), not from ``propose_batch``.
        batch_sizes: the points evaluated in each round (< ``k`` when the learner had
            fewer moves).
    """

    rounds: int = 0
    k: int = 1
    liar: bool = False
    batch_sizes: list[int] = field(default_factory=list)


def constant_liar_batch(learner: Learner, X: FloatArray, Y: FloatArray, target: float,
                        k: int) -> FloatArray:
    """``k`` points from a learner that proposes one at a time: after each proposal the
    point is appended to a copy of the data with a *lie* for its score, the measured score
    nearest the target so far (the pour is assumed to land no closer than the best one
    did, so the next proposal looks elsewhere). Stops early, with fewer rows, when a
    proposal repeats a point of the batch or the learner cannot move any more after the
    first point (:class:`~learner.local.NoMoveError` on the first propagates)."""
    from learner.local import NoMoveError

    lie = float(Y[int(np.argmin(np.abs(Y - target)))])
    Xf, Yf = X, Y
    points: list[FloatArray] = []
    for j in range(k):
        try:
            x = np.asarray(learner.propose(Xf, Yf, target), dtype=float)
        except NoMoveError:
            if j == 0:
                raise
            break
        if any(np.array_equal(x, p) for p in points):
            break
        points.append(x)
        Xf, Yf = np.vstack([Xf, x]), np.append(Yf, lie)
    return np.vstack(points)


def search_batch(
    f: Callable[[FloatArray], float],
    X0: ArrayLike,
    y0: ArrayLike,
    target: float,
    tol: float,
    learner: Learner,
    k: int,
    max_rounds: int = 50,
    *,
    new_only: bool = False,
    evaluate: Callable[[FloatArray], ArrayLike] | None = None,
    liar: bool | None = None,
) -> BatchSearchResult:
    """:func:`search` with ``k`` cells: each round asks for ``k`` points, evaluates them
    all (the cells pour at once), appends every outcome, and stops at the end of the first
    round with a hit (the hit reported is the round's point nearest the target), or after
    ``max_rounds`` rounds. ``k = 1`` is :func:`search` (the same proposals and counts).

    The points come from ``learner.propose_batch(X, Y, target, k)`` when the learner has
    one (the local-model learner: k moves of k distinct models); otherwise, or with
    ``liar=True``, from :func:`constant_liar_batch` (k sequential proposals whose earlier
    outcomes are unknown, stood in for by the best score so far); ``liar=False`` with a
    learner without ``propose_batch`` is refused.

    ``evaluate`` maps a (k', n) array of points to their k' scores at once (the cells; e.g.
    :class:`learner.batch.ThreadedCells`); None evaluates ``f`` on each row in turn.
    ``new_only`` as in :func:`search`. ``proposal_s`` holds one time per round (the whole
    batch's proposal).
    """
    if not (np.isfinite(tol) and tol > 0):
        raise LearnerError(f"tol must be a positive finite number, got {tol!r}")
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise LearnerError(f"k must be an integer >= 1, got {k!r}")
    if int(max_rounds) < 0:
        raise LearnerError(f"max_rounds must be >= 0, got {max_rounds!r}")
    has_batch = callable(getattr(learner, "propose_batch", None))
    if liar is False and not has_batch:
        raise LearnerError(f"{type(learner).__name__} has no propose_batch and liar=False")
    use_liar = (not has_batch) if liar is None else bool(liar)
    X = np.array(X0, dtype=float)
    Y = np.array(y0, dtype=float)
    if not np.isfinite(target):
        raise NonFiniteInputError(f"target must be finite, got {target!r}")
    result = BatchSearchResult(0, False, X[0] if len(X) else np.zeros(0), np.nan, X, Y,
                               target, tol, k=int(k), liar=use_liar)

    def finish(success: bool, hit: int | None = None) -> BatchSearchResult:
        return _finish(result, success, hit)

    if not new_only and Y.size and np.min(np.abs(Y - target)) <= tol:
        logger.info("search_batch: a sample already lies within %g of target %g", tol, target)
        return finish(True)
    from learner.local import NoMoveError

    for rnd in range(1, int(max_rounds) + 1):
        t0 = time.perf_counter()
        try:
            if use_liar:
                P = constant_liar_batch(learner, result.X, result.Y, target, int(k))
            else:
                propose_batch = learner.propose_batch  # type: ignore[attr-defined]
                P = np.asarray(propose_batch(result.X, result.Y, target, int(k)),
                               dtype=np.float64)
        except NoMoveError as exc:
            logger.warning("search_batch aborted after %d round(s): %s", rnd - 1, exc)
            result.error = str(exc)
            return finish(False)
        result.proposal_s.append(time.perf_counter() - t0)
        P = np.atleast_2d(P)
        values: FloatArray = (np.asarray(evaluate(P), dtype=np.float64) if evaluate is not None
                              else np.array([float(f(x)) for x in P], dtype=np.float64))
        if values.shape != (P.shape[0],):
            raise LearnerError(f"evaluate returned shape {values.shape} for {P.shape[0]} points")
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise NonFiniteInputError(f"f({P[i].tolist()}) returned {values[i]!r}")
        first = result.Y.size
        result.X = np.vstack([result.X, P])
        result.Y = np.append(result.Y, values)
        result.iterations += P.shape[0]
        result.rounds = rnd
        result.batch_sizes.append(int(P.shape[0]))
        miss = np.abs(values - target)
        logger.debug("search_batch round %d: %d point(s), nearest miss %g (target %g)", rnd,
                     P.shape[0], float(miss.min()), target)
        if miss.min() <= tol:
            logger.info("search_batch: target %g hit within %g in round %d (%d evaluations)",
                        target, tol, rnd, result.iterations)
            return finish(True, first + int(np.argmin(miss)))
    logger.info("search_batch: target %g not hit within %g in %d round(s)", target, tol,
                result.rounds)
    return finish(False)
