"""Slope estimators (issue 16) and the first-move slope diagnosis."""

from __future__ import annotations

import numpy as np
import pytest

from learner import LearnerError, LocalModelLearner
from learner.benchmark import initial_set
from learner.diagnostics import diagnose_first_moves, true_slopes
from learner.functions import schwefel, sum_of_sines
from learner.local_models import ModelOptions, ModelSet
from learner.slopes import additive_slopes

BOUNDS5 = np.tile([-1.0, 1.0], (5, 1))
ESTIMATORS = ["plane", "kernel", "quadratic", "pooled", "additive"]


def _affine(a: np.ndarray, c: float):
    def f(X: np.ndarray) -> np.ndarray:
        return np.atleast_2d(X) @ a + c
    return f


def test_true_slopes_are_per_normalised_unit() -> None:
    f = _affine(np.array([1.0, -2.0, 0.5]), 0.3)
    bounds = np.array([[0.0, 2.0], [-1.0, 1.0], [10.0, 14.0]])
    X = np.array([[1.0, 0.0, 12.0], [0.5, 0.2, 11.0]])
    np.testing.assert_allclose(true_slopes(f, X, bounds), [[2.0, -4.0, 2.0]] * 2, rtol=1e-6)


@pytest.mark.parametrize("slope", ESTIMATORS)
def test_diagnosis_on_an_affine_function_is_perfect(slope: str) -> None:
    # An exactly linear map: every estimator recovers the slope, no bound saturates,
    # every first move hits, and so does the oracle.
    rng = np.random.default_rng(4)
    a = rng.normal(size=5)
    f = _affine(a, 0.1)
    X = rng.uniform(-1, 1, (40, 5))
    y = f(X)
    targets = np.linspace(y.min(), y.max(), 15)
    # bound_plus_miss: the full move when the bound is 0 (the probability rule with
    # plane_error > 0 shortens plane moves on purpose; the slope is what is tested here).
    lm = LocalModelLearner(BOUNDS5, e_max=1e-3, selection="bound_plus_miss",
                           options=ModelOptions(slope=slope))  # type: ignore[arg-type]
    summary, rows = diagnose_first_moves(lm, f, X, y, targets, tol=1e-3)
    assert summary.moves == len(rows) > 5
    assert summary.median_rel_error < 1e-6
    assert summary.sign_agreement == 1.0
    assert summary.first_hit_rate == 1.0
    assert summary.oracle_hit_rate == 1.0
    assert summary.best_oracle_hit_rate == 1.0
    assert summary.saturated_rate == 0.0


def test_diagnosis_counts_misses_on_schwefel() -> None:
    X, y = initial_set(50, 0, 5, "schwefel")
    lm = LocalModelLearner(BOUNDS5, e_max=0.005)
    summary, rows = diagnose_first_moves(lm, schwefel, X, y, np.linspace(y.min(), y.max(), 21),
                                         tol=0.005)
    # Each row agrees with the function itself.
    for r in rows:
        assert r.need == pytest.approx(r.target - y[r.base])
        assert r.slope_true == pytest.approx(true_slopes(schwefel, X[[r.base]], BOUNDS5)[0, r.axis])
    assert summary.first_hit_rate == pytest.approx(np.mean([r.hit for r in rows]))
    assert summary.best_oracle_hit_rate >= summary.oracle_hit_rate


@pytest.mark.parametrize("slope", ESTIMATORS)
def test_every_estimator_is_exact_on_a_linear_function(slope: str) -> None:
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (60, 5))
    a = rng.normal(size=5)
    y = X @ a + 0.2
    ms = ModelSet.build(X, (X + 1) / 2, y, ModelOptions(slope=slope))  # type: ignore[arg-type]
    np.testing.assert_allclose(ms.slope, np.tile(2 * a, (60, 1)), rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("slope", ESTIMATORS)
def test_the_bound_covers_the_chosen_predictors_annulus_errors(slope: str) -> None:
    X, y = initial_set(80, 3, 5, "schwefel")
    ms = ModelSet.build(X, (X + 1) / 2, y, ModelOptions(slope=slope))  # type: ignore[arg-type]
    for i in (0, 11, 79):
        mdl = ms.model(i)
        du = ms.U[mdl.annulus] - ms.U[i]
        want = np.abs(ms.y[mdl.annulus] - (ms.y[i] + du @ ms.slope[i]))
        np.testing.assert_allclose(mdl.annulus_errors, want, rtol=1e-12, atol=1e-12)
        assert np.all(mdl.error_bound(du) >= mdl.annulus_errors * (1 - 1e-9))


def test_the_additive_model_switches_itself_on_and_off() -> None:
    # Schwefel is separable: an additive model predicts it far better than local planes.
    X, y = initial_set(200, 0, 5, "schwefel")
    U = (X + 1) / 2
    ms = ModelSet.build(X, U, y, ModelOptions())
    slope, fit = additive_slopes(U, y, ms.neighbours)
    assert fit.used
    assert slope is not None
    assert fit.loo_rms < fit.plane_loo_rms
    err = np.abs(slope - true_slopes(schwefel, X, BOUNDS5))
    assert np.median(err / np.abs(true_slopes(schwefel, X, BOUNDS5))) < 0.5
    # sum_of_sines couples neighbouring axes: no additive model predicts it.
    X, y = initial_set(200, 0, 5, "sum_of_sines")
    U = (X + 1) / 2
    ms = ModelSet.build(X, U, y, ModelOptions())
    slope, fit = additive_slopes(U, y, ms.neighbours)
    assert not fit.used
    assert slope is None
    full = ModelSet.build(X, U, y, ModelOptions(slope="additive"))
    np.testing.assert_array_equal(full.slope, ms.slope)
    assert sum_of_sines(X[:1]).shape == (1,)


@pytest.mark.parametrize(
    ("field", "value"),
    [("slope", "spline"), ("kernel_bandwidth", 0.0), ("kernel_support", 0.5),
     ("quadratic_factor", 0.9), ("pool_bandwidth", float("nan")), ("additive_refit", -0.1)],
)
def test_slope_options_are_validated(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        ModelOptions(**{field: value})  # type: ignore[arg-type]


def test_additive_refit_keeps_the_librarys_model_until_the_data_grow() -> None:
    X, y = initial_set(120, 1, 5, "schwefel")
    U = (X + 1) / 2
    opts = ModelOptions(slope="additive", additive_refit=0.1)
    lib = ModelSet.build(X[:100], U[:100], y[:100], opts)
    assert lib.additive is not None
    assert lib.additive.used
    assert lib.additive.m == 100
    ms = lib.extended(X[100:105], U[100:105], y[100:105])
    # The same model: every slope is its gradient, old and new samples alike...
    assert ms.additive is lib.additive
    np.testing.assert_allclose(ms.slope, lib.additive.gradient(ms.U), rtol=1e-12, atol=1e-12)
    # ... and every bound covers its own predictor's annulus errors.
    for i in (0, 50, 104):
        mdl = ms.model(i)
        du = ms.U[mdl.annulus] - ms.U[i]
        assert np.all(mdl.error_bound(du) >= mdl.annulus_errors * (1 - 1e-9))
    # Past 10 % growth the model is refitted: the extension equals a full rebuild.
    ms = ms.extended(X[105:111], U[105:111], y[105:111])
    assert ms.additive is not lib.additive
    assert ms.additive is not None
    full = ModelSet.build(X[:111], U[:111], y[:111], opts)
    np.testing.assert_allclose(ms.slope, full.slope, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ms.weights, full.weights, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(ms.linear_weights, full.linear_weights, rtol=1e-5, atol=1e-8)


def test_curve_moves_follow_the_additive_curve_only_where_it_predicts_well() -> None:
    # At 200 Schwefel samples the additive model predicts held out with R² >= 0.9: the
    # "auto" learner's moves go to where its curve meets the target, so an unsaturated
    # move's predicted score is the target and the model's own prediction there agrees.
    X, y = initial_set(200, 0, 5, "schwefel")
    target = float(np.sort(y)[100] + 0.02)
    auto = LocalModelLearner(BOUNDS5, e_max=0.005)
    ms = auto.models(X, y)
    assert ms.additive is not None
    assert ms.additive.used
    assert ms.additive.loo_r2 >= auto.curve_min_r2
    c = auto.candidates(ms, target)
    assert c.curve is not None
    assert c.curve.any()
    i, j = map(int, np.argwhere(c.curve & c.valid)[0])
    u = ms.U[i].copy()
    u[j] += c.full_u[i, j]
    curve = ms.additive.curves(u[None])[0] - ms.additive.curves(ms.U[i][None])[0]
    assert float(curve.sum()) == pytest.approx(target - y[i], abs=1e-3)
    # Demanding more held-out R² than the model has switches curve moves off (tangents,
    # as "never"), and "always" does not ask.
    strict = LocalModelLearner(BOUNDS5, e_max=0.005, curve_min_r2=ms.additive.loo_r2 + 1e-6)
    never = LocalModelLearner(BOUNDS5, e_max=0.005, curve_moves="never")
    assert strict.candidates(strict.models(X, y), target).curve is None
    np.testing.assert_array_equal(strict.propose(X, y, target), never.propose(X, y, target))
    always = LocalModelLearner(BOUNDS5, e_max=0.005, curve_moves="always",
                               curve_min_r2=ms.additive.loo_r2 + 1e-6)
    assert always.candidates(always.models(X, y), target).curve is not None


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"curve_moves": True}, "curve_moves"), ({"curve_min_r2": float("nan")}, "curve_min_r2"),
    ({"curve_min_r2": 1.5}, "curve_min_r2")])
def test_curve_move_options_are_validated(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(LearnerError, match=match):
        LocalModelLearner(BOUNDS5, **kwargs)  # type: ignore[arg-type]
