"""Recordings rebuilt from event logs, read back with Rerun's own reader."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import (
    SimRun,
    frame_events,
    labelled_rows,
    make_config,
    rrd_entities,
    rrd_rows,
    simulate,
    trail_events,
)

from gather3d.config import CrashSpec
from gather3d.errors import ConfigError
from gather3d.geometry import diameter
from gather3d.metrics import final_state
from observer.rebuild import rebuild_recording
from observer.state import SwarmState


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> SimRun:
    config = make_config(
        scenario="cocircular-top", n=9, seed=11, truncation="random", crashes=(CrashSpec(robot_id=1, at_s=0.2),)
    )
    sim = simulate(tmp_path_factory.mktemp("rec"), config)
    rebuild_recording(sim.run_dir)
    return sim


def test_recording_has_every_entity(run: SimRun) -> None:
    entities = rrd_entities(run.run_dir / "recording.rrd")
    expected = {
        "/world",
        "/world/robots",
        "/world/trails",
        "/world/gathering_point",
        "/events",
        "/world/decision/top_plane",
        "/world/decision/points",
        "/world/decision/lines",
        "/metrics/diameter/all",
        "/metrics/diameter/live",
        "/metrics/distinct_positions",
        "/metrics/top_plane_positions",
        "/metrics/top_height",
        "/metrics/cycles_done",
        "/metrics/live_robots",
    }
    assert expected <= entities, expected - entities


def test_every_frame_holds_the_replayed_positions(run: SimRun) -> None:
    rows = rrd_rows(run.run_dir / "recording.rrd", "/world/robots", "Points3D:positions")
    expected = frame_events(run.events)
    assert [seq for seq, _ in rows] == [e["seq"] for e in expected]
    state = SwarmState.initial(run.config.positions)
    by_seq = dict(rows)
    for e in run.events:
        state.apply(e)
        if e["seq"] in by_seq:
            # Rerun stores positions as float32.
            np.testing.assert_allclose(np.array(by_seq[e["seq"]]), state.positions, rtol=1e-6, atol=1e-6)
    final, alive = final_state(run.events)
    np.testing.assert_allclose(np.array(rows[-1][1]), final, rtol=1e-6, atol=1e-6)
    classes = rrd_rows(run.run_dir / "recording.rrd", "/world/robots", "Points3D:class_ids")
    assert np.array_equal(np.array(classes[-1][1]) == 2, ~alive)


def test_trails_add_one_segment_per_move(run: SimRun) -> None:
    rows = rrd_rows(run.run_dir / "recording.rrd", "/world/trails", "LineStrips3D:strips")
    moves = trail_events(run.events)
    assert [seq for seq, _ in rows] == [e["seq"] for e in moves]
    assert all(len(strips) == 1 and len(strips[0]) == 2 for _, strips in rows)
    for (_, strips), e in zip(rows, moves, strict=True):
        np.testing.assert_allclose(strips[0][1], e["pos"], rtol=1e-6, atol=1e-6)


def test_metrics_and_decisions_follow_the_log(run: SimRun) -> None:
    path = run.run_dir / "recording.rrd"
    live = rrd_rows(path, "/metrics/live_robots", "Scalars:scalars", timeline="time")
    assert live[0][1] == [run.config.n_robots]
    assert live[-1][1] == [run.config.n_robots - 1]
    diam = rrd_rows(path, "/metrics/diameter/all", "Scalars:scalars", timeline="time")
    assert diam[0][1][0] == pytest.approx(diameter(np.array(run.config.positions)))
    cycles = [v[0] for _, v in rrd_rows(path, "/metrics/cycles_done", "Scalars:scalars", timeline="time")]
    assert cycles == sorted(cycles)
    assert cycles[-1] == sum(e["kind"] == "move_end" for e in run.events)
    decisions = [e for e in run.events if e["kind"] == "decision"]
    points = labelled_rows(path, "/world/decision/points", "Points3D")
    assert [s for s, _ in points] == [e["seq"] for e in decisions]
    for (_, parts), e in zip(points, decisions, strict=True):
        np.testing.assert_allclose(parts["target"], [e["destination"]], rtol=1e-6, atol=1e-6)
        assert [k for k in parts if k.startswith("robot ")] == [f"robot {e['robot_id']}: {e['case']}"]
        assert ("V" in parts) == (e["case"] == "to_cone_vertex")
    lines = labelled_rows(path, "/world/decision/lines", "LineStrips3D")
    assert any("S: circle of co-circularity" in parts for _, parts in lines)
    assert any("45-degree cone" in parts for _, parts in lines)


def test_rebuild_refuses_a_directory_without_a_log(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no event log"):
        rebuild_recording(tmp_path)
    with pytest.raises(ConfigError, match="not a run directory"):
        rebuild_recording(tmp_path / "missing")


def test_the_figures_are_plotted_against_seconds_not_event_numbers(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    sim = simulate(tmp_path / "run", make_config(n=6, scenario="ball", seed=2))
    rebuild_recording(sim.run_dir)
    timelines: dict[str, set[str]] = {}
    for chunk in RrdReader(sim.run_dir / "recording.rrd").stream().to_chunks():
        names = set(chunk.to_record_batch().schema.names)
        timelines.setdefault(chunk.entity_path, set()).update(n for n in ("seq", "time") if n in names)
    metrics = {path: tl for path, tl in timelines.items() if path.startswith("/metrics/")}
    assert metrics, sorted(timelines)
    assert all(tl == {"time"} for tl in metrics.values() if tl), metrics
    assert timelines["/world/robots"] >= {"seq", "time"}


def test_at_the_gathering_the_last_decision_is_cleared_so_one_label_is_left_there(tmp_path: Path) -> None:
    from observer.legibility import MAX_SHOWN_IDS

    sim = simulate(tmp_path / "run", make_config(n=6, scenario="ball", seed=2))
    rebuild_recording(sim.run_dir)
    clears = rrd_rows(sim.run_dir / "recording.rrd", "/world/decision", "Clear:is_recursive")
    assert clears == [(e["seq"], [True]) for e in sim.events if e["kind"] == "gathered"]
    # The robots' ids are drawn beside them in a swarm this small (set once, with the first frame).
    assert sim.config.n_robots <= MAX_SHOWN_IDS
    shown = rrd_rows(sim.run_dir / "recording.rrd", "/world/robots", "Points3D:show_labels")
    assert [v for _, v in shown] == [[True]]


def _static_text(path: Path, entity: str) -> list[str]:
    """The static ``TextDocument:text`` values logged at ``entity``."""
    from rerun.chunk import RrdReader

    out: list[str] = []
    for chunk in RrdReader(path).stream().filter(content=entity, is_static=True).to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and "TextDocument:text" in batch.schema.names:
            out += [v[0] for v in batch.column("TextDocument:text").to_pylist() if v]
    return out


def test_the_recording_holds_the_runs_parameters_as_a_document(run: SimRun) -> None:
    from observer.run_config import run_parameters

    texts = _static_text(run.run_dir / "recording.rrd", "/parameters")
    assert len(texts) == 1
    text = texts[0]
    assert run_parameters(run.config) in text  # the report's line, one implementation
    rows = ["| scenario | cocircular-top |", "| robots | 9 |", "| seed | 11 |", "| truncation | random |"]
    rows += ["| algorithm | gathering3d |", "| scheduler | async |", "| crash plan | 1 crash(es): 1@0.2s |"]
    for row in rows:
        assert row in text, (row, text)


def test_the_event_list_holds_exactly_the_events_up_to_each_instant(run: SimRun) -> None:
    path = run.run_dir / "recording.rrd"
    told = [e for e in run.events if e["kind"] in ("run_start", "crash", "rejected", "gathered", "run_end")]
    docs = rrd_rows(path, "/event_list", "TextDocument:text", timeline="time")
    rows = rrd_rows(path, "/events", "TextLog:text", timeline="time")
    assert [t for t, _ in docs] == [t for t, _ in rows] == [round(e["t_s"] * 1e9) for e in told]
    for k, (_, value) in enumerate(docs):
        items = value[0].splitlines()
        assert len(items) == k + 1, items  # every event so far, none to come
        assert items[0].startswith(f"- {told[k]['t_s']:.3f} s: ")  # the newest first
    first = docs[0][1][0]
    assert "started with 9 robots" in first
    assert "gathered" not in first
    last = docs[-1][1][0]
    for told_here in ("started", "crashed", "gathered at", "run ended"):
        assert told_here in last


def _last_event_list(tmp_path: Path, events: list[dict[str, object]], *, n: int) -> str:
    """The ``event_list`` document after a recorder of ``n`` robots (ball) logged a run_start and ``events``."""
    import rerun as rr

    from observer.recording import SwarmRecorder

    config = make_config(n=n, scenario="ball", seed=1)
    rec = rr.RecordingStream("gather3d-test", recording_id=tmp_path.name)
    rec.save(tmp_path / "r.rrd")
    recorder = SwarmRecorder(rec, initial_positions=np.array(config.positions), robot_radius=0.05)
    recorder.log_event({"seq": 0, "t_s": 0.0, "kind": "run_start", "run_id": "r", "positions": config.positions})
    for event in events:
        recorder.log_event(event)
    rec.flush()
    rec.disconnect()
    return str(rrd_rows(tmp_path / "r.rrd", "/event_list", "TextDocument:text", timeline="time")[-1][1][0])


def test_the_event_list_keeps_the_latest_events_and_counts_the_rest(tmp_path: Path) -> None:
    from observer.recording import MAX_LISTED_EVENTS

    bad = [
        {"seq": k + 1, "t_s": 0.01 * (k + 1), "kind": "rejected", "robot_id": 1, "code": "bad", "reason": f"*x_{k}"}
        for k in range(MAX_LISTED_EVENTS + 5)
    ]
    last = _last_event_list(tmp_path, bad, n=4)
    items = [line for line in last.splitlines() if line.startswith("- ")]
    assert len(items) == MAX_LISTED_EVENTS
    assert items[0].endswith(f"\\*x\\_{MAX_LISTED_EVENTS + 4}")  # newest first, Markdown escaped
    assert "and 6 earlier event(s)" in last


def test_robot_ids_do_not_pile_up_where_robots_meet(tmp_path: Path) -> None:
    sim = simulate(tmp_path / "run", make_config(n=6, scenario="ball", seed=2))
    rebuild_recording(sim.run_dir)
    path = sim.run_dir / "recording.rrd"
    labels = rrd_rows(path, "/world/robots", "Points3D:labels")
    assert labels[0][1] == [f"robot {k}" for k in range(6)]
    # Gathered: the gathering point's label says how many robots are there, theirs are gone.
    assert labels[-1][1] == [""] * 6
    gathered = rrd_rows(path, "/world/gathering_point", "Points3D:labels")
    assert gathered == [(next(e["seq"] for e in sim.events if e["kind"] == "gathered"), ["gathering point (6 robots)"])]
    # While a decision is shown, its robot's id gives way to the decision's own label.
    decisions = [e for e in sim.events if e["kind"] == "decision"]
    by_seq = dict(labels)
    for e in decisions:
        assert by_seq[e["seq"]][e["robot_id"]] == "", (e["seq"], by_seq[e["seq"]])


def test_a_large_swarm_keeps_its_ids_for_hover_only(tmp_path: Path) -> None:
    from observer.legibility import MAX_SHOWN_IDS

    n = MAX_SHOWN_IDS + 5
    sim = simulate(tmp_path / "run", make_config(n=n, scenario="ball", seed=2), max_events=2000)
    rebuild_recording(sim.run_dir)
    path = sim.run_dir / "recording.rrd"
    assert [v for _, v in rrd_rows(path, "/world/robots", "Points3D:labels")] == [[f"robot {k}" for k in range(n)]]
    assert [v for _, v in rrd_rows(path, "/world/robots", "Points3D:show_labels")] == [[False]]


def test_id_labels_give_one_label_per_point() -> None:
    from observer.legibility import id_labels

    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [2, 0, 0], [2, 0, 0], [2, 0, 0], [2, 0, 0], [5, 5, 5.0]])
    assert id_labels(pts) == ["robots 0, 2", "robot 1", "", "4 robots", "", "", "", "robot 7"]
    assert id_labels(pts, taken=[np.array([1.0, 0.0, 0.01])], near=0.05)[1] == ""
    assert id_labels(pts, taken=[np.array([1.0, 0.0, 0.1])], near=0.05)[1] == "robot 1"


def test_points_in_the_event_list_carry_no_rounding_noise(tmp_path: Path) -> None:
    gathered = {"seq": 1, "t_s": 0.5, "kind": "gathered", "point": [-8.881784197001252e-16, 2.5e-17, 3.0]}
    last = _last_event_list(tmp_path, [gathered], n=3)
    assert last.splitlines()[0] == "- 0.500 s: gathered at (0, 0, 3)"


def test_a_robot_back_is_described_in_the_recordings_event_text() -> None:
    from observer.recording import _describe

    back = {"seq": 9, "t_s": 2.0, "kind": "rejoin", "robot_id": 3, "away_s": 1.25, "crashed": False}
    assert _describe(back, scale=1.0) == "robot 3 is back after 1.25 s: goes on"
    assert (
        _describe({**back, "away_s": 12.0, "crashed": True}, scale=1.0) == "robot 3 is back after 12 s: stays crashed"
    )
