"""Lower bounds on an iteration's makespan, computed once per graph.

* Critical path: the longest dependency chain, each task weighted by its
  fastest duration on a PU kind the machine has (transfers ignored).
* Area bound: the best fractional split of all the work between the CPU
  workers and the GPUs — the optimum of the linear program
  ``min T  s.t.  sum_i x_i c_i <= n_cpu T,  sum_i (1 - x_i) g_i <= n_gpu T,
  0 <= x_i <= 1``.  For two PU kinds the optimum gives the CPUs the tasks
  with the smallest CPU/GPU time ratio (an exchange argument), so one sort
  and two cumulative sums solve it.

Both ignore transfers and partition grouping, so every schedule is at least
as long as either.
"""

from __future__ import annotations

import numpy as np

from simsched.runtime.tasks import TaskGraph

try:  # the critical-path sweep is a compiled loop; plain Python is the fallback
    from numba import njit
except ImportError:  # pragma: no cover - numba is a declared dependency
    njit = None


def _finish_times(ptr: np.ndarray, pred: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Each task's earliest finish: the latest finish of its predecessors
    (0 without any) plus its own weight.  Predecessors always precede their
    task in submission order, so one pass in id order is a topological sweep."""
    finish = np.empty(len(weight))
    for t in range(len(weight)):
        latest, some = 0.0, False
        for k in range(ptr[t], ptr[t + 1]):
            f = finish[pred[k]]
            if not some or f > latest:
                latest, some = f, True
        finish[t] = latest + weight[t]
    return finish


# The sweep is sequential (each task waits on the maxima before it) and a
# full-size step has ~10^4 tasks and up to ~4 x 10^5 edges, so it is compiled;
# only max and one addition per task are involved, so the result is the same
# to the bit with or without the compiler.
if njit is not None:
    _finish_times = njit(cache=True, boundscheck=False, fastmath=False)(_finish_times)


def critical_path_s(graph: TaskGraph, fastest_s: np.ndarray) -> float:
    """Longest path through the task DAG; fastest_s: (n_tasks,) seconds."""
    if not graph.n_tasks:
        return 0.0
    weight = np.ascontiguousarray(fastest_s, dtype=float)
    return float(_finish_times(graph.pred_ptr.astype(np.int64), graph.pred.astype(np.int64),
                               weight).max())


def area_bound_s(cpu_s: np.ndarray, gpu_s: np.ndarray, n_cpus: int, n_gpus: int) -> float:
    """Optimal fractional makespan of all tasks on n_cpus + n_gpus PUs.

    cpu_s, gpu_s: (n_tasks,) seconds on one CPU worker / one GPU, ``inf``
    where the task cannot run there.
    """
    cpu_s, gpu_s = np.asarray(cpu_s, float), np.asarray(gpu_s, float)
    if n_gpus == 0:
        return float(cpu_s.sum() / n_cpus)
    if n_cpus == 0:
        return float(gpu_s.sum() / n_gpus)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isinf(gpu_s), -np.inf, cpu_s / gpu_s)
    order = np.argsort(ratio, kind="stable")
    c, g = cpu_s[order], gpu_s[order]
    # Prefix k on the CPUs: the CPU load grows with k, the GPU load shrinks.
    cpu_load = np.concatenate([[0.0], np.cumsum(c)]) / n_cpus
    gpu_rest = np.concatenate([[0.0], np.cumsum(g[::-1])])[::-1] / n_gpus
    k = int(np.argmax(cpu_load >= gpu_rest)) if np.any(cpu_load >= gpu_rest) else len(c)
    if k == 0:
        return float(gpu_rest[0])
    # Task k-1 is split: fraction f on the CPUs balances the two loads.
    a, b = cpu_load[k - 1], gpu_rest[k]
    ci, gi = c[k - 1] / n_cpus, g[k - 1] / n_gpus
    if not np.isfinite(ci):
        return float(max(a, gpu_rest[k - 1]))
    if not np.isfinite(gi):
        return float(max(cpu_load[k], b))
    f = (b + gi - a) / (ci + gi)
    return float(a + f * ci)
