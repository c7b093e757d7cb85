"""Batch proposals for several cells at once (issue 16): the benchmark of
:func:`~learner.search.search_batch` on the Fig. 1(b) protocol, with ``k`` cells stood in
for by ``k`` worker threads.

Every (method, size, seed) cell draws the same initial set and targets as
:func:`learner.benchmark.run_cell`; for each batch size ``k`` one learner serves every
target (as there), and each target's search runs rounds of ``k`` simultaneous pours on a
:class:`ThreadedCells` pool. A pour takes ``pour_s`` seconds of wall time (a sleep standing
in for the cell) and then returns the function's value, so a search's measured wall time
is its proposals (the learner's cost, in the calling thread) plus its rounds × ``pour_s``
(the pours of a round overlap). Noise-free only.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from learner.errors import LearnerError, ShapeMismatchError

FloatArray = NDArray[np.float64]

__all__ = ["BatchCellResult", "ThreadedCells", "run_batch_cell", "summarise_batch"]

logger = logging.getLogger(__name__)

#: The worker threads' name prefix (``cell_0``, ``cell_1``, ...).
THREAD_PREFIX = "cell"


class ThreadedCells:
    """``k`` cells as ``k`` worker threads: calling it with a (k', n) array of points
    (k' <= k) hands each point to its own worker, which waits ``pour_s`` seconds (the
    pour) and returns ``f(point)``; the call returns the k' scores when every pour is done.

    A context manager: the threads start on entry and are joined on exit (or
    :meth:`close`). ``f`` is called from the workers and must be thread-safe (a pure
    function is).
    """

    def __init__(self, f: Callable[[FloatArray], float], k: int, pour_s: float = 0.0) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise LearnerError(f"k (cells) must be an integer >= 1, got {k!r}")
        if not (np.isfinite(pour_s) and pour_s >= 0):
            raise LearnerError(f"pour_s must be a finite number of seconds >= 0, got {pour_s!r}")
        self.f = f
        self.k = int(k)
        self.pour_s = float(pour_s)
        self._pool: ThreadPoolExecutor | None = None
        #: Names of the threads that poured, one per evaluation, in the points' order.
        self.poured_by: list[str] = []

    def __enter__(self) -> ThreadedCells:
        self._pool = ThreadPoolExecutor(max_workers=self.k, thread_name_prefix=THREAD_PREFIX)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Join the workers (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _pour(self, x: FloatArray) -> tuple[float, str]:
        if self.pour_s > 0:
            time.sleep(self.pour_s)  # the pour itself, not synchronisation
        return float(self.f(x)), threading.current_thread().name

    def __call__(self, P: ArrayLike) -> FloatArray:
        if self._pool is None:
            raise LearnerError("ThreadedCells used outside its `with` block (no workers)")
        pts = np.atleast_2d(np.asarray(P, dtype=np.float64))
        if pts.ndim != 2 or pts.shape[0] > self.k:
            raise ShapeMismatchError(
                f"{self.k} cell(s) cannot pour a batch of shape {pts.shape}")
        futures = [self._pool.submit(self._pour, x) for x in pts]
        out = [fu.result() for fu in futures]
        self.poured_by.extend(name for _, name in out)
        return np.array([v for v, _ in out], dtype=np.float64)


@dataclass
class BatchCellResult:
    """Per-target outcomes of one (method, size, seed) cell at batch size ``k``."""

    method: str
    size: int
    seed: int
    k: int
    pour_s: float
    liar: bool = False
    rounds: list[int] = field(default_factory=list)
    evaluations: list[int] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    proposal_s: list[float] = field(default_factory=list)
    one_shot_misses: int = 0


def run_batch_cell(method: str, size: int, seed: int, k: int, *, n_targets: int = 51,
                   tol: float = 0.005, max_rounds: int = 50, pour_s: float = 0.0,
                   function: str = "schwefel", dim: int = 5,
                   liar: bool | None = None,
                   targets: list[int] | None = None) -> BatchCellResult:
    """Every target (or the ``targets`` indices) of one cell, searched with ``k`` cells
    (:func:`~learner.search.search_batch` on a :class:`ThreadedCells` pool of ``k``
    threads, each pour ``pour_s`` seconds). ``liar`` as in ``search_batch``."""
    from learner.benchmark import FUNCTIONS, METHODS, initial_set, targets_for
    from learner.search import search_batch

    if method not in METHODS:
        raise LearnerError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    X0, y0 = initial_set(size, seed, dim, function)
    bounds = np.tile([-1.0, 1.0], (dim, 1))
    learner = METHODS[method](bounds, tol, seed)
    fn = FUNCTIONS[function]

    def f(x: FloatArray) -> float:
        return float(fn(x[None, :])[0])

    all_targets = targets_for(y0, n_targets, function)
    picked = list(range(all_targets.size)) if targets is None else list(targets)
    out = BatchCellResult(method, size, seed, int(k), float(pour_s))
    with ThreadedCells(f, k, pour_s) as cells:
        for i in picked:
            t = float(all_targets[i])
            t0 = time.perf_counter()
            res = search_batch(f, X0, y0, t, tol, learner, k, max_rounds, evaluate=cells,
                               liar=liar)
            out.wall_s.append(time.perf_counter() - t0)
            out.liar = res.liar
            out.rounds.append(res.rounds)
            out.evaluations.append(res.iterations)
            out.success.append(res.success)
            out.proposal_s.extend(res.proposal_s)
            out.one_shot_misses += int(np.min(np.abs(y0 - t)) > tol)
    logger.info("batch cell %s size %d seed %d k %d: mean rounds %.2f, evaluations %.2f",
                method, size, seed, k, float(np.mean(out.rounds)),
                float(np.mean(out.evaluations)))
    return out


def summarise_batch(results: list[BatchCellResult]) -> dict[str, object]:
    """Rows per (method, size, k): mean rounds, evaluations and wall seconds per target,
    failures, the share of searches that needed a round and hit in the first, the mean
    milliseconds per round's proposal, and each mean over the same method and size's
    k = 1 (sequential proposals) mean, when k = 1 was run; the one-shot limits by size."""
    rows: list[dict[str, Any]] = []
    keys = sorted({(r.method, r.size, r.k) for r in results})
    for method, size, k in keys:
        rs = [r for r in results if (r.method, r.size, r.k) == (method, size, k)]
        rounds = np.concatenate([r.rounds for r in rs]).astype(float)
        evals = np.concatenate([r.evaluations for r in rs]).astype(float)
        ok = np.concatenate([r.success for r in rs]).astype(bool)
        wall = np.concatenate([r.wall_s for r in rs])
        ps = np.asarray([t for r in rs for t in r.proposal_s])
        needed = rounds >= 1
        rows.append({
            "method": method, "size": size, "k": k, "liar": any(r.liar for r in rs),
            "mean_rounds": float(rounds.mean()),
            "mean_evaluations": float(evals.mean()),
            "mean_wall_s": float(wall.mean()),
            "failures": int((~ok).sum()),
            "max_rounds": int(rounds.max()) if rounds.size else 0,
            "first_round_hit_rate": float(np.mean(ok[needed] & (rounds[needed] == 1)))
            if needed.any() else 0.0,
            # The mean, not the median: a round's proposal costs about 1 ms from the
            # cached initial models, tens of ms once the round's pours must be added.
            "proposal_ms_mean": float(np.mean(ps) * 1e3) if ps.size else 0.0,
            "targets": int(rounds.size),
        })
    base = {(r["method"], r["size"]): r for r in rows if r["k"] == 1}
    for r in rows:
        b = base.get((r["method"], r["size"]))
        for key in ("mean_rounds", "mean_evaluations", "mean_wall_s"):
            ref = b[key] if b else 0.0
            r[f"{key}_vs_k1"] = float(r[key] / ref) if b and ref > 0 else None
    limits: dict[str, float] = {}
    for size in sorted({r.size for r in results}):
        rs = [r for r in results if r.size == size]
        rs = [r for r in rs if (r.method, r.k) == (rs[0].method, rs[0].k)]  # same sets
        total = sum(len(r.rounds) for r in rs)
        limits[str(size)] = sum(r.one_shot_misses for r in rs) / total if total else 0.0
    return {"results": rows, "one_shot_limit": limits}
