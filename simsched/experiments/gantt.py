"""Gantt chart of one iteration: PUs as rows, partitions coloured by object,
transfers and steals marked (PNG and SVG, matplotlib).

Readable with hundreds of tasks because it draws *partition runs*, not
tasks: a partition's tasks run back to back on one PU, so one bar per
partition run (``broken_barh``, one call per PU) carries the same picture
with a fraction of the rectangles.  Each object has its own colour
(:func:`object_colours`: hues a golden angle apart, three saturations, two
values, so objects with neighbouring ids look nothing alike) and, where the
bar is wide enough, its id written on it: an object keeps its colour
wherever it runs and a steal shows as a colour appearing on another row.
Transfers are thin bars in a band under the row of the PU that waited for
them; steals are a marker at the steal time on the thief's row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simsched.errors import ConfigError
from simsched.experiments.results import RunTables, load_run

#: Band under each PU row that holds its transfers (fraction of the row height).
TRANSFER_BAND = 0.18
ROW = 0.62
#: Rows with fewer partition runs than this get white separators between bars.
SEPARATED_BARS = 150


def partition_runs(tables: RunTables, iteration: int) -> dict[str, np.ndarray]:
    """One row per partition run of ``iteration``: pu, obj, partition, start_s, end_s.

    A run is a stretch of a partition's tasks back to back on one PU: a
    partition whose remaining tasks waited for a copy holding its GPU's
    context (``runtime/contexts.py``) shows as several runs, split at the gaps.
    """
    t = tables.tasks
    sel = t["iteration"] == iteration
    if not sel.any():
        have = tables.task_iterations
        raise ConfigError("--iteration", None, f"iteration {iteration} has no task records "
                          f"(recorded: {have[:10] if have else 'none'})")
    part, pu = t["partition"][sel], t["pu"][sel]
    start, end, obj = t["start_s"][sel], t["end_s"][sel], t["obj"][sel]
    order = np.lexsort((start, pu, part))
    part, pu, start, end, obj = part[order], pu[order], start[order], end[order], obj[order]
    new = np.ones(len(part), dtype=bool)
    # A task that starts later than the previous one ended begins a new run
    # (the tolerance absorbs the rounding of sums of durations).
    new[1:] = (part[1:] != part[:-1]) | (pu[1:] != pu[:-1]) | (
        start[1:] > end[:-1] + 1e-9 * np.maximum(np.abs(end[:-1]), 1e-3))
    first = np.flatnonzero(new)
    run = np.cumsum(new) - 1
    e = np.full(len(first), -np.inf)
    np.maximum.at(e, run, end)
    return {"partition": part[first], "pu": pu[first], "obj": obj[first],
            "start_s": start[first], "end_s": e}


#: A bar at least this share of the axis wide carries its object's id.
LABELLED_BAR = 0.03


def object_spans(bars, obj) -> list[tuple[float, float, int]]:
    """(start, width, object) of each row's stretch of consecutive bars of one
    object: a partition that stalls on its inputs is several bars with gaps,
    and it is labelled once, over the stretch, if that is wide enough."""
    spans: list[list] = []
    for (x, w), o in sorted(zip(bars, np.asarray(obj).tolist(), strict=True)):
        if spans and spans[-1][2] == o:
            spans[-1][1] = max(spans[-1][1], x + w - spans[-1][0])
        else:
            spans.append([x, w, o])
    return [(x, w, o) for x, w, o in spans]


def object_colours(obj) -> np.ndarray:
    """RGB per object id: a distinct colour for each of hundreds of objects."""
    from matplotlib.colors import hsv_to_rgb

    obj = np.asarray(obj, dtype=np.int64)
    hue = (obj * 0.6180339887498949) % 1.0
    sat = 0.45 + 0.2 * (obj % 3)
    val = 0.95 - 0.2 * ((obj // 3) % 2)
    return hsv_to_rgb(np.stack([hue, sat, val], axis=-1))


def plot_gantt(tables: RunTables, iteration: int, *, ax=None, title: str | None = None):
    """Draw the chart on ``ax`` (a new figure if None); returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    runs = partition_runs(tables, iteration)
    pus = tables.pu_names
    fig = ax.figure if ax is not None else plt.figure(figsize=(11, 0.45 * len(pus) + 1.8))
    ax = ax if ax is not None else fig.add_subplot()
    ms = 1e3  # milliseconds on the axis: iterations last 1-100 ms
    makespan = float(tables.makespans_s()[iteration])
    for p in range(len(pus)):
        sel = runs["pu"] == p
        bars = list(zip(runs["start_s"][sel] * ms, (runs["end_s"] - runs["start_s"])[sel] * ms,
                        strict=True))
        if bars:
            # White separators help while bars are wide; on a crowded row they
            # would paint over the thin bars' colour.
            sep = 0.3 if len(bars) < SEPARATED_BARS else 0.0
            ax.broken_barh(bars, (p - ROW / 2, ROW), facecolors=object_colours(runs["obj"][sel]),
                           edgecolor="white", linewidth=sep)
            for x, w, obj in object_spans(bars, runs["obj"][sel]):
                if w >= LABELLED_BAR * makespan * ms:
                    ax.text(x + w / 2, p, str(obj), ha="center", va="center", fontsize=6,
                            clip_on=True)
    tr = tables.transfers
    tsel = tr["iteration"] == iteration if len(tr.get("iteration", ())) else np.zeros(0, bool)
    for p in range(len(pus)):
        sel = tsel & (tr["pu"] == p) if tsel.size else tsel
        if sel.any():
            bars = list(zip(tr["start_s"][sel] * ms, (tr["end_s"] - tr["start_s"])[sel] * ms,
                            strict=True))
            ax.broken_barh(bars, (p + ROW / 2, TRANSFER_BAND), facecolors="black",
                           linewidth=0)
    d = tables.decisions
    steal = (d["iteration"] == iteration) & (d["kind"] == "steal") if len(d["kind"]) else []
    n_steals = int(np.sum(steal))
    if n_steals:
        ax.plot(d["time_s"][steal] * ms, d["pu"][steal] - ROW / 2 - 0.08, linestyle="none",
                marker="v", markersize=5, color="crimson")
    ax.set_yticks(range(len(pus)), pus)
    ax.set_ylim(len(pus) - 0.5 + TRANSFER_BAND, -0.7)
    ax.set_xlim(0, makespan * ms * 1.01)
    ax.set_xlabel("time since the start of the iteration (ms)")
    n_tr = int(np.sum(tsel))
    ax.set_title(title or f"iteration {iteration}: makespan {makespan * ms:.3f} ms, "
                 f"{len(runs['pu'])} partition runs, {n_tr} transfers, {n_steals} steals")
    ax.legend(handles=[Patch(color=object_colours(0), label="partition (colour and number: "
                                                              "object)"),
                       Patch(color="black", label="input transfer"),
                       Line2D([], [], color="crimson", marker="v", linestyle="none",
                              label="steal")],
              loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=8,
              frameon=False)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def save_gantt(run: str | Path | RunTables, iteration: int, out: str | Path | None = None,
               formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
    """Write the chart as ``<out>.png`` and ``<out>.svg`` (default
    ``<run>/gantt-<iteration>``; an ``out`` ending in one of ``formats`` names
    the same pair); returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables = run if isinstance(run, RunTables) else load_run(run)
    n = len(tables.makespans_s())
    if not -n <= iteration < n:
        raise ConfigError("--iteration", None, f"{iteration} out of range (0..{n - 1})")
    iteration %= n
    if out is None:
        if isinstance(run, RunTables):
            raise ConfigError("--out", None, "needed when plotting an in-memory run")
        out = Path(run) / f"gantt-{iteration}"
    out = Path(out)
    if out.suffix.lower().lstrip(".") in formats:  # chart.png: the name is chart
        out = out.with_suffix("")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = plot_gantt(tables, iteration)
    files = []
    for fmt in formats:
        path = out.with_name(f"{out.name}.{fmt}")
        fig.savefig(path, dpi=130)
        files.append(path)
    plt.close(fig)
    return files
