"""Slope estimators of the local models (issue 16), beside the paper's eq. (3) plane.

All work in normalised coordinates ``u ∈ [0, 1]^n``; slopes are in score units per
normalised unit. Each returns, per base, the slope ``a`` that the linear predictor
``F(u) = y_i + (u - u_i) · a`` of the model uses (the move's slope and the annulus errors
the divergence bound is fitted to), and its standard errors.

* :func:`kernel_slopes` — a Gaussian-weighted local linear fit through the base over the
  samples within ``kernel_support`` neighbourhood radii (L∞), bandwidth
  ``kernel_bandwidth`` radii (Euclidean): more samples than ``N(i)``, the near ones
  counting most.
* :func:`quadratic_slopes` — a second-order fit through the base (linear plus diagonal
  quadratic terms) over the nearest ``max(k*, quadratic_factor·(2n + 1) + 1)`` samples;
  the slope is the fitted gradient at the base.
* :func:`pooled_slopes` — each model's plane slope pooled with the plane slopes of its
  neighbourhood's members, weighted by inverse variance (their ``slope_se``) times a
  Gaussian of their distance (bandwidth ``pool_bandwidth`` radii).
* :func:`additive_slopes` — a global additive model ``Σ_j g_j(u_j)`` (cubic B-splines per
  axis, ridge least squares; knots and ridge chosen by leave-one-out PRESS), whose
  gradient replaces every plane's slope only if its leave-one-out error is below the local
  planes' (held-out prediction of each base from its neighbourhood without it) and its
  leave-one-out R² is at least 0.3; otherwise it switches itself off (``None``).
  Schwefel is separable, so an additive model is exact there in the limit: it is a strong
  prior for that benchmark, not for the pour in general.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = [
    "AdditiveFit",
    "additive_slopes",
    "kernel_slopes",
    "plane_loo_at_base",
    "pooled_slopes",
    "quadratic_slopes",
]

#: Bases per block of the kernel fit ((block, m, n) temporaries).
_BLOCK = 128


def kernel_slopes(
    U: FloatArray, y: FloatArray, idx: IntArray, dist: FloatArray, radius: FloatArray,
    bandwidth: float, support: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Gaussian-weighted linear fits through each base of ``idx`` (see the module).

    ``dist`` (B, m) are the L∞ distances from the bases, ``radius`` (B,) their
    neighbourhood radii. Returns slopes (B, n), standard errors (B, n) and the support
    radii (B,) (a sample beyond the support cannot change the fit)."""
    B = idx.size
    n = U.shape[1]
    slope = np.empty((B, n))
    se = np.empty((B, n))
    R = support * np.maximum(radius, 1e-12)
    h = bandwidth * np.maximum(radius, 1e-12)
    for lo in range(0, B, _BLOCK):
        sl = slice(lo, min(B, lo + _BLOCK))
        dU = U[None, :, :] - U[idx[sl]][:, None, :]  # (b, m, n)
        dy = y[None, :] - y[idx[sl]][:, None]
        d2 = np.einsum("bja,bja->bj", dU, dU)
        w = np.exp(-0.5 * d2 / h[sl, None] ** 2) * (dist[sl] <= R[sl, None])
        G = np.einsum("bj,bja,bjc->bac", w, dU, dU)
        a = np.linalg.solve(G, np.einsum("bj,bja,bj->ba", w, dU, dy)[..., None])[..., 0]
        r = dy - np.einsum("bja,ba->bj", dU, a)
        sw, sw2 = w.sum(axis=1), (w**2).sum(axis=1)
        neff = sw**2 / np.maximum(sw2, 1e-300)
        with np.errstate(divide="ignore", invalid="ignore"):
            s2 = np.where(neff > n + 1, np.einsum("bj,bj->b", w, r * r) / sw * neff
                          / (neff - n), np.inf)
        Ginv = np.linalg.inv(G)
        G2 = np.einsum("bj,bja,bjc->bac", w**2, dU, dU)
        cov = Ginv @ G2 @ Ginv
        slope[sl] = a
        se[sl] = np.sqrt(np.maximum(s2[:, None] * np.diagonal(cov, axis1=1, axis2=2), 0.0))
    return slope, se, R


def quadratic_slopes(
    U: FloatArray, y: FloatArray, idx: IntArray, order: IntArray, dist: FloatArray,
    k_star: IntArray, factor: float, plane_slope: FloatArray, plane_se: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Diagonal second-order fits through each base (see the module): the gradient at the
    base. ``order`` (B, m) sorts the samples by distance from each base (base first).
    Where the design is rank-deficient the plane's slope is kept. Returns slopes (B, n),
    standard errors (B, n) and the radius of the samples used (B,)."""
    m, n = U.shape
    B = idx.size
    q = np.minimum(np.maximum(k_star, int(np.ceil(factor * (2 * n + 1))) + 1), m)
    K = int(q.max())
    rows = order[:, 1:K]
    mask = (np.arange(1, K)[None, :] < q[:, None]).astype(float)
    dU = (U[rows] - U[idx][:, None, :]) * mask[..., None]
    dy = (y[rows] - y[idx][:, None]) * mask
    Z = np.concatenate([dU, dU**2], axis=2)  # (B, K-1, 2n)
    G = np.einsum("bja,bjc->bac", Z, Z)
    slope = plane_slope.copy()
    se = plane_se.copy()
    cond = np.linalg.cond(G)
    ok = np.isfinite(cond) & (cond < 1e12) & (q - 1 > 2 * n)
    if np.any(ok):
        Gi = np.linalg.inv(G[ok])
        beta = np.einsum("bac,bc->ba", Gi, np.einsum("bja,bj->ba", Z[ok], dy[ok]))
        r = dy[ok] - np.einsum("bja,ba->bj", Z[ok], beta)
        dof = q[ok] - 1 - 2 * n
        s2 = np.einsum("bj,bj->b", r, r) / dof
        slope[ok] = beta[:, :n]
        se[ok] = np.sqrt(s2[:, None] * np.diagonal(Gi, axis1=1, axis2=2)[:, :n])
    b = np.arange(B)
    used_r = dist[b, order[b, q - 1]]
    return slope, se, used_r


def pooled_slopes(
    U: FloatArray, plane_slope: FloatArray, plane_se: FloatArray,
    neighbours: list[IntArray], radius: FloatArray, bandwidth: float,
    rows: IntArray | None = None,
) -> FloatArray:
    """Each model's slope pooled with its neighbourhood members' plane slopes, per axis,
    weighted by ``exp(-d²/2h²) / se²`` (``h = bandwidth · radius``, Euclidean ``d``).
    ``rows``: the models to compute (None: all). A pool whose members all have infinite
    standard errors keeps the base's own slope. Returns (len(rows), n)."""
    rows = np.arange(len(neighbours), dtype=np.intp) if rows is None else rows
    if rows.size == 0:
        return np.zeros((0, U.shape[1]))
    ks = np.array([neighbours[i].size for i in rows.tolist()])
    K = int(ks.max())
    P = np.zeros((rows.size, K), dtype=np.intp)
    inside = np.arange(K)[None, :] < ks[:, None]
    P[inside] = np.concatenate([neighbours[i] for i in rows.tolist()])
    d2 = np.sum((U[P] - U[rows][:, None, :]) ** 2, axis=2)
    h = bandwidth * np.maximum(radius[rows], 1e-12)
    g = np.exp(-0.5 * d2 / h[:, None] ** 2) * inside
    var = plane_se[P] ** 2  # (B, K, n)
    floor = 1e-300 + 1e-24 * float(np.max(plane_slope**2, initial=0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(np.isfinite(var), g[..., None] / np.maximum(var, floor), 0.0)
        tot = w.sum(axis=1)
        pooled = np.einsum("bka,bka->ba", w, plane_slope[P]) / tot
    return np.where(tot > 0, pooled, plane_slope[rows])


def plane_loo_at_base(U: FloatArray, y: FloatArray, neighbours: list[IntArray]) -> FloatArray:
    """Per model, the held-out error at its base: ``y_i`` minus the affine fit of its
    neighbourhood without the base, evaluated at the base (NaN where that fit is not
    unique)."""
    m, _n = U.shape
    ks = np.array([nb.size - 1 for nb in neighbours])
    K = int(ks.max())
    P = np.zeros((m, K), dtype=np.intp)
    inside = np.arange(K)[None, :] < ks[:, None]
    P[inside] = np.concatenate([nb[1:] for nb in neighbours])
    Z = np.concatenate([np.ones((m, K, 1)), U[P] - U[:, None, :]], axis=2) * inside[..., None]
    yy = (y[P] - y[:, None]) * inside
    G = np.einsum("bja,bjc->bac", Z, Z)
    rhs = np.einsum("bja,bj->ba", Z, yy)
    err = np.full(m, np.nan)
    ok = np.linalg.cond(G) < 1e12
    if np.any(ok):
        beta = np.linalg.solve(G[ok], rhs[ok][..., None])[..., 0]
        err[ok] = -beta[:, 0]  # y_i - (y_i + intercept)
    return err


@dataclass(frozen=True)
class AdditiveFit:
    """The additive model chosen by PRESS: knots intervals per axis, ridge, its and the
    planes' leave-one-out RMS error (score units), and whether it is used."""

    intervals: int
    ridge: float
    loo_rms: float
    plane_loo_rms: float
    used: bool
    coef: FloatArray | None = None  # (n * (intervals + 3),): per axis, its B-spline's
    m: int = 0  # the number of samples it was fitted to
    #: 1 - (leave-one-out RMS)² / var(y): the share of the scores' variance it predicts
    #: held out (NaN when no model was fitted).
    loo_r2: float = float("nan")

    def gradient(self, u: FloatArray) -> FloatArray:
        """``∂g_j/∂u_j`` at the rows of ``u`` (k, n): the additive slopes there."""
        assert self.coef is not None
        t = _knots(self.intervals)
        nb = self.intervals + 3
        return np.column_stack([
            BSpline(t, self.coef[j * nb : (j + 1) * nb], 3).derivative()(u[:, j])
            for j in range(u.shape[1])])

    def curves(self, u: FloatArray) -> FloatArray:
        """``g_j(u_j)`` of each axis at the rows of ``u`` (k, n) (the mean left out)."""
        assert self.coef is not None
        t = _knots(self.intervals)
        nb = self.intervals + 3
        return np.column_stack([BSpline(t, self.coef[j * nb : (j + 1) * nb], 3)(u[:, j])
                                for j in range(u.shape[1])])

    def moves_to(self, U: FloatArray, need: FloatArray, grid: int = 2001) -> FloatArray:
        """Per base and axis, the single-parameter change ``Δu`` (m, n) after which the
        additive model predicts the base's score plus ``need`` (m,): the root of
        ``g_j(u_ij + Δ) - g_j(u_ij) = need_i`` nearest the base in [0, 1] (linear
        interpolation on a grid of ``grid`` points per axis); NaN where there is none."""
        m, n = U.shape
        ug = np.linspace(0.0, 1.0, grid)
        G = self.curves(np.repeat(ug[:, None], n, axis=1))  # (grid, n)
        g0 = self.curves(U)  # (m, n)
        out = np.full((m, n), np.nan)
        for j in range(n):
            h = G[None, :, j] - (g0[:, j] + need)[:, None]  # (m, grid)
            cross = np.signbit(h[:, :-1]) != np.signbit(h[:, 1:])
            with np.errstate(divide="ignore", invalid="ignore"):
                frac = h[:, :-1] / (h[:, :-1] - h[:, 1:])
            roots = np.where(cross, ug[:-1] + frac * (ug[1] - ug[0]), np.nan)
            dist = np.abs(roots - U[:, j : j + 1])
            k = np.argmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
            r = roots[np.arange(m), k]
            out[:, j] = r - U[:, j]
        return out


#: Knot intervals per axis and relative ridges tried by the additive model's PRESS search.
_INTERVALS = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
_RIDGES = (1e-8, 1e-6, 1e-4, 1e-2, 1e-1, 1.0)


#: The additive model's least leave-one-out R² to be used: beating the planes is not enough
#: where the planes are useless too (sum_of_sines at 200 samples: planes 2.53, additive
#: 1.61 RMS, R² ≈ 0: a smooth additive fit there predicts the mean, not the slopes).
#: Measured R² (seed 0, sizes 50-1000): sum_of_sines -0.17..0.14, Schwefel 0.37 at 50 and
#: >= 0.91 from 100, Rastrigin >= 0.96; 0.3 separates them (the pour's planes beat it).
_MIN_R2 = 0.3


def _knots(intervals: int, degree: int = 3) -> FloatArray:
    inner = np.linspace(0.0, 1.0, intervals + 1)
    return np.concatenate([np.zeros(degree), inner, np.ones(degree)])


def additive_slopes(
    U: FloatArray, y: FloatArray, neighbours: list[IntArray],
) -> tuple[FloatArray | None, AdditiveFit]:
    """The gradient of a global additive B-spline model at every sample (see the module),
    or None when its leave-one-out error is not below the local planes'."""
    m, n = U.shape
    yc = y - y.mean()
    best: tuple[float, int, float, FloatArray] | None = None
    for K in _INTERVALS:
        p = n * (K + 3)
        if p > 4 * m:
            break
        t = _knots(K)
        Phi = np.hstack([BSpline.design_matrix(np.clip(U[:, j], 0.0, 1.0), t, 3).toarray()
                         for j in range(n)])
        Uq, s, Vt = np.linalg.svd(Phi, full_matrices=False)
        uy = Uq.T @ yc
        scale = float(np.mean(s**2))
        for lam_rel in _RIDGES:
            lam = lam_rel * scale
            f = s**2 / (s**2 + lam)
            fit = Uq @ (f * uy)
            h = np.einsum("ik,k,ik->i", Uq, f, Uq)
            # the mean is fitted too: its leverage is 1/m
            loo = (yc - fit) / np.maximum(1.0 - h - 1.0 / m, 1e-9)
            press = float(np.sqrt(np.mean(loo**2)))
            if best is None or press < best[0]:
                coef = Vt.T @ (s / (s**2 + lam) * uy)
                best = (press, K, lam_rel, coef)
    plane = plane_loo_at_base(U, y, neighbours)
    plane_rms = float(np.sqrt(np.nanmean(plane**2))) if np.any(np.isfinite(plane)) else np.inf
    if best is None:
        return None, AdditiveFit(0, 0.0, np.inf, plane_rms, False, None, m)
    press, K, lam_rel, coef = best
    r2 = 1.0 - press**2 / max(float(np.var(y)), 1e-300)
    used = press < plane_rms and r2 >= _MIN_R2
    fit = AdditiveFit(K, lam_rel, press, plane_rms, used, coef if used else None, m, r2)
    logger.debug("additive slope model: %s", fit)
    if not used:
        return None, fit
    return fit.gradient(U), fit
