"""Model generation (paper section III-B): one local model per sample.

For every sample ``i`` this module builds

* an adaptive box neighbourhood ``N(i)`` by leave-one-out cross-validation (Algorithm 2),
* the hyperplane through the base sample fitted on it (eq. 3),
* the divergence (error-bound) model ``E(Δx) = Σ_j ω_j Δx_j²`` fitted to the plane's errors
  on the annulus ``M(i)`` (eqs. 4-8), a small QP solved with clarabel,

and keeps the line-sets of eq. (10). All geometry is in *normalised* coordinates
``u = (x - low) / (high - low) ∈ [0, 1]^n``, so box neighbourhoods mean the same thing
for parameters of different units; slopes are in score units per normalised unit and the
weights ω in score units per normalised unit squared.

:class:`ModelSet` is immutable from the outside: :meth:`ModelSet.extended` returns a new
set with more samples, rebuilding only the models whose examined neighbourhood or annulus
the new samples fall into (the paper's proposed incremental scheme). The result equals a
full rebuild: neighbourhoods and planes bit for bit, divergence weights to the solver's
precision (a new annulus constraint that the old optimum already satisfies leaves the
optimum unchanged, so no re-solve is needed). The one exception is the additive slope's
``additive_refit`` (:class:`ModelOptions`): an extension keeps the additive model it
started from until the data have grown by that fraction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Literal

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from learner import slopes
from learner.errors import DegenerateSamplesError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

LooFitness = Literal["mean", "sum"]
EmptyAnnulus = Literal["expand", "loo", "zero"]
Divergence = Literal["quadratic", "affine"]
BoundData = Literal["annulus", "annulus+loo"]
SlopeEstimator = Literal["plane", "kernel", "quadratic", "pooled", "additive"]
#: The estimators computed from every model at once (a new sample may change any slope).
_GLOBAL_SLOPES = ("pooled", "additive")

#: A leave-one-out fit is undefined when a point's leverage reaches 1 (removing it leaves
#: the plane under-determined); leverages within this margin of 1 count as 1.
_LEVERAGE_MARGIN = 1e-9
#: Relative size below which a triangular factor's diagonal marks a rank-deficient fit.
_RANK_RTOL = 1e-10

__all__ = [
    "LocalModel",
    "ModelOptions",
    "ModelSet",
    "bound_features",
    "build_models",
    "divergence_weights",
    "divergence_weights_batch",
    "loo_errors",
    "loo_fitness_profile",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModelOptions:
    """The ambiguities of the paper's model generation, as explicit options.

    Attributes:
        loo_fitness: how Algorithm 2 scores a neighbourhood from its leave-one-out errors.
            ``"sum"`` is the paper's literal sum of squared LOO errors (it grows with k by
            construction, so it stops early); ``"mean"`` divides by k, the fairer
            comparison across sizes. Default ``"mean"`` (measured: see the learner).
        annulus_factor: β of eq. (4) as a multiple of the neighbourhood size δ_k*;
            must exceed 1 (the paper requires β > δ but gives no value). Default 3
            (β ∈ [2, 3] measured alike; see the learner).
        empty_annulus: what the divergence model uses when ``M(i)`` is empty:
            ``"expand"`` widens β to the nearest samples outside the neighbourhood;
            ``"loo"`` fits the weights to the neighbourhood's own leave-one-out errors;
            ``"zero"`` sets ω = 0 (no evidence of divergence: moves are unlimited).
        divergence: the form of the error bound. ``"quadratic"`` is eq. (6),
            ``E(Δu) = Σ_j ω_j Δu_j²``, which assumes the plane is the tangent plane at the
            base. ``"affine"`` adds a linear term, ``E(Δu) = Σ_j ν_j |Δu_j| + ω_j Δu_j²``,
            fitted by the same QP over (ν, ω): where neighbourhoods are wider than the
            function's features the plane's slope is itself wrong and the error grows
            linearly from the base, which a quadratic underestimates at small moves.
            Default ``"affine"`` (measured: see the learner).
        bound_data: the errors the bound must cover (eq. 8): the paper's ``"annulus"``
            errors only, or also the neighbourhood's leave-one-out errors
            (``"annulus+loo"``), honest errors of the plane at short range, along the axes
            where neighbours lie close. Default ``"annulus"``.
        noise_allowance: the part of each plane error that measurement noise explains,
            in score units: the bound covers ``max(e - noise_allowance, 0)``, the model's
            divergence beyond the noise, so noisy neighbours do not shorten every move to
            nothing (issue 15). Default 0: the noise-free model, the paper's.
        slope: the slope of each model's linear predictor ``y_i + Δu · a`` (issue 16; the
            estimators are in :mod:`learner.slopes`). ``"plane"`` is eq. (3), the plane
            through the base fitted on ``N(i)``; ``"kernel"`` a Gaussian-weighted linear
            fit over the samples within ``kernel_support`` radii (bandwidth
            ``kernel_bandwidth`` radii); ``"quadratic"`` the gradient at the base of a
            diagonal second-order fit over the nearest ``max(k*, quadratic_factor·(2n+1)+1)``
            samples; ``"pooled"`` the plane slopes of the neighbourhood's members pooled by
            inverse variance and distance (``pool_bandwidth`` radii); ``"additive"`` the
            gradient of a global additive B-spline model where its leave-one-out error
            beats the planes' (else the planes). The neighbourhood (Algorithm 2) is the
            plane's whatever the slope; the divergence bound is fitted to the annulus
            errors of the linear predictor with the chosen slope, so the bound is the
            chosen predictor's. ``slope_se`` is the estimator's (kernel, quadratic) or the
            plane's (pooled, additive). Default ``"additive"``: on 5-D Schwefel (51
            targets × 3 seeds, tol 0.005) 1.86 / 1.21 / 1.01 / 0.71 / 0.61 mean iterations
            at 50 / 100 / 200 / 400 / 1000 against the plane's 1.86 / 1.71 / 1.34 / 1.37 /
            1.50, first-move slope errors 0.45 / 0.20 / 0.07 / 0.01 / 0.01 against
            0.92 / 0.98 / 1.46 / 1.65 / 2.21 (median relative); kernel, quadratic and pooled
            did not beat the plane (docs/learner.md, "Slopes (issue 16)"). Schwefel is
            separable, which an additive model exploits; on sum_of_sines and the pour
            surrogate it switches itself off (the plane's slopes, at the cost of its fit).
            The paper's is ``"plane"``.
        kernel_bandwidth, kernel_support: the kernel's Gaussian bandwidth and its L∞
            cut-off, in multiples of the neighbourhood radius (> 0; support ≥ 1).
        quadratic_factor: the quadratic fit's sample count as a multiple of its 2n + 1
            coefficients (≥ 1).
        pool_bandwidth: the pooled slope's Gaussian bandwidth, in neighbourhood radii.
        additive_refit: with ``slope="additive"``, :meth:`ModelSet.extended` keeps the
            additive model of the set it extends (its knots, ridge, coefficients and
            on/off decision) until the samples grow by this fraction of the count it was
            fitted to, evaluating only new and rebuilt models' slopes from it; 0 refits at
            every extension (equal to a full rebuild). Default 0.1: 5-D Schwefel, 3 seeds,
            1.82 / 1.21 / 1.01 / 0.71 / 0.61 mean iterations at 50-1000 against 1.86 / 1.21
            / 1.01 / 0.71 / 0.61 refitting every time, at about the plane's proposal cost
            instead of 5-10 times it (the refit and every model's bound re-solved). With it
            an extension differs from a full rebuild by the additive model's age only.

    These defaults are the learner's (:class:`~learner.local.LocalModelLearner` takes a
    ``ModelOptions``), measured with ``baxter-pour bench learner``: the one place they
    are defined. The paper's literal choices are ``loo_fitness="sum"``,
    ``divergence="quadratic"`` (and no stated β).
    """

    loo_fitness: LooFitness = "mean"
    annulus_factor: float = 3.0
    empty_annulus: EmptyAnnulus = "expand"
    divergence: Divergence = "affine"
    bound_data: BoundData = "annulus"
    noise_allowance: float = 0.0
    slope: SlopeEstimator = "additive"
    kernel_bandwidth: float = 1.0
    kernel_support: float = 2.0
    quadratic_factor: float = 1.0
    pool_bandwidth: float = 1.0
    additive_refit: float = 0.1

    def __post_init__(self) -> None:
        if self.slope not in ("plane", "kernel", "quadratic", "pooled", "additive"):
            raise ValueError(
                "slope must be 'plane', 'kernel', 'quadratic', 'pooled' or 'additive', "
                f"got {self.slope!r}"
            )
        for name, low in (("kernel_bandwidth", 0.0), ("pool_bandwidth", 0.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > low):
                raise ValueError(f"{name} must be a finite number > {low:g}, got {v!r}")
        if not (np.isfinite(self.additive_refit) and self.additive_refit >= 0):
            raise ValueError(
                f"additive_refit must be a finite number >= 0, got {self.additive_refit!r}")
        for name in ("kernel_support", "quadratic_factor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 1.0):
                raise ValueError(f"{name} must be a finite number >= 1, got {v!r}")
        if not (np.isfinite(self.noise_allowance) and self.noise_allowance >= 0):
            raise ValueError(
                f"noise_allowance must be a finite number >= 0, got {self.noise_allowance!r}"
            )
        if self.loo_fitness not in ("mean", "sum"):
            raise ValueError(f"loo_fitness must be 'mean' or 'sum', got {self.loo_fitness!r}")
        if not (np.isfinite(self.annulus_factor) and self.annulus_factor > 1.0):
            raise ValueError(
                f"annulus_factor must be a finite number > 1, got {self.annulus_factor!r}"
            )
        if self.bound_data not in ("annulus", "annulus+loo"):
            raise ValueError(
                f"bound_data must be 'annulus' or 'annulus+loo', got {self.bound_data!r}"
            )
        if self.divergence not in ("quadratic", "affine"):
            raise ValueError(
                f"divergence must be 'quadratic' or 'affine', got {self.divergence!r}"
            )
        if self.empty_annulus not in ("expand", "loo", "zero"):
            raise ValueError(
                f"empty_annulus must be 'expand', 'loo' or 'zero', got {self.empty_annulus!r}"
            )


@dataclass(frozen=True)
class LocalModel:
    """A read-only view of the local model of one base sample (normalised coordinates).

    Attributes:
        index: the base sample.
        neighbours: indices of ``N(k*)``, the base first.
        radius: δ_k*, the L∞ size of the neighbourhood.
        examined_radius: L∞ distance of the farthest sample Algorithm 2 looked at; a new
            sample at this distance or farther cannot change the neighbourhood.
        examined_all: Algorithm 2 ran out of samples (any new sample may change it).
        slope: the plane's coefficients ``a`` of eq. (3), score per normalised unit.
        slope_se: their standard errors from the fit's residuals (same units).
        annulus_radius: the radius of the annulus used (β, or wider if expanded).
        annulus: indices of the annulus samples ``M``.
        annulus_errors: ``e_j = |y_j - F(x_j)|`` for the annulus samples.
        weights: ω of eq. (6), score per normalised unit squared, ≥ 0.
        linear_weights: ν of the affine bound, score per normalised unit, ≥ 0 (zero for
            the quadratic bound).
        fallback: the annulus was empty and ``empty_annulus`` applied.
    """

    index: int
    neighbours: IntArray
    radius: float
    examined_radius: float
    examined_all: bool
    slope: FloatArray
    slope_se: FloatArray
    annulus_radius: float
    annulus: IntArray
    annulus_errors: FloatArray
    weights: FloatArray
    linear_weights: FloatArray
    fallback: bool

    @property
    def k(self) -> int:
        """Number of samples in the neighbourhood, the base included."""
        return int(self.neighbours.size)

    def error_bound(self, delta_u: FloatArray) -> FloatArray:
        """``E(Δu) = Σ_j ν_j |Δu_j| + ω_j Δu_j²`` for rows of ``delta_u``."""
        d = np.atleast_2d(delta_u)
        return np.abs(d) @ self.linear_weights + d**2 @ self.weights


def loo_errors(Z: FloatArray, y: FloatArray) -> FloatArray | None:
    """Leave-one-out residuals of the least-squares fit ``y ≈ Z β`` via the hat matrix.

    ``e_j = r_j / (1 - h_jj)`` with ``r`` the full-fit residuals and ``h`` the diagonal of
    ``H = Z (ZᵀZ)⁻¹ Zᵀ`` (from a thin QR), equal to refitting without each point.
    Returns None when the fit or any leave-one-out fit is not unique (rank-deficient Z or
    a leverage of 1).
    """
    if Z.shape[0] <= Z.shape[1]:
        return None
    Q, R = np.linalg.qr(Z)
    diag = np.abs(np.diag(R))
    if diag.min() <= _RANK_RTOL * max(diag.max(), 1.0):
        return None
    h = np.einsum("ij,ij->i", Q, Q)
    if h.max() >= 1.0 - _LEVERAGE_MARGIN:
        return None
    r = y - Q @ (Q.T @ y)
    return r / (1.0 - h)


_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_SETTINGS: dict[bool, clarabel.DefaultSettings] = {}


def _qp_settings(robust: bool = False) -> clarabel.DefaultSettings:
    if robust not in _SETTINGS:
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.max_threads = 1
        # Rows are pre-scaled; clarabel's own equilibration was seen to stall on these
        # tiny degenerate QPs (MaxIterations). Feasibility is restored exactly after the
        # solve, so iterative refinement buys nothing in the fast path (it cost ~30%).
        s.equilibrate_enable = robust
        s.iterative_refinement_enable = robust
        if robust:
            s.max_step_fraction = 0.9
        _SETTINGS[robust] = s
    return _SETTINGS[robust]


def divergence_weights(D: FloatArray, e: FloatArray) -> FloatArray:
    """Solve eqs. (7)-(8): minimise ``||ω||²`` s.t. ``D ω ≥ e`` and ``ω ≥ 0``.

    ``D`` (M, p) holds the bound's features at the annulus points (the squared offsets
    ``Δu²`` from the base for eq. 6; see :func:`bound_features`) and ``e`` (M,) the plane's
    absolute errors there. Constraints with ``e = 0`` are satisfied by any ω ≥ 0 and are
    dropped; with none left the answer is ω = 0. Solved with clarabel; the result is
    clipped at 0 (the interior point's 1e-10 residue) and scaled up by at most the
    solver's tolerance so that every constraint holds exactly.
    """
    return divergence_weights_batch([(D, e)])[0]


def _ranges(lengths: IntArray) -> IntArray:
    """``[0..l0), [0..l1), ...`` concatenated."""
    total = int(lengths.sum())
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.arange(total, dtype=np.intp) - starts


def _batch_qp(
    blocks: list[tuple[FloatArray, FloatArray]], *, scale_variables: bool = False
) -> list[FloatArray]:
    """One clarabel solve of block-diagonal ``min ||w||² s.t. D w >= e, w >= 0``.

    Each constraint is divided by its error (rows of like size). With
    ``scale_variables`` each variable is also divided by ``s_j = max_k e_k / D_kj``, an
    upper bound of the optimal ``w_j`` (with ``w_j >= s_j`` every constraint it enters is
    met), so the solver sees ``v = w / s`` in [0, 1]: robust when the optimum spans many
    orders of magnitude, but its tolerances then favour the large components, so it is the
    fallback, not the default. The constraint matrix is assembled directly in CSC order
    (per column: the block's constraint rows, then the row of ``v_j >= 0``).
    """
    if scale_variables:
        return _batch_qp_scaled(blocks)
    # The unscaled path (every solve but the rare fallback): see _assemble.
    R, m_k, p_k = _stacked_rows(blocks)
    P, A, b, n_var, n_con = _assemble(R, m_k, p_k)
    sol = _clarabel_solve(P, n_var, A, b, n_con, robust=False)
    return _split_solution(sol, blocks, [np.ones(q) for q in p_k.tolist()],
                           lambda: _batch_qp_scaled(blocks))


def _stacked_rows(
    blocks: list[tuple[FloatArray, FloatArray]],
) -> tuple[FloatArray, IntArray, IntArray]:
    """Every block's constraints divided by their errors, stacked; rows and columns per
    block."""
    nb = len(blocks)
    m_k = np.fromiter((D.shape[0] for D, _ in blocks), dtype=np.intp, count=nb)
    p_k = np.fromiter((D.shape[1] for D, _ in blocks), dtype=np.intp, count=nb)
    return np.vstack([D / e[:, None] for D, e in blocks]), m_k, p_k


def _assemble(
    R: FloatArray, m_k: IntArray, p_k: IntArray
) -> tuple[_Csc, _Csc, FloatArray, int, int]:
    """``P``, ``A``, ``b`` of the unscaled block QP, built with a few array operations
    (no per-block loop, no COO conversion): the same matrices to the bit as
    :func:`_assemble_coo` with unit scales (tested), so clarabel returns the same
    solution. Issue 16: scipy's assembly cost more than the solve itself at 1000 samples.
    """
    nb = m_k.size
    n_var = int(p_k.sum())
    n_con = n_var + int(m_k.sum())
    con_off = np.cumsum(m_k + p_k) - (m_k + p_k)
    var_off = np.cumsum(p_k) - p_k
    blk = np.repeat(np.arange(nb), m_k)
    row_of = np.repeat(con_off - (np.cumsum(m_k) - m_k), m_k) + np.arange(R.shape[0])
    rr, cc = np.nonzero(R)
    rows = np.concatenate([row_of[rr], np.repeat(con_off + m_k, p_k) + _ranges(p_k)])
    cols = np.concatenate([var_off[blk[rr]] + cc, np.arange(n_var)])
    vals = np.concatenate([-R[rr, cc], np.full(n_var, -1.0)])
    # CSC order: by column, and within a column in the order above (ascending rows: the
    # block's constraint rows, row-major from nonzero, then its row of v_j >= 0).
    perm = np.argsort(cols, kind="stable")
    indptr = np.zeros(n_var + 1, dtype=np.intp)
    np.cumsum(np.bincount(cols, minlength=n_var), out=indptr[1:])
    A = _Csc(vals[perm], rows[perm], indptr, (n_con, n_var))
    P = _Csc(np.ones(n_var), np.arange(n_var), np.arange(n_var + 1), (n_var, n_var))
    b = np.zeros(n_con)
    b[row_of] = -1.0
    return P, A, b, n_var, n_con


class _Csc:
    """A CSC matrix as clarabel's Python binding reads one (``data``, ``indices``,
    ``indptr``, ``nnz``, ``shape``, ``has_canonical_format``), holding Python lists: the
    binding converts each element of a sequence, and from lists that is about half the
    set-up time of numpy arrays (measured 0.38 against 0.81 ms on a 240 x 80 extension
    QP). Sorted indices, no duplicates. :meth:`scipy` is the same matrix for a binding
    that insists on scipy's type."""

    __slots__ = ("_arrays", "data", "has_canonical_format", "indices", "indptr", "nnz", "shape")

    def __init__(self, data: FloatArray, indices: IntArray, indptr: IntArray,
                 shape: tuple[int, int]) -> None:
        self._arrays = (data, indices, indptr)
        self.data = data.tolist()
        self.indices = indices.tolist()
        self.indptr = indptr.tolist()
        self.nnz = len(self.data)
        self.shape = shape
        self.has_canonical_format = True

    def scipy(self) -> sp.csc_matrix:
        return sp.csc_matrix(self._arrays, shape=self.shape)


def _clarabel_solve(P: Any, n_var: int, A: Any, b: FloatArray, n_con: int, *,
                    robust: bool) -> Any:
    """clarabel's solution of ``min ½ wᵀPw s.t. b - A w ∈ R₊``; ``P``, ``A`` scipy CSC
    matrices or :class:`_Csc` (retried as scipy's if the binding refuses it)."""
    cones = [clarabel.NonnegativeConeT(n_con)]
    settings = _qp_settings(robust=robust)
    if isinstance(A, _Csc):
        try:
            solver = clarabel.DefaultSolver(P, [0.0] * n_var, A, b.tolist(), cones, settings)
        except (AttributeError, TypeError) as exc:  # a binding that wants scipy's type
            logger.debug("clarabel refused list-backed matrices (%s): using scipy's", exc)
            solver = clarabel.DefaultSolver(P.scipy(), np.zeros(n_var), A.scipy(), b, cones,
                                            settings)
    else:
        solver = clarabel.DefaultSolver(P, np.zeros(n_var), A, b, cones, settings)
    return solver.solve()


def _split_solution(sol: Any, blocks: list[tuple[FloatArray, FloatArray]],
                    scales: list[FloatArray], fallback: Any) -> list[FloatArray]:
    """Each block's ``w`` from the stacked solution (``fallback()`` if not solved)."""
    if sol.status not in _SOLVED:
        if fallback is not None:
            # Rare stalls when the optimum spans many orders of magnitude (a sample almost
            # on top of its base with a real error): solve again scaled, safeguards on.
            return list(fallback())
        # Both solves failed (a constraint needing w ~ 1e13 beside ordinary ones, found by
        # the property test): active-set steps from a feasible point, exact where KKT holds.
        n_con = sum(D.shape[0] + D.shape[1] for D, _ in blocks)
        logger.warning("divergence QP (%d blocks, %d constraints) not solved (%s): "
                       "active-set steps from a feasible point instead", len(blocks), n_con,
                       sol.status)
        return [_feasible_polish(D, e, n_con, sol.status) for D, e in blocks]
    v = np.maximum(np.asarray(sol.x), 0.0)
    out, o = [], 0
    for sc in scales:
        out.append(v[o : o + sc.size] * sc)
        o += sc.size
    return out


def _assemble_coo(
    R: FloatArray, m_k: IntArray, p_k: IntArray, s_all: FloatArray
) -> tuple[sp.csc_matrix, sp.csc_matrix, FloatArray, int, int]:
    """``P``, ``A``, ``b`` of the block QP with variable scales ``s_all``, by scipy."""
    # Block b: constraint rows at con_off[b] .. + m_b, then its p_b rows of v >= 0.
    con_off = np.concatenate([[0], np.cumsum(m_k + p_k)[:-1]])
    var_off = np.concatenate([[0], np.cumsum(p_k)[:-1]])
    blk = np.repeat(np.arange(m_k.size), m_k)
    r_loc = np.arange(R.shape[0]) - np.repeat(np.cumsum(m_k) - m_k, m_k)
    rr, cc = np.nonzero(R)
    rows = np.concatenate([con_off[blk[rr]] + r_loc[rr],
                           np.repeat(con_off + m_k, p_k) + _ranges(p_k)])
    cols = np.concatenate([var_off[blk[rr]] + cc, np.repeat(var_off, p_k) + _ranges(p_k)])
    vals = np.concatenate([-R[rr, cc], -np.ones(int(p_k.sum()))])
    n_var = int(p_k.sum())
    n_con = int((m_k + p_k).sum())
    A = sp.csc_matrix((vals, (rows, cols)), shape=(n_con, n_var))
    b_parts = [np.concatenate([-np.ones(m), np.zeros(q)]) for m, q in zip(m_k, p_k, strict=True)]
    P = sp.diags(s_all**2 / np.max(s_all) ** 2, format="csc")
    return P, A, np.concatenate(b_parts), n_var, n_con


def _batch_qp_scaled(blocks: list[tuple[FloatArray, FloatArray]]) -> list[FloatArray]:
    """:func:`_batch_qp` with ``scale_variables``: the fallback, assembled by scipy."""
    R, m_k, p_k = _stacked_rows(blocks)
    scales: list[FloatArray] = []
    for (D, _e), lo in zip(blocks, np.concatenate([[0], np.cumsum(m_k)[:-1]]), strict=True):
        Rk = R[lo : lo + D.shape[0]]
        with np.errstate(divide="ignore"):
            sc = 1.0 / Rk.max(axis=0)
        sc = np.where(np.isfinite(sc), sc, 1.0)  # unused column: any scale
        Rk *= sc
        scales.append(sc)
    P, A, b, n_var, n_con = _assemble_coo(R, m_k, p_k, np.concatenate(scales))
    sol = _clarabel_solve(P, n_var, A, b, n_con, robust=True)
    return _split_solution(sol, blocks, scales, None)


#: Constraints per variable in a problem's first round of constraint generation.
_INITIAL_ACTIVE = 2
#: Feasibility slack accepted from the interior-point solver before rescaling.
_FEAS_RTOL = 1e-6


def _feasible_polish(D: FloatArray, e: FloatArray, n_con: int, status: object) -> FloatArray:
    """``min ||w||² s.t. D w >= e, w >= 0`` without the solver: from the feasible point
    ``w_j = max_k e_k / D_kj`` (each variable alone meets every constraint it enters), the
    active-set steps of :func:`_polish` (exact where they verify KKT, else that feasible
    point). Raises when a constraint with a positive error has no positive feature."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(D > 0, e[:, None] / D, 0.0)
    w0 = ratios.max(axis=0, initial=0.0)
    if not np.all(D @ w0 >= e * (1.0 - 1e-12)):
        raise DegenerateSamplesError(
            f"divergence QP ({n_con} constraints) not solved ({status}) and infeasible: "
            "a plane error with no offset to bound it")
    return _polish(D, e, w0)


def _polish(D: FloatArray, e: FloatArray, w: FloatArray) -> FloatArray:
    """The exact optimum from the interior point's approximate one, when it verifies.

    With ``D >= 0`` the optimum is ``w = Dᵀλ`` with ``λ >= 0`` on the active constraints
    (KKT; ``w >= 0`` then holds by itself). Taking the constraints the approximate solution
    leaves tight as active, ``λ_A`` solves ``D_A D_Aᵀ λ_A = e_A``; if ``λ_A >= 0`` and the
    resulting ``w`` meets every constraint, KKT holds and it is the optimum to rounding.
    Constraints are dropped from the guess while their ``λ`` is negative and added while
    ``w`` violates them (a few active-set steps from a near-optimal start). If this does
    not settle, the (feasible) approximate solution is returned as it is.
    """
    Dw = D @ w
    active = Dw <= e * (1.0 + 1e-4)  # a mask: its indices are the active set, in order
    for _ in range(4 * D.shape[1] + 4):
        idx = np.flatnonzero(active)
        if not idx.size:
            return w
        DA = D[idx]
        G = DA @ DA.T
        try:
            lam = np.linalg.solve(G, e[idx])
        except np.linalg.LinAlgError:  # degenerate active set: least squares instead
            logger.debug("annulus QP: degenerate active set of %d, retried by least squares",
                         idx.size)
            lam = np.linalg.lstsq(G, e[idx], rcond=None)[0]
        if (lam < 0.0).any():
            active[idx[np.argmin(lam)]] = False  # not truly active: drop it
            continue
        exact = DA.T @ lam
        ratio = (D @ exact) / e
        if (ratio >= 1.0 - 1e-10).all():
            if exact @ exact <= w @ w * (1.0 + 1e-7):
                return np.asarray(exact * max(1.0, float(np.max(1.0 / ratio))))
            return w
        active[np.argmin(ratio)] = True  # a constraint the guess missed: take it in
    return w


def _kkt_from(D: FloatArray, e: FloatArray, w0: FloatArray) -> FloatArray | None:
    """The optimum of ``min ||w||² s.t. D w >= e, w >= 0`` (``e > 0``) by active-set steps
    from a nearby solution ``w0`` (the problem's before a small change of ``e``), or None
    when they do not verify the KKT conditions (then solve it from scratch)."""
    ratio0 = (D @ w0) / e
    active = set(np.flatnonzero(ratio0 <= 1.0 + 1e-3).tolist())
    for _ in range(4 * D.shape[1] + 4):
        if not active:
            return None
        idx = np.fromiter(sorted(active), dtype=np.intp)
        DA = D[idx]
        try:
            lam = np.linalg.solve(DA @ DA.T, e[idx])
        except np.linalg.LinAlgError:
            return None
        if np.any(lam < 0.0):
            active.discard(int(idx[np.argmin(lam)]))
            continue
        w = DA.T @ lam
        ratio = (D @ w) / e
        if np.all(ratio >= 1.0 - 1e-10):
            return np.asarray(w * max(1.0, float(np.max(1.0 / ratio))))
        active.add(int(np.argmin(ratio)))
    return None


def divergence_weights_warm(
    problems: list[tuple[FloatArray, FloatArray]], warm: list[FloatArray]
) -> list[FloatArray]:
    """:func:`divergence_weights_batch` where each problem's solution before a small change
    (``warm``) is known: active-set steps from it where they verify the optimum (exact, the
    same optimum), one batched solve for the rest."""
    out: list[FloatArray | None] = []
    cold: list[int] = []
    for k, ((D, e), w0) in enumerate(zip(problems, warm, strict=True)):
        keep = e > 0.0
        w = None
        if not np.any(keep):
            w = np.zeros(D.shape[1])
        elif np.any(w0 > 0) and np.all(D[keep].max(axis=1) > 0.0):
            w = _kkt_from(D[keep], e[keep], w0)
        out.append(w)
        if w is None:
            cold.append(k)
    for k, w in zip(cold, divergence_weights_batch([problems[k] for k in cold]), strict=True):
        out[k] = w
    return [w for w in out if w is not None]


def _most_demanding(demand: FloatArray, k: int) -> NDArray[np.bool_]:
    """A mask of the ``k`` largest ``demand`` entries, ties to the lower index: the first
    ``k`` of ``np.argsort(-demand, kind="stable")``, by a partition instead of a sort of
    the whole annulus (hundreds of constraints per problem at 1000 samples)."""
    if demand.size <= k:
        return np.ones(demand.size, dtype=bool)
    neg = -demand
    t = np.partition(neg, k - 1)[k - 1]  # the k-th smallest of -demand
    active = neg < t
    ties = np.flatnonzero(neg == t)
    active[ties[: k - int(active.sum())]] = True
    return active


def divergence_weights_batch(problems: list[tuple[FloatArray, FloatArray]]) -> list[FloatArray]:
    """:func:`divergence_weights` for many independent problems, solved together.

    The problems are stacked block-diagonally into one clarabel QP per round (they share
    no variable, so its solution is theirs), paying the set-up once. Rounds generate
    constraints: each problem starts from its most demanding constraints (largest
    ``e_j / ||D_j||``, the norm any feasible ω must have for that constraint alone);
    after a solve, constraints the solution violates join and the problem is solved
    again. A relaxation's optimum that satisfies every constraint is the optimum, so the
    answer is the full QP's; usually one or two rounds of ~2p constraints instead of
    hundreds.
    """
    out: list[FloatArray] = [np.zeros(D.shape[1]) for D, _ in problems]
    pending: dict[int, tuple[FloatArray, FloatArray, NDArray[np.bool_]]] = {}
    for idx, (D, e) in enumerate(problems):
        keep = e > 0.0
        if not keep.any():
            continue
        Dk, ek = (D, e) if keep.all() else (D[keep], e[keep])
        flat = Dk.max(axis=1) <= 0.0
        if flat.any():
            bad = int(np.flatnonzero(flat)[0])
            raise DegenerateSamplesError(
                f"an annulus point coincides with its base sample but has error {ek[bad]!r}"
            )
        # ||D_j||: np.linalg.norm(Dk, axis=1)'s own arithmetic, without its dispatch.
        demand = ek / np.sqrt(np.add.reduce(Dk * Dk, axis=1))
        pending[idx] = (Dk, ek, _most_demanding(demand, _INITIAL_ACTIVE * Dk.shape[1]))
    while pending:
        keys = list(pending)
        sols = _batch_qp([(D[act], e[act]) for D, e, act in (pending[k] for k in keys)])
        for k, w in zip(keys, sols, strict=True):
            Dk, ek, active = pending[k]
            short = ek / np.maximum(Dk @ w, 1e-300)
            violated = np.flatnonzero(~active & (short > 1.0 + _FEAS_RTOL))
            if violated.size:
                # Add the worst violations (up to p at a time) and solve again; ties in
                # index order (a stable sort of the violated ones only).
                worst = violated[np.argsort(-short[violated], kind="stable")]
                active[worst[: min(violated.size, Dk.shape[1])]] = True
                continue
            out[k] = _polish(Dk, ek, w * max(1.0, float(short.max())))
            del pending[k]
    return out


def bound_features(delta_u: FloatArray, divergence: Divergence) -> FloatArray:
    """The columns the error bound is linear in: ``Δu²``, or ``[|Δu|, Δu²]`` (affine)."""
    if divergence == "quadratic":
        return delta_u**2
    return np.hstack([np.abs(delta_u), delta_u**2])


def _split(w: FloatArray, n: int) -> tuple[FloatArray, FloatArray]:
    """(ν, ω) from the QP's solution vector."""
    if w.size == n:
        return np.zeros(n), w
    return w[:n], w[n:]


def loo_fitness_profile(
    Z: FloatArray, y: FloatArray, k_lo: int, k_hi: int, fitness: LooFitness
) -> FloatArray:
    """Algorithm 2's fitness ``η_k`` for every k in ``[k_lo, k_hi]`` at once.

    ``Z`` (B, K, p) holds, per base, the affine design rows ``[1, u_j - u_i]`` of the
    samples in order of distance, ``y`` (B, K) their scores. ``η_k`` is the sum (or mean)
    of squared leave-one-out residuals of the affine fit to the first k rows, from the
    hat matrix of each prefix: prefix Gram matrices by cumulative sums, then ``h_jj`` and
    the residuals for all prefixes in a few batched products. Returns (B, k_hi - k_lo + 1),
    NaN where the fit or a leave-one-out fit is not unique. Equal to :func:`loo_errors` on
    each prefix (tested).
    """
    Zk, yk = Z[:, :k_hi], y[:, :k_hi]
    ks = np.arange(k_lo, k_hi + 1)
    inside = (np.arange(k_hi)[None, :] < ks[:, None]).astype(float)  # (Kb, k_hi)
    # Each prefix as a zero-padded matrix: padding rows change neither R nor the fit.
    Zp = Zk[:, None, :, :] * inside[None, :, :, None]  # (B, Kb, k_hi, p)
    Q, R = np.linalg.qr(Zp)
    diag = np.abs(np.diagonal(R, axis1=-2, axis2=-1))
    valid = diag.min(axis=-1) > _RANK_RTOL * np.maximum(diag.max(axis=-1), 1.0)
    h = np.einsum("bkjp,bkjp->bkj", Q, Q)
    yp = yk[:, None, :] * inside[None]
    r = yp - np.einsum("bkjp,bkp->bkj", Q, np.einsum("bkjp,bkj->bkp", Q, yp))
    valid &= h.max(axis=-1) < 1.0 - _LEVERAGE_MARGIN
    with np.errstate(divide="ignore", invalid="ignore"):
        E = np.where(inside[None] > 0, r / np.where(inside[None] > 0, 1.0 - h, 1.0), 0.0)
    eta = np.einsum("bkj,bkj->bk", E, E)
    if fitness == "mean":
        eta = eta / ks
    return np.where(valid, eta, np.nan)


#: How many neighbourhood sizes Algorithm 2 scores per batch.
_K_BLOCK = 16


@dataclass
class _Geometry:
    """Neighbourhoods, planes and annuli of a batch of base samples."""

    index: IntArray  # (B,)
    neighbours: list[IntArray]
    radius: FloatArray
    examined_radius: FloatArray
    examined_all: NDArray[np.bool_]
    slope: FloatArray  # (B, n)
    slope_se: FloatArray
    annulus_radius: FloatArray
    fallback: NDArray[np.bool_]
    problems: list[tuple[FloatArray, FloatArray]]
    plane_slope: FloatArray  # (B, n): eq. (3)'s, whatever the estimator
    plane_slope_se: FloatArray
    slope_radius: FloatArray  # (B,): L∞ reach of the samples the slope used


def _select_neighbourhoods(
    U: FloatArray, y: FloatArray, idx: IntArray, dist: FloatArray, fitness: LooFitness
) -> tuple[IntArray, FloatArray, FloatArray, NDArray[np.bool_], IntArray]:
    """Algorithm 2 for the bases ``idx`` at once: grow k from n + 2 while η_k does not
    increase; sizes whose plane is not unique are skipped (the neighbourhood expands).

    Returns ``(k_star, radius, examined_radius, examined_all, order)``.
    """
    m, n = U.shape
    B = idx.size
    d = dist.copy()
    d[np.arange(B), idx] = -1.0  # the base first, whatever else lies at distance 0
    order = np.argsort(d, axis=1, kind="stable")
    k0 = n + 2
    if k0 > m:
        raise DegenerateSamplesError(f"need at least n + 2 = {k0} samples, got {m}")
    k_star = np.zeros(B, dtype=np.intp)
    examined = np.full(B, m, dtype=np.intp)
    eta_prev = np.full(B, np.nan)
    active = np.arange(B)
    k_lo = k0
    while active.size and k_lo <= m:
        k_hi = min(m, k_lo + _K_BLOCK - 1)
        rows = order[active, :k_hi]
        base_u = U[idx[active]]
        Z = np.concatenate(
            [np.ones((active.size, k_hi, 1)), U[rows] - base_u[:, None, :]], axis=2
        )
        eta = loo_fitness_profile(Z, y[rows], k_lo, k_hi, fitness)
        done = np.zeros(active.size, dtype=bool)
        for off in range(eta.shape[1]):
            e = eta[:, off]
            k = k_lo + off
            ok = ~np.isnan(e) & ~done
            rising = ok & (k_star[active] > 0) & (e > eta_prev[active])
            examined[active[rising]] = k
            done |= rising
            grow = ok & ~rising
            k_star[active[grow]] = k
            eta_prev[active[grow]] = e[grow]
        active = active[~done]
        k_lo = k_hi + 1
    if np.any(k_star == 0):
        i = int(idx[np.flatnonzero(k_star == 0)[0]])
        raise DegenerateSamplesError(
            f"the {m} samples do not determine a plane around sample {i} "
            f"(fewer than n + 2 = {n + 2} samples in general position)"
        )
    b = np.arange(B)
    radius = dist[b, order[b, k_star - 1]]
    examined_radius = dist[b, order[b, examined - 1]]
    examined_all = np.zeros(B, dtype=bool)
    examined_all[active] = True
    return k_star, radius, examined_radius, examined_all, order


def _planes(
    U: FloatArray, y: FloatArray, idx: IntArray, order: IntArray, k_star: IntArray
) -> tuple[FloatArray, FloatArray]:
    """Eq. (3): least-squares planes through each base over its neighbourhood, with the
    slopes' standard errors. Returns (B, n) slopes and (B, n) standard errors."""
    n = U.shape[1]
    K = int(k_star.max())
    rows = order[:, 1:K]
    mask = (np.arange(1, K)[None, :] < k_star[:, None]).astype(float)
    dU = (U[rows] - U[idx][:, None, :]) * mask[..., None]
    dy = (y[rows] - y[idx][:, None]) * mask
    G = np.einsum("bja,bjc->bac", dU, dU)
    Ginv = np.linalg.inv(G)
    slope = np.einsum("bac,bc->ba", Ginv, np.einsum("bja,bj->ba", dU, dy))
    resid = dy - np.einsum("bja,ba->bj", dU, slope)
    dof = k_star - 1 - n
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma2 = np.where(dof > 0, np.einsum("bj,bj->b", resid, resid) / dof, np.inf)
    se = np.sqrt(sigma2[:, None] * np.diagonal(Ginv, axis1=1, axis2=2))
    return slope, se


def _annulus_of(
    dist_row: FloatArray, neighbours: IntArray, radius: float, options: ModelOptions
) -> tuple[IntArray, float, bool]:
    """Eq. (4): samples outside ``N`` within β = factor·δ, with the empty-annulus rule."""
    beta = options.annulus_factor * max(radius, 1e-12)
    outside = np.ones(dist_row.size, dtype=bool)
    outside[neighbours] = False
    M = np.flatnonzero(outside & (dist_row <= beta))
    if M.size or options.empty_annulus != "expand" or not np.any(outside):
        return M.astype(np.intp), beta, M.size == 0
    r = float(dist_row[outside].min())
    return np.flatnonzero(outside & (dist_row <= r)).astype(np.intp), r, True


def error_floor(y: FloatArray) -> float:
    """Plane errors at or below this are rounding, not divergence: they count as zero."""
    return 1e-10 * max(float(np.max(np.abs(y))), float(np.ptp(y)), 1e-300)


def _plane_errors(e: FloatArray, y: FloatArray, allowance: float = 0.0, *,
                  floor: float | None = None) -> FloatArray:
    """The errors a bound must cover: beyond the noise ``allowance``, above rounding.
    ``floor``: ``error_floor(y)`` when the caller has it (it is O(m) per call)."""
    e = e - allowance if allowance > 0 else e
    return np.where(e > (error_floor(y) if floor is None else floor), e, 0.0)


def _bound_problem(
    U: FloatArray, y: FloatArray, i: int, M: IntArray, neighbours: IntArray,
    slope: FloatArray, options: ModelOptions, *, floor: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The QP data of eq. 8 for base ``i``: bound features and the errors to cover
    (``floor``: ``error_floor(y)``, computed here when not given)."""
    if floor is None:
        floor = error_floor(y)
    p = U.shape[1] if options.divergence == "quadratic" else 2 * U.shape[1]
    feats, errs = [np.zeros((0, p))], [np.zeros(0)]
    if M.size:
        dUm = U[M] - U[i]
        feats.append(bound_features(dUm, options.divergence))
        errs.append(_plane_errors(np.abs(y[M] - (y[i] + dUm @ slope)), y,
                                  options.noise_allowance, floor=floor))
    if options.bound_data == "annulus+loo" or (not M.size and options.empty_annulus == "loo"):
        Z = np.hstack([np.ones((neighbours.size, 1)), U[neighbours] - U[i]])
        loo = loo_errors(Z, y[neighbours])
        assert loo is not None  # Algorithm 2 accepted this neighbourhood
        feats.append(bound_features(U[neighbours[1:]] - U[i], options.divergence))
        errs.append(_plane_errors(np.abs(loo[1:]), y, options.noise_allowance, floor=floor))
    return np.vstack(feats), np.concatenate(errs)


def linf_distances(U: FloatArray, P: FloatArray) -> FloatArray:
    """L∞ distances (normalised units) from each row of ``P`` (B, n) to each row of ``U``
    (m, n), as (B, m): ``max_j |U[k, j] - P[b, j]|``, the same values to the bit as
    ``np.max(np.abs(U[None] - P[:, None]), axis=2)`` (the same subtractions; ``abs`` and
    ``max`` are exact) without its (B, m, n) temporaries and its reduction over n = 5
    (issue 16: 3.7 of 12 ms of an extension's geometry at 1000 samples, loaded)."""
    P = np.atleast_2d(P)
    out = np.abs(U[:, 0][None, :] - P[:, 0][:, None])
    tmp = np.empty_like(out)
    for j in range(1, U.shape[1]):
        np.subtract(U[:, j][None, :], P[:, j][:, None], out=tmp)
        np.maximum(out, np.abs(tmp, out=tmp), out=out)
    return out


def _geometries(U: FloatArray, y: FloatArray, idx: IntArray, options: ModelOptions) -> _Geometry:
    """Neighbourhood, plane and annulus of every base in ``idx``; weights still to solve.

    With a local slope estimator (kernel, quadratic) the slope is the estimator's; with a
    global one (pooled, additive) it is the plane's and no bound problems are set up (the
    caller computes the slopes of every model, then the problems)."""
    dist = linf_distances(U, U[idx])
    k_star, radius, ex_r, ex_all, order = _select_neighbourhoods(
        U, y, idx, dist, options.loo_fitness
    )
    plane, plane_se = _planes(U, y, idx, order, k_star)
    slope, se, slope_r = plane, plane_se, radius
    if options.slope == "kernel":
        slope, se, slope_r = slopes.kernel_slopes(
            U, y, idx, dist, radius, options.kernel_bandwidth, options.kernel_support)
    elif options.slope == "quadratic":
        slope, se, slope_r = slopes.quadratic_slopes(
            U, y, idx, order, dist, k_star, options.quadratic_factor, plane, plane_se)
    neighbours = [order[b, : k_star[b]].astype(np.intp) for b in range(idx.size)]
    ann_r = np.empty(idx.size)
    fallback = np.zeros(idx.size, dtype=bool)
    problems: list[tuple[FloatArray, FloatArray]] = []
    floor = error_floor(y)
    for b, i in enumerate(idx.tolist()):
        M, ann_r[b], fallback[b] = _annulus_of(dist[b], neighbours[b], float(radius[b]), options)
        if options.slope not in _GLOBAL_SLOPES:
            problems.append(_bound_problem(U, y, i, M, neighbours[b], slope[b], options,
                                           floor=floor))
    return _Geometry(idx, neighbours, radius, ex_r, ex_all, slope, se, ann_r, fallback, problems,
                     plane, plane_se, np.asarray(slope_r, dtype=float))


def _global_slopes(U: FloatArray, y: FloatArray, plane: FloatArray, plane_se: FloatArray,
                   neighbours: list[IntArray], radius: FloatArray,
                   options: ModelOptions) -> tuple[FloatArray, slopes.AdditiveFit | None]:
    """Every model's slope under a global estimator (pooled, additive), (m, n), and the
    additive model when it is used."""
    if options.slope == "pooled":
        return slopes.pooled_slopes(U, plane, plane_se, neighbours, radius,
                                    options.pool_bandwidth), None
    additive, fit = slopes.additive_slopes(U, y, neighbours)
    return (plane if additive is None else additive), fit


def _problem_of(U: FloatArray, y: FloatArray, i: int, neighbours: IntArray,
                annulus_radius: float, slope: FloatArray,
                options: ModelOptions) -> tuple[FloatArray, FloatArray]:
    """The bound problem of model ``i`` from its stored neighbourhood and annulus radius
    (the annulus as :meth:`ModelSet.annulus` defines it) with the slope ``slope``."""
    dist_i = linf_distances(U, U[i])[0]
    outside = np.ones(y.size, dtype=bool)
    outside[neighbours] = False
    M = np.flatnonzero(outside & (dist_i <= annulus_radius))
    return _bound_problem(U, y, i, M, neighbours, slope, options)


def _line_members(X: FloatArray, p: FloatArray) -> tuple[IntArray, IntArray]:
    """Rows of ``X`` that differ from ``p`` in exactly one coordinate (eq. 10), and which."""
    differs = p != X
    one = np.flatnonzero(differs.sum(axis=1) == 1)
    return one.astype(np.intp), np.argmax(differs[one], axis=1).astype(np.intp)


@dataclass
class BuildStats:
    """How much work the last build or extension did."""

    models_rebuilt: int = 0
    weights_resolved: int = 0
    annulus_checks: int = 0


@dataclass(eq=False)
class ModelSet:
    """Local models of every sample, stored as stacked arrays, with their line-sets.

    Build with :meth:`build`; grow with :meth:`extended`; treat as immutable.
    :meth:`model` gives a :class:`LocalModel` view of one sample's model.

    Attributes:
        X: samples in the caller's units (m, n); line-sets compare these exactly.
        U: the same in normalised units (m, n).
        y: scores (m,).
        slope, slope_se: plane slopes ``a`` and their standard errors (m, n).
        weights, linear_weights: the bound's ω and ν (m, n).
        neighbours: per sample, the indices of its neighbourhood (base first).
        radius, examined_radius, annulus_radius: per sample L∞ radii (m,).
        examined_all, fallback: per sample flags (m,).
        lines: ``(i, j) -> indices`` of the line-set ``L_j^(i)`` of eq. (10).
        plane_slope, plane_slope_se: eq. (3)'s planes (m, n), whatever ``options.slope``
            is (``slope`` is the chosen estimator's).
        slope_radius: per sample, the L∞ reach of the samples its slope used (m,).
        additive: with ``slope="additive"``, the additive model fitted (its ``used``
            says whether the slopes are its gradient or the planes'), else None.
    """

    X: FloatArray
    U: FloatArray
    y: FloatArray
    options: ModelOptions
    slope: FloatArray
    slope_se: FloatArray
    weights: FloatArray
    linear_weights: FloatArray
    neighbours: list[IntArray]
    radius: FloatArray
    examined_radius: FloatArray
    annulus_radius: FloatArray
    examined_all: NDArray[np.bool_]
    fallback: NDArray[np.bool_]
    lines: dict[tuple[int, int], tuple[int, ...]]
    stats: BuildStats = field(default_factory=BuildStats)
    plane_slope: FloatArray | None = None
    plane_slope_se: FloatArray | None = None
    slope_radius: FloatArray | None = None
    additive: slopes.AdditiveFit | None = None

    @property
    def m(self) -> int:
        return int(self.y.size)

    @property
    def models(self) -> list[LocalModel]:
        """Views of every model (built on demand; for inspection, not hot paths)."""
        return [self.model(i) for i in range(self.m)]

    def annulus(self, i: int) -> tuple[IntArray, FloatArray]:
        """The annulus ``M(i)`` of eq. (4) and the plane's errors ``e`` there (eq. 5)."""
        dist = linf_distances(self.U, self.U[i])[0]
        outside = np.ones(self.m, dtype=bool)
        outside[self.neighbours[i]] = False
        M = np.flatnonzero(outside & (dist <= self.annulus_radius[i])).astype(np.intp)
        e = np.abs(self.y[M] - (self.y[i] + (self.U[M] - self.U[i]) @ self.slope[i]))
        return M, _plane_errors(e, self.y, self.options.noise_allowance)

    def model(self, i: int) -> LocalModel:
        M, e = self.annulus(i)
        return LocalModel(
            index=i,
            neighbours=self.neighbours[i],
            radius=float(self.radius[i]),
            examined_radius=float(self.examined_radius[i]),
            examined_all=bool(self.examined_all[i]),
            slope=self.slope[i],
            slope_se=self.slope_se[i],
            annulus_radius=float(self.annulus_radius[i]),
            annulus=M,
            annulus_errors=e,
            weights=self.weights[i],
            linear_weights=self.linear_weights[i],
            fallback=bool(self.fallback[i]),
        )

    def error_bound(self, delta_u: FloatArray) -> FloatArray:
        """Every model's bound at its own offset: ``delta_u`` (m, n) -> (m,)."""
        return np.einsum("ij,ij->i", np.abs(delta_u), self.linear_weights) + np.einsum(
            "ij,ij->i", delta_u**2, self.weights
        )

    @classmethod
    def build(
        cls, X: FloatArray, U: FloatArray, y: FloatArray, options: ModelOptions
    ) -> ModelSet:
        """Build every local model from scratch."""
        m, n = U.shape
        g = _geometries(U, y, np.arange(m, dtype=np.intp), options)
        problems = g.problems
        additive = None
        if options.slope in _GLOBAL_SLOPES:
            g.slope, additive = _global_slopes(U, y, g.plane_slope, g.plane_slope_se,
                                               g.neighbours, g.radius, options)
            problems = [_problem_of(U, y, i, g.neighbours[i], float(g.annulus_radius[i]),
                                    g.slope[i], options) for i in range(m)]
        nu, omega = _solve(problems, n)
        lines: dict[tuple[int, int], tuple[int, ...]] = {}
        for i in range(m):
            ks, js = _line_members(X, X[i])
            for k, j in zip(ks.tolist(), js.tolist(), strict=True):
                lines[(i, j)] = (*lines.get((i, j), ()), k)
        return cls(
            X, U, y, options, g.slope, g.slope_se, omega, nu, g.neighbours, g.radius,
            g.examined_radius, g.annulus_radius, g.examined_all, g.fallback, lines,
            BuildStats(models_rebuilt=m, weights_resolved=m),
            plane_slope=g.plane_slope, plane_slope_se=g.plane_slope_se,
            slope_radius=g.slope_radius, additive=additive,
        )

    def extended(self, X_new: FloatArray, U_new: FloatArray, y_new: FloatArray) -> ModelSet:
        """A new set with the samples appended, rebuilding only the models they touch.

        A model is rebuilt when the new sample lies closer than the farthest sample its
        neighbourhood search examined (or joins an annulus that was empty); its weights
        are re-solved when the sample joins its annulus and the old bound does not
        already cover the new error (an added constraint that the old optimum satisfies
        leaves the optimum unchanged). Everything else is kept as it is.
        """
        opts = self.options
        if opts.slope in _GLOBAL_SLOPES:
            return self._extended_global(X_new, U_new, y_new)
        X, U, y = self.X, self.U, self.y
        n = U.shape[1]
        arrs = self._per_model_arrays()
        neighbours = list(self.neighbours)
        lines = dict(self.lines)
        stats = BuildStats()
        for xp, up, yp in zip(X_new, U_new, y_new, strict=True):
            p = y.size
            X, U, y = np.vstack([X, xp]), np.vstack([U, up]), np.append(y, yp)
            arrs = {k: np.concatenate([v, v[:1]]) for k, v in arrs.items()}  # room for p
            neighbours.append(neighbours[0])
            dist_p = linf_distances(U[:p], up)[0]
            rebuild = (
                arrs["examined_all"][:p]
                | (dist_p < arrs["examined_radius"][:p])
                | (arrs["fallback"][:p] & (dist_p <= arrs["annulus_radius"][:p]))
            )
            if opts.slope != "plane":  # the estimator reaches beyond the neighbourhood
                rebuild |= dist_p <= arrs["slope_radius"][:p]
            touched = ~rebuild & (dist_p <= arrs["annulus_radius"][:p])
            t_idx = np.flatnonzero(touched)
            du = up - U[t_idx]
            e_p = np.abs(yp - (y[t_idx] + np.einsum("ij,ij->i", du, arrs["slope"][t_idx])))
            bound = np.einsum("ij,ij->i", np.abs(du), arrs["linear_weights"][t_idx])
            bound += np.einsum("ij,ij->i", du**2, arrs["weights"][t_idx])
            floor = error_floor(y)
            e_p = _plane_errors(e_p, y, opts.noise_allowance, floor=floor)
            resolve = t_idx[bound < e_p]
            stats.annulus_checks += int(t_idx.size)
            r_idx = np.append(np.flatnonzero(rebuild), p).astype(np.intp)
            g = _geometries(U, y, r_idx, opts)
            problems = list(g.problems)
            for i in resolve.tolist():
                dist_i = linf_distances(U, U[i])[0]
                outside = np.ones(p + 1, dtype=bool)
                outside[neighbours[i]] = False
                M = np.flatnonzero(outside & (dist_i <= arrs["annulus_radius"][i]))
                problems.append(
                    _bound_problem(U, y, i, M, neighbours[i], arrs["slope"][i], opts,
                                   floor=floor)
                )
            nu, omega = _solve(problems, n)
            nr = r_idx.size
            for key, val in (
                ("slope", g.slope), ("slope_se", g.slope_se), ("radius", g.radius),
                ("examined_radius", g.examined_radius), ("annulus_radius", g.annulus_radius),
                ("examined_all", g.examined_all), ("fallback", g.fallback),
                ("plane_slope", g.plane_slope), ("plane_slope_se", g.plane_slope_se),
                ("slope_radius", g.slope_radius),
            ):
                arrs[key][r_idx] = val
            both = np.concatenate([r_idx, resolve]).astype(np.intp)
            arrs["weights"][both] = omega
            arrs["linear_weights"][both] = nu
            for b, i in enumerate(r_idx.tolist()):
                neighbours[i] = g.neighbours[b]
            stats.models_rebuilt += nr
            stats.weights_resolved += len(problems)
            ks, js = _line_members(X[:p], xp)
            for k, j in zip(ks.tolist(), js.tolist(), strict=True):
                lines[(k, j)] = (*lines.get((k, j), ()), p)
                lines[(p, j)] = (*lines.get((p, j), ()), k)
        return ModelSet(
            X, U, y, opts, arrs["slope"], arrs["slope_se"], arrs["weights"],
            arrs["linear_weights"], neighbours, arrs["radius"], arrs["examined_radius"],
            arrs["annulus_radius"], arrs["examined_all"], arrs["fallback"], lines, stats,
            plane_slope=arrs["plane_slope"], plane_slope_se=arrs["plane_slope_se"],
            slope_radius=arrs["slope_radius"],
        )

    @property
    def _plane_slope(self) -> FloatArray:
        return self.slope if self.plane_slope is None else self.plane_slope

    @property
    def _plane_slope_se(self) -> FloatArray:
        return self.slope_se if self.plane_slope_se is None else self.plane_slope_se

    def _per_model_arrays(self) -> dict[str, NDArray[Any]]:
        """The per-model arrays an extension grows and rewrites, by field name."""
        return {
            "slope": self.slope, "slope_se": self.slope_se, "weights": self.weights,
            "linear_weights": self.linear_weights, "radius": self.radius,
            "examined_radius": self.examined_radius, "annulus_radius": self.annulus_radius,
            "examined_all": self.examined_all, "fallback": self.fallback,
            "plane_slope": self._plane_slope, "plane_slope_se": self._plane_slope_se,
            "slope_radius": self._slope_radius,
        }

    @property
    def _slope_radius(self) -> FloatArray:
        return self.radius if self.slope_radius is None else self.slope_radius

    def _extended_global(self, X_new: FloatArray, U_new: FloatArray,
                         y_new: FloatArray) -> ModelSet:
        """:meth:`extended` for a global slope estimator (pooled, additive): the
        neighbourhoods and planes are updated incrementally as for the plane, then every
        model's slope is recomputed and the bound re-solved where the slope changed, the
        model was rebuilt, or the new sample joins its annulus beyond the old bound."""
        opts = self.options
        X, U, y = self.X, self.U, self.y
        n = U.shape[1]
        arrs = self._per_model_arrays()
        neighbours = list(self.neighbours)
        lines = dict(self.lines)
        stats = BuildStats()
        additive = self.additive
        for xp, up, yp in zip(X_new, U_new, y_new, strict=True):
            p = y.size
            X, U, y = np.vstack([X, xp]), np.vstack([U, up]), np.append(y, yp)
            arrs = {k: np.concatenate([v, v[:1]]) for k, v in arrs.items()}
            neighbours.append(neighbours[0])
            dist_p = linf_distances(U[:p], up)[0]
            rebuild = (
                arrs["examined_all"][:p]
                | (dist_p < arrs["examined_radius"][:p])
                | (arrs["fallback"][:p] & (dist_p <= arrs["annulus_radius"][:p]))
            )
            r_idx = np.append(np.flatnonzero(rebuild), p).astype(np.intp)
            g = _geometries(U, y, r_idx, opts)
            for key, val in (
                ("plane_slope", g.plane_slope), ("plane_slope_se", g.plane_slope_se),
                ("slope_se", g.slope_se), ("radius", g.radius),
                ("examined_radius", g.examined_radius), ("annulus_radius", g.annulus_radius),
                ("examined_all", g.examined_all), ("fallback", g.fallback),
                ("slope_radius", g.slope_radius),
            ):
                arrs[key][r_idx] = val
            for b, i in enumerate(r_idx.tolist()):
                neighbours[i] = g.neighbours[b]
            old = arrs["slope"]
            if (opts.slope == "additive" and additive is not None
                    and p + 1 < additive.m * (1.0 + opts.additive_refit)):
                # The library's additive model, kept until the data grow by additive_refit:
                # only the rebuilt models' slopes are evaluated afresh (from the same model).
                new = old.copy()
                new[r_idx] = (additive.gradient(U[r_idx]) if additive.used
                              else arrs["plane_slope"][r_idx])
            else:
                new, additive = _global_slopes(U, y, arrs["plane_slope"],
                                               arrs["plane_slope_se"], neighbours,
                                               arrs["radius"], opts)
            redo = np.zeros(p + 1, dtype=bool)
            redo[r_idx] = True
            redo[:p] |= np.any(new[:p] != old[:p], axis=1)
            t_idx = np.flatnonzero(~redo[:p] & (dist_p <= arrs["annulus_radius"][:p]))
            du = up - U[t_idx]
            e_p = np.abs(yp - (y[t_idx] + np.einsum("ij,ij->i", du, new[t_idx])))
            bound = np.einsum("ij,ij->i", np.abs(du), arrs["linear_weights"][t_idx])
            bound += np.einsum("ij,ij->i", du**2, arrs["weights"][t_idx])
            redo[t_idx[bound < _plane_errors(e_p, y, opts.noise_allowance)]] = True
            stats.annulus_checks += int(t_idx.size)
            rows = np.flatnonzero(redo)
            problems = [_problem_of(U, y, i, neighbours[i], float(arrs["annulus_radius"][i]),
                                    new[i], opts) for i in rows.tolist()]
            # A model whose neighbourhood is the same starts from its old bound.
            warm = [np.zeros(D.shape[1]) if redo_geom else
                    np.concatenate([arrs["linear_weights"][i], arrs["weights"][i]])[-D.shape[1]:]
                    for (D, _), i, redo_geom in zip(problems, rows.tolist(),
                                                    np.isin(rows, r_idx).tolist(), strict=True)]
            ws = divergence_weights_warm(problems, warm)
            nu = np.zeros((len(ws), n))
            omega = np.zeros((len(ws), n))
            for b, w in enumerate(ws):
                nu[b], omega[b] = _split(w, n)
            arrs["slope"] = new
            arrs["weights"][rows] = omega
            arrs["linear_weights"][rows] = nu
            stats.models_rebuilt += int(r_idx.size)
            stats.weights_resolved += int(rows.size)
            ks, js = _line_members(X[:p], xp)
            for k, j in zip(ks.tolist(), js.tolist(), strict=True):
                lines[(k, j)] = (*lines.get((k, j), ()), p)
                lines[(p, j)] = (*lines.get((p, j), ()), k)
        return ModelSet(
            X, U, y, opts, arrs["slope"], arrs["slope_se"], arrs["weights"],
            arrs["linear_weights"], neighbours, arrs["radius"], arrs["examined_radius"],
            arrs["annulus_radius"], arrs["examined_all"], arrs["fallback"], lines, stats,
            plane_slope=arrs["plane_slope"], plane_slope_se=arrs["plane_slope_se"],
            slope_radius=arrs["slope_radius"], additive=additive,
        )


def _solve(problems: list[tuple[FloatArray, FloatArray]], n: int) -> tuple[FloatArray, FloatArray]:
    """Solve the divergence QPs; (ν, ω) stacked as (len(problems), n) each."""
    ws = divergence_weights_batch(problems)
    nu = np.zeros((len(ws), n))
    omega = np.zeros((len(ws), n))
    for b, w in enumerate(ws):
        nu[b], omega[b] = _split(w, n)
    return nu, omega


def build_models(
    U: FloatArray, y: FloatArray, options: ModelOptions, X: FloatArray | None = None
) -> ModelSet:
    """All local models of the samples (``X`` defaults to ``U`` for the line-sets)."""
    return ModelSet.build(U if X is None else X, U, y, options)
