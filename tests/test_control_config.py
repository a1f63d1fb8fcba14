"""Controller and mission configs: shipped files load; bad values fail naming the file and field."""

from __future__ import annotations

import pytest

from stack.config import ConfigError
from stack.control.config import MppiConfig, load_controller_config, load_mission_config


def test_shipped_configs_hold_the_paper_defaults():
    config = load_controller_config()
    mppi = config.mppi
    assert (mppi.num_rollouts, mppi.horizon_steps, mppi.dt) == (500, 100, 0.05)
    assert mppi.noise_std == 5.0 and mppi.s_default == 0.5
    assert config.planner == "mppi"
    mission = load_mission_config()
    assert mission.goal_tolerance == 3.0 and mission.timeout == 40.0
    assert MppiConfig().critics == {"stage_time": 1.0, "time_to_go": 1.0}


@pytest.mark.parametrize(
    "override, field",
    [
        ({"mppi.temperature": 0}, "mppi.temperature"),
        ({"mppi.critics.speed_bonus": 1.0}, "mppi.critics"),
        ({"mppi.warm_start_fill": "random"}, "mppi.warm_start_fill"),
        ({"planner": "rrt"}, "planner"),
        ({"stale.pose_timeout": -1}, "stale.pose_timeout"),
        ({"mppi.horizon": 50}, "mppi.horizon"),
    ],
)
def test_bad_values_name_the_file_and_field(override, field):
    with pytest.raises(ConfigError) as error:
        load_controller_config(overrides=override)
    assert error.value.field == field
    assert str(error.value.file).endswith("mppi.yaml")


def test_bad_mission_value_names_the_field():
    with pytest.raises(ConfigError) as error:
        load_mission_config(overrides={"timeout": 0})
    assert error.value.field == "timeout"
