"""Resolving ``gather3d run`` options into a RunConfig: defaults, crash plans, scenario files, errors."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from gather3d.config import CrashSpec, RunConfig
from gather3d.errors import ConfigError
from gather3d.geometry import diameter
from orchestrator import cli
from orchestrator.progress import Progress, status_line
from orchestrator.run_options import RunRequest, parse_crash_plan, resolve


def test_defaults_scale_with_the_initial_configuration() -> None:
    config = resolve(RunRequest(robots=10, scenario="ball", seed=3))
    d0 = diameter(__import__("numpy").array(config.positions))
    assert config.n_robots == 10
    assert config.delta == pytest.approx(0.1 * d0)
    assert config.speed == pytest.approx(d0 / 0.5)
    assert config.crashes == ()
    assert config.scenario == "ball"


def test_the_same_seed_resolves_to_the_same_run_apart_from_its_id() -> None:
    a = resolve(RunRequest(robots=7, scenario="unique-top", seed=5, crash="random:3")).to_dict()
    b = resolve(RunRequest(robots=7, scenario="unique-top", seed=5, crash="random:3")).to_dict()
    assert a["run_id"] != b["run_id"]
    a.pop("run_id"), b.pop("run_id")
    assert a == b
    assert len(a["crashes"]) == 3


def test_crash_plans_of_every_form() -> None:
    plan = parse_crash_plan("0@0, 3@1.5,2@g,4@g+0.25", n_robots=5, seed=0, horizon_s=1.0)
    assert plan == (
        CrashSpec(robot_id=0, at_s=0.0),
        CrashSpec(robot_id=3, at_s=1.5),
        CrashSpec(robot_id=2, at_s=0.0, after_gathering=True),
        CrashSpec(robot_id=4, at_s=0.25, after_gathering=True),
    )
    rnd = parse_crash_plan("random:4:2.0", n_robots=6, seed=9, horizon_s=1.0)
    assert len({c.robot_id for c in rnd}) == 4
    assert all(0.0 <= c.at_s <= 2.0 and not c.after_gathering for c in rnd)
    assert rnd == parse_crash_plan("random:4:2.0", n_robots=6, seed=9, horizon_s=1.0)
    assert rnd != parse_crash_plan("random:4:2.0", n_robots=6, seed=10, horizon_s=1.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("9@1", "robot 9 is not a robot"),
        ("1@x", "cannot read"),
        ("1@1,1@2", "listed twice"),
        ("random:7", "only 5 robots"),
        ("1@-1", "cannot read|>= 0"),
        ("1@nan", "cannot read"),
        ("1@1e999", "finite"),
    ],
)
def test_bad_crash_plans_are_one_line_errors(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_crash_plan(text, n_robots=5, seed=0, horizon_s=1.0)


def test_a_toml_scenario_file_with_a_crash_plan(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('positions = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]\ncrashes = "1@0.5"\n')
    config = resolve(RunRequest(scenario=str(f)))
    assert config.positions == ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert config.crashes == (CrashSpec(robot_id=1, at_s=0.5),)
    assert config.scenario == "s"
    # --crash beside the file's plan is refused, not silently preferred; without a plan in the file it applies.
    with pytest.raises(ConfigError, match=r"--crash 2@g and the crashes of scenario file .*s.toml: give one"):
        resolve(RunRequest(scenario=str(f), crash="2@g"))
    g = tmp_path / "plain.toml"
    g.write_text("positions = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]\n")
    assert resolve(RunRequest(scenario=str(g), crash="2@g")).crashes == (
        CrashSpec(robot_id=2, at_s=0.0, after_gathering=True),
    )


def test_a_json_scenario_file_with_a_crash_list(tmp_path: Path) -> None:
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"positions": [[0, 0, 1], [1, 0, 0]], "crashes": [{"robot_id": 0, "at_s": 1}]}))
    assert resolve(RunRequest(scenario=str(f))).crashes == (CrashSpec(robot_id=0, at_s=1.0),)


@pytest.mark.parametrize(
    ("content", "suffix", "message"),
    [
        ("positions = [[0, 0]]", ".toml", r"positions\[0\] must be 3 finite numbers"),
        ("positions = [", ".toml", "not TOML"),
        ('{"positions": [[0, 0, "a"]]}', ".json", r"positions\[0\]"),
        ('{"positions": []}', ".json", "non-empty"),
        ('{"positions": [[0, 0, 0], [0, 0, 0]]}', ".json", "same position"),
        ('{"positions": [[0, 0, 0]], "speed": 3}', ".json", "unknown field"),
        ('{"positions": [[0, 0, 0]], "crashes": "5@1"}', ".json", "not a robot"),
        ("positions: []", ".yaml", "expected a .toml or .json"),
    ],
)
def test_bad_scenario_files_are_one_line_errors(tmp_path: Path, content: str, suffix: str, message: str) -> None:
    f = tmp_path / f"bad{suffix}"
    f.write_text(content)
    with pytest.raises(ConfigError, match=message):
        resolve(RunRequest(scenario=str(f)))


def test_robots_must_match_a_scenario_file_or_a_fixed_scenario(tmp_path: Path) -> None:
    f = tmp_path / "s.json"
    f.write_text('{"positions": [[0, 0, 1], [1, 0, 0]]}')
    with pytest.raises(ConfigError, match="--robots 3 but"):
        resolve(RunRequest(scenario=str(f), robots=3))
    with pytest.raises(ConfigError, match="exactly 8"):
        resolve(RunRequest(scenario="cube", robots=5))
    with pytest.raises(ConfigError, match="neither a built-in"):
        resolve(RunRequest(scenario="no-such-scenario"))
    with pytest.raises(ConfigError, match="does not exist"):
        resolve(RunRequest(scenario=str(tmp_path / "missing.toml")))


def test_the_cli_prints_one_line_and_exits_2_on_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["run", "--robots", "0", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().count("\n") == 0
    assert err.startswith("gather3d run: error: --robots must be >= 1")
    assert cli.main(["run", "--crash", "99@1", "--out", str(tmp_path / "r")]) == 2
    assert cli.main(["run", "--speed", "-1", "--out", str(tmp_path / "r")]) == 2
    assert cli.main(["run", "--time-limit", "0", "--out", str(tmp_path / "r")]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "r" / "config.json").exists()


def test_rerunning_a_config_json_keeps_everything_but_the_id(tmp_path: Path) -> None:
    from orchestrator.cli import build_parser
    from orchestrator.run_cmd import config_from_args

    config = resolve(RunRequest(robots=4, scenario="two-top", seed=2, crash="1@0.1"))
    config.save(tmp_path / "config.json")
    args = build_parser().parse_args(["run", "--config", str(tmp_path / "config.json"), "--run-id", "again"])
    again = config_from_args(args)
    assert again.to_dict() == {**config.to_dict(), "run_id": "again"}
    assert RunConfig.load(tmp_path / "config.json") == config


def test_status_line_and_progress_without_a_tty() -> None:
    status = {
        "alive": [True, True, False],
        "moving": [True, False, False],
        "cycles": [3, 4, 1],
        "diameter": 0.123456,
        "top_count": 2,
        "gathered": False,
    }
    line = status_line(status, n_robots=3, elapsed_s=1.25)
    assert line == "t   1.2s | alive 2/3 | moving 1 | cycles 8 | diameter 0.1235 | top plane 2 | crashed 1"
    out = io.StringIO()
    p = Progress(out, period_s=60.0)
    p.show("a")
    p.show("b")  # within the period: not printed
    p.show("c", force=True)
    p.message("note")
    assert out.getvalue() == "a\nc\nnote\n"


def test_clock_scale_multiplies_every_wait_and_keeps_the_drift() -> None:
    base = resolve(RunRequest(robots=3)).clock
    fast = resolve(RunRequest(robots=3, clock_scale=0.0)).clock
    slow = resolve(RunRequest(robots=3, clock_scale=4.0)).clock
    assert fast.idle_s == (0.0, 0.0)
    assert fast.look_to_compute_s == fast.compute_to_move_s == (0.0, 0.0)
    assert slow.idle_s == (base.idle_s[0] * 4.0, base.idle_s[1] * 4.0)
    assert slow.drift == fast.drift == base.drift
    with pytest.raises(ConfigError, match="--clock-scale"):
        resolve(RunRequest(robots=3, clock_scale=-1.0))


def test_progress_refreshes_one_line_on_a_terminal() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    p = Progress(out, period_s=60.0)
    p.show("long line")
    p.show("short")  # every update is shown, padded over the previous one
    p.message("note")
    p.show("x")
    p.done()
    assert out.getvalue() == "\rlong line\rshort    \nnote\n\rx\n"
    quiet = io.StringIO()
    Progress(quiet, enabled=False).show("nothing")
    assert quiet.getvalue() == ""


def test_the_unreachable_threshold_goes_into_the_config_and_a_rerun_keeps_it(tmp_path: Path) -> None:
    config = resolve(RunRequest(robots=3, scenario="ball", unreachable_s=4.0))
    assert config.unreachable_s == 4.0
    assert resolve(RunRequest(robots=3, scenario="ball")).unreachable_s == 10.0
    config.save(tmp_path / "config.json")
    assert RunConfig.load(tmp_path / "config.json").unreachable_s == 4.0
    parser = cli.build_parser()
    rerun = parser.parse_args(["run", "--config", str(tmp_path / "config.json"), "--unreachable-s", "5"])
    with pytest.raises(ConfigError, match="--unreachable-s cannot change it"):
        rerun.func(rerun)
