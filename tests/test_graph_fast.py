"""The fast step-graph builder and the vectorised dependency inference give
exactly the graphs of the general, one-access-at-a-time path.

``ReferenceStepBuilder`` is the step graph written against the general
``GraphBuilder.task`` API (Access modes, one call per task); ``loop_dependencies``
is the per-access last-writer/readers bookkeeping of Kaapi's data flow.  Both
are kept here as independent references.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simsched.errors import ScheduleError
from simsched.runtime.tasks import Access, GraphBuilder, TaskGraph, _infer_dependencies
from simsched.workload.graph import step_graph, step_graphs
from simsched.workload.graph_cache import GraphCache
from simsched.workload.synthetic import synthetic_trace

R, W, RW = Access.READ, Access.WRITE, Access.READWRITE
F64 = 4  # bytes per stored value (float32 / int32), as simsched.workload.graph.WORD


class ReferenceStepBuilder:
    def __init__(self, trace, step: int) -> None:
        a = trace.arrays
        self.kinds = list(trace.meta["kernel_kinds"])
        self.obj_kind = [("fem", "springs")[int(k)] for k in a["object_kind"]]
        self.particles = a["object_particles"].tolist()
        self.elements = a["object_elements"].tolist()
        self.springs = a["object_springs"].tolist()
        sel = a["pair_step"] == step
        self.pairs = list(zip(a["pair_a"][sel].tolist(), a["pair_b"][sel].tolist(), strict=True))
        self.contacts = dict(zip(self.pairs, a["pair_contacts"][sel].tolist(), strict=True))
        self.groups = self._groups(a, step)
        self.kernels = self._kernels(a, step)
        self.step = step
        self.b = GraphBuilder()

    @staticmethod
    def _groups(a, step):
        rows = np.flatnonzero(a["group_step"] == step)
        groups = []
        for r in rows:
            members = sorted(a["member_object"][a["member_group"] == r].tolist())
            groups.append((int(r), members, int(a["group_iterations"][r])))
        return groups

    def _kernels(self, a, step):
        """(kind, owner) -> (size, (flops, bytes_read, bytes_written)); owner is
        an object id or an (a, b) pair."""
        sel = np.flatnonzero(a["kernel_step"] == step)
        out = {}
        cols = [a[f"kernel_{c}"][sel].tolist() for c in
                ("kind", "object", "pair_a", "pair_b", "size", "flops", "bytes_read",
                 "bytes_written")]
        for kind, obj, pa, pb, size, fl, br, bw in zip(*cols, strict=True):
            owner = obj if obj >= 0 else (pa, pb)
            out[(self.kinds[kind], owner)] = (size, (fl, br, bw))
        return out

    # -- data ---------------------------------------------------------------
    def vec(self, o: int, name: str, initial: bool = False) -> int:
        return self.b.data(f"obj{o}.{name}", self.particles[o] * 3 * F64, initial)

    def scalar(self, owner: str, name: str) -> int:
        return self.b.data(f"{owner}.{name}", F64, initial=False, scalar=True)

    def task(self, kind: str, owner, accesses, part: int, label: str) -> None:
        size, work = self.kernels.get((kind, owner), (self._default_size(kind, owner), None))
        self.b.task(kind, size, accesses, part, label=label, work=work)

    def _default_size(self, kind: str, owner) -> int:
        if isinstance(owner, tuple):
            return self.contacts.get(owner, 0)
        if kind.startswith("fem"):
            return self.elements[owner]
        if kind.startswith("spring"):
            return self.springs[owner]
        return self.particles[owner]

    # -- graph --------------------------------------------------------------
    def build(self) -> TaskGraph:
        owned: dict[int, list[tuple[int, int]]] = {}
        for pa, pb in self.pairs:
            owned.setdefault(pa, []).append((pa, pb))
        for g, members, iters in self.groups:
            self._group(g, members, iters, owned)
        self.b.meta.update(step=self.step, pairs=tuple(self.pairs),
                           structure_key=(len(self.particles), tuple(self.pairs)))
        return self.b.build()

    def _group(self, g: int, members: list[int], iters: int, owned) -> None:
        split = len(members) > 1
        gpairs = [p for p in self.pairs if p[0] in members]
        phase = {o: -1 for o in members}
        current: dict[int, int] = {}

        def part(o: int, name: str) -> int:
            if split or o not in current:
                phase[o] += 1
                lab = f"obj{o}.{name}" if split else f"obj{o}"
                current[o] = self.b.partition(o, phase[o], lab, g)
            return current[o]

        rr = [self.scalar(f"obj{o}", "dot_rr") for o in members]
        pq = [self.scalar(f"obj{o}", "dot_pq") for o in members]
        pair_pq = [self.scalar(f"pair{a}-{b}", "dot_pq") for a, b in gpairs]
        for o in members:
            self._setup(o, owned.get(o, []), part(o, "setup"))
        for k in range(1, iters + 1):
            for o in members:
                self._cg_a(o, k, owned.get(o, []), rr, part(o, f"cg{k}a"))
            for o in members:
                self._cg_b(o, k, pq + pair_pq, part(o, f"cg{k}b"))
        for o in members:
            p = part(o, "final")
            self.task("state_update", o, [(d, R) for d in rr] + [
                (self.vec(o, "dv", True), R), (self.state(o), RW)], p, f"obj{o}.state_update")

    def state(self, o: int) -> int:
        return self.b.data(f"obj{o}.state", 2 * self.particles[o] * 3 * F64, True)

    def mesh(self, o: int) -> int:
        topo = (self.elements[o] * 4 if self.obj_kind[o] == "fem" else self.springs[o] * 3)
        return self.b.data(f"obj{o}.mesh", topo * F64 + self.particles[o] * 3 * F64, True)

    def stiffness(self, o: int) -> int:
        n = self.elements[o] if self.obj_kind[o] == "fem" else self.springs[o]
        return self.b.data(f"obj{o}.stiffness", n * 9 * F64, False)

    def pair_data(self, pair, name: str, o: int) -> int:
        return self.b.data(f"pair{pair[0]}-{pair[1]}.{name}", self.particles[o] * 3 * F64, False)

    def contacts_of(self, pair) -> int:
        # Fresh from collision detection every step, in host memory (§6.1).
        return self.b.data(f"pair{pair[0]}-{pair[1]}.contacts", self.contacts[pair] * 6 * F64,
                           True, fresh=True)

    def _setup(self, o: int, owned, p: int) -> None:
        for pair in owned:
            a, b = pair
            c = self.contacts_of(pair)
            lab = f"pair{a}-{b}"
            self.task("contact_forces", pair, [
                (c, R), (self.state(a), R), (self.state(b), R),
                (self.pair_data(pair, "fa", a), W), (self.pair_data(pair, "fb", b), W)],
                p, f"{lab}.contact_forces")
            self.task("contact_stiffness_product", pair, [
                (c, R), (self.vec(a, "dv", True), R), (self.vec(b, "dv", True), R),
                (self.pair_data(pair, "qa", a), W), (self.pair_data(pair, "qb", b), W)],
                p, f"{lab}.contact_stiffness_product.0")
        mesh, st, force = self.mesh(o), self.stiffness(o), self.vec(o, "force")
        if self.obj_kind[o] == "fem":
            self.task("fem_rotations", o, [(mesh, R), (self.state(o), R), (st, W)], p,
                      f"obj{o}.fem_rotations")
            self.task("fem_internal_forces", o, [(mesh, R), (self.state(o), R), (st, R),
                                                 (force, W)], p, f"obj{o}.fem_internal_forces")
            prod = "fem_stiffness_product"
        else:
            self.task("spring_forces", o, [(mesh, R), (self.state(o), R), (st, W), (force, W)],
                      p, f"obj{o}.spring_forces")
            prod = "spring_stiffness_product"
        contrib = [(self.pair_data(q, "fa" if q[0] == o else "fb", o), R)
                   for q in self._touching(o)]
        self.task("build_rhs", o, [(self.state(o), R), (force, R), *contrib,
                                   (self.vec(o, "rhs"), W)], p, f"obj{o}.build_rhs")
        dv, r = self.vec(o, "dv", True), self.vec(o, "r")
        self.task(prod, o, [(mesh, R), (st, R), (dv, R), (self.vec(o, "rhs"), R), (r, W)], p,
                  f"obj{o}.{prod}.0")
        qc = [(self.pair_data(q, "qa" if q[0] == o else "qb", o), R) for q in self._touching(o)]
        self.task("cg_dot", o, [*qc, (r, RW), (self.scalar(f"obj{o}", "dot_rr"), W)], p,
                  f"obj{o}.cg_dot.rr0")

    def _touching(self, o: int):
        return [q for q in self.pairs if o in q]

    def _cg_a(self, o: int, k: int, owned, rr, p: int) -> None:
        prod = "fem_stiffness_product" if self.obj_kind[o] == "fem" else "spring_stiffness_product"
        r, q = self.vec(o, "r"), self.vec(o, "q")
        prev = [(self.vec(o, f"p{(k - 1) % 2}"), R)] if k > 1 else []
        self.task(prod, o, [(d, R) for d in rr] + [
            (self.mesh(o), R), (self.stiffness(o), R), (r, R), *prev,
            (self.vec(o, f"p{k % 2}"), W), (q, W)], p, f"obj{o}.{prod}.{k}")
        for pair in owned:
            a, b = pair
            prevs = ([(self.vec(a, f"p{(k - 1) % 2}"), R), (self.vec(b, f"p{(k - 1) % 2}"), R)]
                     if k > 1 else [])
            self.task("contact_stiffness_product", pair, [(d, R) for d in rr] + [
                (self.contacts_of(pair), R), (self.vec(a, "r"), R), (self.vec(b, "r"), R), *prevs,
                (self.pair_data(pair, "qa", a), W), (self.pair_data(pair, "qb", b), W),
                (self.scalar(f"pair{a}-{b}", "dot_pq"), W)], p,
                f"pair{a}-{b}.contact_stiffness_product.{k}")
        self.task("cg_dot", o, [(self.vec(o, f"p{k % 2}"), R), (q, R),
                                (self.scalar(f"obj{o}", "dot_pq"), W)], p, f"obj{o}.cg_dot.pq{k}")

    def _cg_b(self, o: int, k: int, partials, p: int) -> None:
        r = self.vec(o, "r")
        qc = [(self.pair_data(q, "qa" if q[0] == o else "qb", o), R) for q in self._touching(o)]
        self.task("cg_vector_ops", o, [(d, R) for d in partials] + [
            (self.vec(o, f"p{k % 2}"), R), (self.vec(o, "q"), R), *qc,
            (self.vec(o, "dv", True), RW), (r, RW)], p, f"obj{o}.cg_vector_ops.{k}")
        self.task("cg_dot", o, [(r, R), (self.scalar(f"obj{o}", "dot_rr"), W)], p,
                  f"obj{o}.cg_dot.rr{k}")



def loop_dependencies(n, acc_ptr, acc_data, acc_mode, initial):
    """Kaapi-style data flow: per datum, its last writer and the readers since.

    Returns (predecessor list per task, None) or (None, (task, data)) for the
    first read of a datum that nobody wrote and that has no initial copy.
    """
    last_writer: dict[int, int] = {}
    readers: dict[int, list[int]] = {}
    preds: list[list[int]] = []
    for t in range(n):
        ps: set[int] = set()
        for k in range(acc_ptr[t], acc_ptr[t + 1]):
            d, m = acc_data[k], acc_mode[k]
            w = last_writer.get(d)
            if m & 1:  # reads
                if w is None and not initial[d]:
                    return None, (t, d)
                if w is not None:
                    ps.add(w)
            if m & 2:  # writes: after the last writer and every reader since
                if w is not None:
                    ps.add(w)
                ps.update(readers.get(d, ()))
        for k in range(acc_ptr[t], acc_ptr[t + 1]):
            d, m = acc_data[k], acc_mode[k]
            if m & 2:
                last_writer[d] = t
                readers[d] = []
            elif m & 1:
                readers.setdefault(d, []).append(t)
        ps.discard(t)
        preds.append(sorted(ps))
    return preds, None




def reference_graph(trace, step):
    return ReferenceStepBuilder(trace, step).build()


def loop_graph_preds(graph):
    """Predecessor lists of ``graph`` recomputed by the per-access loop."""
    initial = graph.data_initial.tolist()
    preds, missing = loop_dependencies(graph.n_tasks, graph.acc_ptr.tolist(),
                                       graph.acc_data.tolist(), graph.acc_mode.tolist(), initial)
    assert missing is None
    return preds


def assert_same_graph(fast, ref):
    assert fast.kinds == ref.kinds
    for name in ("kind_code", "size", "partition", "can_cpu", "can_gpu", "acc_ptr", "acc_data",
                 "acc_mode", "pred_ptr", "pred", "data_nbytes", "data_initial", "data_scalar",
                 "data_fresh", "work"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert fast.data_names == ref.data_names
    assert fast.task_labels == ref.task_labels
    assert fast.partitions == ref.partitions
    assert fast.meta == ref.meta
    assert fast.structure_key() == ref.structure_key()


TRACES = [
    pytest.param(lambda: synthetic_trace(3, 100, [(0, 1)], 3), id="pair and isolated object"),
    pytest.param(lambda: synthetic_trace(5, 40, [(0, 1), (1, 2), (3, 4)], 4,
                                         kinds=("fem", "springs")), id="chain, fem and springs"),
    pytest.param(lambda: synthetic_trace(6, 30, [(0, 5), (1, 5), (2, 5), (0, 1)], 2,
                                         kinds=("springs",)), id="star with a cycle"),
    pytest.param(lambda: synthetic_trace(4, 20, [], 1), id="no contacts, one iteration"),
]


@pytest.mark.parametrize("make", TRACES)
def test_fast_step_graph_is_the_reference_graph(make):
    trace = make()
    fast, ref = step_graph(trace, 0), reference_graph(trace, 0)
    assert_same_graph(fast, ref)
    loop = loop_graph_preds(ref)
    assert [fast.preds(t).tolist() for t in range(fast.n_tasks)] == loop


def test_fast_step_graph_on_a_recorded_trace(tmp_path):
    # A real physics run: kernel rows carry the measured sizes and work.
    from simsched.scenario import load_scenario
    from simsched.workload.record import record
    from simsched.workload.trace import load_trace

    path = tmp_path / "touch.toml"
    path.write_text(REAL_SCENARIO)
    result = record(load_scenario(path), tmp_path / "cache", progress=False, plot=False)
    trace = load_trace(result.folder)
    assert len(trace.arrays["kernel_step"]) > 0
    cached = list(step_graphs(trace))
    for s in range(trace.n_steps):
        assert_same_graph(step_graph(trace, s), reference_graph(trace, s))
        assert_same_graph(cached[s], reference_graph(trace, s))


def test_group_cache_reuses_subgraphs_and_gives_the_reference_graphs():
    # Steps 0-3 jitter the iteration counts, so groups recur with the same
    # count in some steps and not in others.
    trace = synthetic_trace(6, 30, [(0, 1), (1, 2), (4, 5)], 3, kinds=("fem", "springs"),
                            rng=np.random.default_rng(5), steps=6)
    counts = trace.arrays["group_iterations"]
    for reuse_structure in (True, False):
        cache = GraphCache(reuse_structure)
        for s in range(trace.n_steps):
            assert_same_graph(step_graph(trace, s, cache), reference_graph(trace, s))
        # Contact counts and sizes never change here: both keys tell the same groups apart.
        known = cache.structures if reuse_structure else cache.groups
        assert len(known) < len(counts)  # some group was reused ...
        assert len(known) == len({(g % 3, int(c)) for g, c in enumerate(counts)})  # ... exactly
        other = synthetic_trace(6, 30, [], 3)
        assert_same_graph(step_graph(other, 0, cache), reference_graph(other, 0))  # new: fresh


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 7).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=8),
    st.integers(1, 7), st.integers(0, 2**16))))
def test_random_scenes_give_the_reference_graph(case):
    n, raw_pairs, iterations, seed = case
    pairs = sorted({(min(a, b), max(a, b)) for a, b in raw_pairs if a != b})
    trace = synthetic_trace(n, 10, pairs, iterations, kinds=("fem", "springs"),
                            rng=np.random.default_rng(seed))
    ref = reference_graph(trace, 0)
    assert_same_graph(step_graph(trace, 0), ref)
    assert_same_graph(step_graph(trace, 0, GraphCache()), ref)


accesses = st.lists(st.lists(st.tuples(st.integers(0, 5), st.sampled_from([1, 2, 3])),
                             max_size=5), max_size=25)


@settings(max_examples=200, deadline=None)
@given(accesses, st.lists(st.booleans(), min_size=6, max_size=6))
def test_vectorised_inference_is_the_loop(tasks, initial):
    ptr = np.cumsum([0] + [len(a) for a in tasks]).tolist()
    data = [d for a in tasks for d, _ in a]
    mode = [m for a in tasks for _, m in a]
    preds, missing = loop_dependencies(len(tasks), ptr, data, mode, initial)
    pred_ptr, pred, missing_fast = _infer_dependencies(len(tasks), ptr, data, mode, initial)
    assert missing_fast == missing
    if missing is None:
        got = [pred[pred_ptr[t]:pred_ptr[t + 1]].tolist() for t in range(len(tasks))]
        assert got == preds


def test_inference_by_hand():
    # t0 writes a; t1, t2 read it; t3 writes it (after both readers); t4 reads.
    b = GraphBuilder()
    a = b.data("a", 8, initial=False)
    p = b.partition(0)
    for mode in (W, R, R, RW, R):
        b.task("k", 1, [(a, mode)], p)
    g = b.build()
    assert [g.preds(t).tolist() for t in range(5)] == [[], [0], [0], [0, 1, 2], [3]]


def test_read_of_unwritten_data_names_task_and_data():
    b = GraphBuilder()
    x, y = b.data("x", 8), b.data("y", 8, initial=False)
    p = b.partition(0)
    b.task("k", 1, [(x, R), (y, W)], p, label="ok")
    z = b.data("z", 8, initial=False)
    b.task("k", 1, [(y, R), (z, RW)], p, label="bad")
    with pytest.raises(ScheduleError, match="task bad reads data z"):
        b.build()


REAL_SCENARIO = """
name = "touch"
seed = 3
[time]
dt_s = 0.01
steps = 2
[scene]
kind = "falling"
objects = 3
particles_min = 60
particles_max = 60
"""


def test_plan_bundles_count_the_last_producer_of_each_partition():
    # A reduction: partitions A and B each write a partial in two tasks; C and
    # D each read both partials (and C also A's first output).
    from test_runtime_helpers import TableCosts

    from simsched.runtime.machine import Machine
    from simsched.runtime.plan import build_plan

    b = GraphBuilder()
    pa, pb, pc, pd = (b.partition(i) for i in range(4))
    xa, sa = b.data("xa", 8, initial=False), b.data("sa", 8, initial=False)
    xb, sb = b.data("xb", 8, initial=False), b.data("sb", 8, initial=False)
    oc, od = b.data("oc", 8, initial=False), b.data("od", 8, initial=False)
    b.task("k", 1, [(xa, W)], pa, label="a0")
    b.task("k", 1, [(xa, R), (sa, W)], pa, label="a1")
    b.task("k", 1, [(xb, W)], pb, label="b0")
    b.task("k", 1, [(xb, R), (sb, W)], pb, label="b1")
    b.task("k", 1, [(sa, R), (sb, R), (xa, R), (oc, W)], pc, label="c")
    b.task("k", 1, [(sa, R), (sb, R), (od, W)], pd, label="d")
    g = b.build()
    plan = build_plan(g, Machine("m", 2, 0), TableCosts({"k": 1.0}))
    # a1 and b1 (the last producers in A and B) form one bundle that C and D
    # wait on; a0 does not count: it ends before a1.
    assert plan.group_members == [[2, 3]]
    assert plan.group_waits == [2]
    assert plan.boundary == [[(1, 0)], [(1, 0)], [], []]
    assert plan.n_ext == [0, 0, 1, 1]
    assert plan.inputs[2] == [(sa, 4), (sb, 4), (xa, 4)]
    assert plan.outputs[0] == [xa, sa]
    assert plan.ends["cpu"] == [[1.0, 2.0], [1.0, 2.0], [1.0], [1.0]]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(1e-9, 1e-2), min_size=1, max_size=40), st.integers(1, 6))
def test_partition_sums_are_bitwise_the_per_partition_cumsums(durations, n_parts):
    from simsched.runtime.plan import _partition_sums

    rng = np.random.default_rng(len(durations))
    part = rng.integers(0, n_parts, len(durations))
    order = np.argsort(part, kind="stable")
    ptr = np.r_[0, np.cumsum(np.bincount(part, minlength=n_parts))]
    dur = np.array(durations)
    ends, off, off_end = _partition_sums(dur, order, ptr)
    for p in range(n_parts):
        ts = np.flatnonzero(part == p)
        assert ends[p] == np.cumsum(dur[ts]).tolist()
        assert off_end[ts].tolist() == ends[p]
        assert off[ts].tolist() == [0.0, *ends[p][:-1]][:len(ts)]
