"""A real ``gather3d sweep`` process, killed half-way (SIGKILL of its whole group), then resumed."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child, wait_for

pytestmark = pytest.mark.integration

SWEEP = """
name = "killed"
workers = 1
time_limit_s = 60
[grid]
n = [12]
truncation = ["min"]
scheduler = ["midmove", "async"]
scenario = ["ball"]
seeds = 6
"""


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def test_a_killed_sweep_resumes_without_redoing_finished_runs(spawn: Callable[..., Child], tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    out = tmp_path / "out"
    results = out / "results.jsonl"
    first = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out)], name="first")
    wait_for(lambda: len(_lines(results)) >= 3 or first.proc.poll() is not None, timeout_s=120.0, what="3 rows")
    os.killpg(first.proc.pid, signal.SIGKILL)  # the sweep and its pool worker, no clean-up at all
    first.proc.wait(timeout=10.0)
    before = _lines(results)
    finished = [json.loads(line)["key"] for line in before if line.endswith("}")]
    assert 3 <= len(finished) < 12, "the kill should land half-way"
    stamps = {k: (out / "runs" / k / "events.jsonl").stat().st_mtime_ns for k in finished}
    assert not (out / "results.parquet").exists()

    second = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out)], name="second")
    assert second.proc.wait(timeout=300.0) == 0, second.output()
    assert f"resuming: {len(finished)} of 12 runs already done" in second.stderr.read_text()
    rows = [json.loads(line) for line in _lines(results)]
    keys = [r["key"] for r in rows]
    assert len(keys) == len(set(keys)) == 12
    assert keys[: len(finished)] == finished  # kept, in order, not redone
    assert stamps == {k: (out / "runs" / k / "events.jsonl").stat().st_mtime_ns for k in finished}
    assert all(r["gathered"] for r in rows)
    assert (out / "results.parquet").exists()
