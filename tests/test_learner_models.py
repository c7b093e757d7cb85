"""The maths of model generation, as properties: planes, leave-one-out, the divergence QP,
incremental updates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from learner import LocalModelLearner
from learner.functions import schwefel
from learner.local_models import (
    ModelOptions,
    ModelSet,
    bound_features,
    divergence_weights,
    divergence_weights_batch,
    loo_errors,
    loo_fitness_profile,
)

BOUNDS5 = np.tile([-1.0, 1.0], (5, 1))


def _samples(seed: int, m: int, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (m, n))
    return X, schwefel(X)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(8, 40), n=st.integers(1, 5))
def test_plane_is_recovered_exactly_on_a_linear_function(seed: int, m: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-5, 0, n)
    hi = lo + rng.uniform(0.5, 5, n)
    X = lo + rng.uniform(size=(m + n, n)) * (hi - lo)
    a = rng.normal(size=n) * 3
    y = X @ a + rng.normal()
    learner = LocalModelLearner(np.column_stack([lo, hi]), e_max=0.1)
    ms = learner.models(X, y)
    # Slopes are per normalised unit: a_u = a * (high - low).
    np.testing.assert_allclose(ms.slope, np.tile(a * (hi - lo), (m + n, 1)), rtol=1e-7, atol=1e-8)
    # A plane with no error has nothing to bound: ν = ω = 0 everywhere.
    assert np.all(ms.weights <= 1e-6 * np.abs(a).max())
    assert np.all(ms.linear_weights <= 1e-6 * np.abs(a).max())


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(4, 30), p=st.integers(1, 4))
def test_loo_errors_equal_explicit_refits(seed: int, k: int, p: int) -> None:
    rng = np.random.default_rng(seed)
    Z = np.hstack([np.ones((k, 1)), rng.normal(size=(k, p))])
    y = rng.normal(size=k) + Z @ rng.normal(size=p + 1)
    e = loo_errors(Z, y)
    if k <= p + 1:
        assert e is None
        return
    assert e is not None
    for j in range(k):
        keep = np.arange(k) != j
        beta, *_ = np.linalg.lstsq(Z[keep], y[keep], rcond=None)
        assert e[j] == pytest.approx(y[j] - Z[j] @ beta, rel=1e-7, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), fitness=st.sampled_from(["mean", "sum"]))
@example(seed=19566, fitness="mean")  # a prefix of 5 points with a leverage-1 point
def test_batched_loo_profile_equals_prefix_refits(seed: int, fitness: str) -> None:
    rng = np.random.default_rng(seed)
    B, K, n = 3, 20, 3
    Z = np.concatenate([np.ones((B, K, 1)), rng.normal(size=(B, K, n))], axis=2)
    y = rng.normal(size=(B, K))
    eta = loo_fitness_profile(Z, y, n + 2, K, fitness)  # type: ignore[arg-type]
    for b in range(B):
        for off, k in enumerate(range(n + 2, K + 1)):
            e = loo_errors(Z[b, :k], y[b, :k])
            if e is None:  # a leave-one-out fit that is not unique (leverage 1): no fitness
                assert np.isnan(eta[b, off])
                continue
            want = float(e @ e) / (k if fitness == "mean" else 1)
            assert eta[b, off] == pytest.approx(want, rel=1e-6)


def test_loo_profile_marks_non_unique_fits() -> None:
    # Four points on a line in 2-D: no plane is determined until an off-line point comes.
    u = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [0.5, 1], [2.5, 1.5]], dtype=float)
    Z = np.hstack([np.ones((6, 1)), u])[None]
    eta = loo_fitness_profile(Z, np.arange(6, dtype=float)[None], 4, 6, "mean")
    assert np.isnan(eta[0, 0])  # k = 4: collinear
    assert np.isnan(eta[0, 1])  # k = 5: one point off the line has leverage 1
    assert np.isfinite(eta[0, 2])


def _feasible_perturbations(D: np.ndarray, e: np.ndarray, w: np.ndarray, rng: np.random.Generator):
    for _ in range(200):
        cand = np.maximum(w + rng.normal(scale=0.05 * (np.abs(w).max() + 1e-3), size=w.size), 0)
        if np.all(D @ cand >= e):
            yield cand


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), M=st.integers(1, 40), p=st.integers(1, 10))
# Found by this test: a constraint needing w ~ 2e13 beside an ordinary one; both clarabel
# solves fail (PrimalInfeasible), the active-set fallback is exact.
@example(seed=704664, M=10, p=1)
def test_divergence_qp_is_feasible_and_optimal(seed: int, M: int, p: int) -> None:
    rng = np.random.default_rng(seed)
    D = rng.uniform(0, 1, (M, p)) ** 2
    e = rng.uniform(0, 2, M)
    e[rng.uniform(size=M) < 0.1] = 0.0
    w = divergence_weights(D, e)
    assert np.all(w >= 0)
    assert np.all(D @ w >= e * (1 - 1e-12))  # every constraint holds
    for cand in _feasible_perturbations(D, e, w, rng):
        assert cand @ cand >= w @ w * (1 - 1e-6)  # no feasible point is shorter
    ref = minimize(lambda v: v @ v, np.full(p, 10.0), jac=lambda v: 2 * v, method="SLSQP",
                   bounds=[(0, None)] * p,
                   constraints=[{"type": "ineq", "fun": lambda v: D @ v - e, "jac": lambda v: D}],
                   options={"ftol": 1e-14, "maxiter": 500})
    if ref.success and np.all(D @ ref.x >= e * (1 - 1e-9)):
        assert w @ w <= ref.x @ ref.x * (1 + 1e-6) + 1e-12  # no worse than SLSQP


def test_divergence_qp_without_positive_errors_is_zero() -> None:
    assert np.array_equal(divergence_weights(np.ones((3, 2)), np.zeros(3)), np.zeros(2))
    assert np.array_equal(divergence_weights(np.zeros((0, 4)), np.zeros(0)), np.zeros(4))


def test_batched_qp_equals_separate_solves() -> None:
    rng = np.random.default_rng(3)
    probs = [(rng.uniform(size=(m, 4)) ** 2, rng.uniform(0.1, 1, m)) for m in (1, 5, 30, 80)]
    batch = divergence_weights_batch(probs)
    for (D, e), w in zip(probs, batch, strict=True):
        np.testing.assert_allclose(w, divergence_weights(D, e), rtol=1e-5, atol=1e-9)


def test_bound_features_shapes() -> None:
    d = np.array([[0.1, -0.2]])
    np.testing.assert_allclose(bound_features(d, "quadratic"), [[0.01, 0.04]])
    np.testing.assert_allclose(bound_features(d, "affine"), [[0.1, 0.2, 0.01, 0.04]])


@pytest.mark.parametrize(
    "options",
    [
        ModelOptions(),
        ModelOptions(slope="plane"),
        ModelOptions(slope="plane", bound_data="annulus+loo"),
        ModelOptions(divergence="quadratic", annulus_factor=2.0),
        ModelOptions(loo_fitness="sum", divergence="quadratic", annulus_factor=1.5),
        ModelOptions(empty_annulus="loo", annulus_factor=1.1),
        ModelOptions(empty_annulus="zero", annulus_factor=1.05),
        ModelOptions(bound_data="annulus+loo"),
        ModelOptions(slope="kernel"),
        ModelOptions(slope="kernel", kernel_bandwidth=0.5, kernel_support=3.0),
        ModelOptions(slope="quadratic"),
        ModelOptions(slope="quadratic", quadratic_factor=2.0, bound_data="annulus+loo"),
        ModelOptions(slope="pooled"),
        ModelOptions(slope="additive"),
        ModelOptions(slope="additive", additive_refit=0.0),
    ],
)
def test_incremental_equals_full_rebuild(options: ModelOptions) -> None:
    # The additive model is refitted at every extension here (additive_refit=0), so that
    # an extension equals a full rebuild (tests/test_learner_slopes.py checks the refit).
    options = dataclasses.replace(options, additive_refit=0.0)
    X, y = _samples(7, 60)
    U = (X + 1) / 2
    ms = ModelSet.build(X[:40], U[:40], y[:40], options)
    for k, step in ((40, 4), (44, 1), (45, 1), (46, 3), (49, 1), (50, 10)):
        ms = ms.extended(X[k : k + step], U[k : k + step], y[k : k + step])
        full = ModelSet.build(X[: k + step], U[: k + step], y[: k + step], options)
        for a, b in zip(ms.neighbours, full.neighbours, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(ms.slope, full.slope, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ms.radius, full.radius)
        np.testing.assert_allclose(ms.annulus_radius, full.annulus_radius)
        np.testing.assert_allclose(ms.weights, full.weights, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(ms.linear_weights, full.linear_weights, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(ms.slope_se, full.slope_se, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ms._plane_slope, full._plane_slope, rtol=1e-10, atol=1e-12)
        assert ms.lines == full.lines
        if step == 1 and options.slope == "plane" and options.bound_data == "annulus":
            assert ms.stats.models_rebuilt < full.m / 2  # it did not rebuild everything


def test_the_learner_and_model_options_share_one_set_of_defaults() -> None:
    # The measured defaults (affine bound, beta = 3) are defined once, in ModelOptions.
    assert ModelOptions().divergence == "affine"
    assert ModelOptions().annulus_factor == 3.0
    assert LocalModelLearner(BOUNDS5).options == ModelOptions()
    lm = LocalModelLearner(BOUNDS5, options=ModelOptions(loo_fitness="sum"), annulus_factor=2.5)
    assert lm.options == ModelOptions(loo_fitness="sum", annulus_factor=2.5)


def test_incremental_learner_proposes_what_a_full_rebuild_proposes() -> None:
    X, y = _samples(11, 50)
    # additive_refit=0: the additive model refitted at every extension, as a rebuild does.
    opts = ModelOptions(additive_refit=0.0)
    inc = LocalModelLearner(BOUNDS5, e_max=0.005, options=opts)
    full = LocalModelLearner(BOUNDS5, e_max=0.005, incremental=False, options=opts)
    target = float(np.median(y)) + 0.0123
    for _ in range(8):
        a = inc.propose(X, y, target)
        b = full.propose(X, y, target)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        X = np.vstack([X, a])
        y = np.append(y, schwefel(a[None])[0])


def test_annulus_holds_the_samples_between_the_neighbourhood_and_beta() -> None:
    X, y = _samples(5, 80)
    ms = ModelSet.build(X, (X + 1) / 2, y, ModelOptions(annulus_factor=2.0))
    for i in (0, 17, 79):
        mdl = ms.model(i)
        dist = np.max(np.abs(ms.U - ms.U[i]), axis=1)
        assert mdl.neighbours[0] == i
        assert np.all(dist[mdl.neighbours] <= mdl.radius)
        assert mdl.annulus_radius == pytest.approx(2.0 * mdl.radius)
        outside = np.setdiff1d(np.arange(ms.m), mdl.neighbours)
        want = outside[dist[outside] <= mdl.annulus_radius]
        np.testing.assert_array_equal(np.sort(mdl.annulus), want)
        # The bound covers every annulus error (eq. 8).
        du = ms.U[mdl.annulus] - ms.U[i]
        assert np.all(mdl.error_bound(du) >= mdl.annulus_errors * (1 - 1e-9))
