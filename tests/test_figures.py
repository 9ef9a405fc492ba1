"""Figures drawn from hand-made results: files written, curves carry the numbers."""

from __future__ import annotations

import numpy as np
import pytest
from test_summary import D, Q, hand_made, k

from simsched.experiments import figures


@pytest.fixture
def parts():
    p = hand_made()
    for name in p:  # link bytes for the link figure
        p[name].link_bytes = {key: {"pcie0:h2d": 2e6, "pcie1:d2h": 1e6}
                              for key in p[name].makespans}
    for n in (2, 3):  # the rest of the CPUs-alone and GPUs-alone bars
        p["fig5"].makespans[k(D, 0, n)] = np.full(2, 29.0 / n)
        p["fig5"].makespans[k(D, n, 0)] = np.full(2, 29.0 / (5 * n))
    p["fig5"].makespans[k(D, 1, 0)] = np.full(2, 29.0 / 6)
    # Fig 3 series needs 2 and 4 GPUs too
    p["fig3"].makespans[k(Q, 2, 0)] = np.full(12, 4.0)
    p["fig3"].makespans[k(Q, 4, 0)] = np.array([2.0, 2, 4] + [2.0] * 9)
    p["heterogeneous"].makespans[k(Q, 2, 0)] = np.array([2.0, 3.0])
    p["heterogeneous"].makespans[k(Q, 4, 0)] = np.array([1.0, 2.0])
    return p


def test_fig3_curves_are_the_per_iteration_speedups(parts):
    fig = figures.plot_speedup_per_iteration(parts["fig3"], "t")
    ax = fig.axes[0]
    ys = {line.get_label().split(" (")[0]: line.get_ydata().tolist() for line in ax.lines}
    assert ys["1 GPU"] == [1.0] * 12
    assert ys["2 GPUs"] == [2.0] * 12
    assert ys["4 GPUs"] == [4.0, 4.0, 2.0] + [4.0] * 9
    assert ys["8 GPUs"] == pytest.approx([8.0, 4.0, 2.0] + [8.0] * 8 + [7.0])
    assert fig.axes[1].get_ylabel() == "colliding pairs"


def test_fig5_layout_lists_every_combination(parts):
    labels, series = figures.fig5_layout(parts["fig5"])
    assert labels[:8] == ["1c", "2c", "3c", "4c", "1g", "2g", "3g", "4g"]
    assert labels[8:] == [f"{g}g{c}c" for g in range(1, 5) for c in range(1, 5)]
    assert series["alone"][3] == pytest.approx(3.5) and series["alone"][7] == pytest.approx(22)
    assert np.isnan(series["alone"][-1])
    assert series["priority_stealing"][-1] == pytest.approx(29.0)
    assert series["work_stealing"][-1] == pytest.approx(20.0)
    assert all(np.isnan(series["work_stealing"][:8]))


def test_fig4b_bars_are_milliseconds_per_policy(parts):
    fig = figures.plot_fig4b(parts["fig4b-small"], parts["fig4b-large"])
    heights = sorted(round(p.get_height(), 6) for p in fig.axes[0].patches)
    assert heights == sorted([3000.0, 2500.0, 2000.0, 1000.0, 2000.0, 2000.0, 3000.0, 1000.0])


def test_draw_all_writes_png_and_svg(parts, tmp_path):
    files = figures.draw_all(parts, None, tmp_path)
    names = sorted(f.name for f in files)
    stems = ("fig3", "fig4b", "fig5", "heterogeneous", "link-bytes")
    assert names == sorted(f"{s}.{ext}" for s in stems for ext in ("png", "svg"))
    for f in files:
        head = f.read_bytes()[:200]
        assert head.startswith(b"\x89PNG") if f.suffix == ".png" else b"<svg" in f.read_bytes()


def test_link_bytes_in_megabytes(parts):
    fig = figures.plot_link_bytes({"run": {"pcie0:h2d": 2e6, "pcie1:d2h": 5e5}}, "t")
    assert [p.get_height() for p in fig.axes[0].patches] == [2.0, 0.5]
    assert "MB" in fig.axes[0].get_ylabel()


def test_link_bytes_per_iteration_on_a_log_axis(parts):
    fig = figures.plot_link_bytes({"run": {"pcie0:h2d": 2e6, "pcie1:d2h": 5e5}}, "t",
                                  iterations=4, link_gpus={"pcie0": (0, 1)})
    ax = fig.axes[0]
    assert [p.get_height() for p in ax.patches] == [0.5, 0.125]
    assert ax.get_yscale() == "log" and "mean of 4 iterations" in ax.get_title()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["pcie0\n(GPUs 0-1)\nhost to GPU",
                                                            "pcie1\nGPU to host"]
    assert figures._link_label("l:d2h", {"l": (3,)}) == "l\n(GPU 3)\nGPU to host"


def test_fig3_marks_the_papers_numbers_beside_the_curves(parts):
    paper = {"no_collision": 7.0, "average": 5.3, "worst": (260.0, 0.5), "pairs": 60.0}
    fig = figures.plot_speedup_per_iteration(parts["fig3"], "t", paper=paper)
    ax, right = fig.axes
    marks = {line.get_label(): line for line in ax.lines if line.get_label().startswith("paper")}
    assert marks["paper, 8 GPUs without collisions: 7"].get_ydata()[0] == 7.0
    assert marks["paper, 8 GPUs on average: 5.3"].get_ydata()[0] == 5.3
    star = marks["paper, worst point: 50% efficiency at iteration 260"]
    assert (star.get_xdata()[0], star.get_ydata()[0]) == (260.0, 4.0)  # 8 GPUs x 50 %
    assert [ln.get_ydata()[0] for ln in right.lines] == [60.0]
    assert ax.get_zorder() > right.get_zorder()  # the curves over the pairs' shading


def test_fig5_stars_the_papers_bars_and_marks_the_sum_of_the_parts(parts):
    fig = figures.plot_fig5(parts["fig5"], paper={"4c": 3.5, "4g": 22.0, "4g4c": 29.0})
    ax = fig.axes[0]
    labels, _ = figures.fig5_layout(parts["fig5"])
    star = next(ln for ln in ax.lines if ln.get_label().startswith("paper"))
    mix = labels.index("4g4c") + 0.2  # the priority-stealing bar of the pair
    assert star.get_xdata().tolist() == pytest.approx([3, 7, mix])
    assert star.get_ydata().tolist() == [3.5, 22.0, 29.0]
    (total,) = [c for c in ax.collections if c.get_label().startswith("4c + 4g alone")]
    assert total.get_segments()[0][:, 1].tolist() == pytest.approx([25.5, 25.5])  # 3.5 + 22
