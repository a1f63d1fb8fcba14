"""State estimation: the IMU, the fused estimate on scripted pybullet drives, stall detection, the node."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import ImuConfig, load_vehicle_config, replace
from sim.simulator import Simulator
from sim.trials import isolated_bushes
from stack.estimation.config import FilterConfig
from stack.estimation.filter import StateEstimator, Traction
from stack.estimation.node import EstimationNode
from stack.experiments.drift import Drive, scripted_drive
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geometry import pose_msg
from stack.runtime.node import Node
from tests.conftest import Spinning, wait_until

SPEED = 3.0  # m/s commanded


@pytest.fixture(scope="module")
def drives() -> dict[str, list[Drive]]:
    with Simulator("worlds/bush_field.yaml", seed=0, perception="none") as sim:
        out = {
            "dirt": [scripted_drive(sim, "dirt", 3.0, 20.0, 5.0, SPEED)],
            "vegetation": [scripted_drive(sim, "vegetation", 25.0, 5.0, 8.0, SPEED)],
            "soft": [],
            "stalled": [],
        }
        bushes = sim.world.bushes
        for i in isolated_bushes(sim.world, clearance=5.0)[:10]:
            kind = "stalled" if bushes.rigid[i] else "soft"
            if len(out[kind]) >= 2:
                continue
            centre = bushes.position[i]
            start_x = float(centre[0] - bushes.radius[i] - sim._foot[0] - 4.0)
            out[kind].append(scripted_drive(sim, kind, start_x, float(centre[1]), 5.0, SPEED))
    assert len(out["stalled"]) == 2 and len(out["soft"]) == 2
    return out


def test_imu_reads_gravity_at_rest_at_its_rate_with_the_vehicle_files_bias():
    quiet = replace(
        load_vehicle_config(),
        sensors=replace(
            load_vehicle_config().sensors,
            imu=ImuConfig(
                rate_hz=100.0, accel_noise_std=0.0, accel_bias_std=0.0, gyro_noise_std=0.0, gyro_bias_std=0.0
            ),
        ),
    )
    biased = replace(
        quiet,
        sensors=replace(
            quiet.sensors,
            imu=ImuConfig(
                rate_hz=200.0, accel_noise_std=0.0, accel_bias_std=0.5, gyro_noise_std=0.0, gyro_bias_std=0.0
            ),
        ),
    )
    readings = {}
    for name, vehicle in (("quiet", quiet), ("biased", biased)):
        with Simulator("worlds/bush_field.yaml", vehicle, seed=3, perception="none") as sim:
            sim.place(5.0, 20.0, 0.0)
            out = sim.step(1.0, command=(0.0, 0.0))
            readings[name] = (
                len(out.imu),
                np.mean([s.linear_acceleration for s in out.imu], axis=0),
                sim.imu.accel_bias.copy(),
            )
    count, mean, _ = readings["quiet"]
    assert count == 100  # 100 Hz over one second
    assert mean[2] == pytest.approx(9.81, abs=0.05) and np.hypot(mean[0], mean[1]) < 0.3  # gravity, a small slope
    count, biased_mean, bias = readings["biased"]
    assert count == 200 and np.abs(bias).max() > 0.05  # drawn from the file's bias std
    np.testing.assert_allclose(biased_mean - mean, bias, atol=0.02)  # same world and seed: only the bias differs


def test_fused_estimate_drifts_less_per_metre_than_wheel_odometry(drives):
    for kind in ("dirt", "vegetation", "soft"):
        for d in drives[kind]:
            assert d.true_distance > 10.0, d
            assert d.estimate_error / d.true_distance < 0.02, d  # < 2 cm per metre
            assert d.estimate_error < d.odometry_error, d
    for d in drives["stalled"]:
        assert d.true_distance < 6.0  # the rigid bush stopped the robot
        assert d.odometry_error > 5.0, d  # the wheels spun on: odometry ran away
        assert d.estimate_error < 0.1 * d.odometry_error, d


def test_stall_is_detected_against_a_rigid_bush_and_nowhere_else(drives):
    for d in drives["stalled"]:
        assert d.stall_count == 1, d
        assert d.tractions[-1] == Traction.STALL  # still pushing against it at the end
        assert d.tractions.count(Traction.STALL) > 100  # > 2 s of the 5 s at 50 Hz
    for kind in ("dirt", "vegetation", "soft"):
        for d in drives[kind]:
            assert d.stall_count == 0 and Traction.STALL not in d.tractions, d


def test_backing_out_of_a_stall_ends_it():
    est = StateEstimator(FilterConfig(), wheel_radius=0.3)
    est.reset(0.0, 0.0, 0.0, 0)
    gravity = [0.0, 0.0, 9.81]
    t = 0
    for _ in range(100):  # 1 s: wheels at 3 m/s, the IMU feels no motion at all
        t += 10_000_000
        est.imu(t, gravity, [0.0, 0.0, 0.0])
        if t % 20_000_000 == 0:
            est.wheels(t, [10.0] * 4)
    assert est.traction == Traction.STALL and est.stall_count == 1 and abs(est.v) < 0.05
    assert est.output().stalled_s == pytest.approx(1.0 - 0.3 - 0.02, abs=0.05)  # declared after stall_time_s
    for _ in range(10):  # wheels reverse; the body accelerates backwards at 2 m/s²
        t += 10_000_000
        est.imu(t, [-2.0, 0.0, 9.81], [0.0, 0.0, 0.0])
        if t % 20_000_000 == 0:
            est.wheels(t, [-1.0] * 4)
    assert est.traction != Traction.STALL and est.stall_count == 1 and est.v < -0.1


class SensorFeed(Node):
    """Publishes what the simulator would: a start pose, then wheels spinning with a motionless IMU."""

    module = "sim"

    def setup(self) -> None:
        self.odom = self.publisher("odom")
        self.imu = self.publisher("imu")
        self.wheels = self.publisher("wheels")
        self.t = 0
        self.every(0.01, self.step)

    def step(self) -> None:
        self.t += 10_000_000
        stamp = self.t
        if stamp <= 50_000_000:
            self.odom.publish(pose_msg(2.0, 3.0, 0.5, "odom", stamp), stamp)
        self.imu.publish(
            bw.Imu(
                stamp_ns=stamp,
                frame_id="base_link",
                linear_acceleration=bw.Vector3(z=9.81),
                angular_velocity=bw.Vector3(),
            ),
            stamp,
        )
        self.wheels.publish(bw.WheelSpeeds(stamp_ns=stamp, wheel_speeds=[10.0] * 4), stamp)


def test_estimation_node_reports_a_stall_over_zenoh_and_holds_the_pose(robot):
    states: list[bw.EstimatorState] = []
    feed = SensorFeed(robot=robot)
    feed.subscribe("estimation/state", lambda m, _: states.append(m))
    with Spinning(feed, EstimationNode(robot=robot)):
        assert wait_until(lambda: any(s.traction == bw.EstimatorState.STALL for s in states), 20), (
            states[-1] if states else "no estimator state"
        )
    stalled = next(s for s in states if s.traction == bw.EstimatorState.STALL)
    assert stalled.stall_count == 1 and stalled.wheel_speed == pytest.approx(3.0)
    # the wheels claim 3 m/s, the IMU no motion: the estimate stays near the start pose
    assert math.hypot(stalled.x - 2.0, stalled.y - 3.0) < 0.5 and stalled.yaw == pytest.approx(0.5)
    assert math.hypot(stalled.stall_x - 2.0, stalled.stall_y - 3.0) < 0.5


def test_a_glancing_hit_that_spins_the_robot_round_is_still_detected_as_a_stall():
    """Full speed past the edge of a rigid bush: the impact spins the robot, the forward acceleration alone
    leaves the speed estimate metres per second off, then slower wheels agree with it; the IMU's stillness
    (no shaking) shows the wedged body and the stall is declared anyway."""
    with Simulator("worlds/bush_field.yaml", seed=0, perception="none") as sim:
        bushes = sim.world.bushes
        bush = next(int(i) for i in isolated_bushes(sim.world, clearance=5.0) if bushes.rigid[i])
        centre = bushes.position[bush]
        start_x = float(centre[0] - bushes.radius[bush] - sim._foot[0] - 8.0)
        sim.place(start_x, float(centre[1]) + 0.8, 0.0)
        odom = sim.odometry()
        estimator = StateEstimator(FilterConfig(), sim.vehicle_config.wheel_radius)
        estimator.reset(odom.x, odom.y, odom.yaw, sim.time_ns)
        for command in [(15.7, 15.7)] * 60 + [(6.0, 6.0)] * 60:  # 4.7 m/s, then 1.8 m/s
            out = sim.step(0.05, command=command)
            for stamp, kind, s in sorted(
                [(s.stamp_ns, 0, s) for s in out.imu] + [(s.stamp_ns, 1, s) for s in out.odometry], key=lambda e: e[:2]
            ):
                if kind == 0:
                    estimator.imu(stamp, s.linear_acceleration, s.angular_velocity)
                else:
                    estimator.wheels(stamp, s.wheel_speeds)
        truth, odom, est = sim.ground_truth(), sim.odometry(), estimator.output()
    assert abs(truth.forward_speed) < 0.1 and est.wheel_speed > 1.5  # wedged, wheels turning
    assert est.stall_count == 1 and est.traction == Traction.STALL
    odometry_error = math.hypot(odom.x - truth.position[0], odom.y - truth.position[1])
    estimate_error = math.hypot(est.x - truth.position[0], est.y - truth.position[1])
    assert odometry_error > 5.0 and estimate_error < 0.5 * odometry_error


def test_estimation_node_refuses_insane_sensor_messages_with_the_topic_and_reason(robot):
    from stack.msgs.checks import InsaneMessage

    node = EstimationNode(robot=robot)
    try:
        with pytest.raises(InsaneMessage, match=r"sim/imu linear_acceleration .*nan.* not finite"):
            node.on_imu(bw.Imu(stamp_ns=1, linear_acceleration=bw.Vector3(x=math.nan)), None)
        with pytest.raises(InsaneMessage, match=r"sim/wheels wheel_speeds \[1e\+30\] must be"):
            node.on_wheels(bw.WheelSpeeds(stamp_ns=1, wheel_speeds=[1e30]), None)
        with pytest.raises(InsaneMessage, match="sim/wheels wheel_speeds"):
            node.on_wheels(bw.WheelSpeeds(stamp_ns=1), None)  # no wheels at all
        assert node.pending == [] and not node.started  # nothing of them was kept
    finally:
        node.close()


def test_the_estimate_has_the_same_bits_whatever_the_stamp_epoch():
    # a serving stack's trials run at ever later stamps (each reset moves the epoch on to the next whole
    # second): the same samples stamped 3 717 s later must give the same estimate, bit for bit. With
    # float seconds of the absolute stamp the wheel-speed derivative rounded differently (up to 29fc647).
    with Simulator("worlds/bush_field.yaml", seed=0, perception="none") as sim:
        bushes = sim.world.bushes
        rigid = next(i for i in isolated_bushes(sim.world, clearance=5.0) if bushes.rigid[i])
        centre = bushes.position[rigid]
        sim.place(float(centre[0] - bushes.radius[rigid] - sim._foot[0] - 4.0), float(centre[1]), 0.0)
        odom = sim.odometry()
        start_ns = sim.time_ns
        wheel = SPEED / sim.vehicle_config.wheel_radius
        out = sim.step(5.0, command=(wheel, wheel))
        radius = sim.vehicle_config.wheel_radius
    samples = sorted(
        [(s.stamp_ns, 0, s) for s in out.imu] + [(o.stamp_ns, 1, o) for o in out.odometry], key=lambda e: e[:2]
    )

    def run(epoch_ns: int) -> list:
        est = StateEstimator(FilterConfig(), radius)
        est.reset(odom.x, odom.y, odom.yaw, start_ns + epoch_ns)
        trace = []
        for stamp, kind, s in samples:
            if kind == 0:
                est.imu(stamp + epoch_ns, s.linear_acceleration, s.angular_velocity)
            else:
                est.wheels(stamp + epoch_ns, s.wheel_speeds)
                o = est.output()
                trace.append((o.x, o.y, o.yaw, o.forward_speed, o.traction, o.stall_count, o.stalled_s))
        return trace

    first, later = run(0), run(3_717 * 10**9)
    assert first[-1][5] == 1  # the drive ends in a stall: the timers ran
    assert later == first
