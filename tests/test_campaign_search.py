"""A search's failures: one retry with a log line saying why, then it ends with the reason."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from baxter_pour.campaign import run_search
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus
from trajectories.tilt import TILT_PARAM_BOUNDS


class _FaultyRunner:
    """A cell whose scale faults on every pour."""

    cell = "faulty"

    def __init__(self) -> None:
        self.runs = 0

    def describe(self) -> dict[str, Any]:
        return {"name": self.cell, "simulated": True}

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: dict[str, str | float | int | bool]) -> TrialOutcome:
        self.runs += 1
        return TrialOutcome(status=TrialStatus.ABORTED, reason="scale fault: overload",
                            params=tuple(params), measured_g=None, scale_state="overload",
                            tracking_error_rad=math.nan, plan_digest="",
                            plan_duration_s=math.nan, started_ns=0, finished_ns=0,
                            timings_s={}, simulated=True)


def test_a_failed_trial_is_retried_once_and_logged_then_the_search_ends(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(0)
    lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
    X0 = lo + rng.random((12, 5)) * (hi - lo)
    y0 = 100.0 + 200.0 * rng.random(12)
    runner = _FaultyRunner()
    with TrialStore(tmp_path / "t.db") as store, \
            caplog.at_level(logging.WARNING, logger="baxter_pour"):
        s = run_search(store, runner, X0, y0, target_g=float(y0.mean()) + 1.0, tol_g=0.1,
                       method="local", campaign="c", search="s1", show=False)
    assert runner.runs == 2
    assert not s.success
    assert s.failed_trials == 2
    assert "two failed trials in a row; last: scale fault: overload" in s.reason
    assert "search s1: trial aborted (scale fault: overload); retrying once" in caplog.text
    assert "search s1 abandoned: two failed trials in a row" in caplog.text
