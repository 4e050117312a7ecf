"""``gather3d run`` stops cleanly: after a time limit, on Ctrl-C and SIGTERM, and it shrugs off bad messages.

In every case no process of the run is left behind, the event log ends with
``run_end`` and ``summary.json`` is written.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from proc_helpers import Child, ask, wait_for, wait_token
from run_helpers import (
    Run,
    assert_all_live_gathered,
    assert_clean_exits,
    assert_nothing_left,
    processes_mentioning,
    start_run,
)

from gather3d import messages
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.keys import RunKeys
from gather3d.metrics import summarize
from transport.session import SessionSpec, open_session

pytestmark = pytest.mark.integration

# Speed 0.2: the first climbs take over ten seconds, so the run is surely still going.
SLOW = ["--robots", "4", "--scenario", "unique-top", "--speed", "0.2"]


def test_the_time_limit_stops_a_run_that_has_not_gathered(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, [*SLOW, "--time-limit", "1"])
    assert run.wait() == 1
    s = run.summary()
    assert s["gathered"] is False
    assert s["end_reason"] == "time_limit"
    assert s["orchestrator"]["stop_reason"] == "time_limit"
    assert run.events()[-1]["kind"] == "run_end"
    assert_nothing_left(run)
    assert_clean_exits(run)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_to_gather3d_run_stops_everything(
    spawn: Callable[..., Child], tmp_path: Path, signum: signal.Signals
) -> None:
    run = start_run(spawn, tmp_path, SLOW)
    run.wait_started()
    wait_for(lambda: run.kinds("move_start"), timeout_s=20.0, what="a first move")
    run.child.proc.send_signal(signum)  # to the CLI only, as a terminal's Ctrl-C would
    assert run.wait(30.0) == 130
    s = run.summary()
    assert s["orchestrator"]["interrupted"] is True
    assert s["end_reason"] == "stopped"
    assert s["gathered"] is False
    assert "not gathered (interrupted)" in run.child.output()
    assert "--insecure" not in run.child.output()
    assert run.events()[-1]["kind"] == "run_end"
    assert_nothing_left(run)
    assert_clean_exits(run)


def test_insecure_runs_refuse_bad_messages_in_the_world_and_still_gather(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # --insecure: no router-side checks, so everything here reaches the world, which refuses it.
    # Speed 0.5: the first climbs take about six seconds, so a robot seen moving is still moving
    # when the impersonated move arrives.
    run = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "unique-top", "--speed", "0.5", "--insecure"])
    wait_for(lambda: (run.out / "zenoh.json").exists(), timeout_s=30.0, what="zenoh.json")
    attach = json.loads((run.out / "zenoh.json").read_text())
    keys = RunKeys(attach["run_id"])
    with open_session(SessionSpec(mode="client", connect=(attach["connect"],))) as session:
        wait_token(session, keys.world_alive, timeout_s=30.0)
        run.wait_started()
        bad = [
            (keys.look(1), b"\xc1 not msgpack"),
            (keys.look(99), messages.encode("look", robot_id=99, msg_id=1)),
            (keys.move(1), b"\x82\xa1v\x07\xa4type\xa4move"),  # schema version 7
            (
                keys.move(1),
                messages.encode(
                    "move", robot_id=1, msg_id=1, look_msg_id=1, displacement=[float("nan"), 0.0, 0.0], case="x"
                ),
            ),
            (
                keys.move(1),
                messages.encode("move", robot_id=1, msg_id=1, look_msg_id=1, displacement=[1e300, 0.0, 0.0], case="x"),
            ),
            (keys.move(1), messages.encode("look", robot_id=1, msg_id=1)),  # wrong type for the queryable
        ]
        for key, payload in bad:
            ok, reply = ask(session, key, payload)
            assert not ok
            assert reply["type"] == "error"
        # A move for a robot already moving (impersonating it): refused, and it changes nothing.
        moving = _wait_moving_robot(session, keys)
        ok, reply = ask(
            session,
            keys.move(moving),
            messages.encode("move", robot_id=moving, msg_id=10**6, look_msg_id=1, displacement=[0, 0, 9.0], case="x"),
        )
        assert (ok, reply["code"]) == (False, "moving")
    s = assert_all_live_gathered(run)
    assert "WARNING: --insecure: no authentication and no access control" in run.child.output()
    assert s["gathering_point"] == list(run.config.positions[0])
    assert s["rejected_total"] >= len(bad) + 1
    assert s["rejected"].get("moving", 0) >= 1
    assert s["rejected"].get("unknown_robot", 0) >= 1
    assert not any(e["msg_id"] == 10**6 for e in run.kinds("move_start"))


def _wait_moving_robot(session: zenoh.Session, keys: RunKeys) -> int:
    """A robot the world's status shows in mid-move."""

    def moving_robot() -> int | None:
        _, status = ask(session, keys.world_control, messages.encode("control", command="status"))
        moving = [k for k, m in enumerate(status.get("moving", [])) if m]
        return moving[0] + 1 if moving else None  # +1: robot 0 must read as found

    return int(wait_for(moving_robot, timeout_s=20.0, what="a robot in mid-move")) - 1


def test_a_successful_run_leaves_nothing_behind_and_reruns_from_its_config(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    first = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "two-top", "--seed", "8"], name="first")
    s1 = assert_all_live_gathered(first)
    again = start_run(spawn, tmp_path, ["--config", str(first.out / "config.json")], name="again")
    s2 = assert_all_live_gathered(again)
    c1, c2 = first.config.to_dict(), again.config.to_dict()
    assert c1.pop("run_id") != c2.pop("run_id")
    assert c1 == c2
    assert s1["n_robots"] == s2["n_robots"] == 4


def test_children_stop_by_themselves_when_gather3d_run_is_killed(spawn: Callable[..., Child], tmp_path: Path) -> None:
    # With the observer (start_run's fast options leave it out): it is a child like the others.
    out = tmp_path / "run"
    run = Run(child=spawn(["-m", "orchestrator", "run", "--out", str(out), "--quiet", *SLOW], name="run"), out=out)
    run.wait_started()
    wait_for(lambda: run.kinds("move_start"), timeout_s=20.0, what="a first move")
    pids = run.pids()
    run.child.proc.kill()  # SIGKILL to the CLI alone: no chance to stop anyone
    run.child.proc.wait(timeout=10)
    try:
        # Each child notices its parent is gone within PARENT_POLL_S and shuts down.
        wait_for(lambda: processes_mentioning(str(run.out)) == [], timeout_s=30.0, what="every child to exit")
    finally:
        for pid in pids.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    # The world saw the orchestrator go (its token, with the router it hosted): the run ends as such,
    # and the robots leaving then are no crashes.
    events = run.events()
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["reason"] == "orchestrator_lost"
    assert all(events[-1]["alive"])
    assert [e for e in events if e["kind"] == "crash"] == []
    assert not (run.out / "summary.json").exists()  # nobody was left to write it: it is rebuilt from the log
    assert summarize(read_events(run.out / EVENTS_FILE))["end_reason"] == "orchestrator_lost"
    report = spawn(["-m", "orchestrator", "report", str(run.out)], name="report")
    assert report.proc.wait(timeout=120) == 0, report.output()
    text = (run.out / "report.md").read_text()
    assert "| end | orchestrator_lost |" in text
    assert "| crashed robots | 0 |" in text
