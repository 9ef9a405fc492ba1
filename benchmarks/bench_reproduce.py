"""Sweep speed of ``simsched reproduce`` with every trace cached: lockstep
groups (what the sweep does) against one point per task (each point builds
its own graphs and plans), measured in the same run, on the same traces.

    .venv/bin/python benchmarks/bench_reproduce.py [--parts fig3,heterogeneous]
        [--quick] [--jobs 2] [--baseline] [--out DIR]

Per part: wall seconds of the grouped sweep and, with ``--baseline``, of the
per-point pool over the same points (and the ratio); then, for the grouped
sweep, each point's ``wall_s`` from its run.json — ``graphs`` (the group's
graphs, shared), ``plans`` (its plan family's plans, shared by the family)
and ``simulate`` (its own engine) — and whether the two ways gave the same
iterations.csv for every point (they must: bit for bit).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from simsched.experiments import paper
from simsched.experiments import reproduce as rep
from simsched.experiments.lockstep import PointJob
from simsched.experiments.results import write_files
from simsched.experiments.simulate import obtain_trace
from simsched.experiments.sweep import run_point, sweep


def per_point(pp: rep.PlannedPart, out: Path, jobs: int) -> float:
    """The points of ``pp`` one per task over ``jobs`` processes; wall seconds."""
    trace, _ = obtain_trace(pp.scenario)
    todo = [PointJob(sp, r, str(trace.path), "none") for sp, r in pp.runs]
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        for res in pool.map(run_point, todo):
            write_files(out / "points" / res.key, res.files)
    return time.perf_counter() - t0


def cpu_s() -> float:
    """CPU seconds of this process and its finished children (the sweep
    workers): unlike wall time, barely moved by other work on the machine."""
    own, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                  resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default=",".join(p.name for p in paper.parts()))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--baseline", action="store_true", help="also time one point per task")
    ap.add_argument("--out", default="results/bench-reproduce")
    args = ap.parse_args()
    names = args.parts.split(",")
    sizes = rep.QUICK if args.quick else rep.FULL
    planned = rep.plan(sizes, whatif=False,
                       parts=tuple(p for p in paper.parts() if p.name in names))
    rep.record_traces(planned, jobs=args.jobs, progress=False)
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    total = {"grouped": 0.0, "per-point": 0.0}
    for pp in planned:
        folder = out / "grouped" / pp.part.name
        t0, c0 = time.perf_counter(), cpu_s()
        sweep(list(pp.runs), folder, jobs=args.jobs, progress=False,
              tasks_at_worst=rep._gantt_tasks(pp))
        grouped, grouped_cpu = time.perf_counter() - t0, cpu_s() - c0
        total["grouped"] += grouped
        line = (f"{pp.part.name:14s} {len(pp.runs):3d} runs  grouped {grouped:7.1f} s "
                f"(cpu {grouped_cpu:6.1f} s)")
        if args.baseline:
            base = out / "per-point" / pp.part.name
            c0 = cpu_s()
            plain = per_point(pp, base, args.jobs)
            line += f"  per point {plain:7.1f} s (cpu {cpu_s() - c0:6.1f} s)"
            total["per-point"] += plain
            same = all((folder / "points" / sp.key / "iterations.csv").read_bytes()
                       == (base / "points" / sp.key / "iterations.csv").read_bytes()
                       for sp, _ in pp.runs)
            line += (f"  ratio {plain / grouped:5.2f}  "
                     f"iterations {'identical' if same else 'DIFFER'}")
        print(line, flush=True)
        for sp, _ in pp.runs:
            wall = json.loads((folder / "points" / sp.key / "run.json").read_text())["wall_s"]
            print(f"    {sp.key:48s} " + "  ".join(f"{k} {v:6.2f}" for k, v in wall.items()))
    print("total: " + ", ".join(f"{k} {v:.1f} s" for k, v in total.items() if v))


if __name__ == "__main__":
    main()
