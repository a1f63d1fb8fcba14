"""Reproducibility: same seed and commands give bit-identical runs; another seed another world."""

import numpy as np

from sim.simulator import Simulator


def run(seed: int, sim: Simulator | None = None) -> np.ndarray:
    """4 s of varied driving through vegetation and bushes; returns every pose, odometry and scan point."""
    own = sim is None
    sim = sim or Simulator("worlds/default.yaml", seed=seed, perception="lidar")
    rng = np.random.default_rng(7)
    rows = []
    for _ in range(80):
        out = sim.step(0.05, command=tuple(rng.uniform(-4.0, 16.0, 2)))
        for g, o in zip(out.ground_truth, out.odometry):
            rows.append(np.concatenate([g.position, g.orientation, [g.forward_speed, o.x, o.y, o.yaw]]))
        for scan in out.scans:
            rows.append(scan.points_world[:5].ravel()[:11])
    if own:
        sim.close()
    return np.concatenate(rows)


def test_same_seed_same_commands_bit_identical():
    a, b = run(5), run(5)
    assert a.shape == b.shape and np.array_equal(a, b)


def test_reset_reproduces_a_fresh_run():
    sim = Simulator("worlds/default.yaml", seed=2, perception="lidar")
    sim.step(1.0, command=(9.0, 3.0))
    sim.reset(seed=5)
    assert sim.time_ns == 0
    assert np.array_equal(run(5, sim), run(5))
    sim.close()


def test_reset_in_the_same_world_keeps_the_scene_and_reproduces_a_fresh_run():
    """A served trial's reset into the world it is in (the same World object) rebuilds only the vehicle."""
    import pybullet as p

    sim = Simulator("worlds/default.yaml", seed=5, perception="lidar")
    terrain, bodies = sim.scene.terrain_id, p.getNumBodies(physicsClientId=sim.client)
    sim.step(3.0, command=(16.0, 9.0))  # drive off first: contacts, wheel spin, odometry all in use
    sim.reset(sim.world)
    assert sim.scene.terrain_id == terrain and p.getNumBodies(physicsClientId=sim.client) == bodies
    assert sim.time_ns == 0
    assert np.array_equal(run(5, sim), run(5))
    sim.close()


def test_different_seed_different_world_and_run():
    a = Simulator("worlds/default.yaml", seed=1, perception="none")
    b = Simulator("worlds/default.yaml", seed=2, perception="none")
    assert not np.array_equal(a.world.labels, b.world.labels)
    assert not np.array_equal(run(1, a), run(2, b))
    a.close()
    b.close()


def test_reset_to_another_world_and_pacing_helpers():
    from sim.pacing import RealtimePacer, run

    sim = Simulator("worlds/default.yaml", seed=0, perception="patch")
    first = sim.reset("worlds/ood.yaml", seed=3)
    assert sim.world.config.name == "ood" and "mud" in sim.world.classes and sim.time_ns == 0
    assert first.ground_truth[0].stamp_ns == 0 and len(first.scans) == 1
    outputs = list(run(sim, 1.0, 0.05, controller=lambda s, last: (6.0, 6.0)))
    assert len(outputs) == 20 and outputs[-1].time_ns == 1_000_000_000
    sim.close()

    now = [0.0]
    slept = []

    def fake_sleep(seconds: float) -> None:
        slept.append(seconds)
        now[0] += seconds

    pacer = RealtimePacer(rate=2.0, clock=lambda: now[0], sleep=fake_sleep)
    pacer.wait(0.0)
    pacer.wait(1.0)  # 1 s of sim time at 2x real time: half a second of wall time
    assert slept == [0.5]
    now[0] += 2.0
    pacer.wait(1.5)  # behind schedule: no sleep, lateness reported
    assert slept == [0.5] and pacer.late > 0
