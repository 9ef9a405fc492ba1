"""A group whose structure recurs is refilled with the step's counts (task
sizes, work, contact-list bytes) and gives exactly the graph of a full
build: the independent reference builder's and that of the cache with the
reuse switched off."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_graph_fast import assert_same_graph, reference_graph

from simsched.errors import ScheduleError
from simsched.workload.graph import step_graph
from simsched.workload.graph_cache import GraphCache
from simsched.workload.synthetic import synthetic_trace

#: Every kind a step graph submits: kernel rows may carry any of them.
KINDS = ["contact_forces", "contact_stiffness_product", "fem_rotations", "fem_internal_forces",
         "spring_forces", "build_rhs", "fem_stiffness_product", "spring_stiffness_product",
         "cg_dot", "cg_vector_ops", "state_update"]


def varied_trace(n: int, pairs: list[tuple[int, int]], iterations: int, steps: int,
                 rng: np.random.Generator, share: float = 0.5):
    """:func:`synthetic_trace` whose counts change from step to step: random
    contact counts, and kernel rows (random size and work) for about
    ``share`` of the (kind, object or pair) combinations of each step."""
    trace = synthetic_trace(n, 10, pairs, iterations, kinds=("fem", "springs"), rng=rng,
                            steps=steps)
    a = trace.arrays
    a["pair_contacts"] = rng.integers(0, 200, len(a["pair_step"]))
    rows = []
    for s in range(steps):
        owners = [(o, -1, -1) for o in range(n)] + [(-1, pa, pb) for pa, pb in pairs]
        for k in range(len(KINDS)):
            for obj, pa, pb in owners:
                if rng.random() < share:
                    rows.append((s, k, obj, pa, pb, *rng.integers(0, 10**6, 4)))
    cols = np.array(rows, dtype=np.int64).reshape(-1, 9).T
    for name, col in zip(("step", "kind", "object", "pair_a", "pair_b", "size", "flops",
                          "bytes_read", "bytes_written"), cols, strict=True):
        a[f"kernel_{name}"] = col
    trace.meta["kernel_kinds"] = KINDS
    return trace


def assert_reuse_is_full_build(trace) -> GraphCache:
    reuse, full = GraphCache(), GraphCache(reuse_structure=False)
    for s in range(trace.n_steps):
        got = step_graph(trace, s, reuse)
        assert_same_graph(got, reference_graph(trace, s))
        assert_same_graph(got, step_graph(trace, s, full))
    return reuse


def test_a_recurring_structure_is_refilled_with_each_steps_counts():
    trace = varied_trace(4, [(0, 1), (1, 2)], 5, 4, np.random.default_rng(1))
    trace.arrays["group_iterations"][:] = 5  # same structure in every step
    reuse = assert_reuse_is_full_build(trace)
    assert len(reuse.structures) == 2  # the chain 0-1-2 and the isolated object 3
    sizes = {step_graph(trace, s, reuse).size.tobytes() for s in range(trace.n_steps)}
    assert len(sizes) == trace.n_steps  # the counts did change


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 6).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=6),
    st.integers(1, 6), st.integers(0, 2**16), st.sampled_from([0.0, 0.5, 1.0]))))
def test_random_groups_refilled_are_the_full_build(case):
    n, raw_pairs, iterations, seed, share = case
    pairs = sorted({(min(a, b), max(a, b)) for a, b in raw_pairs if a != b})
    assert_reuse_is_full_build(varied_trace(n, pairs, iterations, 3,
                                            np.random.default_rng(seed), share))


def test_negative_contact_count_is_refused_as_in_a_full_build():
    trace = varied_trace(2, [(0, 1)], 3, 2, np.random.default_rng(2))
    trace.arrays["group_iterations"][:] = 3
    trace.arrays["pair_contacts"][1] = -1  # step 1's pair: its group is refilled
    cache = GraphCache()
    step_graph(trace, 0, cache)
    with pytest.raises(ScheduleError) as refilled:
        step_graph(trace, 1, cache)
    with pytest.raises(ScheduleError) as full:
        step_graph(trace, 1, GraphCache(reuse_structure=False))
    message = "data pair0-1.contacts: negative size -24 bytes"
    assert str(refilled.value) == str(full.value) == message
