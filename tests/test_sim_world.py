"""World generation, configs and ground-truth exports (pure numpy, no physics)."""

import numpy as np
import pytest

from sim.config import load_vehicle_config, load_world_config
from sim.world import World
from stack.config import ConfigError, load_vehicle_geometry, resolve_config_path


@pytest.fixture(scope="module")
def world() -> World:
    return World.load("worlds/default.yaml", seed=0)


def write(tmp_path, text: str):
    path = tmp_path / "world.yaml"
    path.write_text(text)
    return path


DEFAULT_TEXT = resolve_config_path("worlds/default.yaml").read_text()


def test_unknown_key_names_the_field(tmp_path):
    path = write(tmp_path, DEFAULT_TEXT.replace("  density:", "  densty:"))
    with pytest.raises(ConfigError) as e:
        load_world_config(path)
    assert e.value.field == "bushes.densty" and str(path) in str(e.value)


def test_bush_fraction_out_of_range_names_the_field(tmp_path):
    path = write(tmp_path, DEFAULT_TEXT.replace("rigid_fraction: 0.25", "rigid_fraction: 1.5"))
    with pytest.raises(ConfigError) as e:
        load_world_config(path)
    assert e.value.field == "bushes.rigid_fraction" and "[0, 1]" in str(e.value)


def test_unknown_class_and_reserved_name_are_rejected(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_world_config(
            write(tmp_path, DEFAULT_TEXT.replace("fill: vegetation, shape: noise", "fill: vegtation, shape: noise"))
        )
    assert e.value.field == "ground.regions[0].fill"
    with pytest.raises(ConfigError) as e:
        load_world_config(
            write(tmp_path, DEFAULT_TEXT.replace("classes: [dirt, vegetation]", "classes: [dirt, unknown]"))
        )
    assert e.value.field == "classes[1]"


def test_bad_vehicle_config_names_the_field():
    with pytest.raises(ConfigError) as e:
        load_vehicle_config(overrides={"motor_gain": -1.0})
    assert e.value.field == "motor_gain"
    with pytest.raises(ConfigError) as e:
        load_vehicle_config(overrides={"sensors.lidar.rate_hz": 0})
    assert e.value.field == "sensors.lidar.rate_hz"


def test_vehicle_geometry_is_shared_with_the_controller():
    geometry, vehicle = load_vehicle_geometry(), load_vehicle_config()
    assert (geometry.wheel_radius, geometry.track_width, geometry.max_wheel_speed) == (
        vehicle.wheel_radius,
        vehicle.track_width,
        vehicle.max_wheel_speed,
    )
    assert 4.9 < vehicle.max_speed < 5.1


def test_semantic_grid_layout_and_class_at(world):
    grid = world.semantic_grid()
    assert grid.labels.dtype == np.int8 and grid.origin == (0.0, 0.0)
    assert grid.labels.shape == (int(60 / grid.resolution), int(120 / grid.resolution))  # rows along y
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [120, 60], (500, 2))
    assert np.array_equal(world.class_at(xy), grid.class_at(xy))
    coarse = world.semantic_grid(0.4)
    centres = np.stack(
        np.meshgrid((np.arange(coarse.shape[1]) + 0.5) * 0.4, (np.arange(coarse.shape[0]) + 0.5) * 0.4), axis=-1
    )
    assert np.array_equal(coarse.labels, world.class_at(centres))
    assert world.class_at(np.array([[-1.0, 5.0], [5.0, 61.0], [np.nan, 1.0]])).tolist() == [-1, -1, -1]


def test_areas_classes_bushes_and_routes(world):
    assert set(world.areas) >= {"train", "test"}
    for area in ("train", "test"):
        fractions = world.class_fractions(area)
        assert 0.3 < fractions["vegetation"] < 0.7, fractions
    bushes = world.bushes
    assert len(bushes) > 100
    assert abs(bushes.rigid.mean() - 0.25) < 0.02
    assert (world.class_at(bushes.position) == world.classes.index("vegetation")).all()
    assert (bushes.drag_linear[~bushes.rigid] > 0).all() and (bushes.drag_linear[bushes.rigid] == 0).all()
    assert len(np.unique(bushes.drag_linear[~bushes.rigid])) == (~bushes.rigid).sum()  # drawn per bush
    veg = world.classes.index("vegetation")
    for route in world.config.routes:
        assert world.class_at(np.array(route.start[:2])) == 0 and world.class_at(np.array(route.goal)) == 0
        d = np.hypot(route.goal[0] - route.start[0], route.goal[1] - route.start[1])
        assert d <= 36.0
    # a straight line of the diagonal routes crosses vegetation (the planner has a choice)
    route = world.config.routes[0]
    line = np.linspace(route.start[:2], route.goal, 200)
    assert (world.class_at(line) == veg).mean() > 0.5
    assert len(bushes.records()) == len(bushes)


def test_same_seed_same_world_different_seed_different_world():
    a, b, c = (World.load("worlds/default.yaml", seed=s) for s in (3, 3, 4))
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.bushes.position, b.bushes.position)
    assert np.array_equal(a.heights, b.heights)
    assert not np.array_equal(a.labels, c.labels)
    assert not np.array_equal(a.heights, c.heights)


def test_ood_world_has_mud_only_in_the_test_area():
    world = World.load("worlds/ood.yaml", seed=0)
    assert "mud" in world.classes
    assert world.class_fractions("train")["mud"] == 0.0
    assert world.class_fractions("test")["mud"] > 0.02
    default = World.load("worlds/default.yaml", seed=0)
    r = world.label_resolution
    train = world.areas["train"]
    rows, cols = slice(0, int(train[3] / r)), slice(0, int(train[2] / r))
    assert np.array_equal(world.labels[rows, cols], default.labels[rows, cols])
