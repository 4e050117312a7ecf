"""``gather3d run`` end to end: a world and robot processes over real Zenoh gather.

Each case is a real run (small n, default fast clocks) whose outcome is
deterministic: every live robot gathers. Event logs prove the conditions the
cases are about (truncated moves, Looks during others' moves).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from proc_helpers import Child
from run_helpers import assert_all_live_gathered, start_run

from gather3d.replay import looks_with_snapshots

pytestmark = pytest.mark.integration


def test_a_unique_top_robot_is_the_gathering_point_exactly(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "5", "--scenario", "unique-top", "--seed", "1"])
    s = assert_all_live_gathered(run)
    assert s["gathering_point"] == list(run.config.positions[0])  # exactly, not approximately
    assert all(r["pos"] == s["gathering_point"] for r in s["robots"])
    # Robot 0 never moved: each of its cycles was a null move.
    assert all(e["null_move"] for e in run.kinds("decision") if e["robot_id"] == 0)
    assert s["cycles_per_robot"][0] >= 1
    assert s["epochs"] >= 1
    assert (run.out / "config.json").exists()


@pytest.mark.parametrize(
    ("scenario", "robots"),
    [("two-top", 5), ("cocircular-top", 7), ("collinear-top", 5)],
    ids=["two-on-top", "cocircular-top", "top-not-cocircular"],
)
def test_every_top_plane_case_gathers(spawn: Callable[..., Child], tmp_path: Path, scenario: str, robots: int) -> None:
    run = start_run(spawn, tmp_path, ["--robots", str(robots), "--scenario", scenario, "--seed", "2"])
    s = assert_all_live_gathered(run)
    cases = {e["case"] for e in run.kinds("decision")}
    expected = "to_triangle_peak" if scenario == "two-top" else "to_cone_vertex"
    assert expected in cases, cases
    # Robots on top climb: the gathering point is above the initial top plane.
    assert s["gathering_point"][2] > max(p[2] for p in run.config.positions)


def test_min_truncation_stops_long_moves_at_delta_and_robots_see_others_mid_move(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "6", "--scenario", "two-top", "--truncation", "min", "--seed", "3"])
    s = assert_all_live_gathered(run)
    delta = run.config.delta
    starts = run.kinds("move_start")
    long = [e for e in starts if e["requested_distance"] > delta]
    assert long, "no move was longer than delta"
    for e in long:
        assert e["truncated"] is True
        assert e["actual_distance"] == pytest.approx(delta)
        assert math.dist(e["from"], e["stop_at"]) == pytest.approx(delta)
        assert math.dist(e["stop_at"], e["to"]) > 0.0
    ends = {(e["robot_id"], e["msg_id"]): e for e in run.kinds("move_end")}
    ended = [(e, ends[(e["robot_id"], e["msg_id"])]) for e in long if (e["robot_id"], e["msg_id"]) in ends]
    # A move still under way when the run ended has no move_end; most have one.
    assert len(ended) >= len(long) // 2, (len(ended), len(long))
    for e, end in ended:  # the robot really stopped short of its destination
        assert math.dist(end["pos"], e["from"]) == pytest.approx(delta, rel=1e-6)
    assert s["truncated_moves"] == len(long)
    _assert_looks_saw_a_robot_between_its_ends(run.events())
    assert s["looks_seeing_motion"] > 0


def test_random_truncation_stops_long_moves_between_delta_and_the_destination(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "6", "--scenario", "ball", "--truncation", "random", "--seed", "4"])
    s = assert_all_live_gathered(run)
    delta = run.config.delta
    long = [e for e in run.kinds("move_start") if e["requested_distance"] > delta]
    assert long
    actual = np.array([e["actual_distance"] for e in long])
    full = np.array([e["requested_distance"] for e in long])
    assert np.all(actual >= delta - 1e-12)
    assert np.all(actual <= full + 1e-12)
    assert np.any(actual < full - 1e-9), "random truncation never truncated"
    assert s["truncated_moves"] == int(np.sum([e["truncated"] for e in long]))
    assert s["looks_seeing_motion"] > 0


def _assert_looks_saw_a_robot_between_its_ends(events: list[dict]) -> None:
    """Some served snapshot (rebuilt from the log) holds a point strictly inside a move's segment (a robot mid-move)."""
    segments = [(np.array(e["from"]), np.array(e["stop_at"])) for e in events if e["kind"] == "move_start"]
    segments = [(a, b) for a, b in segments if np.linalg.norm(b - a) > 0.0]
    for _, snapshot in looks_with_snapshots(events):
        for p in snapshot:
            for a, b in segments:
                ab = b - a
                t = float(np.dot(p - a, ab) / np.dot(ab, ab))
                if 1e-6 < t < 1.0 - 1e-6 and np.linalg.norm(a + t * ab - p) < 1e-9:
                    return
    pytest.fail("no Look saw a robot strictly between the ends of a move")
