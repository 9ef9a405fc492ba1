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
#: How the paper's own numbers are drawn beside ours: black, dashed or starred.
PAPER = {"color": "black", "lw": 1.0}


def _pyplot():
    from simsched.plotting import pyplot

    return pyplot()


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
                               gpus: Iterable[int] = FIG3_GPUS, ax=None,
                               paper: dict[str, float] | None = None):
    """Fig 3: per-iteration speedup of each GPU count against one GPU, and the
    colliding pairs (right axis).  Returns the figure.

    paper: the published 8-GPU numbers to mark, any of ``average`` (dotted
    line), ``no_collision`` (dashed line), ``worst`` = (iteration,
    efficiency) (a star at speedup 8 x efficiency) and ``pairs`` (a dotted
    line on the pairs' axis).
    """
    plt = _pyplot()
    gpus = tuple(gpus)  # walked twice: the curves, then the paper's marks
    fig = ax.figure if ax is not None else plt.figure(figsize=(9, 5.6))
    ax = ax if ax is not None else fig.add_subplot()
    one = data.times(Point(machine, 1, 0, "work_stealing"))
    for g in gpus:
        sp = per_iteration_speedup(one, data.times(Point(machine, g, 0, "work_stealing")))
        ax.plot(np.arange(len(sp)), sp, lw=1.2, label=f"{g} GPU{'s' if g > 1 else ''} "
                f"(mean {sp.mean():.2f})")
    paper = paper or {}
    top_gpus = max(gpus)
    if "no_collision" in paper:
        ax.axhline(paper["no_collision"], ls="--", **PAPER,
                   label=f"paper, {top_gpus} GPUs without collisions: {paper['no_collision']:g}")
    if "average" in paper:
        ax.axhline(paper["average"], ls=":", **PAPER,
                   label=f"paper, {top_gpus} GPUs on average: {paper['average']:g}")
    if "worst" in paper:
        it, eff = paper["worst"]
        ax.plot([it], [top_gpus * eff], "*", color="black", ms=10, linestyle="none",
                label=f"paper, worst point: {eff:.0%} efficiency at iteration {it:g}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("speedup vs one GPU")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    right = ax.twinx()
    right.fill_between(np.arange(len(data.pairs)), data.pairs, step="mid", color="grey",
                       alpha=0.25, label="colliding pairs")
    if "pairs" in paper:
        right.axhline(paper["pairs"], ls=":", color="dimgrey", lw=1.0,
                      label=f"paper, colliding pairs at the peak: {paper['pairs']:g}")
    right.set_ylabel("colliding pairs")
    peak = max(int(np.max(data.pairs, initial=0)), int(paper.get("pairs", 0)))
    right.set_ylim(bottom=0, top=max(1, peak) * 2.2)
    # The curves over the pairs' shading, not under it (a twin axis draws on top).
    ax.set_zorder(right.get_zorder() + 1)
    ax.patch.set_visible(False)
    from matplotlib.ticker import MaxNLocator

    right.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count
    lines, labels = ax.get_legend_handles_labels()
    l2, lab2 = right.get_legend_handles_labels()
    # Below the axes, where no curve runs.
    ax.legend(lines + l2, labels + lab2, loc="upper center", bbox_to_anchor=(0.5, -0.14),
              fontsize=8, ncol=3, frameon=False)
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
    ax.set_xticks(range(2), [f"{name} blocks" + (f" ({_sizes(d.particles)} particles)"
                                                   if d.particles else "")
                             for name, d in (("small", small), ("large", large))])
    ax.set_ylabel("mean time per iteration (ms)")
    ax.set_ylim(0, ax.get_ylim()[1] * 1.25)  # linear from zero; room for the legend
    ax.legend(fontsize=8, loc="upper center", ncol=len(FIG4B_POLICIES))
    ax.set_title("Fig 4b: 30 blocks in 12 bars on 4 GPUs")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _sizes(particles: tuple[int, int]) -> str:
    lo, hi = particles
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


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


def plot_fig5(data: PartData, machine: str = FOUR_GPU_MACHINE, ax=None,
              paper: dict[str, float] | None = None):
    """Fig 5: speedup against one CPU core of every CPU/GPU combination.

    paper: the published speedups to star over their bars, any of ``4c``,
    ``4g`` and ``4g4c`` (priority stealing); with ``4g4c`` a bar marks the
    sum of the simulated 4 CPUs and 4 GPUs alone, which §6.3's cooperative
    speedup exceeds.
    """
    plt = _pyplot()
    labels, series = fig5_layout(data, machine)
    fig = ax.figure if ax is not None else plt.figure(figsize=(12, 4.8))
    ax = ax if ax is not None else fig.add_subplot()
    x = np.arange(len(labels))
    ax.bar(x, series["alone"], 0.7, color="tab:grey", label="CPUs or GPUs alone")
    offset = {}
    for i, p in enumerate(FIG5_STEALING):
        offset[p] = (i - 0.5) * 0.4
        ax.bar(x + offset[p], series[p], 0.4, label=f"GPUs + CPUs, {p.replace('_', ' ')}")
    paper = paper or {}
    starred = [(labels.index(k), offset["priority_stealing"] if k == "4g4c" else 0.0, v)
               for k, v in paper.items() if k in labels]
    if starred:
        ax.plot([i + dx for i, dx, _ in starred], [v for _, _, v in starred], "*",
                color="black", ms=10, linestyle="none",
                label="paper: " + ", ".join(f"{k} {v:g}" for k, v in paper.items()
                                            if k in labels))
    if "4g4c" in paper and {"4c", "4g", "4g4c"} <= set(labels):
        total = series["alone"][labels.index("4c")] + series["alone"][labels.index("4g")]
        i = labels.index("4g4c")
        ax.hlines(total, i - 0.45, i + 0.45, color="black", ls="--", lw=1.2,
                  label=f"4c + 4g alone, simulated: {total:.1f} (cooperative above it)")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_xlabel("g: GPUs, c: CPU cores computing (plus one driver core per GPU)")
    ax.set_ylabel("speedup vs one CPU core")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Fig 5: independent objects on 4 GPUs and 8 cores")
    fig.tight_layout()
    return fig


def plot_link_bytes(runs: dict[str, dict[str, float]], title: str, ax=None, *,
                    iterations: int = 1, colours: dict[str, str] | None = None,
                    hatches: dict[str, str] | None = None,
                    link_gpus: dict[str, tuple[int, ...]] | None = None):
    """Megabytes per iteration over each link direction (``linkname:h2d``) for
    each run label, on a log axis (a static partition's few MB beside
    round-robin's thousands).  iterations: the runs' iteration count (the
    bytes are over the whole run); colours, hatches: per run label;
    link_gpus: the GPUs behind each link, for its label."""
    plt = _pyplot()
    fig = ax.figure if ax is not None else plt.figure(figsize=(10, 4.5))
    ax = ax if ax is not None else fig.add_subplot()
    links = sorted({k for v in runs.values() for k in v})
    width = 0.8 / max(1, len(runs))
    for i, (label, by_link) in enumerate(runs.items()):
        mb = [by_link.get(k, 0.0) / 1e6 / max(1, iterations) for k in links]
        bars = ax.bar(np.arange(len(links)) + (i - (len(runs) - 1) / 2) * width, mb, width,
                      label=label, color=(colours or {}).get(label),
                      hatch=(hatches or {}).get(label), edgecolor="white", linewidth=0.5)
        ax.bar_label(bars, labels=[f"{v:.3g}" if v else "0" for v in mb], fontsize=7,
                     rotation=90, padding=2)
    ax.set_xticks(range(len(links)), [_link_label(k, link_gpus or {}) for k in links],
                  fontsize=8)
    ax.set_yscale("log")
    ax.set_ylim(top=ax.get_ylim()[1] * 8)  # room for the value labels
    ax.set_ylabel("MB per iteration (log)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title(f"{title} (mean of {iterations} iterations)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _link_label(channel: str, link_gpus: dict[str, tuple[int, ...]]) -> str:
    link, _, way = channel.rpartition(":")
    gpus = link_gpus.get(link)
    behind = f"\n(GPUs {gpus[0]}-{gpus[-1]})" if gpus and len(gpus) > 1 else (
        f"\n(GPU {gpus[0]})" if gpus else "")
    return f"{link}{behind}\n" + {"h2d": "host to GPU", "d2h": "GPU to host"}.get(way, way)


def _link_runs(data: PartData, points: list[Point]) -> dict[str, dict[str, float]]:
    return {_run_label(p): data.link_bytes.get(p.key, {}) for p in points
            if p.key in data.link_bytes}


def _run_label(p: Point) -> str:
    pus = " + ".join(x for x in (f"{p.gpus} GPU{'s' * (p.gpus > 1)}" if p.gpus else "",
                                 f"{p.cpus} CPU{'s' * (p.cpus > 1)}" if p.cpus else "") if x)
    return f"{pus}, {p.policy.replace('_', ' ')}"


def draw_all(parts: dict[str, PartData], summary: dict | None, folder: str | Path, *,
             progress: bool = False) -> list[Path]:
    """Every figure of the reproduction into ``folder``; returns the files."""
    from tqdm import tqdm

    from simsched.experiments.published import value

    def paper_value(key: str) -> float:
        return value(key).value

    folder = Path(folder)
    jobs = [
        ("fig3", lambda: plot_speedup_per_iteration(
            parts["fig3"], "Fig 3: 64 FEM objects falling, speedup per iteration",
            paper={"no_collision": paper_value("fig3_gpu8_speedup_no_collision"),
                   "average": paper_value("fig3_gpu8_average_speedup"),
                   "worst": (paper_value("fig3_gpu8_worst_iteration"),
                             paper_value("fig3_gpu8_worst_efficiency")),
                   "pairs": paper_value("fig3_max_colliding_pairs")})),
        ("heterogeneous", lambda: plot_speedup_per_iteration(
            parts["heterogeneous"], "Heterogeneous objects (half FEM, half springs), speedup "
            "per iteration",
            paper={"average": paper_value("heterogeneous_gpu8_average_speedup")})),
        ("fig4b", lambda: plot_fig4b(parts["fig4b-small"], parts["fig4b-large"])),
        ("fig5", lambda: plot_fig5(parts["fig5"], paper={
            "4c": paper_value("fig5_cpu4_speedup"), "4g": paper_value("fig5_gpu4_speedup"),
            "4g4c": paper_value("fig5_gpu4_cpu4_priority_speedup")})),
        ("link-bytes", lambda: _draw_links(parts)),
    ]
    files: list[Path] = []
    for name, draw in tqdm(jobs, desc="figures", unit="figure", disable=not progress,
                           dynamic_ncols=True):
        files += save(draw(), folder, name)
    return files


def _draw_links(parts: dict[str, PartData]):
    from simsched.machine.profile import load_profile

    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(11, 12))
    m4 = FOUR_GPU_MACHINE
    behind = {m: {lk.name: lk.gpus for lk in load_profile(m).links}
              for m in (FIG3_MACHINE, m4)}
    cycle = [f"C{i}" for i in range(10)]

    def its(data: PartData) -> int:
        return len(next(iter(data.makespans.values()), ()))

    fig3 = _link_runs(parts["fig3"], [Point(FIG3_MACHINE, g, 0, "work_stealing")
                                      for g in FIG3_GPUS])
    plot_link_bytes(fig3, "Fig 3 scene, work stealing", ax=axes[0], iterations=its(parts["fig3"]),
                    link_gpus=behind[FIG3_MACHINE])
    # Fig 4b: each policy in its colour of fig4b, the large blocks hatched
    both, colours, hatches = {}, {}, {}
    for size in ("small", "large"):
        for i, pol in enumerate(FIG4B_POLICIES):
            pt = Point(m4, 4, 0, pol)
            if pt.key in parts[f"fig4b-{size}"].link_bytes:
                label = f"{size} blocks, {pol.replace('_', ' ')}"
                both[label] = parts[f"fig4b-{size}"].link_bytes[pt.key]
                colours[label], hatches[label] = cycle[i], ("//" if size == "large" else None)
    plot_link_bytes(both, "Fig 4b, 4 GPUs", ax=axes[1], iterations=its(parts["fig4b-small"]),
                    colours=colours, hatches=hatches, link_gpus=behind[m4])
    fig5, colours5 = {}, {}
    for i, pol in enumerate(FIG5_STEALING):  # the colours of fig5's mixes
        pt = Point(m4, 4, 4, pol)
        if pt.key in parts["fig5"].link_bytes:
            fig5[_run_label(pt)], colours5[_run_label(pt)] = parts["fig5"].link_bytes[pt.key], \
                cycle[i]
    plot_link_bytes(fig5, "Fig 5, 4 GPUs + 4 CPUs", ax=axes[2], iterations=its(parts["fig5"]),
                    colours=colours5, link_gpus=behind[m4])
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
