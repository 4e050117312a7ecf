"""The world service without Zenoh (world/core.py): a manual clock, an in-memory sink, the real event log."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from gather3d import messages
from gather3d.config import CrashSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.replay import looks_with_snapshots
from world.core import MAX_WAIT_S, WorldCore

POSITIONS = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 5.0))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Sink:
    """The typed sink, recording what a Zenoh sink would publish, as the messages it would encode."""

    live = True

    def __init__(self) -> None:
        self.move_ends: list[tuple[int, dict[str, Any]]] = []
        self.controls: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        msg = {
            "v": 1,
            "type": "move_end",
            "robot_id": robot_id,
            "msg_id": msg_id,
            **({"crashed": True} if crashed else {}),
        }
        self.move_ends.append((robot_id, msg))

    def control(self, command: str) -> None:
        self.controls.append({"v": 1, "type": "control", "command": command})

    def event(self, event: dict[str, Any]) -> None:
        self.events.append(event)


class Harness:
    def __init__(self, tmp_path: Path, *, log_in_thread: bool = True, **overrides: Any) -> None:
        fields: dict[str, Any] = {"run_id": "core", "seed": 1, "positions": POSITIONS, "delta": 1.0, "speed": 2.0}
        fields.update(overrides)
        self.clock = Clock()
        self.sink = Sink()
        self.dir = tmp_path
        self.core = WorldCore(
            RunConfig(**fields), out_dir=tmp_path, sink=self.sink, clock=self.clock, log_in_thread=log_in_thread
        )

    def call(self, handler: str, msg_type: str, *args: Any, **fields: Any) -> tuple[bool, dict[str, Any]]:
        """``handler(*args, payload, respond)``: ``args`` is the robot id of the key for Looks and Moves.

        Returns once what the call published has been sent (by the core's own sender thread)."""
        replies: list[tuple[bool, bytes]] = []
        respond = lambda ok, data: replies.append((ok, data))  # noqa: E731
        getattr(self.core, handler)(*args, messages.encode(msg_type, **fields), respond)
        self.core.flush_publications()
        ((ok, data),) = replies
        return ok, messages.decode(data)

    def token(self, robot_id: int | None, *, present: bool) -> None:
        """Robot ``robot_id``'s liveliness token appears or vanishes; returns once its publications are sent."""
        self.core.on_robot_token(robot_id, present=present)
        self.core.flush_publications()

    def control(self, command: str, **fields: Any) -> tuple[bool, dict[str, Any]]:
        return self.call("handle_control", "control", command=command, **fields)

    def look(self, robot_id: int, msg_id: int) -> tuple[bool, dict[str, Any]]:
        return self.call("handle_look", "look", robot_id, robot_id=robot_id, msg_id=msg_id)

    def move(self, robot_id: int, msg_id: int, displacement: list[float], look_msg_id: int) -> tuple[bool, dict]:
        return self.call(
            "handle_move",
            "move",
            robot_id,
            robot_id=robot_id,
            msg_id=msg_id,
            look_msg_id=look_msg_id,
            displacement=displacement,
            case="test",
        )

    def tick(self) -> float:
        with self.core.lock:
            wait_s = self.core.tick()
        self.core.flush_publications()
        return wait_s

    def events(self) -> list[dict[str, Any]]:
        self.core.flush_log()
        return list(read_events(self.dir / EVENTS_FILE))


@pytest.fixture
def make(tmp_path: Path) -> Iterator[Callable[..., Harness]]:
    """``make(**config_overrides)``: a harness whose core is shut down (log closed) at teardown."""
    made: list[Harness] = []

    def build(**overrides: Any) -> Harness:
        made.append(Harness(tmp_path, **overrides))
        return made[-1]

    yield build
    for h in made:
        h.core.shutdown()


def test_early_events_are_written_at_the_start_with_negative_times(make: Callable[..., Harness]) -> None:
    h = make()
    h.token(0, present=True)
    h.clock.t += 0.5
    h.token(1, present=True)
    h.token(1, present=True)  # twice: one join
    assert h.look(0, 1)[1]["code"] == "not_started"
    assert h.events() == []  # nothing written before the start
    h.clock.t += 1.5
    ok, reply = h.control("start")
    assert ok
    assert reply["t_s"] == 0.0
    events = h.events()
    assert [e["kind"] for e in events] == ["join", "join", "rejected", "run_start"]
    assert [e["t_s"] for e in events] == [-2.0, -1.5, -1.5, 0.0]
    assert events[-1]["contact_tol"] > 0.0
    assert h.sink.controls == [{"v": 1, "type": "control", "command": "start"}]
    assert [e["seq"] for e in h.sink.events] == [0, 1, 2, 3]  # published live as written


def test_look_reply_is_relative_and_logged_in_world_coordinates(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    ok, snap = h.look(1, 4)
    assert ok
    rows = messages.field_point_rows(snap, "points_rel").tolist()
    assert sorted(map(tuple, rows)) == [(-10.0, 0.0, 0.0), (-10.0, 0.0, 5.0), (0.0, 0.0, 0.0)]
    look = h.events()[-1]
    assert look["kind"] == "look"
    assert look["pos"] == [10.0, 0.0, 0.0]
    assert "snapshot" not in look  # rebuilt by readers, in the served order
    [(_, rebuilt)] = list(looks_with_snapshots(h.events()))
    assert [[p - q for p, q in zip(s, look["pos"], strict=True)] for s in rebuilt.tolist()] == rows


def test_null_move_ends_at_once_and_is_published(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    h.look(2, 1)
    ok, ack = h.move(2, 2, [0.0, 0.0, 0.0], look_msg_id=1)
    assert ok
    assert ack["null_move"] is True
    assert ack["duration_s"] == 0.0
    assert h.sink.move_ends == [(2, {"v": 1, "type": "move_end", "robot_id": 2, "msg_id": 2})]
    kinds = [e["kind"] for e in h.events()]
    assert kinds[-3:] == ["decision", "move_start", "move_end"]


def test_scheduler_ends_moves_on_time(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    h.look(0, 0)
    h.move(0, 1, [3.0, 0.0, 0.0], look_msg_id=0)  # 1.5 s
    assert h.tick() == pytest.approx(MAX_WAIT_S)  # the move ends in 1.5 s: re-check at least every 0.5 s
    h.clock.t += 1.49
    assert h.tick() == pytest.approx(0.01)  # the move end is the next thing due
    assert h.sink.move_ends == []
    h.clock.t += 0.02
    h.tick()
    assert h.sink.move_ends == [(0, {"v": 1, "type": "move_end", "robot_id": 0, "msg_id": 1})]
    end = h.events()[-1]
    assert end["kind"] == "move_end"
    assert end["t_s"] == pytest.approx(1.5)  # its own time, not the tick's
    _, status = h.control("status")
    assert status["positions"][0] == [3.0, 0.0, 0.0]
    assert status["cycles"] == [1, 0, 0]


def test_a_kill_mid_move_is_a_crash_and_the_robot_is_told(make: Callable[..., Harness]) -> None:
    h = make(unreachable_s=1.0)  # grace 0.75 s
    h.token(0, present=True)
    h.control("start")
    h.look(0, 4)
    h.move(0, 5, [0.0, 0.0, 4.0], look_msg_id=4)
    h.clock.t += 0.25
    h.token(0, present=False)  # unreachable: it crashes if its token is not back within the grace
    assert "crash" not in [e["kind"] for e in h.events()]
    h.clock.t += 0.75  # the default grace, 7.5 s, is past: the crash is at its end, 0.75 s later
    h.tick()
    crash = h.events()[-1]
    assert crash["kind"] == "crash"
    assert crash["cause"] == "killed"
    assert crash["mid_move"] is True
    assert crash["pos"] == [0.0, 0.0, 2.0]
    assert h.sink.move_ends == [(0, {"v": 1, "type": "move_end", "robot_id": 0, "msg_id": 5, "crashed": True})]
    assert h.move(0, 6, [1.0, 0.0, 0.0], look_msg_id=4)[1]["code"] == "crashed"


def test_the_world_tells_the_robots_to_start_and_stop_and_tokens_vanishing_after_are_not_crashes(
    make: Callable[..., Harness],
) -> None:
    h = make()
    h.token(0, present=True)
    h.control("start")
    assert h.sink.controls == [{"v": 1, "type": "control", "command": "start"}]
    h.token(1, present=False)
    h.clock.t += 7.5  # the default grace: 10 s less the lease, 2.5 s
    h.tick()
    assert h.events()[-1]["kind"] == "crash"
    h.token(2, present=False)  # within its grace when the run stops: robots leaving, no crash
    h.control("stop", reason="stopped")
    assert h.sink.controls[-1] == {"v": 1, "type": "control", "command": "stop"}
    h.token(0, present=False)
    assert [e["kind"] for e in h.events()].count("crash") == 1


def test_stop_writes_run_end_and_refuses_everything_after(make: Callable[..., Harness]) -> None:
    h = make(crashes=(CrashSpec(robot_id=1, at_s=30.0),))
    h.control("start")
    ok, status = h.control("status")
    assert ok
    assert status["pending_crashes"] == 1
    assert status["gathered"] is False
    assert status["diameter"] == pytest.approx(abs(complex(10.0, 5.0)))
    assert status["top_count"] == 1
    ok, bad = h.control("stop", reason="bored")
    assert not ok
    assert bad["code"] == "bad_message"
    ok, reply = h.control("stop", reason="gathered")
    assert ok
    assert reply["reason"] == "gathered"
    assert h.core.stop_requested.is_set()
    events = h.events()
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["reason"] == "gathered"
    assert events[-1]["rejected"] == 1
    assert h.look(0, 3)[1]["code"] == "stopped"
    h.core.shutdown()  # a second end writes nothing
    assert h.events() == events


def test_unknown_robot_token_is_rejected(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    h.token(9, present=True)
    h.token(None, present=True)
    rejected = [e for e in h.events() if e["kind"] == "rejected"]
    assert [(r["robot_id"], r["code"], r["request"]) for r in rejected] == [
        (None, "unknown_robot", "alive"),
        (None, "unknown_robot", "alive"),
    ]
    assert h.core.rejected == 2


def scripted_run(tmp_path: Path, *, log_in_thread: bool) -> bytes:
    h = Harness(tmp_path, log_in_thread=log_in_thread, truncation="random", crashes=(CrashSpec(robot_id=2, at_s=0.7),))
    h.token(0, present=True)
    h.control("start")
    for i in range(6):
        k = i % 3
        h.look(k, 10 * i)
        h.move(k, 10 * i + 1, [2.0, 1.0, 0.5], look_msg_id=10 * i)
        h.clock.t += 0.4
        h.tick()
    h.core.shutdown()
    return (tmp_path / EVENTS_FILE).read_bytes()


def test_the_log_is_the_same_written_in_a_thread_or_inline(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    threaded = scripted_run(tmp_path / "a", log_in_thread=True)
    inline = scripted_run(tmp_path / "b", log_in_thread=False)
    assert threaded == inline
    kinds = [e["kind"] for e in read_events(tmp_path / "a" / EVENTS_FILE)]
    assert {"look", "move_start", "move_end", "crash", "rejected", "run_end"} <= set(kinds)


# ---------------------------------------------------------------- the protocol's authority


def test_a_moving_robot_cannot_look_and_a_move_answers_only_the_latest_look(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    assert h.look(0, 1)[0]
    assert h.look(0, 2)[0]  # a newer Look replaces the first
    ok, err = h.move(0, 3, [2.0, 0.0, 0.0], look_msg_id=1)
    assert (ok, err["code"]) == (False, "stale_look")
    assert h.move(0, 4, [2.0, 0.0, 0.0], look_msg_id=2)[0]  # 1 s at speed 2
    ok, err = h.look(0, 5)  # mid-move
    assert (ok, err["code"]) == (False, "moving")
    h.clock.t += 2.0
    h.tick()
    ok, err = h.move(0, 6, [2.0, 0.0, 0.0], look_msg_id=2)  # a replay of the answered Look
    assert (ok, err["code"]) == (False, "stale_look")
    starts = [e for e in h.events() if e["kind"] == "move_start"]
    assert len(starts) == 1
    assert h.look(0, 7)[0]
    assert h.move(0, 8, [0.0, 0.0, 1.0], look_msg_id=7)[0]
    start = [e for e in h.events() if e["kind"] == "move_start"][-1]
    assert start["from"] == [2.0, 0.0, 0.0]  # the position of its Look
    assert start["to"] == [2.0, 0.0, 1.0]


def test_the_key_names_the_robot_and_the_payload_must_agree(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    ok, err = h.call("handle_look", "look", 1, robot_id=0, msg_id=1)
    assert (ok, err["code"]) == (False, "wrong_robot")
    ok, err = h.call("handle_look", "look", None, robot_id=0, msg_id=1)
    assert (ok, err["code"]) == (False, "unknown_robot")
    ok, err = h.call("handle_look", "look", 7, robot_id=7, msg_id=1)
    assert (ok, err["code"]) == (False, "unknown_robot")
    rejected = [e for e in h.events() if e["kind"] == "rejected"]
    assert [r["robot_id"] for r in rejected] == [1, None, None]  # from the key, never from the payload


@pytest.mark.parametrize("msg_id", [2**63, 2**64 - 1, 2**53 + 1, -1])
def test_a_message_id_out_of_bounds_is_refused_before_anything_changes(
    make: Callable[..., Harness], msg_id: int
) -> None:
    h = make()
    h.control("start")
    assert h.look(0, 1)[0]
    ok, err = h.move(0, msg_id, [1.0, 0.0, 0.0], look_msg_id=1)
    assert (ok, err["code"]) == (False, "bad_message")
    assert not h.core.model.moving[0]
    assert h.move(0, 2, [1.0, 0.0, 0.0], look_msg_id=1)[0]  # the Look is still open: nothing changed
    assert [e["kind"] for e in h.events()].count("decision") == 1


def test_malformed_envelopes_and_huge_payloads_are_refused_with_short_reasons(make: Callable[..., Harness]) -> None:
    import msgpack

    h = make()
    h.control("start")
    payloads = [
        msgpack.packb({"v": 1, "type": []}),
        msgpack.packb({"v": True, "type": "look", "robot_id": 0, "msg_id": 1}),
        msgpack.packb({"v": 1, "type": "look", "robot_id": 0, "msg_id": 1, "pad": "x" * 1_000_000}),
        msgpack.packb({"v": 1, "type": "look", "robot_id": 0, "msg_id": "x" * 3000}),
        msgpack.packb({1: 2}),
        b"\x92\x01",  # truncated
    ]
    for payload in payloads:
        replies: list[tuple[bool, bytes]] = []
        h.core.handle_look(0, payload, lambda ok, data, replies=replies: replies.append((ok, data)))
        ((ok, data),) = replies
        assert not ok
        assert messages.decode(data)["code"] == "bad_message"
    rejected = [e for e in h.events() if e["kind"] == "rejected"]
    assert len(rejected) == len(payloads)
    assert max(len(r["reason"]) for r in rejected) <= 240
    assert max(len(line) for line in (h.dir / EVENTS_FILE).read_bytes().splitlines()) < 2000


def test_a_huge_integer_coordinate_is_refused_not_overflowed(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    assert h.look(0, 1)[0]
    ok, err = h.move(0, 2, [2**64 - 1, 0, 0], look_msg_id=1)
    assert (ok, err["code"]) == (False, "bad_message")


def test_a_handler_bug_is_an_internal_error_reply_counted_in_the_summary(
    make: Callable[..., Harness], monkeypatch: pytest.MonkeyPatch
) -> None:
    from gather3d.metrics import summarize

    h = make()
    h.control("start")

    def broken(*args: Any, **kwargs: Any) -> None:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(h.core.model, "look", broken)
    ok, err = h.look(0, 1)
    assert (ok, err["code"]) == (False, "internal")
    assert h.core.internal_errors == 1
    monkeypatch.undo()
    assert h.look(0, 2)[0]  # the world goes on
    h.control("stop", reason="stopped")
    events = h.events()
    assert events[-1]["internal_errors"] == 1
    assert summarize(events)["internal_errors"] == 1


def test_a_teleport_is_refused_as_too_far_and_the_look_stays_open(make: Callable[..., Harness]) -> None:
    h = make()
    h.control("start")
    assert h.look(0, 1)[0]
    ok, err = h.move(0, 2, [1e12, 0.0, 0.0], look_msg_id=1)
    assert (ok, err["code"]) == (False, "too_far")
    assert not h.core.model.moving[0]
    assert h.move(0, 3, [1.0, 0.0, 0.0], look_msg_id=1)[0]


def test_the_status_diameter_is_the_live_robots_one(make: Callable[..., Harness]) -> None:
    # The progress line shows it as the way to gathering: a crashed robot far away is not on that way.
    h = make(crashes=(CrashSpec(robot_id=1, at_s=1.0),))
    h.control("start")
    assert h.control("status")[1]["diameter"] == pytest.approx(abs(complex(10.0, 5.0)))
    h.clock.t += 2.0
    ok, status = h.control("status")
    assert ok
    assert status["alive"] == [True, False, True]
    assert status["diameter"] == pytest.approx(5.0)


def test_a_robot_back_within_the_grace_just_goes_on(make: Callable[..., Harness]) -> None:
    h = make(unreachable_s=2.0)  # lease 0.5 s, grace 1.5 s
    h.token(1, present=True)
    h.control("start")
    h.token(1, present=False)
    assert h.tick() == pytest.approx(MAX_WAIT_S)
    h.clock.t += 1.4
    assert h.tick() == pytest.approx(0.1)  # the grace's end is the next thing due
    assert h.control("status")[1]["unreachable"] == [1]
    h.token(1, present=True)
    h.clock.t += 5.0
    h.tick()
    (back,) = [e for e in h.events() if e["kind"] == "rejoin"]
    assert (back["robot_id"], back["away_s"], back["crashed"]) == (1, pytest.approx(1.4), False)
    assert not [e for e in h.events() if e["kind"] == "crash"]
    assert h.look(1, 7)[0] is True
    assert h.control("status")[1]["unreachable"] == []


def test_a_robot_unreachable_past_the_grace_crashes_then_and_stays_crashed(make: Callable[..., Harness]) -> None:
    h = make(unreachable_s=2.0)
    h.token(1, present=True)
    h.control("start")
    h.look(1, 3)
    h.move(1, 4, [-4.0, 0.0, 0.0], look_msg_id=3)  # 2 s at speed 2
    h.clock.t += 0.2
    h.token(1, present=False)
    h.clock.t += 3.0  # the crash came due 1.5 s after the token went, mid-move; the look below comes later
    ok, refused = h.look(1, 5)
    assert not ok
    assert refused["code"] == "crashed"
    (crash,) = [e for e in h.events() if e["kind"] == "crash"]
    assert crash["t_s"] == pytest.approx(1.7)
    assert (crash["robot_id"], crash["cause"], crash["mid_move"]) == (1, "killed", True)
    assert crash["pos"] == pytest.approx([10.0 - 2.0 * 1.7, 0.0, 0.0])
    assert h.sink.move_ends == [(1, {"v": 1, "type": "move_end", "robot_id": 1, "msg_id": 4, "crashed": True})]
    h.token(1, present=True)  # its process comes back: it tried, and stays crashed
    ok, refused = h.look(1, 6)
    assert (ok, refused["code"]) == (False, "crashed")
    events = h.events()
    (back,) = [e for e in events if e["kind"] == "rejoin"]
    assert (back["robot_id"], back["away_s"], back["crashed"]) == (1, pytest.approx(3.0), True)
    refusals = [e for e in events if e["kind"] == "rejected" and e["robot_id"] == 1]
    assert [r["code"] for r in refusals] == ["crashed", "crashed"]
    assert h.control("status")[1]["rejected"] == 2


class BlockingSink(Sink):
    """A sink whose ``move_end`` put hangs until released, as a BLOCK put on a congested link does."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()
        self.entered = threading.Event()

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        self.entered.set()
        assert self.release.wait(30.0)
        super().move_end(robot_id, msg_id, crashed=crashed)


def test_a_stalled_publication_stalls_no_request_and_the_order_is_kept(tmp_path: Path) -> None:
    sink = BlockingSink()
    clock = Clock()
    config = RunConfig(run_id="stall", seed=1, positions=POSITIONS, delta=1.0, speed=2.0)
    core = WorldCore(config, out_dir=tmp_path, sink=sink, clock=clock)
    replies: list[tuple[bool, bytes]] = []

    def respond(ok: bool, data: bytes) -> None:
        replies.append((ok, data))

    try:
        core.handle_control(messages.encode("control", command="start"), respond)
        for k in range(3):  # three null moves: three move_ends, the first one stalls the sender
            core.handle_look(k, messages.encode("look", robot_id=k, msg_id=10 + k), respond)
            move = messages.encode(
                "move", robot_id=k, msg_id=20 + k, look_msg_id=10 + k, displacement=[0.0, 0.0, 0.0], case="t"
            )
            core.handle_move(k, move, respond)
        assert sink.entered.wait(10.0)
        served = threading.Event()

        def look_again() -> None:
            core.handle_look(0, messages.encode("look", robot_id=0, msg_id=30), respond)
            served.set()

        threading.Thread(target=look_again, daemon=True).start()
        assert served.wait(10.0), "a Look waited for a stalled publication"
        assert sink.move_ends == []
        sink.release.set()
        core.flush_publications()
        assert [(k, m["msg_id"]) for k, m in sink.move_ends] == [(0, 20), (1, 21), (2, 22)]
        assert all(ok for ok, _ in replies)
    finally:
        sink.release.set()
        core.shutdown()
    assert sink.controls[-1]["command"] == "stop"  # sent before shutdown returned
