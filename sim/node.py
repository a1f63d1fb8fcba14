"""Sim module: the pybullet simulator on the Zenoh graph.

Publishes per control tick the sensors (sim/ground_truth, sim/odom, sim/speed, sim/lidar or
sim/patch, sim/tf) and then sim/clock; now and then the ground-truth map (sim/truth_map) and the bushes
(sim/scene); subscribes control/wheel_cmd. Modes: lockstep (steps only when every participant has
acknowledged the tick, as fast as the stack allows, reproducible), realtime (paced by the wall clock)
and freerun (as fast as possible, no waiting: data collection). `reset` is a service; `--set gui=true`
opens the pybullet window.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Literal

from sim.config import SimOptions
from sim.driver import DataCollectionDriver
from sim.pacing import RealtimePacer
from sim.simulator import Simulator
from stack.config import ConfigError
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geometry import labelled_points_to_msg, pose_msg, tf_tree
from stack.msgs.grid import grid_to_msg
from stack.msgs.scene import discs_update
from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received


@dataclass
class SimParams:
    world: str = "worlds/default.yaml"
    vehicle: str = "vehicle/warthog.yaml"
    seed: int = 0
    mode: Literal["auto", "lockstep", "realtime", "freerun"] = "auto"  # auto: lockstep if launched so
    control_period_s: float = 0.05       # one tick (20 Hz, the controller's rate)
    physics_rate_hz: float = 200.0
    perception: Literal["lidar", "patch", "both", "none"] = "patch"
    start: list[float] = field(default_factory=list)   # [x, y, yaw]; empty = the world's spawn pose
    driver: bool = False                 # drive with the data-collection driver (wheel commands ignored)
    duration_s: float = 0.0              # stop (and exit) after this much sim time; 0 = run until stopped
    participants: list[str] = field(default_factory=list)  # lockstep: wait for these before tick 1
    participant_timeout_s: float = 60.0
    lockstep_timeout_s: float = 10.0     # a participant later than this is reported, then stepped past
    command_timeout_s: float = 0.5       # no wheel command for this long (sim time) → wheels stop
    truth_map_period_s: float = 5.0
    realtime_rate: float = 1.0           # realtime mode: sim seconds per wall second
    gui: bool = False

    def validate(self) -> None:
        if not self.control_period_s > 0:
            raise ValueError("control_period_s: must be > 0")
        if self.start and len(self.start) != 3:
            raise ValueError("start: must be [x, y, yaw]")
        if self.duration_s < 0:
            raise ValueError("duration_s: must be >= 0")


class SimNode(Node):
    module = "sim"
    Params = SimParams
    drives_clock = True

    def setup(self) -> None:
        p = self.p
        # auto: lockstep when the launch runs in lockstep (sim time), realtime otherwise
        in_lockstep = self.lockstep_requested or self.time_source == "sim"
        self.mode = ("lockstep" if in_lockstep else "realtime") if p.mode == "auto" else p.mode
        self.period_ns = int(round(p.control_period_s * 1e9))
        self.sim = Simulator(p.world, p.vehicle, seed=p.seed,
                             options=SimOptions(physics_rate_hz=p.physics_rate_hz, perception=p.perception, gui=p.gui))
        if p.start:
            self.sim.place(*p.start)
        self.wall_base_ns = time.time_ns() if self.mode == "realtime" else 0
        self.command = (0.0, 0.0)
        self.command_stamp = -math.inf
        self.tick = 0
        self.late_ticks = 0
        self.driver = self._make_driver() if p.driver else None
        self.pubs = {name: self.publisher(name) for name in
                     ("ground_truth", "odom", "speed", "lidar", "patch", "tf", "truth_map", "scene")}
        self.coordinator = (LockstepCoordinator(self, p.lockstep_timeout_s, p.control_period_s)
                            if self.mode == "lockstep" else None)
        self.clock_pub = self.coordinator.clock_pub if self.coordinator else self.publisher("clock")
        self.subscribe("control/wheel_cmd", self.on_wheel_cmd)
        self.service("reset", self.on_reset)
        self.last_truth_ns = -10**18

    def _make_driver(self) -> DataCollectionDriver:
        c = self.sim.vehicle_config
        return DataCollectionDriver(self.sim.world.config.areas["train"], c.wheel_radius, c.track_width,
                                    c.max_wheel_speed, seed=self.p.seed)

    def now_ns(self) -> int:
        sim = getattr(self, "sim", None)
        return self.wall_base_ns + (sim.time_ns if sim is not None else 0)

    # ----- inputs --------------------------------------------------------------------------------
    def on_wheel_cmd(self, msg: bw.WheelCommand, info: Received) -> None:
        self.command = (msg.left, msg.right)
        self.command_stamp = self.sim.time

    def on_reset(self, request: dict) -> dict:
        world = request.get("world")
        seed = request.get("seed")
        start = request.get("start")
        # The request comes from the network: a world is a file under configs/worlds/, a pose 3 finite numbers.
        if world is not None and not (isinstance(world, str) and _world_file_ok(world)):
            return {"ok": False, "error": f"world: {world!r} must name a YAML file under configs/worlds/"}
        if start and not (isinstance(start, list) and len(start) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in start)):
            return {"ok": False, "error": f"start: expected [x, y, yaw] (finite numbers), got {start!r}"}
        try:
            self.sim.reset(world, None if seed is None else int(seed),
                           None if not start else tuple(float(v) for v in start))
        except (ConfigError, ValueError, TypeError) as e:
            return {"ok": False, "error": str(e)}
        self.command, self.command_stamp = (0.0, 0.0), -math.inf
        if self.driver is not None:
            self.driver = self._make_driver()
        self.last_truth_ns = -10**18
        self.log.info("reset: world %s, seed %d", self.sim.world.config.name, self.sim.seed)
        return {"ok": True, "world": self.sim.world.config.name, "seed": self.sim.seed}

    # ----- stepping ------------------------------------------------------------------------------
    def current_command(self) -> tuple[float, float]:
        if self.driver is not None:
            truth = self.sim.ground_truth()
            return self.driver.command(self.sim.time, (truth.position[0], truth.position[1], truth.yaw))
        if self.sim.time - self.command_stamp > self.p.command_timeout_s:
            return 0.0, 0.0  # stale command: a real robot's watchdog stops the wheels
        return self.command

    def publish_outputs(self, out) -> None:
        base = self.wall_base_ns
        for gt in out.ground_truth:
            self.pubs["ground_truth"].publish(pose_msg(gt.position[0], gt.position[1], gt.yaw, "world",
                                                       base + gt.stamp_ns, gt.position[2]), base + gt.stamp_ns)
        for od in out.odometry:
            self.pubs["odom"].publish(pose_msg(od.x, od.y, od.yaw, "odom", base + od.stamp_ns), base + od.stamp_ns)
        names = self.sim.world.config.classes
        for s in out.speed_samples:
            self.pubs["speed"].publish(bw.SpeedSample(
                stamp_ns=base + s.stamp_ns, commanded_speed=s.commanded_speed, realized_speed=s.realized_speed,
                terrain_class=s.ground_class, terrain_name=names[s.ground_class] if s.ground_class >= 0 else "unknown",
                commanded_yaw_rate=s.commanded_yaw_rate, realized_yaw_rate=s.realized_yaw_rate), base + s.stamp_ns)
        for scan in out.scans:
            self.pubs[scan.source].publish(labelled_points_to_msg(scan.points_base, scan.labels, "base_link",
                                                                  base + scan.stamp_ns), base + scan.stamp_ns)
        if out.ground_truth and out.odometry:
            gt, od = out.ground_truth[-1], out.odometry[-1]
            self.pubs["tf"].publish(tf_tree((gt.position[0], gt.position[1], gt.yaw), (od.x, od.y, od.yaw),
                                            base + od.stamp_ns), base + od.stamp_ns)
        if self.sim.time_ns - self.last_truth_ns >= self.p.truth_map_period_s * 1e9:
            self.last_truth_ns = self.sim.time_ns
            self.publish_world(base + self.sim.time_ns)

    def publish_world(self, stamp: int) -> None:
        grid = self.sim.world.semantic_grid()
        self.pubs["truth_map"].publish(grid_to_msg({"label": grid.labels}, grid.origin, grid.resolution, "world",
                                                   stamp), stamp)
        bushes = self.sim.world.bushes
        rigid = bushes.rigid.astype(bool)
        update = discs_update("bushes_soft", "world", bushes.position[~rigid], bushes.radius[~rigid], stamp,
                              (0.2, 0.7, 0.2, 0.6), 1.0)
        update.entities.extend(discs_update("bushes_rigid", "world", bushes.position[rigid], bushes.radius[rigid],
                                            stamp, (0.8, 0.2, 0.1, 0.8), 1.2).entities)
        self.pubs["scene"].publish(update, stamp)

    def step_once(self) -> None:
        out = self.sim.step(self.p.control_period_s, command=self.current_command())
        self.tick += 1
        self.publish_outputs(out)
        stamp = self.wall_base_ns + self.sim.time_ns
        if self.coordinator is not None:
            late = self.coordinator.tick(self.tick, stamp)
            self.late_ticks += bool(late)
        else:
            self.clock_pub.publish(bw.Clock(stamp_ns=stamp, tick=self.tick, period_s=self.p.control_period_s,
                                            lockstep=False, published=self.published_seqs()), stamp)

    def run(self, duration_s: float | None = None) -> None:
        """The simulator's own loop: step, publish, wait (lockstep) or pace (realtime), handle inputs."""
        if self.coordinator is not None and self.p.participants:
            missing = self.coordinator.wait_for_participants(self.p.participants, self.p.participant_timeout_s)
            if missing:
                self.log.warning("lockstep: starting without %s (not alive after %.0f s)", missing,
                                 self.p.participant_timeout_s)

        self.publish_outputs(self.sim.observe())
        pacer = RealtimePacer(self.p.realtime_rate) if self.mode == "realtime" else None
        wall_end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stopping:
            if self.p.duration_s and self.sim.time >= self.p.duration_s - 1e-9:
                self.log.info("sim: duration %.1f s reached after %d ticks", self.p.duration_s, self.tick)
                break
            if wall_end is not None and time.monotonic() >= wall_end:
                break
            self.step_once()
            self.process_pending()
            if pacer is not None:
                pacer.wait(self.sim.time)

    def on_shutdown(self) -> None:
        self.sim.close()


if __name__ == "__main__":
    # `--gui` is short for `--set gui=true` (the pybullet window, for watching; needs a display)
    argv = []
    for arg in sys.argv[1:]:
        argv += ["--set", "gui=true"] if arg == "--gui" else [arg]
    sys.exit(node_main(SimNode, argv))


def _world_file_ok(world: str) -> bool:
    from stack.config import CONFIG_DIR, resolve_config_path

    path = resolve_config_path(world).resolve()
    return path.suffix in (".yaml", ".yml") and path.is_relative_to((CONFIG_DIR / "worlds").resolve())
