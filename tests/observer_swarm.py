"""A fake world and fake robots on real Zenoh, to drive a real observer process.

:class:`Swarm` opens a router-mode session (the children connect to it),
declares the world's liveliness token, and publishes a real event log (see
``sim_fixtures.py``) on ``keys.world_events`` and each decision's telemetry on
``keys.telemetry(k)``, in the order the world and the robots send them.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh
from sim_fixtures import SimRun

from gather3d import messages
from gather3d.keys import RunKeys
from transport.session import free_loopback_endpoint, open_session, router_spec

REPO = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 60.0


class Swarm:
    """The test's router session, playing the world (events, token) and the robots (telemetry)."""

    def __init__(self, run: SimRun) -> None:
        self.run = run
        self.keys = RunKeys(run.config.run_id)
        self.endpoint = free_loopback_endpoint()
        self.session = open_session(router_spec([self.endpoint]))
        self.observer_up = threading.Event()
        self._sub = self.session.liveliness().declare_subscriber(self.keys.observer_alive, self._on_token, history=True)
        self._world_token = self.session.liveliness().declare_token(self.keys.world_alive)
        block = zenoh.CongestionControl.BLOCK
        self._events = self.session.declare_publisher(self.keys.world_events, congestion_control=block)
        self._telemetry = {
            k: self.session.declare_publisher(self.keys.telemetry(k), congestion_control=block)
            for k in range(run.config.n_robots)
        }

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.observer_up.set()

    def play(self, *, upto: int | None = None) -> None:
        """Publish the events (up to seq ``upto``), each decision's telemetry after its move_start."""
        telemetry = {(m["robot_id"], m["msg_id"]): m for m in self.run.telemetry}
        for e in self.run.events:
            if upto is not None and e["seq"] > upto:
                return
            self._events.put(messages.encode("event", event=e))
            if e["kind"] == "move_start":
                m = telemetry.get((e["robot_id"], e["msg_id"]))
                if m is not None:
                    self._telemetry[m["robot_id"]].put(messages.encode("decision", **m))

    def world_gone(self) -> None:
        """The world process ends: its liveliness token goes away."""
        self._world_token.undeclare()
        self._world_token = None

    def close(self) -> None:
        for entity in (self._sub, self._world_token, self._events, *self._telemetry.values()):
            if entity is not None:
                entity.undeclare()
        self.session.close()


def start_observer(swarm: Swarm, out: Path, *extra: str) -> subprocess.Popen[bytes]:
    cmd = [
        sys.executable,
        "-m",
        "observer",
        "--config",
        str(swarm.run.run_dir / "config.json"),
        "--out",
        str(out),
        "--connect",
        swarm.endpoint,
        *extra,
    ]
    # The child holds its own copy of the descriptor: the file can be closed at once.
    with (out.parent / "observer.err").open("wb") as err:
        return subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL, stderr=err)


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def wait_ready(swarm: Swarm, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not swarm.observer_up.wait(0.1):
        assert proc.poll() is None, f"observer exited with {proc.returncode}"
        assert time.monotonic() < deadline, "observer token not seen in time"
