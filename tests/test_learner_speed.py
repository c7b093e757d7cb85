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
    y = rng.uniform(size=X.shape[0])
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
