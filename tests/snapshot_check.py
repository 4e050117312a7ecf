"""Checks that a log's rebuilt Look snapshots are the served ones (see ``tests/unit/test_snapshot_replay.py``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from gather3d.replay import SnapshotReplay, looks_with_snapshots


def assert_rebuilt_as_served(events: list[dict[str, Any]]) -> dict[str, int]:
    """Every logged snapshot equals the one rebuilt from the log without them; what the log covered."""
    served = [np.array(e["snapshot"], dtype=np.float64) for e in events if e["kind"] == "look"]
    assert served, "no Look"
    bare = [{k: v for k, v in e.items() if k != "snapshot"} for e in events]
    rebuilt = [snap for _, snap in looks_with_snapshots(bare)]
    assert len(rebuilt) == len(served)
    for i, (got, want) in enumerate(zip(rebuilt, served, strict=True)):
        assert got.tobytes() == want.tobytes(), f"look {i}: rebuilt {got.tolist()} != served {want.tolist()}"
        assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, want.tolist()))  # the multiset too
    moving_seen = 0
    replay: SnapshotReplay | None = None
    for e in bare:
        if e["kind"] == "run_start":
            replay = SnapshotReplay.from_run_start(e)
        elif replay is not None:
            if e["kind"] == "look" and replay.moving.any():
                moving_seen += 1
            replay.apply(e)
    return {
        "looks": len(served),
        "looks_seeing_motion": moving_seen,
        "snapped": sum(1 for e in events if e["kind"] == "move_end" and e["snapped"]),
        "crashes_mid_move": sum(1 for e in events if e["kind"] == "crash" and e["mid_move"]),
        "truncated": sum(1 for e in events if e["kind"] == "move_start" and e["truncated"]),
    }
