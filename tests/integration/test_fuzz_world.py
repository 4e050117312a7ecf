"""A bounded fuzz of the world during a real run: 10,000 hostile queries with valid robot credentials.

``hostile_client.py --fuzz`` sends random bytes, truncated msgpack, wrong
types and versions, huge ints, NaN and infinity, 1 MB payloads, replays and
other robots' ids to robot 3's own look and move keys (the only keys its
credentials reach, so every query gets to the world), 32 in flight, while the
run cycles (``--until time-limit``, so the swarm is still at work when the
fuzz ends). None of them is a valid request: each must be answered with an
``error``, counted and logged, and none may change ground truth.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from hostile_client import ATTACK_ID
from proc_helpers import Child
from run_helpers import Run, assert_log_whole, assert_nothing_left

from gather3d.eventlog import EVENTS_FILE

pytestmark = pytest.mark.integration

FUZZ = 10_000


def test_ten_thousand_hostile_messages_change_nothing_and_every_one_is_answered(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = ["--robots", "5", "--seed", "2", "--until", "time-limit", "--time-limit", "20", "--quiet", "--no-observer"]
    run = Run(child=spawn(["-m", "orchestrator", "run", "--out", str(out), *args], name="run"), out=out)
    run.wait_started()
    report_path = tmp_path / "fuzz.json"
    script = str(Path(__file__).with_name("hostile_client.py"))
    fuzz_args = [str(out), "--as", "robot-3", "--report", str(report_path), "--fuzz", str(FUZZ)]
    fuzzer = spawn([sys.executable, script, *fuzz_args], name="fuzz")
    assert fuzzer.proc.wait(timeout=90.0) == 0, fuzzer.output()
    fuzz = json.loads(report_path.read_text())["fuzz"]
    assert run.wait(60.0) == 0, run.child.output()

    # Every query was answered, and every answer was a refusal by the world (never a handler failure).
    results = fuzz["results"]
    assert sum(results.values()) == FUZZ
    assert "no_reply" not in results, results
    assert all(r.startswith("error:") for r in results), results
    assert "error:internal" not in results
    print(f"\nfuzz: {FUZZ} messages in {fuzz['elapsed_s']:.1f} s ({fuzz['messages_per_s']:.0f}/s): {results}")

    # Counted: the world's rejections include every fuzz message; none was a handler exception.
    s = run.summary()
    assert s["internal_errors"] == 0
    assert s["rejected_total"] >= FUZZ
    refused_for_3 = [e for e in run.kinds("rejected") if e["robot_id"] == 3]
    assert len(refused_for_3) >= FUZZ
    assert max(len(e["reason"]) for e in refused_for_3) <= 240

    # Nothing changed: no fuzz id ever became a Look or a Move, the run gathered, nobody crashed.
    for kind in ("look", "decision", "move_start", "move_end"):
        assert not [e for e in run.kinds(kind) if e["robot_id"] == 3 and int(e["msg_id"]) >= ATTACK_ID], kind
    assert s["gathered"] is True
    assert s["crashed"] == 0
    assert s["invariant_violations"] == 0
    # The log is whole: every record an event, none torn, ending with run_end.
    assert assert_log_whole(out / EVENTS_FILE)[-1]["kind"] == "run_end"
    assert_nothing_left(run)
