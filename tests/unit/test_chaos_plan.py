"""Chaos plans (gather3d.chaos): parsing, refusals, and draws from the seed."""

from __future__ import annotations

import pytest

from gather3d.chaos import WINDOW, parse_chaos
from gather3d.config import RunConfig
from gather3d.errors import ConfigError


def test_a_plan_is_drawn_from_the_seed_and_in_time_order() -> None:
    plan = "kill-robot*2,stop-robot:0.5,restart-robot,kill-world,kill-observer@0.3"
    a = parse_chaos(plan, n_robots=10, seed=7, crossing_s=0.5)
    assert a == parse_chaos(plan, n_robots=10, seed=7, crossing_s=0.5)
    assert a != parse_chaos(plan, n_robots=10, seed=8, crossing_s=0.5)
    assert [f.at_s for f in a] == sorted(f.at_s for f in a)
    robots = [f.robot_id for f in a if f.robot_id is not None]
    assert len(set(robots)) == len(robots) == 4  # one fault per robot
    assert all(0 <= k < 10 for k in robots)
    assert sorted(f.kind for f in a if f.robot_id is None) == ["kill-observer", "kill-world"]
    fixed = [f for f in a if f.kind == "kill-observer"]
    assert fixed[0].at_s == 0.3
    for f in a:
        if f.kind != "kill-observer":
            assert WINDOW[0] * 0.5 <= f.at_s <= WINDOW[1] * 0.5
    (stop,) = [f for f in a if f.kind == "stop-robot"]
    assert stop.stop_s == 0.5


def test_an_empty_plan_is_no_fault() -> None:
    assert parse_chaos("", n_robots=3, seed=0) == ()
    assert parse_chaos(" , ", n_robots=3, seed=0) == ()


@pytest.mark.parametrize(
    ("plan", "message"),
    [
        ("kill-everything", "not KIND"),
        ("stop-robot", "needs its duration"),
        ("kill-robot:3", "takes none"),
        ("stop-robot:0", "a stop of 0 s"),
        ("stop-robot:abc", "is not a number"),
        ("stop-robot:nan", "must be in"),
        ("kill-world@-1", "must be in"),
        ("kill-robot*0", "not an int >= 1"),
        ("kill-robot*x", "not an int >= 1"),
        ("kill-robot*4", "4 robot faults for 3 robot(s)"),
        ("kill-world*65", "more than 64 faults"),
    ],
)
def test_bad_plans_are_refused_in_one_line(plan: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("*", r"\*")):
        parse_chaos(plan, n_robots=3, seed=0)


def _config(**fields: object) -> RunConfig:
    base: dict[str, object] = {"run_id": "r", "seed": 1, "positions": [[0, 0, 0], [1, 0, 0]], "delta": 0.1}
    return RunConfig.from_dict({**base, **fields})


def test_the_run_config_holds_the_plan_and_checks_it() -> None:
    assert _config(chaos="kill-robot").chaos == "kill-robot"
    assert RunConfig.from_dict(_config(chaos="kill-world").to_dict()).chaos == "kill-world"
    assert _config().chaos == ""
    with pytest.raises(ConfigError, match="need the zenoh engine"):
        _config(chaos="kill-robot", engine="sim")
    with pytest.raises(ConfigError, match="3 robot faults for 2"):
        _config(chaos="kill-robot*3")
    with pytest.raises(ConfigError, match="plan string"):
        _config(chaos=3)
