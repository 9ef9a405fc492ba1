"""A plan's structure is what its definitions say, compiled or not.

``reference_io`` and ``reference_waits`` restate the partition inputs and
outputs and the readiness bundles of ``GraphPlan`` one partition, task and
access at a time with sets and dicts: independent of the passes in
``simsched.runtime.plan_loops``, which must give the same lists (values and
Python types) on random graphs and on step graphs.
"""

from __future__ import annotations

import numpy as np
import pytest

from simsched.runtime import plan, plan_loops
from simsched.runtime.tasks import Partition, TaskGraph, _infer_dependencies
from simsched.workload.graph import step_graph
from simsched.workload.synthetic import synthetic_trace


def reference_io(g: TaskGraph):
    inputs, outputs, nbytes = [], [], []
    for p in g.partitions:
        seen, wrote, ins, outs = set(), set(), [], []
        for t in p.tasks:
            for d, acc in g.accesses(t):
                if d not in seen:
                    seen.add(d)
                    if acc.reads and not g.data_scalar[d]:
                        ins.append((d, t))
                if acc.writes and d not in wrote:
                    wrote.add(d)
                    outs.append(d)
        inputs.append(ins)
        outputs.append(outs)
        nbytes.append(sum(int(g.data_nbytes[d]) for d, _ in ins))
    return inputs, outputs, nbytes


def reference_waits(g: TaskGraph):
    part = g.partition.tolist()
    consumers: dict[int, list[int]] = {}  # producer -> waiting partitions, ascending
    for p in g.partitions:
        last: dict[int, int] = {}
        for t in p.tasks:
            for q in g.preds(t).tolist():
                if part[q] != p.id:
                    last[part[q]] = max(last.get(part[q], -1), q)
        for q in last.values():
            consumers.setdefault(q, []).append(p.id)
    bundle_of: dict[tuple, int] = {}
    boundary = [[] for _ in g.partitions]
    waits, members = [], []
    for q in sorted(consumers):
        key = tuple(consumers[q])
        if key not in bundle_of:
            bundle_of[key] = len(members)
            members.append(list(key))
            waits.append(0)
        b = bundle_of[key]
        waits[b] += 1
        boundary[part[q]].append((g.partitions[part[q]].tasks.index(q), b))
    n_ext = [sum(p.id in m for m in members) for p in g.partitions]
    return boundary, n_ext, waits, members


def random_graph(rng: np.random.Generator, n_tasks: int, n_parts: int, n_data: int) -> TaskGraph:
    """Tasks in random, interleaved partitions with random accesses (every
    datum initial, some host scalars); partitions may wait on each other in
    cycles, which the structure does not care about."""
    part = rng.integers(0, n_parts, n_tasks).astype(np.int32)
    counts = rng.integers(1, 5, n_tasks)
    acc_ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
    acc_data = rng.integers(0, n_data, acc_ptr[-1]).astype(np.int64)
    acc_mode = rng.integers(1, 4, acc_ptr[-1]).astype(np.int8)
    initial = np.ones(n_data, dtype=bool)
    pred_ptr, pred, _ = _infer_dependencies(n_tasks, acc_ptr, acc_data, acc_mode, initial)
    parts = [Partition(p, p, 0, f"p{p}", tuple(np.flatnonzero(part == p).tolist()))
             for p in range(n_parts)]
    return TaskGraph(
        kinds=["k"], kind_code=np.zeros(n_tasks, dtype=np.int32),
        size=np.ones(n_tasks, dtype=np.int64), partition=part,
        can_cpu=np.ones(n_tasks, bool), can_gpu=np.ones(n_tasks, bool), acc_ptr=acc_ptr,
        acc_data=acc_data, acc_mode=acc_mode, pred_ptr=pred_ptr, pred=pred,
        data_names=[f"d{d}" for d in range(n_data)],
        data_nbytes=rng.integers(0, 1000, n_data).astype(np.int64), data_initial=initial,
        task_labels=[f"t{t}" for t in range(n_tasks)], partitions=parts,
        data_scalar=rng.random(n_data) < 0.2)


def solver_step() -> TaskGraph:
    trace = synthetic_trace(6, 30, [(0, 5), (1, 5), (2, 5), (0, 1), (3, 4)], 3,
                            kinds=("fem", "springs"))
    return step_graph(trace, 0, None)


GRAPHS = [
    *(pytest.param(lambda a=shape, s=seed: random_graph(np.random.default_rng(s), *a),
                   id=f"random {shape}")
      for seed, shape in enumerate([(1, 1, 1), (30, 3, 5), (200, 12, 40), (400, 60, 15),
                                    (300, 300, 50)])),
    pytest.param(solver_step, id="step graph with solver groups"),
]


def assert_same(got, expected):
    """Equal, and of the same Python types all the way down (ints stay ints)."""
    assert got == expected

    def types(x):
        return [types(v) for v in x] if isinstance(x, (list, tuple)) else type(x)
    assert types(got) == types(expected)


@pytest.mark.parametrize("make", GRAPHS)
def test_structure_is_the_reference(make):
    g = make()
    st = plan.plan_structure(g)
    inputs, outputs, nbytes = reference_io(g)
    assert_same(st.inputs, inputs)
    assert_same(st.outputs, outputs)
    assert st.input_bytes.dtype == np.int64 and st.input_bytes.tolist() == nbytes
    boundary, n_ext, waits, members = reference_waits(g)
    assert_same(st.boundary, boundary)
    assert_same(st.n_ext, n_ext)
    assert_same(st.group_waits, waits)
    assert_same(st.group_members, members)


def test_step_graph_has_bundles_to_check():
    # The solver groups' reductions make shared bundles; without them the
    # comparison above would say little about the bundling.
    g = solver_step()
    waits = plan.plan_structure(g).group_waits
    assert max(waits) > 1 and len(waits) > 3


@pytest.mark.parametrize("make", GRAPHS)
def test_plain_loops_give_the_compiled_structure(make, monkeypatch):
    g = make()
    compiled = plan.plan_structure(g)
    for name in ("partition_io", "last_producers", "bundles"):
        f = getattr(plan_loops, name)
        monkeypatch.setattr(plan, name, getattr(f, "py_func", f))
    plain = plan.plan_structure(g)
    for field in ("inputs", "outputs", "boundary", "n_ext", "group_waits", "group_members"):
        assert_same(getattr(plain, field), getattr(compiled, field))
    assert plain.input_bytes.tolist() == compiled.input_bytes.tolist()


def test_bundles_tell_colliding_hashes_apart():
    # 2**31 - 1 is the hash modulus: [0] and [2**31 - 1] hash alike.
    consumer = np.array([0, 2**31 - 1, 0, 5, 6, 2**31 - 1, 5, 6], dtype=np.int64)
    heads = np.array([0, 1, 2, 3, 5, 6], dtype=np.int64)
    for f in (plan_loops.bundles, getattr(plan_loops.bundles, "py_func", plan_loops.bundles)):
        notify, firsts = f(consumer, heads)
        assert notify.tolist() == [0, 1, 0, 2, 1, 2]
        assert firsts.tolist() == [0, 1, 3]
