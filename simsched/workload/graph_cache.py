"""The solver-group subgraphs of one trace, kept between steps
(``workload/graph.py`` builds and refills them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simsched.runtime.tasks import TaskGraph


class GraphCache:
    """Solver-group subgraphs of one trace.

    reuse_structure (default): a group is looked up by its structure alone
    (members, CG iterations, pairs): the kinds of its tasks, their accesses,
    dependencies, partitions and labels follow from that, and only the task
    sizes, work and contact-list bytes follow from the step's counts, so a
    known structure is refilled with this step's counts instead of being
    submitted and having its dependencies inferred again.  Off: a group is
    looked up by everything it is built from (structure, contact counts,
    kernel sizes and work) and built in full when any of it changed.
    Both give graphs identical to a full build.
    """

    def __init__(self, reuse_structure: bool = True) -> None:
        self.reuse_structure = reuse_structure
        self.trace = None
        #: full key -> subgraph (reuse_structure off)
        self.groups: dict[tuple, TaskGraph] = {}
        #: structure key -> template (reuse_structure on)
        self.structures: dict[tuple, GroupTemplate] = {}

    def for_trace(self, trace) -> GraphCache:
        if trace is not self.trace:  # another trace: nothing here applies
            self.trace, self.groups, self.structures = trace, {}, {}
        return self


@dataclass(frozen=True)
class GroupTemplate:
    """A group's subgraph with what its counts fill in: task ``t``'s size
    and work are those of kernel ``sources[task_source[t]]`` (a (kind,
    owner) pair), datum ``contact_data[i]`` is pair ``contact_pairs[i]``'s
    contact list."""

    graph: TaskGraph
    sources: list[tuple[str, object]]
    task_source: np.ndarray
    contact_data: np.ndarray
    contact_pairs: list[tuple[int, int]]
