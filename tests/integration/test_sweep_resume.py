"""A real ``gather3d sweep`` process, killed half-way (SIGKILL of its whole group), then resumed."""

from __future__ import annotations

import contextlib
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


def _group_members(pgid: int) -> dict[int, str]:
    """Live processes of the process group ``pgid``: pid -> command line."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if os.getpgid(int(entry.name)) != pgid:
                continue
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
            if state != "Z":
                found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ProcessLookupError):
            continue
    return found


def _kill_sweep_but_not_its_resource_tracker(pgid: int) -> None:
    """SIGKILL the sweep and its pool worker: no clean-up at all.

    Multiprocessing's resource tracker (same group) is spared: once the others are
    gone it unlinks the pool's semaphores, which a SIGKILL of the whole group would
    leave in /dev/shm for good.
    """
    tracker = "multiprocessing.resource_tracker"
    for pid, cmdline in _group_members(pgid).items():
        if tracker not in cmdline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    wait_for(lambda: not _group_members(pgid) or None, timeout_s=20.0, what="the resource tracker to clean up")


def test_a_killed_sweep_resumes_without_redoing_finished_runs(spawn: Callable[..., Child], tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    out = tmp_path / "out"
    results = out / "results.jsonl"
    first = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out)], name="first")
    wait_for(lambda: len(_lines(results)) >= 3 or first.proc.poll() is not None, timeout_s=120.0, what="3 rows")
    _kill_sweep_but_not_its_resource_tracker(first.proc.pid)
    first.proc.wait(timeout=10.0)
    before = _lines(results)
    finished = [json.loads(line)["key"] for line in before if line.endswith("}")]
    assert 3 <= len(finished) < 12, "the kill should land half-way"
    stamps = {k: (out / "runs" / k / "events.msgpack").stat().st_mtime_ns for k in finished}
    assert not (out / "results.parquet").exists()

    second = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out)], name="second")
    assert second.proc.wait(timeout=300.0) == 0, second.output()
    assert f"resuming: {len(finished)} of 12 runs already done" in second.stderr.read_text()
    rows = [json.loads(line) for line in _lines(results)]
    keys = [r["key"] for r in rows]
    assert len(keys) == len(set(keys)) == 12
    assert keys[: len(finished)] == finished  # kept, in order, not redone
    assert stamps == {k: (out / "runs" / k / "events.msgpack").stat().st_mtime_ns for k in finished}
    assert all(r["gathered"] for r in rows)
    assert (out / "results.parquet").exists()
