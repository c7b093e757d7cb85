"""The GP baselines of issue 16: the trust-region step (``gpr-trust``), the refit schedule,
the plain step's random starts, and the benchmark summary's best GP per size."""

from __future__ import annotations

import numpy as np
import pytest

from learner import LearnerError, search
from learner.benchmark import GPR_METHODS, METHODS, Cell, CellResult, summarise
from learner.gpr import (
    GreedyGPRLearner,
    MeanToTargetGPRLearner,
    TrustRegionGPRLearner,
)

BOUNDS = np.array([[0.0, 2.0], [-1.0, 1.0], [-1.0, 1.0]])


def _f(x: np.ndarray) -> float:
    return float(np.sin(x[0]) + 0.5 * x[1] - 0.3 * x[2] ** 2)


def _samples(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(BOUNDS[:, 0], BOUNDS[:, 1], size=(n, 3))
    return X, np.array([_f(x) for x in X])


def test_gpr_trust_proposes_new_points_inside_the_bounds_and_its_box() -> None:
    X, y = _samples(40)
    learner = TrustRegionGPRLearner(BOUNDS, 0.01, seed=2)
    for target in (-0.4, 0.3, 0.9):
        x = learner.propose(X, y, target)
        assert np.all(x >= BOUNDS[:, 0])
        assert np.all(x <= BOUNDS[:, 1])
        assert not np.any(np.all(x == X, axis=1))
        # Inside the region, which holds the sample scoring nearest the target.
        lo, hi = BOUNDS[:, 0], BOUNDS[:, 1]
        centre = (X[np.argmin(np.abs(y - target))] - lo) / (hi - lo)
        assert learner.last_box is not None
        blo, bhi = learner.last_box
        assert np.all(centre >= blo)
        assert np.all(centre <= bhi)
        u = (x - lo) / (hi - lo)
        assert np.all(u >= blo - 1e-9)
        assert np.all(u <= bhi + 1e-9)
        assert np.all(bhi - blo < 1.0)  # a region, not the whole cube


def test_gpr_trust_never_proposes_an_evaluated_point_when_the_mean_hits_at_a_sample() -> None:
    # The target is a sample's own score: the in-box optimum from that start is the sample.
    X, y = _samples(30, seed=3)
    learner = TrustRegionGPRLearner(BOUNDS, 0.01, seed=0, n_random=0, n_starts=1)
    x = learner.propose(X, y, float(y[5]))
    assert not np.any(np.all(x == X, axis=1))


def test_gpr_trust_reaches_a_target_on_a_smooth_function() -> None:
    X, y = _samples(25, seed=1)
    res = search(_f, X, y, 0.555, 0.005, TrustRegionGPRLearner(BOUNDS, 0.005, seed=1),
                 max_iter=15)
    assert res.success
    assert len({tuple(r) for r in res.X}) == len(res.X)


def test_gpr_trust_shrinks_on_failures_grows_on_successes_and_resets_per_search() -> None:
    X, y = _samples(30, seed=4)
    t = float(np.median(y))
    learner = TrustRegionGPRLearner(BOUNDS, 0.001, seed=0, failure_tolerance=2,
                                    success_tolerance=2)
    learner.propose(X, y, t)
    assert learner.length == pytest.approx(0.8)
    far = float(np.max(np.abs(y - t))) + 1.0  # a miss worse than every sample: a failure
    for k in range(2):
        X = np.vstack([X, np.full(3, 0.01 * (k + 1))])
        y = np.append(y, t + far)
        learner.propose(X, y, t)
    assert learner.length == pytest.approx(0.4)
    best = float(np.min(np.abs(y - t)))
    for k in range(2):  # each nearer than all before: successes
        X = np.vstack([X, np.full(3, 0.5 + 0.01 * (k + 1))])
        best /= 4
        y = np.append(y, t + best)
        learner.propose(X, y, t)
    assert learner.length == pytest.approx(0.8)
    learner.propose(X[:30], y[:30], t)  # not an extension of the last call: a new search
    assert learner.length == pytest.approx(0.8)
    learner.propose(X, y, t + 0.01)  # another target: a new search
    assert learner.length == pytest.approx(0.8)


def test_gpr_trust_checks_its_options() -> None:
    with pytest.raises(LearnerError, match="length_min <= length_init"):
        TrustRegionGPRLearner(BOUNDS, 0.01, length_init=2.0)
    with pytest.raises(LearnerError, match="min_samples <= max_samples, got 50, 20"):
        TrustRegionGPRLearner(BOUNDS, 0.01, min_samples=50, max_samples=20)


def test_growth_schedule_conditions_on_new_samples_without_refitting() -> None:
    X, y = _samples(40)
    lo, hi = BOUNDS[:, 0], BOUNDS[:, 1]
    U = (X - lo) / (hi - lo)
    learner = MeanToTargetGPRLearner(BOUNDS, 0.01, refit="growth", refit_growth=0.25,
                                     refit_min_samples=0)
    first = learner.fit(U[:20], y[:20])
    assert (learner.hyper_fits, learner.fixed_fits) == (1, 0)
    for n in (21, 23, 25):  # the same set extended by at most 25 %: the kernel is kept
        gp = learner.fit(U[:n], y[:n])
        np.testing.assert_array_equal(gp.kernel_.theta, first.kernel_.theta)
        assert gp.X_train_.shape[0] == n
    assert (learner.hyper_fits, learner.fixed_fits) == (1, 3)
    learner.fit(U[:26], y[:26])  # grown by more than 25 %: refit
    assert (learner.hyper_fits, learner.fixed_fits) == (2, 3)
    learner.fit(U[:30], y[:30])  # within 25 % of the 26-sample fit
    assert (learner.hyper_fits, learner.fixed_fits) == (2, 4)
    learner.fit(U[:20], y[:20])  # back to the first set (the next target of a cell)
    assert (learner.hyper_fits, learner.fixed_fits) == (2, 5)
    learner.fit(U[20:40], y[20:40])  # another set: fitted afresh
    assert learner.hyper_fits == 3
    small = MeanToTargetGPRLearner(BOUNDS, 0.01, refit="growth", refit_growth=0.25,
                                   refit_min_samples=22)
    for n in (20, 21, 22, 23):  # refit below 22 samples, the schedule from there
        small.fit(U[:n], y[:n])
    assert (small.hyper_fits, small.fixed_fits) == (3, 1)
    always = MeanToTargetGPRLearner(BOUNDS, 0.01, refit="always")
    for n in (20, 21, 22):
        always.fit(U[:n], y[:n])
    assert (always.hyper_fits, always.fixed_fits) == (3, 0)


def test_growth_schedule_counts_fits_over_a_search() -> None:
    X, y = _samples(30, seed=5)
    learner = GreedyGPRLearner(BOUNDS, 0.002, refit="growth", refit_growth=0.1, seed=0,
                               refit_min_samples=0)
    res = search(_f, X, y, 0.31, 0.002, learner, max_iter=8)
    # One fit on the 30 samples, then one more each time the data grew past 10 %.
    assert learner.hyper_fits + learner.fixed_fits == res.iterations
    assert learner.hyper_fits == 1 + (res.iterations - 1) // 4


def test_hyper_subset_and_bad_schedule_options() -> None:
    X, y = _samples(40)
    lo, hi = BOUNDS[:, 0], BOUNDS[:, 1]
    U = (X - lo) / (hi - lo)
    gp = MeanToTargetGPRLearner(BOUNDS, 0.01, hyper_max_samples=15).fit(U, y)
    assert gp.X_train_.shape[0] == 40  # hyperparameters from 15, conditioned on all 40
    with pytest.raises(LearnerError, match="refit must be one of always, growth, got 'x'"):
        MeanToTargetGPRLearner(BOUNDS, 0.01, refit="x")
    with pytest.raises(LearnerError, match=r"refit_growth must be .* got -1"):
        GreedyGPRLearner(BOUNDS, 0.01, refit_growth=-1)
    with pytest.raises(LearnerError, match=r"hyper_max_samples .* got 0"):
        GreedyGPRLearner(BOUNDS, 0.01, hyper_max_samples=0)
    with pytest.raises(LearnerError, match="n_random must be at least 0, got -1"):
        MeanToTargetGPRLearner(BOUNDS, 0.01, n_random=-1)


def test_gpr_mean_random_starts_are_seeded() -> None:
    X, y = _samples(25)
    a = MeanToTargetGPRLearner(BOUNDS, 0.01, seed=3).propose(X, y, 0.2)
    b = MeanToTargetGPRLearner(BOUNDS, 0.01, seed=3).propose(X, y, 0.2)
    np.testing.assert_array_equal(a, b)


def test_every_gp_baseline_is_a_benchmark_method() -> None:
    assert set(GPR_METHODS) == {"gpr", "gpr-line", "gpr-mean", "gpr-trust"}
    assert {"local", "local-paper", "local-noise"} <= set(METHODS)


def _result(method: str, size: int, its: list[int], misses: int) -> CellResult:
    r = CellResult(Cell(method, size, 0, len(its), 0.005, 50), iterations=its,
                   success=[True] * len(its), proposal_s=[0.001] * sum(its))
    r.one_shot_misses = misses
    return r


def test_summary_compares_every_other_method_with_the_best_gp_per_size() -> None:
    doc = summarise([
        _result("local", 50, [1, 2, 0, 1], 3), _result("gpr", 50, [4, 4, 0, 4], 3),
        _result("gpr-mean", 50, [2, 3, 0, 3], 3), _result("local-paper", 50, [2, 2, 0, 2], 3),
        _result("local", 100, [1, 0, 0, 1], 2), _result("gpr", 100, [1, 0, 0, 1], 2),
        _result("gpr-trust", 100, [2, 0, 0, 2], 2),
    ])
    assert doc["best_gpr"] == {"50": {"method": "gpr-mean", "mean_iterations": 2.0},
                               "100": {"method": "gpr", "mean_iterations": 0.5}}
    rows = {(r["method"], r["size"]): r for r in doc["results"]}  # type: ignore[attr-defined]
    assert rows[("local", 50)]["vs_best_gpr"] == pytest.approx(1.0 / 2.0)
    assert rows[("local-paper", 50)]["vs_best_gpr"] == pytest.approx(1.5 / 2.0)
    assert rows[("local", 50)]["vs_one_shot_limit"] == pytest.approx(1.0 / 0.75)
    assert rows[("local", 100)]["vs_best_gpr"] == pytest.approx(1.0)
    assert rows[("local", 100)]["vs_one_shot_limit"] == pytest.approx(0.5 / 0.5)
    assert "vs_best_gpr" not in rows[("gpr-mean", 50)]


def test_sd_selection_prefers_the_supported_optimum() -> None:
    from learner.gpr import _ranked

    X, y = _samples(30)
    lo, hi = BOUNDS[:, 0], BOUNDS[:, 1]
    U = (X - lo) / (hi - lo)
    gp = GreedyGPRLearner(BOUNDS, 0.01).fit(U, y)
    near, far, off = U[3] + 1e-3, np.array([0.999, 0.001, 0.999]), U[4]
    optima = [(0.0, far), (1e-6, near), (1.0, off)]  # as _minimise returns them, best first
    _, sd = gp.predict(np.array([near, far]), return_std=True)
    assert sd[0] < sd[1]  # the premise: a point by a sample is better supported
    ranked = _ranked(gp, optima, "sd", 0.01)
    np.testing.assert_array_equal(ranked[0], near)
    np.testing.assert_array_equal(ranked[1], far)
    np.testing.assert_array_equal(ranked[2], off)  # beyond tol / 2: last
    np.testing.assert_array_equal(_ranked(gp, optima, "miss", 0.01)[0], far)
