"""The event log's guarantees: every kind round-trips bit for bit, NaN and infinity never reach it,
a torn last record is skipped, damage elsewhere is an error naming the record, reading streams,
a robot cycle costs a few hundred bytes whatever n, and ``gather3d events`` prints it as JSON Lines."""

from __future__ import annotations

import math
import subprocess
import sys
import tracemalloc
from pathlib import Path

import msgpack
import numpy as np
import orjson
import pytest
from sim_fixtures import make_config

from gather3d.config import CrashSpec
from gather3d.errors import ConfigError
from gather3d.eventlog import (
    EVENT_KINDS,
    EVENTS_FILE,
    LEGACY_EVENTS_FILE,
    LOOK_HERE_CODE,
    MOVE_CODE,
    MOVE_HERE_CODE,
    EventLogWriter,
    Unreadable,
    check_log,
    read_events,
    scan_events,
    to_json_line,
)
from gather3d.events import KINDS
from sim.run import run_sim


def _fields(event: dict) -> dict:
    return {k: v for k, v in event.items() if k not in ("seq", "t_s", "kind")}


ZENOH_ONLY = {"rejoin"}
"""Kinds only the zenoh world writes (robot processes' tokens coming back): round-tripped on their own."""


def test_the_kinds_only_the_zenoh_world_writes_round_trip(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    with EventLogWriter(path) as writer:
        writer.write("rejoin", t_s=3.25, robot_id=4, away_s=0.1 + 0.2, crashed=True)
    (back,) = read_events(path)
    assert {k for k in EVENT_KINDS if k in ZENOH_ONLY} == {back["kind"]}
    assert (back["robot_id"], back["away_s"], back["crashed"], back["t_s"]) == (4, 0.1 + 0.2, True, 3.25)


def test_every_event_kind_the_world_writes_round_trips(tmp_path: Path) -> None:
    # A sim run with a crash mid-way and a robot that will crash after gathering: every kind occurs
    # (rejected: the crashed robot's next Look).
    config = make_config(n=6, scenario="ball", seed=2, crashes=(CrashSpec(robot_id=1, at_s=0.05),))
    run_sim(config, out_dir=tmp_path)
    events = list(read_events(tmp_path / EVENTS_FILE))
    kinds = {e["kind"] for e in events}
    # world_restarted: only a restarted zenoh world writes it (tests/unit/test_world_resume.py reads it back).
    assert kinds == EVENT_KINDS - ZENOH_ONLY - {"world_restarted"}, sorted(EVENT_KINDS - ZENOH_ONLY - kinds)
    assert [e["seq"] for e in events] == list(range(len(events)))
    for e in events:  # every event holds its kind's fields, and optional ones it declares
        spec = next(k for k in KINDS if k.name == e["kind"])
        assert set(spec.names) <= set(_fields(e)) <= set(spec.names) | {n for n, _ in spec.optional}, e["kind"]
    # Read back, written again, read again: the same events, to the last bit; and the same bytes.
    copy = tmp_path / "copy.msgpack"
    with EventLogWriter(copy) as writer:
        for e in events:
            writer.write(e["kind"], t_s=e["t_s"], **_fields(e))
    again = list(read_events(copy))
    assert orjson.dumps(again) == orjson.dumps(events)
    assert copy.read_bytes() == (tmp_path / EVENTS_FILE).read_bytes()
    # The same events through JSON Lines (the older format, and what `gather3d events` prints).
    legacy = tmp_path / LEGACY_EVENTS_FILE
    legacy.write_bytes(b"".join(to_json_line(e) for e in events))
    assert list(read_events(legacy)) == events


def test_a_decision_without_its_move_is_stored_alone(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    decision = {"robot_id": 0, "msg_id": 2, "look_msg_id": 1, "case": "x", "destination": [1.0, 2.0, 3.0]}
    with EventLogWriter(path) as writer:
        writer.write("decision", t_s=0.5, **decision, null_move=False)
        writer.write("join", t_s=0.6, robot_id=1)
        writer.write("decision", t_s=0.7, **decision, null_move=True)
    kinds = [(e["kind"], e["seq"]) for e in read_events(path)]
    assert kinds == [("decision", 0), ("join", 1), ("decision", 2)]
    assert [e["destination"] for e in read_events(path) if e["kind"] == "decision"] == [[1.0, 2.0, 3.0]] * 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_number_is_refused_and_nothing_of_it_is_written(tmp_path: Path, bad: float) -> None:
    path = tmp_path / EVENTS_FILE
    with EventLogWriter(path) as writer:
        writer.write("join", t_s=0.0, robot_id=0)
        with pytest.raises(ValueError, match="finite"):
            writer.write("crash", t_s=1.0, robot_id=0, pos=[bad, 0.0, 0.0], cause="plan", mid_move=False,
                         move_msg_id=None)  # fmt: skip
        with pytest.raises(ValueError, match="finite"):
            writer.write("join", t_s=bad, robot_id=1)
        with pytest.raises(ValueError, match="finite"):
            writer.write("look", t_s=2.0, robot_id=0, msg_id=1, pos=[0.0, 0.0, 0.0], tm=2.0,
                         snapshot=np.array([[bad, 0.0, 0.0]]))  # fmt: skip
        with pytest.raises(ValueError, match="without 'tm'"):
            writer.write("look", t_s=2.0, robot_id=0, msg_id=1, pos=[0.0, 0.0, 0.0])
        with pytest.raises(ValueError, match="unknown fields"):
            writer.write("join", t_s=2.0, robot_id=0, teleport=True)
        with pytest.raises(ValueError, match="unknown event kind"):
            writer.write("teleport", t_s=2.0)
        writer.write("join", t_s=3.0, robot_id=2)
    events = list(read_events(path))
    assert [(e["seq"], e["robot_id"]) for e in events] == [(0, 0), (1, 2)]


def _joins(path: Path, count: int) -> bytes:
    with EventLogWriter(path) as writer:
        for k in range(count):
            writer.write("join", t_s=0.0, robot_id=k)
    return path.read_bytes()


def test_a_torn_last_record_is_skipped_and_damage_elsewhere_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    whole = _joins(path, 3)
    extra = msgpack.packb([1, 0.1, "r", {}, [[0.0, 0.0, 0.0]], 1e-9])
    for cut in range(1, len(extra)):  # the writer was killed anywhere inside its last record
        path.write_bytes(whole + extra[:cut])
        assert [e["robot_id"] for e in read_events(path)] == [0, 1, 2]
    path.write_bytes(whole + msgpack.packb([99, 0.0]) + msgpack.packb([2, 0.0, 3]))
    with pytest.raises(ConfigError, match=r"events.msgpack: record 3: unknown kind code 99"):
        list(read_events(path))
    path.write_bytes(whole + msgpack.packb("hello") + msgpack.packb([2, 0.0, 3]))
    with pytest.raises(ConfigError, match=r"record 3: not a gather3d event"):
        list(read_events(path))
    path.write_bytes(whole + b"\xc1" + msgpack.packb([2, 0.0, 3]))  # 0xc1: never valid msgpack
    with pytest.raises(ConfigError, match=r"record 3: not a gather3d event"):
        list(read_events(path))
    # The tolerant scan (the observer's rebuild) keeps what it can and says where it stopped.
    items = list(scan_events(path))
    assert [type(i).__name__ for i in items] == ["dict"] * 3 + ["Unreadable"]
    assert items[-1].fatal
    path.write_bytes(b'{"seq": 0, "t_s": 0.0, "kind": "join", "robot_id": 0}\n')
    with pytest.raises(ConfigError, match="not a gather3d event log"):
        list(read_events(path))
    with pytest.raises(ConfigError, match="no event log at"):
        list(read_events(tmp_path / "missing.msgpack"))


def test_an_older_json_lines_log_still_reads_with_its_own_guarantees(tmp_path: Path) -> None:
    path = tmp_path / LEGACY_EVENTS_FILE
    whole = b"".join(to_json_line({"seq": k, "t_s": 0.0, "kind": "join", "robot_id": k}) for k in range(3))
    path.write_bytes(whole + b'{"seq": 3, "t_s": 0.1, "kind": "jo')  # the writer was killed mid-line
    assert [e["robot_id"] for e in read_events(path)] == [0, 1, 2]
    path.write_bytes(whole.replace(b'"robot_id":1', b'"robot_id":1,,'))
    with pytest.raises(ConfigError, match=r"events.jsonl:2: not a JSON event"):
        list(read_events(path))
    path.write_bytes(whole + b'{"seq": 3, "kind": "teleport"}\n')
    with pytest.raises(ConfigError, match=r":4: not a gather3d event"):
        list(read_events(path))


def test_appending_to_a_log_continues_its_numbering(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    _joins(path, 3)
    with EventLogWriter(path) as writer:
        assert writer.count == 3
        writer.write("join", t_s=1.0, robot_id=7)
    assert [(e["seq"], e["robot_id"]) for e in read_events(path)] == [(0, 0), (1, 1), (2, 2), (3, 7)]


def test_reading_streams_in_memory_independent_of_the_logs_length(tmp_path: Path) -> None:
    def peak_reading(count: int) -> int:
        path = tmp_path / f"{count}.msgpack"
        with EventLogWriter(path, flush_each=False) as writer:
            for k in range(count):
                writer.write(
                    "rejected", t_s=float(k), robot_id=None, code="bad_message", reason="x" * 200, request="look"
                )
        tracemalloc.start()
        seen = sum(1 for _ in read_events(path))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert seen == count
        return peak

    small, large = peak_reading(1_000), peak_reading(50_000)  # 12 MB of log
    assert large < 2 * small + 200_000, (small, large)


@pytest.mark.parametrize("n", [10, 100])
def test_a_robot_cycle_costs_under_230_bytes_whatever_the_number_of_robots(tmp_path: Path, n: int) -> None:
    # About 200 (version 2: a look and a move leave out the position the log holds; 260 before).
    config = make_config(n=n, scenario="ball", seed=3, truncation="min", delta=0.001)
    result = run_sim(config, out_dir=tmp_path, max_cycles_per_robot=20, write_summary=False)
    cycles = sum(1 for e in read_events(tmp_path / EVENTS_FILE) if e["kind"] == "move_end")
    assert cycles >= 10 * n, result
    size = (tmp_path / EVENTS_FILE).stat().st_size
    assert size / cycles < 230, size / cycles


def _records(path: Path) -> list[list]:
    """The raw records of a binary log after its header."""
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(path.read_bytes())
    return list(unpacker)[1:]


def _move(writer: EventLogWriter, *, robot_id: int, from_: list[float], t_s: float) -> None:
    to = [from_[0] + 1.0, from_[1], from_[2]]
    writer.write("decision", t_s=t_s, robot_id=robot_id, msg_id=2, look_msg_id=1, case="x", destination=to,
                 null_move=False)  # fmt: skip
    writer.write("move_start", t_s=t_s, robot_id=robot_id, msg_id=2, **{"from": from_}, to=to, stop_at=to,
                 requested_distance=1.0, actual_distance=1.0, truncated=False, duration_s=0.5, tm=t_s,
                 t_end_m=t_s + 0.5)  # fmt: skip


def test_looks_and_moves_leave_out_the_position_the_log_already_holds(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    with EventLogWriter(path) as writer:
        writer.write("run_start", t_s=0.0, run_id="r", config={}, positions=[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]],
                     contact_tol=1e-9)  # fmt: skip
        writer.write("look", t_s=0.1, robot_id=1, msg_id=1, pos=[1.0, 2.0, 3.0], tm=0.1)  # where it stands
        writer.write("look", t_s=0.2, robot_id=0, msg_id=1, pos=[-0.0, 0.0, 0.0], tm=0.2)  # == 0.0, not its bits
        writer.write("look", t_s=0.3, robot_id=1, msg_id=3, pos=[1.0, 2.0, 3.5], tm=0.3)  # elsewhere: stored
        _move(writer, robot_id=1, from_=[1.0, 2.0, 3.0], t_s=0.4)
        writer.write("move_end", t_s=0.9, robot_id=1, msg_id=2, pos=[2.0, 2.0, 3.0], distance=1.0, snapped=False,
                     null_move=False)  # fmt: skip
        writer.write("look", t_s=1.0, robot_id=1, msg_id=3, pos=[2.0, 2.0, 3.0], tm=1.0)  # where it ended
        _move(writer, robot_id=1, from_=[2.0, 2.0, 3.5], t_s=1.1)  # not from where it stands: stored
    codes = [r[0] for r in _records(path)]
    assert codes == [1, LOOK_HERE_CODE, 3, 3, MOVE_HERE_CODE, 6, LOOK_HERE_CODE, MOVE_CODE]
    events = list(read_events(path))
    assert [e["pos"] for e in events if e["kind"] == "look"] == [[1.0, 2.0, 3.0], [-0.0, 0.0, 0.0],
                                                                  [1.0, 2.0, 3.5], [2.0, 2.0, 3.0]]  # fmt: skip
    assert math.copysign(1.0, events[2]["pos"][0]) == -1.0
    assert [e["from"] for e in events if e["kind"] == "move_start"] == [[1.0, 2.0, 3.0], [2.0, 2.0, 3.5]]
    assert check_log(path).torn_bytes == 0
    # A writer appending to the log (a restarted world) knows where the robots are from the log itself.
    with EventLogWriter(path) as writer:
        writer.write("look", t_s=2.0, robot_id=1, msg_id=5, pos=[2.0, 2.0, 3.0], tm=2.0)
    assert _records(path)[-1][0] == LOOK_HERE_CODE
    assert list(read_events(path))[-1]["pos"] == [2.0, 2.0, 3.0]


def _log_of_version(path: Path, version: int, *records: list) -> None:
    path.write_bytes(b"".join(msgpack.packb(v) for v in [{"format": "gather3d-events", "version": version}, *records]))


def test_a_version_1_log_still_reads_and_is_not_appended_to(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    _log_of_version(path, 1, [2, 0.0, 5], [3, 0.5, 5, 1, [1.0, 2.0, 3.0], 0.5])
    assert [(e["kind"], e["robot_id"]) for e in read_events(path)] == [("join", 5), ("look", 5)]
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="version 1 log cannot be appended to"):
        EventLogWriter(path)
    with pytest.raises(ConfigError, match="version 1 log cannot be appended to"):
        check_log(path)
    assert path.read_bytes() == before


def test_a_log_of_a_version_this_gather3d_does_not_know_is_refused_clearly(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    _log_of_version(path, 3, [2, 0.0, 5])
    with pytest.raises(ConfigError, match="version 3, which this gather3d does not read"):
        list(read_events(path))


@pytest.mark.parametrize("placed", ["never", "by a move_end whose pos is no point"])
def test_a_look_that_leaves_out_the_position_of_a_robot_not_placed_is_unreadable(tmp_path: Path, placed: str) -> None:
    path = tmp_path / EVENTS_FILE
    before = (
        [] if placed == "never" else [[1, 0.0, "r", {}, [[0.0, 0.0, 0.0]], 1e-9], [6, 0.05, 0, 2, 7, 1.0, False, False]]
    )
    _log_of_version(path, 2, *before, [LOOK_HERE_CODE, 0.1, 0, 1, 0.1], [2, 0.2, 0])
    *_, first, second = scan_events(path)
    assert isinstance(first, Unreadable)
    assert "before the log placed it" in first.reason
    assert not first.fatal  # the reading goes on
    assert second["kind"] == "join"


def test_gather3d_events_prints_the_log_as_json_lines(tmp_path: Path) -> None:
    config = make_config(n=4, scenario="ball", seed=5)
    (tmp_path / "r").mkdir()
    run_sim(config, out_dir=tmp_path / "r")
    events = list(read_events(tmp_path / "r" / EVENTS_FILE))

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "orchestrator", "events", *args]
        return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60, check=False)

    printed = cli("r")
    assert printed.returncode == 0, printed.stderr
    assert [orjson.loads(line) for line in printed.stdout.splitlines()] == events
    moves = cli("r", "--kind", "move_end", "--robot", "2")
    want = [e for e in events if e["kind"] == "move_end" and e["robot_id"] == 2]
    assert [orjson.loads(line) for line in moves.stdout.splitlines()] == want
    assert want
    assert len(cli("r/events.msgpack", "--limit", "5").stdout.splitlines()) == 5
    bad = cli("r", "--kind", "teleport")
    assert bad.returncode == 2
    assert "not an event kind" in bad.stderr
    assert "Traceback" not in bad.stderr
    missing = cli("nowhere")
    assert missing.returncode == 2
    assert "no event log" in missing.stderr
    assert "Traceback" not in missing.stderr
    # A reader that goes away (| head -1) ends it quietly.
    head = subprocess.run(
        f"{sys.executable} -m orchestrator events r | head -1", shell=True, cwd=tmp_path, capture_output=True,
        text=True, timeout=60, check=False,
    )  # fmt: skip
    assert head.stdout.count("\n") == 1
    assert "Traceback" not in head.stderr
    assert "Broken" not in head.stderr
