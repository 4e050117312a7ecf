"""Crash faults in real runs: whatever crashes, and whenever, every live robot gathers.

Crashes come from the run's plan (the world stops the robot where it is,
forever, still visible) or from a robot process killed with SIGKILL (the world
sees its liveliness token vanish). The event log shows each crash happened as
the case requires.
"""

from __future__ import annotations

import math
import os
import signal
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from proc_helpers import Child, wait_for
from run_helpers import assert_all_live_gathered, start_run

pytestmark = pytest.mark.integration


def _crashed(summary: dict) -> set[int]:
    return {r["robot_id"] for r in summary["robots"] if r["crashed"]}


def test_random_crashes_resolved_from_the_seed(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "6", "--scenario", "ball", "--crash", "random:2", "--seed", "5"])
    s = assert_all_live_gathered(run)
    planned = {c.robot_id for c in run.config.crashes}
    assert len(planned) == 2
    assert _crashed(s) == planned  # config.json holds explicit times: it reruns the same plan
    assert all(e["cause"] == "plan" for e in run.kinds("crash"))


def test_the_unique_top_robot_crashed_at_the_start(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "5", "--scenario", "unique-top", "--crash", "0@0"])
    s = assert_all_live_gathered(run)
    assert _crashed(s) == {0}
    assert s["gathering_point"] == list(run.config.positions[0])


def test_all_top_robots_crashed(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "5", "--scenario", "two-top", "--crash", "0@0,1@0"])
    s = assert_all_live_gathered(run)
    assert _crashed(s) == {0, 1}
    # The live robots cannot gather on a crashed top robot's spot: they climb above the top plane.
    assert s["gathering_point"][2] > 1.0


def test_n_minus_one_robots_crashed(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "unique-top", "--crash", "0@0,1@0,2@0.05"])
    s = assert_all_live_gathered(run)
    assert _crashed(s) == {0, 1, 2}
    assert s["alive"] == 1
    assert s["robots"][3]["alive"] is True


def test_a_crash_in_mid_move_stops_the_robot_on_its_segment(spawn: Callable[..., Child], tmp_path: Path) -> None:
    # Speed 2: robot 1's climb to the top (about 3 units) takes about 1.5 s; it crashes 0.4 s in.
    run = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "unique-top", "--speed", "2", "--crash", "1@0.4"])
    s = assert_all_live_gathered(run)
    (crash,) = run.kinds("crash")
    assert crash["robot_id"] == 1
    assert crash["mid_move"] is True
    move = next(e for e in run.kinds("move_start") if e["robot_id"] == 1 and e["msg_id"] == crash["move_msg_id"])
    a, b, p = np.array(move["from"]), np.array(move["stop_at"]), np.array(crash["pos"])
    assert 0.0 < np.linalg.norm(p - a) < np.linalg.norm(b - a)
    assert math.dist(a, p) + math.dist(p, b) == pytest.approx(math.dist(a, b))
    assert s["robots"][1]["pos"] == pytest.approx(crash["pos"])
    assert not any(e["robot_id"] == 1 and e["t_s"] > crash["t_s"] for e in run.kinds("look"))


def test_a_crash_after_gathering(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "unique-top", "--crash", "2@g+0.1"])
    s = assert_all_live_gathered(run)
    (crash,) = run.kinds("crash")
    first_gathered = run.kinds("gathered")[0]
    assert crash["robot_id"] == 2
    assert crash["t_s"] >= first_gathered["t_s"] + 0.1 - 1e-9
    assert _crashed(s) == {2}


def test_a_robot_process_killed_with_sigkill_is_a_crash(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "5", "--scenario", "unique-top", "--speed", "2", "--seed", "6"])
    run.wait_started()
    os.kill(run.pids()["robot-2"], signal.SIGKILL)
    wait_for(lambda: run.kinds("crash"), timeout_s=20.0, what="the world noticing the killed robot")
    s = assert_all_live_gathered(run)
    (crash,) = run.kinds("crash")
    assert (crash["robot_id"], crash["cause"]) == (2, "killed")
    assert _crashed(s) == {2}
