"""Keeping the cyclic garbage collector off data that lives for a whole run.

A full-size run holds a large, growing set of objects alive until it ends:
the step graphs, their plans, every iteration's results and decisions.
CPython's cyclic collector rescans every tracked object at each full
collection, and the allocations of graph building, planning and simulating
trigger one each time the heap has grown by a quarter, so the run spends
much of its time rescanning data that cannot be garbage: the lockstep group
of the 1, 2 and 4-GPU Fig 3 runs (300 steps) took 94.7 CPU-s unsettled, 67.5
with the collector disabled and 56.1 settled as here (``docs/runtime.md``,
"Garbage collection").

:func:`settle` collects the young generations (the garbage cycles an
iteration leaves behind are young) and then moves everything still alive
out of the collector's sight (``gc.freeze``); :func:`long_lived` hands it
all back when the run ends, so nothing stays exempt from collection after
it.  Only the timing of cycle collection changes, never what is computed.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager


def settle() -> None:
    """Collect the young generations, then exempt all live objects from
    later collections until the enclosing :func:`long_lived` block ends."""
    gc.collect(1)
    gc.freeze()


@contextmanager
def long_lived() -> Iterator[Callable[[], None]]:
    """A block whose long-lived data may be set aside with the yielded
    :func:`settle`; on exit every frozen object is returned to the collector
    (also those frozen before the block: freezing is process-wide)."""
    try:
        yield settle
    finally:
        gc.unfreeze()
