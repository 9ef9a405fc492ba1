"""Concatenating independent task graphs: the step graph is the
concatenation of its solver groups' graphs, which share no datum
(``workload/graph.py``)."""

from __future__ import annotations

import numpy as np

from simsched.runtime.tasks import Partition, TaskGraph


def concat_graphs(subs: list[tuple[int, TaskGraph]], meta: dict) -> TaskGraph:
    """The graph of independent parts (no datum shared between them) in order:
    ids, data and partitions follow on; ``subs`` is [(solver group, graph)]."""
    kinds: dict[str, int] = {}
    for _, sub in subs:
        for k in sub.kinds:
            kinds.setdefault(k, len(kinds))
    n_task = np.cumsum([0] + [sub.n_tasks for _, sub in subs])
    n_data = np.cumsum([0] + [sub.n_data for _, sub in subs])
    n_part = np.cumsum([0] + [sub.n_partitions for _, sub in subs])
    n_acc = np.cumsum([0] + [len(sub.acc_data) for _, sub in subs])
    n_pred = np.cumsum([0] + [len(sub.pred) for _, sub in subs])

    def cat(parts, dtype):
        return np.concatenate(parts, dtype=dtype) if parts else np.zeros(0, dtype=dtype)

    gs = [sub for _, sub in subs]
    part_of = cat([sub.partition + n_part[i] for i, sub in enumerate(gs)], np.int32)
    # A partition's tasks are its ids in submission order: one stable sort
    # for the whole graph instead of shifting every partition's tuple.
    members = np.argsort(part_of, kind="stable").tolist()
    ptr = np.cumsum(np.r_[0, np.bincount(part_of, minlength=int(n_part[-1]))]).tolist()
    partitions, labels, names = [], [], []
    for i, (g, sub) in enumerate(subs):
        p0 = int(n_part[i])
        partitions += [Partition(p0 + q.id, q.obj, q.phase, q.label,
                                 tuple(members[ptr[p0 + q.id]:ptr[p0 + q.id + 1]]), g)
                       for q in sub.partitions]
        labels += sub.task_labels
        names += sub.data_names
    return TaskGraph(
        kinds=list(kinds),
        kind_code=cat([np.array([kinds[k] for k in sub.kinds], dtype=np.int32)[sub.kind_code]
                       for sub in gs], np.int32),
        size=cat([sub.size for sub in gs], np.int64),
        partition=part_of,
        can_cpu=cat([sub.can_cpu for sub in gs], bool),
        can_gpu=cat([sub.can_gpu for sub in gs], bool),
        acc_ptr=cat([[0], *(sub.acc_ptr[1:] + n_acc[i] for i, sub in enumerate(gs))], np.int64),
        acc_data=cat([sub.acc_data + n_data[i] for i, sub in enumerate(gs)], np.int64),
        acc_mode=cat([sub.acc_mode for sub in gs], np.int8),
        pred_ptr=cat([[0], *(sub.pred_ptr[1:] + n_pred[i] for i, sub in enumerate(gs))],
                     np.int64),
        pred=cat([sub.pred + n_task[i] for i, sub in enumerate(gs)], np.int64),
        data_names=names,
        data_nbytes=cat([sub.data_nbytes for sub in gs], np.int64),
        data_initial=cat([sub.data_initial for sub in gs], bool),
        data_scalar=cat([sub.data_scalar for sub in gs], bool),
        data_fresh=cat([sub.data_fresh for sub in gs], bool),
        task_labels=labels, partitions=partitions,
        work=cat([sub.work for sub in gs], np.int64).reshape(-1, 3), meta=dict(meta))
