"""Slope diagnostics (issue 16): how good is the slope of the learner's first move?

For a synthetic function the true derivative is known (central differences), so the first
move of each target can be compared with what a perfect slope would have done:

* the relative slope error ``|c_est - c_true| / |c_true|`` along the move's axis, in score
  units per normalised unit (``c_est`` is the move's own slope: predicted change over the
  move's length);
* whether the signs agree;
* whether the first move hit (the function at the proposed point within ``tol``);
* the *oracle* hit: the same base and axis, the true derivative, the move to the target
  (``Δu = (target - y_base) / c_true``, clipped to the bounds, never saturated): what a
  perfect slope would have given from the base the learner chose;
* the *best oracle* hit: whether any base and axis of the initial set reaches the target
  that way (the ceiling of single-parameter moves with exact tangent slopes).

Targets an initial sample already hits need no move and are left out. A move that is not a
single-parameter one (axis < 0) counts in the hit rate but not in the slope figures.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from learner.local import LocalModelLearner

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

__all__ = ["FirstMove", "SlopeDiagnosis", "diagnose_first_moves", "true_slopes"]

#: Central-difference step, a fraction of each parameter's span.
_FD_STEP = 1e-6


def true_slopes(
    f: Callable[[FloatArray], FloatArray], X: FloatArray, bounds: FloatArray
) -> FloatArray:
    """∂f/∂u at each row of ``X`` along each axis, (m, n), in score units per normalised
    unit (``u = (x - low) / (high - low)``), by central differences of the vectorised
    ``f`` ((k, n) points -> (k,) scores)."""
    m, n = X.shape
    span = bounds[:, 1] - bounds[:, 0]
    h = _FD_STEP * span
    P = np.repeat(X[:, None, :], n, axis=1)  # (m, n, n): row i, perturbed axis j
    eye = np.eye(n)[None] * h[None, :, None]
    fp = f((P + eye).reshape(-1, n)).reshape(m, n)
    fm = f((P - eye).reshape(-1, n)).reshape(m, n)
    return (fp - fm) / (2.0 * h) * span


@dataclass(frozen=True)
class FirstMove:
    """One target's first move against the truth (slopes per normalised unit)."""

    target: float
    base: int
    axis: int
    need: float  # target - y_base
    slope_est: float
    slope_true: float
    saturated: bool
    hit: bool
    oracle_hit: bool
    best_oracle_hit: bool


@dataclass(frozen=True)
class SlopeDiagnosis:
    """The summary of :func:`diagnose_first_moves` (see the module's docstring).

    Attributes:
        moves: targets diagnosed (those no initial sample hits).
        median_rel_error: median ``|c_est - c_true| / |c_true|`` over single-axis moves.
        sign_agreement: share of single-axis moves whose slope has the true sign.
        saturated_rate: share of first moves shortened by the error bound or the bounds.
        first_hit_rate: share of first moves landing within ``tol``.
        oracle_hit_rate: share where the learner's base and axis with the true slope hit.
        best_oracle_hit_rate: share where some base and axis with the true slope hit.
    """

    moves: int
    median_rel_error: float
    sign_agreement: float
    saturated_rate: float
    first_hit_rate: float
    oracle_hit_rate: float
    best_oracle_hit_rate: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _oracle_points(
    X: FloatArray, y: FloatArray, C: FloatArray, target: float, bounds: FloatArray
) -> FloatArray:
    """Per base and axis, the point the true slope ``C`` (m, n) sends to ``target``,
    clipped to the bounds: (m, n, n) points (NaN rows where the slope is 0)."""
    lo, hi = bounds[:, 0], bounds[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        du = (target - y)[:, None] / C
    U = (X - lo) / (hi - lo)
    u_new = np.clip(U + du, 0.0, 1.0)
    P = np.repeat(X[:, None, :], X.shape[1], axis=1)
    j = np.arange(X.shape[1])
    P[:, j, j] = lo + u_new * (hi - lo)
    P[~np.isfinite(du)] = np.nan
    return P


def diagnose_first_moves(
    learner: LocalModelLearner,
    f: Callable[[FloatArray], FloatArray],
    X0: FloatArray,
    y0: FloatArray,
    targets: FloatArray,
    tol: float,
) -> tuple[SlopeDiagnosis, list[FirstMove]]:
    """The first move of ``learner`` from ``(X0, y0)`` towards each target, against the
    true slopes of ``f`` (vectorised: (k, n) -> (k,)); see the module's docstring."""
    bounds = learner.bounds
    C = true_slopes(f, X0, bounds)
    rows: list[FirstMove] = []
    for t in np.asarray(targets, dtype=float).tolist():
        if np.min(np.abs(y0 - t)) <= tol:
            continue
        x = learner.propose(X0, y0, t)
        mv = learner.last_move
        assert mv is not None
        hit = bool(abs(float(f(x[None])[0]) - t) <= tol)
        P = _oracle_points(X0, y0, C, t, bounds)
        ok = np.isfinite(P[..., 0])
        vals = np.full(ok.shape, np.nan)
        vals[ok] = f(P[ok])
        oracle_hits = np.abs(vals - t) <= tol
        i, j = mv.base, mv.axis
        single = j >= 0 and mv.delta_u != 0.0
        est = (mv.predicted - y0[i]) / mv.delta_u if single else float("nan")
        rows.append(FirstMove(
            target=t, base=i, axis=j, need=float(t - y0[i]), slope_est=float(est),
            slope_true=float(C[i, j]) if j >= 0 else float("nan"),
            saturated=bool(mv.saturated), hit=hit,
            oracle_hit=bool(oracle_hits[i, j]) if j >= 0 else False,
            best_oracle_hit=bool(np.any(oracle_hits)),
        ))
    single_rows = [r for r in rows if r.axis >= 0 and np.isfinite(r.slope_est)]
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.array([abs(r.slope_est - r.slope_true) / abs(r.slope_true)
                        for r in single_rows])
    sign = np.array([np.sign(r.slope_est) == np.sign(r.slope_true) for r in single_rows])

    def share(flags: list[bool] | NDArray[np.bool_]) -> float:
        return float(np.mean(flags)) if len(flags) else float("nan")

    summary = SlopeDiagnosis(
        moves=len(rows),
        median_rel_error=float(np.median(rel)) if rel.size else float("nan"),
        sign_agreement=share(sign),
        saturated_rate=share([r.saturated for r in rows]),
        first_hit_rate=share([r.hit for r in rows]),
        oracle_hit_rate=share([r.oracle_hit for r in rows]),
        best_oracle_hit_rate=share([r.best_oracle_hit for r in rows]),
    )
    logger.debug("slope diagnosis over %d first moves: %s", len(rows), summary)
    return summary, rows
