"""Sweeps over seeds (``--seeds``): a seed axis of the cross product, and
the spread of each configuration over its seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_simulate import write_scenario, write_trace
from test_sweep import MACHINE, makespans

from simsched.errors import ConfigError
from simsched.experiments.simulate import RunConfig, simulate
from simsched.experiments.sweep import parse_counts, plan_sweep, sweep
from simsched.scenario import load_scenario


@pytest.fixture
def five(tmp_path, cache_dir):
    """Five objects on 2 GPUs + 2 CPUs: a schedule that each of the seeds below changes."""
    path = write_scenario(tmp_path, steps=3, objects=5)
    write_trace(load_scenario(path), cache_dir)
    return path


def seeds_plan(scenario, seeds, policies=("work_stealing",)):
    return plan_sweep(str(scenario), gpus=[2], cpus=[2], policies=list(policies),
                      machines=[MACHINE], seeds=seeds)


def test_a_seed_axis_runs_each_point_as_the_one_seed_run_of_that_seed(five, tmp_path):
    plan = seeds_plan(five, [5, 7, 11])
    assert [p.key for p, _ in plan] == [f"{MACHINE}.2g2c.work_stealing.s{s}" for s in (5, 7, 11)]
    assert {p.configuration for p, _ in plan} == {f"{MACHINE}.2g2c.work_stealing"}
    assert [r.seed for _, r in plan] == [5, 7, 11]
    out = tmp_path / "seeds"
    res = sweep(plan, out, jobs=1, progress=False)
    runs = {s: makespans(out, f"{MACHINE}.2g2c.work_stealing.s{s}") for s in (5, 7, 11)}
    for s in (5, 11):
        alone = simulate(RunConfig(str(five), MACHINE, 2, 2, "work_stealing", seed=s))
        np.testing.assert_array_equal(runs[s], alone.result.makespans_s)
    assert len({tuple(m) for m in runs.values()}) == 3  # each seed its own schedule
    rows = (out / "summary.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert [r.split(",")[header.index("seed")] for r in rows[1:]] == ["5", "7", "11"]
    index = json.loads((out / "sweep.json").read_text())
    assert index["identity"]["seed"] == "per point"
    assert [p["seed"] for p in index["points"]] == [5, 7, 11]
    assert res.summaries.keys() == {p.key for p, _ in plan}


def test_seed_spread_is_the_mean_std_and_range_over_the_finished_seeds():
    from simsched.experiments.sweep import SweepPoint, seed_spread

    points = [SweepPoint("m", 1, 0, "ws", seed=s) for s in (1, 2, 3)]
    points += [SweepPoint("m", 2, 0, "ws", seed=s) for s in (1, 2)]
    summaries = {points[0].key: {"makespan_mean_s": 1.0},
                 points[1].key: {"makespan_mean_s": 2.0},
                 points[2].key: {"makespan_mean_s": 4.0}}
    spread = seed_spread(points, summaries)
    assert spread["m.1g0c.ws"] == {"seeds": 3, "mean_s": 7 / 3,
                                   "std_s": pytest.approx(np.sqrt(7 / 3)),
                                   "min_s": 1.0, "max_s": 4.0}
    assert spread["m.2g0c.ws"] is None  # no seed of it finished
    one = seed_spread(points[:1], summaries)["m.1g0c.ws"]
    assert one["seeds"] == 1 and one["std_s"] == 0.0


def test_a_seed_sweep_takes_more_seeds_later_but_never_a_one_seed_sweep(five, tmp_path):
    out = tmp_path / "seeds"
    sweep(seeds_plan(five, [1, 2]), out, jobs=1, progress=False)
    more = sweep(seeds_plan(five, [1, 2, 3]), out, jobs=1, progress=False)
    assert more.ran == [f"{MACHINE}.2g2c.work_stealing.s3"] and len(more.skipped) == 2
    one = plan_sweep(str(five), gpus=[2], cpus=[2], policies=["work_stealing"],
                     machines=[MACHINE], seed=1)
    with pytest.raises(ConfigError, match="a seed per point was written here, this one has one "
                                          r"seed \(--seeds, or reproduce --executions, differ\)"):
        sweep(one, out, jobs=1, progress=False)


@pytest.mark.parametrize("kwargs, match", [
    pytest.param(dict(seeds=[1], seed=2), "--seeds: .*not both", id="seed and seeds"),
    pytest.param(dict(seeds=[]), "--seeds: needs at least one value", id="no seed"),
    pytest.param(dict(seeds=[3, 3]), r"\.s3 appears twice", id="repeated seed"),
])
def test_a_bad_seed_axis_is_refused_before_anything_runs(five, kwargs, match):
    args = dict(gpus=[1], cpus=[0], policies=["work_stealing"], machines=[MACHINE]) | kwargs
    with pytest.raises(ConfigError, match=match):
        plan_sweep(str(five), **args)
    with pytest.raises(ConfigError, match="seeds must be >= 0"):
        parse_counts("--seeds", "1,-2", "seeds")


def test_a_one_seed_sweep_lists_its_seed_for_every_point(five, tmp_path):
    plan = plan_sweep(str(five), gpus=[1, 2], cpus=[0], policies=["work_stealing"],
                      machines=[MACHINE], seed=99)
    out = tmp_path / "one"
    sweep(plan, out, jobs=1, progress=False)
    rows = (out / "summary.csv").read_text().splitlines()
    col = rows[0].split(",").index("seed")
    assert [r.split(",")[col] for r in rows[1:]] == ["99", "99"]
    assert {p["seed"] for p in json.loads((out / "sweep.json").read_text())["points"]} == {99}
    assert json.loads((out / "sweep.json").read_text())["identity"]["seed"] == 99


def test_sweep_bar_never_passes_its_total_from_fractional_moves(recwarn):
    # Three groups of 19 points report their share done in steps of a tenth:
    # summed as floats those moves overshoot 57 (tqdm then warns and shows a
    # negative time left); the bar sets its count from whole points instead.
    from simsched.experiments.sweep import _Bar

    bar = _Bar(57, 0, enabled=True)
    try:
        for g in range(3):
            key = (0, f"g{g}")
            for k in range(1, 10):
                bar.in_flight(key, 19 * k / 10)
                assert bar.tqdm.n <= 57
            bar.written(19, key)
        assert bar.tqdm.n == 57
    finally:
        bar.close()
    assert not [w for w in recwarn if "clamping" in str(w.message)]


def test_sweep_bar_counts_each_point_once(five, tmp_path, monkeypatch):
    # a group's points are counted when it is written, and its share in flight
    # is taken back then: whole points never exceed the points of the sweep
    from simsched.experiments import sweep as sweep_module

    bars = []

    class Recorded(sweep_module._Bar):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            bars.append(self)

    monkeypatch.setattr(sweep_module, "_Bar", Recorded)
    plan = plan_sweep(str(five), gpus=[1, 2], cpus=[0], policies=["work_stealing"],
                      machines=[MACHINE])
    sweep(plan, tmp_path / "out", jobs=1, progress=False)
    (bar,) = bars
    assert bar.whole == len(plan) and bar.inflight == {}
    bar.in_flight(("x", "y"), 5.0)
    bar.written(10, ("x", "y"))
    assert bar.inflight == {} and bar.whole == len(plan) + 10
