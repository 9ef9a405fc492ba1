"""The paper's four experiments (§6) as data: which scene, machine, PU counts,
policies and reference run, and what is measured.

Each experiment has one or more *parts*, one per scenario file (Fig 4b has
two block sizes).  A part lists its runs as :class:`Point`\\ s; the
reproduction runs every point of a part as one sweep over one physics trace.
The *what-if* points are the questions the paper could not ask: the same
scenes on the current-machine profile, and the comparison policies (HEFT,
dmda, heteroprio) beside the paper's.

Machines (§6): the Fig 3 runs (1-8 GPUs) are on the quad-core Nehalem 3 GHz
with 4 GTX 295 (``gtx295-quad-nehalem-2010``); "tests using 4 GPUs" — Fig 4b
and Fig 5 — on the dual quad-core Nehalem 2.4 GHz with 2 GTX 295
(``gtx295-dual-nehalem-2010``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

FIG3_MACHINE = "gtx295-quad-nehalem-2010"
FOUR_GPU_MACHINE = "gtx295-dual-nehalem-2010"
WHATIF_MACHINE = "h100-sxm-dgx-2023"
#: The comparison policies of the what-if section (docs/policies.md).
WHATIF_POLICIES = ("heft", "dmda", "heteroprio")
FIG3_GPUS = (1, 2, 4, 8)
FIG4B_POLICIES = ("round_robin", "static_partition", "work_stealing", "affinity_stealing")
FIG5_STEALING = ("work_stealing", "priority_stealing")


@dataclass(frozen=True, order=True)
class Point:
    """One run of a part: a machine profile, GPU and CPU-worker counts, a policy."""

    machine: str
    gpus: int
    cpus: int
    policy: str

    @property
    def key(self) -> str:
        """The sweep point key (``simsched.experiments.sweep.SweepPoint.key``)."""
        return f"{self.machine}.{self.gpus}g{self.cpus}c.{self.policy}"


@dataclass(frozen=True)
class Part:
    """One scenario of an experiment and every run made on its trace.

    reference: the run speedups are measured against (the same machine as
    the points it is compared with).  whatif: runs beyond the paper.
    """

    name: str
    experiment: str
    scenario: str  # file name under scenarios/
    points: tuple[Point, ...]
    reference: Point
    whatif: tuple[Point, ...] = ()

    @property
    def all_points(self) -> tuple[Point, ...]:
        seen = dict.fromkeys((self.reference, *self.points, *self.whatif))
        return tuple(seen)


@dataclass(frozen=True)
class Experiment:
    key: str  # "fig3", "heterogeneous", "fig4b", "fig5" (as in published.py)
    title: str
    section: str
    measured: str
    parts: tuple[Part, ...]


def _gpu_series(machine: str, policy: str = "work_stealing") -> tuple[Point, ...]:
    return tuple(Point(machine, g, 0, policy) for g in FIG3_GPUS)


def _falling_part(name: str, experiment: str, scenario: str, *, cpu: bool) -> Part:
    # Speedup per iteration relative to one GPU (Fig 3); the one-CPU run is
    # the §6.1 sequential reference time (the paper gives none for the
    # heterogeneous scene).  What-if: the H100 machine's own 1-8 GPU series
    # (and CPU core), and the comparison policies on 8 GPUs.
    cpu_runs = (Point(FIG3_MACHINE, 0, 1, "work_stealing"),) if cpu else ()
    whatif_cpu = (Point(WHATIF_MACHINE, 0, 1, "work_stealing"),) if cpu else ()
    whatif = (*_gpu_series(WHATIF_MACHINE), *whatif_cpu,
              *(Point(FIG3_MACHINE, 8, 0, p) for p in WHATIF_POLICIES))
    return Part(name, experiment, scenario, points=(*_gpu_series(FIG3_MACHINE), *cpu_runs),
                reference=Point(FIG3_MACHINE, 1, 0, "work_stealing"), whatif=whatif)


def _bars_part(size: str) -> Part:
    whatif = (*(Point(WHATIF_MACHINE, 4, 0, p) for p in FIG4B_POLICIES),
              *(Point(FOUR_GPU_MACHINE, 4, 0, p) for p in WHATIF_POLICIES))
    return Part(f"fig4b-{size}", "fig4b", f"bars-on-wall-{size}.toml",
                points=tuple(Point(FOUR_GPU_MACHINE, 4, 0, p) for p in FIG4B_POLICIES),
                reference=Point(FOUR_GPU_MACHINE, 4, 0, "round_robin"), whatif=whatif)


def fig5_points(machine: str = FOUR_GPU_MACHINE) -> tuple[Point, ...]:
    """1-4 CPUs alone, 1-4 GPUs alone (standard stealing: one kind of PU makes the
    two stealing policies the same), and every GPU+CPU mix under both policies."""
    alone = [Point(machine, 0, c, "work_stealing") for c in range(1, 5)]
    alone += [Point(machine, g, 0, "work_stealing") for g in range(1, 5)]
    mixed = [Point(machine, g, c, p) for p in FIG5_STEALING for g in range(1, 5)
             for c in range(1, 5)]
    return (*alone, *mixed)


def _fig5_part() -> Part:
    ref = Point(FOUR_GPU_MACHINE, 0, 1, "work_stealing")
    whatif = (Point(WHATIF_MACHINE, 0, 1, "work_stealing"),
              Point(WHATIF_MACHINE, 0, 4, "work_stealing"),
              Point(WHATIF_MACHINE, 4, 0, "work_stealing"),
              *(Point(WHATIF_MACHINE, 4, 4, p) for p in FIG5_STEALING),
              *(Point(FOUR_GPU_MACHINE, 4, 4, p) for p in WHATIF_POLICIES))
    return Part("fig5", "fig5", "independent-objects.toml", points=fig5_points(),
                reference=ref, whatif=whatif)


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("fig3", "Colliding objects on multiple GPUs (Fig 3)", "§6.1",
               "per-iteration speedup of 1, 2, 4 and 8 GPUs against one GPU over the whole "
               "fall, beside the colliding-pair count; one-CPU sequential time per iteration",
               (_falling_part("fig3", "fig3", "falling-objects.toml", cpu=True),)),
    Experiment("heterogeneous", "Heterogeneous objects (§6.1)", "§6.1",
               "average per-iteration speedup of 1, 2, 4 and 8 GPUs against one GPU",
               (_falling_part("heterogeneous", "heterogeneous", "heterogeneous-objects.toml",
                              cpu=False),)),
    Experiment("fig4b", "Affinity-guided work stealing (Fig 4b)", "§6.2",
               "mean time per iteration on 4 GPUs under round-robin, static partitioning, "
               "standard and affinity-guided stealing, small and large blocks",
               (_bars_part("small"), _bars_part("large"))),
    Experiment("fig5", "Involving CPUs (Fig 5)", "§6.3",
               "speedup against one CPU core of 1-4 CPUs, 1-4 GPUs and every GPU+CPU mix "
               "under standard and priority-guided stealing",
               (_fig5_part(),)),
)


def experiment(key: str) -> Experiment:
    """The experiment named ``key``; KeyError lists the known ones."""
    for e in EXPERIMENTS:
        if e.key == key:
            return e
    raise KeyError(f"unknown experiment {key!r}; known: {', '.join(e.key for e in EXPERIMENTS)}")


def parts() -> tuple[Part, ...]:
    return tuple(p for e in EXPERIMENTS for p in e.parts)


def scenario_path(part: Part, scenarios: str | Path | None = None) -> Path:
    """The part's scenario file: in ``scenarios`` if given, else the bundled
    one (:func:`simsched.bundled.bundled_dir`)."""
    if scenarios is None:
        from simsched.bundled import bundled_dir

        scenarios = bundled_dir("scenarios")
    return Path(scenarios) / part.scenario
