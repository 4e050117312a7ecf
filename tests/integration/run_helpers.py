"""Helpers for the ``gather3d run`` integration tests: run the real CLI, read its results.

The CLI runs as a child process (``python -m orchestrator run ...``) through
the ``spawn`` fixture, so a failing test still leaves no process behind.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import pytest
from proc_helpers import Child, wait_for

from gather3d.config import RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events

# Fast runs: a short crossing time keeps every case to a few seconds.
FAST = ["--quiet", "--no-observer"]


@dataclass
class Run:
    child: Child
    out: Path

    def wait(self, timeout_s: float = 90.0) -> int:
        try:
            return self.child.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"gather3d run did not finish in {timeout_s} s\n{self.child.output()}")

    @property
    def config(self) -> RunConfig:
        return RunConfig.load(self.out / "config.json")

    def summary(self) -> dict[str, Any]:
        return json.loads((self.out / "summary.json").read_text())  # type: ignore[no-any-return]

    def events(self) -> list[dict[str, Any]]:
        path = self.out / EVENTS_FILE
        return list(read_events(path)) if path.exists() else []

    def kinds(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events() if e["kind"] == kind]

    def pids(self) -> dict[str, int]:
        return json.loads((self.out / "processes.json").read_text())  # type: ignore[no-any-return]

    def wait_started(self, timeout_s: float = 60.0) -> None:
        wait_for(lambda: self.kinds("run_start") or self.child.proc.poll() is not None, timeout_s=timeout_s,
                 what="run_start")  # fmt: skip
        if not self.kinds("run_start"):
            pytest.fail(f"the run ended before it started\n{self.child.output()}")


def start_run(spawn: Callable[..., Child], tmp_path: Path, args: Sequence[str], *, name: str = "run") -> Run:
    out = tmp_path / name
    child = spawn(["-m", "orchestrator", "run", "--out", str(out), *FAST, *args], name=name)
    return Run(child=child, out=out)


def processes_mentioning(text: str) -> list[int]:
    """PIDs of live processes whose command line mentions ``text`` (zombies excluded)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


def assert_nothing_left(run: Run) -> None:
    """No process of the run is alive: neither a recorded pid nor anything naming the run directory."""
    for name, pid in run.pids().items():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        assert state == "Z", f"{name} (pid {pid}) is still running"
    assert processes_mentioning(str(run.out)) == []


def assert_all_live_gathered(run: Run) -> dict[str, Any]:
    """The run exited 0 and its summary says every live robot is at one point; returns the summary."""
    code = run.wait()
    s = run.summary()
    assert code == 0, f"exit {code}\n{run.child.output()}\n{json.dumps(s.get('orchestrator'))}"
    assert s["gathered"] is True
    point = s["gathering_point"]
    for r in s["robots"]:
        if r["alive"]:
            assert r["pos"] == pytest.approx(point, abs=1e-6)
    assert s["invariant_violations"] == 0, s["invariant_violation_list"]
    assert s["end_reason"] == "gathered"
    assert_nothing_left(run)
    assert_clean_exits(run)
    return s


def assert_clean_exits(run: Run) -> None:
    """Every child left by itself when asked (no SIGTERM or SIGKILL needed) and none logged a traceback."""
    procs = run.summary()["orchestrator"]["processes"]
    assert (procs["terminated"], procs["killed"]) == (0, 0), procs
    for log in sorted((run.out / "logs").glob("*.log")):
        text = log.read_text(errors="replace")
        assert "Traceback" not in text, f"{log.name}:\n{text[-2000:]}"


def assert_log_whole(path: Path) -> list[dict[str, Any]]:
    """The log at ``path`` ends on a whole record (no torn tail: its writer closed it) and reads to its
    end; returns its events."""
    data = path.read_bytes()
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    values = list(unpacker)
    assert unpacker.tell() == len(data), f"{path}: {len(data) - unpacker.tell()} bytes of a torn last record"
    assert values, f"{path} is empty"
    return list(read_events(path))
