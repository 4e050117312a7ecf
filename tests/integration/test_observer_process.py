"""The observer process on real Zenoh: a live recording equals one rebuilt from the event log.

The test plays the world and the robots (tests/observer_swarm.py): it
publishes a real event log (made by the sim engine: the world's own core and
the robots' own loop, see tests/sim_fixtures.py) on ``keys.world_events`` and each
decision's telemetry on ``keys.telemetry(k)``, in the order the processes send
them.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from observer_swarm import Swarm, start_observer, stop, wait_ready
from sim_fixtures import SimRun, frame_events, labelled_rows, make_config, rrd_entities, rrd_rows, simulate

from gather3d.config import CrashSpec
from observer.rebuild import rebuild_recording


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


@pytest.fixture
def observer_dir(tmp_path: Path) -> Path:
    out = tmp_path / "live"
    out.mkdir()
    return out


def _wait_end(proc: subprocess.Popen[bytes], observer_dir: Path, *, timeout_s: float = 60.0) -> int:
    """The observer's exit status once it ends by itself; if it does not, stop it with SIGTERM
    (which writes observer.json) and fail with its figures: did run_end arrive at all?"""
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=30)
        stats = observer_dir / "observer.json"
        figures = stats.read_text() if stats.exists() else "no observer.json"
        pytest.fail(f"the observer did not end within {timeout_s} s; after SIGTERM: {figures}")


@pytest.mark.integration
def test_live_recording_equals_the_rebuilt_one(swarm: Swarm, observer_dir: Path, tmp_path: Path) -> None:
    proc = start_observer(swarm, observer_dir)
    try:
        wait_ready(swarm, proc)
        swarm.play()
        # The run_end event ends the observer by itself.
        assert _wait_end(proc, observer_dir) == 0
    finally:
        stop(proc)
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
    """Rows of /world/robots holding positions (frames; a small swarm's labels are also rewritten
    alone, when a decision is shown) in a recording that may still lack its footer."""
    from rerun.chunk import RrdReader
    from rerun.error_utils import RerunWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerunWarning)  # "no footer": expected while it is written
        chunks = RrdReader(path).stream().filter(content="/world/robots", is_static=False).to_chunks()
        batches = [c.to_record_batch() for c in chunks]
        column = "Points3D:positions"
        return sum(b.num_rows - b.column(column).null_count for b in batches if column in b.schema.names)


@pytest.mark.integration
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_frames_reach_the_file_as_they_come_and_a_signal_keeps_them(
    swarm: Swarm, observer_dir: Path, signum: int
) -> None:
    events = swarm.run.events
    half = events[len(events) // 2]["seq"]
    expected = len([e for e in frame_events(events) if e["seq"] <= half])
    path = observer_dir / "recording.rrd"
    proc = start_observer(swarm, observer_dir)
    try:
        wait_ready(swarm, proc)
        swarm.play(upto=half)
        deadline = time.monotonic() + 30.0
        frames = 0
        while frames < expected and time.monotonic() < deadline:
            try:
                frames = _frames_on_disk(path)
            except RuntimeError as exc:
                # Read while the observer writes: the last message may be only half there.
                if "exceeds file size" not in str(exc):
                    raise
            if frames < expected:
                time.sleep(0.05)  # polling the file, with a deadline
        assert frames == expected
        proc.send_signal(signum)
        code = proc.wait(timeout=30)
    finally:
        stop(proc)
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
    proc = start_observer(swarm, observer_dir, "--world-gone-s", "1")
    try:
        wait_ready(swarm, proc)
        swarm.play(upto=half)
        swarm.world_gone()
        assert proc.wait(timeout=30) == 0
    finally:
        stop(proc)
    stats = json.loads((observer_dir / "observer.json").read_text())
    assert stats["ended"] is None
    assert stats["events"] == half + 1
    assert "/world/robots" in rrd_entities(observer_dir / "recording.rrd")


@pytest.mark.integration
def test_a_slow_observer_drops_and_counts_and_still_ends(swarm: Swarm, observer_dir: Path) -> None:
    # An inbox of 20 against a burst of the whole log: the observer cannot keep up.
    proc = start_observer(swarm, observer_dir, "--queue", "20")
    try:
        wait_ready(swarm, proc)
        swarm.play()
        # Drop-oldest keeps the newest: run_end arrives and ends the observer.
        assert _wait_end(proc, observer_dir) == 0
    finally:
        stop(proc)
    stats = json.loads((observer_dir / "observer.json").read_text())
    sent = len(swarm.run.events) + len(swarm.run.telemetry)
    assert stats["received"] == sent
    assert stats["dropped"] > 0
    assert stats["events"] + stats["telemetry"] + stats["dropped"] == sent
    assert stats["ended"] == "gathered"
    assert "/world/robots" in rrd_entities(observer_dir / "recording.rrd")
