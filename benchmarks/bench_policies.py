"""The comparison policies' cost: simulated steps per wall second of HEFT,
dmda and heteroprio beside the paper's work stealing, on the same colliding
steps of the Fig 3 scene and the same machine, measured in the same run
(ratios, as this machine's speed drifts).

    .venv/bin/python benchmarks/bench_policies.py [--gpus 8] [--first 150]
        [--steps 20] [--scale 1.0] [--policies heft,dmda,heteroprio]

Each policy runs the steps ``first .. first + steps - 1`` of
``falling-objects.toml`` (its physics trace is recorded first if the cache
lacks it: minutes at full size, ``--scale 0.2`` for a quick look) on the
``gtx295-quad-nehalem-2010`` profile.  The graphs and plans are built before
the clock starts; the time is the engine's and the policy's, HEFT's
planning included.  Prints seconds per step and the ratio to work stealing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from simsched.costs import TaskCosts
from simsched.experiments.simulate import RunConfig, obtain_trace, resolve, trace_graphs
from simsched.policies import make_policy
from simsched.runtime.engine import Engine
from simsched.runtime.heap import long_lived
from simsched.runtime.machine import Machine


def seconds_per_step(policy: str, gpus: int, graphs: list, scale: float) -> tuple[float, float]:
    """(wall seconds per step, mean simulated makespan) of ``policy``."""
    run = resolve(RunConfig("scenarios/falling-objects.toml", gpus=gpus, cpus=0,
                            policy=policy, scale=scale))
    engine = Engine(Machine.from_profile(run.profile),
                    make_policy(run.policy, "--policy", **run.options),
                    TaskCosts(run.profile, run.cpu_model), np.random.default_rng(run.seed))
    for g in graphs:
        engine.plan(g)
    t = time.perf_counter()
    with long_lived() as settle:
        for g in graphs:
            engine.run_iteration(g, g.meta.get("step"))
            settle()
    wall = time.perf_counter() - t
    return wall / len(graphs), float(np.mean([r.makespan_s for r in engine.results]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gpus", type=int, default=8)
    ap.add_argument("--first", type=int, default=150, help="first step (default 150: colliding)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--policies", default="heft,dmda,heteroprio")
    args = ap.parse_args()
    run = resolve(RunConfig("scenarios/falling-objects.toml", gpus=args.gpus, cpus=0,
                            scale=args.scale))
    trace, _ = obtain_trace(run.scenario)
    graphs = trace_graphs(trace, run.steps)[args.first:args.first + args.steps]
    if not graphs:
        raise SystemExit(f"bench_policies: the trace has {trace.n_steps} steps, none from "
                         f"--first {args.first}")
    parts = np.mean([g.n_partitions for g in graphs])
    print(f"falling-objects steps {args.first}..{args.first + len(graphs) - 1}, "
          f"{parts:.0f} partitions a step, {args.gpus} GPUs")
    measured = {p: seconds_per_step(p, args.gpus, graphs, args.scale)
                for p in ["work_stealing", *args.policies.split(",")]}
    base = measured["work_stealing"][0]
    print(f"{'policy':<15} {'s / step':>9} {'x stealing':>11} {'makespan ms':>12}")
    for policy, (per_step, makespan) in measured.items():
        print(f"{policy:<15} {per_step:9.3f} {per_step / base:11.2f} {makespan * 1e3:12.3f}")

if __name__ == "__main__":
    main()
