"""The reproduction's figures (matplotlib, PNG and SVG), drawn from
:class:`~simsched.experiments.summary.PartData` — the runs' per-iteration
makespans, the traces' pair counts and the bytes per link — never from the
simulator's internals.

* ``fig3`` / ``heterogeneous``: speedup per iteration of 2, 4, 8 GPUs against
  one GPU, the colliding-pair count on a second axis (the paper's Fig 3);
* ``fig4b``: mean time per iteration, grouped by block size, one bar per policy;
* ``fig5``: speedup against one CPU core for every CPU/GPU combination, the
  mixes under both stealing policies;
* ``link-bytes``: bytes over each PCIe link direction, per run;
* ``gantt-<k>``: one iteration of the 8-GPU Fig 3 run (:mod:`gantt`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from simsched.experiments.paper import (
    FIG3_GPUS,
    FIG3_MACHINE,
    FIG4B_POLICIES,
    FIG5_STEALING,
    FOUR_GPU_MACHINE,
    Point,
)
from simsched.experiments.summary import PartData, fig5_speedups, per_iteration_speedup

FORMATS = ("png", "svg")
DPI = 130


def _pyplot():
    import sys

    import matplotlib

    if "ipykernel" not in sys.modules:  # files only, unless a notebook shows them inline
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, folder: Path, name: str, formats: Iterable[str] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``folder/name.<fmt>`` for each format and close it."""
    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = folder / f"{name}.{fmt}"
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    plt.close(fig)
    return paths


def plot_speedup_per_iteration(data: PartData, title: str, machine: str = FIG3_MACHINE,
                               gpus: Iterable[int] = FIG3_GPUS, ax=None):
    """Fig 3: per-iteration speedup of each GPU count against one GPU, and the
    colliding pairs (right axis).  Returns the figure."""
    plt = _pyplot()
    fig = ax.figure if ax is not None else plt.figure(figsize=(9, 4.8))
    ax = ax if ax is not None else fig.add_subplot()
    one = data.times(Point(machine, 1, 0, "work_stealing"))
    for g in gpus:
        sp = per_iteration_speedup(one, data.times(Point(machine, g, 0, "work_stealing")))
        ax.plot(np.arange(len(sp)), sp, lw=1.2, label=f"{g} GPU{'s' if g > 1 else ''} "
                f"(mean {sp.mean():.2f})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("speedup vs one GPU")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    right = ax.twinx()
    right.fill_between(np.arange(len(data.pairs)), data.pairs, step="mid", color="grey",
                       alpha=0.25, label="colliding pairs")
    right.set_ylabel("colliding pairs")
    right.set_ylim(bottom=0, top=max(1, int(np.max(data.pairs, initial=0))) * 2.2)
    from matplotlib.ticker import MaxNLocator

    right.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count
    lines, labels = ax.get_legend_handles_labels()
    l2, lab2 = right.get_legend_handles_labels()
    # Below the axes, where no curve runs.
    ax.legend(lines + l2, labels + lab2, loc="upper center", bbox_to_anchor=(0.5, -0.14),
              fontsize=8, ncol=5, frameon=False)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_fig4b(small: PartData, large: PartData, machine: str = FOUR_GPU_MACHINE, ax=None):
    """Fig 4b: mean time per iteration (ms) on 4 GPUs, one bar per policy."""
    plt = _pyplot()
    fig = ax.figure if ax is not None else plt.figure(figsize=(8, 4.5))
    ax = ax if ax is not None else fig.add_subplot()
    width = 0.8 / len(FIG4B_POLICIES)
    for i, pol in enumerate(FIG4B_POLICIES):
        ms = [d.mean(Point(machine, 4, 0, pol)) * 1e3 for d in (small, large)]
        bars = ax.bar(np.arange(2) + (i - (len(FIG4B_POLICIES) - 1) / 2) * width, ms, width,
                      label=pol.replace("_", " "))
        ax.bar_label(bars, fmt="%.2f", fontsize=7)
    ax.set_xticks(range(2), ["small blocks", "large blocks"])
    ax.set_ylabel("mean time per iteration (ms)")
    ax.set_ylim(0, ax.get_ylim()[1] * 1.25)  # linear from zero; room for the legend
    ax.legend(fontsize=8, loc="upper center", ncol=len(FIG4B_POLICIES))
    ax.set_title("Fig 4b: 30 blocks in 12 bars on 4 GPUs")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def fig5_layout(data: PartData, machine: str = FOUR_GPU_MACHINE
                ) -> tuple[list[str], dict[str, list[float]]]:
    """Bar labels (``1c`` .. ``4g4c``) and, per series, the speedups (NaN where
    the series has no such run)."""
    sp = fig5_speedups(data, machine)
    labels, series = [], {"alone": [], **{p: [] for p in FIG5_STEALING}}
    combos = [(0, c) for c in range(1, 5)] + [(g, 0) for g in range(1, 5)]
    combos += [(g, c) for g in range(1, 5) for c in range(1, 5)]
    for g, c in combos:
        label = (f"{g}g" if g else "") + (f"{c}c" if c else "")
        if g and c:
            vals = {p: sp.get(f"{machine}.{g}g{c}c.{p}", np.nan) for p in FIG5_STEALING}
            if all(np.isnan(v) for v in vals.values()):
                continue
            series["alone"].append(np.nan)
            for p in FIG5_STEALING:
                series[p].append(vals[p])
        else:
            v = sp.get(f"{machine}.{g}g{c}c.work_stealing", np.nan)
            if np.isnan(v):
                continue
            series["alone"].append(v)
            for p in FIG5_STEALING:
                series[p].append(np.nan)
        labels.append(label)
    return labels, series


def plot_fig5(data: PartData, machine: str = FOUR_GPU_MACHINE, ax=None):
    """Fig 5: speedup against one CPU core of every CPU/GPU combination."""
    plt = _pyplot()
    labels, series = fig5_layout(data, machine)
    fig = ax.figure if ax is not None else plt.figure(figsize=(12, 4.8))
    ax = ax if ax is not None else fig.add_subplot()
    x = np.arange(len(labels))
    ax.bar(x, series["alone"], 0.7, color="tab:grey", label="CPUs or GPUs alone")
    for i, p in enumerate(FIG5_STEALING):
        ax.bar(x + (i - 0.5) * 0.4, series[p], 0.4, label=f"GPUs + CPUs, {p.replace('_', ' ')}")
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_xlabel("g: GPUs, c: CPU cores computing (plus one driver core per GPU)")
    ax.set_ylabel("speedup vs one CPU core")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Fig 5: independent objects on 4 GPUs and 8 cores")
    fig.tight_layout()
    return fig


def plot_link_bytes(runs: dict[str, dict[str, float]], title: str, ax=None):
    """Megabytes per link direction (``linkname:h2d``) for each run label."""
    plt = _pyplot()
    fig = ax.figure if ax is not None else plt.figure(figsize=(10, 4.5))
    ax = ax if ax is not None else fig.add_subplot()
    links = sorted({k for v in runs.values() for k in v})
    width = 0.8 / max(1, len(runs))
    for i, (label, by_link) in enumerate(runs.items()):
        ax.bar(np.arange(len(links)) + (i - (len(runs) - 1) / 2) * width,
               [by_link.get(k, 0.0) / 1e6 for k in links], width, label=label)
    ax.set_xticks(range(len(links)), links, rotation=30, fontsize=8, ha="right")
    ax.set_ylabel("MB over the whole run")
    # Below the link names, where it hides no bar.
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.32), ncol=2,
              frameon=False)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _link_runs(data: PartData, points: list[Point]) -> dict[str, dict[str, float]]:
    return {f"{p.gpus}g{p.cpus}c {p.policy}": data.link_bytes.get(p.key, {}) for p in points
            if p.key in data.link_bytes}


def draw_all(parts: dict[str, PartData], summary: dict | None, folder: str | Path, *,
             progress: bool = False) -> list[Path]:
    """Every figure of the reproduction into ``folder``; returns the files."""
    from tqdm import tqdm

    folder = Path(folder)
    jobs = [
        ("fig3", lambda: plot_speedup_per_iteration(
            parts["fig3"], "Fig 3: 64 FEM objects falling, speedup per iteration")),
        ("heterogeneous", lambda: plot_speedup_per_iteration(
            parts["heterogeneous"], "Heterogeneous objects (half FEM, half springs), speedup "
            "per iteration")),
        ("fig4b", lambda: plot_fig4b(parts["fig4b-small"], parts["fig4b-large"])),
        ("fig5", lambda: plot_fig5(parts["fig5"])),
        ("link-bytes", lambda: _draw_links(parts)),
    ]
    files: list[Path] = []
    for name, draw in tqdm(jobs, desc="figures", unit="figure", disable=not progress,
                           dynamic_ncols=True):
        files += save(draw(), folder, name)
    return files


def _draw_links(parts: dict[str, PartData]):
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 6.4))
    m4 = FOUR_GPU_MACHINE
    plot_link_bytes(_link_runs(parts["fig3"], [Point(FIG3_MACHINE, g, 0, "work_stealing")
                                               for g in FIG3_GPUS]),
                    "Fig 3 scene, work stealing", ax=axes[0])
    both = {f"{size} {k}": v for size in ("small", "large")
            for k, v in _link_runs(parts[f"fig4b-{size}"],
                                   [Point(m4, 4, 0, p) for p in FIG4B_POLICIES]).items()}
    plot_link_bytes(both, "Fig 4b, 4 GPUs", ax=axes[1])
    plot_link_bytes(_link_runs(parts["fig5"], [Point(m4, 4, 4, p) for p in FIG5_STEALING]),
                    "Fig 5, 4 GPUs + 4 CPUs", ax=axes[2])
    fig.tight_layout()
    return fig


def draw_gantt(run_dir: str | Path, iteration: int, folder: str | Path) -> list[Path]:
    """The Gantt chart of ``iteration`` of a results folder, into ``folder``.

    The charts of other iterations are removed from ``folder``: a rerun into
    a reproduce folder whose least efficient iteration has moved would
    otherwise leave a chart of an earlier model beside the current one."""
    from simsched.experiments.gantt import save_gantt

    stem = f"gantt-{iteration}"
    for old in Path(folder).glob("gantt-*"):
        if old.stem != stem and old.suffix in (".png", ".svg"):
            old.unlink()
    return save_gantt(run_dir, iteration, Path(folder) / stem)
