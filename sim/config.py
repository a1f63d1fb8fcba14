"""Typed simulator configuration: world (configs/worlds/*.yaml), vehicle + sensors (configs/vehicle/*.yaml).

Loaded through stack.config so a bad file fails at start with the file, the dotted field and the reason.
Cross-field checks (class names, areas, routes) run in `check_world_config`, called by the loader and
by `World`, so configs built in code are checked the same way.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from stack.config import ConfigError, load_dataclass

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (m, world frame)
UNKNOWN_LABEL = -1
RESERVED_CLASS_NAMES = ("unknown",)


def _check_range(name: str, pair: tuple[float, float], low: float = 0.0, strict: bool = False) -> None:
    a, b = pair
    if a > b:
        raise ValueError(f"{name}: lower bound {a} is above upper bound {b}")
    if a < low or (strict and a <= low):
        raise ValueError(f"{name}: must be {'>' if strict else '>='} {low}, got {a}")


def _check_bounds(name: str, bounds: Bounds) -> None:
    if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise ValueError(f"{name}: expected [xmin, ymin, xmax, ymax] with min < max, got {list(bounds)}")


# --------------------------------------------------------------------------------------------- world


@dataclass(frozen=True)
class TerrainConfig:
    """Heightfield: gentle relief as a sum of random low-frequency waves."""

    resolution: float = 1.0          # m between heightfield vertices
    relief_amplitude: float = 0.3    # m, peak of the summed relief
    relief_wavelength: float = 30.0  # m, typical wavelength of the relief
    relief_components: int = 6       # number of random waves summed
    friction: float = 0.9            # terrain lateral friction (combined with the wheels')

    def validate(self) -> None:
        if not self.resolution > 0:
            raise ValueError(f"resolution: must be > 0, got {self.resolution}")
        if self.relief_amplitude < 0:
            raise ValueError(f"relief_amplitude: must be >= 0, got {self.relief_amplitude}")
        if not self.relief_wavelength > 0:
            raise ValueError(f"relief_wavelength: must be > 0, got {self.relief_wavelength}")
        if self.relief_components < 0:
            raise ValueError(f"relief_components: must be >= 0, got {self.relief_components}")
        if not self.friction > 0:
            raise ValueError(f"friction: must be > 0, got {self.friction}")


@dataclass(frozen=True)
class RegionConfig:
    """Paint one ground class over a region; later regions paint over earlier ones.

    shape: `rect` (bounds), `circle` (center, radius), or `noise` (a smooth random blob field filling
    `fraction` of bounds, feature size `scale`). `area` names an area whose bounds are used.
    """

    fill: str
    shape: Literal["rect", "circle", "noise"] = "rect"
    bounds: Bounds | None = None
    area: str | None = None
    center: tuple[float, float] | None = None
    radius: float | None = None
    fraction: float = 0.5
    scale: float = 6.0

    def validate(self) -> None:
        if self.shape == "circle":
            if self.center is None:
                raise ValueError("center: required for a circle region")
            if self.radius is None or not self.radius > 0:
                raise ValueError(f"radius: a circle region needs a radius > 0, got {self.radius}")
        elif self.bounds is None and self.area is None:
            raise ValueError(f"bounds: a {self.shape} region needs bounds or an area")
        if self.bounds is not None:
            _check_bounds("bounds", self.bounds)
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"fraction: must be in [0, 1], got {self.fraction}")
        if not self.scale > 0:
            raise ValueError(f"scale: must be > 0, got {self.scale}")


@dataclass(frozen=True)
class GroundConfig:
    """Ground class per cell: a base class painted over by regions."""

    resolution: float = 0.5
    base: str = "dirt"
    regions: list[RegionConfig] = field(default_factory=list)

    def validate(self) -> None:
        if not self.resolution > 0:
            raise ValueError(f"resolution: must be > 0, got {self.resolution}")


@dataclass(frozen=True)
class GroundPhysics:
    """Resistance of a ground class on the robot: F = -(drag_linear + drag_quadratic*|v|) * v (N)."""

    drag_linear: float = 0.0     # N per m/s
    drag_quadratic: float = 0.0  # N per (m/s)^2

    def validate(self) -> None:
        if self.drag_linear < 0:
            raise ValueError(f"drag_linear: must be >= 0, got {self.drag_linear}")
        if self.drag_quadratic < 0:
            raise ValueError(f"drag_quadratic: must be >= 0, got {self.drag_quadratic}")


@dataclass(frozen=True)
class BushConfig:
    """Bushes scattered over `on_classes` ground. A `rigid_fraction` of them are static obstacles; the
    others do not collide with the robot but drag it, F = -(c1 + c2*|v|)*v, c1/c2 drawn per bush."""

    on_classes: list[str] = field(default_factory=lambda: ["vegetation"])
    label: str = "vegetation"          # semantic class the sensors report for a bush
    density: float = 0.07              # bushes per m^2 of on_classes ground (before spacing rejection)
    radius: tuple[float, float] = (0.4, 0.8)      # m, uniform
    height: tuple[float, float] = (0.8, 1.6)      # m, uniform
    min_gap: float = 0.2               # m, minimum free gap between two bushes
    rigid_fraction: float = 0.25
    soft_drag_linear: tuple[float, float] = (100.0, 250.0)    # N per m/s, uniform per bush (sim/calibration.py)
    soft_drag_quadratic: tuple[float, float] = (0.0, 10.0)    # N per (m/s)^2, uniform per bush
    engage_depth: float = 0.3          # m of overlap over which a soft bush's drag ramps up to full
    keep_clear: float = 3.0            # m, no bush within this radius of the spawn and route endpoints
    edge_margin: float = 0.0           # m; a bush stands only where the ground within radius + margin is
                                       # on_classes, so a robot touching it is itself over that class

    def validate(self) -> None:
        if self.density < 0:
            raise ValueError(f"density: must be >= 0, got {self.density}")
        _check_range("radius", self.radius, 0.0, strict=True)
        _check_range("height", self.height, 0.0, strict=True)
        _check_range("soft_drag_linear", self.soft_drag_linear)
        _check_range("soft_drag_quadratic", self.soft_drag_quadratic)
        if self.min_gap < 0:
            raise ValueError(f"min_gap: must be >= 0, got {self.min_gap}")
        if not 0.0 <= self.rigid_fraction <= 1.0:
            raise ValueError(f"rigid_fraction: must be in [0, 1], got {self.rigid_fraction}")
        if not self.engage_depth > 0:
            raise ValueError(f"engage_depth: must be > 0, got {self.engage_depth}")
        if self.keep_clear < 0:
            raise ValueError(f"keep_clear: must be >= 0, got {self.keep_clear}")
        if self.edge_margin < 0:
            raise ValueError(f"edge_margin: must be >= 0, got {self.edge_margin}")


@dataclass(frozen=True)
class RouteConfig:
    """A navigation task in the test area: start pose (x, y, yaw) and goal position (x, y)."""

    name: str
    start: tuple[float, float, float]
    goal: tuple[float, float]


@dataclass(frozen=True)
class WorldConfig:
    """A world: size, classes, terrain, ground classes, bushes, named areas, spawn pose, test routes.

    The world spans x in [0, size[0]], y in [0, size[1]] (world frame, metres).
    """

    name: str
    size: tuple[float, float]
    classes: list[str]
    areas: dict[str, Bounds]
    spawn: tuple[float, float, float]        # robot start pose (x, y, yaw) for data collection
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    ground_physics: dict[str, GroundPhysics] = field(default_factory=dict)
    bushes: BushConfig = field(default_factory=BushConfig)
    routes: list[RouteConfig] = field(default_factory=list)

    def validate(self) -> None:
        if not (self.size[0] > 0 and self.size[1] > 0):
            raise ValueError(f"size: must be positive, got {list(self.size)}")
        for name, bounds in self.areas.items():
            _check_bounds(f"areas.{name}", bounds)

    def class_index(self, name: str) -> int:
        """Label of a class name (raises KeyError if unknown)."""
        return self.classes.index(name)


def check_world_config(cfg: WorldConfig, file: str | Path | None = None) -> None:
    """Cross-field checks: class names exist, areas and routes lie in the world. Raises ConfigError."""

    def fail(fieldname: str, reason: str) -> None:
        raise ConfigError(reason, file=file, field=fieldname)

    if not cfg.classes:
        fail("classes", "needs at least one class")
    if len(set(cfg.classes)) != len(cfg.classes):
        fail("classes", f"duplicate class names in {cfg.classes}")
    if len(cfg.classes) > 127:
        fail("classes", "at most 127 classes (labels are int8)")
    for i, name in enumerate(cfg.classes):
        if name in RESERVED_CLASS_NAMES:
            fail(f"classes[{i}]", f"'{name}' is reserved (label {UNKNOWN_LABEL})")
    known = set(cfg.classes)

    def need_class(fieldname: str, name: str) -> None:
        if name not in known:
            fail(fieldname, f"unknown class '{name}' (classes: {cfg.classes})")

    need_class("ground.base", cfg.ground.base)
    for i, region in enumerate(cfg.ground.regions):
        need_class(f"ground.regions[{i}].fill", region.fill)
        if region.area is not None and region.area not in cfg.areas:
            fail(f"ground.regions[{i}].area", f"unknown area '{region.area}' (areas: {sorted(cfg.areas)})")
    for name in cfg.ground_physics:
        need_class(f"ground_physics.{name}", name)
    for i, name in enumerate(cfg.bushes.on_classes):
        need_class(f"bushes.on_classes[{i}]", name)
    need_class("bushes.label", cfg.bushes.label)
    for required in ("train", "test"):
        if required not in cfg.areas:
            fail(f"areas.{required}", "missing (a world needs a train and a test area)")
    sx, sy = cfg.size

    def inside(bounds: Bounds, x: float, y: float) -> bool:
        return bounds[0] <= x <= bounds[2] and bounds[1] <= y <= bounds[3]

    for name, b in cfg.areas.items():
        if b[0] < 0 or b[1] < 0 or b[2] > sx or b[3] > sy:
            fail(f"areas.{name}", f"{list(b)} is outside the world [0, 0, {sx}, {sy}]")
    if not inside(cfg.areas["train"], cfg.spawn[0], cfg.spawn[1]):
        fail("spawn", f"{list(cfg.spawn)} is outside the train area {list(cfg.areas['train'])}")
    names = set()
    for i, route in enumerate(cfg.routes):
        if route.name in names:
            fail(f"routes[{i}].name", f"duplicate route name '{route.name}'")
        names.add(route.name)
        if not inside(cfg.areas["test"], route.start[0], route.start[1]):
            fail(f"routes[{i}].start", f"{list(route.start)} is outside the test area")
        if not inside(cfg.areas["test"], route.goal[0], route.goal[1]):
            fail(f"routes[{i}].goal", f"{list(route.goal)} is outside the test area")


def load_world_config(path: str | Path = "worlds/default.yaml",
                      overrides: dict[str, Any] | None = None) -> WorldConfig:
    """Load and fully check a world config (relative paths resolve under configs/)."""
    from stack.config import resolve_config_path

    file = resolve_config_path(path)
    cfg = load_dataclass(WorldConfig, file, overrides)
    check_world_config(cfg, file)
    return cfg


# ----------------------------------------------------------------------------------- vehicle/sensors


@dataclass(frozen=True)
class LidarConfig:
    """Semantic lidar: azimuth_count rays over 360 deg at each elevation angle."""

    rate_hz: float = 10.0
    azimuth_count: int = 512
    elevations_deg: list[float] = field(default_factory=lambda: [-20.0, -13.0, -8.0, -4.0, -1.5, 0.0])
    max_range: float = 30.0
    mount: tuple[float, float, float] = (0.3, 0.0, 0.75)   # sensor origin in base_link (m)
    threads: int = 1   # rayTestBatch threads (0: let Bullet decide)
    backend: Literal["fast", "bullet"] = "fast"   # bush hits: vectorised numpy (fast) or Bullet rays

    def validate(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {self.rate_hz}")
        if self.azimuth_count < 1:
            raise ValueError(f"azimuth_count: must be >= 1, got {self.azimuth_count}")
        if not self.elevations_deg:
            raise ValueError("elevations_deg: needs at least one angle")
        if any(not -60.0 <= e <= 60.0 for e in self.elevations_deg):
            raise ValueError(f"elevations_deg: angles must lie in [-60, 60], got {self.elevations_deg}")
        if not self.max_range > 0:
            raise ValueError(f"max_range: must be > 0, got {self.max_range}")
        if self.threads < 0:
            raise ValueError(f"threads: must be >= 0, got {self.threads}")


@dataclass(frozen=True)
class PatchConfig:
    """Cheap semantic sensor: ground-truth classes of the cells in a square window around the robot."""

    rate_hz: float = 10.0
    half_size: float = 20.0   # m, window is [-half_size, half_size]^2 around the robot (world-aligned)
    resolution: float = 0.4   # m, one point per cell centre

    def validate(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {self.rate_hz}")
        if not self.half_size > 0:
            raise ValueError(f"half_size: must be > 0, got {self.half_size}")
        if not self.resolution > 0:
            raise ValueError(f"resolution: must be > 0, got {self.resolution}")


@dataclass(frozen=True)
class ImuConfig:
    """IMU (sim/imu.py): rate, per-axis bias (drawn per reset) and white noise per sample."""

    rate_hz: float = 100.0
    accel_noise_std: float = 0.05        # m/s² per sample
    accel_bias_std: float = 0.02         # m/s², constant per run
    gyro_noise_std: float = 0.005        # rad/s per sample
    gyro_bias_std: float = 0.002         # rad/s, constant per run

    def validate(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {self.rate_hz}")
        for name in ("accel_noise_std", "accel_bias_std", "gyro_noise_std", "gyro_bias_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class SensorsConfig:
    """Rates (Hz) and noise of the vehicle's sensors."""

    ground_truth_rate_hz: float = 50.0
    odometry_rate_hz: float = 50.0
    speed_label_rate_hz: float = 100.0   # (commanded speed, class under robot, realized speed) samples
    gyro_noise_std: float = 0.005        # rad/s, white noise per physics step
    gyro_bias_std: float = 0.002         # rad/s, constant bias drawn per reset
    imu: ImuConfig = field(default_factory=ImuConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    patch: PatchConfig = field(default_factory=PatchConfig)

    def validate(self) -> None:
        for name in ("ground_truth_rate_hz", "odometry_rate_hz", "speed_label_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("gyro_noise_std", "gyro_bias_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class VehicleConfig:
    """Skid-steer vehicle. The first keys are shared with the controller (stack.config.VehicleGeometry)."""

    name: str
    wheel_radius: float
    track_width: float
    max_wheel_speed: float
    wheelbase: float = 1.0                 # m, front-rear axle distance
    chassis_size: tuple[float, float, float] = (1.5, 0.9, 0.35)   # m, box length x width x height
    chassis_z: float = 0.12                # m, chassis box centre above the axles
    chassis_mass: float = 240.0            # kg
    wheel_mass: float = 10.0               # kg each
    wheel_inertia: float = 1.2             # kg m^2 about the axle: wheel + gearbox-reflected motor rotor
    motor_gain: float = 200.0              # N m per rad/s of wheel-speed error (finite: loads slow it)
    motor_max_torque: float = 250.0        # N m per wheel
    wheel_friction: float = 0.8            # lateral friction coefficient of the wheels
    wheel_anisotropic_friction: tuple[float, float, float] = (1.0, 0.7, 1.0)  # wheel-link frame scale
    wheel_contact_stiffness: float = 30000.0  # N/m: compliant tyre contact, shares the load over 4 wheels
    wheel_contact_damping: float = 2000.0     # N s/m
    yaw_drag_arm: float = 0.5              # m, lever arm turning a drag coefficient into a yaw damping
    sensors: SensorsConfig = field(default_factory=SensorsConfig)

    def validate(self) -> None:
        for name in ("wheel_radius", "track_width", "max_wheel_speed", "wheelbase", "chassis_mass",
                     "wheel_mass", "wheel_inertia", "motor_gain", "motor_max_torque", "wheel_friction",
                     "wheel_contact_stiffness", "wheel_contact_damping"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if any(not s > 0 for s in self.chassis_size):
            raise ValueError(f"chassis_size: must be positive, got {list(self.chassis_size)}")
        if any(s < 0 for s in self.wheel_anisotropic_friction):
            raise ValueError("wheel_anisotropic_friction: must be >= 0")
        if self.yaw_drag_arm < 0:
            raise ValueError(f"yaw_drag_arm: must be >= 0, got {self.yaw_drag_arm}")

    @property
    def max_speed(self) -> float:
        """Top forward speed (m/s)."""
        return self.wheel_radius * self.max_wheel_speed


def load_vehicle_config(path: str | Path = "vehicle/warthog.yaml",
                        overrides: dict[str, Any] | None = None) -> VehicleConfig:
    """Load the full vehicle config (shared geometry + simulator keys)."""
    return load_dataclass(VehicleConfig, path, overrides)


@dataclass(frozen=True)
class SimOptions:
    """How the simulator runs (not what it simulates)."""

    physics_rate_hz: float = 200.0
    perception: Literal["lidar", "patch", "both", "none"] = "patch"
    solver_iterations: int = 10
    gui: bool = False

    def validate(self) -> None:
        if not self.physics_rate_hz >= 100.0:
            raise ValueError(f"physics_rate_hz: must be >= 100, got {self.physics_rate_hz}")
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations: must be >= 1, got {self.solver_iterations}")


def replace(cfg: Any, **changes: Any) -> Any:
    """dataclasses.replace, re-running validation."""
    out = dataclasses.replace(cfg, **changes)
    check = getattr(out, "validate", None)
    if callable(check):
        check()
    return out
