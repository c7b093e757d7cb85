"""Synthetic test functions on (m, n) arrays of points in [-1, 1]^n.

The paper's eq. (11) prints ``c x_i sqrt(sin|c x_i|)``, a transcription error for the
standard Schwefel term ``x sin(sqrt|x|)``: here the standard term, with ``x`` in [-1, 1]
scaled by ``c`` onto Schwefel's usual domain [-500, 500]. The paper's second function is
lost; :func:`rastrigin` and :func:`sum_of_sines` stand in as further landscapes.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rastrigin", "schwefel", "sum_of_sines"]

logger = logging.getLogger(__name__)


def _points(X: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(X, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise ValueError(f"expected an (m, n) array of points, got shape {arr.shape}")
    return arr


def schwefel(X: ArrayLike, c: float = 500.0) -> NDArray[np.float64]:
    """``z(x) = 1/(2c) Σ_i c x_i sin(sqrt|c x_i|)`` for each row of ``X`` (shape (m, n)).

    Range about ±0.42 n (±2.1 in 5-D) on [-1, 1]^n. Separable, smooth, with about 3.5
    oscillations per half-axis at c = 500.
    """
    cx = c * _points(X)
    return np.sum(cx * np.sin(np.sqrt(np.abs(cx))), axis=1) / (2.0 * c)


def rastrigin(X: ArrayLike, a: float = 10.0, freq: float = 2.0) -> NDArray[np.float64]:
    """Scaled Rastrigin ``Σ_i x_i² - cos(2π freq x_i) / a`` (shape (m,)); non-separable in effect
    only through the sum, with ``freq`` oscillations per unit."""
    x = _points(X)
    return np.sum(x**2 - np.cos(2.0 * np.pi * freq * x) / a, axis=1)


def sum_of_sines(X: ArrayLike, freq: float = 1.5) -> NDArray[np.float64]:
    """A non-separable landscape: ``Σ_i sin(π freq (x_i + x_{i+1}))`` (cyclic), shape (m,)."""
    x = _points(X)
    return np.sum(np.sin(np.pi * freq * (x + np.roll(x, -1, axis=1))), axis=1)
