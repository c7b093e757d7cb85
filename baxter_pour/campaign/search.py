"""One target's search: pour until a pour lands within the tolerance, resuming the pours
of that search already in the store."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baxter_pour.campaign.runner import TrialRunner, format_params, recorded_trial
from baxter_pour.errors import CampaignError
from baxter_pour.progress import note
from baxter_pour.store import TrialStore
from learner import GreedyGPRLearner, Learner, LearnerError, LocalModelLearner
from trajectories.tilt import TILT_PARAM_BOUNDS

log = logging.getLogger(__name__)

__all__ = ["SearchOutcome", "make_learner", "run_search"]

FloatArray = NDArray[np.float64]


def make_learner(method: str, tol_g: float) -> Learner:
    """The learner of ``method`` (``local`` or ``gpr``) for a tolerance of ``tol_g``."""
    if method == "local":
        # e_max = tol: a move is saturated where its error bound reaches the tolerance.
        # The bound also covers the neighbourhood's leave-one-out errors: on the simulated
        # cell's 37-pour library (12 targets, tol 10/20/30 g) that took 0.42/0.33/0.08
        # pours per target against 0.67/0.58/0.17 for the annulus alone (which suits the
        # synthetic Schwefel benchmark better; see LocalModelLearner).
        return LocalModelLearner(TILT_PARAM_BOUNDS, e_max=tol_g, bound_data="annulus+loo")
    if method == "gpr":
        return GreedyGPRLearner(TILT_PARAM_BOUNDS, tol_g)
    raise CampaignError(f"unknown method {method!r}: use local or gpr")


@dataclass
class SearchOutcome:
    """One target's search: ``pours`` measured new pours, ``success`` a hit within tol."""

    method: str
    target_g: float
    tol_g: float
    pours: int
    success: bool
    best_g: float | None
    best_params: list[float] | None
    library_size: int
    failed_trials: int = 0
    reason: str = ""
    history_g: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_search(store: TrialStore, runner: TrialRunner, X0: FloatArray, y0: FloatArray, *,
               target_g: float, tol_g: float, method: str, campaign: str, search: str,
               max_pours: int = 20, show: bool = True) -> SearchOutcome:
    """Pour until one lands within ``tol_g`` of ``target_g`` (or ``max_pours``), resuming
    the pours of ``search`` already in the store."""
    X = np.array(X0, dtype=float).reshape(-1, TILT_PARAM_BOUNDS.shape[0])
    Y = np.array(y0, dtype=float)
    history: list[float] = []
    failures = consecutive_failures = 0
    reason = ""
    for row in store.trials(campaign=campaign, role="search", search=search):
        if row["status"] == "measured":
            X = np.vstack([X, row.params])
            Y = np.append(Y, float(row["measured_g"]))
            history.append(float(row["measured_g"]))
            consecutive_failures = 0
        elif row["status"] == "failed":
            failures += 1
            consecutive_failures += 1
            reason = str(row["reason"])

    def result(success: bool, why: str = "") -> SearchOutcome:
        k = int(np.argmin(np.abs(Y - target_g))) if len(Y) else -1
        return SearchOutcome(method, target_g, tol_g, len(history), success,
                             float(Y[k]) if k >= 0 else None,
                             X[k].tolist() if k >= 0 else None, len(y0), failures, why,
                             history)

    learner = make_learner(method, tol_g)
    while True:
        if len(Y) and np.min(np.abs(Y - target_g)) <= tol_g:
            return result(True)
        if consecutive_failures >= 2:
            log.warning("search %s abandoned: two failed trials in a row; last: %s",
                        search, reason)
            return result(False, f"two failed trials in a row; last: {reason}")
        if len(history) >= max_pours:
            log.warning("search %s: no pour within %g g after %d pours", search, tol_g,
                        max_pours)
            return result(False, f"no pour within {tol_g} g after {max_pours} pours")
        try:
            x = [float(v) for v in np.asarray(learner.propose(X, Y, target_g), dtype=float)]
        except LearnerError as exc:
            log.warning("search %s: learner stopped: %s", search, exc)
            return result(False, f"learner stopped: {exc}")
        out = recorded_trial(store, runner, x, role="search", campaign=campaign,
                             search=search, target_g=target_g, tol_g=tol_g)
        if not out.ok or out.measured_g is None:
            failures += 1
            consecutive_failures += 1
            reason = out.reason
            if consecutive_failures < 2:
                log.warning("search %s: trial %s (%s); retrying once", search,
                            out.status.value, out.reason)
            if show:
                note(f"  {search} pour {len(history) + 1}: {format_params(x)} -> "
                     f"{out.status.value}: {out.reason}")
            continue
        consecutive_failures = 0
        g = float(out.measured_g)
        X = np.vstack([X, x])
        Y = np.append(Y, g)
        history.append(g)
        if show:
            note(f"  {search} pour {len(history)}: {format_params(x)} -> {g:6.1f} g "
                 f"(error {g - target_g:+6.1f} g)")
