"""The compiled critical-path sweep and the lexsort row dedup give exactly
what the plain loops and ``np.unique`` give."""

from __future__ import annotations

import numpy as np
import pytest

from simsched.runtime import bounds
from simsched.runtime.plan import _unique_rows
from simsched.runtime.tasks import Access, GraphBuilder


def random_dag(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR predecessors (sorted, each < its task) of a random DAG."""
    preds = [np.unique(rng.integers(0, t, size=rng.integers(0, 6))) if t else
             np.zeros(0, dtype=np.int64) for t in range(n)]
    ptr = np.cumsum([0] + [len(p) for p in preds])
    return ptr.astype(np.int64), np.concatenate(preds).astype(np.int64)


def loop_finish(ptr, pred, weight) -> list[float]:
    finish = []
    for t in range(len(weight)):
        ps = pred[ptr[t]:ptr[t + 1]].tolist()
        finish.append((max(finish[p] for p in ps) if ps else 0.0) + float(weight[t]))
    return finish


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finish_times_are_the_plain_loop_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    ptr, pred = random_dag(rng, 300)
    weight = rng.random(300) * 10.0 ** rng.integers(-9, 0, size=300)
    expected = loop_finish(ptr, pred, weight)
    plain = getattr(bounds._finish_times, "py_func", bounds._finish_times)
    assert bounds._finish_times(ptr, pred, weight).tolist() == expected
    assert plain(ptr, pred, weight).tolist() == expected


def test_critical_path_of_a_diamond():
    b = GraphBuilder()
    x, y = b.data("x", 8), b.data("y", 8)
    p = b.partition(0)
    b.task("k", 1, [(x, Access.WRITE)], p, "a")
    b.task("k", 1, [(x, Access.READ), (y, Access.WRITE)], p, "b")
    b.task("k", 1, [(x, Access.READ)], p, "c")
    b.task("k", 1, [(y, Access.READ), (x, Access.WRITE)], p, "d")
    graph = b.build()
    assert bounds.critical_path_s(graph, np.array([1.0, 4.0, 2.0, 0.5])) == 5.5  # a, b, d
    assert bounds.critical_path_s(graph, np.array([1.0, 1.0, 6.0, 0.5])) == 7.5  # a, c, d


def test_unique_rows_are_numpys():
    rng = np.random.default_rng(7)
    rows = rng.integers(0, 3, size=(500, 5)) * np.array([1, 10**9, 7, 1, 2**40])
    uniq, inverse = _unique_rows(rows)
    ref = np.unique(rows, axis=0)
    assert sorted(map(tuple, uniq.tolist())) == sorted(map(tuple, ref.tolist()))
    assert len(uniq) == len(ref)
    assert np.array_equal(uniq[inverse], rows)
