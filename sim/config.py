"""Typed simulator configuration: world (configs/worlds/*.yaml), vehicle + sensors (configs/vehicle/*.yaml).

Loaded through stack.config so a bad file fails at start with the file, the dotted field and the reason.
Cross-field checks (class names, areas, routes) run in `check_world_config`, called by the loader and
by `World`, so configs built in code are checked the same way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from stack.config import (
    ConfigError,
    Fraction,
    NonNegFloat,
    NonNegInt,
    PosFloat,
    PosInt,
    check_config,
    each,
    ge,
    gt,
    in_range,
    load_dataclass,
    matches,
    non_empty,
)

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (m, world frame)
UNKNOWN_LABEL = -1
MAX_GRID_CELLS = 4_000_000  # per world grid (ground classes, heightfield): 1 km x 1 km at 0.5 m
MAX_BUSH_CANDIDATES = 1_000_000  # density x area, before spacing rejection
RESERVED_CLASS_NAMES = ("unknown",)


# (low, high) uniform ranges and [xmin, ymin, xmax, ymax] boxes, as declared field constraints
POSITIVE_RANGE = matches(lambda r: 0 < r[0] <= r[1], "must be [low, high] with 0 < low <= high")
NON_NEGATIVE_RANGE = matches(lambda r: 0 <= r[0] <= r[1], "must be [low, high] with 0 <= low <= high")
BOX = matches(lambda b: b[0] < b[2] and b[1] < b[3], "expected [xmin, ymin, xmax, ymax] with min < max")


# --------------------------------------------------------------------------------------------- world


@dataclass(frozen=True)
class TerrainConfig:
    """Heightfield: gentle relief as a sum of random low-frequency waves."""

    resolution: PosFloat = 1.0  # m between heightfield vertices
    relief_amplitude: NonNegFloat = 0.3  # m, peak of the summed relief
    relief_wavelength: PosFloat = 30.0  # m, typical wavelength of the relief
    relief_components: NonNegInt = 6  # number of random waves summed
    friction: PosFloat = 0.9  # terrain lateral friction (combined with the wheels')


@dataclass(frozen=True)
class RegionConfig:
    """Paint one ground class over a region; later regions paint over earlier ones.

    shape: `rect` (bounds), `circle` (center, radius), or `noise` (a smooth random blob field filling
    `fraction` of bounds, feature size `scale`). `area` names an area whose bounds are used.
    """

    fill: str
    shape: Literal["rect", "circle", "noise"] = "rect"
    bounds: Annotated[Bounds | None, BOX] = None
    area: str | None = None
    center: tuple[float, float] | None = None
    radius: Annotated[float | None, gt(0)] = None
    fraction: Fraction = 0.5
    scale: PosFloat = 6.0

    def validate(self) -> None:
        """What each shape needs."""
        if self.shape == "circle":
            if self.center is None:
                raise ValueError("center: required for a circle region")
            if self.radius is None:
                raise ValueError("radius: a circle region needs a radius > 0")
        elif self.bounds is None and self.area is None:
            raise ValueError(f"bounds: a {self.shape} region needs bounds or an area")


@dataclass(frozen=True)
class GroundConfig:
    """Ground class per cell: a base class painted over by regions."""

    resolution: PosFloat = 0.5
    base: str = "dirt"
    regions: list[RegionConfig] = field(default_factory=list)


@dataclass(frozen=True)
class GroundPhysics:
    """Resistance of a ground class on the robot: F = -(drag_linear + drag_quadratic*|v|) * v (N)."""

    drag_linear: NonNegFloat = 0.0  # N per m/s
    drag_quadratic: NonNegFloat = 0.0  # N per (m/s)^2


@dataclass(frozen=True)
class BushConfig:
    """Bushes scattered over `on_classes` ground. A `rigid_fraction` of them are static obstacles; the
    others do not collide with the robot but drag it, F = -(c1 + c2*|v|)*v, c1/c2 drawn per bush."""

    on_classes: list[str] = field(default_factory=lambda: ["vegetation"])
    label: str = "vegetation"  # semantic class the sensors report for a bush
    density: NonNegFloat = 0.07  # bushes per m^2 of on_classes ground (before spacing rejection)
    radius: Annotated[tuple[float, float], POSITIVE_RANGE] = (0.4, 0.8)  # m, uniform
    height: Annotated[tuple[float, float], POSITIVE_RANGE] = (0.8, 1.6)  # m, uniform
    min_gap: NonNegFloat = 0.2  # m, minimum free gap between two bushes
    rigid_fraction: Fraction = 0.25
    soft_drag_linear: Annotated[tuple[float, float], NON_NEGATIVE_RANGE] = (100.0, 250.0)  # N per m/s, uniform
    #                                    per bush (sim/calibration.py)
    soft_drag_quadratic: Annotated[tuple[float, float], NON_NEGATIVE_RANGE] = (0.0, 10.0)  # N per (m/s)^2
    engage_depth: PosFloat = 0.3  # m of overlap over which a soft bush's drag ramps up to full
    keep_clear: NonNegFloat = 3.0  # m, no bush within this radius of the spawn and route endpoints
    edge_margin: NonNegFloat = 0.0  # m; a bush stands only where the ground within radius + margin is
    # on_classes, so a robot touching it is itself over that class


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
    size: Annotated[tuple[float, float], each(gt(0))]
    classes: list[str]
    areas: Annotated[dict[str, Bounds], each(BOX)]
    spawn: tuple[float, float, float]  # robot start pose (x, y, yaw) for data collection
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    ground_physics: dict[str, GroundPhysics] = field(default_factory=dict)
    bushes: BushConfig = field(default_factory=BushConfig)
    routes: list[RouteConfig] = field(default_factory=list)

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
    # sizes before anything is allocated: World builds grids of these many cells (and bush candidates)
    for name, res, extra in (
        ("ground.resolution", cfg.ground.resolution, 0),
        ("terrain.resolution", cfg.terrain.resolution, 1),
    ):
        cells = (math.ceil(sx / res) + extra) * (math.ceil(sy / res) + extra)
        if cells > MAX_GRID_CELLS:
            fail(
                name,
                f"a {sx:g} x {sy:g} m world at {res:g} m is {cells:.3g} cells, over the limit of {MAX_GRID_CELLS:,} "
                f"(a larger resolution or a smaller world)",
            )
    bushes = cfg.bushes.density * sx * sy
    if bushes > MAX_BUSH_CANDIDATES:
        fail(
            "bushes.density",
            f"{cfg.bushes.density:g} per m^2 over {sx:g} x {sy:g} m is {bushes:.3g} bushes, "
            f"over the limit of {MAX_BUSH_CANDIDATES:,}",
        )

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


def load_world_config(path: str | Path = "worlds/default.yaml", overrides: dict[str, Any] | None = None) -> WorldConfig:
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

    rate_hz: PosFloat = 10.0
    azimuth_count: PosInt = 512
    elevations_deg: Annotated[list[float], non_empty(), each(in_range(-60, 60))] = field(
        default_factory=lambda: [-20.0, -13.0, -8.0, -4.0, -1.5, 0.0]
    )
    max_range: PosFloat = 30.0
    mount: tuple[float, float, float] = (0.3, 0.0, 0.75)  # sensor origin in base_link (m)
    threads: NonNegInt = 1  # rayTestBatch threads (0: let Bullet decide)
    backend: Literal["fast", "bullet"] = "fast"  # bush hits: vectorised numpy (fast) or Bullet rays


@dataclass(frozen=True)
class PatchConfig:
    """Cheap semantic sensor: ground-truth classes of the cells in a square window around the robot."""

    rate_hz: PosFloat = 10.0
    half_size: PosFloat = 20.0  # m, window is [-half_size, half_size]^2 around the robot (world-aligned)
    resolution: PosFloat = 0.4  # m, one point per cell centre


@dataclass(frozen=True)
class SegmentationConfig:
    """A segmentation network's output (sim/segmentation.py): what it sees and how it errs.

    Views: a forward camera-like frustum (`fov_deg` x `max_range`, sampled every `spacing` metres on the
    ground, one pybullet ray per sample from the camera `mount`) and, with `lidar: true`, the 360 deg lidar's
    hits (LidarConfig). What a ray hits first is what is seen: nothing behind a bush or beyond a crest.

    Error model, per seen point at horizontal range r: accuracy a(r) falls linearly from
    `accuracy_near` at `range_near` to `accuracy_far` at `range_far` (clamped outside). Class i is misread
    with probability e_i(r) = min(1, error_scale[i] * (1 - a(r))), as class j with weight confusion[i][j]
    (row normalised; a class missing from the table errs uniformly to the others). Whether a point is
    misread comes from a latent Gaussian field anchored in the world, smooth over
    `correlation_length_m` and evolving over `correlation_time_s` (AR(1)), so a patch is misread
    consistently for a while, as a network misreads a region, not i.i.d. per point.

    Sources for the defaults: RELLIS-3D (Jiang et al., ICRA 2021) reports a mean IoU of about 0.53 for
    camera and 0.43 for lidar off-road segmentation, with errors growing with range and coming in
    regions; modern networks are over-confident (Guo et al., ICML 2017), hence `calibration`.
    """

    rate_hz: PosFloat = 5.0  # scans per second (each view), a segmentation network's typical rate on a robot
    fov_deg: Annotated[float, in_range(1.0, 360.0)] = 90.0  # horizontal field of view of the camera
    max_range: PosFloat = 25.0  # m, farthest ground sample
    min_range: NonNegFloat = 1.0  # m, nearest ground sample (the camera does not see under the bumper)
    spacing: PosFloat = 0.5  # m between ground samples along range and across (jittered per scan)
    mount: tuple[float, float, float] = (0.4, 0.0, 1.0)  # camera origin in base_link (m)
    lidar: bool = True  # also segment the 360 deg lidar's hits (sensors.lidar) with the same error model
    accuracy_near: Fraction = 0.95
    range_near: NonNegFloat = 2.0  # m
    accuracy_far: Fraction = 0.70
    range_far: PosFloat = 25.0  # m
    error_scale: dict[str, NonNegFloat] = field(default_factory=lambda: {"vegetation": 1.2, "dirt": 0.8})
    confusion: dict[str, dict[str, NonNegFloat]] = field(
        default_factory=lambda: {"vegetation": {"dirt": 1.0}, "dirt": {"vegetation": 1.0}}
    )  # given a misread of the row class, relative weights of what it is read as
    correlation_length_m: PosFloat = 3.0  # m, std of the field's Gaussian smoothing kernel
    correlation_time_s: PosFloat = 2.0  # s, time constant of the field's AR(1) evolution
    field_resolution: PosFloat = 1.0  # m per cell of the latent error field
    calibration: Literal["calibrated", "overconfident"] = "calibrated"
    overconfidence: Fraction = 0.2  # overconfident: the reported error mass is this fraction of the calibrated
    ideal: bool = False  # true: no errors (every seen point reads its true class with probability 1)

    def validate(self) -> None:
        if self.min_range >= self.max_range:
            raise ValueError(f"max_range: must be > min_range, got {self.max_range} <= {self.min_range}")
        if self.range_near >= self.range_far:
            raise ValueError(f"range_far: must be > range_near, got {self.range_far} <= {self.range_near}")
        for name, row in self.confusion.items():
            for other, weight in row.items():
                if not (isinstance(weight, (int, float)) and weight >= 0 and math.isfinite(weight)):
                    raise ValueError(f"confusion.{name}.{other}: must be a finite weight >= 0, got {weight!r}")


@dataclass(frozen=True)
class ImuConfig:
    """IMU (sim/imu.py): rate, per-axis bias (drawn per reset) and white noise per sample."""

    rate_hz: PosFloat = 100.0
    accel_noise_std: NonNegFloat = 0.05  # m/s² per sample
    accel_bias_std: NonNegFloat = 0.02  # m/s², constant per run
    gyro_noise_std: NonNegFloat = 0.005  # rad/s per sample
    gyro_bias_std: NonNegFloat = 0.002  # rad/s, constant per run


@dataclass(frozen=True)
class GnssConfig:
    """Absolute position fixes (sim/gnss.py, docs/long-missions.md): a GNSS-like receiver at `rate_hz`.

    A fix is the true base position plus white noise and a slowly wandering bias (a first-order
    Gauss-Markov process: stationary std `bias_std`, correlation time `bias_time_constant_s`), measured at
    its stamp and delivered `latency_s` later. Whole seconds go without a fix: an outage starts in a second
    with probability `outage_probability` and lasts `outage_s` seconds (uniform), and a second that starts
    with the robot over a `canopy_classes` ground class loses its fixes with probability `canopy_loss`.
    `mode`: none (no fixes: the paper's setting), standard (metre-level), rtk (the rtk_* noise and bias);
    `none`, not `off`, which YAML reads as false."""

    mode: Literal["none", "standard", "rtk"] = "none"
    rate_hz: PosFloat = 5.0
    noise_std: NonNegFloat = 1.2  # m per horizontal axis, white per fix (horizontal RMS 1.7 m)
    bias_std: NonNegFloat = 0.5  # m per horizontal axis, stationary std of the wandering bias
    bias_time_constant_s: PosFloat = 120.0  # s, correlation time of the bias
    vertical_factor: PosFloat = 1.5  # altitude noise and bias are this many times the horizontal
    rtk_noise_std: NonNegFloat = 0.02  # m (mode rtk)
    rtk_bias_std: NonNegFloat = 0.01  # m (mode rtk)
    latency_s: NonNegFloat = 0.1  # s from measurement (the fix's stamp) to delivery
    outage_probability: Fraction = 0.01  # per second without an outage: one starts
    outage_s: Annotated[tuple[float, float], POSITIVE_RANGE] = (2.0, 8.0)  # s, uniform, rounded up to whole s
    canopy_classes: list[str] = field(default_factory=lambda: ["vegetation"])
    canopy_loss: Fraction = 0.3  # probability that a second starting over canopy has no fix


@dataclass(frozen=True)
class SensorsConfig:
    """Rates (Hz) and noise of the vehicle's sensors."""

    ground_truth_rate_hz: PosFloat = 50.0
    odometry_rate_hz: PosFloat = 50.0
    speed_label_rate_hz: PosFloat = 100.0  # (commanded speed, class under robot, realized speed) samples
    gyro_noise_std: NonNegFloat = 0.005  # rad/s, white noise per physics step
    gyro_bias_std: NonNegFloat = 0.002  # rad/s, constant bias drawn per reset
    imu: ImuConfig = field(default_factory=ImuConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    patch: PatchConfig = field(default_factory=PatchConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)


@dataclass(frozen=True)
class VehicleConfig:
    """Skid-steer vehicle. The first keys are shared with the controller (stack.config.VehicleGeometry)."""

    name: str
    wheel_radius: PosFloat
    track_width: PosFloat
    max_wheel_speed: PosFloat
    wheelbase: PosFloat = 1.0  # m, front-rear axle distance
    chassis_size: Annotated[tuple[float, float, float], each(gt(0))] = (1.5, 0.9, 0.35)  # m, box l x w x h
    chassis_z: float = 0.12  # m, chassis box centre above the axles
    chassis_mass: PosFloat = 240.0  # kg
    wheel_mass: PosFloat = 10.0  # kg each
    wheel_inertia: PosFloat = 1.2  # kg m^2 about the axle: wheel + gearbox-reflected motor rotor
    motor_gain: PosFloat = 200.0  # N m per rad/s of wheel-speed error (finite: loads slow it)
    motor_max_torque: PosFloat = 250.0  # N m per wheel
    wheel_friction: PosFloat = 0.8  # lateral friction coefficient of the wheels
    wheel_anisotropic_friction: Annotated[tuple[float, float, float], each(ge(0))] = (1.0, 0.7, 1.0)  # wheel-link
    #                                        frame scale
    wheel_contact_stiffness: PosFloat = 30000.0  # N/m: compliant tyre contact, shares the load over 4 wheels
    wheel_contact_damping: PosFloat = 2000.0  # N s/m
    yaw_drag_arm: NonNegFloat = 0.5  # m, lever arm turning a drag coefficient into a yaw damping
    sensors: SensorsConfig = field(default_factory=SensorsConfig)

    @property
    def max_speed(self) -> float:
        """Top forward speed (m/s)."""
        return self.wheel_radius * self.max_wheel_speed


def load_vehicle_config(
    path: str | Path = "vehicle/warthog.yaml", overrides: dict[str, Any] | None = None
) -> VehicleConfig:
    """Load the full vehicle config (shared geometry + simulator keys)."""
    return load_dataclass(VehicleConfig, path, overrides)


# realistic: the segmentation sensor (sim/segmentation.py, topic sim/segmentation); ideal: the true classes of
# a square around the robot (the semantic patch, as in the paper's setting); lidar/patch/both: labelled
# true classes from the lidar and/or the patch; all: those and the segmentation; none: no semantic sensor
Perception = Literal["realistic", "ideal", "lidar", "patch", "both", "all", "none"]
SCAN_SOURCES: dict[str, tuple[str, ...]] = {
    "realistic": ("segmentation",),
    "ideal": ("patch",),
    "lidar": ("lidar",),
    "patch": ("patch",),
    "both": ("lidar", "patch"),
    "all": ("lidar", "patch", "segmentation"),  # every semantic sensor at once (views, tests)
    "none": (),
}


@dataclass(frozen=True)
class SimOptions:
    """How the simulator runs (not what it simulates)."""

    physics_rate_hz: Annotated[float, ge(100)] = 200.0
    perception: Perception = "patch"
    solver_iterations: PosInt = 10
    gui: bool = False


def replace(cfg: Any, **changes: Any) -> Any:
    """dataclasses.replace, re-running the declared checks (ConfigError naming the field)."""
    out = dataclasses.replace(cfg, **changes)
    check_config(out)
    return out
