"""Data-collection driver: enough labelled samples, every speed bin, stays in the training area."""

import numpy as np
import pytest

from sim.driver import DataCollectionDriver
from sim.simulator import Simulator
from sim.trials import run_driver


def collect(duration: float, seed: int = 0):
    sim = Simulator("worlds/default.yaml", seed=seed, perception="none")
    c = sim.vehicle_config
    driver = DataCollectionDriver(sim.world.areas["train"], c.wheel_radius, c.track_width, c.max_wheel_speed, seed=seed)
    samples, truth = run_driver(sim, driver, duration)
    world = sim.world
    sim.close()
    return samples, truth, world


def check(samples, truth, world, duration):
    assert len(samples) >= 50 * duration
    positions = np.array([g.position[:2] for g in truth])
    assert world.in_area("train", positions).all()
    commanded = np.array([s.commanded_speed for s in samples])
    classes = np.array([s.ground_class for s in samples])
    assert set(np.unique(classes)) == {0, 1}
    return commanded, classes


def test_driver_is_pure_and_seeded():
    make = lambda seed: DataCollectionDriver((0, 0, 50, 50), 0.3, 1.1, 16.67, seed=seed)  # noqa: E731
    a, b, c = make(1), make(1), make(2)
    poses = [(25.0, 25.0, 0.1 * k) for k in range(100)]
    ca = [a.command(0.05 * k, p) for k, p in enumerate(poses)]
    assert ca == [b.command(0.05 * k, p) for k, p in enumerate(poses)]
    assert ca != [c.command(0.05 * k, p) for k, p in enumerate(poses)]
    assert all(abs(w) <= 16.67 for pair in ca for w in pair)


def test_driver_turns_back_at_the_edge():
    driver = DataCollectionDriver((0, 0, 50, 50), 0.3, 1.1, 16.67, seed=0)
    for k in range(10):  # near the east edge, heading east-north-east (before any stuck detection)
        left, right = driver.command(0.05 * k, (48.0, 25.0, 0.3))
    assert right - left > 1.0 or left < 0 < right  # turning left, toward the centre
    assert driver.mode == "return"


def test_short_collection_run():
    samples, truth, world = collect(40.0)
    commanded, _ = check(samples, truth, world, 40.0)
    assert commanded.max() > 2.5


@pytest.mark.slow
def test_three_minutes_give_9000_samples_over_all_speed_bins():
    samples, truth, world = collect(180.0)
    commanded, classes = check(samples, truth, world, 180.0)
    assert len(samples) >= 9000
    bins = np.histogram(commanded, bins=10, range=(0.0, 5.0))[0]
    assert (bins > 100).all(), bins
    assert (classes == 1).sum() > 2000 and (classes == 0).sum() > 1000
