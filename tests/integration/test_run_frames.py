"""Real robot processes decide in their own rotated, mirrored, scaled frames: the ones their specs give them.

A zenoh run's every logged decision is replayed through the rule in each
robot's frame as ``RobotSpec.for_robot(config, k)`` draws it: the destinations
agree to the last bit. Replayed in the world's own frame instead, the same
decisions agree only to rounding (the rule is frame-equivariant, its floats
are not): so the robots really used their own frames, not the world's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child
from run_helpers import assert_all_live_gathered, start_run

from gather3d.frames import LocalFrame
from orchestrator import replay_cmd

pytestmark = pytest.mark.integration


def test_a_zenoh_run_replays_exactly_only_in_each_robots_own_frame(
    spawn: Callable[..., Child], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "6", "--scenario", "ball", "--seed", "12"])
    assert_all_live_gathered(run)
    own = replay_cmd.replay_run(run.out)
    assert own.checked > 6
    assert own.mismatches == []
    assert own.max_rel_error == 0.0

    def world_frame(spec: object) -> tuple[LocalFrame, None]:
        return LocalFrame(), None

    monkeypatch.setattr(replay_cmd, "robot_frame_and_clock", world_frame)
    other = replay_cmd.replay_run(run.out)
    assert other.mismatches == []  # the same decisions, within tolerance
    assert other.max_rel_error > 0.0  # but not the same floats: the robots did not decide in the world's frame
