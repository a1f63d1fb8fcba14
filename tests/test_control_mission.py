"""Mission logic: goal sequence, success within tolerance, timeout failure, travelled distance and speed."""

from __future__ import annotations

import pytest

from stack.control.config import MissionConfig, load_mission_config
from stack.control.mission import GoalOutcome, Mission, MissionState


def drive_straight(mission: Mission, start_x: float, speed: float, duration: float, dt: float = 0.1):
    status = None
    for i in range(int(round(duration / dt)) + 1):
        status = mission.update(i * dt, (start_x + speed * i * dt, 0.0))
        if status.state != MissionState.ACTIVE:
            break
    return status


def test_success_within_the_goal_tolerance_with_time_distance_and_speed():
    mission = Mission(MissionConfig(goals=[(20.0, 0.0)], goal_tolerance=3.0, timeout=40.0))
    assert mission.current_goal == (20.0, 0.0)
    status = drive_straight(mission, 0.0, speed=2.0, duration=30.0)
    assert status.state == MissionState.SUCCEEDED
    assert mission.current_goal is None
    result = status.results[0]
    assert result.outcome == GoalOutcome.REACHED
    assert result.time == pytest.approx(8.5, abs=1e-6)  # 17 m (3 m short of the goal) at 2 m/s
    assert result.distance == pytest.approx(17.0, abs=1e-6)
    assert result.average_speed == pytest.approx(2.0, abs=1e-6)
    assert status.elapsed == pytest.approx(result.time) and status.average_speed == pytest.approx(2.0)


def test_timeout_is_a_failure():
    mission = Mission(MissionConfig(goals=[(100.0, 0.0)], timeout=40.0))
    status = drive_straight(mission, 0.0, speed=1.0, duration=60.0)
    assert status.state == MissionState.FAILED
    assert status.results[0].outcome == GoalOutcome.TIMED_OUT
    assert status.results[0].time == pytest.approx(40.0, abs=1e-6)
    assert "timed out" in status.message
    assert mission.current_goal is None


def test_a_sequence_of_goals_is_visited_in_order():
    mission = Mission(MissionConfig(goals=[(10.0, 0.0), (30.0, 0.0)], goal_tolerance=1.0))
    status = drive_straight(mission, 0.0, speed=5.0, duration=20.0)
    assert status.state == MissionState.SUCCEEDED
    assert [r.index for r in status.results] == [0, 1]
    assert status.results[0].time == pytest.approx(1.8, abs=1e-6)  # reaches x = 9 at t = 1.8 s
    assert status.results[1].distance == pytest.approx(20.0, abs=1e-6)  # 9 m → 29 m


def test_skipping_a_timed_out_goal_when_configured():
    mission = Mission(MissionConfig(goals=[(0.0, 500.0), (3.0, 0.0)], timeout=2.0, stop_on_failure=False))
    status = drive_straight(mission, 0.0, speed=1.0, duration=10.0)
    assert [r.outcome for r in status.results] == [GoalOutcome.TIMED_OUT, GoalOutcome.REACHED]
    assert status.state == MissionState.FAILED  # not every goal was reached


def test_idle_without_goals_and_new_goals_restart():
    mission = Mission(load_mission_config())
    assert mission.update(0.0, (0.0, 0.0)).state == MissionState.IDLE
    assert mission.current_goal is None
    mission.set_goals([(1.0, 1.0)])
    assert mission.current_goal == (1.0, 1.0)
    assert mission.update(5.0, (0.0, 0.0)).state == MissionState.SUCCEEDED
