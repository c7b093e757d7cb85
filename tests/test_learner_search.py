"""Model exploration (eq. 9, line-sets), the search loop, the baselines and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learner import (
    BoundsError,
    GreedyGPRLearner,
    InsufficientSamplesError,
    LearnerError,
    LocalModelLearner,
    NonFiniteInputError,
    ShapeMismatchError,
    SingleParameterGPRLearner,
    TargetOutOfRangeError,
    search,
)
from learner.benchmark import Cell, initial_set, run_cell, summarise, targets_for
from learner.functions import rastrigin, schwefel, sum_of_sines

BOUNDS5 = np.tile([-1.0, 1.0], (5, 1))


def f_schwefel(x: np.ndarray) -> float:
    return float(schwefel(x[None])[0])


def test_schwefel_is_the_standard_function_scaled_onto_the_unit_box() -> None:
    x_star = 420.968746 / 500.0  # Schwefel's maximiser of x sin(sqrt|x|) on [-500, 500]
    z = schwefel(np.full((1, 5), x_star))[0]
    assert z == pytest.approx(5 * 418.9829 / 1000.0, rel=1e-6)
    grid = np.linspace(-1, 1, 2001)[:, None]
    assert schwefel(grid).max() == pytest.approx(418.9829 / 1000.0, rel=1e-5)
    assert schwefel(-np.full((1, 5), x_star))[0] == pytest.approx(-z)  # odd
    for fn in (schwefel, rastrigin, sum_of_sines):
        assert fn(np.zeros((3, 4))).shape == (3,)


def test_eq9_moves_saturate_at_the_error_bound_threshold() -> None:
    X, y = initial_set(60, 1, 5, "schwefel")
    lm = LocalModelLearner(BOUNDS5, e_max=0.01)
    ms = lm.models(X, y)
    c = lm.candidates(ms, float(np.median(y)) + 0.3)
    v = c.valid
    assert v.sum() > 0.8 * v.size
    # No move's bound exceeds e_max; a move shorter than asked is at the threshold or a bound.
    assert np.all(c.error_bound[v] <= c.e_max * (1 + 1e-9))
    short = v & (np.abs(c.delta_u) < np.abs(c.full_u) * (1 - 1e-9))
    at_bound = np.isclose(ms.U + c.delta_u, 0.0) | np.isclose(ms.U + c.delta_u, 1.0)
    assert np.all(np.isclose(c.error_bound[short & ~at_bound], c.e_max, rtol=1e-9))
    assert np.any(short & ~at_bound)
    # A move that is not shortened lands on the target by the model (eq. 9's first term).
    free = v & ~short
    np.testing.assert_allclose(c.predicted[free], float(np.median(y)) + 0.3, rtol=0, atol=1e-9)
    # Moves point towards the target along the slope.
    assert np.all(np.sign(c.delta_u[free]) == np.sign((float(np.median(y)) + 0.3 - y)[:, None]
                                                       / c.slope)[free])


def test_line_sets_are_found_and_their_slope_replaces_the_planes() -> None:
    X, _y = initial_set(30, 2, 5, "schwefel")
    # Two extra points on the line through sample 3 along axis 2.
    extra = np.repeat(X[3:4], 2, axis=0)
    extra[:, 2] += np.array([0.01, -0.02])
    X2 = np.vstack([X, extra])
    y2 = schwefel(X2)
    for rule in ("nearest", "lstsq", "bracket", "quadratic"):
        lm = LocalModelLearner(BOUNDS5, e_max=0.005, line_slope=rule)  # type: ignore[arg-type]
        ms = lm.models(X2, y2)
        assert ms.lines[(3, 2)] == (30, 31)
        assert ms.lines[(30, 2)] == (3, 31)
        B, _ = lm.line_slopes(ms, float(y2[3]) + 0.001)
        assert set(zip(*np.nonzero(np.isfinite(B)), strict=True)) == {(3, 2), (30, 2), (31, 2)}
        c = lm.candidates(ms, float(y2[3]) + 0.001)
        assert c.line_set[3, 2]
        assert not c.line_set[3, 1]
        assert c.slope[3, 2] == B[3, 2]
        if rule == "nearest":  # the secant to the nearest line point (in normalised units)
            assert B[3, 2] == pytest.approx((y2[30] - y2[3]) / (0.01 / 2))


def test_search_uses_line_sets_to_home_in() -> None:
    X0, y0 = initial_set(50, 4, 5, "schwefel")
    lm = LocalModelLearner(BOUNDS5, e_max=0.005)
    res = search(f_schwefel, X0, y0, float(np.quantile(y0, 0.37)) + 0.013, 0.005, lm,
                 max_iter=30)
    assert res.success
    assert lm.last_move is not None
    if res.iterations > 1:
        assert lm.last_move.line_set  # the final move came from a line-set


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.0, 1.0), size=st.integers(7, 40),
       fn=st.sampled_from([schwefel, rastrigin, sum_of_sines]))
def test_search_stays_in_bounds_never_repeats_and_terminates(
    seed: int, frac: float, size: int, fn: object
) -> None:
    rng = np.random.default_rng(seed)
    n = 3
    lo = rng.uniform(-2, 0, n)
    hi = lo + rng.uniform(0.5, 3, n)
    X0 = lo + rng.uniform(size=(size, n)) * (hi - lo)

    def f(x: np.ndarray) -> float:
        return float(fn((2 * (x - lo) / (hi - lo) - 1)[None])[0])  # type: ignore[operator]

    y0 = np.array([f(x) for x in X0])
    target = float(y0.min() + frac * np.ptp(y0))
    res = search(f, X0, y0, target, 1e-3, LocalModelLearner(np.column_stack([lo, hi]), e_max=1e-3),
                 max_iter=15)
    assert 0 <= res.iterations <= 15
    assert res.X.shape == (size + res.iterations, n)
    assert np.all(res.X >= lo)
    assert np.all(res.X <= hi)
    assert len({tuple(r) for r in res.X}) == len(res.X)  # never an evaluated point again
    U = (res.X - lo) / (hi - lo)
    gaps = np.max(np.abs(U[:, None, :] - U[None, :, :]), axis=2) + np.eye(len(U))
    assert gaps.min() > 1e-9  # nor one that differs from it by rounding only
    assert res.success == (abs(res.y - target) <= 1e-3)
    if res.success and res.iterations:
        assert abs(res.Y[-1] - target) <= 1e-3  # stops at the first hit


def test_search_counts_zero_when_an_initial_sample_hits() -> None:
    X0, y0 = initial_set(20, 0, 5, "schwefel")
    res = search(f_schwefel, X0, y0, float(y0[7]) + 0.001, 0.005, LocalModelLearner(BOUNDS5))
    assert res.iterations == 0
    assert res.success
    assert res.y == y0[7]


@pytest.mark.parametrize("cls", [GreedyGPRLearner, SingleParameterGPRLearner])
def test_gpr_baselines_propose_new_points_in_bounds_and_find_easy_targets(cls: type) -> None:
    rng = np.random.default_rng(0)
    bounds = np.array([[0.0, 2.0], [-1.0, 1.0]])
    X0 = np.column_stack([rng.uniform(0, 2, 12), rng.uniform(-1, 1, 12)])

    def f(x: np.ndarray) -> float:
        return float(np.sin(x[0]) + 0.5 * x[1])

    y0 = np.array([f(x) for x in X0])
    learner = cls(bounds, 0.01, seed=1)
    res = search(f, X0, y0, 0.777, 0.01, learner, max_iter=12)
    assert res.success
    assert np.all(res.X >= bounds[:, 0])
    assert np.all(res.X <= bounds[:, 1])
    assert len({tuple(r) for r in res.X}) == len(res.X)


def test_local_beats_greedy_gpr_on_a_short_schwefel_run() -> None:
    """A short seeded version of the Fig. 1(b) comparison (the benchmark has the full one).

    Nine targets are too few for a ratio: the claim here is only that the local learner
    reaches every target and needs fewer evaluations than the paper's greedy GP (seeded:
    3.3 against 5.8 when written; issue 16's sizes and ratios are ``bench learner``'s)."""
    loc = run_cell(Cell("local", 30, 0, 9, 0.005, 30))
    gpr = run_cell(Cell("gpr", 30, 0, 9, 0.005, 30))
    assert all(loc.success)
    assert np.mean(loc.iterations) < np.mean(gpr.iterations)


def test_benchmark_summary_counts_one_shot_limit_and_zero_iterations() -> None:
    cell = Cell("local", 25, 1, 11, 0.005, 20)
    res = run_cell(cell)
    _, y0 = initial_set(25, 1, 5, "schwefel")
    t = targets_for(y0, 11)
    hit = np.array([np.min(np.abs(y0 - ti)) <= 0.005 for ti in t])
    assert hit[0]
    assert hit[-1]
    assert [it == 0 for it in res.iterations] == list(hit)
    doc = summarise([res])
    json.dumps(doc)
    row = doc["results"][0]  # type: ignore[index]
    assert row["mean_iterations"] == pytest.approx(np.mean(res.iterations))
    assert doc["one_shot_limit"]["25"] == pytest.approx(1 - hit.mean())  # type: ignore[index]
    assert row["mean_iterations"] >= doc["one_shot_limit"]["25"]  # type: ignore[index]


# -- bad input -----------------------------------------------------------------------
X_OK, Y_OK = initial_set(12, 0, 5, "schwefel")


@pytest.mark.parametrize(
    ("bounds", "err"),
    [
        (np.array([[0.0, 1.0], [1.0, 1.0]]), BoundsError),
        (np.array([[0.0, 1.0], [2.0, 1.0]]), BoundsError),
        (np.array([0.0, 1.0]), BoundsError),
        (np.array([[0.0, math.nan]]), NonFiniteInputError),
    ],
)
def test_bad_bounds_raise(bounds: np.ndarray, err: type[LearnerError]) -> None:
    with pytest.raises(err, match="bounds"):
        LocalModelLearner(bounds)
    with pytest.raises(err, match="bounds"):
        GreedyGPRLearner(bounds, 0.01)


def test_bad_samples_and_targets_raise_named_errors() -> None:
    lm = LocalModelLearner(BOUNDS5, e_max=0.01)
    X = X_OK.copy()
    X[3, 2] = math.nan
    with pytest.raises(NonFiniteInputError, match=r"X\[3, 2\] is nan"):
        lm.propose(X, Y_OK, 0.0)
    y = Y_OK.copy()
    y[5] = math.inf
    with pytest.raises(NonFiniteInputError, match=r"y\[5\] is inf"):
        lm.propose(X_OK, y, 0.0)
    with pytest.raises(NonFiniteInputError, match="target"):
        lm.propose(X_OK, Y_OK, math.nan)
    with pytest.raises(ShapeMismatchError, match=r"shape \(m, 5\)"):
        lm.propose(X_OK[:, :4], Y_OK, 0.0)
    with pytest.raises(ShapeMismatchError, match=r"\(12,\)"):
        lm.propose(X_OK, Y_OK[:-1], 0.0)
    with pytest.raises(InsufficientSamplesError, match="at least 7"):
        lm.propose(X_OK[:6], Y_OK[:6], 0.0)
    X = X_OK.copy()
    X[0, 0] = 1.5
    with pytest.raises(BoundsError, match=r"X\[0, 0\] = 1.5 lies outside"):
        lm.propose(X, Y_OK, 0.0)
    span = np.ptp(Y_OK)
    with pytest.raises(TargetOutOfRangeError, match="plausible range"):
        lm.propose(X_OK, Y_OK, float(Y_OK.max() + 1.5 * span))
    with pytest.raises(LearnerError, match="tol"):
        search(f_schwefel, X_OK, Y_OK, 0.0, 0.0, lm)
    with pytest.raises(LearnerError, match="e_max"):
        LocalModelLearner(BOUNDS5, e_max=-1.0)
    with pytest.raises(LearnerError, match="annulus_factor"):
        LocalModelLearner(BOUNDS5, annulus_factor=0.5)
    with pytest.raises(LearnerError, match="selection"):
        LocalModelLearner(BOUNDS5, selection="smallest")  # type: ignore[arg-type]
