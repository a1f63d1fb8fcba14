"""Generated test worlds: deterministic in the seed, routes meeting their stated criteria, files checked."""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from sim.config import load_world_config
from sim.world import World
from sim.worldgen import TEST_AREA, RouteCriteria, check_routes, generate_world, route_stats, write_world
from stack.config import ConfigError

SEED = 7


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    path = tmp_path_factory.mktemp("worlds") / "w7.yaml"
    world = generate_world(SEED)
    write_world(world, path)
    return world, path


def test_same_seed_same_file_other_seed_other_world(generated, tmp_path):
    world, path = generated
    again = tmp_path / "again.yaml"
    write_world(generate_world(SEED), again)
    assert again.read_text() == path.read_text()
    assert generate_world(SEED + 1).yaml_text() != path.read_text()


def test_written_file_loads_and_keeps_the_default_training_area_and_physics(generated):
    _, path = generated
    config = load_world_config(path)
    default = load_world_config("worlds/default.yaml")
    assert config.areas == default.areas and config.size == default.size
    assert config.ground_physics == default.ground_physics and config.terrain == default.terrain
    assert config.bushes == dataclasses.replace(default.bushes, keep_clear=config.bushes.keep_clear)
    assert [r for r in config.ground.regions if r.area == "train"] == [
        r for r in default.ground.regions if r.area == "train"
    ]
    # the test area's classes do not depend on the simulator's seed (only its bushes do)
    w0, w5 = World(config, 0), World(config, 5)
    x0, y0, x1, y1 = (int(v / w0.label_resolution) for v in TEST_AREA)
    assert np.array_equal(w0.labels[y0:y1, x0:x1], w5.labels[y0:y1, x0:x1])
    assert 0.25 < w0.class_fractions("test")["vegetation"] < 0.75


def test_routes_meet_the_criteria(generated):
    world, path = generated
    criteria = RouteCriteria()
    config = load_world_config(path)
    stats = route_stats(config, criteria)
    assert len(stats) == criteria.count == len(config.routes)
    w = World(config, 0)
    starts = np.array([r.start[:2] for r in config.routes])
    goals = np.array([r.goal for r in config.routes])
    assert (w.class_at(starts) == config.classes.index("dirt")).all()
    assert (w.class_at(goals) == config.classes.index("vegetation")).all()  # all goals in vegetation
    for s in stats:
        assert 20.0 <= s.length_m <= 40.0
        assert 3.0 - 0.3 <= s.goal_depth_m <= 10.0 + 0.3
        assert 0.1 <= s.exposure <= 1.0
    bands = {next(k for k, (lo, hi) in enumerate(criteria.exposure_bands) if lo <= s.exposure <= hi) for s in stats}
    assert len(bands) >= 2, [s.exposure for s in stats]  # exposures spread over bands
    detours = sum(s.has_detour for s in stats)
    assert 0 < detours < len(stats)  # most but not all routes have a detour
    assert detours == round(criteria.detour_share * criteria.count)
    for s in stats:  # the detour claim matches its definition
        assert s.has_detour == (s.detour_vegetation_m <= 0.5 * s.straight_vegetation_m)
    assert stats == world.routes  # the file measures as generated
    for r in config.routes:  # start heading points at the goal
        assert math.isclose(r.start[2], math.atan2(r.goal[1] - r.start[1], r.goal[0] - r.start[0]), abs_tol=1e-3)


def test_a_route_breaking_the_criteria_is_named(generated, tmp_path):
    _, path = generated
    config = load_world_config(path)
    bad = dataclasses.replace(config.routes[2], goal=config.routes[2].start[:2])
    broken = dataclasses.replace(config, routes=[*config.routes[:2], bad, *config.routes[3:]])
    with pytest.raises(ConfigError, match=rf"routes\[2\] \({bad.name}\).*length"):
        check_routes(broken, file="broken.yaml")


def test_cli_generate_and_show(tmp_path):
    out = tmp_path / "w.yaml"
    done = subprocess.run(
        [sys.executable, "-m", "stack.cli", "world", "generate", "--seed", str(SEED), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "8 routes" in done.stdout and out.exists()
    show = subprocess.run(
        [sys.executable, "-m", "stack.cli", "world", "show", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert show.returncode == 0, show.stderr
    import json

    info = json.loads(show.stdout)
    assert info["routes"] == 8 and 0 < info["bushes_per_m2_vegetation"] < info["configured_density_per_m2"]
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "world",
            "generate",
            "--seed",
            "1",
            "--style",
            "jungle",
            "-o",
            str(tmp_path / "x.yaml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "unknown style 'jungle'" in bad.stderr and "Traceback" not in bad.stderr
