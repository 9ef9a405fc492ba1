"""Exclusive GPU contexts (runtime/contexts.py): the arithmetic by hand, and
exact schedules where a copy out of a busy GPU waits for its running task and
pushes the rest of its partition back."""

from __future__ import annotations

import numpy as np
import pytest
from test_runtime_helpers import R, TableCosts, W, replay_check

from simsched.errors import ConfigError
from simsched.machine.profile import load_profile
from simsched.policies.static import StaticPolicy
from simsched.runtime.contexts import Contexts
from simsched.runtime.engine import Engine
from simsched.runtime.machine import Link, Machine
from simsched.runtime.tasks import GraphBuilder

MB = 1_000_000


def test_copy_waits_for_the_running_task_and_pushes_the_rest_back():
    c = Contexts(1)
    c.start(0, 5, [1.0, 2.0, 3.0], 10.0)
    assert c.available(0, 10.5) == (11.0, 0)  # the end of the running task
    assert c.hold(0, 11.0, 0, 12.0) == (1, 1.0)  # tasks 1 and 2 now end at 13, 14
    # Asked before the GPU reached its stall (at 11): queues behind that copy.
    assert c.available(0, 10.9) == (12.0, -1)
    assert c.hold(0, 12.0, -1, 12.5) == (1, 0.5)
    # Asked after the GPU got its context back: waits for the next task's end.
    assert c.available(0, 12.6) == (13.5, 1)
    assert c.hold(0, 13.5, 1, 14.0) == (2, 0.5)
    run = c.finish(0)
    assert run.shifts == [(1, 1.0), (1, 0.5), (2, 0.5)]
    assert run.base + run.ends[-1] == 15.0
    # Not running: only the copies booked before count.
    assert c.available(0, 13.0) == (14.0, -1)
    assert c.available(0, 14.5) == (14.5, -1)


def test_tasks_of_no_duration_end_with_the_task_before():
    c = Contexts(1)
    c.start(0, 0, [1.0, 1.0, 2.0], 0.0)
    assert c.available(0, 0.5) == (1.0, 1)
    assert c.hold(0, 1.0, 1, 1.5) == (2, 0.5)


def test_copy_after_the_last_task_delays_the_next_partition_only():
    c = Contexts(2)
    c.start(1, 0, [1.0], 0.0)
    assert c.available(1, 0.2) == (1.0, 0)
    assert c.hold(1, 1.0, 0, 3.0) is None  # nothing left to push back
    assert c.free == [0.0, 3.0]  # the GPU's next partition starts at 3
    assert c.available(1, 0.4) == (3.0, -1)
    assert c.hold(1, 3.0, -1, 4.0) is None
    assert c.free[1] == 4.0 and c.available(0, 0.4) == (0.4, -1)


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


def test_profile_key_and_the_p2p_refusal(tmp_path):
    prof = load_profile("gtx295-quad-nehalem-2010")
    assert prof.exclusive_contexts
    assert Machine.from_profile(prof.subset(2, 0)).exclusive_contexts
    assert not load_profile("h100-sxm-dgx-2023").exclusive_contexts
    with pytest.raises(ConfigError, match="exclusive contexts"):
        Machine("m", 0, 2, (Link("l", 1e9, 0.0, (0, 1)),), True, 1e9, 0.0,
                exclusive_contexts=True)
