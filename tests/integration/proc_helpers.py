"""Helpers for tests that start real processes on loopback Zenoh (fixtures in ``conftest.py``).

- :class:`Router`: the embedded router's endpoint and session.
- :class:`Child`: a process started in its own group; :func:`stop_group` ends it.
- ``wait_token`` / ``wait_token_gone``: a liveliness wait with a timeout.
- ``ask``: one query with a timeout, the decoded reply.
- ``wait_for``: poll a condition until it holds or the timeout passes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gather3d import messages

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Router:
    """The embedded router: its endpoint (for children's ``--connect``) and its session."""

    endpoint: str
    session: zenoh.Session

    def client_args(self) -> list[str]:
        return ["--zenoh-mode", "client", "--connect", self.endpoint]


@dataclass
class Child:
    """A spawned process and the files its output goes to."""

    proc: subprocess.Popen[bytes]
    stdout: Path
    stderr: Path

    def output(self) -> str:
        return self.stdout.read_text(errors="replace") + self.stderr.read_text(errors="replace")

    def signal_group(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signum)


def start_child(argv: Sequence[str], *, out_dir: Path, name: str) -> Child:
    """``argv`` from the repository root in its own process group, stdout and stderr to ``out_dir/name.*``."""
    out, err = out_dir / f"{name}.out", out_dir / f"{name}.err"
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.Popen(list(argv), cwd=REPO, stdout=fo, stderr=fe, start_new_session=True)
    return Child(proc=proc, stdout=out, stderr=err)


def stop_group(child: Child) -> None:
    if child.proc.poll() is None:
        child.signal_group(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(timeout=5.0)
    child.signal_group(signal.SIGKILL)  # anything the child left in its group
    if child.proc.poll() is None:
        child.proc.wait(timeout=5.0)


def _wait_liveliness(session: zenoh.Session, key: str, *, present: bool, timeout_s: float) -> bool:
    seen = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        if (sample.kind != zenoh.SampleKind.DELETE) == present:
            seen.set()

    sub = session.liveliness().declare_subscriber(key, on_sample, history=True)
    try:
        if not present:
            # History only replays live tokens: if none is there now, it is already gone.
            replies = list(session.liveliness().get(key, timeout=1.0))
            if not any(r.ok is not None for r in replies):
                return True
        return seen.wait(timeout_s)
    finally:
        sub.undeclare()


def wait_token(session: zenoh.Session, key: str, *, timeout_s: float = 20.0, child: Child | None = None) -> None:
    """Wait until the liveliness token ``key`` exists; fail with the child's output if it does not."""
    if not _wait_liveliness(session, key, present=True, timeout_s=timeout_s):
        detail = child.output() if child is not None else ""
        pytest.fail(f"no liveliness token {key} within {timeout_s} s\n{detail}")


def wait_token_gone(session: zenoh.Session, key: str, *, timeout_s: float = 20.0) -> None:
    if not _wait_liveliness(session, key, present=False, timeout_s=timeout_s):
        pytest.fail(f"liveliness token {key} still there after {timeout_s} s")


def ask(session: zenoh.Session, key: str, payload: bytes, *, timeout_s: float = 10.0) -> tuple[bool, dict[str, Any]]:
    """One query: (reply was ok, decoded message). Fails the test when nothing answers."""
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            return True, messages.decode(reply.ok.payload.to_bytes())
        return False, messages.decode(reply.err.payload.to_bytes())
    pytest.fail(f"no reply to a query on {key}")


def wait_for(condition: Callable[[], Any], *, timeout_s: float = 20.0, what: str = "condition") -> Any:
    """Poll ``condition`` (every 20 ms) until it returns something truthy; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)
