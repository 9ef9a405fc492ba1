"""Exclusive GPU execution contexts (paper §4.2; CUDA before 4.0).

Before CUDA 4.0 a GPU's execution context is current to one host thread at a
time.  The paper's runtime moves it to whichever thread launches a kernel and,
"once the kernel is finished, the execution context is released, so that other
threads can access it" (§4.2).  A copy to or from a GPU's memory needs that
context as well: a thief that steals a partition whose data sit on the
victim's GPU copies them out through the victim's context, which is why
"steal overhead is important as it triggers GPU-CPU-GPU memory transfers"
(§6.1).

The model: each GPU's context is a first-come first-served queue of requests,
copies and the GPU's own partitions.

* A copy is issued when it gets the context (``cudaMemcpy`` then blocks its
  thread with the context current): only then does it join its link
  direction's queue, so a copy waiting for a busy GPU holds no link.  It
  releases the context when it lands.
* The GPU's tasks hold the context one task at a time (a task's kernels are
  launched back to back).  A copy asked for while the GPU runs a partition
  waits for the end of the running task; there the GPU stalls, serves the
  copies asked for until then, one after the other, and takes its context
  back; copies asked for during the stall wait for the end of the next task.
  The partition's remaining tasks move back by the stall.
* A partition the GPU is about to start waits for the copies asked for
  before it.

:class:`Contexts` keeps the queues and moves the pushed-back tasks' pending
SimPy events (their callbacks go to new timeouts at the new times).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass, field
from functools import partial

import simpy

_COPY, _RESUME, _START = 0, 1, 2


@dataclass(slots=True)
class Running:
    """A partition a GPU runs under its context.

    ``times[k]``: when task ``k`` ends, exactly as its SimPy timeout is (or
    would be) scheduled; the tasks before ``resume`` ended before the last
    stall.  ``events``: [task index, event] for the pending end events of the
    tasks other partitions wait for; ``final``: the end event of the last
    task, which the GPU's process waits on.  ``resumed``: {task index: time}
    for the tasks that started after a stall (the others start when the task
    before them ends).
    """

    ends: list[float]  # cumulative task durations from the partition's start
    t0: float
    times: list[float] = field(default_factory=list)
    events: list[list] = field(default_factory=list)
    final: simpy.Event | None = None
    resume: int = 0
    stall_at: float = 0.0
    parked: list[tuple] = field(default_factory=list)  # (events entry or None, callbacks)
    resumed: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = [self.t0 + e for e in self.ends]  # SimPy's now + delay at the start


class Contexts:
    """The execution contexts of ``n_gpus`` GPUs for one iteration.

    wait: the engine's transfer-wait seconds per PU, GPU ``g`` at index
    ``first_gpu + g``; each stall of a GPU's partition is added there.  (A
    plain list, not a callback into the engine: the iteration's state would
    then hold itself in a cycle, which outlives the iteration.)
    """

    def __init__(self, env: simpy.Environment, n_gpus: int, wait: list[float],
                 first_gpu: int) -> None:
        self.env, self.wait, self.first_gpu = env, wait, first_gpu
        self.busy = [False] * n_gpus  # held by a copy or by the GPU's partition
        self.queue: list[deque] = [deque() for _ in range(n_gpus)]
        self.running: list[Running | None] = [None] * n_gpus
        self.stall_due = [False] * n_gpus

    # -- copies -------------------------------------------------------------
    def copy(self, gpu: int, issue) -> simpy.Event:
        """A copy that needs ``gpu``'s context.  ``issue()`` books it when it
        gets the context and returns its landing event; returned here: that
        event, or one that fires when it lands (a copy that had to wait)."""
        if not self.busy[gpu]:
            self.busy[gpu] = True
            ev = issue()
            ev.callbacks.append(partial(self._landed, gpu, None))
            return ev
        landed = simpy.Event(self.env)
        self.queue[gpu].append((_COPY, issue, landed))
        run = self.running[gpu]
        if run is not None and not self.stall_due[gpu] and not run.parked:
            self._plan_stall(gpu)  # (a stalled GPU plans its next stall when it resumes)
        return landed

    def _landed(self, gpu: int, landed: simpy.Event | None, _event=None) -> None:
        if landed is not None and landed.callbacks:  # someone waits on it
            landed.succeed()
        self.busy[gpu] = False
        if self.queue[gpu]:
            self._serve(gpu)

    # -- the GPU's partitions ---------------------------------------------------
    def acquire(self, gpu: int) -> simpy.Event | None:
        """The GPU is ready to start a partition: None if the context is free
        now, else an event that fires when it is the GPU's turn."""
        if not self.busy[gpu] and not self.queue[gpu]:
            self.busy[gpu] = True
            return None
        turn = simpy.Event(self.env)
        self.queue[gpu].append((_START, turn))
        return turn

    def start(self, gpu: int, run: Running) -> None:
        """The GPU holds its context and starts ``run``'s tasks now."""
        self.running[gpu] = run
        if self.queue[gpu]:  # copies asked for while the GPU waited for its turn
            self._plan_stall(gpu)

    def finish(self, gpu: int) -> Running:
        """The partition's last task ended: the context goes to the next
        request.  Returns the run (its ``times`` and ``resumed`` say when each
        task ran)."""
        run, self.running[gpu] = self.running[gpu], None
        self.busy[gpu] = False
        if self.queue[gpu]:
            self._serve(gpu)
        return run

    def _serve(self, gpu: int) -> None:
        queue = self.queue[gpu]
        if self.busy[gpu] or not queue:
            return
        self.busy[gpu] = True
        entry = queue.popleft()
        if entry[0] == _COPY:
            entry[1]().callbacks.append(partial(self._landed, gpu, entry[2]))
        elif entry[0] == _START:
            entry[1].succeed()
        else:
            self._resume(gpu)

    # -- stalls -------------------------------------------------------------
    def _plan_stall(self, gpu: int) -> None:
        """Stop the running partition at the end of its running task, unless
        that is its last task (then the copies wait for its end)."""
        run, now = self.running[gpu], self.env.now
        times, n = run.times, len(run.times)
        k = bisect_left(times, now, run.resume)  # the running task (or one ending now)
        if k >= n - 1:
            return
        at = times[k]
        while k + 1 < n and times[k + 1] == at:  # tasks of no duration end with it
            k += 1
        if k >= n - 1:
            return
        self.stall_due[gpu] = True
        ev = self.env.timeout(at - now)
        ev.callbacks.append(lambda _e: self._stall(gpu, k))

    def _stall(self, gpu: int, k: int) -> None:
        """Task ``k`` ended: park the later tasks' events, serve the copies
        asked for until now, then resume (the GPU's place in the queue)."""
        self.stall_due[gpu] = False
        run = self.running[gpu]
        run.stall_at, run.resume = self.env.now, k + 1
        for entry in run.events:
            if entry[0] > k and entry[1].callbacks is not None:  # None: processed
                run.parked.append((entry, entry[1].callbacks))
                entry[1].callbacks = []
        run.parked.append((None, run.final.callbacks))
        run.final.callbacks = []
        self.queue[gpu].append((_RESUME,))
        self.busy[gpu] = False
        self._serve(gpu)

    def _resume(self, gpu: int) -> None:
        run, env = self.running[gpu], self.env
        now, ends, times = env.now, run.ends, run.times
        self.wait[self.first_gpu + gpu] += now - run.stall_at
        run.resumed[run.resume] = now
        before = ends[run.resume - 1]  # the remaining tasks keep their durations
        for k in range(run.resume, len(ends)):
            times[k] = now + max(ends[k] - before, 0.0)  # as SimPy schedules the timeout
        for entry, callbacks in run.parked:
            k = entry[0] if entry is not None else len(ends) - 1
            ev = env.timeout(max(ends[k] - before, 0.0))
            ev.callbacks = callbacks
            if entry is None:
                run.final = ev
            else:
                entry[1] = ev
        run.parked = []
        if self.queue[gpu]:  # copies asked for during the stall: the next task's end
            self._plan_stall(gpu)
