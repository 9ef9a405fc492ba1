"""Scenario files: the shipped scenes load; mistakes get one line naming file and key."""

import dataclasses

import numpy as np
import pytest

from simsched.errors import ConfigError
from simsched.physics.scenes import build_world
from simsched.scenario import (
    MIN_PARTICLES,
    BarsScene,
    FallingScene,
    IndependentScene,
    load_scenario,
    scenario_from_dict,
)

SHIPPED = ["falling-objects", "heterogeneous-objects", "bars-on-wall-small",
           "bars-on-wall-large", "independent-objects"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load(scenarios_dir, name):
    s = load_scenario(scenarios_dir / f"{name}.toml")
    assert s.name == name and s.solver.max_iterations == 25


def test_default_scene_is_the_papers():
    s = load_scenario("scenarios/falling-objects.toml")
    assert isinstance(s.scene, FallingScene)
    assert s.scene.objects == 64 and s.scene.particles_min == s.scene.particles_max == 3000


def test_bars_scene_has_30_blocks_in_12_bars_of_unequal_length():
    for size in ("small", "large"):
        s = load_scenario(f"scenarios/bars-on-wall-{size}.toml")
        assert isinstance(s.scene, BarsScene)
        assert len(s.scene.bar_blocks) == 12 and sum(s.scene.bar_blocks) == 30
        assert len(set(s.scene.bar_blocks)) > 1
    small = load_scenario("scenarios/bars-on-wall-small.toml").scene.block_particles
    large = load_scenario("scenarios/bars-on-wall-large.toml").scene.block_particles
    assert large > 5 * small


def test_scale_shrinks_particle_counts_only():
    full = load_scenario("scenarios/falling-objects.toml")
    small = load_scenario("scenarios/falling-objects.toml", scale=0.1)
    assert small.particles(3000) == 300 and small.particles(100) == MIN_PARTICLES
    assert small.scene == full.scene and small.time == full.time
    assert small.physics_dict()["scale"] == 0.1 != full.physics_dict()["scale"]


def base(**scene):
    return {"scene": {"kind": "falling", **scene}}


@pytest.mark.parametrize("data, key, message", [
    pytest.param({**base(), "colour": 3}, "colour", "unknown key", id="unknown top key"),
    pytest.param({**base(), "time": {"dt": 0.01}}, "time.dt", "unknown key", id="unknown key"),
    pytest.param({**base(), "time": {"dt_s": "fast"}}, "time.dt_s", "must be a number",
                 id="wrong type"),
    pytest.param({**base(), "time": {"steps": 2.5}}, "time.steps", "must be int",
                 id="float for int"),
    pytest.param({**base(), "solver": {"warm_start": 1}}, "solver.warm_start", "must be bool",
                 id="int for bool"),
    pytest.param({**base(), "material": {"young_Pa": 0}}, "material.young_Pa", "must be > 0",
                 id="E = 0"),
    pytest.param({**base(), "material": {"young_Pa": -1e5}}, "material.young_Pa", "> 0",
                 id="E < 0"),
    pytest.param({**base(), "material": {"poisson": 0.5}}, "material.poisson", "< 0.5",
                 id="nu = 0.5"),
    pytest.param({**base(), "material": {"poisson": -1.0}}, "material.poisson", "> -1",
                 id="nu = -1"),
    pytest.param({**base(), "material": {"fem_method": "big"}}, "material.fem_method",
                 "one of", id="method"),
    pytest.param({**base(), "time": {"dt_s": 0.0}}, "time.dt_s", "> 0", id="dt = 0"),
    pytest.param(base(kind="cloud"), "scene.kind", "one of", id="scene kind"),
    pytest.param(base(shapes=["cube"]), "scene.shapes[0]", "one of", id="shape"),
    pytest.param(base(spacing_m=0.1), "scene.spacing_m", "overlap", id="overlapping layout"),
    pytest.param(base(particles_min=10), "scene.particles_min", ">= 27", id="too few particles"),
    pytest.param({"scene": {"kind": "bars", "bar_blocks": [2, 0]}}, "scene.bar_blocks[1]",
                 ">= 1", id="empty bar"),
    pytest.param({"time": {}}, "scene", "missing", id="no scene"),
    pytest.param({**base(), "world": {"gravity_mps2": [0, -9.81]}}, "world.gravity_mps2",
                 "3 components", id="gravity"),
])
def test_bad_input_names_file_and_key(data, key, message):
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data, source="my.toml")
    text = str(err.value)
    assert text.startswith(f"my.toml: {key}: ") and message in text
    assert "\n" not in text


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: cannot read"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene\nkind = 1")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="--scale: must be <= 1"):
        load_scenario("scenarios/falling-objects.toml", scale=2.0)


def test_experiment_table_is_kept_but_not_hashed():
    a = scenario_from_dict({**base(), "experiment": {"machines": ["m1"]}})
    b = scenario_from_dict(base())
    assert a.experiment == {"machines": ["m1"]}
    assert a.physics_dict() == b.physics_dict() and "experiment" not in a.physics_dict()


def test_scenario_is_frozen():
    s = scenario_from_dict(base())
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3


# --------------------------------------------------------------------------- scenes


def small(name, scale):
    return load_scenario(f"scenarios/{name}.toml", scale=scale)


def test_falling_scene_layout_is_seeded_and_separated():
    s = small("falling-objects", 0.02)
    w1, w2 = build_world(s), build_world(s)
    np.testing.assert_array_equal(w1.x, w2.x)
    assert w1.n_objects == 64 and {b.kind for b in w1.bodies} == {"fem"}
    boxes = w1.boxes()
    from simsched.physics.contact import broad_phase

    assert broad_phase(boxes, s.contact.distance_m).size == 0  # nobody touches at the start
    other = build_world(dataclasses.replace(s, seed=s.seed + 1))
    assert not np.array_equal(other.x, w1.x)


def test_heterogeneous_scene_mixes_models_and_sizes():
    w = build_world(small("heterogeneous-objects", 0.05))
    kinds = [b.kind for b in w.bodies]
    assert kinds.count("fem") == kinds.count("springs") == 32
    particles = np.diff(w.offsets)
    assert particles.max() > 4 * particles.min()
    assert all(w.spring_counts[o] > 0 for o, k in enumerate(kinds) if k == "springs")


def test_bars_scene_ties_consecutive_blocks_and_fixes_the_wall_side():
    w = build_world(small("bars-on-wall-small", 0.2))
    assert w.n_objects == 30
    inter, _ = w.detect()
    a, b, counts = inter.pairs()
    assert len(a) == 18 and (b == a + 1).all() and (counts > 0).all()
    n_groups, _ = w.groups(inter)
    assert n_groups == 12
    fixed_objects = np.unique(w.node_object[w.fixed.any(axis=1)])
    assert len(fixed_objects) == 12  # the first block of every bar


def test_independent_objects_never_touch():
    s = small("independent-objects", 0.05).with_overrides(steps=5)
    assert isinstance(s.scene, IndependentScene)
    w = build_world(s)
    for _ in range(5):
        r = w.step()
        assert r.pair_a.size == 0 and len(r.group_iterations) == w.n_objects
