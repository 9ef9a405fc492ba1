"""HEFT list scheduling (Topcuoglu, Hariri, Wu, IEEE TPDS 13(3), 2002).

A pure function of a task DAG: tasks are ranked by their upward rank (mean
computation cost over the PUs that can run them plus the longest mean
communication-and-computation path to an exit task), then, in decreasing rank
order, each task goes to the PU giving it the earliest finish time, allowed to
fill an idle gap left between tasks already placed there (insertion policy).
No SimPy; the runtime policy in `heft_policy` replays the result.

A colliding full-size step has ~2,500 partitions and ~10^4 edges on 8 PUs:
the rank recursion, the topological order and the insertion search are
compiled loops over arrays (the float operations in the same order as the
textbook statement, so the schedule is the same to the last bit); only the
mean communication cost of each distinct edge value, and the transfer time
of that value between every PU pair, are asked of the caller's function.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from numbers import Integral

import numpy as np

from simsched.errors import ScheduleError

try:  # compiled where numba is present; plain Python is the fallback
    from numba import njit
except ImportError:  # pragma: no cover - numba is a declared dependency
    njit = None


@dataclass(frozen=True)
class Slot:
    """One task of a HEFT schedule: where it runs and when (seconds)."""

    task: int
    pu: int
    start: float
    finish: float


def _topological(n, succ_ptr, succ):
    """Kahn's order, first-in first-out from the tasks without predecessors
    in index order; shorter than n when the graph has a cycle."""
    indeg = np.zeros(n, np.int64)
    for j in succ:
        indeg[j] += 1
    order = np.empty(n, np.int64)
    tail = 0
    for i in range(n):
        if indeg[i] == 0:
            order[tail] = i
            tail += 1
    head = 0
    while head < tail:
        i = order[head]
        head += 1
        for k in range(succ_ptr[i], succ_ptr[i + 1]):
            j = succ[k]
            indeg[j] -= 1
            if indeg[j] == 0:
                order[tail] = j
                tail += 1
    return order[:tail]


def _ranks(order, succ_ptr, succ, succ_kind, mean_w, mean_c):
    rank = np.zeros(len(mean_w))
    for k in range(len(order) - 1, -1, -1):
        i = order[k]
        tail = 0.0
        first = True
        for e in range(succ_ptr[i], succ_ptr[i + 1]):
            v = mean_c[succ_kind[e]] + rank[succ[e]]
            if first or v > tail:
                tail, first = v, False
        rank[i] = mean_w[i] + tail
    return rank


def _insertion(order, comp, pred_ptr, pred, pred_edge, edge_kind, move):
    """Each task of ``order`` on the PU of earliest finish (insertion policy).

    move[k, a, b]: seconds to move an edge of kind k from PU a to PU b.
    Returns (pu, start, finish) per task."""
    n, p = comp.shape
    pu = np.full(n, -1, np.int64)
    start = np.zeros(n)
    finish = np.zeros(n)
    busy_s = np.empty((p, n))  # each PU's placed intervals, sorted (start, finish)
    busy_f = np.empty((p, n))
    n_busy = np.zeros(p, np.int64)
    for t in order:
        best_q, best_s, best_f = -1, 0.0, 0.0
        for q in range(p):
            length = comp[t, q]
            if not np.isfinite(length):
                continue
            ready = 0.0
            first = True
            for k in range(pred_ptr[t], pred_ptr[t + 1]):
                i = pred[k]
                v = finish[i] + move[edge_kind[pred_edge[k]], pu[i], q]
                if first or v > ready:
                    ready, first = v, False
            # Earliest gap: intervals before the first one >= (ready, ready)
            # but the last cannot bound a gap after ready.
            m = n_busy[q]
            lo, hi = 0, m
            while lo < hi:
                mid = (lo + hi) // 2
                s, f = busy_s[q, mid], busy_f[q, mid]
                if s < ready or (s == ready and f < ready):
                    lo = mid + 1
                else:
                    hi = mid
            at = ready
            for k in range(max(lo - 1, 0), m):
                if at + length <= busy_s[q, k]:
                    break
                if busy_f[q, k] > at:
                    at = busy_f[q, k]
            end = at + length
            if best_q < 0 or end < best_f:
                best_q, best_s, best_f = q, at, end
        pu[t], start[t], finish[t] = best_q, best_s, best_f
        m = n_busy[best_q]
        k = m
        while k > 0 and (busy_s[best_q, k - 1] > best_s
                         or (busy_s[best_q, k - 1] == best_s and busy_f[best_q, k - 1] > best_f)):
            busy_s[best_q, k] = busy_s[best_q, k - 1]
            busy_f[best_q, k] = busy_f[best_q, k - 1]
            k -= 1
        busy_s[best_q, k], busy_f[best_q, k] = best_s, best_f
        n_busy[best_q] = m + 1
    return pu, start, finish


if njit is not None:
    _compile = njit(cache=True, boundscheck=False)
    _topological, _ranks, _insertion = (_compile(f) for f in (_topological, _ranks, _insertion))


def _check(comp: np.ndarray, edges: Mapping[tuple[int, int], float]) -> None:
    if comp.ndim != 2 or comp.shape[1] == 0:
        raise ScheduleError("heft: computation costs must be an (n_tasks, n_pus>0) array")
    if np.any(np.isnan(comp)) or np.any(comp < 0):
        raise ScheduleError("heft: computation costs must be >= 0 (inf where a PU cannot run it)")
    for t in np.flatnonzero(~np.isfinite(comp).any(axis=1)):
        raise ScheduleError(f"heft: task {t} can run on no PU")
    n = comp.shape[0]
    # The first bad edge in the mapping's order: a pair that is not two
    # distinct task indices, or a cost that is not a finite number >= 0.
    bad_pair = next((k for k, (i, j) in enumerate(edges)
                     if not (isinstance(i, Integral) and isinstance(j, Integral)
                             and 0 <= i < n and 0 <= j < n and i != j)), len(edges))
    values = np.array(list(edges.values()), dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values) | (values < 0))
    bad_value = int(bad[0]) if len(bad) else len(edges)
    if min(bad_pair, bad_value) < len(edges):
        k = min(bad_pair, bad_value)
        (i, j), c = list(edges.items())[k]
        if k == bad_pair:
            raise ScheduleError(f"heft: edge ({i}, {j}) names no pair of distinct tasks")
        raise ScheduleError(f"heft: edge ({i}, {j}) has communication cost {c}")


#: transfer(edge value, pu_from, pu_to) -> seconds; 0 on one PU.
Transfer = Callable[[float, int, int], float]


def _transfer(comm_scale: np.ndarray | None, transfer: Transfer | None, p: int) -> Transfer:
    if transfer is not None:
        return transfer
    scale = _scale(comm_scale, p)
    return lambda c, a, b: float(scale[a, b] * c)


def _scale(comm_scale: np.ndarray | None, p: int) -> np.ndarray:
    if comm_scale is None:
        return 1.0 - np.eye(p)
    s = np.asarray(comm_scale, dtype=np.float64)
    if s.shape != (p, p) or np.any(s < 0) or not np.all(np.isfinite(s)):
        raise ScheduleError(f"heft: comm_scale must be a finite ({p}, {p}) array >= 0")
    return s


@dataclass
class _Dag:
    """The edges grouped both ways (each task's list in the mapping's order),
    with each edge's kind: the index of its value among the distinct values."""

    values: list[float]  # distinct edge values
    kind: np.ndarray
    succ_ptr: np.ndarray
    succ: np.ndarray
    succ_edge: np.ndarray
    pred_ptr: np.ndarray
    pred: np.ndarray
    pred_edge: np.ndarray
    order: np.ndarray  # topological


def _dag(n: int, edges: Mapping[tuple[int, int], float]) -> _Dag:
    pairs = np.array(list(edges), dtype=np.int64).reshape(len(edges), 2)
    src, dst = pairs[:, 0], pairs[:, 1]
    index: dict[float, int] = {}
    kind = np.array([index.setdefault(float(c), len(index)) for c in edges.values()],
                    dtype=np.int64)
    # Stable sorts keep the mapping's order within each task's list, as
    # appending to per-task lists in that order would.
    by_src = np.argsort(src, kind="stable")
    by_dst = np.argsort(dst, kind="stable")
    succ_ptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n))])
    pred_ptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=n))])
    succ = np.ascontiguousarray(dst[by_src])
    order = _topological(n, succ_ptr, succ)
    if len(order) != n:
        raise ScheduleError("heft: the task graph has a cycle")
    return _Dag(list(index), kind, succ_ptr, succ, by_src, pred_ptr,
                np.ascontiguousarray(src[by_dst]), by_dst, order)


def _mean_w(comp: np.ndarray) -> np.ndarray:
    return np.array([row[np.isfinite(row)].mean() for row in comp])


def _ranks_of(comp: np.ndarray, dag: _Dag, move: Transfer) -> np.ndarray:
    p = comp.shape[1]
    pairs = [(a, b) for a in range(p) for b in range(p) if a != b]
    mean_c = np.array([sum(move(c, a, b) for a, b in pairs) / len(pairs) if pairs else 0.0
                       for c in dag.values], dtype=np.float64)
    return _ranks(dag.order, dag.succ_ptr, dag.succ, dag.kind[dag.succ_edge], _mean_w(comp),
                  mean_c)


def upward_ranks(
    comp: np.ndarray,
    edges: Mapping[tuple[int, int], float],
    comm_scale: np.ndarray | None = None,
    transfer: Transfer | None = None,
) -> np.ndarray:
    """rank_u(i) = mean_w(i) + max over successors j of (mean_c(i, j) + rank_u(j)).

    comp: (n_tasks, n_pus) seconds, inf where a PU has no implementation.
    edges: {(i, j): seconds to move i's output to j between two distinct PUs}.
    comm_scale: (n_pus, n_pus) factor on that cost per PU pair (diagonal 0);
    transfer: instead of comm_scale, a function (edge value, p, q) -> seconds
    (e.g. the machine's transfer time of that many bytes between two PUs).
    The mean communication cost averages over ordered pairs p != q.
    """
    comp = np.asarray(comp, dtype=np.float64)
    _check(comp, edges)
    move = _transfer(comm_scale, transfer, comp.shape[1])
    return _ranks_of(comp, _dag(comp.shape[0], edges), move)


def heft(
    comp: np.ndarray,
    edges: Mapping[tuple[int, int], float],
    comm_scale: np.ndarray | None = None,
    transfer: Transfer | None = None,
) -> list[Slot]:
    """Schedule a DAG with HEFT; returns one Slot per task, in scheduling order.

    Arguments as for `upward_ranks`.  Ties in rank go to the earlier task in a
    topological order, ties in finish time to the lower PU index, so the result
    is deterministic.
    """
    comp = np.asarray(comp, dtype=np.float64)
    _check(comp, edges)
    n, p = comp.shape
    move = _transfer(comm_scale, transfer, p)
    dag = _dag(n, edges)
    ranks = _ranks_of(comp, dag, move)
    if not np.all(np.isfinite(ranks)):
        raise ScheduleError("heft: a communication cost is not finite (the transfer function "
                            "returned inf or NaN)")
    topo = np.empty(n, np.int64)
    topo[dag.order] = np.arange(n)
    # Ranks equal up to rounding (80 - 1e-14 against 80) must tie, or the
    # order would hang on float noise rather than on the topological order.
    tol = 1e-9 * max(float(ranks.max()), 1e-300) if n else 1.0
    order = np.lexsort((topo, -np.round(ranks / tol)))
    table = np.zeros((max(len(dag.values), 1), p, p))
    for k, c in enumerate(dag.values):
        for a in range(p):
            for b in range(p):
                table[k, a, b] = move(c, a, b)
    pu, start, finish = _insertion(order, comp, dag.pred_ptr, dag.pred, dag.pred_edge,
                                   dag.kind, table)
    return [Slot(int(t), int(pu[t]), float(start[t]), float(finish[t])) for t in order]


def makespan(schedule: list[Slot]) -> float:
    return max((s.finish for s in schedule), default=0.0)
