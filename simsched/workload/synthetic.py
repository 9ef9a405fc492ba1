"""Trace-shaped workloads without a physics run, for tests and benchmarks."""

from __future__ import annotations

import numpy as np


def synthetic_trace(n_objects: int, particles: int, pairs: list[tuple[int, int]],
                    iterations: int, kinds=("fem",), rng: np.random.Generator | None = None,
                    steps: int = 1):
    """A trace-shaped workload (format-1 arrays, no physics run) for tests and
    benchmarks: ``n_objects`` objects of about ``particles`` particles (5
    elements per particle, as the paper's 3k-particle FEM blocks), the given
    interacting pairs in every step, solver groups = connected components,
    ``iterations`` CG iterations per group (jittered by +-20 % with ``rng``).
    Kernel rows are omitted, so sizes come from the object table and work is
    zero: cost models that need work must be given a real trace.
    """
    from types import SimpleNamespace

    import networkx as nx

    rng = rng or np.random.default_rng(0)
    kind_codes = np.array([0 if kinds[i % len(kinds)] == "fem" else 1 for i in range(n_objects)])
    parts = np.full(n_objects, particles, dtype=np.int64)
    graph = nx.Graph()
    graph.add_nodes_from(range(n_objects))
    graph.add_edges_from(pairs)
    comps = sorted(sorted(c) for c in nx.connected_components(graph))
    a = {"object_kind": kind_codes.astype(np.int8), "object_particles": parts,
         "object_elements": np.where(kind_codes == 0, 5 * parts, 0),
         "object_springs": np.where(kind_codes == 1, 6 * parts, 0),
         "object_surface_points": parts // 4}
    gs, gi, ms, mo, ps, pa, pb = [], [], [], [], [], [], []
    for s in range(steps):
        for c in comps:
            ms += [len(gs)] * len(c)
            mo += c
            gs.append(s)
            gi.append(max(1, int(round(iterations * rng.uniform(0.8, 1.2)))))
        for x, y in pairs:
            ps.append(s), pa.append(min(x, y)), pb.append(max(x, y))
    a.update(group_step=np.array(gs), group_iterations=np.array(gi),
             member_group=np.array(ms), member_object=np.array(mo),
             pair_step=np.array(ps, dtype=np.int64), pair_a=np.array(pa, dtype=np.int64),
             pair_b=np.array(pb, dtype=np.int64), pair_contacts=np.full(len(ps), 50),
             step_time_s=np.arange(steps) * 0.01)
    for c in ("step", "kind", "object", "pair_a", "pair_b", "size", "flops", "bytes_read",
              "bytes_written"):
        a[f"kernel_{c}"] = np.zeros(0, dtype=np.int64)
    meta = {"kernel_kinds": ["fem_rotations"], "steps": steps}
    return SimpleNamespace(arrays=a, meta=meta, n_steps=steps, n_objects=n_objects)
