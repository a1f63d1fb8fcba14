"""Warthog-like skid-steer vehicle in pybullet: a box chassis on four sphere wheels.

Wheels are driven by torque-limited motors with a finite proportional gain,
    torque = clip(motor_gain * (commanded - measured wheel speed), ±motor_max_torque),
so an external load (a soft bush's drag, a rigid bush) slows the wheels instead of being cancelled
by an ideal velocity servo. Wheel commands are sanitised before they reach the physics.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import pybullet as p

from sim.config import VehicleConfig
from sim.scene import RIGID, ROBOT, TERRAIN

log = logging.getLogger("sim.vehicle")

# joint order: left wheels first, then right
WHEEL_NAMES = ("front_left", "rear_left", "front_right", "rear_right")
LEFT, RIGHT = (0, 1), (2, 3)


class RateLimitedWarning:
    """Emit a logging warning at most once per `interval` seconds of `clock` (wall clock by default),
    counting the rest."""

    def __init__(self, logger: logging.Logger, interval: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.logger, self.interval, self.clock = logger, interval, clock
        self._last = -math.inf
        self.suppressed = 0
        self.count = 0

    def warn(self, msg: str, *args: object) -> None:
        self.count += 1
        now = self.clock()
        if now - self._last >= self.interval:
            extra = f" ({self.suppressed} similar warnings suppressed)" if self.suppressed else ""
            self.logger.warning(msg + extra, *args)
            self._last = now
            self.suppressed = 0
        else:
            self.suppressed += 1


def clamp_wheel_speed(value: float, limit: float) -> float:
    """A finite wheel speed within [-limit, limit]: NaN → 0, ±inf → ±limit."""
    v = float(value)
    if v != v:  # NaN
        return 0.0
    return limit if v > limit else (-limit if v < -limit else v)


def clamp_wheel_command(left: float, right: float, limit: float) -> tuple[float, float, bool]:
    """Sanitise a (left, right) wheel command in rad/s; returns (left, right, was_changed)."""
    try:
        l_in, r_in = float(left), float(right)
    except (TypeError, ValueError):
        return 0.0, 0.0, True
    lo, ro = clamp_wheel_speed(l_in, limit), clamp_wheel_speed(r_in, limit)
    changed = not (lo == l_in and ro == r_in)
    return lo, ro, changed


class SkidSteerVehicle:
    """The robot body in one pybullet client, with its motors."""

    def __init__(self, client: int, config: VehicleConfig, gui: bool = False):
        self.client = client
        self.config = config
        c = config
        r = c.wheel_radius
        half = [s / 2.0 for s in c.chassis_size]
        chassis = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=half, collisionFramePosition=[0, 0, c.chassis_z], physicsClientId=client
        )
        wheel = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=client)
        chassis_vis = wheel_vis = -1
        if gui:
            chassis_vis = p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=half,
                visualFramePosition=[0, 0, c.chassis_z],
                rgbaColor=[0.9, 0.75, 0.1, 1],
                physicsClientId=client,
            )
            wheel_vis = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=r,
                length=0.25,
                visualFrameOrientation=p.getQuaternionFromEuler([math.pi / 2, 0, 0]),
                rgbaColor=[0.1, 0.1, 0.1, 1],
                physicsClientId=client,
            )
        x, y = c.wheelbase / 2.0, c.track_width / 2.0
        positions = [[x, y, 0], [-x, y, 0], [x, -y, 0], [-x, -y, 0]]
        self.body = p.createMultiBody(
            baseMass=c.chassis_mass,
            baseCollisionShapeIndex=chassis,
            baseVisualShapeIndex=chassis_vis,
            basePosition=[0, 0, 1.0],
            linkMasses=[c.wheel_mass] * 4,
            linkCollisionShapeIndices=[wheel] * 4,
            linkVisualShapeIndices=[wheel_vis] * 4,
            linkPositions=positions,
            linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0] * 4,
            linkJointTypes=[p.JOINT_REVOLUTE] * 4,
            linkJointAxis=[[0, 1, 0]] * 4,
            physicsClientId=client,
        )
        self.joints = [0, 1, 2, 3]
        for link in (-1, *self.joints):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        side = 0.4 * c.wheel_mass * r * r
        for j in self.joints:
            p.changeDynamics(self.body, j, localInertiaDiagonal=[side, c.wheel_inertia, side], physicsClientId=client)
            p.changeDynamics(
                self.body,
                j,
                lateralFriction=c.wheel_friction,
                rollingFriction=0.0,
                spinningFriction=0.0,
                restitution=0.0,
                anisotropicFriction=list(c.wheel_anisotropic_friction),
                contactStiffness=c.wheel_contact_stiffness,
                contactDamping=c.wheel_contact_damping,
                physicsClientId=client,
            )
        p.changeDynamics(self.body, -1, lateralFriction=0.5, physicsClientId=client)
        # collision filters last: changeDynamics may re-add a link to the broadphase with default filters
        for link in (-1, *self.joints):
            p.setCollisionFilterGroupMask(self.body, link, ROBOT, TERRAIN | RIGID, physicsClientId=client)
        # free the joints from pybullet's default velocity motors: torques are ours
        p.setJointMotorControlArray(
            self.body, self.joints, p.VELOCITY_CONTROL, forces=[0.0] * 4, physicsClientId=client
        )
        self.command = (0.0, 0.0)  # sanitised (left, right) rad/s
        self.wheel_speeds = [0.0] * 4
        self.torques = [0.0] * 4
        self._warning = RateLimitedWarning(log)

    @property
    def bad_command_count(self) -> int:
        """How many wheel commands had to be clamped so far."""
        return self._warning.count

    def set_command(self, left: float, right: float) -> tuple[float, float]:
        """Set wheel angular velocities (rad/s), clamped to ±max_wheel_speed (NaN → 0). Returns what is used."""
        lo, ro, changed = clamp_wheel_command(left, right, self.config.max_wheel_speed)
        if changed:
            self._warning.warn("wheel command (%r, %r) clamped to (%.3f, %.3f) rad/s", left, right, lo, ro)
        self.command = (lo, ro)
        return self.command

    def place(self, x: float, y: float, z: float, yaw: float) -> None:
        """Teleport the base (axle centre) to (x, y, z) with heading yaw, at rest."""
        q = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        p.resetBasePositionAndOrientation(self.body, [x, y, z], q, physicsClientId=self.client)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j in self.joints:
            p.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=self.client)
        self.wheel_speeds = [0.0] * 4
        self.torques = [0.0] * 4

    def apply_motors(self) -> list[float]:
        """Read wheel speeds, apply the motor torques for this physics step; returns the wheel speeds."""
        states = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        gain, limit = self.config.motor_gain, self.config.motor_max_torque
        cl, cr = self.command
        speeds = [s[1] for s in states]
        torques = []
        for i, w in enumerate(speeds):
            t = gain * ((cl if i < 2 else cr) - w)
            torques.append(limit if t > limit else (-limit if t < -limit else t))
        p.setJointMotorControlArray(
            self.body, self.joints, p.TORQUE_CONTROL, forces=torques, physicsClientId=self.client
        )
        self.wheel_speeds, self.torques = speeds, torques
        return speeds
