"""Tasks, data items and the task graph of one simulation step (paper §4.3, §5.1).

A task is a kernel kind plus a *signature*: the data items it touches, each
with an access mode.  Dependencies are never written by hand: like Kaapi, the
graph infers them from the access modes in submission order

* read after write  (true dependency: the reader needs the value),
* write after read  (anti dependency: the writer must not clobber a value a
  submitted reader still needs — we do not rename data),
* write after write (output dependency: the last writer defines the value).

Tasks are grouped into *partitions*, the unit the scheduler maps and steals.
A partition's tasks run back to back on one processing unit, in submission
order; a partition is ready when every task it depends on outside itself has
finished (§5.2: "all its read mode arguments are already produced").

The graph stores its tables as numpy arrays (CSR for accesses and
predecessors) so that an engine can walk thousands of tasks without creating a
Python object per task; :meth:`TaskGraph.task` materialises one on demand.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from simsched.errors import ScheduleError

#: Where a kernel kind can run.  Every kind of the design table has both a
#: numpy (CPU) and a CUDA-style (GPU) implementation in the paper's SOFA code;
#: a graph may narrow that per task (e.g. a CPU-only kernel), §4.3.
CPU = "cpu"
GPU = "gpu"
BOTH = frozenset({CPU, GPU})


class Access(enum.Enum):
    """Access mode of one task argument (Fig. 2 signature)."""

    READ = "r"
    WRITE = "w"
    READWRITE = "rw"

    @property
    def reads(self) -> bool:
        return self is not Access.WRITE

    @property
    def writes(self) -> bool:
        return self is not Access.READ


_MODE_CODE = {Access.READ: 1, Access.WRITE: 2, Access.READWRITE: 3}
_CODE_MODE = {v: k for k, v in _MODE_CODE.items()}


@dataclass(frozen=True)
class DataItem:
    """One datum the coherence layer tracks.

    name: stable across steps (e.g. ``"obj3.state"``) so that validity persists
        from one iteration to the next.
    nbytes: size in bytes (float64 vectors: particles x 3 x 8 per vector).
    initial: True if the datum exists before the step starts (object state,
        mesh); False for temporaries that some task must write before any read.
    scalar: True for a host-resident scalar (the CG's partial dot products):
        a GPU task that writes it returns it to the host by a readback already
        counted in the task's duration, so it is valid on the host (and on the
        writer's node) when the task ends; readers on a GPU get it as a kernel
        argument and readers on a CPU from host memory.  It never causes a
        copy (docs/runtime.md, "Coherence").
    fresh: True for a datum produced anew before every step outside the graph
        (the contact lists collision detection writes to host memory): at the
        start of each iteration it is valid on the host only, whatever copies
        earlier iterations left.
    """

    name: str
    nbytes: int
    initial: bool = True
    scalar: bool = False
    fresh: bool = False


@dataclass(frozen=True)
class Task:
    """One task as a reader sees it; built on demand from the graph arrays.

    size is the kernel's loop count (elements, springs, particles, contacts).
    accesses: ((data index, Access), ...) in signature order.
    """

    id: int
    kind: str
    size: int
    accesses: tuple[tuple[int, Access], ...]
    partition: int
    targets: frozenset[str]
    label: str
    work: tuple[int, int, int] | None = None  # (flops, bytes_read, bytes_written) per call


@dataclass(frozen=True, slots=True)
class Partition:
    """A group of tasks mapped and stolen as one (§5.1).

    Slotted: a full-size trace's graphs hold ~10^6 partitions, and without a
    per-instance dict each is built faster and costs the garbage collector
    one object instead of two.

    obj: the physical object the partition belongs to (the §5.1 partition key;
        stable across steps).  phase: position of this piece in the object's
        step, the graph being cut at the solver group's global reductions.
    tasks: task ids in submission (= execution) order.
    """

    id: int
    obj: int
    phase: int
    label: str
    tasks: tuple[int, ...]
    group: int = -1


@dataclass
class TaskGraph:
    """The task graph of one step, as flat arrays.

    Shapes (n = tasks, m = accesses, e = dependency edges, k = data items):
    kind_code (n,) int into ``kinds``; size (n,) int64; partition (n,) int32;
    can_cpu / can_gpu (n,) bool; work (n, 3) int64 or None;
    acc_ptr (n+1,), acc_data (m,), acc_mode (m,) codes 1=r 2=w 3=rw;
    pred_ptr (n+1,), pred (e,) task ids, every pred < its task (submission order);
    data_nbytes (k,), data_initial (k,) bool; data_names, task_labels lists;
    data_scalar (k,) bool: host-resident scalars (see :class:`DataItem`; None
    given = no scalars); data_fresh (k,) bool: data rewritten on the host before
    every step (None given = none).
    """

    kinds: list[str]
    kind_code: np.ndarray
    size: np.ndarray
    partition: np.ndarray
    can_cpu: np.ndarray
    can_gpu: np.ndarray
    acc_ptr: np.ndarray
    acc_data: np.ndarray
    acc_mode: np.ndarray
    pred_ptr: np.ndarray
    pred: np.ndarray
    data_names: list[str]
    data_nbytes: np.ndarray
    data_initial: np.ndarray
    task_labels: list[str]
    partitions: list[Partition]
    work: np.ndarray | None = None
    #: Anything the builder wants to keep (step index, pairs, groups, ...).
    meta: dict = field(default_factory=dict)
    data_scalar: np.ndarray | None = None
    data_fresh: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Graphs built before scalars existed have none: every datum is an array.
        if self.data_scalar is None:
            self.data_scalar = np.zeros(len(self.data_names), dtype=bool)
        if self.data_fresh is None:
            self.data_fresh = np.zeros(len(self.data_names), dtype=bool)

    @property
    def n_tasks(self) -> int:
        return len(self.kind_code)

    @property
    def n_partitions(self) -> int:
        return len(self.partitions)

    @property
    def n_data(self) -> int:
        return len(self.data_names)

    def kind(self, t: int) -> str:
        return self.kinds[self.kind_code[t]]

    def accesses(self, t: int) -> list[tuple[int, Access]]:
        a, b = self.acc_ptr[t], self.acc_ptr[t + 1]
        pairs = zip(self.acc_data[a:b], self.acc_mode[a:b], strict=True)
        return [(int(d), _CODE_MODE[int(m)]) for d, m in pairs]

    def preds(self, t: int) -> np.ndarray:
        return self.pred[self.pred_ptr[t] : self.pred_ptr[t + 1]]

    def data(self, d: int) -> DataItem:
        return DataItem(self.data_names[d], int(self.data_nbytes[d]), bool(self.data_initial[d]),
                        bool(self.data_scalar[d]), bool(self.data_fresh[d]))

    def task(self, t: int) -> Task:
        targets = frozenset(x for x, ok in ((CPU, self.can_cpu[t]), (GPU, self.can_gpu[t])) if ok)
        w = None if self.work is None else tuple(int(v) for v in self.work[t])
        return Task(t, self.kind(t), int(self.size[t]), tuple(self.accesses(t)),
                    int(self.partition[t]), targets, self.task_labels[t], w)

    def tasks(self) -> Iterable[Task]:
        return (self.task(t) for t in range(self.n_tasks))

    def edges(self) -> np.ndarray:
        """Dependency edges as an (e, 2) int array of (pred, succ) task ids."""
        succ = np.repeat(np.arange(self.n_tasks), np.diff(self.pred_ptr))
        return np.stack([self.pred, succ], axis=1)

    def structure_key(self) -> tuple:
        """What a policy must repartition on: the partitions' objects and the
        object pairs that interact (the contact set), §5.
        """
        return self.meta.get("structure_key", (tuple(p.obj for p in self.partitions),))


class GraphBuilder:
    """Submit data items and tasks in program order; :meth:`build` infers the
    dependencies from the access modes and checks the graph can finish.
    """

    def __init__(self) -> None:
        self._data_index: dict[str, int] = {}
        self._data: list[DataItem] = []
        self._parts: list[tuple[int, int, str, int]] = []  # obj, phase, label, group
        self._part_tasks: list[list[int]] = []
        self._kinds: dict[str, int] = {}
        self._kind_code: list[int] = []
        self._size: list[int] = []
        self._part_of: list[int] = []
        self._cpu: list[bool] = []
        self._gpu: list[bool] = []
        self._acc_data: list[int] = []
        self._acc_mode: list[int] = []
        self._acc_ptr: list[int] = [0]
        self._labels: list[str] = []
        self._work: list[tuple[int, int, int]] = []
        self.meta: dict = {}

    def data(self, name: str, nbytes: int, initial: bool = True, scalar: bool = False,
             fresh: bool = False) -> int:
        """Declare (or look up) a data item; returns its index.

        scalar: a host-resident scalar (a reduction partial, see :class:`DataItem`).
        fresh: rewritten on the host before every step (see :class:`DataItem`).
        """
        d = self._data_index.get(name)
        if d is not None:
            if self._data[d].scalar != bool(scalar):
                raise ScheduleError(f"data {name}: declared both as a scalar and as an array")
            return d
        if nbytes < 0:
            raise ScheduleError(f"data {name}: negative size {nbytes} bytes")
        self._data_index[name] = len(self._data)
        self._data.append(DataItem(name, int(nbytes), bool(initial), bool(scalar),
                                   bool(fresh)))
        return len(self._data) - 1

    def partition(self, obj: int, phase: int = 0, label: str | None = None, group: int = -1) -> int:
        """Open a new partition of object ``obj``; returns its index."""
        self._parts.append((int(obj), int(phase), label or f"obj{obj}.p{phase}", int(group)))
        self._part_tasks.append([])
        return len(self._parts) - 1

    def task(
        self,
        kind: str,
        size: int,
        accesses: Sequence[tuple[int, Access]],
        partition: int,
        label: str | None = None,
        targets: frozenset[str] = BOTH,
        work: tuple[int, int, int] | None = None,
    ) -> int:
        """Submit one task; returns its id (= submission rank)."""
        t = len(self._kind_code)
        if not 0 <= partition < len(self._parts):
            raise ScheduleError(f"task {label or kind}: unknown partition {partition}")
        self._kind_code.append(self._kinds.setdefault(kind, len(self._kinds)))
        self._size.append(int(size))
        self._part_of.append(partition)
        self._part_tasks[partition].append(t)
        self._cpu.append(CPU in targets)
        self._gpu.append(GPU in targets)
        self._acc_data.extend([d for d, _ in accesses])
        self._acc_mode.extend([_MODE_CODE[mode] for _, mode in accesses])
        self._acc_ptr.append(len(self._acc_data))
        self._labels.append(label or f"{kind}#{t}")
        self._work.append(work if work is not None else (0, 0, 0))
        return t

    def task_codes(self, kind: str, size: int, data: list[int], modes: list[int],
                   partition: int, label: str, work: tuple[int, int, int] | None = None) -> None:
        """:meth:`task` for builders that submit thousands of tasks: accesses
        as parallel lists of data indices and mode codes (1 r, 2 w, 3 rw),
        runnable everywhere; the caller guarantees valid indices.
        """
        self._kind_code.append(self._kinds.setdefault(kind, len(self._kinds)))
        self._size.append(size)
        self._part_of.append(partition)
        self._part_tasks[partition].append(len(self._labels))
        self._cpu.append(True)
        self._gpu.append(True)
        self._acc_data.extend(data)
        self._acc_mode.extend(modes)
        self._acc_ptr.append(len(self._acc_data))
        self._labels.append(label)
        self._work.append(work if work is not None else (0, 0, 0))

    @property
    def n_tasks(self) -> int:
        return len(self._kind_code)

    @property
    def n_partitions(self) -> int:
        return len(self._parts)

    def repeat(self, tasks: range, parts: range, relabel: Callable[[str], str],
               relabel_part: Callable[[str], str], phase_shift: int) -> None:
        """Submit the tasks ``tasks`` again, in order: same kinds, sizes,
        targets, work and accesses, labels ``relabel(label)``.  A task of one
        of the partitions ``parts`` goes to that partition's copy (opened
        here, in order, labelled ``relabel_part(label)``, its phase plus
        ``phase_shift``), any other task to its original's partition.

        For a builder whose step repeats a block of tasks over the same data
        (the CG iterations): copying the tables costs a slice per column,
        where submitting costs a call per task and a lookup per access.
        """
        lo, hi = tasks.start, tasks.stop
        if tasks.step != 1 or not 0 <= lo <= hi <= self.n_tasks:
            raise ScheduleError(f"repeat: {tasks} is not a block of submitted tasks")
        if parts.step != 1 or not 0 <= parts.start <= parts.stop <= self.n_partitions:
            raise ScheduleError(f"repeat: {parts} is not a block of open partitions")
        shift = self.n_partitions - parts.start
        for obj, phase, lab, group in self._parts[parts.start:parts.stop]:
            self.partition(obj, phase + phase_shift, relabel_part(lab), group)
        first = self.n_tasks
        new_part = [p + shift if p in parts else p for p in self._part_of[lo:hi]]
        for i, p in enumerate(new_part):
            self._part_tasks[p].append(first + i)
        self._part_of.extend(new_part)
        for col in (self._kind_code, self._size, self._cpu, self._gpu, self._work):
            col.extend(col[lo:hi])
        self._labels.extend([relabel(lab) for lab in self._labels[lo:hi]])
        a, b = self._acc_ptr[lo], self._acc_ptr[hi]
        end = len(self._acc_data) - a
        self._acc_ptr.extend([x + end for x in self._acc_ptr[lo + 1:hi + 1]])
        self._acc_data.extend(self._acc_data[a:b])
        self._acc_mode.extend(self._acc_mode[a:b])

    def build(self) -> TaskGraph:
        """Infer dependencies (submission order) and validate; see module doc."""
        n = len(self._kind_code)
        pred_ptr, pred, missing = _infer_dependencies(
            n, self._acc_ptr, self._acc_data, self._acc_mode, [d.initial for d in self._data])
        if missing is not None:
            t, d = missing
            raise ScheduleError(
                f"task {self._labels[t]} reads data {self._data[d].name} that no earlier task "
                "writes and that has no initial copy: the graph cannot finish")
        both = zip(self._parts, self._part_tasks, strict=True)
        parts = [Partition(i, o, ph, lab, tuple(ts), g)
                 for i, ((o, ph, lab, g), ts) in enumerate(both)]
        graph = TaskGraph(
            kinds=list(self._kinds), kind_code=np.asarray(self._kind_code, dtype=np.int32),
            size=np.asarray(self._size, dtype=np.int64),
            partition=np.asarray(self._part_of, dtype=np.int32),
            can_cpu=np.asarray(self._cpu, dtype=bool), can_gpu=np.asarray(self._gpu, dtype=bool),
            acc_ptr=np.asarray(self._acc_ptr, dtype=np.int64),
            acc_data=np.asarray(self._acc_data, dtype=np.int64),
            acc_mode=np.asarray(self._acc_mode, dtype=np.int8),
            pred_ptr=pred_ptr, pred=pred,
            data_names=[d.name for d in self._data],
            data_nbytes=np.asarray([d.nbytes for d in self._data], dtype=np.int64),
            data_initial=np.asarray([d.initial for d in self._data], dtype=bool),
            data_scalar=np.asarray([d.scalar for d in self._data], dtype=bool),
            data_fresh=np.asarray([d.fresh for d in self._data], dtype=bool),
            task_labels=list(self._labels), partitions=parts,
            work=np.asarray(self._work, dtype=np.int64).reshape(n, 3), meta=dict(self.meta))
        _check_partitions(graph)
        return graph


def _infer_dependencies(n, acc_ptr, acc_data, acc_mode, initial):
    """Kaapi-style data flow: per datum, its last writer and the readers since.

    Vectorised over all accesses: a task depends on the previous writer of
    every datum it touches (read after write, write after write), and a
    writer on every task that only read the datum since that writer (write
    after read).  Several accesses of one task to one datum act as one whose
    mode is their union (the task sees the state before it runs).

    Returns (pred_ptr (n+1,), pred (e,), None) with each task's predecessors
    sorted, or (None, None, (task, data)) for the first read of a datum that
    nobody wrote before and that has no initial copy.
    """
    acc_ptr = np.asarray(acc_ptr, dtype=np.int64)
    data = np.asarray(acc_data, dtype=np.int64)
    mode = np.asarray(acc_mode, dtype=np.int64)
    initial = np.asarray(initial, dtype=bool)
    task = np.repeat(np.arange(n, dtype=np.int64), np.diff(acc_ptr))
    if not len(data):
        return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64), None
    first_write = np.full(len(initial), n, dtype=np.int64)
    writes = (mode & 2) != 0
    np.minimum.at(first_write, data[writes], task[writes])
    bad = np.flatnonzero((mode & 1 != 0) & ~initial[data] & (first_write[data] >= task))
    if len(bad):
        return None, None, (int(task[bad[0]]), int(data[bad[0]]))
    # One entry per (datum, task) in that order, modes OR-ed: a sort of packed keys.
    key = np.sort((data * n + task) * 4 + mode)
    dt = key >> 2
    head = np.flatnonzero(np.r_[True, dt[1:] != dt[:-1]])
    dt, m = dt[head], np.bitwise_or.reduceat(key & 3, head)
    d, t = dt // n, dt % n
    idx = np.arange(len(d))
    seg = np.flatnonzero(np.r_[True, d[1:] != d[:-1]])
    seg_len = np.diff(np.r_[seg, len(d)])
    seg_start, seg_end = np.repeat(seg, seg_len), np.repeat(seg + seg_len, seg_len)
    is_w = (m & 2) != 0
    # Last write strictly before each entry, within its datum.
    last_w = np.maximum.accumulate(np.where(is_w, idx, -1))
    prev_w = np.r_[-1, last_w[:-1]]
    raw = prev_w >= seg_start
    # Next write strictly after each read-only entry, within its datum.
    next_w = np.minimum.accumulate(np.where(is_w, idx, len(d))[::-1])[::-1]
    next_w = np.r_[next_w[1:], len(d)]
    war = (m == 1) & (next_w < seg_end)
    src = np.concatenate([t[prev_w[raw]], t[war]])
    dst = np.concatenate([t[raw], t[next_w[war]]])
    edge = np.sort(dst * n + src)
    if len(edge):
        edge = edge[np.r_[True, edge[1:] != edge[:-1]]]
    succ, pred = edge // n, edge % n
    pred_ptr = np.zeros(n + 1, dtype=np.int64)
    pred_ptr[1:] = np.cumsum(np.bincount(succ, minlength=n))
    return pred_ptr, pred, None


def _check_partitions(graph: TaskGraph) -> None:
    """Refuse a graph whose partitions wait on each other in a cycle.

    A partition starts only when all its external predecessors are done, so
    partition A = [t1, t3], B = [t2] with t1 -> t2 -> t3 can never start.
    """
    edges = graph.edges()
    if len(edges) == 0:
        return
    pa, pb = graph.partition[edges[:, 0]], graph.partition[edges[:, 1]]
    cross = pa != pb
    src, dst = pa[cross].astype(np.int64), pb[cross].astype(np.int64)
    n = graph.n_partitions
    first = np.full(n, graph.n_tasks, dtype=np.int64)
    np.minimum.at(first, graph.partition.astype(np.int64), np.arange(graph.n_tasks))
    if np.all(first[src] < first[dst]):
        return  # ordering partitions by their first task is a topological order
    pair = np.unique(src * n + dst)
    src, dst = pair // n, pair % n
    indeg = np.bincount(dst, minlength=n)
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    ptr = np.searchsorted(src, np.arange(n + 1))
    stack = [p for p in range(n) if indeg[p] == 0]
    seen = 0
    while stack:
        p = stack.pop()
        seen += 1
        for q in dst[ptr[p] : ptr[p + 1]]:
            indeg[q] -= 1
            if indeg[q] == 0:
                stack.append(int(q))
    if seen < n:
        raise ScheduleError(_cycle_message(graph, _on_cycle(indeg > 0, src, dst)))


def _on_cycle(stuck: np.ndarray, src: np.ndarray, dst: np.ndarray) -> tuple[int, int]:
    """A (partition, predecessor partition) edge on a cycle among ``stuck`` ones.

    Every stuck partition has a stuck predecessor, so walking predecessors
    must revisit one: that one lies on a cycle.
    """
    pred_of = {int(b): int(a) for a, b in zip(src, dst, strict=True) if stuck[a] and stuck[b]}
    p, seen = int(np.flatnonzero(stuck)[0]), set()
    while p not in seen:
        seen.add(p)
        p = pred_of[p]
    return pred_of[p], p


def _cycle_message(graph: TaskGraph, edge: tuple[int, int]) -> str:
    """Name the task of ``edge[0]`` and the datum through which it waits on
    partition ``edge[1]``, which waits on it in turn.
    """
    part, other = edge
    for t in graph.partitions[part].tasks:
        for p in graph.preds(t):
            if graph.partition[p] == other:
                shared = {d for d, _ in graph.accesses(t)} & {d for d, _ in graph.accesses(int(p))}
                name = graph.data_names[min(shared)] if shared else "?"
                return (f"task {graph.task_labels[t]} of partition {graph.partitions[part].label} "
                        f"waits for data {name} from task {graph.task_labels[int(p)]} of partition "
                        f"{graph.partitions[other].label}, which waits on it in turn: the graph "
                        "cannot finish")
    return f"partition {graph.partitions[part].label} is in a dependency cycle"
