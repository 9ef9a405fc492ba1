"""Trace-shaped workloads for the policy tests, and checks of those helpers.

The physics stage's real traces are not wired into the runtime yet, so these
build task graphs with the shape of §5.1 steps: per object its force and
right-hand-side work, then per CG iteration K·p products, contact products on
the pair's owner (the lower id) reading the other object's vector, partial
dot products reduced across the solver group, and the state update.  An
isolated object's whole step is one partition; a colliding group's CG
iteration gives one partition per object.
"""

from __future__ import annotations

import numpy as np
import pytest

from simsched.runtime.machine import Link, Machine
from simsched.runtime.tasks import Access, GraphBuilder

R, W, RW = Access.READ, Access.WRITE, Access.READWRITE


class AffineCosts:
    """CPU: size x cpu_unit_s.  GPU: launch_s + size x gpu_unit_s.

    The fixed launch cost is what makes small kernels relatively better on a
    CPU and large ones on a GPU (as in the GPU cost model); defaults put the
    crossover near 700 particles.
    """

    def __init__(self, cpu_unit_s=1e-7, gpu_unit_s=5e-9, launch_s=6.6e-5):
        self.cpu_unit_s, self.gpu_unit_s, self.launch = cpu_unit_s, gpu_unit_s, launch_s

    def cpu_s(self, kind, size, work=None):
        return self.cpu_unit_s * size

    def gpu_s(self, kind, size, work=None):
        return self.launch + self.gpu_unit_s * size

    def launch_s(self, kind):
        return 0.0


def groups_of(n: int, pairs) -> list[list[int]]:
    """Connected components of objects 0..n-1 under the contact pairs."""
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in pairs:
        parent[find(a)] = find(b)
    comps: dict[int, list[int]] = {}
    for i in range(n):
        comps.setdefault(find(i), []).append(i)
    return sorted(comps.values())


def scene_graph(particles, pairs=(), cg_iters=3, step=0):
    """One step's task graph for objects of the given particle counts."""
    pairs = sorted(tuple(sorted(p)) for p in pairs)
    b = GraphBuilder()
    b.meta["step"] = step
    b.meta["structure_key"] = (tuple(range(len(particles))), tuple(pairs))
    n = len(particles)
    x = [b.data(f"o{o}.state", 48 * s) for o, s in enumerate(particles)]
    p = [b.data(f"o{o}.p", 24 * s, initial=False) for o, s in enumerate(particles)]
    for gi, group in enumerate(groups_of(n, pairs)):
        gp = [q for q in pairs if q[0] in group]
        if len(group) == 1:
            o = group[0]
            part = b.partition(o, 0, group=gi)
            b.task("fem_internal_forces", 4 * particles[o], [(x[o], R), (p[o], W)], part)
            for _ in range(cg_iters):
                b.task("fem_stiffness_product", 4 * particles[o], [(p[o], RW)], part)
            b.task("state_update", particles[o], [(x[o], RW), (p[o], R)], part)
            continue
        for o in group:
            part = b.partition(o, 0, group=gi)
            b.task("fem_internal_forces", 4 * particles[o], [(x[o], R), (p[o], W)], part)
        dots = {}
        for it in range(cg_iters):
            new = {}
            for o in group:
                part = b.partition(o, it + 1, group=gi)
                reads = [(dots[q], R) for q in group] if dots else []
                b.task("fem_stiffness_product", 4 * particles[o], [(p[o], RW), *reads], part)
                for a, c in gp:
                    if a == o:
                        b.task("contact_stiffness_product", 50, [(p[a], RW), (p[c], R)], part)
                new[o] = b.data(f"g{gi}.o{o}.dot{it}", 8, initial=False)
                b.task("cg_dot", particles[o], [(p[o], R), (new[o], W)], part)
            dots = new
        for o in group:
            part = b.partition(o, cg_iters + 1, group=gi)
            b.task("state_update", particles[o],
                   [(x[o], RW), (p[o], R), *[(dots[q], R) for q in group]], part)
    return b.build()


def gtx295_like(n_cpus: int, n_gpus: int) -> Machine:
    """GPUs in pairs behind one PCIe 2.0 x16 link per board (GTX 295: 8 GB/s
    peak per direction, ~6 GB/s measured; ~10 us latency), host-staged copies."""
    links = tuple(Link(f"board{k}", 6e9, 1e-5, tuple(range(2 * k, min(2 * k + 2, n_gpus))))
                  for k in range((n_gpus + 1) // 2))
    return Machine(f"test-{n_cpus}c{n_gpus}g", n_cpus, n_gpus, links)


def check_iteration(result, graph, machine) -> None:
    """Each task once, on a PU that implements it, after its predecessors,
    no PU overlap; makespan >= critical path and area bound."""
    pus = machine.pus()
    pu, s, e = result.task_pu, result.task_start_s, result.task_end_s
    assert np.all(pu >= 0) and np.all(np.isfinite(s)) and np.all(e >= s)
    for t in range(graph.n_tasks):
        preds = graph.preds(t)
        if len(preds):
            assert s[t] >= e[preds].max() - 1e-12
        assert graph.can_cpu[t] if pus[pu[t]].kind == "cpu" else graph.can_gpu[t]
    for k in range(len(pus)):
        idx = np.flatnonzero(pu == k)
        order = idx[np.argsort(s[idx], kind="stable")]
        assert np.all(s[order[1:]] >= e[order[:-1]] - 1e-12)
    eps = 1e-9 * result.makespan_s
    assert result.makespan_s >= result.critical_path_s - eps
    assert result.makespan_s >= result.area_bound_s - eps


def test_scene_graph_partitions_follow_section_5_1():
    g = scene_graph([100, 200, 300], pairs=[(0, 1)], cg_iters=2)
    by_obj = {}
    for part in g.partitions:
        by_obj.setdefault(part.obj, []).append(part.phase)
    assert by_obj[2] == [0]  # isolated: the whole step is one partition
    assert by_obj[0] == by_obj[1] == [0, 1, 2, 3]  # forces, 2 CG iterations, update
    assert g.structure_key() == ((0, 1, 2), ((0, 1),))


def test_affine_costs_ratio_grows_with_size():
    c = AffineCosts()
    ratios = [c.cpu_s("k", n) / c.gpu_s("k", n) for n in (100, 1000, 10000)]
    assert ratios == sorted(ratios) and ratios[0] < 1 < ratios[-1]


def test_groups_of():
    assert groups_of(5, [(0, 1), (3, 4), (1, 2)]) == [[0, 1, 2], [3, 4]]


def test_decisions_of_iterations_are_the_filtered_log_in_order():
    from simsched.policies.base import DecisionLog

    log = DecisionLog()
    for it in range(4):
        log.add(0.0, it, 0, "map", 1, "m", 1)
        log.add(0.1, it, 1, "steal", 2, "s", 2, 0)
        if it == 2:
            log.add(0.2, it, -1, "note", reason="n")
    picked = log.of_iterations({1, 3}, {"note"})
    expected = [d for d in log.records if d.iteration in {1, 3} or d.kind == "note"]
    assert picked == expected and len(picked) == 5
    assert [d.iteration for d in picked] == [1, 1, 2, 3, 3]
    assert log.of_iterations(set()) == []


def _log_two_ways(seed: int):
    """The same decisions logged row by row, and with the map and start rows
    as blocks placed by position (as the engine logs them)."""
    from simsched.policies.base import DecisionLog

    rng = np.random.default_rng(seed)
    plain, blocked = DecisionLog(), DecisionLog()
    for it in range(int(rng.integers(1, 5))):
        if rng.random() < 0.5:
            for log in (plain, blocked):
                log.add(0.0, it, -1, "repartition", reason="changed")
        n = int(rng.integers(0, 6))
        owners, objs = rng.integers(-1, 3, n).tolist(), rng.integers(0, 9, n).tolist()
        shared = f"mapping {it}"  # one string for every partition, as a mapping logs it
        reasons = [shared] * n if rng.random() < 0.5 else [f"r{it}.{p}" for p in range(n)]
        for p in range(n):
            plain.add(0.0, it, owners[p], "map", p, reasons[p], objs[p])
        blocked.add_block("map", it, blocked.position(), 0.0, owners, np.arange(n), objs, reasons)
        starts = []
        for k in range(int(rng.integers(0, 8))):
            t = float(k) / 10
            if rng.random() < 0.5:  # a start, between the explicit rows
                p, pu = int(rng.integers(0, 9)), int(rng.integers(0, 3))
                plain.add(t, it, pu, "start", p, "", p % 4)
                starts.append((blocked.position(), t, pu, p))
            else:
                for log in (plain, blocked):
                    log.add(t, it, 1, "steal", k, "s", k, 0, value=0.5)
        if starts:
            at, t, pu, p = zip(*starts, strict=True)
            blocked.add_block("start", it, list(at), list(t), list(pu), list(p),
                              [q % 4 for q in p])
    return plain, blocked


@pytest.mark.parametrize("seed", range(30))
def test_blocks_of_rows_read_back_as_the_rows_logged_one_by_one(seed):
    plain, blocked = _log_two_ways(seed)
    assert blocked.records == plain.records
    assert len(blocked) == len(plain)
    for kind in ("map", "start", "steal", "repartition"):
        assert blocked.count(kind) == plain.count(kind)
        assert blocked.count(kind, iteration=1) == plain.count(kind, iteration=1)
    for keep, kinds in (({0}, set()), ({1, 3}, {"repartition"}), (set(), {"start"})):
        assert blocked.of_iterations(keep, kinds) == plain.of_iterations(keep, kinds)
    assert blocked.story(kind="start", pu=1) == plain.story(kind="start", pu=1)


def test_a_block_before_rows_already_placed_is_refused():
    from simsched.policies.base import DecisionLog

    log = DecisionLog()
    log.add(0.0, 0, 0, "note")
    log.add_block("start", 0, [1], [0.5], [0], [3], [3])
    with pytest.raises(ValueError, match="must follow"):
        log.add_block("start", 0, [0], [0.6], [0], [4], [4])
    with pytest.raises(ValueError, match="must follow"):
        log.add_block("start", 1, [2], [0.6], [0], [4], [4])  # beyond the rows logged


def test_a_log_with_blocks_reads_plain_values_and_survives_csv_and_pickling(tmp_path):
    import pickle

    plain, blocked = _log_two_ways(7)
    seen = list(blocked.records)  # read, then log more: the next read has it all
    for log in (plain, blocked):
        log.add(9.0, 9, 0, "note", reason="late")
    blocked.add_block("start", 9, blocked.position(), np.array([9.5]), np.array([2], np.int64),
                      np.array([4]), np.array([1]))
    plain.add(9.5, 9, 2, "start", 4, "", 1)
    assert len(blocked.records) == len(seen) + 2 and blocked.records == plain.records
    for d in blocked.records:  # plain Python values, as add() stores them (JSON, CSV)
        assert [type(getattr(d, f)) for f in ("time_s", "iteration", "pu", "kind",
                                               "partition", "reason", "obj", "victim",
                                               "value")] == [float, int, int, str, int, str,
                                                             int, int, float]
    plain.to_csv(tmp_path / "plain.csv")
    blocked.to_csv(tmp_path / "blocked.csv")
    assert (tmp_path / "plain.csv").read_text() == (tmp_path / "blocked.csv").read_text()
    again = pickle.loads(pickle.dumps(blocked))
    # (NaN values: compared by their text, an unpickled NaN is another object)
    assert [repr(d) for d in again.records] == [repr(d) for d in plain.records]
    assert len(again) == len(plain)


def test_a_block_owns_its_columns():
    from simsched.policies.base import DecisionLog

    log = DecisionLog()
    parts, pus = np.array([1, 2], np.int32), np.array([0, 1], np.int16)
    log.add_block("map", 0, 0, 0.0, pus, parts, [5, 6], np.array(["a", "b"]))
    parts[:] = 7
    pus[:] = 3
    assert [(d.partition, d.pu, d.reason) for d in log.records] == [(1, 0, "a"), (2, 1, "b")]
    assert all(type(d.reason) is str for d in log.records)
