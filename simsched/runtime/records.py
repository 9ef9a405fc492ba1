"""Results of a run: per-task and per-transfer records, per-iteration metrics,
and their CSV / JSON export.  Plots and trace exporters read these, never the
engine's internals.

Times are seconds since the start of the record's iteration.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from simsched.policies.base import DecisionLog


@dataclass(frozen=True, slots=True)
class TaskRecord:
    """One task's run: where, when, and how many transfers it caused."""

    iteration: int
    task: int
    label: str
    kind: str
    partition: int
    obj: int
    pu: int
    pu_name: str
    start_s: float
    end_s: float
    transfers: int


@dataclass(frozen=True, slots=True)
class TransferRecord:
    """One copy of a datum over one link direction (or p2p port pair).

    task: the first task of the partition that reads the datum (it caused it).
    """

    iteration: int
    data: str
    nbytes: int
    src_node: int
    dst_node: int
    channel: str
    start_s: float
    end_s: float
    task: int
    partition: int
    pu: int
    stolen: bool


@dataclass
class IterationResult:
    """Metrics of one iteration (one step's task graph).

    busy_s, transfer_wait_s, idle_s: (n_pus,) seconds; busy is compute (task)
    time, transfer_wait the time a PU waited for its partitions' inputs.
    driver_busy_s: (n_gpus,) seconds the GPUs' driver cores spent launching.
    bytes_by_channel: bytes moved per link direction ("<link name>:h2d", "<link name>:d2h").
    task_pu, task_start_s, task_end_s: (n_tasks,) arrays indexed by task id.
    """

    iteration: int
    step: int
    makespan_s: float
    critical_path_s: float
    area_bound_s: float
    pu_names: tuple[str, ...]
    busy_s: np.ndarray
    transfer_wait_s: np.ndarray
    idle_s: np.ndarray
    driver_busy_s: np.ndarray
    bytes_by_channel: dict[str, int]
    n_transfers: int
    steals_tried: int
    steals_ok: int
    steal_bytes: int
    task_pu: np.ndarray
    task_start_s: np.ndarray
    task_end_s: np.ndarray
    transfers: list[TransferRecord] = field(default_factory=list)
    #: the graph's labels / kinds / partitions, for task_records()
    graph: object = None

    @property
    def bytes_moved(self) -> int:
        return int(sum(self.bytes_by_channel.values()))

    def drop_records(self) -> None:
        """Forget the per-task and per-transfer records; the metrics stay."""
        self.transfers = []
        self.task_pu = self.task_start_s = self.task_end_s = np.empty(0)
        self.graph = None

    def task_records(self) -> list[TaskRecord]:
        """One record per task (built on demand from the arrays)."""
        g = self.graph
        caused = np.bincount([tr.task for tr in self.transfers], minlength=g.n_tasks)
        objs = [p.obj for p in g.partitions]
        return [TaskRecord(self.iteration, t, g.task_labels[t], g.kind(t), int(g.partition[t]),
                           objs[g.partition[t]], int(self.task_pu[t]),
                           self.pu_names[self.task_pu[t]], float(self.task_start_s[t]),
                           float(self.task_end_s[t]), int(caused[t])) for t in range(g.n_tasks)]

    def summary(self) -> dict:
        """One flat row: the per-iteration metrics of the issue."""
        row = {"iteration": self.iteration, "step": self.step, "makespan_s": self.makespan_s,
               "critical_path_s": self.critical_path_s, "area_bound_s": self.area_bound_s,
               "n_transfers": self.n_transfers, "bytes_moved": self.bytes_moved,
               "steals_tried": self.steals_tried, "steals_ok": self.steals_ok,
               "steal_bytes": self.steal_bytes}
        for i, name in enumerate(self.pu_names):  # busy + wait + idle = makespan
            row[f"busy_s.{name}"] = float(self.busy_s[i])
            row[f"wait_s.{name}"] = float(self.transfer_wait_s[i])
            row[f"idle_s.{name}"] = float(self.idle_s[i])
        for ch, b in sorted(self.bytes_by_channel.items()):
            row[f"bytes.{ch}"] = int(b)
        return row


@dataclass
class RunResult:
    """All iterations of a run plus its decision log."""

    iterations: list[IterationResult]
    log: DecisionLog
    policy: str = ""
    machine: str = ""

    @property
    def makespans_s(self) -> np.ndarray:
        return np.array([it.makespan_s for it in self.iterations])

    def summary_rows(self) -> list[dict]:
        return [it.summary() for it in self.iterations]

    def task_rows(self) -> list[dict]:
        return [asdict(r) for it in self.iterations for r in it.task_records()]

    def transfer_rows(self) -> list[dict]:
        return [asdict(r) for it in self.iterations for r in it.transfers]

    def to_csv(self, folder) -> None:
        """The runtime's raw tables (iterations, tasks, transfers, decisions as
        CSV) in folder, for users of the engine alone.  Not a results folder:
        it has no run.json (the configuration the engine never sees);
        ``simsched.experiments.results.write_run`` writes the folder that
        ``load_run``, ``export`` and ``--reference`` read."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_csv(folder / "iterations.csv", self.summary_rows())
        write_csv(folder / "tasks.csv", self.task_rows(), [f.name for f in fields(TaskRecord)])
        write_csv(folder / "transfers.csv", self.transfer_rows(),
                   [f.name for f in fields(TransferRecord)])
        self.log.to_csv(folder / "decisions.csv")

    def to_json(self, path) -> None:
        """Everything as one JSON document."""
        doc = {"policy": self.policy, "machine": self.machine,
               "iterations": self.summary_rows(), "tasks": self.task_rows(),
               "transfers": self.transfer_rows(), "decisions": self.log.to_rows()}
        with open(path, "w") as fh:
            json.dump(doc, fh)


def write_csv(path: Path, rows: list[dict], header: list[str] | None = None) -> None:
    """Rows of dicts as CSV; the header is ``header`` or the union of the keys."""
    keys = header or list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
