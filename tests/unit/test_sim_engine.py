"""The sim engine: reproducible from the seed, the named scenarios' outcomes, what each scheduler does.

Every run here is a real sim run: the world core and model, the robots' own
frames and clocks, the rule, the event log written to a file and the summary
computed from it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.metrics import summarize
from orchestrator.run_options import RunRequest, resolve
from sim import SCHEDULERS, run_sim
from sim.engine import SimEngine
from sim.run import SimResult
from sim.schedulers import make_scheduler


def _config(scenario: str = "ball", n: int | None = 8, seed: int = 3, **kw: object) -> RunConfig:
    return resolve(RunRequest(robots=n, scenario=scenario, seed=seed, run_id="sim-test", engine="sim", **kw))  # type: ignore[arg-type]


def _run(tmp_path: Path, config: RunConfig, scheduler: str, name: str = "run") -> tuple[SimResult, list[dict]]:
    out = tmp_path / name
    out.mkdir()
    result = run_sim(config, out_dir=out, scheduler=scheduler)
    return result, list(read_events(out / EVENTS_FILE))


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_the_same_seed_gives_the_same_event_log_byte_for_byte(tmp_path: Path, scheduler: str) -> None:
    config = _config(truncation="random", crash="random:2")
    _run(tmp_path, config, scheduler, "a")
    _run(tmp_path, config, scheduler, "b")
    a = (tmp_path / "a" / EVENTS_FILE).read_bytes()
    assert a == (tmp_path / "b" / EVENTS_FILE).read_bytes()
    assert sum(1 for _ in read_events(tmp_path / "a" / EVENTS_FILE)) > 50
    _run(tmp_path, _config(seed=4, truncation="random", crash="random:2"), scheduler, "c")
    assert a != (tmp_path / "c" / EVENTS_FILE).read_bytes()


@pytest.mark.parametrize("scheduler", SCHEDULERS)
@pytest.mark.parametrize(
    ("scenario", "n"),
    [
        ("unique-top", 6),
        ("two-top", 6),
        ("cocircular-top", 8),
        ("collinear-top", 6),
        ("arc-top", 7),
        ("cube", 8),
        ("hexagon", 6),
        ("vertical-line", 5),
        ("plane", 10),
    ],
)
def test_named_scenarios_gather_on_the_sim_engine(tmp_path: Path, scheduler: str, scenario: str, n: int) -> None:
    config = _config(scenario, n, truncation="min")
    result, events = _run(tmp_path, config, scheduler)
    s = result.summary
    assert result.reason == "gathered"
    assert s["gathered"]
    assert s["end_reason"] == "gathered"
    assert s["invariant_violations"] == 0
    assert all(r["pos"] == s["gathering_point"] for r in s["robots"])
    assert s["engine"] == "sim"
    assert s["scheduler"] == scheduler
    # The summary on disk is the one computed from the log on disk.
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    again = summarize(events, wall_s=s["wall_s"])
    assert {k: on_disk[k] for k in again} == json.loads(json.dumps(again))
    if scenario in ("unique-top", "vertical-line"):
        top = int(np.argmax(np.array(config.positions)[:, 2]))
        assert s["gathering_point"] == list(config.positions[top])  # the unique top never moves


def test_min_truncation_stops_every_long_move_at_exactly_delta(tmp_path: Path) -> None:
    config = _config("ball", 10, truncation="min")
    result, events = _run(tmp_path, config, "async")
    starts = [e for e in events if e["kind"] == "move_start"]
    long_moves = [e for e in starts if e["requested_distance"] > config.delta]
    assert long_moves
    assert all(e["truncated"] for e in long_moves)
    assert all(e["actual_distance"] == config.delta for e in long_moves)
    assert result.summary["truncated_moves"] == len(long_moves)


def test_fsync_rounds_look_together_and_never_see_motion(tmp_path: Path) -> None:
    config = _config("ball", 9, truncation="random")
    result, events = _run(tmp_path, config, "fsync")
    looks = Counter(e["t_s"] for e in events if e["kind"] == "look")
    assert set(looks.values()) == {9}  # every robot, every round
    assert result.summary["looks_seeing_motion"] == 0


def test_ssync_activates_random_nonempty_subsets(tmp_path: Path) -> None:
    config = _config("ball", 9)
    _, events = _run(tmp_path, config, "ssync")
    per_round = Counter(e["t_s"] for e in events if e["kind"] == "look")
    sizes = set(per_round.values())
    assert min(sizes) >= 1
    assert len(sizes) > 1
    assert min(sizes) < 9


def test_the_midmove_adversary_makes_most_looks_see_someone_moving(tmp_path: Path) -> None:
    config = _config("ball", 10, truncation="min")
    adv, _ = _run(tmp_path, config, "midmove", "adv")
    calm, _ = _run(tmp_path, config, "fsync", "calm")
    s = adv.summary
    assert s["gathered"]
    assert s["looks_seeing_motion"] >= 0.6 * s["looks"]
    assert calm.summary["looks_seeing_motion"] == 0


def test_a_crash_in_mid_move_stops_the_robot_where_it_is_and_the_rest_gather(tmp_path: Path) -> None:
    base = _config("unique-top", 6, truncation="rigid")
    # Robot 1 heads for the top from the start; crash it a quarter of its way there.
    dist = float(np.linalg.norm(np.subtract(base.positions[0], base.positions[1])))
    t_crash = 0.25 * dist / base.speed
    config = RunConfig.from_dict(
        {**base.to_dict(), "clock": {"drift": [1.0, 1.0], "look_to_compute_s": [0.0, 0.0],
                                     "compute_to_move_s": [0.0, 0.0], "idle_s": [0.0, 0.01]},
         "crashes": [{"robot_id": 1, "at_s": t_crash, "after_gathering": False}]}
    )  # fmt: skip
    result, events = _run(tmp_path, config, "async")
    crash = next(e for e in events if e["kind"] == "crash")
    assert crash["robot_id"] == 1
    assert crash["mid_move"] is True
    start, top = np.array(base.positions[1]), np.array(base.positions[0])
    assert 0.2 < np.linalg.norm(np.array(crash["pos"]) - start) / dist < 0.3
    assert any(e["kind"] == "rejected" and e["code"] == "crashed" and e["robot_id"] == 1 for e in events)
    s = result.summary
    assert s["gathered"]
    assert s["crashed"] == 1
    assert s["gathering_point"] == top.tolist()
    assert s["robots"][1]["pos"] == crash["pos"]


def test_crashes_after_gathering_happen_before_the_run_ends(tmp_path: Path) -> None:
    base = _config("two-top", 6)
    config = RunConfig.from_dict({**base.to_dict(), "crashes": [{"robot_id": 2, "at_s": 0.3, "after_gathering": True}]})
    result, events = _run(tmp_path, config, "midmove")
    kinds = [e["kind"] for e in events]
    assert kinds.index("gathered") < kinds.index("crash") < kinds.index("run_end")
    assert result.summary["gathered"]
    assert result.summary["crashed"] == 1


def test_the_time_limit_is_simulated_time(tmp_path: Path) -> None:
    config = RunConfig.from_dict({**_config("ball", 10, truncation="min").to_dict(), "time_limit_s": 0.2})
    result, events = _run(tmp_path, config, "async")
    assert result.reason == "time_limit"
    assert not result.summary["gathered"]
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["t_s"] == pytest.approx(0.2)


def test_an_unknown_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown scheduler 'lockstep'"):
        run_sim(_config(), out_dir=tmp_path, scheduler="lockstep")


def test_gather3d_run_engine_sim_writes_the_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from orchestrator.cli import main

    out = tmp_path / "cli"
    args = ["run", "--engine", "sim", "--scheduler", "ssync", "-n", "6", "--scenario", "two-top", "--seed", "2"]
    args += ["--run-id", "cli-run"]
    assert main([*args, "--out", str(out)]) == 0
    assert "gathered (ssync, simulated)" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} >= {"config.json", EVENTS_FILE, "summary.json"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gathered"]
    assert summary["scheduler"] == "ssync"
    # The resolved config reruns the same run (under the same run id: a rerun otherwise gets a fresh one).
    again = tmp_path / "again"
    assert main(["run", "--engine", "sim", "--scheduler", "ssync", "--config", str(out / "config.json"),
                 "--run-id", "cli-run", "--out", str(again), "-q"]) == 0  # fmt: skip
    assert (again / EVENTS_FILE).read_bytes() == (out / EVENTS_FILE).read_bytes()
    assert main(["run", "--scheduler", "fsync", "--out", str(tmp_path / "no")]) == 2
    assert "needs --engine sim" in capsys.readouterr().err


def test_record_and_report_read_a_sim_run(tmp_path: Path) -> None:
    from orchestrator.cli import main

    out = tmp_path / "run"
    assert main(["run", "--engine", "sim", "--scheduler", "midmove", "-n", "5", "--out", str(out), "-q"]) == 0
    assert main(["report", str(out)]) == 0
    assert main(["record", str(out)]) == 0
    assert (out / "report.md").read_text().count("gathered") >= 1
    assert (out / "recording.rrd").stat().st_size > 10_000


def test_the_sim_engine_needs_no_zenoh(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['zenoh'] = None\n"  # any import of zenoh now fails
        "from pathlib import Path\n"
        "from orchestrator.run_options import RunRequest, resolve\n"
        "from sim import run_sim\n"
        "config = resolve(RunRequest(robots=5, seed=1, run_id='no-zenoh'))\n"
        f"r = run_sim(config, out_dir=Path({str(tmp_path)!r}), scheduler='async')\n"
        "assert r.summary['gathered']\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr


def test_the_engines_memory_grows_as_n_not_n_squared(tmp_path: Path) -> None:
    """Every robot's loop is alive at once in the sim: none may hold its snapshot (n points) while it
    waits, or n of them make the memory grow as n^2 (2 GB at n = 5,000 before this was fixed)."""
    import tracemalloc

    def peak(n: int) -> int:
        config = resolve(RunRequest(robots=n, scenario="ball", seed=1, run_id=f"mem{n}", engine="sim"))
        engine = SimEngine(config, out_dir=tmp_path / str(n), max_cycles_per_robot=2)
        engine.start()
        tracemalloc.start()
        make_scheduler("async", config).drive(engine)
        got = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        engine.stop("stopped")
        return got

    for n in (300, 1200):
        (tmp_path / str(n)).mkdir()
    small, large = peak(300), peak(1200)
    assert large < 8 * small, (small, large)  # n^2 would be 16x


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_a_sim_run_whose_robots_all_crashed_ends_at_the_last_crash(tmp_path: Path, scheduler: str) -> None:
    config = resolve(RunRequest(robots=4, scenario="ball", seed=5, crash="random:4", run_id="all-crash"))
    result = run_sim(config, out_dir=tmp_path, scheduler=scheduler)
    assert result.reason == "no_live_robot"
    s = result.summary
    assert (s["end_reason"], s["gathered"], s["gathered_t_s"], s["crashed"]) == ("no_live_robot", False, None, 4)
    # At the scheduler's next step after the last crash (a round, or a robot's next action), not at the
    # time limit of 60 s.
    assert max(c["t_s"] for c in s["crashes"]) <= s["run_t_s"] < max(c["t_s"] for c in s["crashes"]) + 1.0
