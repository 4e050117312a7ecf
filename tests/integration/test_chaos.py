"""``gather3d run --chaos``: real signals to a zenoh run's processes, and the checks made after it."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child
from run_helpers import processes_mentioning

from gather3d.eventlog import events_path, read_events
from orchestrator.chaos import verify
from orchestrator.sweep_grid import load_sweep


def test_a_run_survives_a_killed_robot_a_stopped_one_and_a_killed_observer(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    plan = "kill-robot,stop-robot:0.3,kill-observer"
    child = spawn(["-m", "orchestrator", "run", "--robots", "8", "--seed", "5", "--out", str(out), "--quiet",
                   "--chaos", plan], name="chaos")  # fmt: skip
    assert child.proc.wait(timeout=120) == 0, child.output()
    summary = json.loads((out / "summary.json").read_text())
    chaos = summary["chaos"]
    assert chaos["plan"] == plan
    assert chaos["ok"], chaos["checks"]
    applied = {f["kind"]: f for f in chaos["faults"] if f["applied"]}
    assert set(applied) == {"kill-robot", "stop-robot", "kill-observer"}, chaos["faults"]
    assert applied["stop-robot"]["resumed_s"] >= applied["stop-robot"]["applied_s"] + 0.3 - 0.05
    crashed = {e["robot_id"] for e in read_events(events_path(out)) if e["kind"] == "crash"}
    assert crashed == {applied["kill-robot"]["robot_id"]}  # the stopped robot was slow, not crashed
    assert summary["gathered"]
    assert summary["alive"] == 7
    assert (out / "recording.rrd").stat().st_size > 0  # rebuilt from the log after the observer's death
    assert "chaos: 3 of 3 fault(s) applied; every check held" in child.output()
    assert processes_mentioning(str(out)) == []


def test_a_chaos_plan_is_refused_in_one_line_before_anything_runs(spawn: Callable[..., Child], tmp_path: Path) -> None:
    out = tmp_path / "bad"
    for args, message in (
        (["--chaos", "kill-everything"], "not KIND"),
        (["--chaos", "kill-robot", "--engine", "sim"], "need the zenoh engine"),
    ):
        child = spawn(["-m", "orchestrator", "run", "--robots", "3", "--out", str(out), *args], name="bad")
        assert child.proc.wait(timeout=30) == 2
        text = child.output()
        assert message in text, text
        assert "Traceback" not in text, text
        assert not out.exists()


def test_the_checks_fail_when_the_run_does_not_show_what_was_done(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    done = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run", "--engine", "sim", "--robots", "4", "--seed", "2",
         "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    fine = verify(out, [], summary=summary, pids=[], unreachable_s=10.0, planned_crashes=set())
    assert fine["ok"], fine
    record = [
        {"kind": "kill-robot", "robot_id": 1, "applied": True},
        {"kind": "kill-world", "robot_id": None, "applied": True},
        {"kind": "stop-robot", "robot_id": 2, "stop_s": 20.0, "applied": True},
    ]
    sleeper = subprocess.Popen(["sleep", "30"], start_new_session=True)
    try:
        got = verify(out, record, summary=summary, pids=[sleeper.pid], unreachable_s=10.0, planned_crashes=set())
    finally:
        sleeper.kill()
        sleeper.wait()
    assert not got["ok"]
    checks = got["checks"]
    assert checks["log_contiguous"]["ok"]
    assert not checks["crashes"]["ok"]
    assert "not crashed: [1, 2]" in checks["crashes"]["detail"]
    assert not checks["world_restarts"]["ok"]
    assert not checks["no_orphans"]["ok"]
    assert str(sleeper.pid) in checks["no_orphans"]["detail"]
    lying = {**summary, "alive": summary["alive"] - 1}
    assert not verify(out, [], summary=lying, pids=[], unreachable_s=10.0, planned_crashes=set())["checks"]["summary"][
        "ok"
    ]


def test_the_chaos_campaign_is_built_in() -> None:
    spec = load_sweep("chaos")
    assert spec.expect == "gathered"
    assert spec.runs
    assert all(p.engine == "zenoh" for p in spec.runs)
    assert {p.chaos for p in spec.runs} >= {"kill-robot*2", "kill-observer", "kill-world"}


@pytest.mark.parametrize("engine", ["sim", "zenoh"])
def test_a_grid_with_chaos_drops_what_cannot_run(engine: str) -> None:
    from orchestrator.sweep_grid import parse_sweep

    spec = parse_sweep({"grid": {"engine": [engine], "n": [2, 5], "chaos": ["", "kill-robot*3"]}})
    got = sorted((p.n, p.chaos) for p in spec.runs)
    if engine == "sim":
        assert got == [(2, ""), (5, "")]
        assert spec.dropped == 2
    else:
        assert got == [(2, ""), (5, ""), (5, "kill-robot*3")]
        assert spec.dropped == 1
