"""HEFT on graphs whose schedule is known: the published example and hand cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_simulate_group import changing  # noqa: F401  (the fixture: a changing contact set)

from simsched.errors import ScheduleError
from simsched.policies.heft import Slot, heft, makespan, upward_ranks

# Topcuoglu, Hariri, Wu 2002, Fig. 2 / Table 1: 10 tasks on 3 processors.
TOPCUOGLU_COMP = np.array(
    [[14, 16, 9], [13, 19, 18], [11, 13, 19], [13, 8, 17], [12, 13, 10],
     [13, 16, 9], [7, 15, 11], [5, 11, 14], [18, 12, 20], [21, 7, 16]],
    float,
)
TOPCUOGLU_EDGES = {
    (a - 1, b - 1): c
    for (a, b), c in {
        (1, 2): 18, (1, 3): 12, (1, 4): 9, (1, 5): 11, (1, 6): 14, (2, 8): 19, (2, 9): 16,
        (3, 7): 23, (4, 8): 27, (4, 9): 23, (5, 9): 13, (6, 8): 15, (7, 10): 17,
        (8, 10): 11, (9, 10): 13,
    }.items()
}


def test_topcuoglu_ranks_are_the_published_ones():
    ranks = upward_ranks(TOPCUOGLU_COMP, TOPCUOGLU_EDGES)
    published = [108.000, 77.000, 80.000, 80.000, 69.000, 63.333, 42.667, 35.667, 44.333, 14.667]
    assert ranks == pytest.approx(published, abs=1e-3)


def test_topcuoglu_schedule_is_the_published_one():
    sched = heft(TOPCUOGLU_COMP, TOPCUOGLU_EDGES)
    got = {(s.task + 1): (s.pu + 1, s.start, s.finish) for s in sched}
    # Fig. 4(a) of the paper: task -> (processor, start, finish); makespan 80.
    assert got == {
        1: (3, 0, 9), 3: (3, 9, 28), 4: (2, 18, 26), 2: (1, 27, 40), 5: (3, 28, 38),
        6: (2, 26, 42), 9: (2, 56, 68), 7: (3, 38, 49), 8: (1, 57, 62), 10: (2, 73, 80),
    }
    assert makespan(sched) == 80
    # Task 8 on P1 uses the gap 40..57 only from 57 on: check insertion kept order.
    assert [s.task + 1 for s in sched] == [1, 3, 4, 2, 5, 6, 9, 7, 8, 10]


@pytest.mark.parametrize(
    "comp, edges, expected",
    [
        pytest.param(
            [[2, 2], [3, 3], [3, 3], [1, 1]],
            {(0, 1): 10, (0, 2): 10, (1, 3): 10, (2, 3): 10},
            [Slot(0, 0, 0, 2), Slot(1, 0, 2, 5), Slot(2, 0, 5, 8), Slot(3, 0, 8, 9)],
            id="fork-join with costly edges stays on one PU",
        ),
        pytest.param(
            [[2, 2], [3, 3], [3, 3], [1, 1]],
            {(0, 1): 1, (0, 2): 1, (1, 3): 1, (2, 3): 1},
            [Slot(0, 0, 0, 2), Slot(1, 0, 2, 5), Slot(2, 1, 3, 6), Slot(3, 1, 6, 7)],
            id="fork-join with cheap edges spreads",
        ),
        pytest.param(
            [[4, np.inf], [np.inf, 1]],
            {(0, 1): 2},
            [Slot(0, 0, 0, 4), Slot(1, 1, 6, 7)],
            id="missing implementation forces the PU and the transfer",
        ),
        pytest.param(
            [[10, 1], [10, 1], [1, 10]],
            {},
            [Slot(0, 1, 0, 1), Slot(1, 1, 1, 2), Slot(2, 0, 0, 1)],
            id="independent tasks go to their fast PU",
        ),
    ],
)
def test_small_graphs(comp, edges, expected):
    assert sorted(heft(np.array(comp, float), edges), key=lambda s: s.task) == expected


def test_insertion_fills_a_gap():
    # 0 -> 1 with a long transfer leaves PU 1 idle in [0, 11); independent task 2
    # (lowest rank) fits into that gap on PU 1 instead of after task 1.
    comp = np.array([[1, 100], [100, 1], [5, 3]], float)
    sched = {s.task: s for s in heft(comp, {(0, 1): 10})}
    assert sched[1] == Slot(1, 1, 11, 12)
    assert sched[2] == Slot(2, 1, 0, 3)


def test_comm_scale_zero_between_cpus_removes_the_transfer():
    comp = np.array([[1, 1], [1, 1], [1, 1]], float)
    edges = {(0, 1): 5, (0, 2): 5}
    shared = heft(comp, edges, comm_scale=np.zeros((2, 2)))
    assert makespan(shared) == 2
    assert makespan(heft(comp, edges)) == 3


@pytest.mark.parametrize(
    "comp, edges",
    [
        pytest.param([[1, 1], [1, 1]], {(0, 1): 1, (1, 0): 1}, id="cycle"),
        pytest.param([[np.inf, np.inf]], {}, id="no implementation"),
        pytest.param([[-1.0]], {}, id="negative cost"),
        pytest.param([[1.0], [1.0]], {(0, 1): 1.0, (1, 0): -2.0}, id="negative transfer"),
        pytest.param([[1.0], [1.0]], {(0, 1): float("nan")}, id="nan transfer"),
        pytest.param([[1.0], [1.0]], {(0, 0): 1.0}, id="self edge"),
        pytest.param([[1.0], [1.0]], {(0, 1): -1.0, (5, 0): 1.0}, id="bad value, then pair"),
        pytest.param([[1.0], [1.0]], {(5, 0): 1.0, (0, 1): -1.0}, id="bad pair, then value"),
        pytest.param([[1.0], [1.0]], {(-1, 0): 1.0}, id="negative task"),
        pytest.param([[1.0], [1.0]], {(0.5, 1): 1.0}, id="float task"),
        pytest.param([[1.0]], {(0, 3): 1}, id="unknown task"),
    ],
)
def test_bad_graphs_raise_one_line(comp, edges):
    with pytest.raises(ScheduleError) as err:
        heft(np.array(comp, float), edges)
    assert "\n" not in str(err.value)
    bad = [e for e, c in edges.items() if e[0] == e[1] or not c >= 0 or max(e) >= len(comp)
           or min(e) < 0 or not all(isinstance(x, int) for x in e)]
    if bad:  # the first bad edge is named
        assert f"edge ({bad[0][0]}, {bad[0][1]})" in str(err.value)


def plain_heft(comp, edges, transfer=None):
    """The textbook statement, as plainly as possible: recursive ranks, a
    full scan of each PU's intervals for the earliest gap."""
    n, p = comp.shape
    succ = {i: [j for (a, j) in edges if a == i] for i in range(n)}
    pred = {j: [i for (i, b) in edges if b == j] for j in range(n)}
    pairs = [(a, b) for a in range(p) for b in range(p) if a != b]
    scale = 1.0 - np.eye(p)

    def move(c, a, b):
        return transfer(c, a, b) if transfer else float(scale[a, b] * c)

    indeg = {j: len(pred[j]) for j in range(n)}
    ready, topo = [i for i in range(n) if indeg[i] == 0], []
    while ready:
        i = ready.pop(0)
        topo.append(i)
        for j in succ[i]:
            indeg[j] -= 1
            if indeg[j] == 0:
                ready.append(j)
    rank: dict[int, float] = {}
    for i in reversed(topo):
        row = comp[i][np.isfinite(comp[i])]
        rank[i] = row.mean() + max(
            ((sum(move(edges[(i, j)], a, b) for a, b in pairs) / len(pairs) if pairs else 0.0)
             + rank[j] for j in succ[i]), default=0.0)
    tol = 1e-9 * max(max(rank.values()), 1e-300) if rank else 1.0
    order = sorted(range(n), key=lambda t: (-round(rank[t] / tol), topo.index(t)))
    busy = {q: [] for q in range(p)}
    where: dict[int, Slot] = {}
    for t in order:
        best = None
        for q in range(p):
            if not np.isfinite(comp[t, q]):
                continue
            at = max((where[i].finish + move(edges[(i, t)], where[i].pu, q) for i in pred[t]),
                     default=0.0)
            for s, f in sorted(busy[q]):
                if at + comp[t, q] <= s:
                    break
                at = max(at, f)
            if best is None or at + comp[t, q] < best.finish:
                best = Slot(t, q, float(at), float(at + comp[t, q]))
        where[t] = best
        busy[best.pu].append((best.start, best.finish))
    return [where[t] for t in order]


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 14), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_heft_is_the_textbook_statement_on_random_dags(n, p, seed):
    rng = np.random.default_rng(seed)
    # Few distinct costs and values, so ties in rank, gap and finish time happen.
    comp = rng.integers(0, 4, (n, p)).astype(float)
    comp[rng.random((n, p)) < 0.2] = np.inf
    comp[np.arange(n), rng.integers(0, p, n)] = rng.integers(0, 4, n)
    edges = {(int(i), int(j)): float(rng.integers(0, 3))
             for i in range(n) for j in range(i + 1, n) if rng.random() < 0.3}
    assert heft(comp, edges) == plain_heft(comp, edges)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 14), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_heft_with_a_transfer_function_is_the_textbook_statement(n, p, seed):
    # Real-valued costs, a PU-pair dependent transfer (as HeftPolicy's machine
    # transfer times are), the edges in no particular order.
    rng = np.random.default_rng(seed)
    comp = rng.random((n, p)) * 3
    comp[rng.random((n, p)) < 0.2] = np.inf
    if n:
        comp[np.arange(n), rng.integers(0, p, n)] = rng.random(n)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.3]
    edges = {(int(i), int(j)): float(rng.choice([0.0, 0.5, 1.7]))
             for i, j in (pairs[k] for k in rng.permutation(len(pairs)))}
    speed = 1 + rng.random((p, p))

    def transfer(c, a, b):
        return 0.0 if a == b else c * float(speed[a, b])

    assert heft(comp, edges, transfer=transfer) == plain_heft(comp, edges, transfer)


def test_a_transfer_that_is_not_finite_is_refused():
    with pytest.raises(ScheduleError, match="not finite"):
        heft(np.ones((3, 2)), {(0, 1): 1.0, (1, 2): 0.0},
             transfer=lambda c, a, b: 0.0 if a == b else (np.inf if c else 0.0))


def test_partition_dag_is_its_definition_on_real_steps(changing):  # noqa: F811
    """Against a set-based restatement on the step graphs of a changing
    contact set: per pair of partitions with a task edge between them, the
    bytes of the non-scalar data a predecessor writes and its successor
    reads, keyed in the order of the first such task edge."""
    from simsched.experiments.simulate import obtain_trace
    from simsched.policies.heft_policy import partition_dag
    from simsched.scenario import load_scenario
    from simsched.workload.graph import step_graph

    trace, _ = obtain_trace(load_scenario(changing))
    with_bytes = 0
    for s in range(trace.n_steps):
        graph = step_graph(trace, s)
        part = graph.partition
        expected: dict[tuple[int, int], set] = {}
        for t1, t2 in graph.edges().tolist():
            if part[t1] == part[t2]:
                continue
            wrote = {d for d, m in graph.accesses(t1) if m.writes}
            reads = {d for d, m in graph.accesses(t2) if m.reads}
            expected.setdefault((int(part[t1]), int(part[t2])), set()).update(
                d for d in wrote & reads if not graph.data_scalar[d])
        want = {k: float(sum(int(graph.data_nbytes[d]) for d in v)) for k, v in expected.items()}
        got = partition_dag(graph)
        assert list(got.items()) == list(want.items())
        with_bytes += any(v > 0 for v in want.values())
    assert with_bytes  # the scene's pairs do exchange data


def test_partition_dag_of_graphs_without_reads_or_cross_edges():
    from simsched.policies.heft_policy import partition_dag
    from simsched.runtime.tasks import Access, GraphBuilder

    b = GraphBuilder()  # two writers of one datum: an ordering edge, no bytes read
    d = b.data("x", 800)
    p0, p1 = b.partition(0), b.partition(1)
    b.task("init", 1, [(d, Access.WRITE)], p0)
    b.task("init", 1, [(d, Access.WRITE)], p1)
    assert partition_dag(b.build()) == {(0, 1): 0.0}
    b = GraphBuilder()  # one partition: no edge between partitions
    d = b.data("x", 800)
    p0 = b.partition(0)
    b.task("a", 1, [(d, Access.WRITE)], p0)
    b.task("b", 1, [(d, Access.READ)], p0)
    assert partition_dag(b.build()) == {}


def test_heft_of_no_task():
    assert heft(np.zeros((0, 2)), {}) == []
