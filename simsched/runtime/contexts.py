"""Exclusive GPU execution contexts (paper §4.2; CUDA before 4.0).

Before CUDA 4.0 a GPU's execution context is current to one host thread at a
time.  The paper's runtime moves it to whichever thread launches a kernel and,
"once the kernel is finished, the execution context is released, so that other
threads can access it" (§4.2).  A copy to or from a GPU's memory needs that
context as well: a thief that steals a partition whose data sit on the
victim's GPU copies them out through the victim's context, which is why
"steal overhead is important as it triggers GPU-CPU-GPU memory transfers"
(§6.1).

The model: each GPU's context is a first-come first-served resource.  The
GPU's tasks hold it one task at a time (a task's kernels are launched back to
back); a copy holds it from the moment it gets it until the copy lands
(``cudaMemcpy`` blocks its thread with the context current).  So a copy asked
for while the GPU runs a partition takes the context at the end of the running
task, and the partition's remaining tasks wait until the copy has landed; a
copy asked for while the GPU runs no task waits only for the copies booked
before it, and the GPU's next partition waits for those.  Requests are served
in the order they are made: a copy asked for before the GPU has reached the
task end where it stalls joins the copies waiting there; one asked for after
the GPU took its context back waits for the end of the next task.

This module keeps each context's state and does the arithmetic; the engine
books the copies and moves the events of the shifted tasks.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

_NEVER = float("-inf")


@dataclass(slots=True)
class Running:
    """The partition a GPU is running, as the context sees it.

    Task ``k >= resume`` ends at ``base + ends[k]``; the tasks before ``resume``
    ended before the last stall.  ``events``: the engine's pending end events
    of the tasks other partitions wait for, as (task index, event); ``final``:
    the end event of the last task, which the GPU's process waits on.
    """

    partition: int
    ends: list[float]
    base: float
    resume: int = 0
    stall_at: float = _NEVER  # the task end where the GPU last stalled
    resume_at: float = _NEVER  # when it got its context back there
    events: list = field(default_factory=list)
    final: object = None
    shifts: list[tuple[int, float]] = field(default_factory=list)  # (first task, seconds)


class Contexts:
    """The execution contexts of ``n_gpus`` GPUs for one iteration."""

    def __init__(self, n_gpus: int) -> None:
        self.free = [0.0] * n_gpus  # when the copies booked so far release each context
        self.running: list[Running | None] = [None] * n_gpus

    def start(self, gpu: int, partition: int, ends: list[float], t0: float) -> Running:
        """The GPU starts its partition's tasks at ``t0`` (its context free)."""
        run = self.running[gpu] = Running(partition, ends, t0)
        return run

    def finish(self, gpu: int) -> Running:
        run, self.running[gpu] = self.running[gpu], None
        return run

    def available(self, gpu: int, now: float) -> tuple[float, int]:
        """When a copy asked for at ``now`` gets the GPU's context, and the
        index of the task it waits for (-1: the GPU runs no task, or the copy
        joins the copies the GPU already waits for)."""
        run = self.running[gpu]
        if run is None:
            free = self.free[gpu]
            return (free if free > now else now), -1
        if run.stall_at >= now:  # asked before the GPU reached its stall: join the queue
            return self.free[gpu], -1
        ends, base, n = run.ends, run.base, len(run.ends)
        k = bisect_left(ends, now - base, run.resume)
        # The bisection compares offsets; the schedule compares times.
        while k > run.resume and base + ends[k - 1] >= now:
            k -= 1
        while k < n and base + ends[k] < now:
            k += 1
        if k >= n:  # the last task ends at this very instant
            return now, n - 1
        at = base + ends[k]
        while k + 1 < n and base + ends[k + 1] == at:  # tasks of no duration end with it
            k += 1
        return at, k

    def hold(self, gpu: int, at: float, task: int, end: float) -> tuple[int, float] | None:
        """A copy holds the context from ``at`` (from :meth:`available`, with
        its ``task``) until ``end``.  Returns (first task moved, seconds) when
        the running partition's remaining tasks are pushed back."""
        self.free[gpu] = end
        run = self.running[gpu]
        if run is None:
            return None
        if task < 0:  # joins the stall in progress: the GPU resumes later still
            if run.resume >= len(run.ends):
                return None
            shift = end - run.resume_at
        else:
            run.stall_at, run.resume = at, task + 1
            if run.resume >= len(run.ends):  # after the last task: the next partition waits
                run.resume_at = end
                return None
            shift = end - at
        run.resume_at = end
        if shift <= 0.0:
            return None
        run.base += shift
        run.shifts.append((run.resume, shift))
        return run.resume, shift
