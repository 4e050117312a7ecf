"""A secured run whose processes are started by hand, as on several hosts: ``gather3d credentials`` + a router.

``gather3d credentials`` writes the run's credentials and robot specs,
``python -m transport.router --run-dir`` authenticates them and enforces the
run's access control, and the world and the robots are started with
``--credentials`` naming their own files; the test drives the run with the
orchestrator's credentials, as ``gather3d run`` does. It gathers; a session
without credentials cannot open; robot 1 cannot Look as robot 0.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child, ask, wait_for

from gather3d import messages
from gather3d.config import RunConfig
from gather3d.errors import TransportError
from gather3d.eventlog import events_path, read_events
from gather3d.keys import RunKeys
from orchestrator.cli import main as gather3d
from orchestrator.world_client import WorldClient
from transport.session import SessionSpec, free_loopback_endpoint, open_session

pytestmark = pytest.mark.integration

N = 3


def test_a_run_started_by_hand_behind_a_secured_router_gathers(
    tmp_path: Path, spawn: Callable[..., Child], capsys: pytest.CaptureFixture[str]
) -> None:
    config = RunConfig(
        run_id="byhand", seed=4, positions=((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, -1.0)), delta=0.5, speed=4.0
    )
    config.save(tmp_path / "given.json")
    run_dir = tmp_path / "run"
    assert gather3d(["credentials", "--config", str(tmp_path / "given.json"), "--out", str(run_dir)]) == 0
    assert "robot K:" in capsys.readouterr().out
    assert gather3d(["credentials", "--config", str(tmp_path / "given.json"), "--out", str(run_dir)]) == 2
    assert "already holds credentials" in capsys.readouterr().err

    endpoint = free_loopback_endpoint()
    router = spawn(["-m", "transport.router", "--listen", endpoint, "--run-dir", str(run_dir)], name="router")
    wait_for(lambda: "READY" in router.output() or router.proc.poll() is not None, what="the router")
    assert router.proc.poll() is None, router.output()
    secrets = run_dir / "secrets"
    client = ["--connect", endpoint]
    world = spawn(
        ["-m", "world", "--config", str(run_dir / "config.json"), "--out", str(run_dir), *client,
         "--credentials", str(secrets / "world.json")],
        name="world",
    )  # fmt: skip
    for k in range(N):
        spawn(
            ["-m", "robot_agent", "--spec", str(run_dir / "robots" / f"robot-{k}.json"), *client,
             "--credentials", str(secrets / f"robot-{k}.json")],
            name=f"robot-{k}",
        )  # fmt: skip

    with pytest.raises(TransportError):
        open_session(SessionSpec(mode="client", connect=(endpoint,)))
    keys = RunKeys(config.run_id)
    own = open_session(SessionSpec(mode="client", connect=(endpoint,), credentials=secrets / "orchestrator.json"))
    thief = open_session(SessionSpec(mode="client", connect=(endpoint,), credentials=secrets / "robot-1.json"))
    try:
        control = WorldClient(own, keys=keys, n_robots=N)
        try:
            never = threading.Event()
            assert control.wait_for(lambda: control.world_up and len(control.robots_up) == N, timeout_s=60.0,
                                    abort=never), world.output()  # fmt: skip
            control.start()
            # Robot 1's credentials reach robot 1's keys only: a Look as robot 0 gets no answer at all.
            replies = list(thief.get(keys.look(0), payload=messages.encode("look", robot_id=0, msg_id=1), timeout=2.0))
            assert replies == []
            ok, reply = ask(thief, keys.look(1), messages.encode("look", robot_id=1, msg_id=10**9))
            assert ok or reply["code"] == "moving"
            deadline = time.monotonic() + 60.0
            while not control.command("status")["gathered"]:
                assert time.monotonic() < deadline, "the run did not gather in 60 s"
                never.wait(0.1)
            control.command("stop", reason="gathered")
        finally:
            control.close()
    finally:
        thief.close()
        own.close()
    assert world.proc.wait(timeout=20.0) == 0, world.output()
    events = list(read_events(events_path(run_dir)))
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["reason"] == "gathered"
    assert any(e["kind"] == "gathered" for e in events)
    assert json.loads((run_dir / "robots" / "robot-2.json").read_text())["rng_seed"] == [4, 2]
