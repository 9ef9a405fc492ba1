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
    inputs, outputs, input_bytes = _partition_io(graph)
    boundary, n_ext, waits, members = _wait_groups(graph, graph.partition)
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


def _partition_io(graph: TaskGraph):
    """Data each partition reads before writing it (must be valid where it
    runs: its inputs, in order of first access, with the first reading task;
    host-resident scalars excepted, see GraphPlan) and data it writes
    (invalidated elsewhere, in order of first write)."""
    n_parts, n_data = graph.n_partitions, max(graph.n_data, 1)
    m = len(graph.acc_data)
    task = np.repeat(np.arange(graph.n_tasks, dtype=np.int64), np.diff(graph.acc_ptr))
    part = graph.partition[task].astype(np.int64)
    data, mode = graph.acc_data.astype(np.int64), graph.acc_mode.astype(np.int64)
    k = np.arange(m, dtype=np.int64)

    def first_per_pair(sel: np.ndarray) -> np.ndarray:
        """Access indices of the first access (among sel) of each (partition, datum)."""
        key = np.sort((part[sel] * n_data + data[sel]) * m + k[sel])
        pair = key // m
        first = key[np.r_[True, pair[1:] != pair[:-1]]] % m if len(key) else key
        return np.sort(part[first] * m + first) % m if len(first) else first

    ins = first_per_pair(np.ones(m, dtype=bool))
    ins = ins[((mode[ins] & 1) != 0) & ~graph.data_scalar[data[ins]]]
    outs = first_per_pair((mode & 2) != 0)
    inputs = _split(part[ins], list(zip(data[ins].tolist(), task[ins].tolist(), strict=True)),
                    n_parts)
    outputs = _split(part[outs], data[outs].tolist(), n_parts)
    nbytes = graph.data_nbytes[data[ins]]
    input_bytes = np.zeros(n_parts, dtype=np.int64)
    np.add.at(input_bytes, part[ins], nbytes)
    return inputs, outputs, input_bytes


def _split(keys: np.ndarray, values: list, n: int) -> list[list]:
    """values (sorted by keys in 0..n-1) as n lists."""
    ptr = np.searchsorted(keys, np.arange(n + 1)).tolist()
    return [values[ptr[i]:ptr[i + 1]] for i in range(n)]


#: Per-position multipliers of the consumer-set hash in :func:`_bundles`
#: (fixed odd 64-bit constants: the hash must not vary between runs).
_HASH_MUL = np.random.default_rng(20100901).integers(1, 2**62, size=4096, dtype=np.int64) | 1


def _bundles(consumer: np.ndarray, heads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bundle of each producer (segment ``heads[i]:heads[i+1]`` of ``consumer``)
    numbered in order of first appearance, and each bundle's first producer.

    Two producers share a bundle when their consumer sequences are equal.
    The sequences are compared by a 64-bit position-weighted hash plus their
    length, then checked element by element against their bundle's first
    sequence; a hash collision (never seen) falls back to exact tuples.
    """
    n_seg = len(heads)
    lengths = np.diff(np.r_[heads, len(consumer)])
    seg = np.repeat(np.arange(n_seg), lengths)
    within = np.arange(len(consumer)) - heads[seg]
    mul = _HASH_MUL[within % len(_HASH_MUL)] + within // len(_HASH_MUL)
    with np.errstate(over="ignore"):  # the sums wrap modulo 2**64
        h = np.add.reduceat((consumer + 1) * mul, heads) * 1_000_003 + lengths
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    notify = rank[inverse.reshape(-1)]
    firsts = np.sort(first)
    rep = heads[firsts[notify]]  # start of each producer's bundle's first sequence
    if np.array_equal(consumer, consumer[rep[seg] + within]):
        return notify, firsts
    cons, bounds = consumer.tolist(), np.r_[heads, len(consumer)].tolist()
    seen: dict[tuple, int] = {}
    exact = [seen.setdefault(tuple(cons[bounds[i]:bounds[i + 1]]), len(seen))
             for i in range(n_seg)]
    notify = np.asarray(exact, dtype=np.int64)
    return notify, np.unique(notify, return_index=True)[1]


def _wait_groups(graph: TaskGraph, part: np.ndarray):
    """Which producer tasks each partition waits on, bundled (see GraphPlan).

    Returns boundary, n_ext, group_waits, group_members.
    """
    n_parts, n = graph.n_partitions, max(graph.n_tasks, 1)
    succ = np.repeat(np.arange(graph.n_tasks, dtype=np.int64), np.diff(graph.pred_ptr))
    pred = graph.pred.astype(np.int64)
    py, px = part[succ].astype(np.int64), part[pred].astype(np.int64)
    cross = py != px
    # The last producer task of each (consumer, producer partition) pair.
    key = np.sort((py[cross] * n_parts + px[cross]) * n + pred[cross])
    pair = key // n
    last = np.r_[pair[1:] != pair[:-1], True] if len(key) else np.zeros(0, bool)
    consumer, producer = pair[last] // n_parts, key[last] % n
    # Producers with the same consumers form one bundle.
    by_producer = np.sort(producer * n_parts + consumer)
    producer, consumer = by_producer // n_parts, by_producer % n_parts
    if not len(producer):
        return [[] for _ in range(n_parts)], [0] * n_parts, [], []
    heads = np.flatnonzero(np.r_[True, producer[1:] != producer[:-1]])
    notify, firsts = _bundles(consumer, heads)
    waits = np.bincount(notify, minlength=len(firsts)).tolist()
    bounds = np.r_[heads, len(producer)]
    cons = consumer.tolist()
    members = [cons[i:j] for i, j in zip(bounds[firsts].tolist(), bounds[firsts + 1].tolist(),
                                         strict=True)]
    lengths = np.diff(bounds)
    in_first = np.repeat(np.isin(np.arange(len(heads)), firsts), lengths)
    n_ext = np.bincount(consumer[in_first], minlength=n_parts).tolist()
    pos = np.zeros(graph.n_tasks, dtype=np.int64)
    order = np.argsort(part, kind="stable")
    starts = np.searchsorted(part[order], part[order])
    pos[order] = np.arange(graph.n_tasks) - starts
    # (position in its partition, bundle) per producer, in order within each partition.
    prods = producer[heads]
    owner, at = part[prods].astype(np.int64), pos[prods]
    by = np.lexsort((notify, at, owner))
    boundary = _split(owner[by], list(zip(at[by].tolist(), notify[by].tolist(), strict=True)),
                      n_parts)
    return boundary, n_ext, waits, members
