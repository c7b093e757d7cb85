"""The learner's proposals, bit for bit, on a fixed set of benchmark searches (issue 16).

The speed work on the proposal's hot path (the sample checks, the repeat merge, the model
cache, the line-set slopes, the incremental extension) must not change any result: these
searches — the benchmark's shape, one learner serving a sequence of targets from the
same initial set, each search appending its samples one at a time — must propose exactly
the points main's code proposed when the reference was stored.

The reference ``tests/data/learner_proposals.npz`` was written from main (commit 1617a5d;
the learners below are pinned to its defaults since) by running this module as a script::

    PYTHONPATH=$PWD .venv/bin/python tests/test_learner_proposals_fixed.py --write

A change that *means* to change the proposals (a new default) regenerates it with the
same command and says so in its commit; a speed change never does.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from learner.benchmark import FUNCTIONS, Cell, _noise_stream, initial_set, targets_for
from learner.local import LocalModelLearner
from learner.local_models import ModelOptions
from learner.search import search

DATA = Path(__file__).parent / "data" / "learner_proposals.npz"

#: (name, method, size, noise σ, target indices out of 51): the benchmark's default and
#: paper methods at the speed sizes, and the noise-aware path (repeats merged, denoised
#: anchors, blended slopes) on a noisy cell.
CASES: list[tuple[str, str, int, float, list[int]]] = [
    # Seed 0's targets that no initial sample hits (the others propose nothing).
    ("local_100", "local", 100, 0.0, [1, 2, 4, 5, 6, 8, 9, 10, 12, 16, 17, 19, 24, 25, 29,
                                       30, 31, 33, 35, 36, 39, 41, 42, 43, 45, 46, 47, 48]),
    ("local_1000", "local", 1000, 0.0, [1, 2, 3, 4, 5, 6, 7, 10, 17, 46, 47, 49]),
    ("paper_100", "local-paper", 100, 0.0, list(range(0, 51, 3))),
    ("noise_100", "local-noise", 100, 0.01, list(range(0, 51, 3))),
]

TOL = 0.005
MAX_ITER = 30

#: The learners of main's (1617a5d) benchmark methods, pinned to main's defaults (issue 16
#: changed the default slope and selection), so the reference stays the check of a speed
#: change on the configuration it was recorded with.
_PLANE = ModelOptions(slope="plane")
LEARNERS = {
    "local": lambda b: LocalModelLearner(b, e_max=TOL, selection="bound_plus_miss",
                                         options=_PLANE),
    "local-paper": lambda b: LocalModelLearner(
        b, e_max=TOL, loo_fitness="sum", divergence="quadratic", selection="bound",
        line_slope="lstsq", annulus_factor=2.0, options=_PLANE),
    "local-noise": lambda b: LocalModelLearner(b, e_max=TOL, noise_std=None,
                                               selection="bound_plus_miss", options=_PLANE),
}


def proposals(method: str, size: int, noise_std: float,
              picked: list[int]) -> dict[int, np.ndarray]:
    """Every point proposed per target, in order, (iterations, 5) each: one learner for
    all targets of the cell, as ``learner.benchmark.run_cell`` runs them."""
    cell = Cell(method, size, 0, 51, TOL, MAX_ITER, "schwefel", 5, noise_std)
    X0, y0 = initial_set(size, 0, 5, "schwefel", noise_std)
    bounds = np.tile([-1.0, 1.0], (5, 1))
    learner = LEARNERS[method](bounds)
    if learner.noise_std is None:
        learner.noise_std = noise_std
    fn = FUNCTIONS["schwefel"]
    targets = targets_for(y0, 51, "schwefel")
    out: dict[int, np.ndarray] = {}
    for k in picked:
        noise = _noise_stream(0, k) if noise_std > 0 else None

        def f(x: np.ndarray, noise: np.random.Generator | None = noise) -> float:
            z = float(fn(x[None, :])[0])
            return z if noise is None else z + noise_std * float(noise.standard_normal())

        res = search(f, X0, y0, float(targets[k]), cell.tol, learner=learner,
                     max_iter=cell.max_iter)
        out[k] = np.asarray(res.X[size:], dtype=float).reshape(-1, 5)
    return out


def _key(name: str, k: int) -> str:
    return f"{name}/t{k:02d}"


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(DATA) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_proposals_match_the_stored_reference_bit_for_bit(
    case: tuple[str, str, int, float, list[int]], reference: dict[str, np.ndarray]
) -> None:
    name, method, size, noise_std, picked = case
    got = proposals(method, size, noise_std, picked)
    for k in picked:
        want = reference[_key(name, k)]
        assert got[k].shape == want.shape, (name, k, got[k].shape, want.shape)
        # Bit for bit: the same float64 values, not merely close ones.
        assert np.array_equal(got[k].view(np.uint64), want.view(np.uint64)), (name, k)


def test_the_reference_exercises_searches_of_several_moves() -> None:
    """The reference is only a check if its searches append samples (the incremental
    path) and, on the noisy cell, re-measure one (the repeat merge)."""
    with np.load(DATA) as z:
        lengths = {k: z[k].shape[0] for k in z.files}
        assert max(v for k, v in lengths.items() if k.startswith("local_1000")) >= 2
        assert sum(v for k, v in lengths.items() if k.startswith("local_100/")) >= 10
        X0, _ = initial_set(100, 0, 5, "schwefel", 0.01)
        repeats = 0
        for k in z.files:
            if k.startswith("noise_100"):
                rows = z[k]
                repeats += rows.shape[0] - np.unique(rows, axis=0).shape[0]
                repeats += sum(bool(np.any(np.all(X0 == x, axis=1))) for x in rows)
        assert repeats >= 1


def _write() -> None:
    arrays: dict[str, np.ndarray] = {}
    for name, method, size, noise_std, picked in CASES:
        for k, pts in proposals(method, size, noise_std, picked).items():
            arrays[_key(name, k)] = pts
        print(name, sum(arrays[_key(name, k)].shape[0] for k in picked), "proposals")
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **arrays)
    print("wrote", DATA)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(f"usage: {sys.argv[0]} --write  (regenerates {DATA})")
    _write()
