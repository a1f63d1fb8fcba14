"""The simulator: a World + a SkidSteerVehicle + sensors in one pybullet client, stepped in fixed ticks.

    sim = Simulator("worlds/default.yaml", "vehicle/warthog.yaml", seed=0)
    out = sim.step(0.05, command=(5.0, 5.0))     # one 20 Hz control tick
    out.ground_truth, out.odometry, out.scans, out.speed_samples   # samples due within the tick

Pure library (no middleware): the sim node drives `step` tick by tick (lockstep or realtime) and
publishes the samples. Physics runs at a fixed rate (default 200 Hz); every sensor has its own rate,
and is sampled on the first physics step at or after it is due. Sim time is integer nanoseconds.
Deterministic: a fresh Simulator (or a `reset`) with the same seed and commands reproduces the same
trajectory bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet as p

from sim.boundary import build_boundary
from sim.config import SCAN_SOURCES, SimOptions, VehicleConfig, WorldConfig, load_vehicle_config, load_world_config
from sim.gnss import make_receiver
from sim.imu import Imu
from sim.readings import GroundTruth, ImuSample, Odometry, SemanticScan, SpeedSample, StepOutput
from sim.scene import build_scene, build_terrain_mesh
from sim.segmentation import SegmentationSensor
from sim.sensors import SemanticLidar, WheelOdometry, semantic_patch, yaw_of
from sim.vehicle import SkidSteerVehicle
from sim.world import World

SETTLE_TIME = 0.5  # s of physics (not counted in sim time) letting the robot settle on its wheels
CANDIDATE_REFRESH = 0.2  # s between refreshes of the list of nearby soft bushes


def _period_ns(rate_hz: float) -> int:
    return max(1, int(round(1e9 / rate_hz)))


class Simulator:
    """Off-road skid-steer simulator (pybullet DIRECT by default; `gui=True` opens a window)."""

    def __init__(
        self,
        world: str | Path | WorldConfig | World = "worlds/default.yaml",
        vehicle: str | Path | VehicleConfig = "vehicle/warthog.yaml",
        seed: int = 0,
        options: SimOptions | None = None,
        gui: bool | None = None,
        perception: str | None = None,
        pose: tuple[float, float, float] | None = None,
    ):
        """`pose` (x, y, yaw): where the vehicle starts, settled there once as a `reset` into the world
        would (default the world's spawn pose)."""
        self.options = options or SimOptions()
        if gui is not None or perception is not None:
            from sim.config import replace

            self.options = replace(
                self.options,
                **({"gui": gui} if gui is not None else {}),
                **({"perception": perception} if perception is not None else {}),
            )
        self.vehicle_config = vehicle if isinstance(vehicle, VehicleConfig) else load_vehicle_config(vehicle)
        self.dt_ns = _period_ns(self.options.physics_rate_hz)
        self.dt = self.dt_ns * 1e-9
        self.client = p.connect(p.GUI if self.options.gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to pybullet")
        # a second, terrain-only client for the lidar's ground rays (see SemanticLidar)
        self.ray_client = p.connect(p.DIRECT)
        self.initial_output = self.reset(world, seed, pose)

    # ------------------------------------------------------------------ lifecycle

    def reset(
        self,
        world: str | Path | WorldConfig | World | None = None,
        seed: int | None = None,
        pose: tuple[float, float, float] | None = None,
    ) -> StepOutput:
        """Start over in a (new) world and/or seed; time restarts at 0. Returns the t=0 samples. The same
        World object again (the sim node caches them) keeps terrain and bushes and makes only the vehicle anew.

        `world` None keeps the current world config; `seed` None keeps the current seed; `pose`
        (x, y, yaw) defaults to the world's spawn pose.
        """
        if world is None:
            world = self.world.config
        if seed is None:
            seed = self.seed
        if isinstance(world, World):
            if world.seed != seed:
                world = World(world.config, seed)
        else:
            cfg = world if isinstance(world, WorldConfig) else load_world_config(world)
            world = World(cfg, seed)
        same_scene = getattr(self, "world", None) is world and getattr(self, "vehicle", None) is not None
        self.world: World = world
        self.seed: int = int(seed)
        cid = self.client
        if same_scene:
            self._rebuild_vehicle()
        else:
            self._build(world)
        # per-run random streams, independent of the world's
        seq = np.random.SeedSequence([self.seed, 0x51A])
        sensor_rng = np.random.default_rng(seq)
        s = self.vehicle_config.sensors
        self.odometry_model = WheelOdometry(
            self.vehicle_config.wheel_radius, sensor_rng, s.gyro_noise_std, s.gyro_bias_std, self.dt
        )
        self.imu = Imu(s.imu, np.random.default_rng(np.random.SeedSequence([self.seed, 0x1A0])))  # own stream
        self.gnss = make_receiver(s.gnss, world.classes, self.seed)  # None when off; own stream (sim/gnss.py)
        ray_client = self.ray_client if s.lidar.backend == "fast" else cid
        self.lidar = SemanticLidar(cid, s.lidar, world, self.scene, ray_client=ray_client)
        self._scan_sources = SCAN_SOURCES[self.options.perception]
        # its own stream (as the IMU's): adding the sensor changes no other sensor's draws
        self.segmentation = SegmentationSensor(
            s.segmentation,
            world,
            self.lidar,
            self.ray_client,
            np.random.default_rng(np.random.SeedSequence([self.seed, 0x5E6])),
        )
        self._bush_xy = world.bushes.position
        soft = ~world.bushes.rigid
        self._soft_index = np.flatnonzero(soft)
        c = self.vehicle_config
        self._foot = (max(c.chassis_size[0] / 2, c.wheelbase / 2 + c.wheel_radius), c.track_width / 2 + 0.15)
        self._reach = (
            math.hypot(*self._foot)
            + (float(world.bushes.radius.max()) if len(world.bushes) else 0.0)
            + c.max_speed * CANDIDATE_REFRESH
            + 1.0
        )
        self._engage = world.config.bushes.engage_depth
        self.time_ns = 0
        self._steps = 0
        self.place(*(pose if pose is not None else world.config.spawn), settle=True)
        return self.observe()

    def _build(self, world: World) -> None:
        """A fresh pybullet world: terrain, bushes, the vehicle; the ray client's terrain mesh."""
        cid = self.client
        p.resetSimulation(physicsClientId=cid)
        if self.options.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 0, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        # Pyramid friction: with the implicit cone, Bullet's multibody contacts gave a heading-dependent
        # (4-fold, world-aligned) turning resistance; the pyramid behaves the same at every heading.
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSubSteps=0,
            numSolverIterations=self.options.solver_iterations,
            deterministicOverlappingPairs=1,
            enableConeFriction=0,
            physicsClientId=cid,
        )
        # soft bushes as bodies only where something looks at them: the window, Bullet's own lidar rays
        s = self.vehicle_config.sensors
        self.scene = build_scene(
            cid, world, self.options.gui, soft_bodies=self.options.gui or s.lidar.backend == "bullet"
        )
        self.boundary = build_boundary(cid, world)  # the berm at the border (sim/boundary.py)
        self.vehicle = SkidSteerVehicle(cid, self.vehicle_config, self.options.gui)
        if self.options.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1, physicsClientId=cid)
        p.resetSimulation(physicsClientId=self.ray_client)
        build_terrain_mesh(self.ray_client, world)

    def _rebuild_vehicle(self) -> None:
        """Same world again (a served trial's reset): terrain and bushes are static and keep no state, so
        only the vehicle is made anew (its contacts and solver caches go with the old body). Cheaper than
        rebuilding the scene, and the trajectory is bit for bit a fresh simulator's (tests/test_sim_determinism.py)."""
        p.removeBody(self.vehicle.body, physicsClientId=self.client)
        self.vehicle = SkidSteerVehicle(self.client, self.vehicle_config, self.options.gui)

    @property
    def half_footprint(self) -> tuple[float, float]:
        """Half length and half width (m) of the box bushes are tested against (wheels included)."""
        return self._foot

    def close(self) -> None:
        """Disconnect from pybullet."""
        for attr in ("ray_client", "client"):
            cid = getattr(self, attr, -1)
            if cid >= 0:
                try:
                    p.disconnect(physicsClientId=cid)
                except p.error:
                    pass
                setattr(self, attr, -1)

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ control

    @property
    def time(self) -> float:
        """Sim time in seconds."""
        return self.time_ns * 1e-9

    @property
    def command(self) -> tuple[float, float]:
        """The sanitised (left, right) wheel command in use (rad/s)."""
        return self.vehicle.command

    def set_command(self, left: float, right: float) -> tuple[float, float]:
        """Set the wheel angular velocities (rad/s); bad values are clamped (see SkidSteerVehicle)."""
        return self.vehicle.set_command(left, right)

    def place(self, x: float, y: float, yaw: float, settle: bool = True) -> None:
        """Teleport the robot to (x, y, yaw) on the terrain, at rest, with zero command; the odometry
        restarts at the new true pose. `settle` runs a short untimed physics spell to land the wheels."""
        z = float(self.world.height_at(np.array([x, y]))) + self.vehicle_config.wheel_radius + 0.03
        self.vehicle.place(x, y, z, yaw)
        self.vehicle.set_command(0.0, 0.0)
        if settle:
            for _ in range(int(SETTLE_TIME / self.dt)):
                self.vehicle.apply_motors()
                p.stepSimulation(physicsClientId=self.client)
        pos, orn = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        self.odometry_model.reset(pos[0], pos[1], yaw_of(orn))
        self.imu.restart(self.time_ns, np.asarray(p.getBaseVelocity(self.vehicle.body, physicsClientId=self.client)[0]))
        self._refresh_candidates(pos)
        s = self.vehicle_config.sensors
        self._period = {
            "gt": _period_ns(s.ground_truth_rate_hz),
            "odom": _period_ns(s.odometry_rate_hz),
            "speed": _period_ns(s.speed_label_rate_hz),
            "lidar": _period_ns(s.lidar.rate_hz),
            "patch": _period_ns(s.patch.rate_hz),
            "segmentation": _period_ns(s.segmentation.rate_hz),
            "imu": _period_ns(s.imu.rate_hz),
        }
        if self.gnss is not None:
            self._period["gnss"] = _period_ns(s.gnss.rate_hz)
            self.gnss.queue.clear()  # (a fix of where the robot was before the teleport is no use)
        self._schedule_after(self.time_ns)

    def _schedule_after(self, t_ns: int) -> None:
        """Next sample of every sensor: the first multiple of its period after t_ns (aligned stamps)."""
        self._next = {key: (t_ns // period + 1) * period for key, period in self._period.items()}

    def step(
        self, duration: float | None = None, command: tuple[float, float] | None = None, steps: int | None = None
    ) -> StepOutput:
        """Advance by `duration` seconds (a whole number of physics steps) or `steps` physics steps,
        optionally setting a new wheel command first. Returns the sensor samples due on the way."""
        if command is not None:
            self.set_command(*command)
        if steps is None:
            if duration is None:
                raise ValueError("give a duration or a number of steps")
            steps = int(round(duration * 1e9 / self.dt_ns))
            if abs(steps * self.dt_ns - duration * 1e9) > 1e3:
                raise ValueError(f"duration {duration} s is not a multiple of the physics step {self.dt} s")
        out = StepOutput(self.time_ns)
        for _ in range(int(steps)):
            self._physics_step()
            self._sample_due(out)
        out.time_ns = self.time_ns
        return out

    advance = step

    # ------------------------------------------------------------------ internals

    def _refresh_candidates(self, pos: tuple[float, ...] | np.ndarray) -> None:
        idx = self._soft_index
        if idx.size:
            d = np.hypot(self._bush_xy[idx, 0] - pos[0], self._bush_xy[idx, 1] - pos[1])
            idx = idx[d < self._reach]
        b = self.world.bushes
        self._cand_xy = self._bush_xy[idx]
        self._cand_r = b.radius[idx]
        self._cand_c1 = b.drag_linear[idx]
        self._cand_c2 = b.drag_quadratic[idx]

    def _soft_bush_drag(self, x: float, y: float, c: float, s: float) -> tuple[float, float]:
        """Summed (linear, quadratic) drag coefficients of the soft bushes overlapping the footprint."""
        if self._cand_xy.shape[0] == 0:
            return 0.0, 0.0
        dx = self._cand_xy[:, 0] - x
        dy = self._cand_xy[:, 1] - y
        lx = np.abs(c * dx + s * dy) - self._foot[0]
        ly = np.abs(-s * dx + c * dy) - self._foot[1]
        dist = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
        engage = np.clip((self._cand_r - dist) / self._engage, 0.0, 1.0)
        if not engage.any():
            return 0.0, 0.0
        return float(engage @ self._cand_c1), float(engage @ self._cand_c2)

    def _physics_step(self) -> None:
        cid, body = self.client, self.vehicle.body
        wheel_speeds = self.vehicle.apply_motors()
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        qx, qy, qz, qw = orn
        # body x axis (heading) and z axis in the world frame
        hx, hy = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz)
        zx, zy, zz = 2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)
        yaw_rate = ang[0] * zx + ang[1] * zy + ang[2] * zz
        self.odometry_model.update(wheel_speeds, yaw_rate)
        self._steps += 1
        if self._steps % max(1, int(round(CANDIDATE_REFRESH / self.dt))) == 0:
            self._refresh_candidates(pos)
        norm = math.hypot(hx, hy) or 1.0
        c1, c2 = self._soft_bush_drag(pos[0], pos[1], hx / norm, hy / norm)
        label = self._class_under(pos[0], pos[1])
        if label >= 0:
            c1 += self.world.ground_drag[label, 0]
            c2 += self.world.ground_drag[label, 1]
        if c1 > 0.0 or c2 > 0.0:
            speed = math.hypot(lin[0], lin[1])
            k = c1 + c2 * speed
            p.applyExternalForce(body, -1, [-k * lin[0], -k * lin[1], 0.0], pos, p.WORLD_FRAME, physicsClientId=cid)
            arm = self.vehicle_config.yaw_drag_arm
            p.applyExternalTorque(body, -1, [0.0, 0.0, -c1 * arm * arm * ang[2]], p.WORLD_FRAME, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        self.time_ns += self.dt_ns

    def _class_under(self, x: float, y: float) -> int:
        res = self.world.label_resolution
        col, row = math.floor(x / res), math.floor(y / res)
        h, w = self.world.labels.shape
        return int(self.world.labels[row, col]) if 0 <= row < h and 0 <= col < w else -1

    def _sample_due(self, out: StepOutput) -> None:
        t = self.time_ns
        nxt = self._next
        gnss = self.gnss
        if gnss is not None and gnss.queue and gnss.queue[0].delivered_ns <= t:
            out.gnss.extend(gnss.deliver(t))
        if t < min(nxt.values()):
            return
        for key in ("gt", "odom", "speed", "imu", "lidar", "patch", "segmentation"):
            if t >= nxt[key]:
                period = self._period[key]
                nxt[key] += period * ((t - nxt[key]) // period + 1)
                if key == "gt":
                    out.ground_truth.append(self.ground_truth())
                elif key == "odom":
                    out.odometry.append(self.odometry())
                elif key == "speed":
                    out.speed_samples.append(self.speed_sample())
                elif key == "imu":
                    out.imu.append(self.imu_sample())
                elif key in self._scan_sources:
                    out.scans += self.scans_of(key)
        if gnss is not None and t >= nxt["gnss"]:
            nxt["gnss"] += self._period["gnss"] * ((t - nxt["gnss"]) // self._period["gnss"] + 1)
            self.gnss_measure()

    # ------------------------------------------------------------------ sensors (sample now)

    def observe(self) -> StepOutput:
        """Sample every sensor now (used at reset for the t=0 messages)."""
        out = StepOutput(
            self.time_ns, [self.ground_truth()], [self.odometry()], [], [self.speed_sample()], [self.imu_sample()]
        )
        for source in self._scan_sources:
            out.scans += self.scans_of(source)
        self._schedule_after(self.time_ns)
        return out

    def ground_truth(self) -> GroundTruth:
        """True pose and body velocity now."""
        cid, body = self.client, self.vehicle.body
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        from sim.sensors import rotation_matrix

        rot = rotation_matrix(orn)
        v_body = rot.T @ np.asarray(lin)
        w_body = rot.T @ np.asarray(ang)
        return GroundTruth(
            self.time_ns,
            np.asarray(pos, dtype=float),
            np.asarray(orn, dtype=float),
            yaw_of(orn),
            float(v_body[0]),
            float(v_body[1]),
            float(w_body[2]),
            np.asarray(lin, dtype=float),
            np.asarray(ang, dtype=float),
        )

    def odometry(self) -> Odometry:
        """The wheel-odometry + gyro pose estimate now (odom frame)."""
        o = self.odometry_model
        return Odometry(
            self.time_ns, o.x, o.y, o.yaw, o.forward_speed, o.yaw_rate, np.asarray(o.wheel_speeds, dtype=float)
        )

    def imu_sample(self) -> ImuSample:
        """An IMU reading now (sim/imu.py: mean acceleration since the last reading, rate now)."""
        from sim.sensors import rotation_matrix

        pos, orn = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        lin, ang = p.getBaseVelocity(self.vehicle.body, physicsClientId=self.client)
        return self.imu.sample(self.time_ns, rotation_matrix(orn), np.asarray(lin), np.asarray(ang))

    def speed_sample(self) -> SpeedSample:
        """(commanded speed, class under the robot, realized speed) now."""
        gt = self.ground_truth()
        left, right = self.vehicle.command
        r, track = self.vehicle_config.wheel_radius, self.vehicle_config.track_width
        label = self._class_under(float(gt.position[0]), float(gt.position[1]))
        return SpeedSample(
            self.time_ns,
            r * (left + right) / 2.0,
            gt.forward_speed,
            label,
            r * (right - left) / track,
            gt.yaw_rate,
            (left, right),
        )

    def scans_of(self, source: str) -> list[SemanticScan]:
        """The scans of one semantic source now: lidar, patch, or segmentation (one per view)."""
        if source == "lidar":
            return [self.lidar_scan()]
        if source == "patch":
            return [self.patch_scan()]
        return self.segmentation_scans()

    def segmentation_scans(self) -> list[SemanticScan]:
        """The segmentation sensor's scans now (camera, then lidar), whatever the perception option."""
        pos, orn = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        return self.segmentation.scan(self.time_ns, np.asarray(pos, dtype=float), np.asarray(orn, dtype=float))

    def gnss_measure(self) -> None:
        """The receiver measures the true position now (the fix is delivered after its latency)."""
        assert self.gnss is not None
        pos, _ = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        self.gnss.measure(self.time_ns, np.asarray(pos, dtype=float), self._class_under(pos[0], pos[1]))

    def lidar_scan(self) -> SemanticScan:
        """A semantic lidar scan now (whatever the perception option)."""
        pos, orn = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        return self.lidar.scan(self.time_ns, np.asarray(pos, dtype=float), np.asarray(orn, dtype=float))

    def patch_scan(self) -> SemanticScan:
        """A semantic patch now (whatever the perception option)."""
        pos, orn = p.getBasePositionAndOrientation(self.vehicle.body, physicsClientId=self.client)
        return semantic_patch(
            self.world,
            self.vehicle_config.sensors.patch,
            self.time_ns,
            np.asarray(pos, dtype=float),
            np.asarray(orn, dtype=float),
        )
