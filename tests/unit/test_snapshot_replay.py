"""A Look's snapshot, rebuilt from the log (:mod:`gather3d.replay`), is the one the world served, bit for bit.

The world can still log the snapshot itself (``GATHER3D_LOG_SNAPSHOTS=1``, the
old format): runs of the sim engine with every truncation policy, crashes
mid-move and snapping are logged both ways, and every rebuilt snapshot equals
the logged one, row for row in the served order (so also as a set of rows).
The zenoh engine's runs are checked the same way in
``tests/integration/test_look_snapshots.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import orjson
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import make_config, simulate
from snapshot_check import assert_rebuilt_as_served

from gather3d.config import CrashSpec
from gather3d.eventlog import LEGACY_EVENTS_FILE, read_events
from gather3d.motion import positions_at
from gather3d.replay import looks_with_snapshots
from world.core import LOG_SNAPSHOTS_ENV
from world.model import WorldModel


@pytest.mark.parametrize("truncation", ["rigid", "random", "min"])
def test_sim_runs_snapshots_are_rebuilt_exactly(
    truncation: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(LOG_SNAPSHOTS_ENV, "1")
    totals: dict[str, int] = {}
    for seed in (1, 2, 3):
        crashes = (CrashSpec(robot_id=1, at_s=0.031), CrashSpec(robot_id=4, at_s=0.117))
        config = make_config(scenario="ball", n=9, seed=seed, truncation=truncation, crashes=crashes)
        run = simulate(tmp_path / f"s{seed}", config)
        for k, v in assert_rebuilt_as_served(run.events).items():
            totals[k] = totals.get(k, 0) + v
    assert totals["looks_seeing_motion"] > 0
    assert totals["snapped"] > 0
    assert totals["crashes_mid_move"] > 0
    if truncation != "rigid":
        assert totals["truncated"] > 0


def test_a_default_log_has_no_snapshots_but_model_times(tmp_path: Path) -> None:
    run = simulate(tmp_path, make_config(n=6))
    looks = [e for e in run.events if e["kind"] == "look"]
    assert looks
    assert all("snapshot" not in e and isinstance(e["tm"], float) for e in looks)
    assert all({"tm", "t_end_m"} <= e.keys() for e in run.events if e["kind"] == "move_start")


def test_an_old_log_with_snapshots_still_reads(tmp_path: Path) -> None:
    """A log of the old format (``snapshot`` in every ``look``, no model times): the logged one is used."""
    run_start = {"seq": 0, "t_s": 0.0, "kind": "run_start", "run_id": "old", "config": {"seed": 4},
                 "positions": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], "contact_tol": 1e-9}  # fmt: skip
    old_look = (
        b'{"seq":1,"t_s":0.25,"kind":"look","robot_id":1,"msg_id":3,"pos":[1.0,0.0,0.0],'
        b'"snapshot":[[1.0,0.0,0.0],[0.5,0.0,0.0]]}'
    )
    path = tmp_path / LEGACY_EVENTS_FILE
    path.write_bytes(orjson.dumps(run_start) + b"\n" + old_look + b"\n")
    [(look, snapshot)] = list(looks_with_snapshots(read_events(path)))
    assert look["msg_id"] == 3
    assert snapshot.tolist() == [[1.0, 0.0, 0.0], [0.5, 0.0, 0.0]]  # as logged, not rebuilt


def test_one_interpolation_serves_the_world_and_the_readers() -> None:
    model = WorldModel(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]), delta=10.0, truncation="rigid", speed=0.7,
                       seed=1)  # fmt: skip
    model.start(t_s=0.1)
    model.look(0, msg_id=1, t_s=0.1)
    model.begin_move(0, (0.3, 0.1, 0.2), msg_id=2, t_s=0.1, look_msg_id=1)
    for t in (0.1, 0.2, 1 / 3, 0.55):
        want = model.positions_at(t)
        got = positions_at(model._pos, model._stop, model._t0, model._t1, model._moving, t)
        assert got.tobytes() == want.tobytes()
