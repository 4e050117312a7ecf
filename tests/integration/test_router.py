"""The standalone router of deploy/: clients reach each other through it, and it stops cleanly."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from transport.session import SessionSpec, free_loopback_endpoint, open_session

REPO = Path(__file__).resolve().parents[2]


def _wait_ready(proc: subprocess.Popen[str], *, timeout_s: float) -> str:
    """The READY line of a child, or fail after ``timeout_s``."""
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sel.select(timeout=deadline - time.monotonic()):
            line = proc.stdout.readline()
            if line.startswith("READY"):
                return line
            if not line:
                break
    raise AssertionError(f"router not ready within {timeout_s} s (exit code {proc.poll()})")


@pytest.fixture
def router_process(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], str]]:
    endpoint = free_loopback_endpoint()
    # The deploy config with its listen endpoint moved to loopback for the test.
    text = (REPO / "deploy" / "router.json5").read_text()
    conf = tmp_path / "router.json5"
    conf.write_text(text.replace('"tcp/0.0.0.0:7447"', json.dumps(endpoint)))
    proc = subprocess.Popen(
        [sys.executable, "-m", "transport.router", "--zenoh-config", str(conf)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        cwd=REPO,
    )
    try:
        _wait_ready(proc, timeout_s=20.0)
        yield proc, endpoint
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()


@pytest.mark.integration
def test_clients_query_each_other_through_the_router(router_process: tuple[subprocess.Popen[str], str]) -> None:
    proc, endpoint = router_process
    server = open_session(SessionSpec(connect=(endpoint,)))
    client = open_session(SessionSpec(connect=(endpoint,)))
    try:
        queryable = server.declare_queryable("gather3d/test/echo", lambda q: q.reply(q.key_expr, b"pong"))
        replies: list[bytes] = []
        deadline = time.monotonic() + 10.0
        # The queryable's declaration travels through the router: retry until it is routed.
        while not replies and time.monotonic() < deadline:
            replies = [r.ok.payload.to_bytes() for r in client.get("gather3d/test/echo", timeout=1.0) if r.ok]
        assert replies == [b"pong"]
        queryable.undeclare()
    finally:
        client.close()
        server.close()
    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=10) == 0


@pytest.mark.integration
def test_router_without_listen_or_config_is_refused() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "transport.router"], capture_output=True, text=True, cwd=REPO, timeout=60
    )
    assert out.returncode == 2
    assert "give --listen" in out.stderr
    assert "Traceback" not in out.stderr
