"""A zenoh run's Look snapshots, rebuilt from its log, are the ones the world served, bit for bit.

The world processes log the snapshots too (``GATHER3D_LOG_SNAPSHOTS=1``, the
old format, inherited by the run's children); each rebuilt snapshot equals
the logged one in the served order, under each truncation policy with
crashes (mid-move ones when the timing gives them) and snapping.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child
from run_helpers import assert_all_live_gathered, start_run

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from snapshot_check import assert_rebuilt_as_served

from world.core import LOG_SNAPSHOTS_ENV

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("truncation", ["rigid", "random", "min"])
def test_a_zenoh_runs_snapshots_are_rebuilt_exactly(
    truncation: str, spawn: Callable[..., Child], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(LOG_SNAPSHOTS_ENV, "1")
    args = ["--robots", "7", "--scenario", "ball", "--truncation", truncation, "--crash", "random:2", "--seed", "6"]
    run = start_run(spawn, tmp_path, args)
    assert_all_live_gathered(run)
    covered = assert_rebuilt_as_served(run.events())
    assert covered["looks"] > 7
    assert covered["looks_seeing_motion"] > 0
