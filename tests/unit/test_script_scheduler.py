"""The ``script`` scheduler: a hand-written schedule gives positions computed by hand; a run's schedule,
exported from its log, replays it exactly."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from sim_fixtures import make_config

from gather3d.config import CrashSpec, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, read_events
from sim.run import run_sim
from sim.script import ScriptError, ScriptScheduler, Step, export_script, load_script, parse_script, save_script

S3 = math.sqrt(3.0)


def _config(positions: list[list[float]], **fields: object) -> RunConfig:
    data = {"run_id": "script", "seed": 5, "positions": positions, "delta": 0.1, "truncation": "rigid",
            "speed": 1.0, "time_limit_s": 30.0, **fields}  # fmt: skip
    return RunConfig.from_dict(data)


def test_a_hand_written_schedule_gives_the_positions_worked_out_by_hand(tmp_path: Path) -> None:
    config = _config([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.0, -1.0]])
    script = parse_script(
        {
            "step": [
                {"t_s": 0.0, "look": [0, 1, 2]},  # the top plane holds r0 and r1: T = (0, 0, sqrt 3)
                {"t_s": 0.0, "move": 0, "length": 1.0},  # half-way up its side: (-0.5, 0, sqrt(3)/2) at t = 1
                {"t_s": 0.0, "move": 2},  # to the nearer top position, r1 (1.28 away against 1.56): t = 1.28
                {"t_s": 2.0, "move": 1, "length": 0.5},  # r1's Look of t = 0: a quarter of its side, to t = 2.5
                {"t_s": 3.0, "look": [2]},  # robot 0 is the unique top now
                {"t_s": 3.0, "move": 2},  # towards (-0.5, 0, sqrt(3)/2), sqrt(3) away
                {"t_s": 3.2, "crash": 2},  # 0.2 along it
            ]
        },
        n_robots=3,
    )
    result = run_sim(config, out_dir=tmp_path, scheduler=ScriptScheduler(config, script))
    s = result.summary
    assert s["scheduler"] == "script"
    final = [r["pos"] for r in s["robots"]]
    assert final[0] == pytest.approx([-0.5, 0.0, S3 / 2], abs=1e-12)
    assert final[1] == pytest.approx([0.75, 0.0, S3 / 4], abs=1e-12)
    assert final[2] == pytest.approx([1.0 - 0.3 / S3, 0.0, 0.1], abs=1e-12)
    assert [r["crashed"] for r in s["robots"]] == [False, False, True]
    # Robot 2 reached robot 1 at t = hypot(0.8, 1) and robot 1 left it at t = 2: a collision.
    collisions = s["claims"]["collisions"]
    assert (collisions["meetings"], collisions["splits"], collisions["collisions"]) == (1, 1, 1)
    assert collisions["first_failure"]["t_s"] == pytest.approx(math.hypot(0.8, 1.0))
    assert s["claims"]["lemma1"]["status"] == "held"


@pytest.mark.parametrize("truncation", ["random", "min"])
def test_a_runs_schedule_exported_from_its_log_replays_it_exactly(tmp_path: Path, truncation: str) -> None:
    config = make_config(scenario="two-top", n=5, truncation=truncation, crashes=(CrashSpec(robot_id=3, at_s=0.2),))
    first = tmp_path / "first"
    first.mkdir()
    run_sim(config, out_dir=first, scheduler="async")
    events = list(read_events(first / EVENTS_FILE))
    steps = export_script(events)
    assert any(e["kind"] == "move_start" and e["truncated"] for e in events)  # the adversary's stops matter
    assert sum(s.move is not None for s in steps) == sum(e["kind"] == "move_start" for e in events)
    assert sum(s.length is not None for s in steps) == sum(e["kind"] == "move_start" and e["truncated"] for e in events)
    save_script(steps, tmp_path / "schedule.json")
    again = tmp_path / "again"
    again.mkdir()
    loaded = load_script(tmp_path / "schedule.json", n_robots=5)
    assert loaded == steps
    run_sim(config, out_dir=again, scheduler=ScriptScheduler(config, loaded))
    replayed = list(read_events(again / EVENTS_FILE))

    def motion(log: list[dict[str, object]]) -> list[tuple[object, ...]]:
        return [(e["kind"], e["t_s"], e["robot_id"], e.get("pos"), e.get("stop_at")) for e in log
                if e["kind"] in ("move_start", "move_end", "crash")]  # fmt: skip

    assert motion(replayed) == motion(events)  # every move and crash, bit for bit


def test_scripts_the_run_cannot_follow_are_refused(tmp_path: Path) -> None:
    config = _config([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.0, -1.0]])
    with pytest.raises(ConfigError, match="exactly one of"):
        parse_script({"step": [{"t_s": 0.0, "look": [0], "move": 0}]}, n_robots=3)
    with pytest.raises(ConfigError, match="t_s must be"):
        parse_script({"step": [{"t_s": 1.0, "look": [0]}, {"t_s": 0.5, "move": 0}]}, n_robots=3)
    with pytest.raises(ConfigError, match="not a robot id"):
        parse_script({"step": [{"t_s": 0.0, "look": [3]}]}, n_robots=3)
    no_look = [Step(t_s=0.0, move=1)]
    with pytest.raises(ScriptError, match="no Look"):
        run_sim(config, out_dir=tmp_path, scheduler=ScriptScheduler(config, no_look))
    short = [Step(t_s=0.0, look=(2,)), Step(t_s=0.0, move=2, length=0.05)]  # below delta = 0.1
    (tmp_path / "b").mkdir()
    with pytest.raises(ValueError, match="cannot stop after"):
        run_sim(config, out_dir=tmp_path / "b", scheduler=ScriptScheduler(config, short))


def test_the_hand_written_counterexample_to_lemma1_breaks_it(tmp_path: Path) -> None:
    # docs/claims.md: B climbs to T from a C2 configuration at t0 = 1; A then sends the Move it computed at
    # t = 0 from a C>2 one, to the cone vertex (0, 0, 1), and is the top plane alone there, on no side.
    docs = Path(__file__).resolve().parents[2] / "docs" / "claims"
    config = RunConfig.load(docs / "lemma1-counterexample.json")
    steps = load_script(docs / "lemma1-counterexample.toml", n_robots=config.n_robots)
    s = run_sim(config, out_dir=tmp_path, scheduler=ScriptScheduler(config, steps)).summary
    lemma1 = s["claims"]["lemma1"]
    assert (lemma1["status"], lemma1["premise"], lemma1["failed"]) == ("failed", 1, 1)
    first = lemma1["first_failure"]
    assert first["t_s"] == pytest.approx(2.0 + math.sqrt(2.0))
    assert first["since_t_s"] == 1.0
    assert first["climber"] == 1
    assert first["top"] == [pytest.approx([0.0, 0.0, 1.0], abs=1e-12)]
    assert first["triangle"] == [[-1.0, 0.0, 0.0], pytest.approx([0.0, 0.0, S3], abs=1e-12), [1.0, 0.0, 0.0]]
