"""The CPU priorities of a real ``gather3d run``: robots below the world, in their autogroups too."""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child
from run_helpers import assert_clean_exits, assert_nothing_left, start_run

from orchestrator.zenoh_run import ROBOT_NICE
from transport.priority import AUTOGROUP

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not AUTOGROUP.exists(), reason="this kernel has no autogroup scheduling"),
]


def _autogroup_nice(pid: int) -> int:
    return int(Path(f"/proc/{pid}/autogroup").read_text().split()[-1])


def test_robots_run_below_the_world_in_their_own_autogroups(spawn: Callable[..., Child], tmp_path: Path) -> None:
    # Each child leads its own session, hence its own autogroup: the robots' nice value alone would
    # give the world no more of the CPU than any one robot (docs/performance.md, issue 10 session 5).
    run = start_run(spawn, tmp_path, ["--robots", "3", "--seed", "2", "--until", "time-limit", "--time-limit", "60"])
    run.wait_started()
    pids = run.pids()
    robots = [pid for name, pid in pids.items() if name.startswith("robot-")]
    assert len(robots) == 3
    for pid in robots:
        assert _autogroup_nice(pid) == ROBOT_NICE
    assert _autogroup_nice(pids["world"]) == 0
    run.child.signal_group(signal.SIGINT)  # Ctrl-C: the run stops the world and the robots
    assert run.wait() == 130, run.child.output()
    assert_clean_exits(run)
    assert_nothing_left(run)
