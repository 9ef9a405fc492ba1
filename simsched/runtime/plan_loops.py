"""The sequential passes of a plan's structure (:mod:`simsched.runtime.plan`)
over a graph's edges and accesses, as compiled loops.

A colliding full-size step has ~4 x 10^5 cross-partition edges and ~2 x 10^5
accesses; the sorts that grouped them by (partition, datum) or (consumer,
producer partition) took most of a plan's time.  Walking the partitions in
order with a scratch array per datum or per partition gives the same
orderings in one pass each, so these loops return exactly what those sorts
gave (integers only: nothing to round).  Without numba they run as plain
Python, slowly but with the same results.
"""

from __future__ import annotations

import numpy as np

try:  # compiled where numba is present; plain Python is the fallback
    from numba import njit
except ImportError:  # pragma: no cover - numba is a declared dependency
    njit = None


def _partition_io(order, ptr, acc_ptr, acc_data, acc_mode, scalar, nbytes):
    """Per partition, in order of first access: the data whose first access
    there reads (host scalars excepted) with the reading task, and the data
    it writes.

    order, ptr: task ids grouped by partition and (n_parts+1,) offsets.
    Returns (in_ptr, in_data, in_task, out_ptr, out_data, input_bytes).
    """
    n_parts, m = len(ptr) - 1, len(acc_data)
    seen = np.full(len(scalar), -1, dtype=np.int64)  # partition of the datum's last access
    wrote = np.full(len(scalar), -1, dtype=np.int64)  # partition of its last write
    in_data, in_task = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    out_data = np.empty(m, dtype=np.int64)
    in_ptr, out_ptr = np.zeros(n_parts + 1, dtype=np.int64), np.zeros(n_parts + 1, dtype=np.int64)
    input_bytes = np.zeros(n_parts, dtype=np.int64)
    n_in = n_out = 0
    for p in range(n_parts):
        for i in range(ptr[p], ptr[p + 1]):
            t = order[i]
            for k in range(acc_ptr[t], acc_ptr[t + 1]):
                d, mode = acc_data[k], acc_mode[k]
                if seen[d] != p:
                    seen[d] = p
                    if mode & 1 and not scalar[d]:
                        in_data[n_in], in_task[n_in] = d, t
                        input_bytes[p] += nbytes[d]
                        n_in += 1
                if mode & 2 and wrote[d] != p:
                    wrote[d] = p
                    out_data[n_out] = d
                    n_out += 1
        in_ptr[p + 1], out_ptr[p + 1] = n_in, n_out
    return in_ptr, in_data[:n_in], in_task[:n_in], out_ptr, out_data[:n_out], input_bytes


def _last_producers(order, ptr, part, pred_ptr, pred):
    """The (producer, consumer) pairs of the readiness counts: for each
    partition and each other partition it depends on, the last task there
    that it waits for.  Sorted by producer, consumers ascending per producer.
    """
    n_parts, n_tasks = len(ptr) - 1, len(part)
    last = np.full(n_parts, -1, dtype=np.int64)  # latest producer per partition, this consumer
    touched = np.empty(n_parts, dtype=np.int64)
    consumer = np.empty(len(pred), dtype=np.int64)
    producer = np.empty(len(pred), dtype=np.int64)
    n_pairs = 0
    for p in range(n_parts):
        n_touched = 0
        for i in range(ptr[p], ptr[p + 1]):
            t = order[i]
            for k in range(pred_ptr[t], pred_ptr[t + 1]):
                q = pred[k]
                x = part[q]
                if x != p:
                    if last[x] < 0:
                        touched[n_touched] = x
                        n_touched += 1
                    if q > last[x]:
                        last[x] = q
        for j in range(n_touched):
            x = touched[j]
            producer[n_pairs], consumer[n_pairs] = last[x], p
            n_pairs += 1
            last[x] = -1
    # A stable counting sort by producer keeps the consumers ascending.
    start = np.zeros(n_tasks + 1, dtype=np.int64)
    for j in range(n_pairs):
        start[producer[j] + 1] += 1
    for t in range(n_tasks):
        start[t + 1] += start[t]
    by_producer, by_consumer = np.empty(n_pairs, dtype=np.int64), np.empty(n_pairs, dtype=np.int64)
    for j in range(n_pairs):
        at = start[producer[j]]
        by_producer[at], by_consumer[at] = producer[j], consumer[j]
        start[producer[j]] = at + 1
    return by_producer, by_consumer


#: Modulus of the consumer-sequence hash in :func:`_bundles`: a prime below
#: 2**31, so that ``h * _HASH_BASE + c`` stays far inside int64 (no wrapping,
#: the same hash compiled or not).
_HASH_MOD = 2**31 - 1
_HASH_BASE = 1_000_003


def _bundles(consumer, heads):
    """Bundle of each producer (segment ``heads[i]:heads[i+1]`` of
    ``consumer``), numbered in order of first appearance: producers share a
    bundle when their consumer sequences are equal.

    An open-addressing table keyed by a hash of the sequence finds the
    candidate bundles; every candidate is compared element by element with
    its first sequence, so a collision only costs a probe.
    Returns (notify, firsts): each producer's bundle, each bundle's first producer.
    """
    n_seg, n = len(heads), len(consumer)
    size = 1
    while size < 2 * n_seg:
        size *= 2
    table = np.full(size, -1, dtype=np.int64)  # bundle per slot
    notify = np.empty(n_seg, dtype=np.int64)
    firsts = np.empty(n_seg, dtype=np.int64)
    n_bundles = 0
    for i in range(n_seg):
        a = heads[i]
        b = heads[i + 1] if i + 1 < n_seg else n
        h = b - a
        for k in range(a, b):
            h = (h * _HASH_BASE + consumer[k] + 1) % _HASH_MOD
        slot = h & (size - 1)
        while True:
            bundle = table[slot]
            if bundle < 0:
                table[slot] = bundle = n_bundles
                firsts[n_bundles] = i
                n_bundles += 1
                break
            r = firsts[bundle]
            ra = heads[r]
            rb = heads[r + 1] if r + 1 < n_seg else n
            same = rb - ra == b - a
            k = 0
            while same and k < b - a:
                same = consumer[ra + k] == consumer[a + k]
                k += 1
            if same:
                break
            slot = (slot + 1) & (size - 1)
        notify[i] = bundle
    return notify, firsts[:n_bundles]


if njit is not None:
    _compile = njit(cache=True, boundscheck=False)
    partition_io, last_producers, bundles = (_compile(f) for f in
                                             (_partition_io, _last_producers, _bundles))
else:  # pragma: no cover - numba is a declared dependency
    partition_io, last_producers, bundles = _partition_io, _last_producers, _bundles
