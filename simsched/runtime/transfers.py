"""The transfer records of one iteration, held as columns.

A step makes ~10^4-10^5 copies and a sweep reads the records of one or two
iterations: a tuple per copy costs ~200 bytes, a column entry ~40.  The
engine appends one (datum, hop, start, end, task, partition, pu, stolen)
tuple per copy while the iteration runs and hands the list over at its
end; the frozen :class:`~simsched.runtime.records.TransferRecord` objects are
built when someone reads them.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import itemgetter

import numpy as np

from simsched.runtime.records import TransferRecord


def row_column(rows: list[tuple], k: int, dtype) -> np.ndarray:
    """Field k of every row as an array (``zip(*rows)`` costs ~1.2 us a row
    on long lists, this ~0.05)."""
    return np.fromiter(map(itemgetter(k), rows), dtype=dtype, count=len(rows))


class TransferColumns(Sequence):
    """The iteration's transfer records: a step makes ~10^4-10^5 copies and a
    sweep reads the records of one or two iterations, so they are held as
    columns (~40 bytes a copy instead of ~200 as a tuple) and the frozen
    records built on first use."""

    def __init__(self, iteration: int, rows: list[tuple], names: list[str],
                 nbytes: np.ndarray) -> None:
        # rows: (datum, hop, start, end, task, partition, pu, stolen)
        self.iteration, self._names = iteration, names

        def column(k: int, dtype) -> np.ndarray:
            return row_column(rows, k, dtype)

        # The few distinct hops (shared objects of the machine's routes), by identity.
        ids = np.fromiter(map(id, map(itemgetter(1), rows)), dtype=np.int64, count=len(rows))
        _, first, which = np.unique(ids, return_index=True, return_inverse=True)
        self._hops = [rows[i][1] for i in first.tolist()]
        self._hop = which.astype(np.int16).reshape(-1)
        self._data = column(0, np.int32)
        self._start, self._end = column(2, np.float64), column(3, np.float64)
        self._task, self._part = column(4, np.int32), column(5, np.int32)
        self._pu, self._stolen = column(6, np.int16), column(7, bool)
        self._nbytes = np.asarray(nbytes, dtype=np.int64)[self._data]
        self._records: list[TransferRecord] | None = None

    def bytes_by_channel(self) -> dict[str, int]:
        # integers below 2^53: the float sums are exact
        per_hop = np.bincount(self._hop, weights=self._nbytes, minlength=len(self._hops))
        out: dict[str, int] = {}
        for hop, nbytes in zip(self._hops, per_hop.tolist(), strict=True):
            out[hop.channel] = out.get(hop.channel, 0) + int(nbytes)
        return out

    def stolen_bytes(self) -> int:
        return int(self._nbytes[self._stolen].sum())

    def _all(self) -> list[TransferRecord]:
        if self._records is None:
            hops, names = self._hops, self._names
            self._records = [
                TransferRecord(self.iteration, names[d], nb, hops[h].src, hops[h].dst,
                               hops[h].channel, s, e, t, p, pu, st)
                for d, nb, h, s, e, t, p, pu, st in zip(
                    self._data.tolist(), self._nbytes.tolist(), self._hop.tolist(),
                    self._start.tolist(), self._end.tolist(), self._task.tolist(),
                    self._part.tolist(), self._pu.tolist(), self._stolen.tolist(), strict=True)]
        return self._records

    def __len__(self) -> int:
        return len(self._data)

    def __getitem__(self, i):
        return self._all()[i]

    def __iter__(self):
        return iter(self._all())

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def __repr__(self) -> str:
        return repr(self._all())
