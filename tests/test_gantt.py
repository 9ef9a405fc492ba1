"""Gantt chart of one iteration: partition runs per PU, transfers and steals marked."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
from test_simulate import write_scenario, write_trace

from simsched.errors import ConfigError
from simsched.experiments.gantt import object_spans, partition_runs, plot_gantt, save_gantt
from simsched.experiments.results import load_run, write_run
from simsched.experiments.simulate import RunConfig, simulate
from simsched.scenario import load_scenario

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gantt")
    path = write_scenario(tmp, steps=2, objects=12)
    mp = pytest.MonkeyPatch()
    mp.setenv("SIMSCHED_CACHE", str(tmp / "cache"))
    write_trace(load_scenario(path), tmp / "cache", pairs_at=lambda s: [(0, 1), (1, 2), (5, 6)])
    sim = simulate(RunConfig(str(path), "gtx295-dual-nehalem-2010", 4, 4, "work_stealing"))
    mp.undo()
    return write_run(sim, tmp / "run")


def test_partition_runs_cover_every_task_once(run_dir):
    tables = load_run(run_dir)
    runs = partition_runs(tables, 1)
    t = tables.tasks
    sel = t["iteration"] == 1
    # every partition runs on one PU, in one run or, where a copy held its
    # GPU's context, in several (tasks back to back within each)
    assert set(runs["partition"].tolist()) == set(t["partition"][sel].tolist())
    assert len(runs["partition"]) >= len(np.unique(t["partition"][sel]))
    busy = (runs["end_s"] - runs["start_s"]).sum()
    assert busy == pytest.approx((t["end_s"][sel] - t["start_s"][sel]).sum())
    for p in range(len(tables.pu_names)):  # no overlap on a PU
        mine = np.argsort(runs["start_s"][runs["pu"] == p])
        s, e = runs["start_s"][runs["pu"] == p][mine], runs["end_s"][runs["pu"] == p][mine]
        assert np.all(s[1:] >= e[:-1] - 1e-12)


def test_chart_draws_one_bar_per_partition_run_and_marks(run_dir):
    tables = load_run(run_dir)
    fig = plot_gantt(tables, 1)
    ax = fig.axes[0]
    from matplotlib.collections import PolyCollection

    bars = [c for c in ax.collections if isinstance(c, PolyCollection)]
    n_rects = sum(len(c.get_paths()) for c in bars)
    runs = partition_runs(tables, 1)
    n_tr = int((tables.transfers["iteration"] == 1).sum())
    assert n_rects == len(runs["pu"]) + n_tr
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == tables.pu_names
    n_steals = int(((tables.decisions["iteration"] == 1)
                    & (tables.decisions["kind"] == "steal")).sum())
    assert n_steals > 0 and n_tr > 0  # the run steals and copies: the marks are drawn
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert (len(marks[0].get_xdata()) if marks else 0) == n_steals
    assert f"{n_steals} steals" in ax.get_title()


def test_save_png_and_svg(run_dir):
    files = save_gantt(run_dir, -1)
    assert [f.name for f in files] == ["gantt-1.png", "gantt-1.svg"]
    assert files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in files[1].read_text()[:500]


def test_an_out_with_an_extension_names_the_pair(run_dir, tmp_path):
    # chart.png and chart.svg, not chart.png.png; another suffix stays in the name
    assert [f.name for f in save_gantt(run_dir, 0, tmp_path / "chart.png")] == ["chart.png",
                                                                                "chart.svg"]
    assert [f.name for f in save_gantt(run_dir, 0, tmp_path / "it.0")] == ["it.0.png",
                                                                           "it.0.svg"]


def test_a_rerun_replaces_the_chart_of_another_iteration(run_dir, tmp_path):
    from simsched.experiments.figures import draw_gantt

    for name in ("gantt-7.png", "gantt-7.svg", "gantt-1.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"old")
    files = draw_gantt(run_dir, 1, tmp_path)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["gantt-1.png", "gantt-1.svg",
                                                          "notes.txt"]
    assert files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_zoom_holds_the_stretch_with_the_most_steals():
    from simsched.experiments.gantt import zoom_window
    from simsched.experiments.results import RunTables

    def tables(times, makespan=1.2):
        n = len(times)
        decisions = {"iteration": np.zeros(n, dtype=int), "kind": np.array(["steal"] * n),
                     "time_s": np.array(times, dtype=float), "pu": np.zeros(n, dtype=int)}
        return RunTables({}, {"makespan_s": np.array([makespan])}, {}, {}, decisions)

    # a twelfth of 1.2 s is 0.1 s: [0.5, 0.6) holds three steals, any other two or fewer
    assert zoom_window(tables([0.1, 0.15, 0.5, 0.52, 0.55, 0.9]), 0) == pytest.approx((0.5, 0.6))
    # never past the end of the iteration
    assert zoom_window(tables([1.15, 1.18]), 0) == pytest.approx((1.1, 1.2))


def test_a_stolen_partitions_copies_are_orange_the_others_black(run_dir):
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba

    from simsched.experiments.gantt import STOLEN_COPY

    tables = load_run(run_dir)
    tr = tables.transfers
    sel = tr["iteration"] == 1
    stolen = int(np.sum(sel & (tr["stolen"] == True)))  # noqa: E712
    assert 0 < stolen < int(np.sum(sel))  # the run has both kinds

    def rects(colour):
        ax = plot_gantt(tables, 1, zoom=False).axes[0]
        return sum(len(c.get_paths()) for c in ax.collections if isinstance(c, PolyCollection)
                   and tuple(c.get_facecolor()[0]) == to_rgba(colour))

    assert rects(STOLEN_COPY) == stolen
    assert rects("black") == int(np.sum(sel)) - stolen


def test_the_chart_names_the_run_and_zooms_in_a_second_panel(run_dir):
    fig = plot_gantt(load_run(run_dir), 1)
    whole, zoom = fig.axes
    assert whole.get_title().startswith("tiny on gtx295-dual-nehalem-2010 (4 GPUs + 4 CPUs), "
                                        "work stealing\niteration 1: ")
    assert zoom.get_title().startswith("zoom: ")
    lo, hi = zoom.get_xlim()
    assert 0 <= lo < hi <= whole.get_xlim()[1]
    assert plot_gantt(load_run(run_dir), 1, zoom=False).axes[1:] == []


def test_drawing_files_from_a_notebook_keeps_its_backend(run_dir, tmp_path, monkeypatch):
    import sys
    import types

    monkeypatch.setitem(sys.modules, "ipykernel", types.ModuleType("ipykernel"))
    matplotlib.use("svg")  # stands for the kernel's inline backend
    try:
        save_gantt(run_dir, 0, tmp_path / "g")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use("Agg")


def test_bad_iteration(run_dir):
    with pytest.raises(ConfigError, match="out of range"):
        save_gantt(run_dir, 5)


def test_object_spans_join_a_stalled_partitions_bars_for_its_label():
    # object 3 runs, stalls, runs again; then object 5; then 3 once more
    bars = [(4.0, 1.0), (0.0, 1.0), (1.5, 2.0), (6.0, 0.5)]
    assert object_spans(bars, [5, 3, 3, 3]) == [(0.0, 3.5, 3), (4.0, 1.0, 5), (6.0, 0.5, 3)]
    assert object_spans([], []) == []
