"""The sim module over real Zenoh: lockstep with a participant, determinism, bad commands, reset."""

from __future__ import annotations

import threading
import time

import numpy as np

from sim.node import SimNode
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geometry import msg_to_labelled_points, pose_from_msg
from stack.runtime.client import GraphClient
from stack.runtime.node import Node


class ConstantDriver(Node):
    """Lockstep participant: one wheel command per tick; optionally slow."""

    module = "control"

    def setup(self) -> None:
        self.ticks: list[int] = []
        self.wheels = (6.0, 6.0)
        self.delay_s = 0.0
        self.poses: list[tuple[int, tuple[float, float, float]]] = []
        self.patches = 0
        self.newest_pose_at_tick: list[tuple[int, int | None]] = []
        self.cmd = self.publisher("wheel_cmd")
        self.subscribe(
            "sim/ground_truth",
            lambda m, _: self.poses.append((m.timestamp.ToNanoseconds(), pose_from_msg(m))),
            depth=10000,
            queue="fifo",
        )
        self.subscribe("sim/patch", self.on_patch)

    def on_patch(self, msg, _) -> None:
        xyz, labels = msg_to_labelled_points(msg)
        assert len(xyz) == len(labels) > 0
        self.patches += 1

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        # what the simulator had published when this tick was handed over: nothing past the tick
        self.newest_pose_at_tick.append((stamp_ns, self.poses[-1][0] if self.poses else None))
        time.sleep(self.delay_s)  # a participant that is slow at its work (not a wait for anything)
        self.ticks.append(tick)
        self.cmd.publish(bw.WheelCommand(stamp_ns=stamp_ns, left=self.wheels[0], right=self.wheels[1]), stamp_ns)


def _lockstep_run(robot: str, seed: int, duration: float, wheels=(6.0, 6.0), delay=0.0):
    driver = ConstantDriver(robot=robot, lockstep=True)
    driver.wheels, driver.delay_s = wheels, delay
    thread = threading.Thread(target=driver.run, daemon=True)
    thread.start()
    sim = SimNode(
        robot=robot,
        lockstep=True,
        overrides={"seed": seed, "duration_s": duration, "participants": ["control"], "start": [20.0, 10.0, 0.0]},
    )
    try:
        sim.run()
        return driver.ticks, list(driver.poses), driver.newest_pose_at_tick, sim.late_ticks, driver.patches
    finally:
        driver.stop()
        thread.join(5)
        driver.close()
        sim.close()


def test_lockstep_every_tick_is_acknowledged_and_runs_are_reproducible(robot):
    ticks, poses, _, late, patches = _lockstep_run(robot, 3, 2.0)
    assert ticks == list(range(1, 41)) and late == 0 and patches >= 15
    x0, x1 = poses[0][1][0], poses[-1][1][0]
    assert 1.5 < x1 - x0 < 2.0 * 6.0 * 0.3 + 0.1  # drove forward ~ v·t, minus the start-up transient
    ticks2, poses2, _, _, _ = _lockstep_run(robot + "b", 3, 2.0)
    assert ticks2 == ticks
    # compared stamp by stamp: Zenoh may drop a message of the first instants to a brand-new peer, which
    # costs this observer a sample but not the simulator its trajectory
    first, second = dict(poses), dict(poses2)
    common = sorted(set(first) & set(second))
    assert len(common) >= 0.95 * max(len(first), len(second))
    assert [second[t] for t in common] == [first[t] for t in common], "same seed and commands: same trajectory"


def test_slow_participant_holds_the_simulator_back(robot):
    ticks, _, newest_pose_at_tick, late, _ = _lockstep_run(robot, 0, 0.5, delay=0.05)
    assert ticks == list(range(1, 11)) and late == 0
    # the simulator waited for each acknowledgement: at every tick, no pose of a later tick had come
    assert len(newest_pose_at_tick) == 10
    assert all(pose_ns is not None and pose_ns <= tick_ns for tick_ns, pose_ns in newest_pose_at_tick)


def test_nan_wheel_commands_are_clamped_and_reset_service_works(robot):
    ticks, poses, _, _, _ = _lockstep_run(robot, 0, 0.5, wheels=(float("nan"), float("inf")))
    assert ticks == list(range(1, 11))
    assert all(np.isfinite(p).all() for _, p in poses)
    sim = SimNode(robot=robot + "r", overrides={"mode": "freerun"})
    thread = threading.Thread(target=sim.run, daemon=True)  # until stopped: the calls take what they take
    thread.start()
    try:
        with GraphClient(robot + "r") as c:
            reply = c.call("sim", "reset", {"seed": 5, "start": [30.0, 30.0, 1.0]})
            tick = reply.pop("tick")
            assert 0 <= tick <= sim.tick
            # freerun: stamps are the simulator's own time (lockstep moves the epoch on; stackpool tests)
            assert reply == {"ok": True, "world": sim.sim.world.config.name, "seed": 5, "epoch_ns": 0}
            bad = c.call("sim", "reset", {"world": "worlds/nope.yaml"})
            assert not bad["ok"] and "nope.yaml" in bad["error"]
    finally:
        sim.stop()
        thread.join(5)
        sim.close()


def test_reset_loads_worlds_only_from_configs_worlds_and_the_launch_named_folders(tmp_path):
    from sim.node import _world_file_ok

    generated = tmp_path / "worlds" / "w7.yaml"
    generated.parent.mkdir()
    generated.write_text("name: w7\n")
    assert _world_file_ok("worlds/default.yaml", [])
    assert not _world_file_ok(str(generated), [])
    assert _world_file_ok(str(generated), [str(generated.parent)])
    assert not _world_file_ok("worlds/../sim.yaml", [str(generated.parent)])  # out of configs/worlds
    assert not _world_file_ok(str(tmp_path / "worlds" / "w7.txt"), [str(generated.parent)])
