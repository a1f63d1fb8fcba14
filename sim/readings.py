"""What the simulator's sensors produce (plain dataclasses; the sim node turns them into messages).

Units SI, angles in radians, stamps in integer nanoseconds of sim time. Frames: `world` (ground
truth), `odom` (the robot's estimate; coincides with `world` at reset), `base_link` (x forward, y left,
z up, origin at the axle centre).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class GroundTruth:
    """True base pose and body velocity (world frame)."""

    stamp_ns: int
    position: np.ndarray  # (3,) x, y, z of the base_link origin (m)
    orientation: np.ndarray  # (4,) quaternion x, y, z, w
    yaw: float  # rad
    forward_speed: float  # m/s along base_link x (signed)
    lateral_speed: float  # m/s along base_link y
    yaw_rate: float  # rad/s about base_link z
    linear_velocity: np.ndarray  # (3,) world frame (m/s)
    angular_velocity: np.ndarray  # (3,) world frame (rad/s)


@dataclass(frozen=True)
class Odometry:
    """Wheel odometry + gyro dead reckoning: the robot's pose estimate in the `odom` frame (planar)."""

    stamp_ns: int
    x: float
    y: float
    yaw: float
    forward_speed: float  # m/s, wheel_radius * mean measured wheel speed
    yaw_rate: float  # rad/s, gyro (true body yaw rate + bias + noise)
    wheel_speeds: np.ndarray  # (4,) measured rad/s: front_left, rear_left, front_right, rear_right
    frame: str = "odom"

    @property
    def pose(self) -> np.ndarray:
        """(x, y, yaw)."""
        return np.array([self.x, self.y, self.yaw])


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in base_link: specific force (m/s², +9.81 z at rest) and angular rate (rad/s)."""

    stamp_ns: int
    linear_acceleration: np.ndarray  # (3,) m/s², bias and noise included
    angular_velocity: np.ndarray  # (3,) rad/s, bias and noise included


@dataclass(frozen=True)
class SemanticScan:
    """Semantically labelled 3-D points, from the lidar (`source='lidar'`), the patch sensor or the
    segmentation sensor (`source='segmentation'`, sim/segmentation.py: read classes with probabilities).

    points_world and points_base hold the same N points in the world and base_link frames;
    labels are class indices (int8); bush_index says which bush a point lies on (-1: ground).
    The base pose used for the transform is the true pose at `stamp_ns`.
    """

    stamp_ns: int
    source: str
    points_world: np.ndarray  # (N, 3) float64, m
    points_base: np.ndarray  # (N, 3) float64, m
    labels: np.ndarray  # (N,) int8
    bush_index: np.ndarray  # (N,) int32
    sensor_origin: np.ndarray  # (3,) sensor origin in base_link (m)
    # segmentation (source 'segmentation'): the network's class probabilities (N, C) float32, labels being
    # their argmax; the true classes (never published: for the perception benchmark); the view it came from
    probabilities: np.ndarray | None = None
    true_labels: np.ndarray | None = None
    view: str = ""

    def __len__(self) -> int:
        return int(self.labels.shape[0])


@dataclass(frozen=True)
class SpeedSample:
    """One training tuple for the speed model, plus context."""

    stamp_ns: int
    commanded_speed: float  # m/s, wheel_radius * (left + right) / 2 of the (sanitised) command
    realized_speed: float  # m/s, true forward speed
    ground_class: int  # class under the robot (base_link origin), -1 outside the world
    commanded_yaw_rate: float  # rad/s, wheel_radius * (right - left) / track_width
    realized_yaw_rate: float  # rad/s, true
    command: tuple[float, float]  # (left, right) rad/s


@dataclass(frozen=True)
class GnssFix:
    """One absolute position fix (world frame, sim/gnss.py), stamped at its measurement."""

    stamp_ns: int  # when the position was measured
    delivered_ns: int  # when the receiver hands it out (stamp + latency)
    position: np.ndarray  # (3,) x, y, z (m, world frame), errors included
    std_xy: float  # m, reported 1-σ per horizontal axis
    std_z: float  # m, reported 1-σ on z
    rtk: bool  # an RTK fix (centimetre-level)


@dataclass
class StepOutput:
    """Everything sampled during one `Simulator.step` (samples due in (t_start, t_end]), oldest first."""

    time_ns: int
    ground_truth: list[GroundTruth] = field(default_factory=list)
    odometry: list[Odometry] = field(default_factory=list)
    scans: list[SemanticScan] = field(default_factory=list)
    speed_samples: list[SpeedSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    gnss: list[GnssFix] = field(default_factory=list)  # delivered in the step (stamped when measured)

    @property
    def time(self) -> float:
        return self.time_ns * 1e-9

    def extend(self, other: StepOutput) -> None:
        """Append another output's samples (for collecting several steps)."""
        self.time_ns = other.time_ns
        self.ground_truth += other.ground_truth
        self.odometry += other.odometry
        self.scans += other.scans
        self.speed_samples += other.speed_samples
        self.imu += other.imu
        self.gnss += other.gnss
