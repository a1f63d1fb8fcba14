"""`bushwhack experiment patrol`: the goals, the error over time from a log, the command's bad input.
(A whole patrol is minutes of lockstep: docs/long-missions.md has the measured runs.)"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from stack.experiments import patrol
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.msgs.geometry import pose_msg
from stack.record.writer import LogWriter
from stack.runtime.wire import Header


def test_the_default_patrol_is_at_least_20_goals_and_1_km_of_the_routes_end_points():
    start, goals = patrol.patrol_route("worlds/default.yaml")
    assert start == (66.0, 8.0, 0.679)  # the first route's start
    assert len(goals) >= 20 and patrol.legs_length(start, goals) >= 1000.0
    distinct = {g for g in goals}
    # 14 distinct end points; (92, 29), (92, 30) and (92, 31) are within the 3 m tolerance and count once
    assert len(distinct) == 12 and (start[0], start[1]) in distinct  # the start is a goal of every lap after the first
    lap = len(distinct)
    assert goals[:lap] == goals[lap : 2 * lap]  # lap after lap
    assert all(math.hypot(a[0] - b[0], a[1] - b[1]) > 3.0 for a, b in zip(goals, goals[1:]))
    assert len(patrol.patrol_route("worlds/default.yaml", goals=5)[1]) == 5


def test_a_world_without_routes_is_refused_with_its_file_and_field(tmp_path):
    world = tmp_path / "empty.yaml"
    text = Path(patrol.__file__).parents[2].joinpath("configs/worlds/default.yaml").read_text()
    world.write_text(text.split("routes:")[0] + "routes: []\n")
    with pytest.raises(ValueError, match=r"empty\.yaml: routes: a patrol needs a world with routes"):
        patrol.patrol_route(str(world))


def test_the_error_over_time_is_the_estimate_against_the_interpolated_truth(tmp_path):
    log = tmp_path / "patrol.mcap"
    writer = LogWriter(log)
    items = []
    seq = 0
    for k in range(0, 501):  # truth at 50 Hz: x = t (1 m/s east), 10 s
        stamp = k * 20_000_000
        seq += 1
        msg = pose_msg(stamp * 1e-9, 0.0, 0.0, "world", stamp)
        items.append(
            (
                "bw/r/sim/ground_truth",
                encoding_for("foxglove.PoseInFrame"),
                Header(stamp, seq, 1),
                stamp,
                msg.SerializeToString(),
            )
        )
    for k in range(1, 200):  # estimate at 20 Hz: off by 0.1·k/20 m sideways (grows 0.1 m per second)
        stamp = k * 50_000_000
        err = 0.1 * k / 20
        seq += 1
        msg = pose_msg(stamp * 1e-9, err, 0.0, "odom", stamp)
        items.append(
            (
                "bw/r/estimation/pose",
                encoding_for("foxglove.PoseInFrame"),
                Header(stamp, seq, 2),
                stamp + 1,
                msg.SerializeToString(),
            )
        )
        cov = bw.PoseCovariance(stamp_ns=stamp, covariance=[0.04, 0, 0, 0, 0.09, 0, 0, 0, 0.01])
        items.append(
            (
                "bw/r/estimation/pose_covariance",
                encoding_for("bushwhack.PoseCovariance"),
                Header(stamp, seq, 2),
                stamp + 2,
                cov.SerializeToString(),
            )
        )
    items.sort(key=lambda item: item[3])
    writer.write_batch(items)
    writer.close()
    series = patrol.error_series(log)
    expected = 0.1 * np.arange(1, 200) / 20
    np.testing.assert_allclose(series.error_m, expected, atol=1e-9)
    np.testing.assert_allclose(series.t_s, (np.arange(1, 200) - 1) * 0.05, atol=1e-9)
    np.testing.assert_allclose(series.std_m, 0.3)
    stats = series.stats()
    assert stats["p50"] == pytest.approx(np.percentile(expected, 50)) and stats["max"] == pytest.approx(expected[-1])
    assert stats["samples"] == 199


def test_unknown_fix_modes_fail_with_a_one_line_error(capsys, tmp_path):
    parser = argparse.ArgumentParser()
    patrol.add_arguments(parser)
    args = parser.parse_args(["--fixes", "on,sometimes", "--out", str(tmp_path)])
    assert patrol.run(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--fixes" in err and "sometimes" in err
