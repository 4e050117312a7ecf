"""The schedule a real zenoh run followed, exported from its log and replayed on the sim engine, reaches the
same positions (within the tolerance model)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from proc_helpers import Child

from gather3d.config import SUMMARY_FILE
from gather3d.eventlog import events_path, read_events
from gather3d.geometry import snapshot_scale
from gather3d.tolerance import REL_TOL

pytestmark = pytest.mark.integration


def _move_ends(run_dir: Path) -> list[tuple[int, list[float]]]:
    return [(e["robot_id"], e["pos"]) for e in read_events(events_path(run_dir)) if e["kind"] == "move_end"]


def test_a_zenoh_runs_schedule_replays_on_the_sim_engine(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = tmp_path / "zenoh"
    child = spawn(["-m", "orchestrator", "run", "--robots", "5", "--scenario", "two-top", "--truncation", "random",
                   "--crash", "4@0.3", "--seed", "3", "--time-limit", "40", "--out", str(run), "--quiet",
                   "--no-observer"], name="run")  # fmt: skip
    assert child.proc.wait(timeout=120.0) == 0, child.output()
    exported = spawn(["-m", "orchestrator", "script", "export", str(run)], name="export")
    assert exported.proc.wait(timeout=60.0) == 0, exported.output()
    schedule = json.loads((run / "schedule.json").read_text())["step"]
    assert sum("move" in s for s in schedule) >= 10
    again = tmp_path / "sim"
    replay = spawn(["-m", "orchestrator", "script", "replay", str(run / "schedule.json"), "--config", str(run),
                    "--out", str(again)], name="replay")  # fmt: skip
    assert replay.proc.wait(timeout=120.0) == 0, replay.output()
    assert "final positions agree" in replay.output()
    # Every move ends where it ended on real processes, robot by robot, in the same order.
    theirs, ours = _move_ends(run), _move_ends(again)
    assert [r for r, _ in ours] == [r for r, _ in theirs]
    start = json.loads((run / "config.json").read_text())["positions"]
    eps = REL_TOL * snapshot_scale(np.array(start, dtype=np.float64))
    gaps = [float(np.linalg.norm(np.subtract(a, b))) for (_, a), (_, b) in zip(theirs, ours, strict=True)]
    assert max(gaps) <= eps
    summary = json.loads((again / SUMMARY_FILE).read_text())
    assert summary["script"]["largest_distance"] <= eps
    assert [r["crashed"] for r in summary["robots"]] == [False, False, False, False, True]
