"""Ctrl-C on long ``gather3d`` commands, and a failed observer: exit status and what was done stays readable.

Real ``python -m orchestrator`` processes (the console script's main) in their own
process group; SIGINT goes to the whole group, as a terminal's Ctrl-C does.
Readiness is a line of output or a file, never a fixed sleep.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from proc_helpers import Child, wait_for
from untrusted_inputs import robot_rows

from gather3d.eventlog import EVENTS_FILE, read_events
from orchestrator.sweep_cmd import read_rows


def test_ctrl_c_during_a_sim_run_writes_its_summary_and_says_where(spawn: Callable[..., Child], tmp_path: Path) -> None:
    out = tmp_path / "run"
    # 1000 robots: several seconds of simulation, so Ctrl-C lands mid-run.
    child = spawn(["-m", "orchestrator", "run", "--engine", "sim", "-n", "1000", "--out", str(out)], name="sim")
    wait_for(lambda: "sim t " in child.stderr.read_text(), timeout_s=60.0, what="the first progress line")
    child.signal_group(signal.SIGINT)
    assert child.proc.wait(timeout=60.0) == 130, child.output()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["gathered"] is False
    assert f"not gathered (interrupted); results in {out}" in child.stdout.read_text()
    assert "Traceback" not in child.output()


def test_ctrl_c_during_a_sweep_keeps_the_finished_rows_in_every_table(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    sweep = tmp_path / "s.toml"
    # 200 runs of a fraction of a second: far more than can finish between the first row and the signal.
    sweep.write_text("workers = 1\ntime_limit_s = 20.0\n[grid]\nn = [80]\nseeds = 200\n")
    out = tmp_path / "out"
    child = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out), "--quiet"], name="sweep")
    wait_for(lambda: read_rows(out / "results.jsonl"), timeout_s=120.0, what="a first finished row")
    child.signal_group(signal.SIGINT)
    assert child.proc.wait(timeout=60.0) == 130, child.output()
    assert "Traceback" not in child.output()
    rows = read_rows(out / "results.jsonl")
    assert 1 <= len(rows) < 200
    with (out / "results.csv").open(newline="") as f:
        assert [r["key"] for r in csv.DictReader(f)] == [r["key"] for r in rows]


def test_a_run_whose_observer_failed_says_how_to_get_the_recording(spawn: Callable[..., Child], tmp_path: Path) -> None:
    out = tmp_path / "run"
    (out / "recording.rrd").mkdir(parents=True)  # the observer cannot create its file: it exits with an error
    child = spawn(["-m", "orchestrator", "run", "-n", "3", "--quiet", "--out", str(out)], name="run")
    assert child.proc.wait(timeout=120.0) == 0, child.output()
    err = child.stderr.read_text()
    assert f"the observer failed (see {out}/logs/observer.log)" in err
    assert f"gather3d record {out} rebuilds it" in err


def test_an_observer_killed_by_a_signal_is_a_warning_and_its_recording_is_rebuilt(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = ["-m", "orchestrator", "run", "-n", "3", "--quiet", "--until", "time-limit", "--time-limit", "6",
            "--out", str(out)]  # fmt: skip
    child = spawn(args, name="run")
    events = out / EVENTS_FILE
    wait_for(lambda: events.exists() and any(e["kind"] == "run_start" for e in read_events(events)),
             timeout_s=120.0, what="the run's start")  # fmt: skip
    observer = json.loads((out / "processes.json").read_text())["observer"]
    os.kill(observer, signal.SIGKILL)
    assert child.proc.wait(timeout=120.0) == 0, child.output()
    err = child.stderr.read_text()
    assert "the observer was killed by signal 9" in err
    assert f"gather3d run: rebuilt {out}/recording.rrd from" in err
    assert "Traceback" not in child.output()
    # The recording is the whole run's: what `gather3d record` makes of the log.
    again = tmp_path / "again.rrd"
    rebuilt = subprocess.run([sys.executable, "-m", "orchestrator", "record", str(out), "--out", str(again)],
                             capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert rebuilt.returncode == 0, rebuilt.stderr
    rows = robot_rows(out / "recording.rrd")
    assert rows
    assert rows == robot_rows(again)


def test_a_run_whose_robots_all_crashed_ends_at_once_with_its_own_reason(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # Every robot crashes early: the run used to idle to its 60 s time limit.
    out = tmp_path / "run"
    child = spawn(["-m", "orchestrator", "run", "-n", "3", "--crash", "random:3", "--quiet", "--no-observer",
                   "--out", str(out)], name="run")  # fmt: skip
    assert child.proc.wait(timeout=120.0) == 1, child.output()  # not gathered
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "no_live_robot"
    assert summary["orchestrator"]["stop_reason"] == "no_live_robot"
    assert summary["crashed"] == 3
    assert summary["gathered_t_s"] is None
    assert summary["run_t_s"] < summary["crashes"][-1]["t_s"] + 30.0
    assert "not gathered (no_live_robot)" in child.stdout.read_text()


def test_ctrl_c_while_the_command_is_still_importing_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    # -X importtime reports each import as it completes: once orchestrator.entry is in, its handler is
    # set and the heavy imports (numpy, zenoh, the rule) are under way.
    with subprocess.Popen(
        [sys.executable, "-X", "importtime", "-m", "orchestrator", "run", "--engine", "sim", "-n", "3",
         "--out", str(tmp_path / "r")],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    ) as proc:  # fmt: skip
        try:
            assert proc.stderr is not None
            seen = []
            for line in proc.stderr:
                seen.append(line)
                if line.rstrip().endswith("orchestrator.entry"):
                    break
            proc.send_signal(signal.SIGINT)
            rest = proc.stderr.read()
            assert proc.wait(timeout=60) == 130
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = "".join(seen) + rest
    assert "Traceback" not in text
    assert "gather3d: interrupted" in text
    assert not (tmp_path / "r").exists()


def test_ctrl_c_while_the_robots_are_still_starting_ends_them_without_waiting_for_them(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # Robots still importing cannot hear the world's stop: they are SIGTERMed after a short grace,
    # not waited for as robots of a started run are (that took ~9 s at 50 robots).
    out = tmp_path / "run"
    child = spawn(["-m", "orchestrator", "run", "-n", "30", "--no-observer", "--out", str(out)], name="run")
    wait_for(lambda: (out / "processes.json").exists(), timeout_s=60.0, what="the robots' processes")
    pids = json.loads((out / "processes.json").read_text())
    os.killpg(child.proc.pid, signal.SIGINT)
    assert child.proc.wait(timeout=60.0) == 130, child.output()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["orchestrator"]["interrupted"] is True
    procs = summary["orchestrator"]["processes"]
    assert procs["killed"] == 0, procs
    for name, pid in pids.items():
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text(), name
    assert "Traceback" not in child.output()
