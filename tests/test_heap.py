"""runtime.heap: settling exempts live data from collection, keeps garbage
collectable and hands everything back at the end."""

from __future__ import annotations

import gc
import weakref

from simsched.runtime.heap import long_lived


class _Node:
    def __init__(self) -> None:
        self.me = self  # a reference cycle: only the cyclic collector frees it


def test_settle_freezes_live_objects_and_the_block_returns_them():
    gc.unfreeze()
    keep = [_Node() for _ in range(50)]
    with long_lived() as settle:
        settle()
        assert gc.get_freeze_count() >= len(keep)
    assert gc.get_freeze_count() == 0
    del keep


def test_young_garbage_cycles_are_collected_before_freezing():
    gc.unfreeze()
    with long_lived() as settle:
        node = _Node()
        ref = weakref.ref(node)
        del node
        assert ref() is not None  # a cycle: refcounting alone does not free it
        settle()
        assert ref() is None


def test_a_cycle_that_dies_after_settling_is_freed_once_the_block_ends():
    gc.unfreeze()
    with long_lived() as settle:
        node = _Node()
        ref = weakref.ref(node)
        settle()
        del node
        gc.collect()
        assert ref() is not None  # frozen: set aside until the block ends
    gc.collect()
    assert ref() is None
