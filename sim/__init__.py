"""Bushwhack simulator: pybullet off-road world, skid-steer vehicle, sensors, data-collection driver.

Pure library (no middleware); the sim node wraps `Simulator`. Main entry points:
    Simulator(world, vehicle, seed, options).step(duration, command) -> StepOutput
    World(config, seed) / World.load(path, seed): terrain, classes, bushes, semantic_grid(), class_at()
    DataCollectionDriver(area, wheel_radius, track_width, max_wheel_speed, seed).command(t, pose)
"""

from sim.config import SimOptions, VehicleConfig, WorldConfig, load_vehicle_config, load_world_config  # noqa: F401
from sim.driver import DataCollectionDriver, DriverConfig  # noqa: F401
from sim.readings import GroundTruth, Odometry, SemanticScan, SpeedSample, StepOutput  # noqa: F401
from sim.simulator import Simulator  # noqa: F401
from sim.world import Bushes, SemanticGrid, World  # noqa: F401
