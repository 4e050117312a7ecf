"""RunConfig: a round trip through plain data, and every bad field named in its error."""

from __future__ import annotations

from typing import Any

import pytest

from gather3d.config import CrashSpec, RobotSpec, RunConfig, crash_grace_s, lease_s_for
from gather3d.errors import ConfigError

BASE: dict[str, Any] = {"run_id": "r", "seed": 1, "positions": [[0, 0, 0], [1, 1, 1]], "delta": 0.1}


def test_round_trip_through_plain_data() -> None:
    config = RunConfig(
        run_id="r", seed=1, positions=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), delta=0.1,
        crashes=(CrashSpec(robot_id=1, at_s=0.5, after_gathering=True),),
    )  # fmt: skip
    assert RunConfig.from_dict(config.to_dict()) == config


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"delta": "x"}, "delta must be a number, got 'x'"),
        ({"delta": -1.0}, "delta must be a finite number > 0, got -1.0"),
        ({"speed": None}, "speed must be a number, got None"),
        ({"seed": "3"}, "seed must be an int >= 0, got '3'"),
        ({"positions": 5}, "positions must be a list, got 5"),
        ({"positions": []}, "positions must hold at least one robot"),
        ({"positions": [[0, 0, "a"]]}, "positions[0] must be a number, got 'a'"),
        ({"positions": [[0, 0]]}, "positions[0] must be [x, y, z], got [0, 0]"),
        ({"clock": {"drift": [1]}}, "clock.drift must be [low, high], got [1]"),
        ({"clock": {"tempo": [1, 2]}}, "clock: got an unexpected keyword argument 'tempo'"),
        ({"unit_range": [1]}, "unit_range must be [low, high], got [1]"),
        ({"crashes": [{"robot_id": 0}]}, "crashes[0]: missing 1 required keyword-only argument: 'at_s'"),
        ({"crashes": [{"robot_id": 5, "at_s": 1.0}]}, "crash robot_id 5 is not a robot (there are 2)"),
        ({"time_limit_s": [1]}, "time_limit_s must be a number, got [1]"),
        ({"truncation": "half"}, "truncation must be one of rigid, random, min, got 'half'"),
        ({"colour": "red"}, "unknown run config field(s): colour"),
        ({"unreachable_s": 0.5}, "unreachable_s must be a number of seconds in [1, 3600], got 0.5"),
        ({"unreachable_s": float("inf")}, "unreachable_s must be a number of seconds in [1, 3600], got inf"),
        ({"unreachable_s": "10"}, "unreachable_s must be a number, got '10'"),
    ],
)
def test_a_bad_field_is_named(change: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        RunConfig.from_dict({**BASE, **change})
    assert str(info.value) == message


def test_missing_fields_are_named() -> None:
    with pytest.raises(ConfigError, match=r"missing field\(s\) delta, seed"):
        RunConfig.from_dict({"run_id": "r", "positions": [[0, 0, 0]]})


def test_the_unreachable_threshold_splits_into_the_robots_lease_and_the_worlds_grace() -> None:
    config = RunConfig.from_dict({**BASE, "unreachable_s": 4.0})
    assert RunConfig.from_dict(config.to_dict()).unreachable_s == 4.0
    assert RunConfig.from_dict(BASE).unreachable_s == 10.0  # the default (older config.json files)
    assert (lease_s_for(4.0), crash_grace_s(4.0)) == (1.0, 3.0)
    assert lease_s_for(4.0) + crash_grace_s(4.0) == 4.0
    assert RobotSpec.for_robot(config, 1).lease_s == 1.0  # the robot's session announces it
    with pytest.raises(ConfigError, match=r"lease_s must be a number of seconds in \[0.25, 900\], got 0.1"):
        RobotSpec(run_id="r", robot_id=0, rng_seed=(1, 0), lease_s=0.1)
