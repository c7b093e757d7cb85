"""Batch proposals (issue 16): propose_batch, search_batch, the threaded cells, bench batch."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from baxter_pour.cli import main
from learner import LearnerError, LocalModelLearner, Move, NoMoveError, search, search_batch
from learner.batch import THREAD_PREFIX, ThreadedCells, run_batch_cell
from learner.benchmark import Cell, initial_set, run_cell, targets_for
from learner.errors import ShapeMismatchError
from learner.functions import schwefel
from learner.search import constant_liar_batch

BOUNDS5 = np.tile([-1.0, 1.0], (5, 1))


def f_schwefel(x: np.ndarray) -> float:
    return float(schwefel(x[None])[0])


@pytest.fixture(scope="module")
def library() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X0, y0 = initial_set(60, 3, 5, "schwefel")
    return X0, y0, targets_for(y0, 9)


def test_propose_batch_gives_k_new_points_from_k_distinct_models(library) -> None:
    X0, y0, targets = library
    learner = LocalModelLearner(BOUNDS5, e_max=0.005)
    for t in targets[1:-1]:
        for k in (2, 5):
            P = learner.propose_batch(X0, y0, float(t), k)
            assert P.shape == (k, 5)
            assert np.all((P >= -1.0) & (P <= 1.0))
            bases = [m.base for m in learner.last_moves]
            assert len(set(bases)) == k
            assert len({tuple(p) for p in P}) == k
            # None is a sample already evaluated, and each is its base moved along one axis.
            assert not any(np.any(np.all(X0 == p, axis=1)) for p in P)
            for p, move in zip(P, learner.last_moves, strict=True):
                changed = np.flatnonzero(p != X0[move.base])
                if move.axis >= 0:  # a single-parameter move (-2: a multi-parameter one)
                    assert changed.tolist() == [move.axis]


def test_propose_batch_of_one_is_propose(library) -> None:
    X0, y0, targets = library
    learner = LocalModelLearner(BOUNDS5, e_max=0.005)
    for t in targets:
        x = learner.propose(X0, y0, float(t))
        P = learner.propose_batch(X0, y0, float(t), 1)
        np.testing.assert_array_equal(P, x[None, :])


def test_propose_batch_starts_with_the_best_move_and_keeps_the_rule_order(library) -> None:
    X0, y0, targets = library
    learner = LocalModelLearner(BOUNDS5, e_max=0.005)
    t = float(targets[4])
    ms = learner.models(X0, y0)
    ranked = list(learner.ranked_moves(ms, t))
    P = learner.propose_batch(X0, y0, t, 3)
    # Each base's first appearance in the ranking, in ranking order.
    firsts: list[Move] = []
    for move in ranked:
        if move.base not in {m.base for m in firsts}:
            firsts.append(move)
    np.testing.assert_array_equal(P, np.vstack([m.x for m in firsts[:3]]))


def test_ranked_batches_take_the_k_best_moves_whatever_their_base(library) -> None:
    X0, y0, targets = library
    learner = LocalModelLearner(BOUNDS5, e_max=0.005, batch_bases="ranked")
    t = float(targets[4])
    ranked = list(learner.ranked_moves(learner.models(X0, y0), t))
    P = learner.propose_batch(X0, y0, t, 4)
    np.testing.assert_array_equal(P, np.vstack([m.x for m in ranked[:4]]))
    with pytest.raises(LearnerError, match="'nope'"):
        LocalModelLearner(BOUNDS5, batch_bases="nope")  # type: ignore[arg-type]


@pytest.mark.parametrize("k", [0, -2, 2.5, True, "3", 61])
def test_propose_batch_rejects_a_bad_k(library, k) -> None:
    X0, y0, targets = library
    with pytest.raises(LearnerError, match=f"got {k!r}"):
        LocalModelLearner(BOUNDS5).propose_batch(X0, y0, float(targets[4]), k)


def _move(base: int, axis: int, value: float) -> Move:
    x = np.zeros(5)
    x[0] = base / 10.0
    x[axis] = value if axis else base / 10.0 + value
    return Move(x=x, base=base, axis=axis, delta_u=0.1, predicted=0.0, error_bound=0.0,
                saturated=False, line_set=False)


def test_too_few_bases_fill_from_used_ones_then_shorten(library, monkeypatch) -> None:
    X0, y0, targets = library
    learner = LocalModelLearner(BOUNDS5, e_max=0.005)
    moves = [_move(0, 0, 0.05), _move(0, 1, 0.3), _move(1, 0, 0.05), _move(0, 2, 0.3)]

    def ranked(self: LocalModelLearner, ms, target, **kw) -> Iterator[Move]:
        yield from moves

    monkeypatch.setattr(LocalModelLearner, "ranked_moves", ranked)
    # Two bases only: the third point is base 0's next-ranked move, along another axis.
    P = learner.propose_batch(X0, y0, float(targets[4]), 3)
    assert [(m.base, m.axis) for m in learner.last_moves] == [(0, 0), (1, 0), (0, 1)]
    np.testing.assert_array_equal(P[2], moves[1].x)
    # More than every valid move: a shorter batch, not an error.
    P = learner.propose_batch(X0, y0, float(targets[4]), 6)
    assert P.shape == (4, 5)
    moves.clear()
    with pytest.raises(NoMoveError):
        learner.propose_batch(X0, y0, float(targets[4]), 2)


def _smooth(x: np.ndarray) -> float:
    return float(np.sum(np.sin(1.5 * x)) / x.size)


def test_search_batch_stops_at_the_first_round_with_a_hit_and_counts_right() -> None:
    rng = np.random.default_rng(4)
    X0 = rng.uniform(-1, 1, size=(30, 3))
    y0 = np.array([_smooth(x) for x in X0])
    bounds = np.tile([-1.0, 1.0], (3, 1))
    targets = [t for t in np.linspace(y0.min(), y0.max(), 7)[1:-1]
               if np.min(np.abs(y0 - t)) > 1e-3]
    assert targets
    for k in (1, 3):
        for t in targets:
            batches: list[np.ndarray] = []

            def evaluate(P: np.ndarray, batches: list[np.ndarray] = batches) -> np.ndarray:
                batches.append(P.copy())
                return np.array([_smooth(x) for x in P])

            res = search_batch(_smooth, X0, y0, float(t), 1e-3, LocalModelLearner(bounds, 1e-3),
                               k, max_rounds=30, evaluate=evaluate)
            hits = [bool(np.any(np.abs(evaluate_y(b) - t) <= 1e-3)) for b in batches]
            assert res.success
            assert hits[-1]
            assert not any(hits[:-1])
            assert res.rounds == len(batches) == len(res.batch_sizes) == len(res.proposal_s)
            assert res.iterations == sum(len(b) for b in batches) == sum(res.batch_sizes)
            assert all(len(b) <= k for b in batches)
            assert res.X.shape[0] == X0.shape[0] + res.iterations == res.Y.size
            assert abs(res.y - t) <= 1e-3
            assert not res.liar


def evaluate_y(P: np.ndarray) -> np.ndarray:
    return np.array([_smooth(x) for x in P])


def test_search_batch_of_one_is_search(library) -> None:
    X0, y0, targets = library
    for t in targets[1:-1:2]:
        a = search(f_schwefel, X0, y0, float(t), 0.005, LocalModelLearner(BOUNDS5, 0.005), 20)
        b = search_batch(f_schwefel, X0, y0, float(t), 0.005,
                         LocalModelLearner(BOUNDS5, 0.005), 1, 20)
        assert (b.iterations, b.rounds, b.success) == (a.iterations, a.iterations, a.success)
        np.testing.assert_array_equal(b.X, a.X)


class _OneAtATime:
    """A learner without propose_batch: proposes a point that depends on how many samples
    it is shown, and remembers what it saw."""

    def __init__(self, same: bool = False) -> None:
        self.bounds = np.tile([-1.0, 1.0], (2, 1))
        self.same = same
        self.seen: list[np.ndarray] = []

    def propose(self, X, y, target) -> np.ndarray:
        self.seen.append(np.asarray(y, dtype=float).copy())
        step = 0 if self.same else len(y)
        return np.array([0.01 * step, -0.5])


def test_learners_without_propose_batch_get_constant_liar_batches() -> None:
    X = np.array([[0.0, 0.0], [0.5, 0.5], [-0.5, 0.2]])
    Y = np.array([0.1, 0.4, 0.9])
    learner = _OneAtATime()
    P = constant_liar_batch(learner, X, Y, target=0.5, k=3)
    assert P.shape == (3, 2)
    assert len({tuple(p) for p in P}) == 3
    # Each later proposal saw the earlier ones with the lie: the score nearest the target.
    assert [s.size for s in learner.seen] == [3, 4, 5]
    np.testing.assert_array_equal(learner.seen[-1][3:], [0.4, 0.4])
    # A learner that repeats itself gives a shorter batch.
    assert constant_liar_batch(_OneAtATime(same=True), X, Y, 0.5, 3).shape == (1, 2)
    res = search_batch(lambda x: 0.0, X, Y, 0.5, 0.01, _OneAtATime(), 2, max_rounds=3)
    assert res.liar
    assert res.rounds == 3
    assert res.iterations == 6
    assert not res.success
    with pytest.raises(LearnerError, match="no propose_batch"):
        search_batch(lambda x: 0.0, X, Y, 0.5, 0.01, _OneAtATime(), 2, liar=False)


def _cell_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith(THREAD_PREFIX + "_")]


def test_threaded_cells_pour_in_parallel_and_join_their_threads() -> None:
    k = 3
    barrier = threading.Barrier(k, timeout=30.0)

    def f(x: np.ndarray) -> float:
        barrier.wait()  # passes only when k pours run at once
        return float(x.sum())

    with ThreadedCells(f, k) as cells:
        out = cells(np.arange(6.0).reshape(3, 2))
        np.testing.assert_array_equal(out, [1.0, 5.0, 9.0])
        assert len(set(cells.poured_by)) == k
        with pytest.raises(ShapeMismatchError, match=r"\(4, 2\)"):
            cells(np.zeros((4, 2)))
    assert not _cell_threads()
    with pytest.raises(LearnerError, match="outside"):
        cells(np.zeros((1, 2)))
    with pytest.raises(LearnerError, match="got 0"):
        ThreadedCells(f, 0)


def test_threads_are_joined_when_a_search_fails_inside_the_cells() -> None:
    def f(x: np.ndarray) -> float:
        return float("nan")

    X0, y0 = initial_set(20, 0, 5, "schwefel")
    with pytest.raises(LearnerError, match="nan"), ThreadedCells(f, 2) as cells:
        search_batch(f, X0, y0, float(np.median(y0)) + 1e-3, 1e-6,
                     LocalModelLearner(BOUNDS5), 2, evaluate=cells)
    assert not _cell_threads()


def test_batch_cell_of_one_equals_the_sequential_benchmark() -> None:
    picked = [3, 10, 17, 24]
    seq = run_cell(Cell("local", 40, 1, 31, 0.005, 30), targets=picked)
    one = run_batch_cell("local", 40, 1, 1, n_targets=31, max_rounds=30, targets=picked)
    assert one.rounds == one.evaluations == seq.iterations
    assert one.success == seq.success
    two = run_batch_cell("local", 40, 1, 2, n_targets=31, max_rounds=30, targets=picked)
    assert all(e <= 2 * r for e, r in zip(two.evaluations, two.rounds, strict=True))


def test_bench_batch_writes_its_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "batch", "--sizes", "20", "--targets", "5", "--batch", "1,2",
               "--pour-s", "0", "--max-rounds", "10", "--out", str(tmp_path)])
    assert rc == 0
    envelope = json.loads((tmp_path / "batch.json").read_text())
    assert envelope["bench"] == "batch"
    assert "--batch 1,2" in envelope["command"]
    doc = envelope["figures"]
    assert doc["pour_s"] == 0.0
    rows = {r["k"]: r for r in doc["results"]}
    assert set(rows) == {1, 2}
    assert rows[1]["mean_rounds_vs_k1"] == 1.0
    assert rows[1]["mean_rounds"] == rows[1]["mean_evaluations"]
    assert rows[2]["mean_evaluations"] <= 2 * rows[2]["mean_rounds"]
    assert "rounds/k1" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["bench", "batch", "--batch", "0,2"])
