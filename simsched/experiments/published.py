"""The numbers and claims the paper publishes, to put beside ours.

Every entry cites the sentence or figure it comes from (Hermann et al.,
Euro-Par 2010).  Values read off a figure rather than stated in the text say
so: they carry the reading's uncertainty, not the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PublishedValue:
    """One number the paper states."""

    key: str
    experiment: str  # "fig3", "heterogeneous", "fig4b", "fig5"
    value: float
    unit: str  # "s", "x" (speedup), "fraction"
    source: str  # where in the paper
    kind: str = "equal"  # "equal": compare values; "at_least": simulated must be >= value


@dataclass(frozen=True)
class PublishedClaim:
    """A qualitative statement of the paper that a simulation must make true."""

    key: str
    experiment: str
    statement: str
    source: str


VALUES: tuple[PublishedValue, ...] = (
    PublishedValue(
        "fig3_cpu1_time", "fig3", 3.8, "s",
        "§6.1: 'The reference average CPU sequential time is 3.8s per iteration' (§1: 3.82 s)",
    ),
    PublishedValue(
        "fig3_gpu8_time", "fig3", 0.082, "s",
        "§1: 'simulated on 8 GPUs in 0.082s per iteration instead of 3.82s on one CPU'",
    ),
    PublishedValue(
        "fig3_gpu8_speedup_no_collision", "fig3", 7.0, "x",
        "§6.1: 'when objects are not colliding (beginning and end of the simulation) the "
        "speedup (relative to one GPU) is close to 7 with 8 GPUs'",
    ),
    PublishedValue(
        "fig3_gpu8_worst_efficiency", "fig3", 0.5, "fraction",
        "§6.1: 'we still get at least a 50% efficiency (at iteration 260)'",
        kind="at_least",
    ),
    PublishedValue(
        "fig3_gpu8_worst_iteration", "fig3", 260.0, "iteration",
        "§6.1: 'we still get at least a 50% efficiency (at iteration 260)'",
    ),
    PublishedValue(
        "fig3_gpu8_average_speedup", "fig3", 5.3, "x",
        "§6.1: 'an average speedup of 4.4, to be compared with 5.3 obtained for the "
        "homogeneous scene (Fig. 3)'",
    ),
    PublishedValue(
        "fig3_max_colliding_pairs", "fig3", 60.0, "pairs",
        "§6.1: 'the number of collisions increases reaching 60 pairs of colliding objects'",
    ),
    PublishedValue(
        "heterogeneous_gpu8_average_speedup", "heterogeneous", 4.4, "x",
        "§6.1: 'We obtained an average speedup of 4.4'",
    ),
    PublishedValue(
        "fig5_cpu4_speedup", "fig5", 3.5, "x",
        "§6.3: 'the sum of the 4 CPUs (3.5) and 4 GPUs (22) speedups'",
    ),
    PublishedValue(
        "fig5_gpu4_speedup", "fig5", 22.0, "x",
        "§6.3 and abstract: 'speedups of 22 with 4 GPUs'",
    ),
    PublishedValue(
        "fig5_gpu4_cpu4_priority_speedup", "fig5", 29.0, "x",
        "§6.3 and abstract: '29 with 4 CPU cores and 4 GPUs'",
    ),
)

CLAIMS: tuple[PublishedClaim, ...] = (
    PublishedClaim(
        "fig3_objects_separate_at_end", "fig3",
        "the objects are separated again at the end of the run (no colliding pair at the last "
        "iteration), where the 8-GPU speedup over the last 10 iterations is back within 10 % "
        "of 7",
        "§6.1: 'the number of collisions increases reaching 60 pairs of colliding objects, "
        "before the objects start to separate from each other' and 'when objects are not "
        "colliding (beginning and end of the simulation) the speedup (relative to one GPU) is "
        "close to 7 with 8 GPUs'",
    ),
    PublishedClaim(
        "fig4b_small_stealing_beats_static_and_rr", "fig4b",
        "small blocks: standard work stealing is faster than static partitioning and round-robin",
        "§6.2: 'It slightly outperforms the static partitioning for small blocks ... It also "
        "outperforms the round-robin scheduling'",
    ),
    PublishedClaim(
        "fig4b_large_stealing_loses", "fig4b",
        "large blocks: standard work stealing is slower than both static partitioning and "
        "round-robin",
        "§6.2: 'For larger objects ... making work stealing less efficient than the 2 other "
        "schedulings'",
    ),
    PublishedClaim(
        "fig4b_affinity_best", "fig4b",
        "affinity-guided work stealing is the fastest strategy for both block sizes",
        "§6.2: 'When relying on affinity, work stealing gives the best results for both block "
        "sizes'",
    ),
    PublishedClaim(
        "fig5_cooperative_speedup", "fig5",
        "4 GPUs + 4 CPUs with priority-guided stealing beat the sum of the 4-CPU and 4-GPU "
        "speedups",
        "§6.3: 'the speedup with 4 GPUs and 4 CPUs (29), is larger than the sum of the 4 CPUs "
        "(3.5) and 4 GPUs (22) speedups'",
    ),
    PublishedClaim(
        "fig5_competitive_speeddown", "fig5",
        "standard work stealing with 4 GPUs + 4 CPUs is slower than 4 GPUs alone",
        "§6.3: 'The simulation is slower with 4 GPUs and 4 CPUs than with only 4 GPUs'",
    ),
    PublishedClaim(
        "fig5_priority_beats_standard", "fig5",
        "priority-guided stealing outperforms standard stealing whenever at least one CPU and one "
        "GPU are involved",
        "§6.3: 'our priority guided work stealing always outperforms standard work stealing as "
        "soon as at least one CPU and one GPU are involved'",
    ),
    PublishedClaim(
        "heterogeneous_below_homogeneous", "heterogeneous",
        "the heterogeneous scene's average 8-GPU speedup is below the homogeneous scene's",
        "§6.1: 'This lower speedup is due to the higher difficulty to find a well balanced "
        "distribution due to scene heterogeneity'",
    ),
)


def relative_error(simulated: float, published: float) -> float:
    """Signed relative error (simulated - published) / published."""
    return (simulated - published) / published


def value(key: str) -> PublishedValue:
    """The published value named ``key``; KeyError lists the known keys."""
    for v in VALUES:
        if v.key == key:
            return v
    raise KeyError(f"unknown published value {key!r}; known: {', '.join(v.key for v in VALUES)}")
