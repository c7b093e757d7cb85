"""CPU time per stage of ``LocalModelLearner.propose`` in ``bench learner``'s speed shape.

Not a test: the per-stage figures of docs/learner.md, "Proposal cost (issue 16)". Builds
the seed-0 initial set's models first, then runs the ten evenly spread targets no initial
sample hits (as ``bench learner --speed-targets 10`` picks them) with one learner, and
prints each wrapped stage's ``time.process_time`` per proposal, averaged over the calls::

    PYTHONPATH=$PWD .venv/bin/python tests/profile_proposal_stages.py 1000 [out.json] [METHOD]

``METHOD``: a ``learner.benchmark.METHODS`` name (default ``local``) or ``main-defaults``
(plane slopes, ``bound_plus_miss``: the learner's defaults before issue 16).
"""

from __future__ import annotations

import functools
import json
import sys
import time
import types
from typing import Any

import numpy as np

import learner.local as L
import learner.local_models as LM
from learner.benchmark import METHODS, initial_set, targets_for
from learner.functions import schwefel
from learner.search import search

acc: dict[str, float] = {}


def _wrap(owner: Any, name: str) -> None:
    f = getattr(owner, name)
    if f is None:
        return

    @functools.wraps(f)
    def timed(*a: Any, **k: Any) -> Any:
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[name] = acc.get(name, 0.0) + time.process_time() - t

    setattr(owner, name, timed)


class _Solver:
    """clarabel's solver, its set-up and solve timed apart."""

    def __init__(self, *a: Any) -> None:
        t = time.process_time()
        self.s = _real.DefaultSolver(*a)
        acc["clarabel setup"] = acc.get("clarabel setup", 0.0) + time.process_time() - t

    def solve(self) -> Any:
        t = time.process_time()
        r = self.s.solve()
        acc["clarabel solve"] = acc.get("clarabel solve", 0.0) + time.process_time() - t
        return r


_real = LM.clarabel


def _learner(method: str) -> Any:
    bounds = np.tile([-1.0, 1.0], (5, 1))
    if method == "main-defaults":
        from learner.local_models import ModelOptions

        return L.LocalModelLearner(bounds, e_max=0.005, selection="bound_plus_miss",
                                   options=ModelOptions(slope="plane"))
    return METHODS[method](bounds, 0.005, 0)


def main(size: int, out: str | None, method: str = "local") -> None:
    shim = types.SimpleNamespace(**{k: getattr(_real, k) for k in dir(_real)
                                    if not k.startswith("__")})
    shim.DefaultSolver = _Solver
    LM.clarabel = shim  # type: ignore[assignment]
    for name in ("_geometries", "_select_neighbourhoods", "_bound_problem",
                 "divergence_weights_batch", "_polish"):
        _wrap(LM, name)
    _wrap(LM.ModelSet, "extended")
    for name in ("best_move", "candidates", "line_slopes"):
        _wrap(L.LocalModelLearner, name)
    _wrap(L, "merge_repeats")
    X0, y0 = initial_set(size, 0, 5, "schwefel")
    t = targets_for(y0, 51, "schwefel")
    misses = [k for k, tk in enumerate(t) if np.min(np.abs(y0 - tk)) > 0.005]
    picked = misses[:: max(1, len(misses) // 10)][:10]
    lr = _learner(method)
    lr.models(X0, y0)  # type: ignore[attr-defined]
    acc.clear()
    ps: list[float] = []
    c0 = time.process_time()
    for k in picked:
        ps += search(lambda x: float(schwefel(x[None])[0]), X0, y0, float(t[k]), 0.005,
                     lr, 50).proposal_s
    cpu = time.process_time() - c0
    n = len(ps)
    figures = {"propose": 1e3 * cpu / n, **{k: 1e3 * v / n for k, v in acc.items()},
               "wall_median": float(np.median(ps) * 1e3), "proposals": n}
    print(f"size {size}: {n} proposals, CPU per proposal {figures['propose']:.2f} ms, "
          f"wall median {figures['wall_median']:.2f} ms")
    for k, v in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"  {k:>24}: {1e3 * v / n:7.3f} ms per proposal")
    if out:
        with open(out, "w") as fh:
            json.dump(figures, fh)


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 and sys.argv[2] != "-" else None,
         sys.argv[3] if len(sys.argv) > 3 else "local")
