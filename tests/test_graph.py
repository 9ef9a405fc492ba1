"""Step task graphs from trace-shaped workloads (§4.3, §5.1)."""

from __future__ import annotations

from collections import Counter

import numpy as np
from test_runtime_helpers import TableCosts

from simsched.policies.greedy import GreedyPolicy
from simsched.runtime.engine import Engine
from simsched.runtime.machine import Machine
from simsched.workload.graph import step_graph
from simsched.workload.synthetic import synthetic_trace

KINDS = ["fem_rotations", "fem_internal_forces", "build_rhs", "fem_stiffness_product",
         "contact_forces", "contact_stiffness_product", "cg_vector_ops", "cg_dot", "state_update",
         "spring_forces", "spring_stiffness_product"]


def small_trace(iterations=3):
    # objects 0-1 collide; object 2 is isolated; every group runs `iterations`.
    t = synthetic_trace(3, 100, [(0, 1)], iterations)
    t.arrays["group_iterations"][:] = iterations
    return t


def test_kernel_calls_follow_the_design_table():
    k = 3
    g = step_graph(small_trace(k), 0)
    calls = Counter((g.kind(t), g.task_labels[t].split(".")[0]) for t in range(g.n_tasks))
    for o in ("obj0", "obj1", "obj2"):
        assert calls[("fem_stiffness_product", o)] == k + 1
        assert calls[("cg_vector_ops", o)] == k
        assert calls[("cg_dot", o)] == 2 * k + 1
        assert calls[("fem_rotations", o)] == calls[("state_update", o)] == 1
    assert calls[("contact_stiffness_product", "pair0-1")] == k + 1
    assert calls[("contact_forces", "pair0-1")] == 1


def test_partitions_are_cut_at_group_reductions_only():
    k = 3
    g = step_graph(small_trace(k), 0)
    per_obj = Counter(p.obj for p in g.partitions)
    assert per_obj == {0: 2 * k + 2, 1: 2 * k + 2, 2: 1}  # isolated: the whole step
    # Pair tasks go to the partition of the lower-numbered object.
    for t in range(g.n_tasks):
        if g.task_labels[t].startswith("pair0-1"):
            assert g.partitions[g.partition[t]].obj == 0


def test_colliding_partitions_wait_for_every_member_partial():
    g = step_graph(small_trace(2), 0)
    labels = {p.label: p.id for p in g.partitions}
    first = g.partitions[labels["obj1.cg1a"]].tasks[0]
    waited = {g.partitions[g.partition[q]].label for q in g.preds(first)}
    assert {"obj0.setup", "obj1.setup"} <= waited


def test_data_sizes_follow_the_trace():
    g = step_graph(small_trace(1), 0)
    size = dict(zip(g.data_names, g.data_nbytes.tolist(), strict=True))
    # Stored as the GPU implementation holds them: 4 bytes a value (float32 / int32).
    assert size["obj2.state"] == 2 * 100 * 3 * 4
    assert size["obj2.r"] == 100 * 3 * 4
    assert size["obj0.stiffness"] == 500 * 9 * 4
    assert size["pair0-1.contacts"] == 50 * 6 * 4
    assert size["obj0.dot_rr"] == 4


def test_reduction_partials_are_the_only_host_resident_scalars():
    g = step_graph(small_trace(1), 0)
    scalars = {n for n, s in zip(g.data_names, g.data_scalar.tolist(), strict=True) if s}
    assert scalars == {"obj0.dot_rr", "obj1.dot_rr", "obj2.dot_rr", "obj0.dot_pq",
                       "obj1.dot_pq", "obj2.dot_pq", "pair0-1.dot_pq"}
    assert g.data(g.data_names.index("pair0-1.dot_pq")).scalar
    # The plan never lists a scalar as a partition input (no copy can be asked).
    from simsched.runtime.plan import build_plan

    plan = build_plan(g, Machine("m", 1, 0), TableCosts(dict.fromkeys(KINDS, 1e-6)))
    inputs = {g.data_names[d] for ins in plan.inputs for d, _ in ins}
    assert not inputs & scalars and "obj0.r" in inputs


def test_contact_lists_are_the_only_fresh_data():
    # Collision detection rewrites them before every step; everything else the
    # integration itself produces or carries over.
    g = step_graph(small_trace(1), 0)
    fresh = {n for n, f in zip(g.data_names, g.data_fresh.tolist(), strict=True) if f}
    assert fresh == {"pair0-1.contacts"}
    assert g.data(g.data_names.index("pair0-1.contacts")).fresh


def test_graph_runs_on_one_cpu_in_total_work_time():
    g = step_graph(small_trace(2), 0)
    costs = TableCosts(dict.fromkeys(KINDS, 1e-6))
    res = Engine(Machine("m", 1, 0), GreedyPolicy(), costs, np.random.default_rng(0)) \
        .run_iteration(g)
    assert np.isclose(res.makespan_s, g.size.sum() * 1e-6, rtol=1e-12)  # never idle
    assert res.n_transfers == 0


def test_structure_key_changes_with_the_contact_set():
    a = step_graph(synthetic_trace(3, 10, [(0, 1)], 2), 0)
    b = step_graph(synthetic_trace(3, 10, [(1, 2)], 2), 0)
    c = step_graph(synthetic_trace(3, 10, [(0, 1)], 5), 0)
    assert a.structure_key() != b.structure_key()
    assert a.structure_key() == c.structure_key()  # iteration counts are not structure
