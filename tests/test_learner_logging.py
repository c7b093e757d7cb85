"""The search loop leaves a trace: its abort (with the reason) and its end, one line each."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from learner.local import NoMoveError
from learner.search import search


class _Stuck:
    def propose(self, X: np.ndarray, Y: np.ndarray, target: float) -> np.ndarray:
        raise NoMoveError("every move sits at a bound")


class _Step:
    def propose(self, X: np.ndarray, Y: np.ndarray, target: float) -> np.ndarray:
        return np.asarray(X[-1] + 0.1)


def test_an_aborted_search_logs_why(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="learner.search"):
        result = search(lambda x: float(x[0]), np.zeros((1, 1)), np.zeros(1), target=1.0,
                        tol=0.01, learner=_Stuck())
    assert not result.success
    [line] = caplog.records
    assert line.levelno == logging.WARNING
    assert "search aborted after 0 evaluation(s): every move sits at a bound" in line.getMessage()


def test_a_hit_is_one_info_line(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="learner.search"):
        result = search(lambda x: float(x[0]), np.zeros((1, 1)), np.zeros(1), target=0.3,
                        tol=0.01, learner=_Step(), max_iter=10)
    assert result.success
    assert [r.getMessage() for r in caplog.records] == [
        "search: target 0.3 hit within 0.01 after 3 evaluation(s)"]
