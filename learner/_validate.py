"""Input checks shared by every learner: each failure raises a named LearnerError."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray

from learner.errors import (
    BoundsError,
    InsufficientSamplesError,
    NonFiniteInputError,
    ShapeMismatchError,
    TargetOutOfRangeError,
)

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


def check_bounds(bounds: ArrayLike) -> FloatArray:
    """``bounds`` as a float (n, 2) array of [low, high] rows with low < high."""
    b = np.array(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 1:
        raise BoundsError(f"bounds must be an (n, 2) array of [low, high], got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise NonFiniteInputError(f"bounds must be finite, got {b.tolist()}")
    bad = np.flatnonzero(b[:, 0] >= b[:, 1])
    if bad.size:
        j = int(bad[0])
        raise BoundsError(
            f"bounds row {j} has low >= high: [{float(b[j, 0])!r}, {float(b[j, 1])!r}]; "
            "need low < high"
        )
    return b


def min_samples(n_params: int) -> int:
    """The fewest samples the learners take for ``n_params`` parameters: n + 2, so that a
    local plane (n + 1 coefficients) can be cross-validated."""
    return n_params + 2


_min_samples = min_samples


def check_samples(
    X: ArrayLike, y: ArrayLike, bounds: FloatArray, *, min_samples: int | None = None
) -> tuple[FloatArray, FloatArray]:
    """``X`` (m, n) inside ``bounds`` and ``y`` (m,), all finite, with m >= ``min_samples``."""
    n = bounds.shape[0]
    Xa = np.asarray(X, dtype=float)
    ya = np.asarray(y, dtype=float)
    if Xa.ndim != 2 or Xa.shape[1] != n:
        raise ShapeMismatchError(
            f"X must have shape (m, {n}) to match the bounds, got {Xa.shape}"
        )
    if ya.ndim != 1 or ya.shape[0] != Xa.shape[0]:
        raise ShapeMismatchError(
            f"y must have shape ({Xa.shape[0]},) to match X, got {ya.shape}"
        )
    need = _min_samples(n) if min_samples is None else min_samples
    if Xa.shape[0] < need:
        raise InsufficientSamplesError(
            f"need at least {need} samples (n + 2 for n = {n}), got {Xa.shape[0]}"
        )
    for name, arr in (("X", Xa), ("y", ya)):
        if not np.all(np.isfinite(arr)):
            idx = np.argwhere(~np.isfinite(arr))[0]
            raise NonFiniteInputError(
                f"{name}{list(map(int, idx))} is {float(arr[tuple(idx)])!r}; samples must be finite"
            )
    outside = (Xa < bounds[:, 0]) | (Xa > bounds[:, 1])
    if np.any(outside):
        i, j = map(int, np.argwhere(outside)[0])
        raise BoundsError(
            f"X[{i}, {j}] = {float(Xa[i, j])!r} lies outside the bounds "
            f"[{float(bounds[j, 0])!r}, {float(bounds[j, 1])!r}]"
        )
    return Xa, ya


def check_target(target: float, y: FloatArray, *, margin: float) -> float:
    """``target`` as a finite float within the scores' range widened by ``margin`` spans."""
    t = float(target)
    if not np.isfinite(t):
        raise NonFiniteInputError(f"target must be finite, got {target!r}")
    lo, hi = float(np.min(y)), float(np.max(y))
    span = max(hi - lo, 1e-12 * max(1.0, abs(lo), abs(hi)))
    if not (lo - margin * span <= t <= hi + margin * span):
        raise TargetOutOfRangeError(
            f"target {t!r} is outside the plausible range [{lo - margin * span:.6g}, "
            f"{hi + margin * span:.6g}] (scores seen span [{lo:.6g}, {hi:.6g}], "
            f"widened by {margin:g} spans)"
        )
    return t
