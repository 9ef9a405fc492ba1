"""Refilled group structures give the graphs and plans of a full build, to
the bit, over every step of the full-size falling-objects and
heterogeneous-objects traces in the cache.

    .venv/bin/python benchmarks/check_graph_reuse.py [--steps N] [--no-whole]

Per step, the graph built with :class:`GraphCache` reusing group structures
is compared with the one built with the reuse switched off (every changed
group submitted and inferred in full) and, unless ``--no-whole``, with the
step built whole without a cache: every array (dtype, shape, values), list,
label, partition and meta entry, then the same for their ``plan_structure``
and ``build_plan`` on the 8-GPU profile (floats compared by their bits).
Exits 1 at the first difference, naming the step and the field.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from simsched.costs import TaskCosts
from simsched.experiments.simulate import RunConfig, obtain_trace, resolve
from simsched.runtime.machine import Machine
from simsched.runtime.plan import build_plan, plan_structure
from simsched.workload.graph import step_graph
from simsched.workload.graph_cache import GraphCache

PROFILE = "gtx295-quad-nehalem-2010"
SCENARIOS = ("scenarios/falling-objects.toml", "scenarios/heterogeneous-objects.toml")


def difference(a, b, path: str = "") -> str | None:
    """Where ``a`` and ``b`` differ (a dotted path and why), None if they are
    identical: same types, array dtypes and shapes, and bits."""
    if type(a) is not type(b):
        return f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, np.ndarray):
        if a.dtype != b.dtype or a.shape != b.shape:
            return f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        # Bytes, not ==: NaN equals itself and -0.0 differs from 0.0.
        same = a.tobytes() == b.tobytes() if a.dtype != object else a.tolist() == b.tolist()
        return None if same else f"{path}: values differ"
    if isinstance(a, float):
        return None if np.float64(a).tobytes() == np.float64(b).tobytes() else f"{path}: {a} vs {b}"
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            d = difference(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
            if d:
                return d
        return None
    if isinstance(a, dict):
        if list(a) != list(b):
            return f"{path}: keys {list(a)} vs {list(b)}"
        return next((d for k in a if (d := difference(a[k], b[k], f"{path}[{k!r}]"))), None)
    if isinstance(a, (list, tuple)):
        if len(a) != len(b):
            return f"{path}: length {len(a)} vs {len(b)}"
        return next((d for i, (x, y) in enumerate(zip(a, b, strict=True))
                     if (d := difference(x, y, f"{path}[{i}]"))), None)
    return None if a == b else f"{path}: {a!r} vs {b!r}"


def check(scenario: str, steps: int | None, whole: bool) -> str | None:
    run = resolve(RunConfig(scenario=scenario, machine=PROFILE, gpus=8))
    trace, _ = obtain_trace(run.scenario)
    machine, costs = Machine.from_profile(run.profile), TaskCosts(run.profile, run.cpu_model)
    reuse, full = GraphCache(), GraphCache(reuse_structure=False)
    n = trace.n_steps if steps is None else min(steps, trace.n_steps)
    t0 = time.perf_counter()
    for s in range(n):
        graphs = {"reuse": step_graph(trace, s, reuse), "full": step_graph(trace, s, full)}
        if whole:
            graphs["whole"] = step_graph(trace, s, None)
        got = graphs.pop("reuse")
        for name, ref in graphs.items():
            d = difference(got, ref, "graph")
            if d is None:
                d = difference(plan_structure(got), plan_structure(ref), "structure")
            if d is None:
                d = difference(build_plan(got, machine, costs), build_plan(ref, machine, costs),
                               "plan")
            if d:
                return f"{scenario} step {s}, reuse vs {name}: {d}"
    print(f"{scenario}: {n} steps identical ({len(reuse.structures)} group structures, "
          f"{len(full.groups)} full group builds without reuse), "
          f"{time.perf_counter() - t0:.0f} s")
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="first N steps only")
    ap.add_argument("--no-whole", action="store_true",
                    help="skip the comparison with the step built whole")
    args = ap.parse_args()
    for scenario in SCENARIOS:
        d = check(scenario, args.steps, not args.no_whole)
        if d:
            print(d)
            sys.exit(1)


if __name__ == "__main__":
    main()
