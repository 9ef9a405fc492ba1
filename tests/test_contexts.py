"""Exclusive GPU contexts (runtime/contexts.py): exact schedules, computed by
hand, where copies out of a busy GPU wait for its running task and push the
rest of its partition back, first come first served."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
from test_runtime_helpers import R, TableCosts, W, replay_check

from simsched.errors import ConfigError
from simsched.machine.profile import load_profile
from simsched.policies.static import StaticPolicy
from simsched.runtime import engine as engine_module
from simsched.runtime.engine import Engine
from simsched.runtime.machine import Link, Machine
from simsched.runtime.tasks import GraphBuilder

MB = 1_000_000


def exclusive(exclusive_contexts=True):
    return Machine("m", 0, 2, (Link("board0", 1e9, 1e-5, (0,)), Link("board1", 2e9, 2e-5, (1,))),
                   exclusive_contexts=exclusive_contexts)


def steal_like_graph():
    """GPU 0 writes x (A), then runs C1..C3; GPU 1's B reads x."""
    b = GraphBuilder()
    x, z = b.data("x", MB, initial=False), b.data("z", 8, initial=False)
    y = b.data("y", 8, initial=False)
    for i in range(3):
        b.partition(i)
    b.task("k", 1, [(x, W)], 0, "A")
    b.task("k", 1, [(z, W)], 1, "C1")
    b.task("k", 1, [(z, R), (z, W)], 1, "C2")
    b.task("k", 1, [(z, R), (z, W)], 1, "C3")
    b.task("k", 1, [(x, R), (y, W)], 2, "B")
    return b.build()


@pytest.mark.parametrize("exclusive_contexts", [False, True])
def test_copy_out_of_a_busy_gpu(exclusive_contexts):
    machine = exclusive(exclusive_contexts)
    eng = Engine(machine, StaticPolicy(partitions={0: 0, 1: 0, 2: 1}),
                 TableCosts({"k": 1e-3}), np.random.default_rng(0))
    res = eng.run_iteration(steal_like_graph())
    ms = 1e-3
    d2h, h2d = 1e-5 + MB / 1e9, 2e-5 + MB / 2e9
    # A on GPU 0 ends at 1 ms; GPU 0 goes on with C1..C3 from 1 ms; GPU 1
    # asks for x at 1 ms.
    if exclusive_contexts:
        # The copy out of GPU 0 waits for C1's end (2 ms) and holds GPU 0's
        # context until it lands: C2 and C3 move back by the copy's length.
        copy = 2 * ms
        c_ends = [2 * ms, 2 * ms + d2h + ms, 2 * ms + d2h + 2 * ms]
        stall = d2h
    else:
        copy = 1 * ms
        c_ends = [2 * ms, 3 * ms, 4 * ms]
        stall = 0.0
    assert [t.channel for t in res.transfers] == ["board0:d2h", "board1:h2d"]
    assert [t.start_s for t in res.transfers] == pytest.approx([copy, copy + d2h])
    assert res.task_end_s[1:4].tolist() == pytest.approx(c_ends)
    b_start = copy + d2h + h2d
    assert res.task_start_s[4] == pytest.approx(b_start)
    assert res.makespan_s == pytest.approx(max(c_ends[-1], b_start + ms))
    assert res.transfer_wait_s.tolist() == pytest.approx([stall, d2h + h2d + copy - ms])
    assert res.busy_s.tolist() == pytest.approx([4 * ms, ms])
    replay_check(res, machine, res.graph)


def test_h2d_into_a_gpu_waits_for_a_copy_out_of_it():
    """GPU 1 copies x out of GPU 0's memory while GPU 0, idle, needs w: the
    two copies take GPU 0's context one after the other."""
    b = GraphBuilder()
    x, w = b.data("x", MB, initial=False), b.data("w", MB)
    y, v = b.data("y", 8, initial=False), b.data("v", 8, initial=False)
    for i in range(3):
        b.partition(i)
    b.task("k", 1, [(x, W)], 0, "A")
    b.task("k", 1, [(x, R), (y, W)], 1, "B")
    b.task("k", 1, [(x, R), (w, R), (v, W)], 2, "D")
    eng = Engine(exclusive(), StaticPolicy(partitions={0: 0, 1: 1, 2: 0}),
                 TableCosts({"k": 1e-3}), np.random.default_rng(0))
    res = eng.run_iteration(b.build())
    d2h, h2d0 = 1e-5 + MB / 1e9, 1e-5 + MB / 1e9
    # At 1 ms A ends; GPU 0 starts D and asks for w (host -> GPU 0) first,
    # then GPU 1 asks for x out of GPU 0: its copy waits for w's.
    by_channel = {t.channel: t.start_s for t in res.transfers}
    assert by_channel["board0:h2d"] == pytest.approx(1e-3)
    assert by_channel["board0:d2h"] == pytest.approx(1e-3 + h2d0)
    assert res.task_start_s[2] == pytest.approx(1e-3 + h2d0 + d2h)  # D waits for the d2h
    replay_check(res, eng.machine, res.graph)


def fifo_graph():
    """GPU: A writes x1..x3 (1 ms), then T1..T3 (1 ms each); CPUs 0 and 1
    read x1 and x2 at once, CPU 2 reads x3 after a 2.5 ms task of its own."""
    b = GraphBuilder()
    xs = [b.data(f"x{i}", MB, initial=False) for i in (1, 2, 3)]
    z, s = b.data("z", 8, initial=False), b.data("s", 8, initial=False)
    outs = [b.data(f"o{i}", 8, initial=False) for i in (1, 2, 3)]
    parts = [b.partition(i) for i in range(6)]
    b.task("k", 1, [(x, W) for x in xs], parts[0], "A")
    b.task("k", 1, [(z, W)], parts[1], "T1")
    b.task("k", 1, [(z, R), (z, W)], parts[1], "T2")
    b.task("k", 1, [(z, R), (z, W)], parts[1], "T3")
    b.task("q", 1, [(xs[0], R), (outs[0], W)], parts[2], "Q1")
    b.task("q", 1, [(xs[1], R), (outs[1], W)], parts[3], "Q2")
    b.task("s", 1, [(s, W)], parts[4], "S")
    b.task("q", 1, [(xs[2], R), (s, R), (outs[2], W)], parts[5], "Q3")
    return b.build()


def test_copies_asked_before_a_stall_share_it_later_ones_wait_for_the_next_task():
    m = Machine("m", 3, 1, (Link("board0", 1e9, 1e-5, (0,)),), exclusive_contexts=True)
    policy = StaticPolicy(partitions={0: 3, 1: 3, 2: 0, 3: 1, 4: 2, 5: 2})
    costs = TableCosts({"k": 1e-3, "q": 1e-4, "s": 2.5e-3})
    eng = Engine(m, policy, costs, np.random.default_rng(0))
    res = eng.run_iteration(fifo_graph())
    ms, d2h = 1e-3, 1e-5 + MB / 1e9
    # x1 and x2 are asked for at 1 ms, while T1 runs: both wait for its end
    # (2 ms) and go one after the other; T2 waits for both.  x3 is asked for at
    # 2.5 ms, during that stall: it waits for the end of T2.
    copies = {t.data: (t.start_s, t.end_s) for t in res.transfers}
    assert copies["x1"] == pytest.approx((2 * ms, 2 * ms + d2h))
    assert copies["x2"] == pytest.approx((2 * ms + d2h, 2 * ms + 2 * d2h))
    t2_end = 2 * ms + 2 * d2h + ms
    assert copies["x3"] == pytest.approx((t2_end, t2_end + d2h))
    assert res.task_start_s[1:4].tolist() == pytest.approx(
        [ms, 2 * ms + 2 * d2h, t2_end + d2h])
    assert res.task_end_s[1:4].tolist() == pytest.approx(
        [2 * ms, t2_end, t2_end + d2h + ms])
    assert res.transfer_wait_s[3] == pytest.approx(3 * d2h)
    assert res.task_start_s[7] == pytest.approx(t2_end + d2h)  # Q3 after its copy
    replay_check(res, m, res.graph)


def test_a_copy_waiting_for_a_busy_gpu_holds_no_link():
    """GPUs 0 and 1 share a link.  CPU 0 asks for x out of GPU 0 at 2 ms, while
    GPU 0 runs a 10 ms task; CPU 1 asks for y out of the idle GPU 1 at 2.5 ms:
    y uses the link at once, x waits for GPU 0's context (11 ms)."""
    b = GraphBuilder()
    x, y = b.data("x", MB, initial=False), b.data("y", MB, initial=False)
    z, u, v, s0, s1 = (b.data(n, 8, initial=False) for n in ("z", "u", "v", "s0", "s1"))
    for i in range(6):
        b.partition(i)
    b.task("k", 1, [(x, W)], 0, "A")
    b.task("k", 10, [(z, W)], 0, "L")
    b.task("k", 1, [(y, W)], 1, "B")
    b.task("s", 4, [(s0, W)], 2, "S0")
    b.task("q", 1, [(x, R), (s0, R), (u, W)], 3, "Qx")
    b.task("s", 5, [(s1, W)], 4, "S1")
    b.task("q", 1, [(y, R), (s1, R), (v, W)], 5, "Qy")
    m = Machine("m", 2, 2, (Link("board", 1e9, 1e-5, (0, 1)),), exclusive_contexts=True)
    eng = Engine(m, StaticPolicy(partitions={0: 2, 1: 3, 2: 0, 3: 0, 4: 1, 5: 1}),
                 TableCosts({"k": 1e-3, "q": 1e-4, "s": 5e-4}), np.random.default_rng(0))
    res = eng.run_iteration(b.build())
    d2h = 1e-5 + MB / 1e9
    assert {t.data: t.start_s for t in res.transfers} == pytest.approx({"y": 2.5e-3,
                                                                        "x": 11e-3})
    assert res.makespan_s == pytest.approx(11e-3 + d2h + 1e-4)
    replay_check(res, m, res.graph)


def test_profile_key_and_the_p2p_refusal(tmp_path):
    prof = load_profile("gtx295-quad-nehalem-2010")
    assert prof.exclusive_contexts
    assert Machine.from_profile(prof.subset(2, 0)).exclusive_contexts
    assert not load_profile("h100-sxm-dgx-2023").exclusive_contexts
    with pytest.raises(ConfigError, match="exclusive contexts"):
        Machine("m", 0, 2, (Link("l", 1e9, 0.0, (0, 1)),), True, 1e9, 0.0,
                exclusive_contexts=True)


@pytest.mark.parametrize("exclusive_contexts", [False, True])
def test_an_iteration_state_is_freed_without_the_cycle_collector(monkeypatch, exclusive_contexts):
    """The settled collector (runtime/heap.py) would freeze, not free, an
    iteration state caught in a reference cycle: the memory of a full run."""
    made = []
    init = engine_module._Iteration.__init__

    def tracked(self, *args):
        init(self, *args)
        made.append(weakref.ref(self))

    monkeypatch.setattr(engine_module._Iteration, "__init__", tracked)
    eng = Engine(exclusive(exclusive_contexts), StaticPolicy(partitions={0: 0, 1: 0, 2: 1}),
                 TableCosts({"k": 1e-3}), np.random.default_rng(0))
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(3):
            eng.run_iteration(steal_like_graph())
        assert eng.results[-1].transfer_wait_s[0] > 0.0 or not exclusive_contexts
        assert [r() is None for r in made[:-1]] == [True, True]
    finally:
        if enabled:
            gc.enable()


def test_a_bare_engines_static_mapping_names_an_object_the_graph_lacks():
    # partitions' objects: b.partition(i) gives partition i object i
    graph = steal_like_graph()
    eng = Engine(exclusive(False), StaticPolicy(mapping={0: 0, 1: 0, 2: 1, 7: 1}),
                 TableCosts({"k": 1e-3}), np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"mapping\.7: the scene has no object 7"):
        eng.run_iteration(graph)
