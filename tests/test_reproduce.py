"""``simsched reproduce`` end to end at a tiny scale: every file, every key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from simsched.cli import main
from simsched.errors import ConfigError
from simsched.experiments import paper
from simsched.experiments.published import CLAIMS, VALUES
from simsched.experiments.reproduce import Sizes, plan, reproduce

TINY = Sizes(scale=0.01, steps=4)  # every object at the 27-particle minimum


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    root = tmp_path_factory.mktemp("reproduce")
    res = reproduce(root / "out", sizes=TINY, jobs=1, cache=root / "cache", whatif=False,
                    progress=False)
    return res


def test_every_output_file_exists(reproduced):
    out = reproduced.out
    assert (out / "summary.json").is_file() and (out / "report.md").is_file()
    for stem in ("fig3", "heterogeneous", "fig4b", "fig5", "link-bytes"):
        for ext in ("png", "svg"):
            assert (out / "figures" / f"{stem}.{ext}").stat().st_size > 0
    assert list((out / "figures").glob("gantt-*.png"))
    for part in paper.parts():
        sweep = json.loads((out / "sweeps" / part.name / "sweep.json").read_text())
        assert all(p["status"] == "done" for p in sweep["points"])
        assert len(sweep["points"]) == len({part.reference, *part.points})


def test_summary_has_every_published_value_and_claim(reproduced):
    s = json.loads((reproduced.out / "summary.json").read_text())
    assert set(s["values"]) == {v.key for v in VALUES}
    for key, v in s["values"].items():
        assert {"published", "simulated", "relative_error"} <= set(v), key
        assert isinstance(v["simulated"], float | int), key
        assert v["relative_error"] == pytest.approx((v["simulated"] - v["published"])
                                                    / v["published"]), key
    assert set(s["claims"]) == {c.key for c in CLAIMS}
    assert all(isinstance(c["holds"], bool) for c in s["claims"].values())
    assert s["config"]["scale"] == 0.01 and s["wall_s"]["total"] > 0


def test_report_table_lists_every_value_and_claim(reproduced):
    text = (reproduced.out / "report.md").read_text()
    for v in VALUES:
        assert f"| `{v.key}` |" in text
    for c in CLAIMS:
        assert f"| `{c.key}` |" in text
    assert "![fig3](figures/fig3.png)" in text


def test_report_names_the_parts_with_coarse_surfaces(reproduced):
    # at 27 particles an object's surface nodes are far wider apart than the
    # 3 cm contact distance, in every part with contacts; the bars have none
    from simsched.scenario import load_scenario

    s = reproduced.summary
    text = (reproduced.out / "report.md").read_text()
    contacts = {}
    for name, sc in s["config"]["scenarios"].items():
        contacts[name] = load_scenario(sc["file"]).contact.enabled
        if contacts[name]:
            assert sc["coarse_objects"] > 0, name
            assert f"- part `{name}`: {sc['coarse_objects']} objects have surface nodes" in text
        else:
            assert "coarse_objects" not in sc and f"- part `{name}`:" not in text, name
    assert contacts == {"fig3": True, "heterogeneous": True, "fig4b-small": False,
                        "fig4b-large": False, "fig5": True}


def test_report_says_the_whatif_runs_were_not_made(reproduced):
    text = (reproduced.out / "report.md").read_text()
    section = text.split("## What if")[1].split("## ")[0]
    assert reproduced.summary["config"]["whatif"] is False
    assert "Not run: `simsched reproduce --whatif`" in section
    # every run of the paper's parts, each against its part's named reference; no what-if run
    runs = text.split("## Every run")[1].split("## Where the time went")[0]
    assert "### fig3 (reference: `" in runs and "h100" not in runs


def test_report_says_what_ran_and_what_each_figure_shows(reproduced):
    text = (reproduced.out / "report.md").read_text()
    cfg = reproduced.summary["config"]["scenarios"]["fig3"]
    assert (f"| fig3 | `falling-objects.toml` | {cfg['steps']} | {cfg['scale']} | "
            f"{cfg['seed']} | {cfg['runs']} |") in text
    assert "Each point ran once, with its scenario's seed" in text
    figures = text.split("## Figures")[1].split("## What if")[0]
    assert figures.count("![") == figures.count("\n*") >= 5  # a caption under every figure
    assert "docs/reproduce.md" in text.split("## Where the simulation disagrees")[1]


def test_rerun_resumes_every_sweep(reproduced):
    again = reproduce(reproduced.out, sizes=TINY, jobs=1, cache=reproduced.out.parent / "cache",
                      whatif=False, progress=False)
    assert again.summary["values"] == reproduced.summary["values"]
    assert again.wall_s["sweeps"] < reproduced.wall_s["sweeps"]


@pytest.mark.parametrize("heavy_done", [False, True], ids=["physics still running",
                                                         "physics done first"])
def test_two_workers_overlap_the_heaviest_physics_and_give_the_same_results(
        reproduced, tmp_path, monkeypatch, heavy_done):
    # From an empty cache with two workers the heaviest scene records in the
    # background while the others are recorded, then swept on the other core,
    # the heaviest scene's sweep joining the pool once its physics is done
    # -- or, when it is done by then, every sweep runs on both: the same
    # numbers as one worker doing everything in turn.
    from concurrent.futures import Future

    import simsched.experiments.reproduce as reproduce_module

    calls: list[list[str]] = []
    real = reproduce_module.sweep_many
    sweeping = []
    real_done = Future.done

    def recording(specs, **kwargs):
        sweeping.append(True)  # from here on the futures tell the truth
        calls.append(([Path(s.out).name for s in specs], kwargs["jobs"],
                      [Path(s.out).name for s in kwargs.get("late", ())]))
        return real(specs, **kwargs)

    monkeypatch.setattr(reproduce_module, "sweep_many", recording)
    monkeypatch.setattr(Future, "done",
                        lambda self: real_done(self) if sweeping else heavy_done)
    res = reproduce(tmp_path / "out", sizes=TINY, jobs=2, cache=tmp_path / "cache",
                    whatif=False, progress=False)
    parts = [pp.part.name for pp in plan(TINY, whatif=False)]
    assert calls == ([(parts, 2, [])] if heavy_done else [(parts[1:], 2, parts[:1])])
    assert res.summary["values"] == reproduced.summary["values"]
    assert res.summary["claims"] == reproduced.summary["claims"]
    assert "traces.others" in res.wall_s
    assert set(res.summary["config"]["physics_wall_s"]) == {
        pp.scenario.name for pp in plan(TINY, whatif=False)}


def test_plan_resolves_the_whatif_runs_too():
    planned = plan(TINY, whatif=True)
    keys = {sp.key for pp in planned for sp, _ in pp.runs}
    assert f"{paper.WHATIF_MACHINE}.8g0c.work_stealing" in keys
    assert f"{paper.FOUR_GPU_MACHINE}.4g4c.heteroprio" in keys
    fig5 = next(pp for pp in planned if pp.part.name == "fig5")
    assert len(fig5.runs) == 40 + len(fig5.part.whatif)


@pytest.mark.parametrize("argv, match", [
    pytest.param(["reproduce", "--jobs", "0"], "--jobs: must be >= 1", id="no workers"),
    pytest.param(["reproduce", "--calibration", "nope.json"], "nope.json", id="no calibration"),
])
def test_cli_bad_input_is_one_line(argv, match, capsys, tmp_path):
    code = main([*argv, "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and match in err and "\n" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, whatif", [
    pytest.param(["reproduce"], False, id="full size: off by default"),
    pytest.param(["reproduce", "--quick"], True, id="quick: on by default"),
    pytest.param(["reproduce", "--whatif"], True, id="asked for"),
    pytest.param(["reproduce", "--quick", "--no-whatif"], False, id="refused"),
])
def test_whatif_flag_reaches_reproduce(argv, whatif, monkeypatch):
    import simsched.experiments.reproduce as module

    class Called(Exception):
        pass

    def fake(sizes, **kwargs):  # reproduce() plans its runs first: stop there
        raise Called(kwargs)

    monkeypatch.setattr(module, "plan", fake)
    with pytest.raises(Called) as call:
        main(argv)
    assert call.value.args[0]["whatif"] is whatif


def test_whatif_flags_exclude_each_other(capsys):
    assert main(["reproduce", "--whatif", "--no-whatif"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not allowed with argument --whatif" in err


def test_a_folder_holding_something_else_is_refused_before_any_physics(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("precious")
    assert main(["reproduce", "--quick", "--out", str(mine), "--cache",
                 str(tmp_path / "cache")]) == 2
    assert "holds no reproduce results" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    assert not (tmp_path / "cache").exists()


def test_a_folder_of_another_sweep_is_refused_before_any_physics(tmp_path):
    """From an empty cache the physics takes minutes: a part's folder that
    holds something else must stop the run before it, writing nothing."""
    cache = tmp_path / "cache"
    stray = tmp_path / "out" / "sweeps" / "fig3"
    stray.mkdir(parents=True)
    (stray / "notes.txt").write_text("not a sweep")
    with pytest.raises(ConfigError, match="fig3.*holds no sweep.json"):
        reproduce(tmp_path / "out", sizes=TINY, jobs=2, cache=cache, whatif=False,
                  progress=False)
    assert not cache.exists() or not any(cache.rglob("trace.json"))
    assert sorted(p.name for p in (tmp_path / "out" / "sweeps").iterdir()) == ["fig3"]


def test_several_executions_are_read_from_their_mean(tmp_path_factory):
    root = tmp_path_factory.mktemp("executions")
    res = reproduce(root / "out", sizes=TINY, jobs=1, cache=root / "cache", whatif=False,
                    progress=False, executions=2)
    s = res.summary
    assert s["config"]["executions"] == 2
    planned = plan(TINY, whatif=False, executions=2)
    for pp in planned:
        seeds = [pp.scenario.seed, pp.scenario.seed + 1]
        sweep = json.loads((res.out / "sweeps" / pp.part.name / "sweep.json").read_text())
        assert sweep["identity"]["seed"] == "per point"
        assert sorted({p["seed"] for p in sweep["points"]}) == seeds
        assert len(sweep["points"]) == 2 * len({pp.part.reference, *pp.part.points})
    # A mean over iterations of the mean over executions: the executions' mean.
    gpu8 = s["values"]["fig3_gpu8_time"]
    assert gpu8["simulated"] == pytest.approx(sum(gpu8["executions"]["values"]) / 2)
    assert gpu8["executions"]["min"] <= gpu8["simulated"] <= gpu8["executions"]["max"]
    assert all(c["executions"] == 2 and 0 <= c["holds_in"] <= 2 for c in s["claims"].values())
    text = (res.out / "report.md").read_text()
    assert "each of the 2 executions alone: range" in text and "of 2 executions)" in text


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_executions_must_be_a_positive_integer(bad):
    with pytest.raises(ConfigError, match="--executions: must be an integer >= 1"):
        plan(TINY, whatif=False, executions=bad)
