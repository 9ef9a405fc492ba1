"""A static mapping given by the caller: no stealing, no adaptation.

Options: ``mapping`` {object id: PU id} sends every partition of an object to
one PU; ``partitions`` {partition id: PU id} overrides it per partition (for
hand-built graphs).  Each queue holds its partitions in submission order.
"""

from __future__ import annotations

from simsched.errors import ConfigError
from simsched.policies.base import IterationView, Policy


class StaticPolicy(Policy):
    """A mapping the caller gives (options mapping, partitions); no stealing."""

    name = "static_given"
    options = {"mapping": {}, "partitions": {}}

    def __init__(self, **options: object) -> None:
        super().__init__(**options)
        for key in ("mapping", "partitions"):  # a scenario file's table has string keys
            self.config[key] = _ids(self.name, key, self.config[key])

    def check_run(self, n_iterations: int) -> None:
        """Refuse, before the run, an entry that names a PU the machine lacks."""
        n = len(self.pus)
        for key in ("mapping", "partitions"):
            for ident, pu in self.config[key].items():
                if not 0 <= pu < n:
                    raise ConfigError(f"policy {self.name}", f"{key}.{ident}",
                                      f"PU {pu} does not exist (this machine's PUs: 0..{n - 1})")

    def check_objects(self, n_objects: int) -> None:
        """Refuse, before the run, a ``mapping`` that is not of the scene's
        objects 0..n-1 (unless ``partitions`` places partitions by hand)."""
        if self.config["partitions"]:
            return
        self._check_mapping(set(range(n_objects)))

    def _check_mapping(self, objects: set[int]) -> None:
        by_obj = self.config["mapping"]
        stray = sorted(set(by_obj) - objects)
        if stray:
            raise ConfigError(f"policy {self.name}", f"mapping.{stray[0]}",
                              f"the scene has no object {stray[0]} (objects "
                              f"{min(objects)}..{max(objects)})")
        missing = sorted(objects - set(by_obj))
        if missing:
            raise ConfigError(f"policy {self.name}", "mapping",
                              f"object {missing[0]} has no PU: map every object "
                              f"({len(missing)} of {len(objects)} left out)")

    def start_iteration(self, view: IterationView) -> dict[int, list[int]]:
        by_obj, by_part = self.config["mapping"], self.config["partitions"]
        if not by_part:  # (a bare engine, or a graph of other objects than the scene's)
            self._check_mapping({part.obj for part in view.graph.partitions})
        queues: dict[int, list[int]] = {pu.id: [] for pu in view.pus}
        for part in view.graph.partitions:
            pu = by_part.get(part.id, by_obj.get(part.obj))
            if pu is None:
                raise ConfigError(f"policy {self.name}", "mapping",
                                  f"object {part.obj} has no PU (partition {part.label}): map "
                                  "every object")
            if pu not in queues:  # (check_run says so before a run; a bare engine here)
                raise ConfigError(f"policy {self.name}", "mapping", f"PU {pu} of partition "
                                  f"{part.label} does not exist")
            queues[pu].append(part.id)
        return queues

    def map_reason(self, partition: int) -> str:
        return "static mapping given by the caller"

    def choose_victim(self, thief: int, now: float) -> int | None:
        return None


def _ids(policy: str, key: str, table: dict) -> dict[int, int]:
    """{id: PU id} with integer ids, from ints or from the digit strings of a
    TOML table; ConfigError naming the entry otherwise."""
    out = {}
    for k, v in table.items():
        try:
            ok = not isinstance(k, bool) and not isinstance(v, bool) and isinstance(v, int)
            ident = int(k) if ok and (isinstance(k, int) or str(k).strip().isdigit()) else None
        except ValueError:
            ident = None
        if ident is None:
            raise ConfigError(f"policy {policy}", f"{key}.{k}",
                              f"expected a non-negative integer id mapped to a PU id, got "
                              f"{k!r} = {v!r}")
        out[ident] = v
    return out
