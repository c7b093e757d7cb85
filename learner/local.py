"""Model exploration (paper section III-C): single-parameter moves from local models."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from learner._validate import check_bounds, check_samples, check_target
from learner.errors import LearnerError
from learner.local_models import (
    BoundData,
    Divergence,
    EmptyAnnulus,
    LooFitness,
    ModelOptions,
    ModelSet,
    loo_errors,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

Selection = Literal["bound", "bound_plus_miss", "probability"]
Moves = Literal["single", "gradient-when-saturated"]
BatchBases = Literal["distinct", "ranked"]
CurveMoves = Literal["never", "auto", "always"]
LineExtremum = Literal["secant", "vertex"]

#: ``curve_moves="auto"``: the least held-out R² of the additive model for moves along its
#: curve (measured on 5-D Schwefel, seed 0: R² 0.37 at 50 samples, where curve moves took
#: 3.35 mean iterations against 1.96 for tangent moves, and >= 0.91 from 100, where they
#: took 0.92 / 0.65 / 0.41 / 0.41 at 100 / 200 / 400 / 1000 against 1.03 / 0.80 / 0.60 /
#: 0.50).
_CURVE_MIN_R2 = 0.9
#: The fractions of the full (unsaturated) move ``(y_d − y_i)/c`` that
#: ``selection="probability"`` weighs against eq. (9)'s saturated move, per base and axis.
_PROBABILITY_FRACTIONS = (0.25, 0.5, 0.75, 1.0)
LineSlope = Literal["lstsq", "nearest", "bracket", "quadratic"]

#: A candidate within this distance (normalised units) of an evaluated point is that point,
_SAME_POINT_U = 1e-9
#: ... or within this fraction of its own move length (nothing new to learn there). At 400
#: Schwefel samples a saturated move was otherwise re-tried at nearly the same place:
#: 1.79 -> 1.37 mean iterations; fractions 0.02-0.3 measured alike.
_SAME_POINT_FRACTION = 0.15
#: The default ``noise_allowance``: the plane error two noisy measurements (the base's and
#: the annulus point's) explain, √2 σ, one standard deviation of their difference.
_NOISE_ALLOWANCE = float(np.sqrt(2.0))

__all__ = ["Candidates", "LocalModelLearner", "Move", "NoMoveError", "merge_repeats"]

logger = logging.getLogger(__name__)


class NoMoveError(LearnerError):
    """Every single-parameter move is blocked (zero slope, at a bound, or already evaluated)."""


@dataclass(frozen=True)
class Candidates:
    """Every single-parameter move of eq. (9), as (m, n) arrays (normalised units).

    Attributes:
        delta_u: the move from base i along axis j, after saturation and the bounds.
        full_u: the unsaturated move ``(y_d - y_i) / c_ij`` (inf where c = 0).
        limit_u: eq. (9)'s saturation, where ``E`` along the axis reaches ``e_max``.
        slope: the slope used, ``b`` of a line-set where one exists, else the plane's ``a``.
        line_set: whether the slope came from a line-set.
        predicted: the model's score at the move.
        error_bound: ``E(Δ)`` at the move.
        valid: a real move (finite, non-zero, non-zero slope).
        e_max: the threshold used.
        slope_sd: the slope's standard deviation under noise (None noise-free).
        linear_weight, weight: the bound's ν and ω used per move (a line-set's ν is 0, its
            ω the larger of the plane's and the line's curvature).
        curve: the move follows the additive model's curve (``curve_moves``), its error
            bound the model's held-out RMS error (None: no curve moves).
    """

    delta_u: FloatArray
    full_u: FloatArray
    limit_u: FloatArray
    slope: FloatArray
    line_set: NDArray[np.bool_]
    predicted: FloatArray
    error_bound: FloatArray
    valid: NDArray[np.bool_]
    e_max: float
    slope_sd: FloatArray | None = None
    linear_weight: FloatArray | None = None
    weight: FloatArray | None = None
    curve: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class Move:
    """The chosen move: from base sample ``base`` along parameter ``axis``.

    Attributes:
        x: the proposed point in the caller's units.
        base: index of the base sample.
        axis: the parameter changed.
        delta_u: the change in normalised units.
        predicted: the model's predicted score at ``x``.
        error_bound: ``E(Δx)`` of eq. (6) at the move.
        saturated: eq. (9)'s saturation at ``sqrt(e_max / ω_j)`` (or a bound) shortened it.
        line_set: the slope came from a line-set fit (eq. 10) rather than the plane.
        noise_sd: the standard deviation the noise adds to ``predicted`` (the base's
            score and the slope over the move), 0 noise-free.
        repeat: a re-measurement of the near-miss sample ``base`` (``x`` is that sample,
            ``axis`` -1, ``delta_u`` 0, ``predicted`` the mean of its measurements).
    """

    x: FloatArray
    base: int
    axis: int
    delta_u: float
    predicted: float
    error_bound: float
    saturated: bool
    line_set: bool
    repeat: bool = False
    noise_sd: float = 0.0


class LocalModelLearner:
    """The paper's learner: local linear models in adaptive neighbourhoods, divergence
    models, and single-parameter moves from any earlier sample (eq. 9, line-sets eq. 10).

    Args:
        bounds: (n, 2) array of [low, high] per parameter, low < high.
        e_max: the error-bound threshold of eq. (9), in score units: a move is saturated
            where ``E(Δx)`` would exceed it. The success tolerance is a good value (a move
            is then never longer than the model can vouch for to within the tolerance);
            None means ``e_max_fraction`` of the span of the scores seen.
        e_max_fraction: see ``e_max``.
        options: the model generation's options (:class:`~learner.local_models.
            ModelOptions`, whose defaults are this learner's); the keywords below, when
            given, override single fields of it:
        loo_fitness: Algorithm 2's neighbourhood score, ``"mean"`` or the paper's ``"sum"``
            of squared leave-one-out errors.
        annulus_factor: β of eq. (4) as a multiple of the neighbourhood size (> 1).
        empty_annulus: ``"expand"``, ``"loo"`` or ``"zero"``.
        divergence: ``"affine"`` (ν|Δ| + ωΔ²) or the paper's ``"quadratic"`` (ωΔ²).
        bound_data: the errors the bound covers: the paper's ``"annulus"`` or
            ``"annulus+loo"`` (also the neighbourhood's leave-one-out errors).
        selection: how the best move over all bases and axes is chosen.
            ``"bound"`` is the paper's literal rule: the smallest error bound ``E(Δx)``.
            ``"bound_plus_miss"`` minimises ``E(Δx) + |y_d - F(x)|``, the bound plus the
            miss the model still predicts after saturation: a pessimistic estimate of the
            distance to the target. ``"probability"`` takes the prediction's error as
            Gaussian, with standard deviation ``E(Δx) / sigma_factor`` (and, under noise,
            the anchor's and the slope's over the move), and chooses the (base, axis, length)
            with the highest chance of landing within ``tol``; the length is eq. (9)'s
            saturated move or 1/4, 1/2, 3/4 or all of the full move, so a move may go past
            the saturation when the bound says the gain is worth the risk. Default
            ``"probability"`` (measured: see ``plane_error``).
        sigma_factor: with ``"probability"``, how many standard deviations the bound
            ``E`` is taken to be.
        plane_error: with ``"probability"``, the relative standard deviation of a plane
            move's predicted change (not a line-set's): on 5-D Schwefel at 50-1000 samples
            the planes' slopes err by about their own size (median |a − ∂f| ≈ median
            |∂f|, sign wrong in half), which the bound does not rank (Spearman ≈ 0).
            Default 1.0 with ``sigma_factor`` 2, measured (seeds 0-5, 51 targets, sizes
            50 / 100 / 200 / 400 / 1000): 2.28 / 1.82 / 1.22 / 1.13 / 1.10 mean iterations
            against 2.19 / 2.31 / 1.28 / 1.11 / 1.37 for ``"bound_plus_miss"`` (1 target
            unhit in 50 evaluations against 3); ``plane_error`` 0 (the bound alone) was worse
            than ``"bound_plus_miss"`` at 50-100 (2.17-2.20 against 1.86 at 50, seeds 0-2).
            The pour campaigns keep ``"bound_plus_miss"`` (not measured on the pour).
        tol: the success tolerance ``"probability"`` aims for (score units); None: ``e_max``
            (the benchmark and the campaigns pass e_max = tol).
        moves: ``"single"``, the paper's single-parameter moves, or
            ``"gradient-when-saturated"``: when every single-parameter move is saturated,
            also the multi-parameter move of least affine bound that reaches the target
            (Δ_j ∝ max(0, λ|a_j| − ν_j)/ω_j along the plane's slopes, shortened to
            ``E = e_max``), taken when the selection rule scores it better
            (:attr:`Move.axis` -2; such a point has no line-set with its base).
        line_slope: how a line-set's slope ``b`` is fitted: ``"lstsq"`` (the paper's best-fit
            line through the base and its line-set), ``"nearest"`` (the secant through the
            base and the nearest line-set point), ``"bracket"`` (the secant to the nearest
            line-set point whose score lies across the target from the base's, else the
            nearest: regula falsi along the line) or ``"quadratic"`` (the slope from the
            base to where the parabola through the base and its two nearest line points
            meets the target; with one line point, ``"bracket"``).
        line_extremum: where the parabola through a base and its two nearest line points
            turns before meeting the target, ``"secant"`` moves by :attr:`line_slope`'s
            fallback secant (nearly flat there, so a long move past the turn) and
            ``"vertex"`` moves to the parabola's vertex, the line's best point, or not at
            all along that line when the vertex lies away from the target.
        line_trust: a line-set move goes at most this many times the distance from its
            base to the nearest line point (its secant's baseline): a secant through a
            short probe is the derivative at the base, not the slope far along the line
            (None: no limit, the paper's).
        family_penalty: a move's score gains this many ``e_max`` (with ``"probability"``:
            this much ``-log`` chance) per other point of its base's family, the samples
            joined to it by line-sets (each earlier move's point and its base), so that a
            search that keeps missing around one sample tries another (0: the paper's).
        target_margin: targets beyond the seen scores' range by more than this many spans
            are rejected as implausible.
        incremental: reuse models across calls whose data extend earlier data, rebuilding
            only what new samples touch (the same models; much cheaper).
        noise_std: the measurement noise σ (standard deviation, score units): 0, the
            default, is the noise-free learner (the paper's); a positive value is a known σ;
            None estimates it from the data at every proposal (:meth:`noise_estimate`).
            With σ > 0 the bound covers only the plane errors beyond ``noise_allowance·σ``
            (:attr:`~learner.local_models.ModelOptions.noise_allowance`), a move starts
            from the sample's denoised score (:meth:`denoised`), a line-set's secant and
            the plane's slope are combined by inverse variance (:meth:`candidates`), every
            move's estimated error counts the noise of its start and its slope
            (:attr:`Move.noise_sd`), and a near-miss may be measured again
            (``max_repeats``).
        noise_allowance: the multiple of σ of a plane error that noise explains: two
            noisy measurements differ by √2·σ in standard deviation.
        step_error: the relative error of the change a move asks of its base's score: each
            move's score gains ``step_error · |F(x) − y_base|``, so a short move from a
            sample near the target beats a long one whose bound (fitted to noisy
            neighbours) claims the same accuracy. 0 (the default): the paper's rule.
        curve_moves: with ``slope="additive"`` (where the additive model switched itself
            on), a single-parameter move goes to where the additive model's curve along
            the axis meets the target (the root nearest the base), with the model's
            leave-one-out RMS error as its error bound, instead of along the tangent with
            the annulus bound (which on Schwefel saturates 59-92 % of first moves even with
            a slope within 7 % of the truth). ``"auto"`` (the default) does so only when
            the model's held-out R² is at least ``curve_min_r2``; ``"always"`` whenever
            it is on; ``"never"``: the tangent moves of eq. (9). Measured on 5-D Schwefel
            (51 targets x 3 seeds, mean iterations at 50 / 100 / 200 / 400 / 1000):
            ``"never"`` 1.96 / 1.03 / 0.80 / 0.60 / 0.50 (with ``plane_error`` 0; 1.57 /
            1.16 / 0.95 / 0.63 / 0.56 with 1), ``"always"`` 3.35 / 0.92 / 0.65 / 0.41 /
            0.41 (``plane_error`` 0: at 50 samples, R² 0.37, a confident curve move that
            misses sends the search astray), ``"auto"`` 1.57 / 0.88 / 0.60 / 0.35 / 0.32
            (``plane_error`` 1, which then charges tangent moves only).
        curve_min_r2: see ``curve_moves``.
        max_repeats: how often a sample may be measured again (σ > 0 only): when the
            sample nearest the target lies within ``e_max + 2σ`` of it and a new
            measurement there is likelier to land within ``e_max`` than the best move (the
            move's gain is below what the noise and its bound take away), the learner
            proposes that sample again (0: never).
        batch_bases: how :meth:`propose_batch` picks its k points from the ranked moves:
            ``"distinct"`` (the default), the best move of each of k distinct base samples
            (k local models); ``"ranked"``, the k best moves whatever their base (often
            one model's moves along several axes). Measured (search_batch on 5-D
            Schwefel, 51 targets, seeds 0-2, tol 0.005, selection 'bound_plus_miss'),
            mean rounds distinct / ranked:
            size 50 k=2 1.56 / 1.53, k=4 1.35 / 1.33; 200 k=2 1.29 / 1.09, k=4 1.15 /
            0.97; 1000 k=2 0.92 / 1.16 (ranked: 1 failure), k=4 0.79 / 0.56. Ranked is
            better on the mean in 5 of 6 but alone failed a target; distinct, the issue's
            rule, never did.

    Repeated samples (the same x more than once) are averaged into one sample whose score
    is the mean and whose noise is σ/√count before any model is built, so duplicates
    never make a fit singular; without duplicates the data reach the models untouched.

    Defaults, measured with ``baxter-pour bench learner`` on 5-D Schwefel (mean iterations
    over 51 targets × 3 seeds at sizes 25 / 50 / 200, e_max = tol = 0.005): the paper's
    literal choices (``"sum"``, ``"quadratic"``, ``"bound"``, ``"lstsq"``) need several
    times more pours — ``"bound"`` alone took 3.7 / 6.8 (5 failures) against 2.3 / 2.6 for
    ``"bound_plus_miss"``; the quadratic bound underestimates the error of small moves by
    two orders of magnitude where neighbourhoods are wider than the function's features
    (the plane's slope is itself wrong, so the error grows linearly), and the affine bound
    cut 200 samples from 1.80 to 1.38; line slopes ``"nearest"``/``"bracket"`` beat
    ``"lstsq"`` (2.8 vs 3.1 at 50) and ``"quadratic"`` trims the tail; ``"mean"`` and
    ``"sum"`` and β ∈ [2, 3] differ by less than the seed-to-seed spread; e_max = tol
    beat 0.5·tol (tail failures) and 3·tol; ``"annulus+loo"`` was worse on Schwefel
    (1.52 vs 1.34 at 200) but better on the simulated pour, where the campaign uses it.
    """

    def __init__(
        self,
        bounds: ArrayLike,
        e_max: float | None = None,
        *,
        e_max_fraction: float = 0.05,
        options: ModelOptions | None = None,
        loo_fitness: LooFitness | None = None,
        annulus_factor: float | None = None,
        empty_annulus: EmptyAnnulus | None = None,
        divergence: Divergence | None = None,
        bound_data: BoundData | None = None,
        selection: Selection = "probability",
        line_slope: LineSlope = "quadratic",
        target_margin: float = 1.0,
        incremental: bool = True,
        noise_std: float | None = 0.0,
        noise_allowance: float = _NOISE_ALLOWANCE,
        max_repeats: int = 2,
        step_error: float = 0.0,
        moves: Moves = "single",
        sigma_factor: float = 2.0,
        tol: float | None = None,
        batch_bases: BatchBases = "distinct",
        line_extremum: LineExtremum = "secant",
        line_trust: float | None = None,
        plane_error: float = 1.0,
        family_penalty: float = 0.0,
        curve_moves: CurveMoves = "auto",
        curve_min_r2: float = _CURVE_MIN_R2,
    ) -> None:
        self.bounds = check_bounds(bounds)
        if batch_bases not in ("distinct", "ranked"):
            raise LearnerError(f"batch_bases must be 'distinct' or 'ranked', got {batch_bases!r}")
        self.batch_bases: BatchBases = batch_bases
        if not (np.isfinite(step_error) and step_error >= 0):
            raise LearnerError(f"step_error must be a finite number >= 0, got {step_error!r}")
        self.step_error = float(step_error)
        if curve_moves not in ("never", "auto", "always"):
            raise LearnerError(
                f"curve_moves must be 'never', 'auto' or 'always', got {curve_moves!r}")
        if not (np.isfinite(curve_min_r2) and curve_min_r2 <= 1.0):
            raise LearnerError(f"curve_min_r2 must be a finite number <= 1, got {curve_min_r2!r}")
        self.curve_moves: CurveMoves = curve_moves
        self.curve_min_r2 = float(curve_min_r2)
        if noise_std is not None and not (np.isfinite(noise_std) and noise_std >= 0):
            raise LearnerError(f"noise_std must be a finite number >= 0 or None, got {noise_std!r}")
        if not (np.isfinite(noise_allowance) and noise_allowance >= 0):
            raise LearnerError(f"noise_allowance must be >= 0, got {noise_allowance!r}")
        if int(max_repeats) != max_repeats or max_repeats < 0:
            raise LearnerError(f"max_repeats must be an integer >= 0, got {max_repeats!r}")
        self.noise_std = noise_std
        self.noise_allowance = float(noise_allowance)
        self.max_repeats = int(max_repeats)
        if e_max is not None and not (np.isfinite(e_max) and e_max > 0):
            raise LearnerError(f"e_max must be a finite positive number, got {e_max!r}")
        if not (np.isfinite(e_max_fraction) and e_max_fraction > 0):
            raise LearnerError(f"e_max_fraction must be positive, got {e_max_fraction!r}")
        if selection not in ("bound", "bound_plus_miss", "probability"):
            raise LearnerError(
                "selection must be 'bound', 'bound_plus_miss' or 'probability', "
                f"got {selection!r}"
            )
        if moves not in ("single", "gradient-when-saturated"):
            raise LearnerError(
                f"moves must be 'single' or 'gradient-when-saturated', got {moves!r}"
            )
        if line_extremum not in ("secant", "vertex"):
            raise LearnerError(
                f"line_extremum must be 'secant' or 'vertex', got {line_extremum!r}"
            )
        self.line_extremum: LineExtremum = line_extremum
        if not (np.isfinite(family_penalty) and family_penalty >= 0):
            raise LearnerError(
                f"family_penalty must be a finite number >= 0, got {family_penalty!r}")
        self.family_penalty = float(family_penalty)
        if not (np.isfinite(plane_error) and plane_error >= 0):
            raise LearnerError(f"plane_error must be a finite number >= 0, got {plane_error!r}")
        self.plane_error = float(plane_error)
        if line_trust is not None and not (np.isfinite(line_trust) and line_trust > 0):
            raise LearnerError(f"line_trust must be a finite number > 0 or None, "
                               f"got {line_trust!r}")
        self.line_trust = None if line_trust is None else float(line_trust)
        if not (np.isfinite(sigma_factor) and sigma_factor > 0):
            raise LearnerError(f"sigma_factor must be a finite number > 0, got {sigma_factor!r}")
        if tol is not None and not (np.isfinite(tol) and tol > 0):
            raise LearnerError(f"tol must be a finite positive number or None, got {tol!r}")
        self.moves: Moves = moves
        self.sigma_factor = float(sigma_factor)
        self.tol = None if tol is None else float(tol)
        if line_slope not in ("lstsq", "nearest", "bracket", "quadratic"):
            raise LearnerError(
                "line_slope must be 'lstsq', 'nearest', 'bracket' or 'quadratic', "
                f"got {line_slope!r}"
            )
        if not (np.isfinite(target_margin) and target_margin >= 0):
            raise LearnerError(f"target_margin must be >= 0, got {target_margin!r}")
        overrides: dict[str, Any] = {
            k: v
            for k, v in (
                ("loo_fitness", loo_fitness),
                ("annulus_factor", annulus_factor),
                ("empty_annulus", empty_annulus),
                ("divergence", divergence),
                ("bound_data", bound_data),
            )
            if v is not None
        }
        try:
            self.options = dataclasses.replace(options or ModelOptions(), **overrides)
        except ValueError as exc:
            raise LearnerError(str(exc)) from exc
        self.e_max = e_max
        self.e_max_fraction = e_max_fraction
        self.selection: Selection = selection
        self.line_slope: LineSlope = line_slope
        self.target_margin = target_margin
        self.incremental = incremental
        self._cache: list[ModelSet] = []
        self.last_move: Move | None = None
        #: The moves of the last :meth:`propose` (one) or :meth:`propose_batch` call.
        self.last_moves: list[Move] = []

    @property
    def n(self) -> int:
        return int(self.bounds.shape[0])

    def __repr__(self) -> str:
        return (
            f"LocalModelLearner(n={self.n}, e_max={self.e_max}, options={self.options}, "
            f"selection={self.selection!r}, line_slope={self.line_slope!r}, "
            f"noise_std={self.noise_std!r})"
        )

    # -- coordinates ---------------------------------------------------------------
    def to_unit(self, X: FloatArray) -> FloatArray:
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return (X - lo) / (hi - lo)

    # -- models --------------------------------------------------------------------
    def models(self, X: ArrayLike, y: ArrayLike) -> ModelSet:
        """The local models of the samples (repeats merged, :func:`merge_repeats`; cached
        and extended incrementally)."""
        Xa, ya = check_samples(X, y, self.bounds)
        return self._models(*merge_repeats(Xa, ya)[:2])

    def _models(self, X: FloatArray, y: FloatArray, sigma: float = 0.0) -> ModelSet:
        m = y.size
        opts = self.options
        if sigma > 0:
            opts = dataclasses.replace(opts, noise_allowance=self.noise_allowance * sigma)
        best: ModelSet | None = None
        if self.incremental:
            for ms in self._cache:
                longer = ms.m <= m and (best is None or ms.m > best.m)
                if (longer and ms.options == opts and np.array_equal(ms.y, y[: ms.m])
                        and np.array_equal(ms.X, X[: ms.m])):
                    best = ms
        if best is None:
            result = ModelSet.build(X, self.to_unit(X), y, opts)
        elif best.m == m:
            result = best
        else:
            Xn = X[best.m :]
            result = best.extended(Xn, self.to_unit(Xn), y[best.m :])
        if self.incremental and result not in self._cache:
            self._cache.append(result)
            if len(self._cache) > 3:
                # Keep the smallest set (the library searches share) and the newest two.
                root = min(self._cache, key=lambda ms: ms.m)
                self._cache = [root, *[ms for ms in self._cache[-2:] if ms is not root]]
        return result

    def clear_cache(self) -> None:
        self._cache.clear()

    # -- exploration ---------------------------------------------------------------
    def line_slopes(self, ms: ModelSet, target: float) -> tuple[FloatArray, FloatArray]:
        """Slopes ``b`` of eq. (10)'s line-sets and their curvature weights, both (m, n).

        ``b`` is NaN where a line-set is empty. Where a line holds the base and at least two
        more points, the second divided difference through the base and its two nearest
        line points measures the curvature ``f''`` along the line; ``|f''| / 2`` is the
        divergence weight of a line move (the secant's error grows as ``f''/2 Δ²``), used
        where it exceeds the plane model's ω. Elsewhere the weight is 0.
        """
        B = np.full(ms.U.shape, np.nan)
        Wl = np.zeros(ms.U.shape)
        for (i, j), members in ms.lines.items():
            idx = np.asarray(members, dtype=np.intp)
            du = ms.U[idx, j] - ms.U[i, j]
            dy = ms.y[idx] - ms.y[i]
            dist = np.abs(du)
            if len(idx) >= 2:
                a, c = np.argsort(dist, kind="stable")[:2]
                s1, s2 = dy[a] / du[a], dy[c] / du[c]
                if du[a] != du[c]:
                    Wl[i, j] = abs((s2 - s1) / (du[c] - du[a]))
            if self.line_slope == "lstsq":
                pts_u = np.append(ms.U[idx, j], ms.U[i, j])
                pts_y = np.append(ms.y[idx], ms.y[i])
                cu = pts_u - pts_u.mean()
                B[i, j] = float(cu @ (pts_y - pts_y.mean()) / (cu @ cu))
                continue
            if self.line_slope == "quadratic" and len(idx) >= 2:
                b = self._quadratic_slope(ms.U[i, j], ms.y[i], ms.U[idx, j], ms.y[idx], target)
                if b is not None:
                    B[i, j] = b
                    continue
            if self.line_slope in ("bracket", "quadratic"):
                # Points across the target from the base bracket a root: prefer them.
                across = (ms.y[idx] - target) * (ms.y[i] - target) < 0
                dist = np.where(across, dist, dist + 2.0)
            k = int(np.argmin(dist))
            B[i, j] = dy[k] / du[k]
        return B, Wl

    @staticmethod
    def _quadratic_slope(
        u0: float, y0: float, us: FloatArray, ys: FloatArray, target: float
    ) -> float | None:
        """Slope from the base to where the parabola through the base and its two nearest
        line points meets the target (the root nearest the base inside [0, 1])."""
        order = np.argsort(np.abs(us - u0), kind="stable")[:2]
        pu = np.append(us[order], u0) - u0
        py = np.append(ys[order], y0) - y0
        c2, c1, _ = np.polyfit(pu, py, 2)
        need = target - y0
        if c2 != 0:
            roots: NDArray[np.complex128] = np.roots([c2, c1, -need]).astype(complex)
        elif c1 != 0:
            roots = np.array([need / c1], dtype=complex)
        else:
            return None
        real = [float(r.real) for r in roots if abs(r.imag) < 1e-12 and r.real != 0.0]
        real = [r for r in real if 0.0 <= u0 + r <= 1.0]
        if not real:
            return None
        r = min(real, key=abs)
        return need / r

    # -- noise ---------------------------------------------------------------------
    def noise_estimate(self, X: ArrayLike, y: ArrayLike) -> float:
        """An estimate of the measurement noise σ (score units) from the samples.

        With at least :data:`_MIN_REPEAT_DOF` degrees of freedom among repeated samples,
        their pooled standard deviation (pure noise); otherwise the median over the local
        models of the root-mean-square leave-one-out residual of the neighbourhood's
        affine fit, which holds noise and model error alike: an estimate never smaller
        than the noise, on noise-free data the models' own error."""
        Xa, ya = check_samples(X, y, self.bounds)
        Xu, yu, counts = merge_repeats(Xa, ya)
        return self._noise_estimate(Xa, ya, Xu, yu, counts)

    def _noise_estimate(self, X: FloatArray, y: FloatArray, Xu: FloatArray, yu: FloatArray,
                        counts: NDArray[np.intp]) -> float:
        dof = int(np.sum(counts - 1))
        if dof >= _MIN_REPEAT_DOF:
            _, inverse = _groups(X)
            resid = y - yu[inverse]
            return float(np.sqrt(resid @ resid / dof))
        ms = self._models(Xu, yu)
        rms = []
        for i in range(ms.m):
            nb = ms.neighbours[i]
            loo = loo_errors(np.hstack([np.ones((nb.size, 1)), ms.U[nb] - ms.U[i]]), ms.y[nb])
            if loo is not None:
                rms.append(float(np.sqrt(np.mean(loo**2))))
        return float(np.median(rms)) if rms else 0.0

    def _sigma(self, X: FloatArray, y: FloatArray, Xu: FloatArray, yu: FloatArray,
               counts: NDArray[np.intp]) -> float:
        if self.noise_std is not None:
            return float(self.noise_std)
        sigma = self._noise_estimate(X, y, Xu, yu, counts)
        logger.debug("noise estimate from %d samples: sigma = %g", y.size, sigma)
        return sigma

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray:
        """The next point to evaluate for ``target``: shape (n,), inside the bounds, never
        one of ``X`` unless it re-measures a near-miss (σ > 0; :attr:`Move.repeat`). The
        chosen move is kept in :attr:`last_move`."""
        ms, yd, counts, sigma, anchors = self._setup(X, y, target)
        move = self.best_move(ms, yd, **anchors)
        if sigma > 0 and self.max_repeats > 0:
            move = self._maybe_repeat(ms, yd, move, counts, sigma, anchors["anchor_y"])
        self.last_move = move
        self.last_moves = [move]
        return move.x

    def propose_batch(self, X: ArrayLike, y: ArrayLike, target: float, k: int) -> FloatArray:
        """``k`` points to evaluate at once for ``target`` (k cells pouring together), as a
        (k', n) array, k' <= k, best first; the moves are kept in :attr:`last_moves`.

        The first row is :meth:`propose`'s point. The others follow the selection rule's
        order (:meth:`ranked_moves`), each the best move of a base sample (a local model)
        not yet used in the batch: k distinct points from k distinct models, none
        evaluated, all inside the bounds. When fewer than k bases have a valid move, the
        batch is filled with the next-ranked moves of the bases already used (along their
        other axes: there is one candidate per base and axis), so the k cells still pour;
        when even those run out the batch is shorter than ``k`` (k' < k, logged), and
        with no move at all :class:`NoMoveError`.

        ``k`` must be an integer from 1 to the number of distinct samples (one model
        each); ``k = 1`` is :meth:`propose`.
        """
        Xa, ya = check_samples(X, y, self.bounds)
        m = merge_repeats(Xa, ya)[1].size
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= m:
            raise LearnerError(
                f"k must be an integer from 1 to the {m} distinct samples (one model each), "
                f"got {k!r}"
            )
        ms, yd, counts, sigma, anchors = self._setup(Xa, ya, target)
        ranked = self.ranked_moves(ms, yd, **anchors)
        first = next(ranked, None)
        if first is None:
            raise NoMoveError(
                f"no single-parameter move from any of the {ms.m} samples towards target "
                f"{target!r}: every move has zero slope, sits at a bound or was evaluated"
            )
        if sigma > 0 and self.max_repeats > 0:
            first = self._maybe_repeat(ms, yd, first, counts, sigma, anchors["anchor_y"])
        chosen, spare = [first], list[Move]()
        used = {first.base}
        scale = self.bounds[:, 1] - self.bounds[:, 0]

        def new_point(move: Move) -> bool:
            return all(float(np.max(np.abs(move.x - c.x) / scale)) > _SAME_POINT_U
                       for c in chosen)

        for move in ranked:
            if len(chosen) == k:
                break
            if self.batch_bases == "ranked":
                if new_point(move):
                    chosen.append(move)
            elif move.base in used:
                if len(spare) < k:
                    spare.append(move)
            elif new_point(move):
                chosen.append(move)
                used.add(move.base)
        for move in spare:
            if len(chosen) == k:
                break
            if new_point(move):
                chosen.append(move)
        if len(chosen) < k:
            logger.info("batch of %d for target %g: only %d valid move(s) from %d samples",
                        k, float(yd), len(chosen), ms.m)
        self.last_move = chosen[0]
        self.last_moves = chosen
        return np.vstack([c.x for c in chosen])

    def _setup(self, X: ArrayLike, y: ArrayLike, target: float
               ) -> tuple[ModelSet, float, NDArray[np.intp], float, dict[str, Any]]:
        """The checked target, the models, the repeat counts, σ, and the anchors'
        keywords of :meth:`ranked_moves` (empty noise-free) for a proposal."""
        Xa, ya = check_samples(X, y, self.bounds)
        yd = check_target(target, ya, margin=self.target_margin)
        Xu, yu, counts = merge_repeats(Xa, ya)
        sigma = self._sigma(Xa, ya, Xu, yu, counts)
        ms = self._models(Xu, yu, sigma)
        anchors: dict[str, Any] = {}
        if sigma > 0:
            anchor_y, anchor_sd = self.denoised(ms, counts, sigma)
            anchors = {"anchor_y": anchor_y, "anchor_sd": anchor_sd,
                       "sample_sd": sigma / np.sqrt(counts)}
        return ms, yd, counts, sigma, anchors

    def denoised(self, ms: ModelSet, counts: NDArray[np.intp],
                 sigma: float) -> tuple[FloatArray, FloatArray]:
        """Each sample's score estimate and its standard deviation under noise σ.

        The mean of its ``counts`` measurements (variance σ²/count) combined, by inverse
        variance, with the leave-one-out prediction of its neighbourhood's affine fit at it
        (variance: the neighbourhood's mean squared LOO residual less the noise σ², at
        least σ²/k): the neighbours' measurements average the base's noise away where the
        map is smooth, and count for little where the fit is poor."""
        var_own = sigma**2 / counts
        y_hat = ms.y.copy()
        var_hat = np.full(ms.m, np.inf)
        for i in range(ms.m):
            nb = ms.neighbours[i]
            loo = loo_errors(np.hstack([np.ones((nb.size, 1)), ms.U[nb] - ms.U[i]]), ms.y[nb])
            if loo is None:
                continue
            y_hat[i] = ms.y[i] - loo[0]
            var_hat[i] = max(float(np.mean(loo**2)) - sigma**2, sigma**2 / nb.size)
        w_own, w_hat = 1.0 / var_own, 1.0 / var_hat
        est = (w_own * ms.y + w_hat * y_hat) / (w_own + w_hat)
        return est, np.sqrt(1.0 / (w_own + w_hat))

    def _maybe_repeat(self, ms: ModelSet, target: float, move: Move,
                      counts: NDArray[np.intp], sigma: float, anchor_y: FloatArray) -> Move:
        """``move``, or a re-measurement of the near-miss when the move's predicted gain on
        it is below the noise (see ``max_repeats``)."""
        e_max = self.e_max if self.e_max is not None else (
            self.e_max_fraction * float(np.ptp(ms.y)) or 1.0)
        miss = np.where(counts <= self.max_repeats, np.abs(anchor_y - target), np.inf)
        b = int(np.argmin(miss))
        d_b = float(miss[b])
        if not d_b <= e_max + 2.0 * sigma:
            return move
        # Chance that a new measurement lands within e_max of the target: the repeat is
        # centred on the sample's estimate; the move on its prediction, with its bound
        # taken as two standard deviations of model error on top of the noise.
        p_repeat = _hit_chance(d_b, sigma * np.sqrt(1.0 + 1.0 / counts[b]), e_max)
        sd_move = np.sqrt(sigma**2 + move.noise_sd**2 + (move.error_bound / 2.0) ** 2)
        p_move = _hit_chance(abs(target - move.predicted), float(sd_move), e_max)
        if p_repeat <= p_move:
            return move
        logger.info("re-measuring sample %d (%d measurement(s), estimate %g, %g from target "
                    "%g): chance of a hit %.2f against %.2f for the best move",
                    b, int(counts[b]), float(anchor_y[b]), d_b, target, p_repeat, p_move)
        return Move(x=ms.X[b].copy(), base=b, axis=-1, delta_u=0.0,
                    predicted=float(anchor_y[b]),
                    error_bound=0.0, saturated=False, line_set=False, repeat=True)

    def candidates(self, ms: ModelSet, target: float, *,
                   anchor_y: FloatArray | None = None,
                   sample_sd: FloatArray | None = None) -> Candidates:
        """Eq. (9) from every base along every axis, (m, n) arrays of the moves.

        ``anchor_y`` (m,): the score each move starts from (None: the measured ``ms.y``;
        with noise, the denoised estimate of :meth:`denoised`). ``sample_sd`` (m,): the
        noise of each sample's (mean) score; given, a line-set's secant and the plane's
        slope are combined by inverse variance (the secant's from the noise of its two
        ends over their distance, the plane's its standard error from the neighbourhood
        of at least n + 2 samples), so that a secant between two close, noisy pours does
        not send a move far off; :attr:`Candidates.slope_sd` is the result's uncertainty."""
        U, y = ms.U, (ms.y if anchor_y is None else anchor_y)
        B, W_line = self.line_slopes(ms, target)
        use_line = np.isfinite(B)
        C = np.where(use_line, B, ms.slope)
        slope_sd = None
        if sample_sd is not None:
            C, slope_sd = self._noisy_slopes(ms, B, sample_sd)
        cap = None
        if self.line_extremum == "vertex" and ms.lines:
            vertex_slope, cap = self._line_vertices(ms, target)
            C = np.where(np.isfinite(vertex_slope), vertex_slope, C)
        W = np.maximum(ms.weights, W_line)
        V = np.where(use_line, 0.0, ms.linear_weights)
        e_max = self.e_max
        if e_max is None:
            e_max = self.e_max_fraction * float(np.ptp(y)) or 1.0
        need = (target - y)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            full = need / C
            # Saturation where E along the axis reaches e_max: ν|Δ| + ωΔ² = e_max.
            limit = np.where(
                W > 0,
                (np.sqrt(V**2 + 4.0 * W * e_max) - V) / (2.0 * W),
                np.where(V > 0, e_max / V, np.inf),
            )
        if cap is not None:
            limit = np.minimum(limit, cap)
        if self.line_trust is not None and ms.lines:
            limit = np.minimum(limit, self._line_reach(ms, self.line_trust))
        delta = np.sign(full) * np.minimum(np.abs(full), limit)
        delta = np.clip(U + delta, 0.0, 1.0) - U
        ok = np.isfinite(delta) & (delta != 0.0) & (C != 0.0)
        delta = np.where(ok, delta, 0.0)
        predicted = y[:, None] + C * delta
        bound = V * np.abs(delta) + W * delta**2
        curve_on = None
        if self._use_curves(ms):
            assert ms.additive is not None
            # Along the additive model's curve to the target, not its tangent: the move's
            # slope is the curve's secant, its error bound the model's held-out error.
            curve = ms.additive.moves_to(U, need[:, 0])
            curve = np.clip(U + curve, 0.0, 1.0) - U
            on = np.isfinite(curve) & (curve != 0.0)
            delta = np.where(on, curve, delta)
            with np.errstate(divide="ignore", invalid="ignore"):
                C = np.where(on, need / np.where(on, curve, 1.0), C)
            full = np.where(on, curve, full)
            limit = np.where(on, np.inf, limit)
            predicted = np.where(on, y[:, None] + C * delta, predicted)
            bound = np.where(on, ms.additive.loo_rms, bound)
            ok = ok | on
            curve_on = on
        return Candidates(
            delta_u=delta,
            full_u=np.where(np.isfinite(full), full, np.inf),
            limit_u=limit,
            slope=C,
            line_set=use_line,
            predicted=predicted,
            error_bound=bound,
            valid=ok,
            e_max=float(e_max),
            slope_sd=slope_sd,
            linear_weight=V,
            weight=W,
            curve=curve_on,
        )

    @staticmethod
    def _line_reach(ms: ModelSet, factor: float) -> FloatArray:
        """Per (base, axis), ``factor`` times the distance from the base to its nearest
        line-set point (normalised units; inf without a line-set): how far a line's
        secant is trusted to extrapolate (see ``line_trust``)."""
        reach = np.full(ms.U.shape, np.inf)
        for (i, j), members in ms.lines.items():
            idx = np.asarray(members, dtype=np.intp)
            reach[i, j] = factor * float(np.min(np.abs(ms.U[idx, j] - ms.U[i, j])))
        return reach

    @staticmethod
    def _line_vertices(ms: ModelSet, target: float) -> tuple[FloatArray, FloatArray]:
        """Where a line-set says the target is out of reach along its line, the move to
        the line's best point instead: per (base, axis), the slope to the vertex of the
        parabola through the base and its two nearest line points and the distance to it
        (normalised units), when that parabola turns before it meets the target (no root
        inside [0, 1]) and its vertex lies toward the target; distance 0 (no move) when
        the vertex lies away from it. NaN slope and inf distance elsewhere.

        Without this, :meth:`line_slopes` falls back on a secant, nearly flat near the
        turn, whose move ``need / b`` runs far past the turn: at 1000 Schwefel samples
        (seed 1) a target 0.07 above its nearest sample took 50 such moves, each landing
        0.1-0.5 below where it started."""
        slope = np.full(ms.U.shape, np.nan)
        cap = np.full(ms.U.shape, np.inf)
        for (i, j), members in ms.lines.items():
            if len(members) < 2:
                continue
            idx = np.asarray(members, dtype=np.intp)
            u0, y0 = ms.U[i, j], ms.y[i]
            order = np.argsort(np.abs(ms.U[idx, j] - u0), kind="stable")[:2]
            pu = np.append(ms.U[idx[order], j], u0) - u0
            py = np.append(ms.y[idx[order]], y0) - y0
            c2, c1, _ = np.polyfit(pu, py, 2)
            need = target - y0
            if c2 == 0.0:
                continue
            disc = c1 * c1 + 4.0 * c2 * need
            if disc >= 0.0:
                roots = ((-c1 + np.sqrt(disc)) / (2 * c2), (-c1 - np.sqrt(disc)) / (2 * c2))
                if any(r != 0.0 and 0.0 <= u0 + r <= 1.0 for r in roots):
                    continue  # the parabola meets the target inside the box
            r_v = -c1 / (2.0 * c2)
            r_v = float(np.clip(u0 + r_v, 0.0, 1.0) - u0)
            gain = c2 * r_v * r_v + c1 * r_v  # y at the (clipped) vertex minus y0
            # A vertex at the base (within the same-point fraction of the line's spacing)
            # is the base itself: the line is exhausted.
            near = _SAME_POINT_FRACTION * float(np.min(np.abs(pu[:2])))
            if abs(r_v) <= near or gain * need <= 0.0:
                cap[i, j] = 0.0  # nothing along this line brings the score closer
                continue
            slope[i, j] = gain / r_v
            cap[i, j] = abs(r_v)
        return slope, cap

    @staticmethod
    def _noisy_slopes(ms: ModelSet, B: FloatArray,
                      sample_sd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Line secants and plane slopes combined by inverse variance, and the result's
        standard deviation, (m, n) each (see :meth:`candidates`)."""
        var_plane = np.where(np.isfinite(ms.slope_se), ms.slope_se**2, np.inf)
        var_line = np.full(ms.U.shape, np.inf)
        for (i, j), members in ms.lines.items():
            idx = np.asarray(members, dtype=np.intp)
            k = int(idx[np.argmin(np.abs(ms.U[idx, j] - ms.U[i, j]))])
            du = float(ms.U[k, j] - ms.U[i, j])
            var_line[i, j] = (sample_sd[i] ** 2 + sample_sd[k] ** 2) / du**2
        line = np.isfinite(B)
        with np.errstate(divide="ignore", invalid="ignore"):
            w_line = np.where(line, 1.0 / var_line, 0.0)
            w_plane = np.where(var_plane > 0, 1.0 / var_plane, np.inf)
            total = w_line + w_plane
            blend = np.where(np.isinf(w_plane), ms.slope,
                             (w_line * np.where(line, B, 0.0) + w_plane * ms.slope) / total)
            C = np.where(line & np.isinf(w_line), B, blend)
            sd = np.where(line & np.isinf(w_line), 0.0, np.sqrt(1.0 / total))
        return C, np.where(np.isfinite(sd), sd, 0.0)

    def best_move(self, ms: ModelSet, target: float, *, anchor_y: FloatArray | None = None,
                  anchor_sd: FloatArray | None = None,
                  sample_sd: FloatArray | None = None) -> Move:
        """The candidate move chosen by the selection rule that is not yet evaluated: the
        first of :meth:`ranked_moves` (see there for the arguments).

        Raises:
            NoMoveError: no move is left (every one has zero slope, sits at a bound or was
                evaluated)."""
        for move in self.ranked_moves(ms, target, anchor_y=anchor_y, anchor_sd=anchor_sd,
                                      sample_sd=sample_sd):
            return move
        logger.debug("no move left towards target %r from %d samples", target, ms.m)
        raise NoMoveError(
            f"no single-parameter move from any of the {ms.m} samples towards target "
            f"{target!r}: every move has zero slope, sits at a bound or was evaluated"
        )

    def ranked_moves(self, ms: ModelSet, target: float, *,
                     anchor_y: FloatArray | None = None,
                     anchor_sd: FloatArray | None = None,
                     sample_sd: FloatArray | None = None) -> Iterator[Move]:
        """Every move not yet evaluated, best first by the selection rule.

        ``anchor_y`` (m,): the score each move starts from, ``sample_sd`` (m,) the noise
        of the samples' scores (see :meth:`candidates`); ``anchor_sd`` (m,): the anchor's
        uncertainty, which with the slope's over the move's length is added to every
        move's estimated error (:attr:`Move.noise_sd`; None: noise-free). With
        ``moves="gradient-when-saturated"`` a multi-parameter move (:attr:`Move.axis` -2)
        comes first when every single-parameter move is saturated and it scores better."""
        c = self.candidates(ms, target, anchor_y=anchor_y, sample_sd=sample_sd)
        base_y = ms.y if anchor_y is None else anchor_y
        delta = c.delta_u
        anchor_var = None if anchor_sd is None else anchor_sd[:, None] ** 2
        slope_sd = 0.0 if c.slope_sd is None else c.slope_sd
        if self.selection == "probability":
            delta, score = self._probability_moves(ms, c, base_y, target, anchor_var)
            predicted = base_y[:, None] + c.slope * delta
            bound = self._bound(ms, c, delta)
        else:
            predicted, bound = c.predicted, c.error_bound
            miss = np.abs(target - predicted)
            score = bound if self.selection == "bound" else bound + miss
            if self.step_error:
                score = score + self.step_error * np.abs(predicted - base_y[:, None])
        if self.family_penalty and ms.lines:
            family = _family_sizes(ms)
            if self.selection == "probability":
                # The same penalty as a factor of chance: e^-penalty per point.
                score = score + self.family_penalty * (family - 1)[:, None]
            else:
                score = score + self.family_penalty * c.e_max * (family - 1)[:, None]
        noise_sd = None
        if anchor_var is not None:
            noise_sd = np.sqrt(anchor_var + (np.abs(delta) * slope_sd) ** 2)
            if self.selection != "probability":
                score = score + noise_sd
        score = np.where(c.valid & (delta != 0.0), score, np.inf)
        saturated = np.abs(delta) < np.abs(c.full_u) * (1 - 1e-9)
        miss = np.abs(target - predicted)
        if self.moves == "gradient-when-saturated":
            unsat = np.isfinite(score) & ~saturated
            if not np.any(unsat):
                grad = self._gradient_move(ms, c, base_y, target, float(np.min(score)))
                if grad is not None:
                    yield grad
        # Tie-break by the predicted miss, then by the smaller move.
        order = np.lexsort((np.abs(delta).ravel(), miss.ravel(), score.ravel()))
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        n = self.n
        for flat in order:
            if not np.isfinite(score.flat[flat]):
                break
            i, j = divmod(int(flat), n)
            x = ms.X[i].copy()
            uj = ms.U[i, j] + delta[i, j]
            x[j] = float(np.clip(lo[j] + uj * (hi[j] - lo[j]), lo[j], hi[j]))
            # A point this close to an evaluated one would tell nothing new: count it as
            # evaluated (a fraction of the move itself, and at least rounding).
            tol_u = max(_SAME_POINT_U, _SAME_POINT_FRACTION * abs(float(delta[i, j])))
            tol_x = tol_u * (hi[j] - lo[j])
            if abs(x[j] - ms.X[i, j]) <= tol_x or self._evaluated(ms, i, j, x[j], tol_x):
                continue
            yield Move(
                x=x,
                base=i,
                axis=j,
                delta_u=float(delta[i, j]),
                predicted=float(predicted[i, j]),
                error_bound=float(bound[i, j]),
                saturated=bool(saturated[i, j]),
                line_set=bool(c.line_set[i, j]),
                noise_sd=0.0 if noise_sd is None else float(noise_sd[i, j]),
            )

    def _use_curves(self, ms: ModelSet) -> bool:
        """Whether this proposal's moves follow the additive model's curve (see
        ``curve_moves``)."""
        add = ms.additive
        if self.curve_moves == "never" or add is None or not add.used:
            return False
        return self.curve_moves == "always" or add.loo_r2 >= self.curve_min_r2

    @staticmethod
    def _bound(ms: ModelSet, c: Candidates, delta: FloatArray) -> FloatArray:
        """``E(Δ)`` of every candidate at the moves ``delta`` (m, n): ν|Δ| + ωΔ² with
        :meth:`candidates`' weights (a line-set's ν is 0, its ω the larger of the plane's
        and the line's curvature)."""
        V = np.where(c.line_set, 0.0, ms.linear_weights) if c.linear_weight is None \
            else c.linear_weight
        W = ms.weights if c.weight is None else c.weight
        return V * np.abs(delta) + W * delta**2

    def _probability_moves(self, ms: ModelSet, c: Candidates, base_y: FloatArray,
                           target: float, anchor_var: FloatArray | None
                           ) -> tuple[FloatArray, FloatArray]:
        """Per (base, axis), the move of :data:`_PROBABILITY_FRACTIONS` of the full move
        (and eq. 9's saturated one) with the highest chance of landing within ``tol`` of
        the target, and ``-log`` of that chance (the score to minimise), (m, n) each.

        The prediction's error is taken as Gaussian with standard deviation
        ``sqrt((E(Δ)/sigma_factor)² + (slope_sd·|Δ|)² + anchor_sd²)``."""
        tol = self._tol(c)
        U = ms.U
        full = np.where(np.isfinite(c.full_u), c.full_u, 0.0)
        options = [c.delta_u] + [f * full for f in _PROBABILITY_FRACTIONS]
        best_d = c.delta_u
        best_s = np.full(c.delta_u.shape, np.inf)
        slope_sd = 0.0 if c.slope_sd is None else c.slope_sd
        for d in options:
            d = np.clip(U + d, 0.0, 1.0) - U
            pred = base_y[:, None] + c.slope * d
            var = (self._bound(ms, c, d) / self.sigma_factor) ** 2 + (slope_sd * d) ** 2
            if self.plane_error:
                # A plane's relative error; a line's secant and the additive curve carry
                # their own error in the bound.
                plane = ~c.line_set if c.curve is None else ~c.line_set & ~c.curve
                var = var + np.where(plane, self.plane_error * c.slope * d, 0.0) ** 2
            if anchor_var is not None:
                var = var + anchor_var
            s = -_log_hit_chance(np.abs(pred - target), np.sqrt(var), tol)
            better = (s < best_s) & (d != 0.0)
            best_d = np.where(better, d, best_d)
            best_s = np.where(better, s, best_s)
        return best_d, best_s

    def _tol(self, c: Candidates) -> float:
        return float(self.tol) if self.tol is not None else c.e_max

    def _gradient_move(self, ms: ModelSet, c: Candidates, base_y: FloatArray,
                       target: float, single_best: float) -> Move | None:
        """The best multi-parameter move over the bases, or None when the best single move
        scores better (``single_best``, the best single move's score).

        From each base, the move reaching the target with the least affine bound
        ``Σ ν_j|Δ_j| + ω_j Δ_j²`` subject to ``a·Δ = y_d − y_i`` (KKT:
        ``Δ_j = sign(a_j) max(0, λ|a_j| − ν_j) / (2 ω_j)``), shortened along the same
        path (smaller λ) until its bound is ``e_max``; clipped to the bounds. It is scored
        by the selection rule like a single move."""
        A = ms.slope
        V, W = ms.linear_weights, np.maximum(ms.weights, 1e-300)
        need = target - base_y
        absA = np.abs(A)
        e_max = c.e_max
        tol = self._tol(c)

        def path(lam: FloatArray) -> FloatArray:
            mag = np.maximum(0.0, lam[:, None] * absA - V) / (2.0 * W)
            return np.sign(A) * np.sign(need)[:, None] * mag

        # Bisection in λ (vectorised over bases) for a·Δ = |need| and for E(Δ) = e_max.
        lo_l = np.zeros(ms.m)
        hi_l = np.ones(ms.m)
        for _ in range(200):
            d = path(hi_l)
            reach = np.abs(np.sum(A * d, axis=1)) >= np.abs(need)
            over = np.sum(V * np.abs(d) + W * d**2, axis=1) >= e_max
            if np.all(reach | over):
                break
            hi_l = np.where(reach | over, hi_l, hi_l * 2.0)
        for _ in range(60):
            mid = 0.5 * (lo_l + hi_l)
            d = path(mid)
            reach = np.abs(np.sum(A * d, axis=1)) >= np.abs(need)
            over = np.sum(V * np.abs(d) + W * d**2, axis=1) >= e_max
            stop = reach | over
            hi_l = np.where(stop, mid, hi_l)
            lo_l = np.where(stop, lo_l, mid)
        D = path(lo_l)
        D = np.clip(ms.U + D, 0.0, 1.0) - ms.U
        pred = base_y + np.sum(A * D, axis=1)
        bound = np.sum(V * np.abs(D) + W * D**2, axis=1)
        miss = np.abs(target - pred)
        if self.selection == "probability":
            score = -_log_hit_chance(miss, bound / self.sigma_factor, tol)
        elif self.selection == "bound":
            score = bound
        else:
            score = bound + miss
        multi = np.count_nonzero(D, axis=1) >= 2
        score = np.where(multi & np.isfinite(score), score, np.inf)
        i = int(np.argmin(score))
        if not score[i] < single_best:
            return None
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        x = np.clip(lo + (ms.U[i] + D[i]) * (hi - lo), lo, hi)
        du = float(np.linalg.norm(D[i]))
        logger.debug("gradient move from sample %d: |Δu| %g, bound %g, predicted %g", i, du,
                     bound[i], pred[i])
        return Move(x=x, base=i, axis=-2, delta_u=du, predicted=float(pred[i]),
                    error_bound=float(bound[i]),
                    saturated=bool(miss[i] > 1e-9 * abs(float(need[i]))),
                    line_set=False)

    @staticmethod
    def _evaluated(ms: ModelSet, i: int, j: int, xj: float, tol_x: float) -> bool:
        """Whether the point ``X[i]`` with coordinate ``j`` set to ``xj`` is (within
        ``tol_x``) a sample: such a sample differs from ``X[i]`` only in ``j``, so it is in
        the line-set ``L_j^(i)``. The tolerance catches a move recomputed to the same
        place up to rounding, which would repeat a pour for no new information."""
        members = ms.lines.get((i, j), ())
        return any(abs(ms.X[k, j] - xj) <= tol_x for k in members)


#: Fewest degrees of freedom among repeated samples for their pooled deviation to be the
#: noise estimate (below it, the leave-one-out residuals are).
_MIN_REPEAT_DOF = 3


def _groups(X: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The first row of each distinct row of ``X`` (in order of first appearance) and, per
    row, the index of its group in that order."""
    _, first, inverse = np.unique(X, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order].astype(np.intp), rank[inverse.ravel()].astype(np.intp)


#: Odd multipliers of :func:`_may_repeat`'s row hash (any odd 64-bit constants will do).
_ROW_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                      0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53],
                     dtype=np.uint64)


def _may_repeat(X: FloatArray) -> bool:
    """False when no two rows of ``X`` are equal; True when some may be.

    Equal rows (compared as numbers: -0.0 equals 0.0, as in :func:`numpy.unique`) have
    equal hashes, so distinct hashes prove distinct rows; a shared hash (a repeat, or
    rarely a collision) sends :func:`merge_repeats` to its exact path. An O(m log m) sort
    of m integers instead of ``np.unique`` on rows, which cost 1.1 ms of a 1000-sample
    proposal (issue 16)."""
    if X.shape[0] < 2:
        return False
    bits = np.ascontiguousarray(X + 0.0).view(np.uint64)  # + 0.0: -0.0 becomes 0.0
    mult = np.resize(_ROW_HASH, X.shape[1])
    h = np.sort((bits * mult).sum(axis=1, dtype=np.uint64))
    return bool(np.any(h[1:] == h[:-1]))


def _family_sizes(ms: ModelSet) -> NDArray[np.intp]:
    """Per sample, the size of its family: the connected component of the graph whose
    edges join each sample to its line-set members (1 for a sample on no line)."""
    parent = np.arange(ms.m)

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = int(parent[a])
        return a

    for (i, _), members in ms.lines.items():
        ri = root(i)
        for k in members:
            rk = root(int(k))
            if rk != ri:
                parent[rk] = ri
    roots = np.fromiter((root(a) for a in range(ms.m)), dtype=np.intp, count=ms.m)
    return np.bincount(roots, minlength=ms.m)[roots].astype(np.intp)


def merge_repeats(
    X: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """Repeated samples merged: the distinct rows of ``X`` in order of first appearance,
    the mean score of each and its count. Without repeats, ``X`` and ``y`` themselves."""
    if not _may_repeat(X):
        return X, y, np.ones(X.shape[0], dtype=np.intp)
    first, inverse = _groups(X)
    if first.size == X.shape[0]:
        return X, y, np.ones(X.shape[0], dtype=np.intp)
    counts = np.bincount(inverse, minlength=first.size).astype(np.intp)
    means = np.bincount(inverse, weights=y, minlength=first.size) / counts
    return X[first], means, counts


def _log_hit_chance(miss: FloatArray, sd: FloatArray, tol: float) -> FloatArray:
    """``log P(|N(miss, sd²)| <= tol)``, elementwise, stable far in the tails (``miss``
    >= 0; ``sd`` 0 gives 0 inside the tolerance and -inf outside)."""
    miss = np.abs(np.asarray(miss, dtype=float))
    sd = np.asarray(sd, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (tol - miss) / sd
        b = (-tol - miss) / sd
        # Far in the tail (a < 0): log Φ(a) + log(1 − Φ(b)/Φ(a)), from log Φ directly.
        la, lb = special.log_ndtr(a), special.log_ndtr(b)
        out = la + np.log1p(-np.exp(np.minimum(lb - la, 0.0)))
        out = np.where(a >= 0, np.log(np.maximum(special.ndtr(a) - special.ndtr(b), 1e-300)),
                       out)
    exact = np.where(miss <= tol, 0.0, -np.inf)
    return np.where(sd > 0, out, exact)


def _hit_chance(miss: float, sd: float, tol: float) -> float:
    """P(|N(miss, sd²)| <= tol)."""
    z = np.sqrt(2.0) * sd
    return 0.5 * (math.erf((tol - miss) / z) - math.erf((-tol - miss) / z))
