"""A small sweep on both engines (the zenoh part tiny): the same rows, the same log format, replay on both."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child

from gather3d.eventlog import events_path, read_events
from gather3d.events import BY_NAME
from orchestrator.replay_cmd import replay_run

pytestmark = pytest.mark.integration

SWEEP = """
name = "both"
workers = 1
zenoh_workers = 1
time_limit_s = 40
[grid]
engine = ["sim", "zenoh"]
n = [4]
f = [0, 1]
truncation = ["random"]
scenario = ["two-top"]
seeds = [5]
"""


def test_a_sweep_over_both_engines_gives_comparable_rows(spawn: Callable[..., Child], tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    out = tmp_path / "out"
    child = spawn(["-m", "orchestrator", "sweep", str(sweep), "--out", str(out)], name="sweep")
    assert child.proc.wait(timeout=240.0) == 0, child.output()
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted((r["engine"], r["f"]) for r in rows) == [("sim", 0), ("sim", 1), ("zenoh", 0), ("zenoh", 1)]
    for r in rows:
        assert r["status"] == "ok", r
        assert r["gathered"], r
        assert r["invariant_violations"] == 0
        assert r["crashed"] == r["f"]
    metrics = {"epochs", "cycles_total", "distance_over_initial_diameter", "looks_seeing_motion", "truncated_moves"}
    assert all(metrics <= set(r) for r in rows)
    # The same event kinds and fields from both engines, and replay works on both.
    fields: dict[str, dict[str, set[str]]] = {}
    for r in rows:
        run_dir = Path(r["run_dir"])
        assert run_dir == out / "runs" / r["key"]  # inside the sweep's --out, nowhere else
        events = list(read_events(events_path(run_dir)))
        kinds = fields.setdefault(r["engine"], {})
        for e in events:
            kinds.setdefault(e["kind"], set()).update(e)
        report = replay_run(run_dir)
        assert report.checked > 5
        assert report.mismatches == []
    for kind in ("run_start", "look", "decision", "move_start", "move_end", "gathered", "run_end", "crash"):
        # Optional fields may differ: the zenoh world's wall clock and model times (for its restarts).
        optional = {name for name, _ in BY_NAME[kind].optional}
        assert fields["sim"][kind] - optional == fields["zenoh"][kind] - optional, kind
