"""The observer process on real Zenoh survives a hostile batch of messages mixed into a valid run.

The test process is the router (the ``router`` fixture) and plays the world and the robots:
it publishes a real run's events (sim engine) on ``keys.world_events`` and each decision's
telemetry on ``keys.telemetry(k)``, in the order the processes send them, with every message of
tests/untrusted_inputs.py's catalogues mixed in: malformed envelopes, random bytes, truncated
msgpack, wrong versions, wrong kinds and field types, NaN positions, robot ids "04", -1,
2**64-1 and true (10**30 in a key), 1 MB payloads, lists of 10**5 points, telemetry on keys that
name no robot of the run, and garbage on ``.../world/state`` (a key the observer does not read).
The observer must stay up, end by itself on the real ``run_end``, report every refusal by
category, and record exactly what it records of the valid run alone.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from proc_helpers import Child, Router, wait_token

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from untrusted_inputs import ValidRun, hostile_events, hostile_state, hostile_telemetry, robot_rows, valid_run

from gather3d import messages
from observer.rebuild import rebuild_recording

READY_TIMEOUT_S = 60.0
END_TIMEOUT_S = 60.0
_LOG_LINE = re.compile(r"^\S+ \S+ observer(\.\w+)* (DEBUG|INFO|WARNING|ERROR) ")
"""A line of the observer's own log (``%(asctime)s %(name)s %(levelname)s %(message)s``)."""


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> ValidRun:
    return valid_run(tmp_path_factory.mktemp("valid"), run_id="untrusted-live")


def _batch(run: ValidRun) -> list[tuple[str, bytes]]:
    """``(key, payload)`` in publication order: the valid run with the hostile messages spread through it
    (the first ones before ``run_start``), every one before the real ``run_end``."""
    keys = run.keys
    valid = [
        (keys.world_events, messages.encode("event", event=m))
        if channel == "event"
        else (keys.telemetry(m["robot_id"]), messages.encode("decision", **m))
        for channel, m in run.play_order()
    ]
    hostile = [(keys.world_events, p) for _, p in hostile_events(run)]
    hostile += [(key, p) for _, key, p in hostile_telemetry(run)]
    hostile += [(f"{keys.prefix}/world/state", p) for p in hostile_state()]  # a key nobody reads
    hostile.sort(key=lambda item: len(item[1]))  # large and small ones alike spread over the run
    *body, run_end = valid
    out: list[tuple[str, bytes]] = []
    step = max(1, len(body) // len(hostile))
    for i, item in enumerate(body):
        out.append(item)
        if i % step == 2 and hostile:
            out.append(hostile.pop())
    return [*out, *hostile, run_end]


def _wait_exit(child: Child, *, timeout_s: float) -> int:
    try:
        return child.proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the observer did not end within {timeout_s} s on run_end\n{child.output()[-4000:]}")


@pytest.mark.integration
def test_the_observer_survives_hostile_messages_and_records_the_valid_run(
    run: ValidRun, router: Router, spawn: Callable[..., Child], tmp_path: Path
) -> None:
    keys, session = run.keys, router.session
    out = tmp_path / "observed"
    batch = _batch(run)
    entities: list[zenoh.LivelinessToken] = [session.liveliness().declare_token(keys.world_alive)]
    try:
        child = spawn(
            ["-m", "observer", "--config", str(run.run_dir / "config.json"), "--out", str(out),
             *router.client_args()],
            name="observer",
        )  # fmt: skip
        wait_token(session, keys.observer_alive, timeout_s=READY_TIMEOUT_S, child=child)
        for key, payload in batch:
            # BLOCK: nothing is lost on the way (the counts below are exact); one session, one link: in order.
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            assert child.proc.poll() is None, f"the observer died\n{child.output()[-4000:]}"
        code = _wait_exit(child, timeout_s=END_TIMEOUT_S)
    finally:
        for entity in entities:
            entity.undeclare()
    output = child.output()
    assert code == 0, output[-4000:]
    assert "Traceback" not in output

    stats = json.loads((out / "observer.json").read_text())
    n_events, n_telemetry = len(run.events), len(run.telemetry)
    n_bad_events, n_bad_telemetry = len(hostile_events(run)), len(hostile_telemetry(run))
    assert stats["received"] == n_events + n_telemetry + n_bad_events + n_bad_telemetry  # world/state: not read
    assert stats["dropped"] == 0
    assert (stats["malformed_events"], stats["malformed_telemetry"]) == (n_bad_events, n_bad_telemetry)
    assert stats["malformed"] == n_bad_events + n_bad_telemetry
    assert (stats["malformed_liveliness"], stats["internal_errors"]) == (0, 0)
    assert (stats["events"], stats["telemetry"]) == (n_events, n_telemetry)
    assert stats["seq_gaps"] == 0
    assert stats["ended"] == run.events[-1]["reason"]
    assert stats["decisions_from_telemetry"] == stats["decisions_logged"] == n_telemetry
    assert stats["decisions_recomputed"] == stats["decisions_malformed"] == 0

    # The last line of the observer's log gives the same figures (at WARNING: something was refused).
    log_lines = [line for line in output.splitlines() if _LOG_LINE.match(line)]
    assert " WARNING observer: {" in log_lines[-1]
    assert f"'malformed_events': {n_bad_events}" in log_lines[-1]
    assert f"'malformed_telemetry': {n_bad_telemetry}" in log_lines[-1]
    assert "'internal_errors': 0" in log_lines[-1]

    # The recording holds the valid run: the robots' frames equal those rebuilt from its log alone.
    rebuilt = tmp_path / "rebuilt.rrd"
    rebuild_recording(run.run_dir, out=rebuilt)
    live_rows = robot_rows(out / "recording.rrd")
    assert live_rows == robot_rows(rebuilt)
    assert len(live_rows) > 2
