"""Per-step preparation time: the task graph of each step (one GraphCache per
trace, as a run builds them), its plan structure and its plan on the 8-GPU
profile, over every step of the full-size falling-objects and
heterogeneous-objects traces in the cache.

    .venv/bin/python benchmarks/bench_prepare.py [--steps N] [--every K]

Prints graph / structure / plan milliseconds per step (mean and worst) and
the totals; ``--every K`` lists every K-th step.  Only the current code is
timed: to compare two revisions, run this file in a checkout of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from simsched.costs import TaskCosts
from simsched.experiments.simulate import RunConfig, obtain_trace, resolve
from simsched.runtime.machine import Machine
from simsched.runtime.plan import build_plan, plan_structure
from simsched.workload.graph import GraphCache, step_graph

PROFILE = "gtx295-quad-nehalem-2010"
SCENARIOS = ("scenarios/falling-objects.toml", "scenarios/heterogeneous-objects.toml")


def prepare_times(scenario: str, steps: int | None) -> np.ndarray:
    """(n_steps, 3) wall seconds: graph, plan structure, plan."""
    run = resolve(RunConfig(scenario=scenario, machine=PROFILE, gpus=8))
    trace, _ = obtain_trace(run.scenario)
    machine, costs = Machine.from_profile(run.profile), TaskCosts(run.profile, run.cpu_model)
    cache = GraphCache()
    n = trace.n_steps if steps is None else min(steps, trace.n_steps)
    out = np.zeros((n, 3))
    for s in range(n):
        t0 = time.perf_counter()
        graph = step_graph(trace, s, cache)
        t1 = time.perf_counter()
        st = plan_structure(graph)
        t2 = time.perf_counter()
        build_plan(graph, machine, costs, st)
        out[s] = t1 - t0, t2 - t1, time.perf_counter() - t2
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="first N steps only")
    ap.add_argument("--every", type=int, default=0, help="also list every K-th step")
    args = ap.parse_args()
    for scenario in SCENARIOS:
        ms = prepare_times(scenario, args.steps) * 1e3
        total = ms.sum(axis=1)
        print(f"{scenario}: {len(ms)} steps, graph + structure + plan {total.sum() / 1e3:.2f} s "
              f"({total.mean():.1f} ms/step, worst {total.max():.1f} ms at step "
              f"{int(total.argmax())})")
        for name, col in zip(("graph", "structure", "plan"), ms.T, strict=True):
            print(f"  {name:9s} {col.mean():7.1f} ms/step mean  {col.max():7.1f} worst  "
                  f"{col.sum() / 1e3:6.2f} s total")
        if args.every:
            for s in range(0, len(ms), args.every):
                g, st, p = ms[s]
                print(f"  step {s:4d}: graph {g:6.1f}  structure {st:6.1f}  plan {p:6.1f} ms")


if __name__ == "__main__":
    main()
