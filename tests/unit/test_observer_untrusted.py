"""The observer survives any malformed input: refused before it changes anything, counted by category.

The inputs are a real run (sim engine) and the catalogues of tests/untrusted_inputs.py: every
message of the run with one thing wrong. Also: bug-level exceptions are caught per message,
counted and logged once per kind; a rebuild from a damaged event log skips and counts its bad
lines; and a fuzz of field values never raises.
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from untrusted_inputs import (
    HUGE,
    MANY,
    ValidRun,
    hostile_events,
    hostile_telemetry,
    robot_rows,
    valid_run,
)

from gather3d import messages
from gather3d.errors import ProtocolError
from gather3d.eventlog import EVENT_KINDS, LEGACY_EVENTS_FILE, events_path, read_events, to_json_line
from gather3d.rule import RULES
from observer import untrusted
from observer.live import EVENT, MAX_KEPT, TELEMETRY, Inbox, LiveObserver
from observer.matching import DecisionMatcher
from observer.rebuild import rebuild_recording
from observer.recording import SwarmRecorder, open_recording
from observer.untrusted import FIELDS, OPTIONAL, Faults, check_event, message_limit


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> ValidRun:
    return valid_run(tmp_path_factory.mktemp("valid"))


class Observed:
    """A live observer on a Rerun file, fed by hand."""

    def __init__(self, run: ValidRun, path: Path) -> None:
        self.rec = open_recording(path, run_id=run.config.run_id)
        initial = np.array(run.config.positions)
        recorder = SwarmRecorder(self.rec, initial_positions=initial, robot_radius=0.05)
        self.faults = Faults()
        matcher = DecisionMatcher(RULES[run.config.algorithm], use_telemetry=True, faults=self.faults)
        self.live = LiveObserver(recorder=recorder, matcher=matcher, inbox=Inbox(64), keys=run.keys, faults=self.faults)
        self.keys = run.keys

    def play(self, items: list[tuple[str, dict[str, Any]]]) -> None:
        for channel, msg in items:
            if channel == "event":
                self.live.handle(EVENT, messages.encode("event", event=msg))
            else:
                self.live.handle(self.keys.telemetry(msg["robot_id"]), messages.encode("decision", **msg))

    def snapshot(self) -> tuple[Any, ...]:
        """Everything a message could change."""
        s, r, m = self.live.recorder.state, self.live.recorder, self.live.matcher
        arrays = tuple(a.copy().tobytes() for a in (s.positions, s.alive, s.moving, s.cycles))
        return (*arrays, s.last_seq, s.seq_gaps, s.ended, s.gathering_point is None, r.frames, r.decisions,
                m.waiting, tuple(sorted(m.counts().items())), self.live.events, self.live.telemetry)  # fmt: skip

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


@pytest.fixture
def observed(run: ValidRun, tmp_path: Path) -> Iterator[Observed]:
    o = Observed(run, tmp_path / "live.rrd")
    try:
        yield o
    finally:
        o.close()


def test_the_checks_know_every_event_kind_and_pass_every_event_of_a_real_run(run: ValidRun) -> None:
    assert set(FIELDS) == EVENT_KINDS
    for e in run.events:
        clean = check_event(e, n_robots=run.n)
        kept = ("seq", "t_s", "kind", *FIELDS[e["kind"]], *(k for k in OPTIONAL.get(e["kind"], {}) if k in e))
        assert clean == {k: e[k] for k in kept}
        assert "snapshot" not in e  # a look carries its model time instead; the snapshot is rebuilt
    for m in run.telemetry:
        payload = messages.encode("decision", **m)
        assert untrusted.telemetry_message(payload, n_robots=run.n, sender=m["robot_id"]) == m
    # The largest message anyone sends is far below the bound.
    biggest = max(len(messages.encode("event", event=e)) for e in run.events)
    assert biggest < message_limit(run.n) / 4


def test_every_hostile_event_is_refused_and_changes_nothing(run: ValidRun, observed: Observed) -> None:
    order = run.play_order()
    half = len(order) // 2
    observed.play(order[:half])
    before = observed.snapshot()
    hostile = hostile_events(run)
    for label, payload in hostile:
        refused = observed.faults.counts()["malformed_events"]
        observed.live.handle(EVENT, payload)
        assert observed.faults.counts()["malformed_events"] == refused + 1, label
        assert observed.snapshot() == before, label
    observed.play(order[half:])
    counts = observed.live.stats()
    assert (counts["malformed_events"], counts["malformed"], counts["internal_errors"]) == (len(hostile),) * 2 + (0,)
    assert counts["events"] == len(run.events)
    assert counts["seq_gaps"] == 0
    assert counts["ended"] == run.events[-1]["reason"]
    assert counts["decisions_from_telemetry"] == len(run.telemetry)


def test_every_hostile_telemetry_message_is_refused_and_changes_nothing(run: ValidRun, observed: Observed) -> None:
    # The hostile messages copy a real decision's robot and msg id, and come before the real one.
    order = run.play_order()
    target = run.telemetry[len(run.telemetry) // 2]
    cut = next(i for i, (c, m) in enumerate(order) if c == "telemetry" and m is target)
    observed.play(order[:cut])
    before = observed.snapshot()
    hostile = hostile_telemetry(run)
    for label, key, payload in hostile:
        refused = observed.faults.counts()["malformed_telemetry"]
        observed.live.handle(key, payload)
        assert observed.faults.counts()["malformed_telemetry"] == refused + 1, label
        assert observed.snapshot() == before, label
    observed.play(order[cut:])
    counts = observed.live.stats()
    assert (counts["malformed_telemetry"], counts["malformed_events"]) == (len(hostile), 0)
    assert counts["internal_errors"] == 0
    assert counts["decisions_from_telemetry"] == len(run.telemetry)
    assert counts["telemetry"] == len(run.telemetry)


def test_telemetry_of_an_unknown_sender_is_checked_too(run: ValidRun, observed: Observed) -> None:
    m = run.telemetry[0]
    observed.live.handle(TELEMETRY, messages.encode("decision", **{**m, "robot_id": run.n}))
    observed.live.handle("gather3d/run/another-run/robot/1/decision", messages.encode("decision", **m))
    observed.live.handle(f"{run.keys.prefix}/robot/{m['robot_id']}/alive", messages.encode("decision", **m))
    observed.live.handle(TELEMETRY, messages.encode("decision", **m))
    assert (observed.faults.counts()["malformed_telemetry"], observed.live.telemetry) == (3, 1)


def test_points_lists_are_bounded_by_the_robots(run: ValidRun) -> None:
    look = run.first("look")
    n = run.n
    assert check_event({**look, "snapshot": [look["pos"]] * n}, n_robots=n)["snapshot"] == [look["pos"]] * n
    with pytest.raises(ProtocolError, match=r"holds 7 points \(at most 6\)"):
        check_event({**look, "snapshot": [look["pos"]] * (n + 1)}, n_robots=n)
    # Under the size bound (5 points of 1e5 robots' worth would not be): refused by count, not size.
    payload = messages.encode("event", event={**look, "snapshot": [look["pos"]] * (n + 1)})
    assert len(payload) < message_limit(n)
    with pytest.raises(ProtocolError, match="at most"):
        untrusted.event_message(payload, n_robots=n)
    big = messages.encode("event", event={**look, "snapshot": [look["pos"]] * MANY})
    with pytest.raises(ProtocolError, match="bytes"):
        untrusted.event_message(big, n_robots=n)


@pytest.mark.parametrize(
    ("value", "reason"),
    [("04", "robot id"), (-1, "robot id"), (HUGE, "robot id"), (10**30, "robot id"), (True, "robot id"),
     (6, r"\[0, 5\]"), (None, "robot id")],
)  # fmt: skip
def test_robot_ids_must_be_ints_of_the_run(run: ValidRun, value: Any, reason: str) -> None:
    with pytest.raises(ProtocolError, match=reason):
        check_event({**run.first("move_end"), "robot_id": value}, n_robots=run.n)


def test_a_rejected_event_may_name_no_robot(run: ValidRun) -> None:
    rejected = {**run.first("rejected"), "robot_id": None}
    assert check_event(rejected, n_robots=run.n)["robot_id"] is None


def test_a_bug_while_handling_a_message_is_counted_and_logged_once(
    run: ValidRun, observed: Observed, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = observed.live.recorder
    log_event = recorder.log_event

    def failing_on_looks(event: dict[str, Any]) -> Any:
        if event["kind"] == "look":
            raise RuntimeError("a bug in the recorder")
        return log_event(event)

    monkeypatch.setattr(recorder, "log_event", failing_on_looks)
    caplog.set_level(logging.DEBUG, logger="observer")
    observed.play(run.play_order())
    looks = sum(e["kind"] == "look" for e in run.events)
    counts = observed.live.stats()
    assert counts["internal_errors"] == looks
    assert counts["events"] == len(run.events)
    assert counts["ended"] == run.events[-1]["reason"]  # the observer went on to the end
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1
    assert "handling events: RuntimeError" in errors[0].getMessage()
    tracebacks = [r for r in caplog.records if r.exc_info is not None]
    assert len(tracebacks) == 1
    assert tracebacks[0].levelno == logging.DEBUG


def test_a_bug_in_the_checks_or_the_rule_is_counted_not_raised(
    run: ValidRun, observed: Observed, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(payload: bytes, *, n_robots: int) -> Any:
        raise KeyError("a bug in the checks")

    monkeypatch.setattr(untrusted, "event_message", broken)
    observed.live.handle(EVENT, messages.encode("event", event=run.events[0]))
    assert observed.faults.internal == {"checking events: KeyError": 1}

    def rule(points: Any, *, self_index: int) -> Any:
        raise ZeroDivisionError("a bug in the rule")

    faults = Faults()
    matcher = DecisionMatcher(rule, use_telemetry=False, faults=faults)
    ready = [r for e in run.events for r in matcher.on_event(e)]
    assert ready == []
    decisions = sum(e["kind"] == "decision" for e in run.events)
    assert faults.internal == {"recomputing a decision: ZeroDivisionError": decisions}
    # Without a Faults the matcher stays a pure function: the bug propagates.
    with pytest.raises(ZeroDivisionError):
        _feed(DecisionMatcher(rule, use_telemetry=False), run)


def _feed(matcher: DecisionMatcher, run: ValidRun) -> None:
    for e in run.events:
        matcher.on_event(e)


def test_a_flood_of_fake_run_ends_cannot_grow_the_inbox_past_its_bounds() -> None:
    inbox = Inbox(3)
    for k in range(100):
        inbox.put(EVENT, b"run_end" + bytes([k]))
    items = inbox.take(timeout_s=0.0)
    assert len(items) == 3 + MAX_KEPT
    assert inbox.dropped == 100 - len(items)


def test_faults_log_the_first_refusal_of_a_category_at_warning(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG, logger="observer")
    faults = Faults()
    for _ in range(3):
        faults.refuse("events", "bad")
    faults.refuse("telemetry", "bad")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert faults.counts() == {
        "malformed": 4,
        "malformed_events": 3,
        "malformed_telemetry": 1,
        "malformed_liveliness": 0,
        "internal_errors": 0,
    }
    with pytest.raises(ValueError, match="unknown category"):
        faults.refuse("state", "bad")


def _bad_lines(run: ValidRun) -> list[bytes]:
    look = run.first("look")
    line = json.dumps(look)
    return [
        b"not json at all",
        b"[1, 2, 3]",
        b'{"v": 1, "type": []}',
        json.dumps({**look, "kind": "teleport"}).encode(),
        line.replace(json.dumps(look["pos"]), "[NaN, 0.0, 0.0]").encode(),  # the stdlib reads NaN
        line.replace(json.dumps(look["pos"]), "[1e400, 0.0, 0.0]").encode(),  # and 1e400 as infinity
        json.dumps({**look, "robot_id": 10**30}).encode(),
        json.dumps({**look, "robot_id": "04"}).encode(),
        json.dumps({**look, "robot_id": True}).encode(),
        json.dumps({**look, "t_s": 1e300}).encode(),
        json.dumps({**look, "snapshot": [look["pos"]] * (run.n + 1)}).encode(),
        json.dumps({**look, "snapshot": [look["pos"]] * MANY}).encode(),
        json.dumps({**look, "pad": "x" * 2**20}).encode(),
        b'{"seq": 1, "kind": "look", "robot_id": 0, "pad": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
        b'{"seq": ' + b"9" * 5000 + b', "kind": "join"}',  # more digits than Python reads
        b'{"seq": 3, "kind": "join", "robot_id": 0, "t_s": 0.0, "bad": "\xff\xfe"}',  # not UTF-8
        json.dumps({**run.first("run_end"), "reason": []}).encode(),
    ]


def test_a_rebuild_skips_and_counts_bad_lines(run: ValidRun, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    clean = rebuild_recording(run.run_dir, out=tmp_path / "clean.rrd")
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    shutil.copy(run.run_dir / "config.json", damaged / "config.json")
    # A log of the older JSON Lines format, which the reader still takes line by line.
    lines = [to_json_line(e).rstrip(b"\n") for e in read_events(events_path(run.run_dir))]
    bad = _bad_lines(run)
    mixed: list[bytes] = []
    for k, line in enumerate(lines):
        mixed.append(line)
        if k % 7 == 3 and bad:
            mixed.append(bad.pop())
    assert not bad, "the log is long enough to hold every bad line"
    # A torn last line (a killed writer) is skipped without being counted.
    (damaged / LEGACY_EVENTS_FILE).write_bytes(b"\n".join(mixed) + b'\n{"seq": 99999, "t_s": 1.0, "ki')
    caplog.set_level(logging.WARNING, logger="observer")
    stats = rebuild_recording(damaged, out=tmp_path / "damaged.rrd")
    assert (stats.malformed_events, stats.internal_errors) == (len(_bad_lines(run)), 0)
    assert (stats.events, stats.frames, stats.decisions) == (clean.events, clean.frames, clean.decisions)
    assert robot_rows(tmp_path / "damaged.rrd") == robot_rows(tmp_path / "clean.rrd")
    assert any(f"skipped {stats.malformed_events} malformed line(s)" in r.getMessage() for r in caplog.records)


def test_a_clean_rebuild_logs_nothing(run: ValidRun, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    stats = rebuild_recording(run.run_dir, out=tmp_path / "r.rrd")
    assert (stats.events, stats.malformed_events, stats.internal_errors) == (len(run.events), 0, 0)
    assert caplog.records == []


_leaves = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.binary(max_size=8)
)
_values = st.recursive(
    _leaves,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=20,
)


@given(data=st.data())
def test_any_field_value_is_refused_or_accepted_never_raised(
    data: st.DataObject, run: ValidRun, tmp_path_factory: pytest.TempPathFactory
) -> None:
    o = Observed(run, tmp_path_factory.mktemp("fuzz") / "f.rrd")
    try:
        event = data.draw(st.sampled_from(run.events[:40]))
        name = data.draw(st.sampled_from(sorted(event)))
        o.live.handle(EVENT, messages.encode("event", event={**event, name: data.draw(_values)}))
        m = data.draw(st.sampled_from(run.telemetry[:10]))
        part = data.draw(st.sampled_from(sorted(m["decision"])))
        msg = {**m, "decision": {**m["decision"], part: data.draw(_values)}}
        o.live.handle(run.keys.telemetry(m["robot_id"]), messages.encode("decision", **msg))
        o.live.handle(EVENT, messages.encode("event", event=data.draw(_values)))
        o.live.handle(EVENT, data.draw(st.binary(max_size=64)))
        assert o.faults.internal_errors == 0
    finally:
        o.close()
