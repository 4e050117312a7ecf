"""Crash vs slow on real processes: a robot unreachable for less than ``--unreachable-s`` goes on, one
unreachable for longer is a crash, and stays one when it comes back.

Robot processes of a real ``gather3d run`` are frozen with SIGSTOP (their
session goes silent: the router drops their token after one lease), or killed
with SIGKILL and started again with the same id. The test waits, through the
world's own status (asked as the run's orchestrator user), until the world has
seen the token go before it lets the robot come back, so every case below did
make the robot unreachable.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from proc_helpers import Child, ask, wait_for, wait_token
from run_helpers import Run, assert_all_live_gathered, start_run

from gather3d import messages
from gather3d.keys import RunKeys
from robot_agent.loop import AgentTimeouts
from transport.session import SessionSpec, open_session

pytestmark = pytest.mark.integration

# Speed 0.5: the first climbs take several seconds, so the run is still going while a robot is away.
# unreachable 4 s: a lease of 1 s, and the world waits 3 s more for the token to come back.
SLOW = ["--robots", "5", "--scenario", "unique-top", "--speed", "0.5", "--seed", "3", "--unreachable-s", "4"]
FROZEN = 2


@contextlib.contextmanager
def attached(run: Run) -> Iterator[tuple[zenoh.Session, RunKeys]]:
    """A session on the run's router, logged in as its orchestrator (it may ask the world's status)."""
    wait_for(lambda: (run.out / "zenoh.json").exists(), timeout_s=30.0, what="zenoh.json")
    attach = json.loads((run.out / "zenoh.json").read_text())
    credentials = Path(attach["credentials_dir"]) / "orchestrator.json"
    keys = RunKeys(attach["run_id"])
    with open_session(SessionSpec(mode="client", connect=(attach["connect"],), credentials=credentials)) as session:
        wait_token(session, keys.world_alive, timeout_s=30.0)
        yield session, keys


def _status(session: zenoh.Session, keys: RunKeys) -> dict[str, Any]:
    ok, status = ask(session, keys.world_control, messages.encode("control", command="status"))
    assert ok, status
    return status


def _wait_unreachable(session: zenoh.Session, keys: RunKeys, robot_id: int) -> None:
    wait_for(lambda: robot_id in _status(session, keys)["unreachable"], timeout_s=20.0,
             what=f"the world to see robot {robot_id}'s token go")  # fmt: skip


def _first_move(run: Run, robot_id: int) -> None:
    run.wait_started()
    wait_for(lambda: [e for e in run.kinds("move_start") if e["robot_id"] == robot_id], timeout_s=30.0,
             what=f"robot {robot_id}'s first move")  # fmt: skip


def _rejoins(run: Run, robot_id: int = FROZEN) -> list[dict[str, Any]]:
    """Robot ``robot_id``'s ``rejoin`` events. (On a loaded machine another robot's session may miss its
    lease too, and come back within the grace: a slow robot, no crash.)"""
    return [e for e in run.kinds("rejoin") if e["robot_id"] == robot_id]


def test_a_robot_frozen_below_the_threshold_just_goes_on(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, SLOW)
    with attached(run) as (session, keys):
        _first_move(run, FROZEN)
        pid = run.pids()[f"robot-{FROZEN}"]
        before = len(_rejoins(run))
        os.kill(pid, signal.SIGSTOP)
        try:
            _wait_unreachable(session, keys, FROZEN)  # its lease ran out: the router dropped its token
        finally:
            os.kill(pid, signal.SIGCONT)
        wait_for(lambda: len(_rejoins(run)) > before, timeout_s=20.0, what="robot 2's token back")
    s = assert_all_live_gathered(run)
    back = _rejoins(run)[before]
    assert back["crashed"] is False
    assert 0.0 < back["away_s"] < 3.0  # within the grace
    assert s["crashed"] == 0
    assert run.kinds("crash") == []
    assert [e for e in run.kinds("look") if e["robot_id"] == FROZEN and e["t_s"] > back["t_s"]]  # it went on


def test_a_robot_killed_and_restarted_below_the_threshold_just_goes_on(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    run = start_run(spawn, tmp_path, SLOW)
    with attached(run) as (session, keys):
        _first_move(run, FROZEN)
        pid = run.pids()[f"robot-{FROZEN}"]
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").split(b"\0")
        before = len(_rejoins(run))
        os.kill(pid, signal.SIGKILL)
        _wait_unreachable(session, keys, FROZEN)
        # The same robot again: the same spec and credentials, a new process (oblivious: nothing to restore).
        again = spawn([os.fsdecode(a) for a in argv], name="robot-again")
        wait_for(lambda: len(_rejoins(run)) > before, timeout_s=30.0, what="the restarted robot's token")
    code = run.wait()
    again.proc.wait(timeout=30.0)  # it stops when the world stops the run, as the others
    assert code == 0, run.child.output()
    s = assert_all_live_gathered(run)
    back = _rejoins(run)[before]
    assert back["crashed"] is False
    assert s["crashed"] == 0
    assert [e for e in run.kinds("look") if e["robot_id"] == FROZEN and e["t_s"] > back["t_s"]]
    # It joined a started run: the world's run_started token told it so at once (the start
    # publication was long gone), so it did not wait out a start poll before its first Look (refused
    # `moving` while the killed process's move goes on: the world moves the robot, not the process).
    asked = [e for e in run.events() if e["kind"] in ("look", "rejected") and e.get("robot_id") == FROZEN]
    first = next(e for e in asked if e["t_s"] >= back["t_s"])
    assert first["t_s"] - back["t_s"] < AgentTimeouts().start_poll_s
    assert not [e for e in run.kinds("rejected") if e["code"] == "not_started"]
    assert again.proc.returncode == 0, again.output()


def test_a_robot_frozen_above_the_threshold_is_a_crash_and_stays_one(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # Until the time limit: the run is still going when the thawed robot asks again (and is refused).
    run = start_run(spawn, tmp_path, [*SLOW, "--until", "time-limit", "--time-limit", "30"])
    with attached(run) as (session, keys):
        _first_move(run, FROZEN)
        pid = run.pids()[f"robot-{FROZEN}"]
        os.kill(pid, signal.SIGSTOP)
        try:
            wait_for(lambda: run.kinds("crash"), timeout_s=30.0, what="the world declaring robot 2 crashed")
        finally:
            os.kill(pid, signal.SIGCONT)
        assert not _status(session, keys)["alive"][FROZEN]
        wait_for(lambda: [e for e in _rejoins(run) if e["crashed"]], timeout_s=30.0, what="robot 2's token back")

        def refused() -> list[dict[str, Any]]:
            return [e for e in run.kinds("rejected") if e["robot_id"] == FROZEN]

        wait_for(refused, timeout_s=30.0, what="robot 2's refused request")
    s = assert_all_live_gathered(run)
    (crash,) = run.kinds("crash")
    back, *again = [e for e in _rejoins(run) if e["t_s"] >= crash["t_s"]]
    assert (crash["robot_id"], crash["cause"]) == (FROZEN, "killed")
    assert back["crashed"] is True
    assert all(e["crashed"] for e in again)  # once crashed, always (a later session glitch included)
    assert back["away_s"] > 3.0  # past the grace
    assert {r["code"] for r in refused()} == {"crashed"}
    assert s["rejected"]["crashed"] >= 1
    assert s["crashed"] == 1
    assert s["robots"][FROZEN]["crashed"] is True
    assert not [e for e in run.kinds("move_start") if e["robot_id"] == FROZEN and e["t_s"] > crash["t_s"]]
