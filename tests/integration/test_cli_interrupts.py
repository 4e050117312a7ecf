"""Ctrl-C on long ``gather3d`` commands, and a failed observer: exit status and what was done stays readable.

Real ``python -m orchestrator`` processes (the console script's main) in their own
process group; SIGINT goes to the whole group, as a terminal's Ctrl-C does.
Readiness is a line of output or a file, never a fixed sleep.
"""

from __future__ import annotations

import csv
import json
import signal
from collections.abc import Callable
from pathlib import Path

from proc_helpers import Child, wait_for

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
    sweep.write_text("workers = 1\ntime_limit_s = 20.0\n[grid]\nn = [80]\nseeds = 20\n")
    out = tmp_path / "out"
    child = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out), "--quiet"], name="sweep")
    wait_for(lambda: read_rows(out / "results.jsonl"), timeout_s=120.0, what="a first finished row")
    child.signal_group(signal.SIGINT)
    assert child.proc.wait(timeout=60.0) == 130, child.output()
    assert "Traceback" not in child.output()
    rows = read_rows(out / "results.jsonl")
    assert 1 <= len(rows) < 20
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
