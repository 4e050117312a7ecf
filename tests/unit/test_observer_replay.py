"""The observer's pure parts: event replay, decision geometry, telemetry matching, the inbox."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import SimRun, frame_events, make_config, simulate, trail_events

from gather3d import messages
from gather3d.config import CrashSpec
from gather3d.errors import ProtocolError
from gather3d.metrics import cycles_per_robot, final_state
from gather3d.replay import looks_with_snapshots
from gather3d.rule import RULES
from observer.decisions import from_look_event, from_telemetry, parse_decision
from observer.live import Inbox
from observer.matching import DecisionMatcher
from observer.state import SwarmState


@pytest.fixture(scope="module")
def crash_run(tmp_path_factory: pytest.TempPathFactory) -> SimRun:
    config = make_config(scenario="cocircular-top", n=9, seed=5, crashes=(CrashSpec(robot_id=7, at_s=0.05),))
    return simulate(tmp_path_factory.mktemp("crash"), config)


@pytest.fixture(scope="module")
def two_top_run(tmp_path_factory: pytest.TempPathFactory) -> SimRun:
    return simulate(tmp_path_factory.mktemp("two"), make_config(scenario="two-top", n=6, seed=2, truncation="min"))


def _decisions_and_looks(
    run: SimRun,
) -> tuple[dict[tuple[int, int], dict], dict[tuple[int, int], tuple[dict, np.ndarray]]]:
    """Decisions by (robot, move msg_id); Looks, with their rebuilt snapshots, by (robot, look msg_id)."""
    decisions = {(e["robot_id"], e["msg_id"]): e for e in run.events if e["kind"] == "decision"}
    looks = {(e["robot_id"], e["msg_id"]): (e, snap) for e, snap in looks_with_snapshots(run.events)}
    return decisions, looks


def test_replay_ends_where_the_event_log_says(crash_run: SimRun) -> None:
    events = crash_run.events
    assert any(e["kind"] == "crash" for e in events), "the fixture should hold a crash"
    state = SwarmState.initial(crash_run.config.positions)
    for e in events:
        state.apply(e)
    pos, alive = final_state(events)
    np.testing.assert_array_equal(state.positions, pos)
    np.testing.assert_array_equal(state.alive, alive)
    assert state.cycles.tolist() == cycles_per_robot(events)
    assert state.ended == "gathered"
    assert state.gathering_point is not None
    assert state.seq_gaps == 0
    m = state.metrics()
    assert m.live_robots == crash_run.config.n_robots - 1
    assert m.diameter_live < 1e-6 * (1.0 + m.diameter)


def test_replay_catches_up_after_lost_events(crash_run: SimRun) -> None:
    # Lose every fourth event: each robot's position is restored by its next event.
    state = SwarmState.initial(crash_run.config.positions)
    for e in crash_run.events:
        if e["seq"] % 4 != 1 or e["kind"] == "run_end":
            state.apply(e)
    pos, _ = final_state(crash_run.events)
    assert state.seq_gaps > 0
    last_seen = {e["robot_id"] for e in crash_run.events[-40:] if "robot_id" in e}
    for k in last_seen:
        np.testing.assert_allclose(state.positions[k], pos[k], atol=1e-12)


def test_changes_mark_frames_and_trail_segments(crash_run: SimRun) -> None:
    state = SwarmState.initial(crash_run.config.positions)
    frames, segments = [], []
    for e in crash_run.events:
        change = state.apply(e)
        if change.positions:
            frames.append(e["seq"])
        if change.segment is not None:
            robot_id, start, end = change.segment
            assert robot_id == e["robot_id"]
            np.testing.assert_array_equal(end, np.array(e["pos"]))
            assert not np.array_equal(start, end)
            segments.append(e["seq"])
    assert frames == [e["seq"] for e in frame_events(crash_run.events)]
    assert segments == [e["seq"] for e in trail_events(crash_run.events)]
    # Null moves change no frame: the swarm cycles on after gathering without redrawing.
    assert any(e["kind"] == "move_start" and e["stop_at"] == e["from"] for e in crash_run.events)
    assert len(frames) < sum(e["kind"] in ("move_start", "move_end") for e in crash_run.events)


@pytest.mark.parametrize("run_name", ["crash_run", "two_top_run"])
def test_recomputed_geometry_equals_the_robots_own(run_name: str, request: pytest.FixtureRequest) -> None:
    run: SimRun = request.getfixturevalue(run_name)
    decisions, looks = _decisions_and_looks(run)
    rule = RULES[run.config.algorithm]
    seen_cases: set[str] = set()
    for msg in run.telemetry:
        decision = decisions[(msg["robot_id"], msg["msg_id"])]
        look, snapshot = looks[(msg["robot_id"], msg["look_msg_id"])]
        live = from_telemetry(msg, pos_at_look=np.array(look["pos"]))
        again = from_look_event(look, rule=rule, destination=np.array(decision["destination"]), snapshot=snapshot)
        scale = max(1.0, float(np.abs(snapshot).max()))
        tol = 1e-7 * scale
        assert live.case == again.case == decision["case"]
        seen_cases.add(live.case)
        np.testing.assert_allclose(live.destination, decision["destination"], atol=tol)
        assert live.top_height == pytest.approx(again.top_height, abs=tol)
        assert len(live.top_positions) == len(again.top_positions)
        assert (live.circle_kind, live.cone_vertex is None, live.triangle_peak is None) == (
            again.circle_kind,
            again.cone_vertex is None,
            again.triangle_peak is None,
        )
        if live.circle_centre is not None:
            assert again.circle_centre is not None
            assert again.circle_radius is not None
            np.testing.assert_allclose(live.circle_centre, again.circle_centre, atol=tol)
            assert live.circle_radius == pytest.approx(again.circle_radius, abs=tol)
        if live.cone_vertex is not None:
            np.testing.assert_allclose(live.cone_vertex, again.cone_vertex, atol=tol)
        if live.triangle_peak is not None:
            np.testing.assert_allclose(live.triangle_peak, again.triangle_peak, atol=tol)
    assert len(seen_cases) >= 3, seen_cases


def test_the_runs_cover_the_geometry(crash_run: SimRun, two_top_run: SimRun) -> None:
    cases = {m["decision"]["case"] for m in crash_run.telemetry + two_top_run.telemetry}
    assert {"to_cone_vertex", "to_triangle_peak", "to_unique_top", "stay_unique_top"} <= cases
    kinds = {m["decision"]["circle"]["kind"] for m in crash_run.telemetry if m["decision"]["circle"]}
    assert "co_circle" in kinds


def test_malformed_telemetry_is_refused() -> None:
    good = {"destination": [0, 0, 1], "case": "to_unique_top", "top_height": 1.0}
    parse_decision(good, robot_id=0, origin=np.zeros(3), source="telemetry")
    for bad in (
        {**good, "destination": [0, float("nan"), 1]},
        {**good, "destination": None},
        {**good, "case": 3},
        {**good, "top_height": "high"},
        {**good, "circle": {"centre": [0, 0], "radius": 1.0, "kind": "co_circle"}},
        {**good, "candidates": [[1e13, 0, 0]]},
        "not a map",
    ):
        with pytest.raises(ProtocolError):
            parse_decision(bad, robot_id=0, origin=np.zeros(3), source="telemetry")


def _feed(matcher: DecisionMatcher, run: SimRun, *, telemetry_first: bool, lose: set[int]) -> list:
    by_key = {(m["robot_id"], m["msg_id"]): m for m in run.telemetry}
    ready = []
    for e in run.events:
        key = (e.get("robot_id"), e.get("msg_id"))
        msg = by_key.get(key) if e["kind"] == "decision" and e["seq"] not in lose else None
        if msg is not None and telemetry_first:
            ready += matcher.on_telemetry(msg)
        ready += matcher.on_event(e)
        if msg is not None and not telemetry_first:
            ready += matcher.on_telemetry(msg)
    return ready + matcher.flush()


@pytest.mark.parametrize("telemetry_first", [True, False])
def test_matcher_pairs_telemetry_in_either_order(crash_run: SimRun, telemetry_first: bool) -> None:
    matcher = DecisionMatcher(RULES["gathering3d"], use_telemetry=True)
    ready = _feed(matcher, crash_run, telemetry_first=telemetry_first, lose=set())
    decisions = [e for e in crash_run.events if e["kind"] == "decision"]
    assert [r.seq for r in sorted(ready, key=lambda r: r.seq)] == [e["seq"] for e in decisions]
    assert all(r.geometry.source == "telemetry" for r in ready)
    assert matcher.counts()["decisions_from_telemetry"] == len(decisions)


def test_matcher_recomputes_decisions_whose_telemetry_is_lost(crash_run: SimRun) -> None:
    decisions = [e for e in crash_run.events if e["kind"] == "decision"]
    lose = {e["seq"] for e in decisions[::3]}
    matcher = DecisionMatcher(RULES["gathering3d"], use_telemetry=True)
    ready = _feed(matcher, crash_run, telemetry_first=False, lose=lose)
    got = {r.seq: r.geometry.source for r in ready}
    assert sorted(got) == [e["seq"] for e in decisions]
    assert {s for s, src in got.items() if src == "recomputed"} == lose
    counts = matcher.counts()
    assert (counts["decisions_recomputed"], counts["decisions_unmatched"]) == (len(lose), 0)


def test_inbox_drops_the_oldest_when_full() -> None:
    inbox = Inbox(3)
    for k in range(5):
        inbox.put("event", bytes([k]))
    assert (inbox.received, inbox.dropped) == (5, 2)
    assert [p for _, p in inbox.take(timeout_s=0.0)] == [b"\x02", b"\x03", b"\x04"]
    assert inbox.take(timeout_s=0.0) == []
    # Bounded in bytes too: three 40-byte payloads do not fit in 100 bytes.
    small = Inbox(100, max_bytes=100)
    for k in range(3):
        small.put("event", bytes([k]) * 40)
    assert small.dropped == 1
    assert [p[0] for _, p in small.take(timeout_s=0.0)] == [1, 2]


def test_inbox_never_drops_run_end_even_when_telemetry_overtakes_it() -> None:
    from gather3d import messages

    inbox = Inbox(3)
    run_end = messages.encode("event", event={"seq": 9, "t_s": 1.0, "kind": "run_end", "reason": "gathered"})
    inbox.put("event", messages.encode("event", event={"seq": 8, "t_s": 0.9, "kind": "join", "robot_id": 0}))
    inbox.put("event", run_end)
    for k in range(10):  # telemetry sent earlier arrives late, and floods the inbox
        inbox.put("telemetry", bytes([k]))
    items = inbox.take(timeout_s=0.0)
    assert items[-1] == ("event", run_end)
    assert [p for c, p in items[:-1]] == [b"\x07", b"\x08", b"\x09"]
    assert (inbox.received, inbox.dropped) == (12, 8)
    assert inbox.empty()


def test_live_observer_skips_malformed_messages(tmp_path: Path, crash_run: SimRun) -> None:
    from observer.live import LiveObserver
    from observer.recording import SwarmRecorder, open_recording

    rec = open_recording(tmp_path / "r.rrd", run_id="bad-input")
    recorder = SwarmRecorder(rec, initial_positions=np.array(crash_run.config.positions), robot_radius=0.05)
    live = LiveObserver(
        recorder=recorder, matcher=DecisionMatcher(RULES["gathering3d"], use_telemetry=True), inbox=Inbox(8)
    )
    live.handle("event", b"\xc1 not msgpack")
    live.handle("event", messages.encode("event", event="not a map"))
    live.handle("telemetry", messages.encode("event", event={}))  # not a decision
    live.handle("event", messages.encode("event", event=crash_run.events[0]))
    rec.flush()
    rec.disconnect()
    assert (live.malformed, live.events) == (3, 1)


def test_matcher_waits_for_telemetry_wait_s_then_recomputes(crash_run: SimRun) -> None:
    matcher = DecisionMatcher(RULES["gathering3d"], use_telemetry=True, wait_s=2.0)
    first = next(e for e in crash_run.events if e["kind"] == "decision")
    ready = []
    for e in crash_run.events[: first["seq"] + 1]:
        ready += matcher.on_event(e, now_s=10.0)
    assert (ready, matcher.waiting) == ([], 1)
    assert matcher.expire(11.9) == []
    # Still behind (telemetry may be queued, unread): not late yet.
    assert matcher.expire(12.0, caught_up=False) == []
    late = matcher.expire(12.0)
    assert [(r.seq, r.geometry.source) for r in late] == [(first["seq"], "recomputed")]
    assert matcher.waiting == 0
    # Its telemetry, arriving after all, is not logged twice.
    msg = next(m for m in crash_run.telemetry if m["msg_id"] == first["msg_id"] and m["robot_id"] == first["robot_id"])
    assert matcher.on_telemetry(msg) == []


def test_a_stopped_observer_drains_within_its_budget_and_counts_what_it_skipped(
    tmp_path: Path, crash_run: SimRun
) -> None:
    from observer.live import LiveObserver
    from observer.recording import SwarmRecorder, open_recording

    def observer_with_queue() -> tuple[LiveObserver, Any]:
        rec = open_recording(tmp_path / f"r{len(list(tmp_path.iterdir()))}.rrd", run_id="behind")
        recorder = SwarmRecorder(rec, initial_positions=np.array(crash_run.config.positions), robot_radius=0.05)
        inbox = Inbox(len(crash_run.events) + 1)
        for e in crash_run.events:
            inbox.put("event", messages.encode("event", event=e))
        matcher = DecisionMatcher(RULES["gathering3d"], use_telemetry=False)
        live = LiveObserver(recorder=recorder, matcher=matcher, inbox=inbox)
        return live, rec

    behind, rec = observer_with_queue()
    behind.finish(budget_s=0.0)  # stopped (SIGTERM) before it caught up, its budget spent
    assert behind.skipped_at_stop == len(crash_run.events)
    assert behind.stats()["skipped_at_stop"] == len(crash_run.events)
    assert behind.events == 0
    caught_up, rec2 = observer_with_queue()
    caught_up.finish()
    assert (caught_up.skipped_at_stop, caught_up.events) == (0, len(crash_run.events))
    for r in (rec, rec2):
        r.flush()
        r.disconnect()
