"""The observer process on real Zenoh: a live recording equals one rebuilt from the event log.

The test plays the world and the robots: it publishes a real event log (made
by the world's pure model and the robots' own Compute step, see
tests/observer_sim.py) on ``keys.world_events`` and each decision's telemetry
on ``keys.telemetry(k)``, in the order the processes send them.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from observer_sim import SimRun, frame_events, labelled_rows, make_config, rrd_entities, rrd_rows, simulate

from gather3d import messages
from gather3d.config import CrashSpec
from gather3d.keys import RunKeys
from observer.rebuild import rebuild_recording
from transport.session import free_loopback_endpoint, open_session, router_spec

REPO = Path(__file__).resolve().parents[2]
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


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> SimRun:
    config = make_config(
        scenario="cocircular-top",
        n=10,
        seed=21,
        truncation="random",
        crashes=(CrashSpec(robot_id=3, at_s=0.1),),
        run_id="obs-live",
    )
    return simulate(tmp_path_factory.mktemp("sim"), config)


@pytest.fixture
def swarm(run: SimRun) -> Iterator[Swarm]:
    s = Swarm(run)
    try:
        yield s
    finally:
        s.close()


def _start_observer(swarm: Swarm, out: Path) -> subprocess.Popen[bytes]:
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
    ]
    # The child holds its own copy of the descriptor: the file can be closed at once.
    with (out.parent / "observer.err").open("wb") as err:
        return subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL, stderr=err)


@pytest.fixture
def observer_dir(tmp_path: Path) -> Path:
    out = tmp_path / "live"
    out.mkdir()
    return out


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def _wait_ready(swarm: Swarm, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not swarm.observer_up.wait(0.1):
        assert proc.poll() is None, f"observer exited with {proc.returncode}"
        assert time.monotonic() < deadline, "observer token not seen in time"


@pytest.mark.integration
def test_live_recording_equals_the_rebuilt_one(swarm: Swarm, observer_dir: Path, tmp_path: Path) -> None:
    proc = _start_observer(swarm, observer_dir)
    try:
        _wait_ready(swarm, proc)
        swarm.play()
        # The run_end event ends the observer by itself.
        assert proc.wait(timeout=60) == 0
    finally:
        _stop(proc)
    live = observer_dir / "recording.rrd"
    stats = json.loads((observer_dir / "observer.json").read_text())
    events = swarm.run.events
    n_decisions = sum(e["kind"] == "decision" for e in events)
    assert stats["dropped"] == 0
    assert stats["events"] == len(events)
    assert stats["seq_gaps"] == 0
    assert stats["ended"] == "gathered"
    assert stats["decisions_from_telemetry"] == n_decisions
    assert stats["decisions_recomputed"] == 0

    rebuilt = tmp_path / "rebuilt.rrd"
    rebuild_recording(swarm.run.run_dir, out=rebuilt)
    assert rrd_entities(live) == rrd_entities(rebuilt)
    live_rows = rrd_rows(live, "/world/robots", "Points3D:positions")
    assert [s for s, _ in live_rows] == [e["seq"] for e in frame_events(events)]
    rebuilt_rows = rrd_rows(rebuilt, "/world/robots", "Points3D:positions")
    np.testing.assert_array_equal(np.array(live_rows[-1][1]), np.array(rebuilt_rows[-1][1]))
    # Decision geometry from telemetry equals the recomputed one, within float32
    # (as sets: the robots list tied and top positions in their own frame's order).
    for entity, archetype in (("/world/decision/points", "Points3D"), ("/world/decision/lines", "LineStrips3D")):
        a, b = labelled_rows(live, entity, archetype), labelled_rows(rebuilt, entity, archetype)
        assert [s for s, _ in a] == [s for s, _ in b], entity
        for (seq, pa), (_, pb) in zip(a, b, strict=True):
            assert pa.keys() == pb.keys(), (entity, seq)
            for label in pa:
                va = sorted(np.array(x, dtype=float).ravel().round(4).tolist() for x in pa[label])
                vb = sorted(np.array(x, dtype=float).ravel().round(4).tolist() for x in pb[label])
                np.testing.assert_allclose(va, vb, atol=2e-4, err_msg=f"{entity} {label} at seq {seq}")


def _frames_on_disk(path: Path) -> int:
    """Rows of /world/robots in a recording that may still lack its footer."""
    from rerun.chunk import RrdReader
    from rerun.error_utils import RerunWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerunWarning)  # "no footer": expected while it is written
        chunks = RrdReader(path).stream().filter(content="/world/robots", is_static=False).to_chunks()
        return sum(c.num_rows for c in chunks)


@pytest.mark.integration
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_frames_reach_the_file_as_they_come_and_a_signal_keeps_them(
    swarm: Swarm, observer_dir: Path, signum: int
) -> None:
    events = swarm.run.events
    half = events[len(events) // 2]["seq"]
    expected = len([e for e in frame_events(events) if e["seq"] <= half])
    path = observer_dir / "recording.rrd"
    proc = _start_observer(swarm, observer_dir)
    try:
        _wait_ready(swarm, proc)
        swarm.play(upto=half)
        deadline = time.monotonic() + 30.0
        frames = 0
        while frames < expected and time.monotonic() < deadline:
            frames = _frames_on_disk(path)
            if frames < expected:
                time.sleep(0.05)  # polling the file, with a deadline
        assert frames == expected
        proc.send_signal(signum)
        code = proc.wait(timeout=30)
    finally:
        _stop(proc)
    assert _frames_on_disk(path) == expected
    if signum == signal.SIGTERM:
        # A clean stop: the footer and the observer's figures are written.
        assert code == 0
        assert "/world/robots" in rrd_entities(path)
        stats = json.loads((observer_dir / "observer.json").read_text())
        assert stats["ended"] is None
        assert stats["events"] == half + 1
    else:
        assert code == -signal.SIGKILL


@pytest.mark.integration
def test_the_observer_stops_when_the_world_is_gone(swarm: Swarm, observer_dir: Path) -> None:
    events = swarm.run.events
    half = events[len(events) // 2]["seq"]
    proc = _start_observer(swarm, observer_dir)
    try:
        _wait_ready(swarm, proc)
        swarm.play(upto=half)
        swarm.world_gone()
        assert proc.wait(timeout=30) == 0
    finally:
        _stop(proc)
    stats = json.loads((observer_dir / "observer.json").read_text())
    assert stats["ended"] is None
    assert stats["events"] == half + 1
    assert "/world/robots" in rrd_entities(observer_dir / "recording.rrd")
