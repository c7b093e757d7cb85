"""Gaussian-process baselines (paper section IV-A, the first author's GP.jl, issue 16).

All fit scikit-learn's :class:`~sklearn.gaussian_process.GaussianProcessRegressor` (an
anisotropic RBF kernel with a constant amplitude and a white-noise term, hyperparameters
by maximum marginal likelihood, warm-started from the previous fit) in normalised
coordinates ``u ∈ [0, 1]^n``. When the hyperparameters are refit is ``refit``
(:class:`_GPRBase`): at every proposal (``"always"``, the paper's reading) or only when the
data grew by ``refit_growth`` since the fit whose samples they extend (``"growth"``),
otherwise the GP is conditioned on every sample with the kernel fixed.

* :class:`GreedyGPRLearner` — the paper's baseline: a standard optimiser (L-BFGS-B from
  the best of a batch of random and sampled candidates) finds the point most likely to hit
  the target.
* :class:`SingleParameterGPRLearner` — GP.jl's variant: single-parameter moves from the
  samples, choosing the move whose predicted mean hits the target with the least
  predictive variance.
* :class:`MeanToTargetGPRLearner` — the plain step: minimise ``|μ(x) − target|`` by
  L-BFGS-B started from the five samples scoring nearest the target and five random
  points (no variance term in the objective; by default the optimum of least predictive
  variance among those that hit is taken, ``select="miss"`` is the literal plain step).
* :class:`TrustRegionGPRLearner` — TuRBO-style (Eriksson et al. 2019): a GP fitted only to
  the samples in a box around the sample scoring nearest the target, the box grown on
  success and shrunk on failure, the mean-to-target step inside it.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from scipy.stats import norm
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, WhiteKernel

from learner._validate import check_bounds, check_samples, check_target
from learner.errors import LearnerError

FloatArray = NDArray[np.float64]
Objective = Literal["gpjl", "probability"]
Refit = Literal["always", "growth"]
REFITS: tuple[Refit, ...] = ("always", "growth")

__all__ = ["REFITS", "GreedyGPRLearner", "MeanToTargetGPRLearner", "SingleParameterGPRLearner",
           "TrustRegionGPRLearner"]

logger = logging.getLogger(__name__)


def _digest(U: FloatArray, y: FloatArray) -> bytes:
    """A fingerprint of samples (their coordinates and scores, in order)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(U).tobytes())
    h.update(np.ascontiguousarray(y).tobytes())
    return h.digest()


@dataclass(frozen=True)
class _HyperFit:
    """Hyperparameters fitted by maximum likelihood on the first ``n`` samples of a set."""

    n: int
    digest: bytes
    kernel: Kernel


class _GPRBase:
    """The GP fit shared by the baselines.

    Args:
        bounds: (n, 2) array of [low, high].
        tol: the success tolerance (score units).
        seed: for the random points the subclasses draw.
        warm_start: a hyperparameter fit starts from the last fit's kernel (else from the
            default: amplitude 1, length scales 0.3 in normalised units, white noise 1e-5).
        target_margin: how many spans of the scores a target may lie outside them.
        refit: ``"always"`` fits the hyperparameters at every proposal (the paper's "refit
            after each sample"); ``"growth"`` fits them once on a set (cached: every
            target of a benchmark cell starts from the same initial set) and again only
            when the samples passed are that set extended by more than ``refit_growth``
            of its size; in between the GP is conditioned on every sample with the kernel
            fixed (scikit-learn's ``optimizer=None``: one Cholesky, no likelihood search).
        refit_growth: the fraction of growth that triggers a new hyperparameter fit
            under ``"growth"``: 0.01 refits every tenth proposal at 1000 samples.
        refit_min_samples: under ``"growth"``, sets of fewer samples are refit at every
            proposal as with ``"always"`` (there a fit costs well under a second), so
            the default 300 leaves sizes 50-200 exactly the paper's baseline and
            applies the schedule at 400 and 1000 only. Measured (5-D Schwefel, seed 0, 17
            targets, mean iterations at sizes 50 / 100), the schedule at small sizes
            changed the counts more than a little: ``gpr`` 8.47 / 2.24 always, 15.8 (2
            failures) / 3.94 with ``refit_growth`` 0.01, 15.0 (2 failures) / 2.41 with
            0.25; ``gpr-mean`` (``select="miss"``) 8.00 / 1.29 always, 6.77 / 2.47 with
            0.01, 9.24 / 3.18 with 0.05, 9.71 / 3.18 with 0.25. A target's first proposal
            then takes the initial set's cached fit instead of a refit warm-started from
            the last target's kernel, and the likelihood's optimum depends on its start.
        hyper_max_samples: the hyperparameters are fitted on at most this many samples
            (a seeded random subset) and the GP conditioned on all; ``None``: on all.
            The default 300 changes nothing up to size 300 and cuts a fit at 1000
            samples (5-D) from 10-30 s to about a second; at 400 and 1000 it was not
            compared with full fits (too slow to measure here).
    """

    def __init__(
        self,
        bounds: ArrayLike,
        tol: float,
        *,
        seed: int = 0,
        warm_start: bool = True,
        target_margin: float = 1.0,
        refit: Refit = "growth",
        refit_growth: float = 0.01,
        refit_min_samples: int = 300,
        hyper_max_samples: int | None = 300,
    ) -> None:
        self.bounds = check_bounds(bounds)
        if not (np.isfinite(tol) and tol > 0):
            raise LearnerError(f"tol must be a positive finite number, got {tol!r}")
        if refit not in REFITS:
            raise LearnerError(f"refit must be one of {', '.join(REFITS)}, got {refit!r}")
        if not (np.isfinite(refit_growth) and refit_growth >= 0):
            raise LearnerError(f"refit_growth must be a finite number >= 0, got {refit_growth!r}")
        if hyper_max_samples is not None and int(hyper_max_samples) < 1:
            raise LearnerError(f"hyper_max_samples must be at least 1 or None, got "
                               f"{hyper_max_samples!r}")
        self.tol = float(tol)
        self.warm_start = warm_start
        self.target_margin = target_margin
        self.refit: Refit = refit
        self.refit_growth = float(refit_growth)
        self.refit_min_samples = int(refit_min_samples)
        self.hyper_max_samples = None if hyper_max_samples is None else int(hyper_max_samples)
        self.seed = int(seed)
        self._rng = np.random.default_rng(seed)
        self._kernel: Kernel | None = None
        self._hyper: list[_HyperFit] = []
        #: Hyperparameter fits (likelihood optimised) and fixed-kernel fits made so far.
        self.hyper_fits = 0
        self.fixed_fits = 0

    #: Cached hyperparameter fits kept (the first, normally the initial set's, always).
    MAX_CACHED = 8

    @property
    def n(self) -> int:
        return int(self.bounds.shape[0])

    def _fit_kwargs(self) -> dict[str, Any]:
        """The GP options, for a learner that makes another (a fallback step)."""
        return {"warm_start": self.warm_start, "target_margin": self.target_margin,
                "refit": self.refit, "refit_growth": self.refit_growth,
                "refit_min_samples": self.refit_min_samples,
                "hyper_max_samples": self.hyper_max_samples}

    def _initial_kernel(self) -> Kernel:
        if self.warm_start and self._kernel is not None:
            return self._kernel
        return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(
            length_scale=np.full(self.n, 0.3), length_scale_bounds=(1e-2, 1e2)
        ) + WhiteKernel(1e-5, (1e-10, 1e-1))

    def _gp(self, kernel: Kernel, U: FloatArray, y: FloatArray,
            optimise: bool) -> GaussianProcessRegressor:
        gp = GaussianProcessRegressor(
            kernel=kernel, normalize_y=True, n_restarts_optimizer=0,
            optimizer="fmin_l_bfgs_b" if optimise else None,
        )
        with warnings.catch_warnings():
            # A hyperparameter at its bound is an answer here, not a failure.
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(U, y)
        return gp

    def fit_hyper(self, U: FloatArray, y: FloatArray) -> GaussianProcessRegressor:
        """A GP with its hyperparameters fitted now (on at most ``hyper_max_samples`` of
        the samples), conditioned on all of them."""
        self.hyper_fits += 1
        if self.hyper_max_samples is not None and len(U) > self.hyper_max_samples:
            rng = np.random.default_rng([self.seed, len(U)])
            sub = np.sort(rng.choice(len(U), self.hyper_max_samples, replace=False))
            kernel = self._gp(self._initial_kernel(), U[sub], y[sub], True).kernel_
            gp = self._gp(kernel, U, y, False)
        else:
            gp = self._gp(self._initial_kernel(), U, y, True)
        self._kernel = gp.kernel_
        return gp

    def fit(self, U: FloatArray, y: FloatArray) -> GaussianProcessRegressor:
        """A GP on all samples (normalised coordinates), its hyperparameters fitted now or
        taken from a cached fit as ``refit`` says."""
        U = np.asarray(U, dtype=float)
        y = np.asarray(y, dtype=float)
        growth = self.refit == "growth" and len(U) >= self.refit_min_samples
        if growth:
            base = max((h for h in self._hyper
                        if h.n <= len(U) and _digest(U[: h.n], y[: h.n]) == h.digest),
                       key=lambda h: h.n, default=None)
            if base is not None and len(U) <= base.n * (1.0 + self.refit_growth):
                self.fixed_fits += 1
                return self._gp(base.kernel, U, y, False)
        gp = self.fit_hyper(U, y)
        if growth:
            self._hyper.append(_HyperFit(len(U), _digest(U, y), gp.kernel_))
            if len(self._hyper) > self.MAX_CACHED:
                del self._hyper[1]
        return gp

    def _prepare(
        self, X: ArrayLike, y: ArrayLike, target: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        Xa, ya = check_samples(X, y, self.bounds)
        t = check_target(target, ya, margin=self.target_margin)
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return Xa, (Xa - lo) / (hi - lo), ya, t

    def _to_x(self, u: FloatArray) -> FloatArray:
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return np.clip(lo + np.clip(u, 0.0, 1.0) * (hi - lo), lo, hi)

    @staticmethod
    def _is_new(x: FloatArray, X: FloatArray) -> bool:
        return not bool(np.any(np.all(x == X, axis=1)))

    def _minimise(
        self, score: Callable[[FloatArray], FloatArray], starts: FloatArray,
        box: tuple[FloatArray, FloatArray] | None = None,
    ) -> list[tuple[float, FloatArray]]:
        """L-BFGS-B on ``score`` (a batched function of points in ``[0, 1]^n``) from each
        of ``starts``, within ``box`` (low, high corners; default the unit cube): the
        optima, best first. The gradient is a forward difference from one batched call
        (steps taken inwards at the upper bound)."""
        h = 1e-6
        lo, hi = (np.zeros(self.n), np.ones(self.n)) if box is None else box

        def fun_and_grad(u: FloatArray) -> tuple[float, FloatArray]:
            step = np.where(u + h <= hi, h, -h)
            v = score(np.vstack([u, u + np.diag(step)]))
            return float(v[0]), (v[1:] - v[0]) / step

        results = []
        for u0 in starts:
            res = minimize(
                fun_and_grad,
                np.clip(u0, lo, hi),
                jac=True,
                method="L-BFGS-B",
                bounds=list(zip(lo.tolist(), hi.tolist(), strict=True)),
                options={"maxiter": 50},
            )
            results.append((float(res.fun), np.asarray(res.x, dtype=float)))
        results.sort(key=lambda r: r[0])
        return results


class GreedyGPRLearner(_GPRBase):
    """The paper's greedy GPR baseline: the point most likely to hit the target.

    Args:
        bounds: (n, 2) array of [low, high].
        tol: the success tolerance (score units) used by the objective.
        objective: ``"gpjl"`` minimises ``1 - P(|f - target| <= tol) + |μ - target|``
            (GP.jl's greedy step; the second term gives a slope where P is flat);
            ``"probability"`` maximises ``P`` alone.
        n_candidates: random points scored in one batch to seed the optimiser.
        n_starts: L-BFGS-B runs from the best candidates (and samples).
        seed: for the candidate points.
        fit: the GP fit's options (:class:`_GPRBase`: ``warm_start``, ``target_margin``,
            ``refit``, ``refit_growth``, ``hyper_max_samples``).
    """

    def __init__(
        self,
        bounds: ArrayLike,
        tol: float,
        *,
        objective: Objective = "gpjl",
        n_candidates: int = 2000,
        n_starts: int = 4,
        seed: int = 0,
        **fit: Any,
    ) -> None:
        super().__init__(bounds, tol, seed=seed, **fit)
        if objective not in ("gpjl", "probability"):
            raise LearnerError(f"objective must be 'gpjl' or 'probability', got {objective!r}")
        self.objective: Objective = objective
        self.n_candidates = int(n_candidates)
        self.n_starts = int(n_starts)

    def _score(self, gp: GaussianProcessRegressor, U: FloatArray, target: float) -> FloatArray:
        mu, sd = gp.predict(np.atleast_2d(U), return_std=True)
        sd = np.maximum(sd, 1e-12)
        p = norm.cdf((target + self.tol - mu) / sd) - norm.cdf((target - self.tol - mu) / sd)
        if self.objective == "probability":
            return np.asarray(-p)
        return np.asarray(1.0 - p + np.abs(mu - target))

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray:
        """The next point: shape (n,), inside the bounds, never one of ``X``."""
        Xa, U, ya, t = self._prepare(X, y, target)
        return self.step(self.fit(U, ya), Xa, U, t)

    def step(self, gp: GaussianProcessRegressor, Xa: FloatArray, U: FloatArray,
             t: float) -> FloatArray:
        """The greedy step on a fitted ``gp`` (``U``: the samples ``Xa`` normalised)."""
        cand = np.vstack([self._rng.uniform(size=(self.n_candidates, self.n)), U])
        scores = self._score(gp, cand, t)
        starts = cand[np.argsort(scores, kind="stable")[: self.n_starts]]
        results = self._minimise(lambda P: self._score(gp, P, t), starts)
        for _, u in results:
            x = self._to_x(u)
            if self._is_new(x, Xa):
                return x
        # Every optimum is an existing sample: the best fresh random candidate instead.
        for k in np.argsort(scores[: self.n_candidates], kind="stable"):
            x = self._to_x(cand[k])
            if self._is_new(x, Xa):
                return x
        raise LearnerError("every candidate point has already been evaluated")  # pragma: no cover


class SingleParameterGPRLearner(_GPRBase):
    """GP.jl's variant: single-parameter moves from samples, least predictive variance.

    From each of the ``n_bases`` samples scoring nearest the target, along each axis, the
    GP mean is scanned on ``n_grid`` points; the crossing of the target nearest the base
    (linearly interpolated) is a candidate move. The candidate with the least predictive
    standard deviation wins. With no crossing anywhere, the greedy step of
    :class:`GreedyGPRLearner` is taken.
    """

    def __init__(
        self,
        bounds: ArrayLike,
        tol: float,
        *,
        n_bases: int = 20,
        n_grid: int = 41,
        seed: int = 0,
        **fit: Any,
    ) -> None:
        """``fit``: the GP fit's options (:class:`_GPRBase`)."""
        super().__init__(bounds, tol, seed=seed, **fit)
        self.n_bases = int(n_bases)
        self.n_grid = int(n_grid)
        self._greedy = GreedyGPRLearner(bounds, tol, seed=seed, **self._fit_kwargs())

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray:
        Xa, U, ya, t = self._prepare(X, y, target)
        gp = self.fit(U, ya)
        bases = np.argsort(np.abs(ya - t), kind="stable")[: self.n_bases]
        grid = np.linspace(0.0, 1.0, self.n_grid)
        n, G = self.n, self.n_grid
        pts = np.repeat(U[bases][:, None, None, :], n, axis=1).repeat(G, axis=2)
        for j in range(n):
            pts[:, j, :, j] = grid
        mu = gp.predict(pts.reshape(-1, n)).reshape(len(bases), n, G) - t
        cands: list[FloatArray] = []
        for b in range(len(bases)):
            for j in range(n):
                f = mu[b, j]
                cross = np.flatnonzero(np.sign(f[:-1]) * np.sign(f[1:]) <= 0)
                if cross.size == 0:
                    continue
                uj = U[bases[b], j]
                k = cross[np.argmin(np.abs(grid[cross] - uj))]
                denom = f[k] - f[k + 1]
                frac = 0.5 if denom == 0 else f[k] / denom
                u = U[bases[b]].copy()
                u[j] = grid[k] + frac * (grid[k + 1] - grid[k])
                cands.append(u)
        if cands:
            C = np.array(cands)
            _, sd = gp.predict(C, return_std=True)
            for k in np.argsort(sd, kind="stable"):
                x = self._to_x(C[k])
                if self._is_new(x, Xa):
                    return x
        return self._greedy.step(gp, Xa, U, t)


class MeanToTargetGPRLearner(_GPRBase):
    """The plain GP step: the point whose predicted mean is the target.

    ``|μ(x) − target|`` (as its square, smooth at the target) minimised by L-BFGS-B from
    each of the ``n_starts`` samples scoring nearest the target and ``n_random`` uniform
    random points (seeded); the optimum of least ``|μ − target|`` that is not a sample
    wins. No variance term: the step trusts the mean wherever it is, the baseline a learner
    that models its own error must beat. If every optimum is a sample (the mean already
    hits there), the greedy step of :class:`GreedyGPRLearner` on the same GP is taken.

    The defaults, five nearest and five random, are issue 16's description of the plain
    step (it measured 4.82 mean iterations against the greedy GP's 8.47 at size 50, 17
    targets); ``n_random=0, n_starts=4`` is this class's first version.
    """

    def __init__(self, bounds: ArrayLike, tol: float, *, n_starts: int = 5,
                 n_random: int = 5, select: Literal["miss", "sd"] = "sd", seed: int = 0,
                 **fit: Any) -> None:
        """``select``: ``"miss"`` takes the optimum of least ``|μ − target|`` (the plain
        step as issue 16 describes it); ``"sd"`` the one of least predictive standard
        deviation among those within ``tol / 2`` of the target (falling back to
        ``"miss"``): a random start far from the data reaches the prior mean, which is a
        mid-range target, with no support. Measured (5-D Schwefel, seed 0, 17 targets,
        ``refit_growth`` 0.25): 2.41 / 0.76 mean iterations at sizes 50 / 100 with
        ``"sd"`` against 9.71 / 3.18 with ``"miss"`` (8.00 / 1.29 refit always), so
        ``"sd"`` is the default.
        ``fit``: the GP fit's options (:class:`_GPRBase`)."""
        super().__init__(bounds, tol, seed=seed, **fit)
        if select not in ("miss", "sd"):
            raise LearnerError(f"select must be 'miss' or 'sd', got {select!r}")
        self.select = select
        if int(n_starts) < 1:
            raise LearnerError(f"n_starts must be at least 1, got {n_starts!r}")
        if int(n_random) < 0:
            raise LearnerError(f"n_random must be at least 0, got {n_random!r}")
        self.n_starts = int(n_starts)
        self.n_random = int(n_random)
        self._greedy = GreedyGPRLearner(bounds, tol, seed=seed, **self._fit_kwargs())

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray:
        """The next point: shape (n,), inside the bounds, never one of ``X``."""
        Xa, U, ya, t = self._prepare(X, y, target)
        gp = self.fit(U, ya)
        starts = np.vstack([U[np.argsort(np.abs(ya - t), kind="stable")[: self.n_starts]],
                            self._rng.uniform(size=(self.n_random, self.n))])

        def miss2(P: FloatArray) -> FloatArray:
            return np.asarray((gp.predict(np.atleast_2d(P)) - t) ** 2)

        for u in _ranked(gp, self._minimise(miss2, starts), self.select, self.tol):
            x = self._to_x(u)
            if self._is_new(x, Xa):
                return x
        logger.info("gpr-mean: every optimum of |mu - %.6g| is a sample; the greedy step "
                    "instead", t)
        return self._greedy.step(gp, Xa, U, t)


@dataclass
class _TrustRegion:
    """One search's trust region: its target, the samples it last saw, its side length
    (normalised units, before the length-scale weights) and its success/failure runs."""

    target: float
    X: FloatArray
    best_miss: float
    length: float
    successes: int = 0
    failures: int = 0


class TrustRegionGPRLearner(_GPRBase):
    """A trust-region GP step, TuRBO-style (Eriksson et al., NeurIPS 2019, TuRBO-1).

    Taken from TuRBO: a hyper-rectangle around the centre whose sides are
    ``length · λ_i / (∏ λ_j)^(1/n)`` (``λ``: the local GP's length scales, so the box is
    long where the function varies slowly, its volume that of a cube of side
    ``length``), clipped to the unit cube; a GP fitted only to the samples inside it, its
    hyperparameters refit at every proposal; ``length`` starting at ``length_init`` 0.8,
    doubled (at most ``length_max`` 1.6) after ``success_tolerance`` 3 successes in a row
    and halved after ``failure_tolerance`` (default ``max(4, n)``) failures in a row, and
    reset to ``length_init`` when it falls below ``length_min`` 0.5⁷ (TuRBO restarts
    there); a success is an improvement of the best value by more than 1e-3 of it.

    Changed for target hitting (TuRBO minimises ``f``): the objective is the miss
    ``|f − target|``, so the centre is the sample scoring nearest the target and a
    success a new sample nearer the target than every earlier one (by more than 1e-3 of
    the best miss); the step is the mean-to-target step of :class:`MeanToTargetGPRLearner`
    restricted to the box (L-BFGS-B on ``(μ − target)²`` from the ``n_starts`` in-box
    samples scoring nearest and ``n_random`` random points of the box, the optimum chosen
    as its ``select`` says) instead of
    Thompson sampling, which targets a minimum, not a level; the region lives for one
    search (a new target, or samples that do not extend the last call's, start a new
    one at ``length_init``), as the benchmark's learner serves every target of a cell;
    the local GP's samples are at least ``min_samples`` (default ``2n + 2``: the nearest
    to the centre in the box's weighted L∞ distance when the box holds fewer) and at most
    ``max_samples`` 200 (the nearest), which bounds a proposal's cost at any library size.
    ``λ`` are those of the previous local fit (isotropic 1 at the first proposal).
    """

    def __init__(
        self,
        bounds: ArrayLike,
        tol: float,
        *,
        length_init: float = 0.8,
        length_min: float = 0.5**7,
        length_max: float = 1.6,
        success_tolerance: int = 3,
        failure_tolerance: int | None = None,
        min_samples: int | None = None,
        max_samples: int = 200,
        n_starts: int = 5,
        n_random: int = 5,
        select: Literal["miss", "sd"] = "sd",
        seed: int = 0,
        **fit: Any,
    ) -> None:
        """``select``: which in-box optimum, as :class:`MeanToTargetGPRLearner`'s; measured
        (5-D Schwefel, seed 0, 17 targets) 6.41 / 1.29 mean iterations at sizes 50 / 100
        with ``"sd"``, 12.29 / 7.00 with ``"miss"``.
        ``fit``: the GP fit's options (:class:`_GPRBase`; ``refit`` does not apply, the
        local sets change at every proposal)."""
        super().__init__(bounds, tol, seed=seed, **fit)
        if not (0 < length_min <= length_init <= length_max):
            raise LearnerError(f"need 0 < length_min <= length_init <= length_max, got "
                               f"{length_min!r}, {length_init!r}, {length_max!r}")
        self.length_init = float(length_init)
        self.length_min = float(length_min)
        self.length_max = float(length_max)
        self.success_tolerance = int(success_tolerance)
        self.failure_tolerance = (max(4, self.n) if failure_tolerance is None
                                  else int(failure_tolerance))
        if self.success_tolerance < 1 or self.failure_tolerance < 1:
            raise LearnerError(f"success_tolerance and failure_tolerance must be >= 1, got "
                               f"{success_tolerance!r}, {failure_tolerance!r}")
        self.min_samples = 2 * self.n + 2 if min_samples is None else int(min_samples)
        self.max_samples = int(max_samples)
        if not (1 <= self.min_samples <= self.max_samples):
            raise LearnerError(f"need 1 <= min_samples <= max_samples, got "
                               f"{self.min_samples!r}, {self.max_samples!r}")
        if int(n_starts) < 1 or int(n_random) < 0:
            raise LearnerError(f"n_starts must be >= 1 and n_random >= 0, got "
                               f"{n_starts!r}, {n_random!r}")
        if select not in ("miss", "sd"):
            raise LearnerError(f"select must be 'miss' or 'sd', got {select!r}")
        self.n_starts = int(n_starts)
        self.n_random = int(n_random)
        self.select = select
        self._lengths = np.ones(self.n)
        self._region: _TrustRegion | None = None
        #: The box of the last proposal (low, high corners in normalised units).
        self.last_box: tuple[FloatArray, FloatArray] | None = None

    @property
    def length(self) -> float | None:
        """The current region's side length (normalised units), None before a search."""
        return None if self._region is None else self._region.length

    def _update_region(self, Xa: FloatArray, ya: FloatArray, t: float) -> _TrustRegion:
        """Continue the last search's region (counting the sample it added) or start one."""
        r = self._region
        cont = (r is not None and r.target == t and len(Xa) == len(r.X) + 1
                and np.array_equal(Xa[:-1], r.X))
        if r is None or not cont:
            r = _TrustRegion(t, Xa, float(np.min(np.abs(ya - t))), self.length_init)
            self._region = r
            return r
        miss = abs(float(ya[-1]) - t)
        if miss < r.best_miss - 1e-3 * r.best_miss:
            r.successes, r.failures = r.successes + 1, 0
        else:
            r.successes, r.failures = 0, r.failures + 1
        r.best_miss = min(r.best_miss, miss)
        if r.successes >= self.success_tolerance:
            r.length, r.successes = min(2.0 * r.length, self.length_max), 0
        elif r.failures >= self.failure_tolerance:
            r.length, r.failures = r.length / 2.0, 0
            if r.length < self.length_min:
                logger.info("gpr-trust: region below %.3g, restarted at %.3g",
                            self.length_min, self.length_init)
                r.length = self.length_init
        r.X = Xa
        return r

    def box(self, centre: FloatArray, length: float) -> tuple[FloatArray, FloatArray]:
        """The region's low and high corners (normalised units) around ``centre``."""
        w = self._lengths / np.exp(np.mean(np.log(self._lengths)))
        half = w * length / 2.0
        return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)

    def propose(self, X: ArrayLike, y: ArrayLike, target: float) -> FloatArray:
        """The next point: shape (n,), inside the bounds, never one of ``X``."""
        Xa, U, ya, t = self._prepare(X, y, target)
        region = self._update_region(Xa, ya, t)
        miss = np.abs(ya - t)
        centre = U[int(np.argmin(miss))]
        lo, hi = self.last_box = self.box(centre, region.length)
        half = np.maximum((hi - lo) / 2.0, 1e-12)
        mid = (lo + hi) / 2.0
        dist = np.max(np.abs(U - mid) / half, axis=1)  # <= 1: inside the box
        order = np.argsort(dist, kind="stable")
        k = int(np.clip(np.count_nonzero(dist <= 1.0), self.min_samples, self.max_samples))
        local = np.sort(order[:k])
        gp = self.fit_hyper(U[local], ya[local])
        self._lengths = _length_scales(gp.kernel_, self.n)
        inside = local[dist[local] <= 1.0]
        near = inside[np.argsort(miss[inside], kind="stable")[: self.n_starts]]
        starts = np.vstack([U[near], lo + (hi - lo) * self._rng.uniform(
            size=(self.n_random, self.n))])

        def miss2(P: FloatArray) -> FloatArray:
            return np.asarray((gp.predict(np.atleast_2d(P)) - t) ** 2)

        for u in _ranked(gp, self._minimise(miss2, starts, (lo, hi)), self.select, self.tol):
            x = self._to_x(u)
            if self._is_new(x, Xa):
                return x
        # Every optimum is a sample: the fresh random point of the box nearest in mean.
        cand = lo + (hi - lo) * self._rng.uniform(size=(256, self.n))
        for j in np.argsort(miss2(cand), kind="stable"):
            x = self._to_x(cand[j])
            if self._is_new(x, Xa):
                return x
        raise LearnerError("every candidate point has already been evaluated")  # pragma: no cover


def _ranked(gp: GaussianProcessRegressor, optima: list[tuple[float, FloatArray]],
            select: str, tol: float) -> list[FloatArray]:
    """The optima of ``(μ − target)²`` (best first) in the order a step tries them:
    ``"miss"`` as they are; ``"sd"`` those within ``tol / 2`` of the target by least
    predictive standard deviation first, then the rest."""
    if select == "miss":
        return [u for _, u in optima]
    close = [u for v, u in optima if v <= (tol / 2) ** 2]
    rest = [u for v, u in optima if v > (tol / 2) ** 2]
    if not close:
        return rest
    _, sd = gp.predict(np.array(close), return_std=True)
    return [close[k] for k in np.argsort(sd, kind="stable")] + rest


def _length_scales(kernel: Kernel, n: int) -> FloatArray:
    """The RBF length scales of a fitted ``Constant * RBF + White`` kernel, shape (n,)."""
    params = kernel.get_params()
    ls = np.broadcast_to(np.asarray(params["k1__k2__length_scale"], dtype=float), (n,))
    return np.maximum(ls.copy(), 1e-6)
