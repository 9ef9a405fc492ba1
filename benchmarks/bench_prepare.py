"""Per-step preparation time: the task graph of each step (one GraphCache per
trace, as a run builds them), its plan structure and its plan on the 8-GPU
profile, over every step of the full-size falling-objects and
heterogeneous-objects traces in the cache.

    .venv/bin/python benchmarks/bench_prepare.py [--steps N] [--every K]
        [--reuse {on,off,both}] [--graph-only] [--against OTHER]

Prints graph / structure / plan milliseconds per step (mean and worst) and
the totals; ``--every K`` lists every K-th step.  ``--reuse`` times the
graphs with the cache refilling known group structures (on, the default),
building every changed group in full (off), or both one after the other in
this process; ``--graph-only`` skips the plans.  The collector is settled
after each graph, as ``trace_graphs`` does in a run (outside the timing).
To compare two revisions, run this file in a checkout of each, or, for the
plan code alone, pass ``--against`` the root of the other checkout: its
``simsched/runtime/plan.py`` (loaded beside this one, its imports resolving
here) plans the same graphs right after this one, step by step, and the
ratio of the two totals is printed (less exposed to the machine's load
changing than two runs).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from check_plan_revision import load_plan  # a sibling script in benchmarks/

from simsched.costs import TaskCosts
from simsched.experiments.simulate import RunConfig, obtain_trace, resolve
from simsched.runtime.heap import long_lived
from simsched.runtime.machine import Machine
from simsched.runtime.plan import build_plan, plan_structure
from simsched.workload.graph import step_graph
from simsched.workload.graph_cache import GraphCache

PROFILE = "gtx295-quad-nehalem-2010"
SCENARIOS = ("scenarios/falling-objects.toml", "scenarios/heterogeneous-objects.toml")


def prepare_times(scenario: str, steps: int | None, reuse_structure: bool = True,
                  plans: bool = True, other=None) -> np.ndarray:
    """(n_steps, 5) wall seconds: graph, plan structure, plan (zero without
    ``plans``), then structure and plan by the ``other`` plan module (zero
    without one)."""
    run = resolve(RunConfig(scenario=scenario, machine=PROFILE, gpus=8))
    trace, _ = obtain_trace(run.scenario)
    machine, costs = Machine.from_profile(run.profile), TaskCosts(run.profile, run.cpu_model)
    cache = GraphCache(reuse_structure)
    n = trace.n_steps if steps is None else min(steps, trace.n_steps)
    out = np.zeros((n, 5))
    planners = [(plan_structure, build_plan)] if plans else []
    if plans and other is not None:
        planners.append((other.plan_structure, other.build_plan))
    with long_lived() as settle:
        for s in range(n):
            t0 = time.perf_counter()
            graph = step_graph(trace, s, cache)
            out[s, 0] = time.perf_counter() - t0
            settle()
            for i, (structure_of, plan_of) in enumerate(planners):
                col = 1 + 2 * i
                t1 = time.perf_counter()
                st = structure_of(graph)
                t2 = time.perf_counter()
                plan_of(graph, machine, costs, st)
                out[s, col:col + 2] = t2 - t1, time.perf_counter() - t2
                del st
                settle()  # neither planner's garbage is collected in the other's time
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="first N steps only")
    ap.add_argument("--every", type=int, default=0, help="also list every K-th step")
    ap.add_argument("--reuse", choices=("on", "off", "both"), default="on",
                    help="refill known group structures (on), build changed groups in full "
                    "(off), or time both")
    ap.add_argument("--graph-only", action="store_true", help="time the graphs only")
    ap.add_argument("--against", type=Path, default=None, metavar="OTHER",
                    help="also time the plan code of the checkout at OTHER on the same graphs")
    args = ap.parse_args()
    modes = {"on": [True], "off": [False], "both": [False, True]}[args.reuse]
    other = None if args.against is None or args.graph_only else load_plan(args.against)
    for scenario in SCENARIOS:
        graph_s = {}
        for reuse in modes:
            ms = prepare_times(scenario, args.steps, reuse, not args.graph_only, other) * 1e3
            graph_s[reuse] = ms[:, 0].sum() / 1e3
            title = f"{scenario} (reuse {'on' if reuse else 'off'})"
            report(title, ms[:, :3], args.every)
            if other is not None:
                report(f"{title}, plans by {args.against}", ms[:, [0, 3, 4]], args.every)
                mine, theirs = ms[:, 1:3].sum(), ms[:, 3:5].sum()
                print(f"  structure + plan: {mine / 1e3:.2f} s here, {theirs / 1e3:.2f} s "
                      f"there ({theirs / mine:.2f}x)")
        if len(graph_s) == 2:
            print(f"  graphs: {graph_s[False]:.2f} s without reuse, {graph_s[True]:.2f} s with "
                  f"({graph_s[False] / graph_s[True]:.2f}x)")


def report(title: str, ms: np.ndarray, every: int) -> None:
    """Per-step milliseconds ``ms`` (graph, structure, plan): means, worsts, totals."""
    total = ms.sum(axis=1)
    print(f"{title}: {len(ms)} steps, graph + structure + plan {total.sum() / 1e3:.2f} s "
          f"({total.mean():.1f} ms/step, worst {total.max():.1f} ms at step "
          f"{int(total.argmax())})")
    for name, col in zip(("graph", "structure", "plan"), ms.T, strict=True):
        print(f"  {name:9s} {col.mean():7.1f} ms/step mean  {col.max():7.1f} worst  "
              f"{col.sum() / 1e3:6.2f} s total")
    if every:
        for s in range(0, len(ms), every):
            g, st, p = ms[s]
            print(f"  step {s:4d}: graph {g:6.1f}  structure {st:6.1f}  plan {p:6.1f} ms")


if __name__ == "__main__":
    main()
