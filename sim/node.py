"""Sim module: the pybullet simulator on the Zenoh graph.

Publishes per control tick the sensors (sim/ground_truth, sim/odom, sim/wheels, sim/imu, sim/speed,
sim/lidar or sim/patch, sim/tf) and then sim/clock; now and then the ground-truth map (sim/truth_map) and the bushes
(sim/scene); subscribes control/wheel_cmd. Modes: lockstep (steps only when every participant has
acknowledged the tick, as fast as the stack allows, reproducible), realtime (paced by the wall clock)
and freerun (as fast as possible, no waiting: data collection). `reset` is a service; `--set gui=true`
opens the pybullet window.

Serving many trials (`hold: true`, lockstep): the simulator waits, not stepping, until `resume`; it
pauses again by itself at the end of the tick on which the mission reports an ended goal
(mission/nav_status), and `reset` (world, seed, start) pauses it too. Ticks and stamps keep counting up
across trials (a reset moves the stamp epoch on, so every node sees time advance), while the physics
restarts at t = 0, so a trial runs the same whether it is the first of a fresh stack or the fortieth
of a reused one. `trial_stats` reports the trial since `resume`: ticks, sim and wall time, real-time
factor, messages per topic and the per-module lockstep breakdown.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, cast

from sim.boundary import exit_reason
from sim.config import SCAN_SOURCES, Perception, SimOptions, load_world_config
from sim.driver import DataCollectionDriver
from sim.pacing import RealtimePacer
from sim.simulator import Simulator
from sim.world import World
from stack.config import ConfigError, NonNegFloat, PosFloat, matches
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geodesy import fix_msg
from stack.msgs.geometry import class_points_to_msg, labelled_points_to_msg, pose_msg, tf_tree
from stack.msgs.layers import label_grid_to_msg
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
    control_period_s: PosFloat = 0.05  # one tick (20 Hz, the controller's rate)
    physics_rate_hz: float = 200.0
    perception: Perception = "patch"  # configs/sim.yaml: realistic (segmentation) | ideal (the paper's) | ...
    start: Annotated[list[float], matches(lambda v: len(v) in (0, 3), "must be [x, y, yaw] (or empty)")] = field(
        default_factory=list
    )  # [x, y, yaw]; empty = the world's spawn pose
    driver: bool = False  # drive with the data-collection driver (wheel commands ignored)
    duration_s: NonNegFloat = 0.0  # stop (and exit) after this much sim time; 0 = run until stopped
    participants: list[str] = field(default_factory=list)  # lockstep: wait for these before tick 1
    participant_timeout_s: float = 60.0
    lockstep_timeout_s: float = 10.0  # a participant later than this is reported, then stepped past
    command_timeout_s: float = 0.5  # no wheel command for this long (sim time) → wheels stop
    truth_map_period_s: float = 5.0
    hold: bool = False  # serve trials: step only between `resume` and the mission's end
    reset_world_dirs: list[str] = field(default_factory=list)  # `reset` may also load worlds from these
    realtime_rate: float = 1.0  # realtime mode: sim seconds per wall second
    gnss: Literal["", "none", "standard", "rtk"] = ""  # absolute fixes on sim/gnss; "": the vehicle file's mode
    gui: bool = False


WORLD_CACHE = 4  # worlds kept built for resets (a benchmark stack cycles through a few)
ENDED = (bw.NavStatus.SUCCEEDED, bw.NavStatus.FAILED_TIMEOUT, bw.NavStatus.ABORTED)


@dataclass
class TrialCounters:
    """One trial of a held simulator, from `resume` to its pause: ticks, wall time, where it went."""

    start_tick: int = 0
    published: dict[str, int] = field(default_factory=dict)  # publisher counts at resume
    end_tick: int | None = None
    end_ns: int = 0  # sim time of the last step (simulator clock, before the epoch)
    commands: int = 0  # wheel commands received
    late_ticks: int = 0  # ticks stepped past a participant that did not answer in time
    step_s: float = 0.0  # physics and sensors
    publish_s: float = 0.0  # encoding and publishing the sensors
    wait_s: float = 0.0  # clock out → every ack in (the coordinator)
    inputs_s: float = 0.0  # handling what arrived (wheel command, services)
    started: float = field(default_factory=time.perf_counter)
    ended: float | None = None
    cpu_started: float = field(default_factory=time.process_time)  # this process, every thread
    cpu_ended: float | None = None

    def finish(self, tick: int) -> None:
        self.end_tick, self.ended, self.cpu_ended = tick, time.perf_counter(), time.process_time()

    def cpu_s(self) -> float:
        return (self.cpu_ended if self.cpu_ended is not None else time.process_time()) - self.cpu_started

    def wall_s(self) -> float:
        return (self.ended if self.ended is not None else time.perf_counter()) - self.started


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
        self.sim = Simulator(
            p.world,
            _with_gnss(p.vehicle, p.gnss),
            seed=p.seed,
            options=SimOptions(physics_rate_hz=p.physics_rate_hz, perception=p.perception, gui=p.gui),
            # settled at the start once, as a serving stack's reset does (not at the spawn pose, then moved):
            # a trial of its own launch then runs as the same trial through a serving stack
            pose=cast(tuple[float, float, float], tuple(p.start)) if p.start else None,
        )
        # added to every stamp: the wall clock's epoch in realtime; in lockstep 0, moved on by each reset
        self.wall_base_ns = time.time_ns() if self.mode == "realtime" else 0
        self.command = (0.0, 0.0)
        self.command_stamp = -math.inf
        self.command_unapplied = False
        self.tick = 0
        self.late_ticks = 0
        self.driver = self._make_driver() if p.driver else None
        self.pubs = {
            name: self.publisher(name)
            for name in (
                "ground_truth",
                "odom",
                "speed",
                "lidar",
                "patch",
                "tf",
                "truth_map",
                "scene",
                "imu",
                "wheels",
                # only when it publishes: an ideal-perception trial's message counts stay as they were
                *(("segmentation",) if "segmentation" in SCAN_SOURCES[p.perception] else ()),
            )
        }
        # off the trial's counted topics: a run without fixes counts what it counted before (sim/gnss.py)
        self.gnss_pub = self.publisher("gnss") if self.sim.gnss is not None else None
        self.exit_pub = self.publisher("left_world")
        self.exited: str | None = None  # why the vehicle left the world in this run (sim/boundary.py)
        # before the coordinator's ack subscription: a node whose ack reaches us knows this one too
        self.subscribe("control/wheel_cmd", self.on_wheel_cmd)
        self.coordinator = (
            LockstepCoordinator(self, p.lockstep_timeout_s, p.control_period_s) if self.mode == "lockstep" else None
        )
        self.clock_pub = self.coordinator.clock_pub if self.coordinator else self.publisher("clock")
        self.service("reset", self.on_reset)
        self.last_truth_ns = -(10**18)
        # the world it started in too: a reset into it keeps the scene (Simulator.reset)
        self.worlds: dict[tuple[str, int], World] = {(p.world, p.seed): self.sim.world}
        self.hold = p.hold and self.mode == "lockstep"
        self.counted = self.pubs  # a trial's message counts (clocks are not: a late ack makes one re-sent)
        self.paused = self.hold
        self.trial = TrialCounters()
        if self.hold:
            self.subscribe("mission/nav_status", self.on_nav_status)
            self.service("resume", self.on_resume)
            self.service("trial_stats", self.on_trial_stats)

    def _make_driver(self) -> DataCollectionDriver:
        c = self.sim.vehicle_config
        return DataCollectionDriver(
            self.sim.world.config.areas["train"], c.wheel_radius, c.track_width, c.max_wheel_speed, seed=self.p.seed
        )

    def now_ns(self) -> int:
        sim = getattr(self, "sim", None)
        return self.wall_base_ns + (sim.time_ns if sim is not None else 0)

    # ----- inputs --------------------------------------------------------------------------------
    def on_wheel_cmd(self, msg: bw.WheelCommand, info: Received) -> None:
        self.command = (msg.left, msg.right)
        self.command_stamp = self.sim.time
        self.command_unapplied = True

    def on_nav_status(self, msg: bw.NavStatus, info: Received) -> None:
        if msg.state in ENDED and not self.paused:
            self.pause(f"mission {bw.NavStatus.State.Name(msg.state).lower()}")

    def on_reset(self, request: dict) -> dict:
        world = request.get("world")
        seed = request.get("seed")
        start = request.get("start")
        # The request comes from the network: a world is a file under configs/worlds/, a pose 3 finite numbers.
        if world is not None and not (isinstance(world, str) and _world_file_ok(world, self.p.reset_world_dirs)):
            return {
                "ok": False,
                "error": f"world: {world!r} must name a YAML file under configs/worlds/ or reset_world_dirs",
            }
        if start and not (
            isinstance(start, list)
            and len(start) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in start)
        ):
            return {"ok": False, "error": f"start: expected [x, y, yaw] (finite numbers), got {start!r}"}
        if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**63):
            return {"ok": False, "error": f"seed: expected an integer in [0, 2^63), got {seed!r}"}
        try:
            seed = self.sim.seed if seed is None else int(seed)
            world = None if world is None else self.world_for(str(world), seed)
            if start:
                sx, sy = (world or self.sim.world).size
                if not (0.0 <= start[0] <= sx and 0.0 <= start[1] <= sy):
                    return {"ok": False, "error": f"start: {start!r} lies outside the world [0, {sx:g}] x [0, {sy:g}]"}
            self.sim.reset(
                world, seed, None if not start else cast(tuple[float, float, float], tuple(float(v) for v in start))
            )
        except (ConfigError, ValueError, TypeError, ArithmeticError) as e:  # ArithmeticError: an overflow
            return {"ok": False, "error": str(e)}
        if self.mode == "lockstep" and self.tick:
            # time restarts at 0 inside the simulator; on the wire it goes on from the next whole second
            end = self.wall_base_ns + self.trial.end_ns
            self.wall_base_ns = (end // 10**9 + 1) * 10**9
        self.trial.end_ns = 0
        if self.hold:
            self.pause("reset")
        self.command, self.command_stamp, self.command_unapplied = (0.0, 0.0), -math.inf, False
        if self.driver is not None:
            self.driver = self._make_driver()
        self.last_truth_ns = -(10**18)
        self.exited = None
        self.log.info("reset: world %s, seed %d", self.sim.world.config.name, self.sim.seed)
        return {
            "ok": True,
            "world": self.sim.world.config.name,
            "seed": self.sim.seed,
            "tick": self.tick,
            "epoch_ns": self.wall_base_ns,
        }

    def world_for(self, path: str, seed: int) -> World:
        """The world of (file, seed), built once: a World is fixed by its config and seed (nothing in it
        changes while the simulator runs), and building one (YAML, terrain, bush layout) is most of a
        reset's cost. Kept for the last few (file, seed) pairs."""
        key = (path, seed)
        world = self.worlds.pop(key, None)
        if world is None:
            world = World(load_world_config(path), seed)
        self.worlds[key] = world
        while len(self.worlds) > WORLD_CACHE:
            self.worlds.pop(next(iter(self.worlds)))
        return world

    # ----- serving trials (hold) ---------------------------------------------------------------------
    def pause(self, why: str) -> None:
        if not self.paused:
            self.trial.finish(self.tick)
            self.log.info("paused after tick %d (%s)", self.tick, why)
        self.paused = True

    def on_resume(self, request: dict) -> dict:
        if not self.paused:
            return {"ok": False, "error": "not paused: a trial is running"}
        self.trial = TrialCounters(start_tick=self.tick, published={k: p.count for k, p in self.counted.items()})
        if self.coordinator is not None:
            self.coordinator.breakdown.reset()
        self.paused = False
        self.publish_outputs(self.sim.observe())  # the t = 0 samples, as at start
        return {"ok": True, "tick": self.tick}

    def missing_participants(self) -> list[str]:
        """Configured participants not (yet) taking part: a stack is ready to serve when this is empty."""
        joined = self.coordinator.participants() if self.coordinator else set()
        return sorted(set(self.p.participants) - joined)

    def on_trial_stats(self, request: dict) -> dict:
        t = self.trial
        ticks = (t.end_tick if t.end_tick is not None else self.tick) - t.start_tick
        wall = t.wall_s()
        sim_s = ticks * self.p.control_period_s
        return {
            "ok": True,
            "paused": self.paused,
            "ticks": ticks,
            "missing": self.missing_participants(),
            "sim_s": sim_s,
            "wall_s": wall,
            "rtf": sim_s / wall if wall > 0 else None,
            "wheel_commands": t.commands,
            "late_ticks": t.late_ticks,
            "published": {k: p.count - t.published.get(k, 0) for k, p in sorted(self.counted.items())},
            "sim_step_ms": 1e3 * t.step_s / ticks if ticks else None,
            "sim_publish_ms": 1e3 * t.publish_s / ticks if ticks else None,
            "sim_wait_ms": 1e3 * t.wait_s / ticks if ticks else None,
            "sim_inputs_ms": 1e3 * t.inputs_s / ticks if ticks else None,
            "sim_cpu_ms": 1e3 * t.cpu_s() / ticks if ticks else None,
            "modules": self.coordinator.breakdown.per_tick_ms() if self.coordinator else {},
        }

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
            self.pubs["ground_truth"].publish(
                pose_msg(gt.position[0], gt.position[1], gt.yaw, "world", base + gt.stamp_ns, gt.position[2]),
                base + gt.stamp_ns,
            )
        for od in out.odometry:
            self.pubs["odom"].publish(pose_msg(od.x, od.y, od.yaw, "odom", base + od.stamp_ns), base + od.stamp_ns)
            self.pubs["wheels"].publish(
                bw.WheelSpeeds(stamp_ns=base + od.stamp_ns, wheel_speeds=[float(w) for w in od.wheel_speeds]),
                base + od.stamp_ns,
            )
        for imu in out.imu:
            self.pubs["imu"].publish(imu_msg(imu, base + imu.stamp_ns), base + imu.stamp_ns)
        if self.gnss_pub is not None:
            for fix in out.gnss:  # stamped when measured, published when delivered (after the latency)
                x, y, z = (float(v) for v in fix.position)
                self.gnss_pub.publish(
                    fix_msg(x, y, z, fix.std_xy, fix.std_z, base + fix.stamp_ns), base + fix.delivered_ns
                )
        if out.ground_truth and self.exited is None:
            self.check_in_world(out.ground_truth[-1], base)
        names = self.sim.world.config.classes
        for s in out.speed_samples:
            self.pubs["speed"].publish(
                bw.SpeedSample(
                    stamp_ns=base + s.stamp_ns,
                    commanded_speed=s.commanded_speed,
                    realized_speed=s.realized_speed,
                    terrain_class=s.ground_class,
                    terrain_name=names[s.ground_class] if s.ground_class >= 0 else "unknown",
                    commanded_yaw_rate=s.commanded_yaw_rate,
                    realized_yaw_rate=s.realized_yaw_rate,
                ),
                base + s.stamp_ns,
            )
        for scan in out.scans:
            if scan.probabilities is not None:
                msg = class_points_to_msg(
                    scan.points_base, scan.probabilities, self.sim.world.classes, "base_link", base + scan.stamp_ns
                )
            else:
                msg = labelled_points_to_msg(scan.points_base, scan.labels, "base_link", base + scan.stamp_ns)
            self.pubs[scan.source].publish(msg, base + scan.stamp_ns)
        if out.ground_truth and out.odometry:
            gt, od = out.ground_truth[-1], out.odometry[-1]
            self.pubs["tf"].publish(
                tf_tree((gt.position[0], gt.position[1], gt.yaw), (od.x, od.y, od.yaw), base + od.stamp_ns),
                base + od.stamp_ns,
            )
        if self.sim.time_ns - self.last_truth_ns >= self.p.truth_map_period_s * 1e9:
            self.last_truth_ns = self.sim.time_ns
            self.publish_world(base + self.sim.time_ns)

    def check_in_world(self, gt, base: int) -> None:
        """Publish once per run that the vehicle left the world (sim/boundary.py); the mission ends the run."""
        reason = exit_reason(self.sim.world, gt.position)
        if reason is None:
            return
        self.exited = reason
        self.log.error("%s (t = %.2f s)", reason, gt.stamp_ns * 1e-9)
        x, y, z = (float(v) for v in gt.position)
        self.exit_pub.publish(
            bw.WorldExit(stamp_ns=base + gt.stamp_ns, reason=reason, x=x, y=y, z=z), base + gt.stamp_ns
        )

    def publish_world(self, stamp: int) -> None:
        grid = self.sim.world.semantic_grid()
        self.pubs["truth_map"].publish(
            label_grid_to_msg(grid.labels, grid.origin, grid.resolution, "world", stamp), stamp
        )
        bushes = self.sim.world.bushes
        rigid = bushes.rigid.astype(bool)
        update = discs_update(
            "bushes_soft", "world", bushes.position[~rigid], bushes.radius[~rigid], stamp, (0.2, 0.7, 0.2, 0.6), 1.0
        )
        update.entities.extend(
            discs_update(
                "bushes_rigid", "world", bushes.position[rigid], bushes.radius[rigid], stamp, (0.8, 0.2, 0.1, 0.8), 1.2
            ).entities
        )
        self.pubs["scene"].publish(update, stamp)

    def step_once(self) -> None:
        t0 = time.perf_counter()
        out = self.sim.step(self.p.control_period_s, command=self.current_command())
        # Counted when a step applies it, not on arrival: the last tick's command races the mission's end
        # (which pauses the simulator), so counting arrivals would make a trial's count vary by one.
        self.trial.commands += self.command_unapplied
        self.command_unapplied = False
        t1 = time.perf_counter()
        self.tick += 1
        self.publish_outputs(out)
        stamp = self.wall_base_ns + self.sim.time_ns
        self.trial.end_ns = self.sim.time_ns
        t2 = time.perf_counter()
        self.trial.step_s += t1 - t0
        self.trial.publish_s += t2 - t1
        if self.coordinator is not None:
            late = self.coordinator.tick(self.tick, stamp)
            self.late_ticks += bool(late)
            self.trial.late_ticks += bool(late)
            self.trial.wait_s += time.perf_counter() - t2
        else:
            self.clock_pub.publish(
                bw.Clock(
                    stamp_ns=stamp,
                    tick=self.tick,
                    period_s=self.p.control_period_s,
                    lockstep=False,
                    published=self.published_seqs(),
                ),
                stamp,
            )

    def run(self, duration_s: float | None = None) -> None:
        """The simulator's own loop: step, publish, wait (lockstep) or pace (realtime), handle inputs."""
        if self.coordinator is not None and self.p.participants:
            missing = self.coordinator.wait_for_participants(self.p.participants, self.p.participant_timeout_s)
            if missing:
                self.log.warning(
                    "lockstep: starting without %s (not alive after %.0f s)", missing, self.p.participant_timeout_s
                )

        if not self.hold:
            self.publish_outputs(self.sim.observe())  # (held: on resume)
        pacer = RealtimePacer(self.p.realtime_rate) if self.mode == "realtime" else None
        wall_end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stopping:
            if self.paused:
                self.spin_once(0.5)  # services only (reset, resume, parameters), until resumed
                continue
            if self.p.duration_s and self.sim.time >= self.p.duration_s - 1e-9:
                self.log.info("sim: duration %.1f s reached after %d ticks", self.p.duration_s, self.tick)
                break
            if wall_end is not None and time.monotonic() >= wall_end:
                break
            self.step_once()
            t0 = time.perf_counter()
            self.process_pending()
            self.trial.inputs_s += time.perf_counter() - t0
            if pacer is not None:
                pacer.wait(self.sim.time)

    def on_shutdown(self) -> None:
        self.sim.close()


def imu_msg(sample, stamp_ns: int) -> bw.Imu:
    """sim.readings.ImuSample → bushwhack.Imu (base_link)."""
    a, w = sample.linear_acceleration, sample.angular_velocity
    return bw.Imu(
        stamp_ns=stamp_ns,
        frame_id="base_link",
        linear_acceleration=bw.Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
        angular_velocity=bw.Vector3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
    )


def _with_gnss(vehicle: str, mode: str):
    """The vehicle file, or its config with the fix sensor's mode set by the launch (sim.gnss)."""
    if not mode:
        return vehicle
    from sim.config import load_vehicle_config, replace

    cfg = load_vehicle_config(vehicle)
    return replace(cfg, sensors=replace(cfg.sensors, gnss=replace(cfg.sensors.gnss, mode=mode)))


def _world_file_ok(world: str, extra_dirs: list[str]) -> bool:
    """A reset request's world must be a YAML file under configs/worlds/ or under a directory the launch
    named (`reset_world_dirs`, e.g. a benchmark's generated worlds): never any file the network names."""
    from stack.config import CONFIG_DIR, resolve_config_path

    path = resolve_config_path(world).resolve()
    roots = [(CONFIG_DIR / "worlds").resolve(), *(Path(d).resolve() for d in extra_dirs)]
    return path.suffix in (".yaml", ".yml") and any(path.is_relative_to(root) for root in roots)


if __name__ == "__main__":
    # `--gui` is short for `--set gui=true` (the pybullet window, for watching; needs a display)
    argv = []
    for arg in sys.argv[1:]:
        argv += ["--set", "gui=true"] if arg == "--gui" else [arg]
    sys.exit(node_main(SimNode, argv))
