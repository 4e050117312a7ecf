"""The event log's guarantees: every kind round-trips, NaN and infinity never reach it, a torn last line is skipped."""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from sim_fixtures import make_config

from gather3d.config import CrashSpec
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENT_KINDS, EVENTS_FILE, EventLogWriter, read_events
from sim.run import run_sim


def test_every_event_kind_the_world_writes_round_trips(tmp_path: Path) -> None:
    # A sim run with a crash mid-way and a robot that will crash after gathering: every kind occurs
    # (rejected: the crashed robot's next Look).
    config = make_config(n=6, scenario="ball", seed=2, crashes=(CrashSpec(robot_id=1, at_s=0.05),))
    run_sim(config, out_dir=tmp_path)
    events = list(read_events(tmp_path / EVENTS_FILE))
    kinds = {e["kind"] for e in events}
    assert kinds == EVENT_KINDS, sorted(EVENT_KINDS - kinds)
    # Read back, written again, read again: the same events, to the last bit.
    copy = tmp_path / "copy.jsonl"
    with EventLogWriter(copy) as writer:
        for e in events:
            fields = {k: v for k, v in e.items() if k not in ("seq", "t_s", "kind")}
            writer.write(e["kind"], t_s=e["t_s"], **fields)
    assert list(read_events(copy)) == events
    assert [e["seq"] for e in events] == list(range(len(events)))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_number_is_refused_and_the_log_keeps_only_whole_lines(tmp_path: Path, bad: float) -> None:
    path = tmp_path / EVENTS_FILE
    with EventLogWriter(path) as writer:
        writer.write("join", t_s=0.0, robot_id=0)
        with pytest.raises(ValueError, match=r"not JSON compliant|Out of range"):
            writer.write("crash", t_s=1.0, robot_id=0, pos=[bad, 0.0, 0.0], cause="plan", mid_move=False)
        with pytest.raises(ValueError, match="finite"):
            writer.write("join", t_s=bad, robot_id=1)
        with pytest.raises(ValueError, match=r"not JSON compliant|Out of range"):
            writer.write("look", t_s=2.0, robot_id=0, snapshot=np.array([[bad, 0.0, 0.0]]))
        writer.write("join", t_s=3.0, robot_id=2)
    events = list(read_events(path))
    assert [(e["seq"], e["robot_id"]) for e in events] == [(0, 0), (1, 2)]
    assert b"NaN" not in path.read_bytes()
    assert b"Infinity" not in path.read_bytes()


def test_a_torn_last_line_is_skipped_and_a_bad_line_elsewhere_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    with EventLogWriter(path) as writer:
        for k in range(3):
            writer.write("join", t_s=0.0, robot_id=k)
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"seq": 3, "t_s": 0.1, "kind": "jo')  # the writer was killed mid-line
    assert [e["robot_id"] for e in read_events(path)] == [0, 1, 2]
    path.write_bytes(whole.replace(b'"robot_id":1', b'"robot_id":1,,'))
    with pytest.raises(ConfigError, match=r"events.jsonl:2: not a JSON event"):
        list(read_events(path))
    path.write_bytes(whole + b'{"seq": 3, "kind": "teleport"}\n')
    with pytest.raises(ConfigError, match=r":4: not a gather3d event"):
        list(read_events(path))


def test_reading_streams_in_memory_independent_of_the_logs_length(tmp_path: Path) -> None:
    def peak_reading(lines: int) -> int:
        path = tmp_path / f"{lines}.jsonl"
        with EventLogWriter(path) as writer:
            for k in range(lines):
                writer.write(
                    "rejected", t_s=float(k), robot_id=None, code="bad_message", reason="x" * 200, request="look"
                )
        tracemalloc.start()
        count = sum(1 for _ in read_events(path))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert count == lines
        return peak

    small, large = peak_reading(1_000), peak_reading(50_000)  # 14 MB of log
    assert large < 2 * small + 200_000, (small, large)
