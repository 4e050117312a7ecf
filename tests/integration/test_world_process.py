"""The world process (``python -m world``) over real Zenoh on loopback.

The test process is the embedded router and plays the robots' part itself
(looks and moves as queries); a robot killed with SIGKILL is a small helper
child that only holds a robot's liveliness token.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from proc_helpers import Child, Router, ask, wait_for, wait_token, wait_token_gone
from run_helpers import assert_log_whole

from gather3d import messages
from gather3d.config import CrashSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.keys import RunKeys
from gather3d.replay import looks_with_snapshots
from world.look_timing import FIELDS, LOOK_TIMES_ENV

pytestmark = pytest.mark.integration

POSITIONS = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 5.0))

TOKEN_HOLDER = """
import sys, time, zenoh
from transport.session import SessionSpec, open_session
from gather3d.keys import RunKeys
spec = SessionSpec(mode="client", connect=(sys.argv[1],))
with open_session(spec) as session:
    token = session.liveliness().declare_token(RunKeys(sys.argv[2]).robot_alive(int(sys.argv[3])))
    print("READY", flush=True)
    while True:
        time.sleep(1.0)
"""


class World:
    """A running world process, its run directory and the test's session."""

    def __init__(self, child: Child, run_dir: Path, keys: RunKeys, session: zenoh.Session) -> None:
        self.child = child
        self.run_dir = run_dir
        self.keys = keys
        self.session = session

    def events(self) -> list[dict[str, Any]]:
        path = self.run_dir / EVENTS_FILE
        return list(read_events(path)) if path.exists() else []

    def kinds(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events() if e["kind"] == kind]

    def control(self, command: str, **fields: Any) -> tuple[bool, dict[str, Any]]:
        return ask(self.session, self.keys.world_control, messages.encode("control", command=command, **fields))

    def look(self, robot_id: int, msg_id: int) -> tuple[bool, dict[str, Any]]:
        return ask(self.session, self.keys.look(robot_id), messages.encode("look", robot_id=robot_id, msg_id=msg_id))

    def move(self, robot_id: int, msg_id: int, displacement: Any) -> tuple[bool, dict]:
        """A whole cycle's request: a Look (id ``msg_id + 100000``), then the Move answering it."""
        look_msg_id = msg_id + 100_000
        ok, snap = self.look(robot_id, look_msg_id)
        assert ok, snap
        payload = messages.encode(
            "move", robot_id=robot_id, msg_id=msg_id, look_msg_id=look_msg_id, displacement=displacement, case="test"
        )
        return ask(self.session, self.keys.move(robot_id), payload)

    def raw(self, key: str, payload: bytes) -> tuple[bool, dict[str, Any]]:
        return ask(self.session, key, payload)


@pytest.fixture
def start_world(router: Router, spawn: Callable[..., Child], tmp_path: Path) -> Callable[..., World]:
    def start(**overrides: Any) -> World:
        fields: dict[str, Any] = {
            "run_id": f"w{tmp_path.name[-12:].replace('_', '')}",
            "seed": 3,
            "positions": POSITIONS,
            "delta": 1.0,
            "speed": 2.0,
        }
        fields.update(overrides)
        config = RunConfig(**fields)
        run_dir = tmp_path / "run"
        run_dir.mkdir()
        config.save(run_dir / "config.json")
        keys = RunKeys(config.run_id)
        args = ["-m", "world", "--config", str(run_dir / "config.json"), "--out", str(run_dir)]
        child = spawn([*args, *router.client_args()], name="world")
        wait_token(router.session, keys.world_alive, child=child)
        return World(child, run_dir, keys, router.session)

    return start


def test_looks_see_a_robot_mid_move_at_an_intermediate_point(start_world: Callable[..., World]) -> None:
    world = start_world(speed=1.0)
    ok, reply = world.control("start")
    assert ok, reply
    ok, ack = world.move(0, 1, [4.0, 0.0, 0.0])
    assert ok, ack
    assert ack["type"] == "move_ack"
    assert ack["accepted"] is True
    assert math.isclose(ack["duration_s"], 4.0)
    seen_mid = []
    served: dict[int, list[list[float]]] = {}
    for msg_id in range(100, 300):
        ok, snap = world.look(1, msg_id)
        assert ok, snap
        rows = messages.field_point_rows(snap, "points_rel").tolist()
        served[msg_id] = rows
        assert [0.0, 0.0, 0.0] in rows  # the asker itself, exactly
        xs = sorted(p[0] + 10.0 for p in rows if abs(p[2]) < 1e-12 and p != [0.0, 0.0, 0.0])
        if xs and 0.2 < xs[0] < 3.8:
            seen_mid.append(xs[0])
        if len(seen_mid) >= 2:
            break
        threading.Event().wait(0.05)  # paced polling, not a readiness wait
    assert len(seen_mid) >= 2, "never saw robot 0 between its start and its destination"
    assert seen_mid[0] < seen_mid[1]  # and it advances
    # The first Look is robot 0's own, before its move.
    looks = wait_for(lambda: (k := world.kinds("look")) and len(k) >= 2 and k, what="look events")
    assert looks[0]["robot_id"] == 0
    assert looks[1]["robot_id"] == 1
    assert looks[1]["pos"] == [10.0, 0.0, 0.0]
    # Each reply, robot 0 mid-move included, is the snapshot the log rebuilds, bit for bit and in order.
    wait_for(lambda: len(world.kinds("look")) >= 1 + len(served), what="every look event")
    rebuilt = {e["msg_id"]: snap for e, snap in looks_with_snapshots(world.events()) if e["robot_id"] == 1}
    for msg_id, points_rel in served.items():
        assert (rebuilt[msg_id] - np.array([10.0, 0.0, 0.0])).tolist() == points_rel


def test_min_truncation_stops_at_delta_and_tells_the_robot(start_world: Callable[..., World]) -> None:
    world = start_world(truncation="min", delta=0.5, speed=5.0)
    ended = threading.Event()
    got: list[dict[str, Any]] = []

    def on_end(sample: zenoh.Sample) -> None:
        got.append(messages.decode(sample.payload.to_bytes(), expect="move_end"))
        ended.set()

    sub = world.session.declare_subscriber(world.keys.move_end(0), on_end)
    try:
        assert world.control("start")[0]
        ok, ack = world.move(0, 7, [4.0, 0.0, 3.0])
        assert ok, ack
        assert ack["truncated"] is True
        assert ended.wait(10.0), "no move_end published"
    finally:
        sub.undeclare()
    assert got[0]["msg_id"] == 7
    (start,) = world.kinds("move_start")
    assert start["truncated"] is True
    assert start["requested_distance"] == pytest.approx(5.0)
    assert start["actual_distance"] == 0.5
    end = wait_for(lambda: world.kinds("move_end"), what="move_end event")[0]
    assert end["distance"] == pytest.approx(0.5)
    np.testing.assert_allclose(end["pos"], [0.4, 0.0, 0.3])
    (decision,) = world.kinds("decision")
    assert decision["destination"] == [4.0, 0.0, 3.0]
    ok, status = world.control("status")
    assert status["cycles"] == [1, 0, 0]
    assert status["truncated_moves"] == 1


def test_bad_messages_get_errors_are_logged_and_change_nothing(start_world: Callable[..., World]) -> None:
    world = start_world(crashes=(CrashSpec(robot_id=2, at_s=0.0),))
    ok, before_start = world.look(0, 1)
    assert not ok
    assert before_start["code"] == "not_started"
    assert world.control("start")[0]
    wait_for(lambda: world.kinds("crash"), what="the planned crash")
    ok, _ = world.move(0, 2, [3.0, 0.0, 0.0])  # a long move: robot 0 is moving during the checks
    assert ok
    assert world.look(1, 4)[0]  # robot 1's open Look: the bad moves below name it
    bad_move = {"robot_id": 1, "msg_id": 5, "look_msg_id": 4, "case": "test"}
    move1, look0 = world.keys.move(1), world.keys.look(0)
    cases: list[tuple[str, str, bytes, str]] = [
        ("garbage", move1, b"\xc1\xff not msgpack", "bad_message"),
        ("not a map", look0, msgpack.packb([1, 2, 3]), "bad_message"),
        ("version", look0, msgpack.packb({"v": 99, "type": "look", "robot_id": 0, "msg_id": 1}), ""),
        ("type", look0, messages.encode("move", robot_id=0, msg_id=1), "bad_message"),
        ("type not a string", look0, msgpack.packb({"v": 1, "type": []}), "bad_message"),
        ("missing", look0, messages.encode("look", robot_id=0), "bad_message"),
        ("nan", move1, messages.encode("move", **bad_move, displacement=[float("nan"), 0, 0]), ""),
        ("inf", move1, messages.encode("move", **bad_move, displacement=[0, float("inf"), 0]), ""),
        ("absurd", move1, messages.encode("move", **bad_move, displacement=[0, 0, 1e13]), ""),
        ("short", move1, messages.encode("move", **bad_move, displacement=[1.0, 2.0]), ""),
        ("huge id", move1, messages.encode("move", **{**bad_move, "msg_id": 2**63}, displacement=[1, 0, 0]), ""),
        (
            "stale look",
            move1,
            messages.encode("move", **{**bad_move, "look_msg_id": 3}, displacement=[1, 0, 0]),
            "stale_look",
        ),
        ("another robot's id", world.keys.look(1), messages.encode("look", robot_id=0, msg_id=9), "wrong_robot"),
        ("unknown robot", world.keys.look(17), messages.encode("look", robot_id=17, msg_id=1), "unknown_robot"),
        (
            "leading zero",
            f"{world.keys.prefix}/robot/01/look",
            messages.encode("look", robot_id=1, msg_id=1),
            "unknown_robot",
        ),
        (
            "while moving",
            world.keys.move(0),
            messages.encode("move", **{**bad_move, "robot_id": 0}, displacement=[1, 0, 0]),
            "moving",
        ),
        ("look while moving", look0, messages.encode("look", robot_id=0, msg_id=77), "moving"),
        ("crashed look", world.keys.look(2), messages.encode("look", robot_id=2, msg_id=1), "crashed"),
        ("bad command", world.keys.world_control, messages.encode("control", command="explode"), "bad_message"),
        ("again", world.keys.world_control, messages.encode("control", command="start"), "already_started"),
    ]
    for name, key, payload, code in cases:
        ok, reply = world.raw(key, payload)
        assert not ok, name
        assert reply["type"] == "error", name
        assert reply["code"] == (code or "bad_message"), (name, reply)
        assert reply["reason"], name
    rejected = wait_for(
        lambda: (r := world.kinds("rejected")) and len(r) == len(cases) + 1 and r, what="rejected events"
    )
    assert [r["code"] for r in rejected[1:]] == [c[3] or "bad_message" for c in cases]
    assert rejected[0]["t_s"] < 0  # the look before the start
    by_code = {r["code"]: r for r in rejected}
    assert by_code["unknown_robot"]["robot_id"] is None  # robot 17 is no robot of this run
    assert by_code["wrong_robot"]["robot_id"] == 1  # the key's robot, not the payload's
    assert by_code["crashed"]["robot_id"] == 2
    ok, status = world.control("status")
    assert status["rejected"] == len(cases) + 1
    # Nothing changed: robot 1 never moved, robot 0's one move went on, the others' ids are intact.
    assert status["positions"][1] == [10.0, 0.0, 0.0]
    assert [e["robot_id"] for e in world.kinds("move_start")] == [0]
    assert wait_for(lambda: world.kinds("move_end"), what="robot 0's move end")[0]["pos"] == [3.0, 0.0, 0.0]
    # ... and the world still serves, and robot 1's Look 4 is still the one a Move may answer.
    ok, ack = ask(world.session, move1, messages.encode("move", **bad_move, displacement=[0.0, 0.0, 0.0]))
    assert ok, ack
    ok, snap = world.look(1, 50)
    assert ok
    assert snap["type"] == "snapshot"


def test_a_wildcard_on_a_robots_keys_names_no_robot(start_world: Callable[..., World]) -> None:
    """A Look on ``.../robot/0/*`` reaches the Look and the Move queryables: the Look's refuses it
    ``unknown_robot`` (the world's table of robot keys holds only whole keys; the Move's reads a Look
    first, ``bad_message``); both log it with no robot, and no Look is recorded for robot 0."""
    world = start_world()
    assert world.control("start")[0]
    payload = messages.encode("look", robot_id=0, msg_id=1)
    replies = world.session.get(
        f"{world.keys.prefix}/robot/0/*", payload=payload, timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE
    )
    codes = sorted(messages.decode(r.err.payload.to_bytes())["code"] for r in replies if r.err is not None)
    assert codes == ["bad_message", "unknown_robot"]
    rejected = wait_for(lambda: len(r := world.kinds("rejected")) == 2 and r, what="two rejected events")
    assert {e["request"]: (e["code"], e["robot_id"]) for e in rejected} == {
        "look": ("unknown_robot", None),
        "move": ("bad_message", None),
    }
    assert world.look(0, 2)[0]  # robot 0 itself is served as before
    looks = wait_for(lambda: world.kinds("look"), what="the look event")
    assert [e["msg_id"] for e in looks] == [2]


def test_a_killed_robot_process_is_a_crash_mid_move(
    start_world: Callable[..., World], spawn: Callable[..., Child], router: Router
) -> None:
    world = start_world(speed=0.5, unreachable_s=1.0)  # the crash 0.75 s after the token goes
    holder = spawn(["-c", TOKEN_HOLDER, router.endpoint, world.keys.run_id, "0"], name="robot0")
    wait_token(router.session, world.keys.robot_alive(0), child=holder)
    wait_for(lambda: world.control("status")[1]["joined"][0], what="robot 0 joined")
    assert world.control("start")[0]
    assert world.move(0, 1, [0.0, 0.0, 8.0])[0]  # 16 s at 0.5 units/s
    holder.signal_group(signal.SIGKILL)
    wait_token_gone(router.session, world.keys.robot_alive(0))
    (crash,) = wait_for(lambda: world.kinds("crash"), what="the crash event")
    assert crash["robot_id"] == 0
    assert crash["cause"] == "killed"
    assert crash["mid_move"] is True
    assert 0.0 < crash["pos"][2] < 8.0
    joins = world.kinds("join")
    assert [j["robot_id"] for j in joins] == [0]
    assert joins[0]["t_s"] <= 0.0
    ok, reply = world.look(0, 9)
    assert not ok
    assert reply["code"] == "crashed"
    ok, status = world.control("status")
    assert status["crashed"] == [True, False, False]
    assert status["moving"] == [False, False, False]
    assert status["positions"][0] == crash["pos"]


def test_the_orchestrator_gone_ends_the_run_and_robots_leaving_then_are_no_crashes(
    start_world: Callable[..., World], spawn: Callable[..., Child], router: Router
) -> None:
    world = start_world()
    steering = router.session.liveliness().declare_token(world.keys.orchestrator_alive)
    holder = spawn(["-c", TOKEN_HOLDER, router.endpoint, world.keys.run_id, "1"], name="robot1")
    wait_for(lambda: world.control("status")[1]["joined"][1], what="robot 1 joined")
    assert world.control("start")[0]
    holder.signal_group(signal.SIGKILL)  # unreachable: within its grace (7.5 s) when the orchestrator goes
    wait_for(lambda: world.control("status")[1]["unreachable"] == [1], what="robot 1 unreachable")
    steering.undeclare()
    assert world.child.proc.wait(timeout=15.0) == 0, world.child.output()
    events = world.events()
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["reason"] == "orchestrator_lost"
    assert events[-1]["alive"] == [True, True, True]
    assert world.kinds("crash") == []
    assert "the orchestrator is gone" in world.child.output()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_leaves_a_complete_log_ending_with_run_end(start_world: Callable[..., World], signum: int) -> None:
    world = start_world()
    assert world.control("start")[0]
    assert world.move(1, 1, [0.0, 0.0, 0.0])[0]  # a null move: one whole cycle at once
    wait_for(lambda: world.kinds("move_end"), what="the null move's end")
    world.child.signal_group(signum)
    assert world.child.proc.wait(timeout=15.0) == 0, world.child.output()
    assert "Traceback" not in world.child.output()
    events = world.events()
    assert [e["kind"] for e in events] == ["run_start", "look", "decision", "move_start", "move_end", "run_end"]
    assert [e["seq"] for e in events] == list(range(len(events)))
    assert events[-1]["reason"] == "stopped"
    assert events[-1]["cycles"] == [0, 1, 0]
    assert assert_log_whole(world.run_dir / EVENTS_FILE) == events
    wait_token_gone(world.session, world.keys.world_alive)


def test_stop_command_ends_the_run_and_the_process(start_world: Callable[..., World]) -> None:
    world = start_world()
    assert world.control("start")[0]
    ok, reply = world.control("stop", reason="time_limit")
    assert ok, reply
    assert reply["reason"] == "time_limit"
    assert world.child.proc.wait(timeout=15.0) == 0, world.child.output()
    assert world.events()[-1]["kind"] == "run_end"
    assert world.events()[-1]["reason"] == "time_limit"


def test_a_bad_config_is_a_one_line_error(tmp_path: Path, spawn: Callable[..., Child], router: Router) -> None:
    bad = tmp_path / "config.json"
    bad.write_text('{"run_id": "x", "seed": 1, "positions": [[0, 0, 0]], "delta": -1}\n')
    child = spawn(["-m", "world", "--config", str(bad), "--out", str(tmp_path / "run"), *router.client_args()])
    assert child.proc.wait(timeout=30.0) == 2
    lines = child.stderr.read_text().strip().splitlines()
    assert len(lines) == 1, lines
    assert "delta" in lines[0]
    assert not (tmp_path / "run").exists()


def test_look_timing_records_each_request_on_the_machines_monotonic_clock(
    start_world: Callable[..., World], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With GATHER3D_LOOK_TIMES set (the benchmarks' switch), the world writes, when it stops, one record
    per Look and Move query in order, on the clock this process reads too (bench_swarm lines them up)."""
    times = tmp_path / "look-times.json"
    monkeypatch.setenv(LOOK_TIMES_ENV, str(times))
    world = start_world()
    assert world.control("start")[0]
    t_before = time.monotonic()
    assert world.look(2, 7)[0]
    assert world.move(1, 1, [0.0, 0.0, 0.0])[0]  # a Look (msg_id 100001), then its Move
    ok, refusal = world.raw(world.keys.look(1), messages.encode("look", robot_id=2, msg_id=3))
    assert not ok  # a refused Look is timed alike
    assert refusal["code"] == "wrong_robot"
    t_after = time.monotonic()
    assert not times.exists()  # written when the world stops
    assert world.control("stop", reason="time_limit")[0]
    assert world.child.proc.wait(timeout=15.0) == 0, world.child.output()
    columns = json.loads(times.read_text())
    assert set(columns) == set(FIELDS)
    records = sorted(zip(*(columns[f] for f in FIELDS), strict=True), key=lambda r: r[1])
    assert [(r[0], r[5]) for r in records] == [(2, False), (1, False), (1, True), (1, False)]
    for _, arrived, locked, replied, done, _ in records:
        # The reply is on its way from query.reply on: this process may hold it before the world's
        # callback has returned (``done``), but never before the world replied.
        assert t_before <= arrived <= locked <= replied <= done
        assert replied <= t_after
