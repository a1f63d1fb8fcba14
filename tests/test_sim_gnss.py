"""The GNSS-like fix sensor (sim/gnss.py): statistics against its configuration, whole-second outages,
latency, determinism in the simulator seed, and a stream of its own (every other sensor unchanged)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import GnssConfig, load_vehicle_config, replace
from sim.gnss import GnssReceiver, make_receiver
from sim.simulator import Simulator
from stack.msgs.geodesy import WORLD_DATUM, fix_from_msg, fix_msg, to_geodetic, to_local

NS = 1_000_000_000
PERIOD = NS // 5  # 5 Hz


def measure_still(
    cfg: GnssConfig, seconds: float, seed: int = 0, ground_class: int = 0
) -> tuple[np.ndarray, int, np.ndarray]:
    """Fix errors (stamp s, ex, ey, ez) of a receiver at a fixed true position, how many fix times were
    lost, and the receiver's bias at every fix time."""
    rx = GnssReceiver(cfg, np.random.default_rng(seed), canopy_labels=(1,))
    truth = np.array([10.0, 20.0, 1.0])
    rows, biases = [], []
    for k in range(1, int(seconds * 5) + 1):
        fix = rx.measure(k * PERIOD, truth, ground_class)
        biases.append(rx.bias.copy())
        if fix is not None:
            rows.append((fix.stamp_ns * 1e-9, *(fix.position - truth)))
    return np.array(rows), rx.lost, np.array(biases)


def test_noise_and_bias_match_the_configuration():
    cfg = GnssConfig(mode="standard", noise_std=1.2, bias_std=0.5, bias_time_constant_s=10.0, outage_probability=0.0)
    err, lost, bias = measure_still(cfg, 20_000)
    assert lost == 0 and len(err) == 100_000
    xy = err[:, 1:3]
    # total per-axis std: sqrt(noise² + bias²); the white part shows in successive differences
    assert xy.std(axis=0) == pytest.approx([math.hypot(1.2, 0.5)] * 2, rel=0.03)
    white = np.diff(xy, axis=0).std(axis=0) / math.sqrt(2)
    assert white == pytest.approx([1.2] * 2, rel=0.03)
    # the bias wanders: std 0.5 m at every time, correlation e^{-Δt/τ} (τ = 10 s)
    assert bias[:, :2].std(axis=0) == pytest.approx([0.5] * 2, rel=0.05)
    for lag_s in (2.0, 10.0, 30.0):
        lag = int(lag_s * 5)
        corr = np.corrcoef(bias[:-lag, 0], bias[lag:, 0])[0, 1]
        assert corr == pytest.approx(math.exp(-lag_s / 10.0), abs=0.03)
    assert abs(err[:, 3].std() - 1.5 * math.hypot(1.2, 0.5)) < 0.06 * 1.5 * math.hypot(1.2, 0.5)  # vertical factor


def test_rtk_mode_is_centimetre_level():
    cfg = GnssConfig(mode="rtk", outage_probability=0.0)
    err, _, _ = measure_still(cfg, 2000)
    assert np.hypot(err[:, 1], err[:, 2]).max() < 0.15
    assert err[:, 1].std() == pytest.approx(math.hypot(0.02, 0.01), rel=0.15)


def test_outages_are_whole_seconds_at_the_configured_rate():
    cfg = GnssConfig(mode="standard", outage_probability=0.05, outage_s=(2.0, 2.0), canopy_loss=0.0)
    err, lost, _ = measure_still(cfg, 20_000)
    seconds = np.round(err[:, 0] * 5).astype(int) // 5  # the second a fix's stamp falls in
    counts = np.bincount(seconds, minlength=20_000)
    # a second has all its fixes or none
    assert set(np.unique(counts[1:-1])) <= {0, 5}
    lost_fraction = float((counts[1:-1] == 0).mean())
    assert lost_fraction == pytest.approx(2 / (1 / 0.05 - 1 + 2), abs=0.015)  # geometric gaps of 19 s, outages of 2 s
    edges = np.diff(np.r_[0, (counts[1:-1] == 0).astype(int), 0])
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)  # lengths of the outages, s
    assert runs.size > 500 and (runs[1:-1] % 2 == 0).all()  # outages of 2 s (back to back: 4, ...)


def test_canopy_loses_seconds_only_over_its_classes():
    cfg = GnssConfig(mode="standard", outage_probability=0.0, canopy_loss=0.3)
    _, lost_open, _ = measure_still(cfg, 5000, ground_class=0)
    _, lost_canopy, _ = measure_still(cfg, 5000, ground_class=1)
    assert lost_open == 0
    assert lost_canopy / 25_000 == pytest.approx(0.3, abs=0.03)


def test_fixes_arrive_after_their_latency_in_the_simulator_and_repeat_with_the_seed():
    cfg = load_vehicle_config("vehicle/warthog.yaml")
    gnss = replace(cfg.sensors.gnss, mode="standard", latency_s=0.15, outage_probability=0.0, canopy_loss=0.0)
    on = replace(cfg, sensors=replace(cfg.sensors, gnss=gnss))

    def drive(vehicle, seed):
        with Simulator("worlds/default.yaml", vehicle, seed=seed, perception="none", pose=(20.0, 30.0, 0.0)) as sim:
            outs = [sim.step(0.05, command=(8.0, 9.0)) for _ in range(60)]
        return outs

    a, b, c, off = drive(on, 3), drive(on, 3), drive(on, 4), drive(cfg, 3)
    fixes = [f for o in a for f in o.gnss]
    assert len(fixes) == 14  # measured at 0.2, 0.4, ... 2.8 s and delivered by 3.0 s (the one at 3.0 s is late)
    for o in a:
        for f in o.gnss:
            assert f.delivered_ns - f.stamp_ns == 150_000_000 and o.time_ns - 50_000_000 < f.delivered_ns <= o.time_ns
    same = [f for o in b for f in o.gnss]
    assert all((f.position == g.position).all() and f.stamp_ns == g.stamp_ns for f, g in zip(fixes, same))
    other = [f for o in c for f in o.gnss]
    assert not all((f.position == g.position).all() for f, g in zip(fixes, other))
    # the receiver draws from a stream of its own: every other sensor is bit for bit as without it
    for with_fixes, without in zip(a, off):
        assert not without.gnss
        for x, y in zip(with_fixes.ground_truth, without.ground_truth):
            assert (x.position == y.position).all()
        for x, y in zip(with_fixes.imu, without.imu):
            assert (x.linear_acceleration == y.linear_acceleration).all()
        for x, y in zip(with_fixes.odometry, without.odometry):
            assert (x.x, x.y, x.yaw) == (y.x, y.y, y.yaw)


def test_mode_off_makes_no_receiver_and_a_bad_config_names_its_field():
    assert make_receiver(GnssConfig(), ("dirt",), 0) is None
    from stack.config import ConfigError

    with pytest.raises(ConfigError, match="outage_s"):
        replace(GnssConfig(), outage_s=(3.0, 1.0))


def test_location_fix_round_trip_through_the_world_datum():
    lat, lon, alt = to_geodetic(120.0, 60.0, 2.0)
    assert lat > WORLD_DATUM.latitude_deg and lon > WORLD_DATUM.longitude_deg and alt == WORLD_DATUM.altitude_m + 2.0
    assert to_local(lat, lon, alt) == pytest.approx((120.0, 60.0, 2.0), abs=1e-6)
    msg = fix_msg(35.5, -4.25, 0.5, 1.3, 2.0, 1_234_000_000)
    fix = fix_from_msg(msg)
    assert (fix.x, fix.y, fix.z) == pytest.approx((35.5, -4.25, 0.5), abs=1e-6)
    assert (fix.cov_xx, fix.cov_xy, fix.cov_yy) == pytest.approx((1.69, 0.0, 1.69))
    assert fix.stamp_ns == 1_234_000_000
