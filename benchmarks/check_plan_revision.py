"""This checkout's plans are another revision's, to the bit, over every step
of the full-size falling-objects and heterogeneous-objects traces in the cache.

    .venv/bin/python benchmarks/check_plan_revision.py OTHER [--steps N]

OTHER: the root of a checkout of the other revision.  Its
``simsched/runtime/plan.py`` is loaded beside this one (its imports resolve
to this checkout's modules, so only the plan code differs) and, per step,
both ``plan_structure`` and ``build_plan`` on the 8-GPU quad and the
4-GPU + 4-CPU dual profile are compared field by field: types, array
dtypes, shapes and bits (see ``check_graph_reuse.difference``).  Exits 1 at
the first difference, naming the step, the profile and the field.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from pathlib import Path

from check_graph_reuse import SCENARIOS, difference

from simsched.costs import TaskCosts
from simsched.experiments.simulate import RunConfig, obtain_trace, resolve
from simsched.runtime import plan
from simsched.runtime.machine import Machine
from simsched.workload.graph import step_graph
from simsched.workload.graph_cache import GraphCache

#: (profile, GPUs, CPU workers or None for the profile's own).
MACHINES = (("gtx295-quad-nehalem-2010", 8, None), ("gtx295-dual-nehalem-2010", 4, 4))


def load_plan(root: Path):
    """The plan module of the checkout at ``root``, under a name of its own."""
    path = root / "simsched" / "runtime" / "plan.py"
    if not path.is_file():
        sys.exit(f"no simsched/runtime/plan.py under {root}")
    spec = importlib.util.spec_from_file_location("other_plan", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def record_difference(a, b, path: str) -> str | None:
    """:func:`difference` for two records of the same shape from the two
    modules (their classes differ by identity only); the graph they share is
    not compared."""
    names = [f.name for f in dataclasses.fields(a)]
    if type(a).__name__ != type(b).__name__ or names != [f.name for f in dataclasses.fields(b)]:
        return f"{path}: {type(a).__name__}({names}) vs {type(b).__name__}"
    return next((d for n in names if n != "graph"
                 and (d := difference(getattr(a, n), getattr(b, n), f"{path}.{n}"))), None)


def check(scenario: str, other, steps: int | None) -> str | None:
    runs = [resolve(RunConfig(scenario=scenario, machine=m, gpus=g, cpus=c))
            for m, g, c in MACHINES]
    trace, _ = obtain_trace(runs[0].scenario)
    families = [(r.machine_name, Machine.from_profile(r.profile),
                 TaskCosts(r.profile, r.cpu_model)) for r in runs]
    cache = GraphCache()
    n = trace.n_steps if steps is None else min(steps, trace.n_steps)
    t0 = time.perf_counter()
    for s in range(n):
        graph = step_graph(trace, s, cache)
        got, ref = plan.plan_structure(graph), other.plan_structure(graph)
        d = record_difference(got, ref, "structure")
        for name, machine, costs in families:
            if d is None:
                d = record_difference(plan.build_plan(graph, machine, costs, got),
                                      other.build_plan(graph, machine, costs, ref),
                                      f"plan[{name}]")
        if d:
            return f"{scenario} step {s}: {d}"
    print(f"{scenario}: {n} steps identical on {len(families)} profiles, "
          f"{time.perf_counter() - t0:.0f} s")
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="root of the other revision's checkout")
    ap.add_argument("--steps", type=int, default=None, help="first N steps only")
    args = ap.parse_args()
    other = load_plan(args.other)
    for scenario in SCENARIOS:
        d = check(scenario, other, args.steps)
        if d:
            print(d)
            sys.exit(1)


if __name__ == "__main__":
    main()
