"""The plain GP mean-to-target baseline (``gpr-mean``, learner/gpr.py)."""

from __future__ import annotations

import numpy as np
import pytest

from learner import LearnerError, search
from learner.benchmark import GPR_METHODS, METHODS
from learner.gpr import MeanToTargetGPRLearner

BOUNDS = np.array([[0.0, 2.0], [-1.0, 1.0]])


def _f(x: np.ndarray) -> float:
    return float(np.sin(x[0]) + 0.5 * x[1])


def _samples(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    X0 = np.column_stack([rng.uniform(0, 2, n), rng.uniform(-1, 1, n)])
    return X0, np.array([_f(x) for x in X0])


def test_gpr_mean_proposes_a_new_point_whose_mean_is_the_target() -> None:
    X0, y0 = _samples()
    learner = MeanToTargetGPRLearner(BOUNDS, 0.01, seed=1)
    x = learner.propose(X0, y0, 0.777)
    assert np.all(x >= BOUNDS[:, 0])
    assert np.all(x <= BOUNDS[:, 1])
    assert not np.any(np.all(x == X0, axis=1))
    lo, hi = BOUNDS[:, 0], BOUNDS[:, 1]
    gp = learner.fit((X0 - lo) / (hi - lo), y0)
    mu = float(gp.predict(((x - lo) / (hi - lo))[None])[0])
    assert mu == pytest.approx(0.777, abs=1e-3)


def test_gpr_mean_reaches_an_easy_target() -> None:
    X0, y0 = _samples()
    res = search(_f, X0, y0, 0.777, 0.01, MeanToTargetGPRLearner(BOUNDS, 0.01, seed=1),
                 max_iter=12)
    assert res.success
    assert len({tuple(r) for r in res.X}) == len(res.X)


def test_gpr_mean_is_a_benchmark_method_and_checks_its_starts() -> None:
    assert "gpr-mean" in METHODS
    assert "gpr-mean" in GPR_METHODS
    assert set(GPR_METHODS) == {"gpr", "gpr-line", "gpr-mean", "gpr-trust"}
    with pytest.raises(LearnerError, match="n_starts must be at least 1, got 0"):
        MeanToTargetGPRLearner(BOUNDS, 0.01, n_starts=0)
