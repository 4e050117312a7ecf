"""A world killed with SIGKILL mid-run is restarted from its event log and the run gathers.

Real processes on 127.0.0.1: ``gather3d run`` notices its world died, starts
``python -m world --resume`` (the state rebuilt from the log, appended to);
the robots, never told, retry until the new world answers. The log stays one
log: sequence numbers contiguous, one ``world_restarted``; the summary counts
the restart; the state the new world started from is the readers' replay of
the same log. By hand, ``gather3d world --resume RUN_DIR`` does the same.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from deploy_helpers import Host, deploy, fast_config, wait_exit
from proc_helpers import Child, wait_for
from run_helpers import Run, processes_mentioning, start_run

from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.events import Event
from gather3d.replay import SnapshotReplay
from transport.session import free_loopback_endpoint
from world.resume import rebuild

pytestmark = pytest.mark.integration

# Slow robots (speed 0.5): a climb of a few units takes seconds, so the kill lands mid-run, robots moving.
SLOW = ["--robots", "5", "--scenario", "unique-top", "--speed", "0.5", "--seed", "11", "--time-limit", "240"]


def _check_restarted_log(events: list[Event], config: RunConfig) -> Event:
    """One log, whole: contiguous seq, one world_restarted, the state resumed from = the readers' replay."""
    assert [e["seq"] for e in events] == list(range(len(events)))
    restarts = [i for i, e in enumerate(events) if e["kind"] == "world_restarted"]
    assert len(restarts) == 1, restarts
    at = restarts[0]
    restarted = events[at]
    assert restarted["restart"] == 1
    assert restarted["down_s"] > 0.0
    assert any(e["kind"] == "look" for e in events[at:]), "the robots carried on after the restart"
    assert sum(e["kind"] == "run_start" for e in events) == 1
    # The model the new world started from, rebuilt again from the log up to its restart, against the
    # readers' replay of the same events: the same positions and motions, bit for bit.
    state = rebuild(config, events[:at])
    replay = SnapshotReplay(config.positions)
    for e in events[:at]:
        replay.apply(e)
    assert np.array_equal(state.model.moving, replay.moving)
    assert np.array_equal(state.model.positions_at(restarted["tm"]), replay.positions_at(restarted["tm"]))
    return restarted


def _kill_mid_run(spawn: Callable[..., Child], tmp_path: Path, *names: str) -> tuple[Run, dict[str, int]]:
    """A slow run, its processes ``names`` killed with SIGKILL (in this order) after a few moves; the
    run and the pids it had."""
    run = start_run(spawn, tmp_path, SLOW)
    run.wait_started(timeout_s=120.0)
    wait_for(lambda: len(run.kinds("move_end")) >= 4, timeout_s=120.0, what="some moves before the kill")
    pids = run.pids()
    for name in names:
        os.kill(pids[name], signal.SIGKILL)
    return run, pids


def test_a_world_killed_mid_run_is_restarted_from_its_log_and_the_run_gathers(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    run, killed = _kill_mid_run(spawn, tmp_path, "world")
    assert run.wait(timeout_s=300.0) == 0, run.child.output()
    events = run.events()
    restarted = _check_restarted_log(events, run.config)
    summary = run.summary()
    assert summary["gathered"] is True
    assert summary["world_restarts"] == 1
    assert summary["world_down_s"] == pytest.approx(restarted["down_s"])
    (seen,) = summary["orchestrator"]["world_restarts"]
    assert seen["exit_status"] == -signal.SIGKILL
    assert seen["down_s"] is not None
    assert seen["down_s"] > 0.0
    assert events[-1]["kind"] == "run_end"
    assert (run.out / "logs" / "world-restart-1.log").exists()
    assert run.pids()["world"] != killed["world"]  # processes.json names the world now running
    assert processes_mentioning(str(run.out)) == []


def test_a_robot_killed_while_no_world_is_up_is_crashed_by_the_restarted_world(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # Robot 3's token vanishes with nobody to see it but the router.
    run, _ = _kill_mid_run(spawn, tmp_path, "world", "robot-3")
    code = run.wait(timeout_s=300.0)
    assert code == 0, run.child.output() + (run.out / "logs" / "world-restart-1.log").read_text()
    events = run.events()
    at = _check_restarted_log(events, run.config)["seq"]
    (crash,) = [e for e in events if e["kind"] == "crash"]
    assert (crash["robot_id"], crash["cause"]) == (3, "killed")
    assert crash["seq"] > at  # crashed by the new world, once up
    summary = run.summary()
    assert summary["gathered"] is True
    assert summary["alive"] == 4
    assert processes_mentioning(str(run.out)) == []


def test_past_the_restart_limit_the_run_fails_and_says_why(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, [*SLOW, "--world-restarts", "0"])
    run.wait_started(timeout_s=120.0)
    os.kill(run.pids()["world"], signal.SIGKILL)
    assert run.wait(timeout_s=120.0) == 1
    assert "--world-restarts 0" in run.child.output()
    summary = run.summary()
    assert summary["gathered"] is False
    assert "--world-restarts 0" in summary["orchestrator"]["error"]
    assert summary["world_restarts"] == 0
    assert processes_mentioning(str(run.out)) == []


def test_gather3d_world_resume_by_hand(spawn: Callable[..., Child], tmp_path: Path) -> None:
    # A secured deployment by hand (deploy_helpers: router, world, two robot hosts, observer, drive); its
    # world killed, then restarted by hand with the same keys and credentials (found in RUN_DIR/secrets).
    fast = fast_config("byhand", 6, time_limit_s=240.0)
    config = RunConfig.from_dict({**fast.to_dict(), "speed": 1.0})
    hosts = [Host(name=name, port=int(free_loopback_endpoint().rsplit(":", 1)[1])) for name in ("hub", "a", "b")]
    hub = hosts[0]
    dep = deploy(spawn, tmp_path, config=config, router_host=hub, world_host=hub, robot_hosts=hosts[1:],
                 observer_host=hub, drive_host=hub, per_host_routers=False)  # fmt: skip
    log_path = dep.run_dir / EVENTS_FILE

    def moves() -> int:
        try:
            return sum(e["kind"] == "move_end" for e in read_events(log_path))
        except (ConfigError, OSError):  # not there yet
            return 0

    wait_for(lambda: moves() >= 4, timeout_s=180.0, what="some moves before the kill")
    world = dep.children["world"]
    world.signal_group(signal.SIGKILL)
    assert wait_exit(world, timeout_s=30.0) == -signal.SIGKILL
    # Options beside --resume, or a directory without a log: a one-line error, status 2, nothing written.
    before = log_path.read_bytes()
    for bad in (["--resume", str(dep.run_dir), "--robots", "4"], ["--resume", str(tmp_path / "nothing")]):
        refused = spawn(hub.gather3d("world", *bad, "--connect", hub.endpoint), name="refused")
        assert wait_exit(refused, timeout_s=60.0) == 2
        assert len(refused.output().strip().splitlines()) == 1, refused.output()
    assert log_path.read_bytes() == before
    again = spawn(hub.gather3d("world", "--resume", str(dep.run_dir), "--quiet", "--connect", hub.endpoint),
                  name="world-again")  # fmt: skip
    drive = dep.children["drive"]
    assert wait_exit(drive, timeout_s=300.0) == 0, drive.output() + again.output()
    assert wait_exit(again, timeout_s=90.0) == 0, again.output()
    events = list(read_events(log_path))
    restarted = _check_restarted_log(events, config)
    assert events[-1]["kind"] == "run_end"
    assert (dep.results / EVENTS_FILE).read_bytes() == log_path.read_bytes()
    summary = dep.summary()
    assert summary["gathered"] is True
    assert summary["world_restarts"] == 1
    for role in ("robots-a", "robots-b", "observer"):
        assert wait_exit(dep.children[role], timeout_s=90.0) == 0, dep.children[role].output()
    # The observer waited for the new world and recorded on, to the run's end.
    observed = json.loads((dep.observer_dir / "observer.json").read_text())
    assert observed["ended"] == "gathered"
    assert observed["events"] > restarted["seq"]
