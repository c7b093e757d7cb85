"""The proposal's hot path made cheaper without changing a result (issue 16): each fast
path against the plain code it replaces, exactly (bit for bit, not approximately)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import learner.local_models as lm
from learner.local import _groups, _may_repeat, merge_repeats


def _blocks(seed: int, p: int, sizes: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for m in sizes:
        D = rng.uniform(size=(m, p)) ** 2
        D[rng.uniform(size=D.shape) < 0.3] = 0.0  # zero features: a sparse pattern
        D[:, 0] += 0.01  # every row has a positive feature
        out.append((D, rng.uniform(0.1, 1.0, m)))
    return out


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("p", [5, 10])
def test_direct_assembly_equals_scipys_coo_assembly(seed: int, p: int) -> None:
    blocks = _blocks(seed, p, (1, 7, 20, 3, 20))
    R, m_k, p_k = lm._stacked_rows(blocks)
    P, A, b, n_var, n_con = lm._assemble(R, m_k, p_k)
    P0, A0, b0, n_var0, n_con0 = lm._assemble_coo(R, m_k, p_k, np.ones(int(p_k.sum())))
    assert (n_var, n_con) == (n_var0, n_con0)
    for fast, ref in ((A.scipy(), A0), (P.scipy(), P0)):
        assert fast.shape == ref.shape
        assert np.array_equal(fast.indptr, ref.indptr)
        assert np.array_equal(fast.indices, ref.indices)
        assert np.array_equal(_bits(fast.data), _bits(ref.data))
    assert np.array_equal(_bits(b), _bits(b0))
    assert A.nnz == A0.nnz
    assert A.data == A0.data.tolist()


def test_list_backed_matrices_solve_as_scipys_and_fall_back_when_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    blocks = _blocks(4, 10, (20, 20, 13))
    fast = lm._batch_qp(blocks)
    real = lm.clarabel.DefaultSolver
    refused: list[str] = []

    def scipy_only(P: Any, q: Any, A: Any, b: Any, cones: Any, settings: Any) -> Any:
        if isinstance(A, lm._Csc):
            refused.append("csc")
            raise TypeError("argument 'A': not a scipy.sparse.csc_matrix")
        return real(P, q, A, b, cones, settings)

    monkeypatch.setattr(lm.clarabel, "DefaultSolver", scipy_only)
    slow = lm._batch_qp(blocks)
    assert refused
    for a, c in zip(fast, slow, strict=True):
        assert np.array_equal(_bits(a), _bits(c))


def _merge_by_unique(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """merge_repeats' exact path, always taken (np.unique on rows)."""
    first, inverse = _groups(X)
    if first.size == X.shape[0]:
        return X, y, np.ones(X.shape[0], dtype=np.intp)
    counts = np.bincount(inverse, minlength=first.size)
    return X[first], np.bincount(inverse, weights=y, minlength=first.size) / counts, counts


@pytest.mark.parametrize("case", ["distinct", "repeats", "signed_zero", "shared_coords"])
def test_merge_repeats_fast_path_equals_np_unique(case: str) -> None:
    rng = np.random.default_rng(7)
    X = rng.uniform(-1.0, 1.0, size=(300, 5))
    if case == "repeats":
        X = np.vstack([X, X[[3, 3, 17]]])
    elif case == "signed_zero":  # equal as numbers, different as bits
        X[[10, 11]] = X[12]
        X[10, 2], X[11, 2] = -0.0, 0.0
    elif case == "shared_coords":  # line-sets: rows equal but for one coordinate
        X = np.repeat(X[:50], 4, axis=0)
        X[:, 1] += np.tile(np.arange(4) * 1e-3, 50)
    y = np.asarray(rng.uniform(size=X.shape[0]), dtype=float)
    want = _merge_by_unique(X, y)
    got = merge_repeats(X, y)
    assert _may_repeat(X) == (case in ("repeats", "signed_zero"))
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape
        assert np.array_equal(a, b)


def test_linf_distances_equal_the_broadcast_reduction_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    U = rng.uniform(size=(200, 5))
    U[3, 2], U[4] = -0.0, U[5]  # a signed zero, a repeated row
    for P in (U[[0, 3, 4, 199]], U[7], U):
        want = np.max(np.abs(U[None, :, :] - np.atleast_2d(P)[:, None, :]), axis=2)
        got = lm.linf_distances(U, P)
        assert got.shape == want.shape
        assert np.array_equal(_bits(got), _bits(want))


def test_the_speed_shape_builds_the_initial_models_once_then_extends_by_one_sample(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What ``bench learner``'s proposal cost claims to time: one learner serving several
    targets from the same initial set builds that set's models once (the first proposal),
    reuses them at each search's first proposal, and extends by exactly the one appended
    sample at every later proposal."""
    from learner.benchmark import Cell, run_cell

    builds: list[int] = []
    extensions: list[tuple[int, int]] = []
    build, extended = lm.ModelSet.build.__func__, lm.ModelSet.extended  # type: ignore[attr-defined]

    def counting_build(cls: Any, X: Any, U: Any, y: Any, options: Any) -> Any:
        builds.append(len(y))
        return build(cls, X, U, y, options)

    def counting_extended(self: Any, X_new: Any, U_new: Any, y_new: Any) -> Any:
        extensions.append((self.m, len(y_new)))
        return extended(self, X_new, U_new, y_new)

    monkeypatch.setattr(lm.ModelSet, "build", classmethod(counting_build))
    monkeypatch.setattr(lm.ModelSet, "extended", counting_extended)
    res = run_cell(Cell("local", 60, 0, 51, 0.005, 20), targets=[1, 2, 5, 9, 17])
    assert builds == [60]
    later = sum(max(it - 1, 0) for it in res.iterations)
    assert later >= 2  # some search took several proposals: extensions were timed
    # Every later proposal extends by its one new sample, or reuses a cached set of the
    # same samples (two targets whose first moves coincide: a saturated move does not
    # depend on the target); never a rebuild.
    assert 1 <= len(extensions) <= later
    assert all(added == 1 and m >= 60 for m, added in extensions)


def test_speed_split_separates_cold_first_and_extended_proposals() -> None:
    from baxter_pour.bench.learner import _incremental_split

    ps = np.array([0.5, 0.001, 0.002, 0.003, 0.010, 0.020])  # seconds
    split = _incremental_split(ps, [2, 1, 3, 0])
    assert split["local_cold"] == pytest.approx(500.0)
    assert split["local_first"] == pytest.approx(np.median([2.0, 3.0]))
    assert split["local_extend"] == pytest.approx(np.median([1.0, 10.0, 20.0]))
    assert split["local_proposals"] == 5


@pytest.mark.parametrize("ties", [False, True])
def test_most_demanding_equals_the_stable_sorts_first_k(ties: bool) -> None:
    rng = np.random.default_rng(5)
    for size in (3, 20, 21, 400):
        demand = rng.uniform(size=size)
        if ties:
            demand = np.round(demand * 4) / 4  # many equal demands across the cut
        for k in (1, 10, 20):
            want = np.zeros(size, dtype=bool)
            want[np.argsort(-demand, kind="stable")[:k]] = True
            assert np.array_equal(lm._most_demanding(demand, k), want)
