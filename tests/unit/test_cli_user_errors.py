"""Bad input to the ``gather3d`` console script: one line on stderr, exit status 2, nothing written or lost.

Each test runs the installed console script as a user would (a subprocess), on the
sim engine and a few robots, so the whole user-facing path is exercised.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from gather3d.config import RunConfig

GATHER3D = str(Path(sys.executable).parent / "gather3d")


def gather3d(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [GATHER3D, *args], cwd=cwd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL
    )


def refused(result: subprocess.CompletedProcess[str], *, says: str) -> None:
    """Exit status 2 and exactly one stderr line, naming the problem (``says``), no traceback."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1, result.stderr
    assert says in lines[0], lines[0]
    assert "Traceback" not in result.stderr


def test_a_huge_swarm_is_refused_at_once_not_resolved_for_minutes(tmp_path: Path) -> None:
    result = gather3d("run", "--engine", "sim", "-n", "100000", "--out", "r", "-q", cwd=tmp_path)
    refused(result, says="--robots 100000: the sim engine runs at most 10000 robots")
    assert not (tmp_path / "r").exists()


def test_the_zenoh_engine_refuses_more_robot_processes_than_it_can_host(tmp_path: Path) -> None:
    # Its own limit, whatever the number asked (100,000 used to be told the sim engine's 10,000).
    for n in ("501", "100000"):
        result = gather3d("run", "-n", n, "--out", "r", "-q", cwd=tmp_path)
        refused(result, says=f"--robots {n}: the zenoh engine runs at most 500 robots")
        assert "use --engine sim" in result.stderr
    assert not (tmp_path / "r").exists()


def test_a_sweep_file_without_a_grid_is_refused_not_run_as_one_default_row(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text('name = "x"\nworkers = 0\n')
    refused(gather3d("sweep", "s.toml", "--out", "sw", "-q", cwd=tmp_path), says="no [grid] table, so nothing to sweep")
    assert not (tmp_path / "sw").exists()


def test_printed_points_show_rounding_noise_as_zero_and_sim_runs_say_they_have_no_recording() -> None:
    from observer.legibility import point_text

    assert point_text([1.11022e-16, -2.5, 3.0], scale=4.0) == "(0, -2.5, 3)"
    assert point_text([1e-9, 0.0, -0.0], scale=4.0) == "(1e-09, 0, 0)"  # real, not noise, at this scale
    assert point_text([1e-9, 0.0, 0.0], scale=1e6) == "(0, 0, 0)"


def test_config_takes_a_run_directory_and_names_a_directory_without_one(tmp_path: Path) -> None:
    first = gather3d("run", "--engine", "sim", "-n", "3", "--out", "first", "-q", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    again = gather3d("run", "--engine", "sim", "--config", "first", "--out", "again", "-q", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "again" / "summary.json").exists()
    (tmp_path / "empty").mkdir()
    refused(gather3d("run", "--engine", "sim", "--config", "empty", "-q", cwd=tmp_path), says="empty/config.json")


def test_a_scenario_file_crashing_one_robot_twice_is_refused(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(
        "positions = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]\n"
        "crashes = [{robot_id = 1, at_s = 0.1}, {robot_id = 1, at_s = 0.2}]\n"
    )
    result = gather3d("run", "--engine", "sim", "--scenario", "s.toml", "--out", "r", "-q", cwd=tmp_path)
    refused(result, says="crashes[1]: robot 1 is listed twice")


SWEEP = "workers = 0\ntime_limit_s = 5.0\n[grid]\nn = [3]\nseeds = {seeds}\n"


def test_a_sweep_directory_of_another_grid_is_refused_and_its_tables_kept(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text(SWEEP.format(seeds=2))
    assert gather3d("sweep", "a.toml", "--out", "out", "-q", cwd=tmp_path).returncode == 0
    tables = {name: (tmp_path / "out" / name).read_bytes() for name in ("results.csv", "results.jsonl")}
    (tmp_path / "b.toml").write_text(SWEEP.replace("n = [3]", "n = [4]").format(seeds=1))
    refused(gather3d("sweep", "b.toml", "--out", "out", "-q", cwd=tmp_path), says="of a different sweep grid")
    assert tables == {name: (tmp_path / "out" / name).read_bytes() for name in tables}
    # A grown grid (more seeds) keeps the finished rows and adds the new one.
    (tmp_path / "c.toml").write_text(SWEEP.format(seeds=3))
    grown = gather3d("sweep", "c.toml", "--out", "out", "-q", cwd=tmp_path)
    assert grown.returncode == 0, grown.stderr
    assert len((tmp_path / "out" / "results.jsonl").read_text().splitlines()) == 3


def test_bad_sweep_files_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    cases = {
        "inf.toml": ("workers = 0\ntime_limit_s = inf\n[grid]\nn = [3]\n", "time_limit_s must be a finite number"),
        "plan.toml": ('workers = 0\n[grid]\nn = [3]\ncrash = ["0@soon"]\n', "grid.crash: --crash: cannot read"),
        "beyond.toml": ('workers = 0\n[grid]\nn = [3]\ncrash = ["7@0.1"]\n', "the grid has no run that can exist"),
        "huge.toml": ("workers = 0\n[grid]\nn = [1000000]\n", "grid.n: 1000000 is more than"),
    }
    for name, (text, says) in cases.items():
        (tmp_path / name).write_text(text)
        refused(gather3d("sweep", name, "--out", f"out-{name}", "-q", cwd=tmp_path), says=says)
        assert not (tmp_path / f"out-{name}").exists()


def test_a_plan_beyond_a_grid_point_drops_that_point_only(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text('workers = 0\ntime_limit_s = 5.0\n[grid]\nn = [3, 5]\ncrash = ["4@0.01"]\n')
    result = gather3d("sweep", "s.toml", "--out", "out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "1 runs (1 impossible grid points dropped)" in result.stderr
    assert len((tmp_path / "out" / "results.jsonl").read_text().splitlines()) == 1


def test_sweep_report_names_an_out_that_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text(SWEEP.format(seeds=1))
    assert gather3d("sweep", "a.toml", "--out", "out", "-q", cwd=tmp_path).returncode == 0
    (tmp_path / "plots").write_text("mine\n")
    refused(gather3d("sweep-report", "out", "--out", "plots", cwd=tmp_path), says="--out plots: cannot create")
    assert (tmp_path / "plots").read_text() == "mine\n"


def test_record_refuses_an_out_that_is_not_a_recording_and_keeps_the_file(tmp_path: Path) -> None:
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    (tmp_path / "notes.txt").write_text("mine\n")
    (tmp_path / "dir.rrd").mkdir()
    refused(gather3d("record", "r", "--out", "notes.txt", cwd=tmp_path), says="expected a .rrd file name")
    refused(gather3d("record", "r", "--out", "dir.rrd", cwd=tmp_path), says="is a directory")
    refused(gather3d("record", "r", "--out", "nowhere/x.rrd", cwd=tmp_path), says="no directory nowhere")
    assert (tmp_path / "notes.txt").read_text() == "mine\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.rrd", "notes.txt", "r"]


def test_zenoh_only_options_are_refused_on_the_sim_engine(tmp_path: Path) -> None:
    result = gather3d(
        "run", "--engine", "sim", "-n", "3", "--until", "time-limit", "--robot-stats", "--out", "r", cwd=tmp_path
    )
    refused(result, says="--until time-limit, --robot-stats: zenoh engine only")
    assert not (tmp_path / "r").exists()


def test_a_quiet_sim_run_still_says_how_it_ended_and_where_the_results_are(tmp_path: Path) -> None:
    result = gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert result.stdout.startswith("gathered")
    assert "results in r" in result.stdout
    assert "(no recording: gather3d record r makes one)" in result.stdout


def test_a_bad_delta_is_named_as_the_option(tmp_path: Path) -> None:
    for value in ("0", "-1", "nan"):
        result = gather3d("run", "--engine", "sim", "-n", "3", "--delta", value, "--out", "r", cwd=tmp_path)
        refused(result, says="--delta must be a finite number > 0")
    assert not (tmp_path / "r").exists()


def test_a_bad_unreachable_threshold_is_named_as_the_option_for_run_and_world(tmp_path: Path) -> None:
    for value in ("0.5", "nan", "1e9"):
        result = gather3d("run", "-n", "3", "--unreachable-s", value, "--out", "r", cwd=tmp_path)
        refused(result, says="--unreachable-s must be a number of seconds in [1, 3600]")
        result = gather3d("world", "-n", "3", "--unreachable-s", value, "--out", "w", cwd=tmp_path)
        refused(result, says="--unreachable-s must be a number of seconds in [1, 3600]")
    assert not (tmp_path / "r").exists()
    assert not (tmp_path / "w").exists()


def test_a_scenario_too_wide_for_the_protocol_is_refused_up_front_with_the_limit(tmp_path: Path) -> None:
    # 1e12 used to be accepted and then end a sim run in a RuntimeError (a robot's move beyond the
    # protocol's coordinate limit); 1e200 was called "too far apart for a float", which it is not.
    for value in ("1e308", "1e200", "1e12", "2e9"):
        (tmp_path / "wide.toml").write_text(f"positions = [[{value}, 0, 0], [-{value}, 0, 0], [0, 1, 0]]\n")
        result = gather3d("run", "--engine", "sim", "--scenario", "wide.toml", "--out", "r", cwd=tmp_path)
        refused(result, says="--scenario wide.toml: a starting coordinate of")
        assert "keep them within +-1e+09" in result.stderr
    assert not (tmp_path / "r").exists()
    (tmp_path / "big.toml").write_text("positions = [[1e8, 0, 0], [-1e8, 0, 0], [0, 1e8, 0], [0, 0, 1e8]]\n")
    result = gather3d("run", "--engine", "sim", "--scenario", "big.toml", "--out", "r", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("gathered")


def test_decide_reports_points_too_far_apart_for_floats_as_that_lines_error_and_goes_on(tmp_path: Path) -> None:
    lines = [
        '{"points": [[-1e308, 0, 0], [1e308, 0, 0]], "self": 0}',
        '{"points": [[0, 0, 0], [1, 0, 0]], "self": 0}',
        '{"points": [[-1e308, 0, 1e308], [1e308, 5, 0], [3, 1e308, -1e308]], "self": 1}',
    ]
    result = subprocess.run(
        [sys.executable, "-m", "orchestrator", "decide"], input="\n".join(lines) + "\n", cwd=tmp_path,
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 1
    out = [json.loads(line) for line in result.stdout.splitlines()]
    assert [o.get("line") for o in out] == [1, None, 3]
    assert "too far apart for float arithmetic" in out[0]["error"]
    assert out[1]["case"] == "to_triangle_peak"
    assert "Traceback" not in result.stderr
    assert "Warning" not in result.stderr
    assert "NaN" not in result.stdout


def test_view_without_a_display_says_so_in_one_line(tmp_path: Path) -> None:
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(
        [GATHER3D, "view", "r"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60, check=False
    )
    refused(result, says="no display")
    printed = subprocess.run(
        [GATHER3D, "view", "r", "--print-command"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    assert printed.returncode == 0, printed.stderr
    assert printed.stdout.strip().endswith("r/recording.rrd")


def test_the_world_process_refuses_a_directory_that_already_holds_an_event_log(tmp_path: Path) -> None:
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    log = (tmp_path / "r" / "events.msgpack").read_bytes()
    (tmp_path / "afile").write_text("mine\n")
    for out, says in (("r", "already holds an event log"), ("afile", "--out afile: cannot create it")):
        result = subprocess.run(
            [sys.executable, "-m", "world", "--config", "r/config.json", "--out", out, "--connect", "tcp/127.0.0.1:9"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        refused(result, says=says)
    assert (tmp_path / "r" / "events.msgpack").read_bytes() == log


def test_run_and_sweep_help_state_the_exit_statuses_and_every_truncation(tmp_path: Path) -> None:
    run_help = " ".join(gather3d("run", "--help", cwd=tmp_path).stdout.split())
    assert "exit status: 0 gathered, 1 not gathered" in run_help
    assert "--engine sim: the same rules in simulated time" in run_help
    for policy in ("(rigid)", "(random)", "(min)"):
        assert policy in run_help
    assert "exit status: 0 every run finished" in " ".join(gather3d("sweep", "--help", cwd=tmp_path).stdout.split())


def test_a_sweep_name_that_is_not_one_directory_is_refused(tmp_path: Path) -> None:
    (tmp_path / "work").mkdir()
    for name in ("", "../escaped", "."):
        (tmp_path / "s.toml").write_text(f'name = "{name}"\nworkers = 0\n[grid]\nn = [3]\n')
        refused(gather3d("sweep", "../s.toml", "-q", cwd=tmp_path / "work"), says="name must be a non-empty directory")
    assert list((tmp_path / "work").iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml", "work"]


def test_a_rebuild_reports_its_progress_and_a_short_record_stays_quiet(tmp_path: Path) -> None:
    from gather3d.eventlog import PROGRESS_EVERY, events_path
    from observer.rebuild import rebuild_recording

    assert gather3d("run", "--engine", "sim", "-n", "30", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    calls: list[tuple[int, int]] = []
    stats = rebuild_recording(tmp_path / "r", out=tmp_path / "x.rrd", progress=lambda d, t: calls.append((d, t)))
    assert stats.events > PROGRESS_EVERY
    size = events_path(tmp_path / "r").stat().st_size
    assert len(calls) == stats.events // PROGRESS_EVERY
    assert all(t == size for _, t in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert 0 < calls[-1][0] <= size
    record = gather3d("record", "r", cwd=tmp_path)
    assert record.returncode == 0, record.stderr
    assert record.stderr == ""
    assert record.stdout.startswith("gather3d record: wrote r/recording.rrd")


def test_a_sweep_out_that_is_a_file_or_a_run_directory_is_refused_untouched(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text(SWEEP.format(seeds=1))
    (tmp_path / "afile").write_text("mine\n")
    refused(gather3d("sweep", "a.toml", "--out", "afile", "-q", cwd=tmp_path), says="--out afile: cannot create")
    assert (tmp_path / "afile").read_text() == "mine\n"
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    before = sorted(p.name for p in (tmp_path / "r").iterdir())
    refused(gather3d("sweep", "a.toml", "--out", "r", "-q", cwd=tmp_path), says="--out r is a run directory")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == before


def test_a_config_with_a_bad_field_is_named_by_its_file(tmp_path: Path) -> None:
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    data = json.loads((tmp_path / "r" / "config.json").read_text())
    cases = {"neg.json": {"delta": -1}, "str.json": {"speed": "fast"}, "extra.json": {"colour": "red"}}
    for name, change in cases.items():
        (tmp_path / name).write_text(json.dumps({**data, **change}))
        result = gather3d("run", "--engine", "sim", "--config", name, "--out", "x", cwd=tmp_path)
        refused(result, says=f"--config {name}: ")
    assert not (tmp_path / "x").exists()


def test_bad_arguments_are_one_line_pointing_at_help(tmp_path: Path) -> None:
    refused(gather3d("run", "-n", "abc", cwd=tmp_path), says="gather3d run: error: argument --robots/-n: invalid int")
    refused(gather3d("replay", cwd=tmp_path), says="required: RUN_DIR (see gather3d replay --help)")
    refused(gather3d("bogus", cwd=tmp_path), says="invalid choice: 'bogus'")


def test_run_viewer_without_a_display_is_refused_before_anything_starts(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(
        [GATHER3D, "run", "-n", "3", "--viewer", "--out", "r"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    refused(result, says="--viewer: no display")
    assert not (tmp_path / "r").exists()


def test_the_observer_spawns_the_wheel_viewer_not_one_looked_up_on_path() -> None:
    # `gather3d run --viewer` from .venv/bin/gather3d, venv not activated: rr.spawn's PATH lookup
    # found no `rerun`, the observer died and the run went on with no live view.
    from observer import main as observer_main
    from observer.web_viewer import viewer_binary

    assert observer_main.viewer_binary is viewer_binary  # the one lookup, shared with gather3d view
    path = viewer_binary()
    assert os.access(path, os.X_OK)
    version = subprocess.run([str(path), "--version"], capture_output=True, text=True, timeout=60, check=True)
    assert "rerun" in version.stdout.lower()


def test_replay_of_an_empty_event_log_is_an_error_not_a_pass(tmp_path: Path) -> None:
    assert gather3d("run", "--engine", "sim", "-n", "3", "--out", "r", "-q", cwd=tmp_path).returncode == 0
    (tmp_path / "r" / "events.msgpack").write_text("")
    refused(gather3d("replay", "r", cwd=tmp_path), says="r/events.msgpack holds no events")


def test_sweep_report_of_a_sweep_whose_every_run_failed_says_so(tmp_path: Path) -> None:
    # The columns execute_row writes for a row whose run raised (no summary metric at all).
    head = "key,engine,algorithm,n,f,crash,delta,truncation,scheduler,scenario,seed,time_limit_s,status,error"
    row = "sw-1,zenoh,gathering3d,3,0,random,0.1,rigid,async,ball,0,5.0,error,RuntimeError: no summary"
    (tmp_path / "results.csv").write_text(f"{head}\n{row}\n")
    refused(gather3d("sweep-report", "results.csv", cwd=tmp_path), says="every one of the 1 run(s) failed")


def test_config_json_is_the_whole_run_and_config_reruns_it_bit_for_bit(tmp_path: Path) -> None:
    # A midmove run that gathered at t 8.4 s "reran" on the zenoh engine (or on async) when config.json
    # did not hold the engine and the scheduler.
    args = ["run", "--engine", "sim", "--scheduler", "midmove", "-n", "6", "--seed", "3", "--run-id", "mm", "-q"]
    assert gather3d(*args, "--out", "a", cwd=tmp_path).returncode == 0
    config = json.loads((tmp_path / "a" / "config.json").read_text())
    assert (config["engine"], config["scheduler"], config["algorithm"]) == ("sim", "midmove", "gathering3d")
    again = gather3d("run", "--config", "a", "--run-id", "mm", "--out", "b", "-q", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "(midmove, simulated)" in again.stdout
    assert (tmp_path / "b" / "events.msgpack").read_bytes() == (tmp_path / "a" / "events.msgpack").read_bytes()
    # Run options beside --config are refused, all named; nothing is written.
    refused(gather3d("run", "--config", "a", "--robots", "50", "--seed", "99", "--out", "c", cwd=tmp_path),
            says="--config reruns a configuration as it is: --robots, --seed cannot change it")  # fmt: skip
    assert not (tmp_path / "c").exists()
    # --engine and --scheduler override, and say so.
    other = gather3d("run", "--config", "a", "--scheduler", "fsync", "--out", "d", "-q", cwd=tmp_path)
    assert other.returncode == 0, other.stderr
    assert "--scheduler fsync overrides the configuration's scheduler midmove" in other.stderr
    assert json.loads((tmp_path / "d" / "config.json").read_text())["scheduler"] == "fsync"
    # A config.json written before engine and scheduler were recorded reads as zenoh / async.
    old = {k: v for k, v in config.items() if k not in ("engine", "scheduler")}
    (tmp_path / "old.json").write_text(json.dumps(old))
    loaded = RunConfig.load(tmp_path / "old.json")
    assert (loaded.engine, loaded.scheduler) == ("zenoh", "async")


def test_the_per_host_commands_refuse_bad_options_in_one_line_before_connecting(tmp_path: Path) -> None:
    connect = ("--connect", "tcp/127.0.0.1:9")  # nothing listens there: these must fail before trying
    refused(gather3d("robots", "--ids", "4-2", "--run-id", "r", *connect, cwd=tmp_path), says="goes backwards")
    refused(gather3d("robots", "--claim", "0", "--run-id", "r", *connect, cwd=tmp_path), says="--claim must be")
    refused(gather3d("drive", "--run-id", "bad id!", "--out", "d", *connect, cwd=tmp_path), says="--run-id")
    refused(gather3d("drive", "--run-id", "r", "--out", "d", "--time-limit", "0", *connect, cwd=tmp_path),
            says="--time-limit must be > 0")  # fmt: skip
    refused(gather3d("observer", "--run-id", "x/y", "--out", "o", *connect, cwd=tmp_path), says="--run-id")
    refused(gather3d("world", "--out", "w", "--robots", "0", *connect, cwd=tmp_path), says="--robots must be >= 1")
    refused(gather3d("router", "--router-index", "1", "--listen", "tcp/127.0.0.1:0", cwd=tmp_path),
            says="--router-index needs --run-dir")  # fmt: skip
    refused(gather3d("run", "--zenoh-config", "x.json5", "--out", "r", cwd=tmp_path), says="only with --connect")
    assert not any((tmp_path / name).exists() for name in ("d", "o", "w", "r"))
