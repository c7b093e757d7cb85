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
optimum unchanged, so no re-solve is needed).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from learner.errors import DegenerateSamplesError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

LooFitness = Literal["mean", "sum"]
EmptyAnnulus = Literal["expand", "loo", "zero"]
Divergence = Literal["quadratic", "affine"]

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


@dataclass(frozen=True)
class ModelOptions:
    """The ambiguities of the paper's model generation, as explicit options.

    Attributes:
        loo_fitness: how Algorithm 2 scores a neighbourhood from its leave-one-out errors.
            ``"sum"`` is the paper's literal sum of squared LOO errors (it grows with k by
            construction, so it stops early); ``"mean"`` divides by k, the fairer
            comparison across sizes. Default ``"mean"`` (measured: see the learner).
        annulus_factor: β of eq. (4) as a multiple of the neighbourhood size δ_k*;
            must exceed 1 (the paper requires β > δ but gives no value).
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
    """

    loo_fitness: LooFitness = "mean"
    annulus_factor: float = 2.0
    empty_annulus: EmptyAnnulus = "expand"
    divergence: Divergence = "quadratic"

    def __post_init__(self) -> None:
        if self.loo_fitness not in ("mean", "sum"):
            raise ValueError(f"loo_fitness must be 'mean' or 'sum', got {self.loo_fitness!r}")
        if not (np.isfinite(self.annulus_factor) and self.annulus_factor > 1.0):
            raise ValueError(
                f"annulus_factor must be a finite number > 1, got {self.annulus_factor!r}"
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
    """The local model of one base sample (normalised coordinates).

    Attributes:
        index: the base sample.
        neighbours: indices of ``N(k*)``, the base first.
        radius: δ_k*, the L∞ size of the neighbourhood.
        examined_radius: L∞ distance of the farthest sample Algorithm 2 looked at; a new
            sample at this distance or farther cannot change the neighbourhood.
        examined_all: Algorithm 2 ran out of samples (any new sample may change it).
        slope: the plane's coefficients ``a`` of eq. (3), score per normalised unit.
        slope_se: their standard errors from the fit's residuals (same units).
        loo: leave-one-out errors of the neighbourhood's points at k* (signed).
        annulus_radius: the radius of the annulus actually used (β, or wider if expanded).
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
    loo: FloatArray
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

    def predict(self, u: FloatArray, y_base: float, u_base: FloatArray) -> FloatArray:
        """Plane prediction ``F(u) = a·(u - u_base) + y_base`` for rows of ``u``."""
        return y_base + (np.atleast_2d(u) - u_base) @ self.slope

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


_QP_SETTINGS: clarabel.DefaultSettings | None = None
_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_IDENTITY: dict[int, sp.csc_matrix] = {}


def _identity(n: int) -> sp.csc_matrix:
    if n not in _IDENTITY:
        _IDENTITY[n] = sp.identity(n, format="csc")
    return _IDENTITY[n]


def _qp_settings() -> clarabel.DefaultSettings:
    global _QP_SETTINGS
    if _QP_SETTINGS is None:
        s = clarabel.DefaultSettings()
        s.verbose = False
        # Rows are pre-scaled; clarabel's own equilibration was seen to stall on these
        # tiny degenerate QPs (MaxIterations), so it is off.
        s.equilibrate_enable = False
        _QP_SETTINGS = s
    return _QP_SETTINGS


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


def divergence_weights_batch(problems: list[tuple[FloatArray, FloatArray]]) -> list[FloatArray]:
    """:func:`divergence_weights` for many independent problems in one clarabel solve.

    The problems are stacked block-diagonally into one QP (they share no variable, so its
    solution is theirs), which pays clarabel's per-call set-up once.
    """
    out: list[FloatArray] = [np.zeros(D.shape[1]) for D, _ in problems]
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    vals: list[FloatArray] = []
    blocks: list[tuple[int, int, FloatArray, FloatArray]] = []  # (index, offset, Dk, ek)
    n_var = 0
    n_con = 0
    for idx, (D, e) in enumerate(problems):
        keep = e > 0.0
        if not np.any(keep):
            continue
        Dk, ek = D[keep], e[keep]
        if np.any(Dk.max(axis=1) <= 0.0):
            bad = int(np.flatnonzero(Dk.max(axis=1) <= 0.0)[0])
            raise DegenerateSamplesError(
                f"an annulus point coincides with its base sample but has error {ek[bad]!r}"
            )
        mk, pk = Dk.shape
        # Each constraint divided by its error: (D_j / e_j) · ω >= 1, rows of like size.
        r, c = (a.astype(np.intp) for a in np.nonzero(Dk))
        rows.append(n_con + r)
        cols.append(n_var + c)
        vals.append(-(Dk / ek[:, None])[r, c])
        rows.append(n_con + mk + np.arange(pk, dtype=np.intp))
        cols.append(n_var + np.arange(pk, dtype=np.intp))
        vals.append(-np.ones(pk))
        blocks.append((idx, n_var, Dk, ek))
        n_var += pk
        n_con += mk + pk
    if not blocks:
        return out
    A = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n_con, n_var),
    )
    b = np.zeros(n_con)
    off = 0
    for _, _, Dk, _ in blocks:
        b[off : off + Dk.shape[0]] = -1.0
        off += Dk.shape[0] + Dk.shape[1]
    solver = clarabel.DefaultSolver(
        _identity(n_var), np.zeros(n_var), A, b, [clarabel.NonnegativeConeT(n_con)],
        _qp_settings(),
    )
    sol = solver.solve()
    if sol.status not in _SOLVED:
        raise DegenerateSamplesError(
            f"divergence QP ({len(blocks)} blocks, {n_con} constraints) not solved: {sol.status}"
        )
    x = np.maximum(np.asarray(sol.x), 0.0)
    for idx, offset, Dk, ek in blocks:
        w = x[offset : offset + Dk.shape[1]]
        # Restore exact feasibility lost to the solver's tolerance (a factor < 1 + 1e-7).
        short = ek / np.maximum(Dk @ w, 1e-300)
        out[idx] = w * max(1.0, float(short.max()))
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


@dataclass
class _Neighbourhood:
    neighbours: IntArray
    radius: float
    examined_radius: float
    examined_all: bool
    loo: FloatArray


def loo_fitness_profile(
    Z: FloatArray, y: FloatArray, k_lo: int, k_hi: int, fitness: LooFitness
) -> FloatArray:
    """Algorithm 2's fitness ``η_k`` for every k in ``[k_lo, k_hi]`` at once, (K,).

    ``η_k`` is the sum (or mean) of squared leave-one-out residuals of the affine fit to
    the first k rows of ``Z`` (rows ordered by distance), from the hat matrix of each
    prefix: prefix Gram matrices by cumulative sums, then ``h_jj`` and residuals for all
    prefixes in a few batched products. NaN where the fit or a leave-one-out fit is not
    unique. Equal to :func:`loo_errors` on each prefix (tested).
    """
    Zk, yk = Z[:k_hi], y[:k_hi]
    p = Zk.shape[1]
    G = np.cumsum(Zk[:, :, None] * Zk[:, None, :], axis=0)[k_lo - 1 : k_hi]
    zy = np.cumsum(Zk * yk[:, None], axis=0)[k_lo - 1 : k_hi]
    ev = np.linalg.eigvalsh(G)
    valid = ev[:, 0] > _RANK_RTOL * np.maximum(ev[:, -1], 1.0)
    Ginv = np.linalg.inv(np.where(valid[:, None, None], G, np.eye(p)))
    beta = np.einsum("kab,kb->ka", Ginv, zy)
    H = np.einsum("ja,kab,jb->kj", Zk, Ginv, Zk)
    R = yk[None, :] - beta @ Zk.T
    ks = np.arange(k_lo, k_hi + 1)
    inside = np.arange(k_hi)[None, :] < ks[:, None]
    Hin = np.where(inside, H, 0.0)
    valid &= Hin.max(axis=1) < 1.0 - _LEVERAGE_MARGIN
    with np.errstate(divide="ignore", invalid="ignore"):
        E = np.where(inside, R / np.where(inside, 1.0 - Hin, 1.0), 0.0)
    eta = np.einsum("kj,kj->k", E, E)
    if fitness == "mean":
        eta = eta / ks
    return np.where(valid, eta, np.nan)


#: How many neighbourhood sizes Algorithm 2 scores per batch.
_K_BLOCK = 24


def _select_neighbourhood(
    U: FloatArray, y: FloatArray, i: int, dist: FloatArray, options: ModelOptions
) -> _Neighbourhood:
    """Algorithm 2: grow k from n + 2 while the LOO fitness does not increase.

    Sizes whose plane is not unique are skipped (the neighbourhood expands); the search
    stops at the first k whose fitness exceeds that of k - 1, keeping k - 1.
    """
    m, n = U.shape
    order = np.argsort(dist, kind="stable")
    order = np.concatenate(([i], order[order != i]))
    Z = np.hstack([np.ones((m, 1)), U[order] - U[i]])
    yo = y[order]
    k_lo = n + 2
    if k_lo > m:
        raise DegenerateSamplesError(f"need at least n + 2 = {k_lo} samples, got {m}")
    k_star = 0
    eta_prev = np.nan
    examined = m
    examined_all = True
    while k_lo <= m:
        k_hi = min(m, k_lo + _K_BLOCK - 1)
        eta = loo_fitness_profile(Z, yo, k_lo, k_hi, options.loo_fitness)
        stop = False
        for off, e in enumerate(eta.tolist()):
            k = k_lo + off
            if e != e:  # NaN: not unique yet
                if k_star:  # adding a row never makes a unique fit non-unique
                    raise AssertionError("leave-one-out fit lost uniqueness")  # pragma: no cover
                continue
            if k_star and e > eta_prev:
                examined, examined_all, stop = k, False, True
                break
            k_star, eta_prev = k, e
        if stop:
            break
        k_lo = k_hi + 1
    if not k_star:
        raise DegenerateSamplesError(
            f"the {m} samples do not determine a plane around sample {i} "
            f"(fewer than n + 2 = {n + 2} samples in general position)"
        )
    loo = loo_errors(Z[:k_star], yo[:k_star])
    assert loo is not None
    return _Neighbourhood(
        neighbours=order[:k_star].astype(np.intp),
        radius=float(dist[order[k_star - 1]]),
        examined_radius=float(dist[order[examined - 1]]),
        examined_all=examined_all,
        loo=loo,
    )


def _annulus(
    dist: FloatArray, nb: _Neighbourhood, options: ModelOptions
) -> tuple[IntArray, float, bool]:
    """Eq. (4): samples outside ``N`` within β; with the empty-annulus rule applied."""
    beta = options.annulus_factor * max(nb.radius, 1e-12)
    outside = np.ones(dist.size, dtype=bool)
    outside[nb.neighbours] = False
    M = np.flatnonzero(outside & (dist <= beta))
    if M.size or options.empty_annulus != "expand" or not np.any(outside):
        return M.astype(np.intp), beta, M.size == 0
    r = float(dist[outside].min())
    return np.flatnonzero(outside & (dist <= r)).astype(np.intp), r, True


def _build_geometry(
    U: FloatArray, y: FloatArray, i: int, options: ModelOptions
) -> tuple[LocalModel, tuple[FloatArray, FloatArray]]:
    """Neighbourhood, plane and annulus of sample ``i``; weights left to solve (zero)."""
    n = U.shape[1]
    dist = np.max(np.abs(U - U[i]), axis=1)
    nb = _select_neighbourhood(U, y, i, dist, options)
    others = nb.neighbours[1:]
    dU = U[others] - U[i]
    dy = y[others] - y[i]
    slope, *_ = np.linalg.lstsq(dU, dy, rcond=None)
    dof = others.size - n
    resid = dy - dU @ slope
    sigma2 = float(resid @ resid) / dof if dof > 0 else np.inf
    slope_se = np.sqrt(sigma2 * np.diag(np.linalg.pinv(dU.T @ dU)))
    M, beta, fallback = _annulus(dist, nb, options)
    e = np.abs(y[M] - (y[i] + (U[M] - U[i]) @ slope))
    if M.size:
        problem = (bound_features(U[M] - U[i], options.divergence), e)
    elif options.empty_annulus == "loo":
        problem = (bound_features(dU, options.divergence), np.abs(nb.loo[1:]))
    else:
        p = n if options.divergence == "quadratic" else 2 * n
        problem = (np.zeros((0, p)), np.zeros(0))
    model = LocalModel(
        index=i,
        neighbours=nb.neighbours,
        radius=nb.radius,
        examined_radius=nb.examined_radius,
        examined_all=nb.examined_all,
        slope=slope,
        slope_se=slope_se,
        loo=nb.loo,
        annulus_radius=beta,
        annulus=M,
        annulus_errors=e,
        weights=np.zeros(n),
        linear_weights=np.zeros(n),
        fallback=fallback,
    )
    return model, problem


def _solve_all(
    pending: list[tuple[LocalModel, tuple[FloatArray, FloatArray]]],
) -> list[LocalModel]:
    """Fill in the divergence weights of models, all QPs in one solve."""
    ws = divergence_weights_batch([prob for _, prob in pending])
    n = pending[0][0].slope.size if pending else 0
    out = []
    for (mdl, _), w in zip(pending, ws, strict=True):
        nu, omega = _split(w, n)
        out.append(replace(mdl, weights=omega, linear_weights=nu))
    return out


def build_models(
    U: FloatArray, y: FloatArray, indices: list[int], options: ModelOptions
) -> list[LocalModel]:
    """The local models of the samples ``indices``."""
    return _solve_all([_build_geometry(U, y, i, options) for i in indices])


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
    """Local models of every sample, with their line-sets (normalised coordinates).

    Build with :meth:`build`; grow with :meth:`extended`. Treat as immutable.

    Attributes:
        X: samples in the caller's units (m, n); line-sets compare these exactly.
        U: the same in normalised units (m, n).
        y: scores (m,).
        models: one :class:`LocalModel` per sample.
        lines: ``(i, j) -> indices`` of the line-set ``L_j^(i)`` of eq. (10).
    """

    X: FloatArray
    U: FloatArray
    y: FloatArray
    options: ModelOptions
    models: list[LocalModel]
    lines: dict[tuple[int, int], tuple[int, ...]]
    stats: BuildStats = field(default_factory=BuildStats)

    @property
    def m(self) -> int:
        return int(self.y.size)

    @classmethod
    def build(
        cls, X: FloatArray, U: FloatArray, y: FloatArray, options: ModelOptions
    ) -> ModelSet:
        """Build every local model from scratch."""
        models = build_models(U, y, list(range(y.size)), options)
        lines: dict[tuple[int, int], tuple[int, ...]] = {}
        for i in range(y.size):
            ks, js = _line_members(X, X[i])
            for k, j in zip(ks.tolist(), js.tolist(), strict=True):
                lines[(i, j)] = (*lines.get((i, j), ()), k)
        stats = BuildStats(models_rebuilt=len(models), weights_resolved=len(models))
        return cls(X, U, y, options, models, lines, stats)

    def extended(self, X_new: FloatArray, U_new: FloatArray, y_new: FloatArray) -> ModelSet:
        """A new set with the samples appended, rebuilding only the models they touch.

        A model is rebuilt when the new sample lies closer than the farthest sample its
        neighbourhood search examined; its weights are re-solved when the sample joins its
        annulus and the old bound does not already cover the new error (an added
        constraint that the old optimum satisfies leaves the optimum unchanged).
        """
        X, U, y = self.X, self.U, self.y
        models = list(self.models)
        lines = dict(self.lines)
        stats = BuildStats()
        opts = self.options
        for xp, up, yp in zip(X_new, U_new, y_new, strict=True):
            p = y.size
            X = np.vstack([X, xp])
            U = np.vstack([U, up])
            y = np.append(y, yp)
            dist_p = np.max(np.abs(U[:p] - up), axis=1)
            pending: list[tuple[LocalModel, tuple[FloatArray, FloatArray]]] = []
            for i in range(p):
                old = models[i]
                if old.examined_all or dist_p[i] < old.examined_radius or (
                    old.fallback and dist_p[i] <= old.annulus_radius
                ):
                    pending.append(_build_geometry(U, y, i, opts))
                    stats.models_rebuilt += 1
                elif dist_p[i] <= old.annulus_radius:
                    stats.annulus_checks += 1
                    du = U[p] - U[i]
                    e_p = abs(float(y[p] - (y[i] + du @ old.slope)))
                    grown = replace(
                        old,
                        annulus=np.append(old.annulus, p).astype(np.intp),
                        annulus_errors=np.append(old.annulus_errors, e_p),
                    )
                    if float(old.error_bound(du)[0]) >= e_p:
                        models[i] = grown  # old optimum satisfies the new constraint
                    else:
                        feats = bound_features(U[grown.annulus] - U[i], opts.divergence)
                        pending.append((grown, (feats, grown.annulus_errors)))
            pending.append(_build_geometry(U, y, p, opts))
            stats.models_rebuilt += 1
            stats.weights_resolved += len(pending)
            models.append(models[0])  # placeholder for p, replaced below
            for mdl in _solve_all(pending):
                models[mdl.index] = mdl
            ks, js = _line_members(X[:p], xp)
            for k, j in zip(ks.tolist(), js.tolist(), strict=True):
                lines[(k, j)] = (*lines.get((k, j), ()), p)
                lines[(p, j)] = (*lines.get((p, j), ()), k)
        return ModelSet(X, U, y, opts, models, lines, stats)

    def slopes(self) -> FloatArray:
        """Plane slopes ``a`` of every model, (m, n)."""
        return np.array([mdl.slope for mdl in self.models])

    def slope_errors(self) -> FloatArray:
        """Standard errors of the plane slopes, (m, n)."""
        return np.array([mdl.slope_se for mdl in self.models])

    def weights(self) -> FloatArray:
        """Divergence weights ω of every model, (m, n)."""
        return np.array([mdl.weights for mdl in self.models])

    def linear_weights(self) -> FloatArray:
        """Linear divergence weights ν of every model, (m, n) (zero for quadratic)."""
        return np.array([mdl.linear_weights for mdl in self.models])
