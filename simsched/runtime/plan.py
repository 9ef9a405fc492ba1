"""Per-graph precomputation for the engine: durations, partition inputs and
outputs, cross-partition notifications, bounds.  Built once per (graph,
machine, costs) so the SimPy hot loop only indexes lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from simsched.errors import ScheduleError
from simsched.runtime.bounds import area_bound_s, critical_path_s
from simsched.runtime.machine import HOST, Machine
from simsched.runtime.plan_loops import bundles, last_producers, partition_io
from simsched.runtime.tasks import TaskGraph


class Work(NamedTuple):
    """Per-call work handed to the cost model (same fields as physics' Work)."""

    flops: int
    bytes_read: int
    bytes_written: int


@dataclass
class GraphPlan:
    """Everything the engine needs about one graph on one machine.

    dur[kind]: (n_tasks,) seconds per task on a CPU worker ("cpu") or a GPU
    ("gpu", host launch included); launch_s: (n_tasks,) host launch seconds.
    For partition p: tasks[p] (list), ends[kind][p] (list of cumulative task
    end offsets, seconds), inputs[p] ([(data, first reading task)]),
    outputs[p] (data written), boundary[p] ([(index in partition, bundle it
    counts towards)]) and n_ext[p] (bundles it waits on).

    Readiness is counted in two levels.  The producers of a partition are,
    for each other partition it depends on, the last task there that it
    waits for (the tasks of a partition end in order, so the others are done
    by then).  Producer tasks with the same set of waiting partitions form a
    *bundle* (group_waits[b] producers; group_members[b] the waiting
    partitions, ascending); when a bundle's last producer ends, each of its
    members has one bundle less to wait for.  A global reduction makes every
    member of a solver group wait on every member: one bundle turns those
    n x n (producer, partition) counts into n + n.

    Host-resident scalars (``graph.data_scalar``) are never inputs: a GPU
    reader gets them as kernel arguments, a CPU reader from host memory,
    where every write leaves them valid (write_mask[d] is the host bit for a
    scalar, 0 for an array: the engine ors it into the writer's node bit).
    """

    graph: TaskGraph
    dur: dict[str, np.ndarray]
    launch_s: np.ndarray
    tasks: list[list[int]]
    ends: dict[str, list[list[float]]]
    part_s: dict[str, np.ndarray]
    inputs: list[list[tuple[int, int]]]
    outputs: list[list[int]]
    boundary: list[list[tuple[int, int]]]
    n_ext: list[int]
    input_bytes: np.ndarray
    #: offset[kind]: (n_tasks,) start of each task after its partition's start
    offset: dict[str, np.ndarray]
    #: offset_end[kind]: (n_tasks,) end of each task after its partition's start
    offset_end: dict[str, np.ndarray]
    critical_path_s: float
    area_bound_s: float
    group_waits: list[int] = field(default_factory=list)
    group_members: list[list[int]] = field(default_factory=list)
    write_mask: list[int] = field(default_factory=list)


def task_durations(graph: TaskGraph, machine: Machine, costs):
    """(cpu_s, gpu_s, launch_s) arrays, ``inf`` where no implementation or
    no PU of that kind; ScheduleError for a task that can run nowhere.

    The cost model is pure, so it is asked once per distinct (kind, size,
    work) of the graph — a step repeats each object's kernels every CG
    iteration — and the answers are scattered back to the tasks.
    """
    n = graph.n_tasks
    cpu, gpu, launch = np.full(n, np.inf), np.full(n, np.inf), np.zeros(n)
    work = graph.work if graph.work is not None else np.zeros((n, 3), dtype=np.int64)
    rows = np.column_stack([graph.kind_code, graph.size, work]).astype(np.int64)
    if n:
        uniq, inverse = _unique_rows(rows)
        ucpu, ugpu, ulaunch = (np.full(len(uniq), np.inf), np.full(len(uniq), np.inf),
                               np.zeros(len(uniq)))
        need_cpu = np.zeros(len(uniq), bool)
        need_gpu = np.zeros(len(uniq), bool)
        need_cpu[inverse[graph.can_cpu]] = bool(machine.n_cpus)
        need_gpu[inverse[graph.can_gpu]] = bool(machine.n_gpus)
        for u, (code, size, fl, br, bw) in enumerate(uniq.tolist()):
            kind, w = graph.kinds[code], Work(fl, br, bw)
            if need_cpu[u]:
                ucpu[u] = costs.cpu_s(kind, size, w)
            if need_gpu[u]:
                ulaunch[u] = costs.launch_s(kind)
                ugpu[u] = ulaunch[u] + costs.gpu_s(kind, size, w)
        on_cpu = graph.can_cpu & bool(machine.n_cpus)
        on_gpu = graph.can_gpu & bool(machine.n_gpus)
        cpu[on_cpu] = ucpu[inverse[on_cpu]]
        gpu[on_gpu] = ugpu[inverse[on_gpu]]
        launch[on_gpu] = ulaunch[inverse[on_gpu]]
    nowhere = np.flatnonzero(~(np.isfinite(cpu) | np.isfinite(gpu)))
    if len(nowhere):
        t = int(nowhere[0])
        where = "/".join(k for k, ok in (("cpu", graph.can_cpu[t]), ("gpu", graph.can_gpu[t]))
                         if ok) or "none"
        raise ScheduleError(
            f"task {graph.task_labels[t]} (kind {graph.kind(t)}, implementations: {where}) has "
            f"no implementation on any available PU ({machine.n_cpus} CPU workers, "
            f"{machine.n_gpus} GPUs)")
    return cpu, gpu, launch


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of a 2-D int array and each row's index among them.

    ``np.unique(axis=0)`` sorts the rows as opaque bytes, several times
    slower than a lexsort of the columns for a graph's ~10^4 task rows.
    """
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    new = np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)]
    inverse = np.empty(len(rows), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return ordered[new], inverse


@dataclass(frozen=True)
class PlanStructure:
    """The part of a plan that depends on the graph alone (not on durations):
    partition task lists and order, inputs / outputs, readiness bundles.
    Runs whose durations differ (another GPU count on a machine whose host
    threads share cores) share it (see :func:`build_plan`)."""

    graph: TaskGraph
    tasks: list[list[int]]
    order: np.ndarray
    ptr: np.ndarray
    inputs: list[list[tuple[int, int]]]
    outputs: list[list[int]]
    input_bytes: np.ndarray
    boundary: list[list[tuple[int, int]]]
    n_ext: list[int]
    group_waits: list[int]
    group_members: list[list[int]]
    write_mask: list[int]


def plan_structure(graph: TaskGraph) -> PlanStructure:
    """The duration-independent part of ``graph``'s plan."""
    order, ptr = _partition_order(graph)
    inputs, outputs, input_bytes = _partition_io(graph, order, ptr)
    boundary, n_ext, waits, members = _wait_groups(graph, order, ptr)
    return PlanStructure(graph, [list(p.tasks) for p in graph.partitions], order, ptr, inputs,
                         outputs, input_bytes, boundary, n_ext, waits, members,
                         [(1 << HOST) if s else 0 for s in graph.data_scalar.tolist()])


def build_plan(graph: TaskGraph, machine: Machine, costs,
               structure: PlanStructure | None = None) -> GraphPlan:
    """The plan of ``graph`` on ``machine`` with ``costs``; ``structure``: the
    graph's :func:`plan_structure`, when already built (shared, not copied)."""
    st = structure if structure is not None else plan_structure(graph)
    if st.graph is not graph:
        raise ValueError("plan structure of another graph")
    cpu, gpu, launch = task_durations(graph, machine, costs)
    tasks = st.tasks
    ends, offset, offset_end = {}, {}, {}
    for kind, dur in (("cpu", cpu), ("gpu", gpu)):
        ends[kind], offset[kind], offset_end[kind] = _partition_sums(dur, st.order, st.ptr)
    part_s = {k: np.array([e[-1] if e else 0.0 for e in v]) for k, v in ends.items()}
    mixed = np.flatnonzero(~(np.isfinite(part_s["cpu"]) | np.isfinite(part_s["gpu"])))
    if len(mixed):
        p = int(mixed[0])
        raise ScheduleError(
            f"partition {graph.partitions[p].label} mixes CPU-only and GPU-only tasks "
            f"({graph.task_labels[tasks[p][0]]}, ...): no PU can run it whole")
    fastest = np.minimum(cpu, gpu)
    return GraphPlan(graph, {"cpu": cpu, "gpu": gpu}, launch, tasks, ends, part_s, st.inputs,
                     st.outputs, st.boundary, st.n_ext, st.input_bytes, offset, offset_end,
                     critical_path_s(graph, fastest),
                     area_bound_s(cpu, gpu, machine.n_cpus, machine.n_gpus), st.group_waits,
                     st.group_members, st.write_mask)


def _partition_order(graph: TaskGraph) -> tuple[np.ndarray, np.ndarray]:
    """Task ids grouped by partition in submission order, and (n_parts+1,) offsets."""
    order = np.argsort(graph.partition, kind="stable")
    counts = np.bincount(graph.partition, minlength=graph.n_partitions)
    ptr = np.zeros(graph.n_partitions + 1, dtype=np.int64)
    ptr[1:] = np.cumsum(counts)
    return order, ptr


def _partition_sums(dur: np.ndarray, order: np.ndarray, ptr: np.ndarray):
    """Cumulative task end offsets per partition: the same sequential sums as
    ``np.cumsum`` of each partition (so the engine's timeouts and the task
    records agree to the last bit), computed for all partitions of one length
    at once as the rows of a 2-D cumsum."""
    n_parts = len(ptr) - 1
    lengths = np.diff(ptr)
    ends: list[list[float]] = [[] for _ in range(n_parts)]
    off, off_end = np.zeros(len(dur)), np.zeros(len(dur))
    for length in np.unique(lengths[lengths > 0]).tolist():
        parts = np.flatnonzero(lengths == length)
        ids = order[ptr[parts][:, None] + np.arange(length)]
        sums = np.cumsum(dur[ids], axis=1)
        off_end[ids] = sums
        off[ids[:, 1:]] = sums[:, :-1]
        for p, row in zip(parts.tolist(), sums.tolist(), strict=True):
            ends[p] = row
    return ends, off, off_end


def _partition_io(graph: TaskGraph, order: np.ndarray, ptr: np.ndarray):
    """Data each partition reads before writing it (must be valid where it
    runs: its inputs, in order of first access, with the first reading task;
    host-resident scalars excepted, see GraphPlan) and data it writes
    (invalidated elsewhere, in order of first write).  ``order``, ``ptr``:
    :func:`_partition_order`."""
    in_ptr, in_data, in_task, out_ptr, out_data, input_bytes = partition_io(
        order, ptr, _int64(graph.acc_ptr), _int64(graph.acc_data), graph.acc_mode,
        np.asarray(graph.data_scalar, dtype=bool), _int64(graph.data_nbytes))
    inputs = _split(in_ptr, list(zip(in_data.tolist(), in_task.tolist(), strict=True)))
    return inputs, _split(out_ptr, out_data.tolist()), input_bytes


def _int64(a: np.ndarray) -> np.ndarray:
    """``a`` as int64 (no copy when it already is): one compiled signature."""
    return np.asarray(a, dtype=np.int64)


def _split(ptr: np.ndarray, values: list) -> list[list]:
    """values as len(ptr) - 1 lists, list i being ``values[ptr[i]:ptr[i+1]]``."""
    bounds = ptr.tolist()
    return [values[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def _wait_groups(graph: TaskGraph, order: np.ndarray, ptr: np.ndarray):
    """Which producer tasks each partition waits on, bundled (see GraphPlan).
    ``order``, ``ptr``: :func:`_partition_order`.

    Returns boundary, n_ext, group_waits, group_members.
    """
    n_parts, part = graph.n_partitions, graph.partition
    # The last producer task of each (consumer, producer partition) pair, by producer.
    producer, consumer = last_producers(order, ptr, part, _int64(graph.pred_ptr),
                                        _int64(graph.pred))
    if not len(producer):
        return [[] for _ in range(n_parts)], [0] * n_parts, [], []
    # Producers with the same consumers form one bundle.
    heads = np.flatnonzero(np.r_[True, producer[1:] != producer[:-1]])
    notify, firsts = bundles(consumer, heads)
    waits = np.bincount(notify, minlength=len(firsts)).tolist()
    bounds = np.r_[heads, len(producer)]
    cons = consumer.tolist()
    members = [cons[i:j] for i, j in zip(bounds[firsts].tolist(), bounds[firsts + 1].tolist(),
                                         strict=True)]
    first = np.zeros(len(heads), dtype=bool)
    first[firsts] = True
    n_ext = np.bincount(consumer[np.repeat(first, np.diff(bounds))], minlength=n_parts).tolist()
    # (position in its partition, bundle) per producer, in order within each
    # partition: the producers ascend, and so do their positions in a partition.
    prods = producer[heads]
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    owner = part[prods]
    by = np.argsort(owner, kind="stable")
    at = rank[prods[by]] - ptr[owner[by]]
    pairs = list(zip(at.tolist(), notify[by].tolist(), strict=True))
    return _split(np.searchsorted(owner[by], np.arange(n_parts + 1)), pairs), n_ext, waits, members
