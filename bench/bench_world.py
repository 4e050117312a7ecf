"""Look round trip of the world process beside a bare Zenoh query round trip, measured in one run.

    .venv/bin/python bench/bench_world.py [--sizes 10 100 200] [--samples 2000] [--moving 0.5]

The bench opens an embedded router (a router-mode session on a free loopback
port). For each N it starts a real world process (``python -m world``) with N
robots (the seeded ``ball`` scenario; a share ``--moving`` of them are sent on
long moves first, so every Look interpolates them mid-move) and a bare echo
server process whose queryable answers at once with a payload of the size of
an N-robot snapshot. A separate prober process then alternates Looks (as robot
0) and bare queries, ``--samples`` of each after a warm-up, and reports
percentiles of the round trips, and the world process's CPU time per Look
(user + system, all its threads: Zenoh's, the scheduler's 20 Hz state, the
log thread). Every process is a Zenoh client of the same router, so both
round trips cross the same two hops. Prints a table and one
JSON line per N; asserts nothing. Run on a quiet machine for figures worth quoting.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from procs import cpu_s, spawn, stop

from gather3d import messages
from gather3d.config import RunConfig
from gather3d.eventlog import EVENTS_FILE
from gather3d.keys import RunKeys
from gather3d.scenarios import SCENARIOS
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec

REPO = Path(__file__).resolve().parents[1]
ECHO_KEY = "bench/echo"


def _wait_token(session: zenoh.Session, key: str, timeout_s: float = 30.0) -> None:
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        key, lambda s: seen.set() if s.kind != zenoh.SampleKind.DELETE else None, history=True
    )
    try:
        if not seen.wait(timeout_s):
            raise SystemExit(f"bench_world: no liveliness token {key} in {timeout_s} s")
    finally:
        sub.undeclare()


def _ask(session: zenoh.Session, key: str, payload: bytes) -> dict[str, Any]:
    for reply in session.get(key, payload=payload, timeout=10.0):
        data = (reply.ok or reply.err).payload.to_bytes()
        return messages.decode(data)
    raise SystemExit(f"bench_world: no reply on {key}")


# ------------------------------------------------------------------ child roles


def echo_main(endpoint: str, size: int) -> int:
    """A bare queryable answering every query at once with ``size`` bytes."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    body = os.urandom(size)
    with open_session(SessionSpec(mode="client", connect=(endpoint,))) as session:
        q = session.declare_queryable(ECHO_KEY, lambda query: query.reply(query.key_expr, body))
        token = session.liveliness().declare_token(f"{ECHO_KEY}/alive")
        stop.wait()
        token.undeclare()
        q.undeclare()
    return 0


def probe_main(endpoint: str, run_id: str, samples: int, warmup: int) -> int:
    """Alternate Looks and bare queries; print the round trips (microseconds) as one JSON line."""
    keys = RunKeys(run_id)
    bare_payload = b"x" * 24
    with open_session(SessionSpec(mode="client", connect=(endpoint,))) as session:
        look_us: list[float] = []
        bare_us: list[float] = []
        n_points = 0
        for i in range(warmup + samples):
            payload = messages.encode("look", robot_id=0, msg_id=i)
            t0 = time.perf_counter()
            reply = _ask(session, keys.look(0), payload)
            t1 = time.perf_counter()
            for r in session.get(ECHO_KEY, payload=bare_payload, timeout=10.0):
                r.ok.payload.to_bytes()
                break
            t2 = time.perf_counter()
            if reply.get("type") != "snapshot":
                raise SystemExit(f"bench_world: look refused: {reply}")
            n_points = len(messages.field_point_rows(reply, "points_rel"))
            if i >= warmup:
                look_us.append((t1 - t0) * 1e6)
                bare_us.append((t2 - t1) * 1e6)
        print(json.dumps({"look_us": look_us, "bare_us": bare_us, "points": n_points}))
    return 0


# ------------------------------------------------------------------ driver


def _cpu_s(pid: int) -> float:
    """CPU seconds of a process this bench started and still holds (so it exists)."""
    seconds = cpu_s(pid)
    assert seconds is not None, f"process {pid} is gone"
    return seconds


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def bench_size(router: zenoh.Session, endpoint: str, n: int, *, samples: int, moving: float, tmp: Path) -> dict:
    positions = SCENARIOS["ball"].positions(n, seed=n)
    run_id = f"bench-world-{n}"
    config = RunConfig(
        run_id=run_id,
        seed=n,
        positions=tuple(tuple(float(v) for v in p) for p in positions),
        delta=0.1,
        speed=1e-3,  # moves last far longer than the bench: the movers stay mid-move
        time_limit_s=3600.0,
    )
    run_dir = tmp / run_id
    run_dir.mkdir()
    config.save(run_dir / "config.json")
    keys = RunKeys(run_id)
    client = ["--zenoh-mode", "client", "--connect", endpoint]
    procs = []
    try:
        snapshot_size = len(messages.encode("snapshot", msg_id=1, t_s=1.0, points_rel=messages.pack_points(positions)))
        procs.append(spawn(["-m", "world", "--config", str(run_dir / "config.json"), "--out", str(run_dir), *client],
                            run_dir / "world.log"))  # fmt: skip
        me = Path(__file__).resolve()
        procs.append(spawn([str(me), "--role", "echo", "--endpoint", endpoint, "--size", str(snapshot_size)],
                            run_dir / "echo.log"))  # fmt: skip
        _wait_token(router, keys.world_alive)
        _wait_token(router, f"{ECHO_KEY}/alive")
        _ask(router, keys.world_control, messages.encode("control", command="start"))
        n_moving = round(moving * (n - 1))
        for k in range(1, 1 + n_moving):  # a Move must answer the robot's latest Look
            _ask(router, keys.look(k), messages.encode("look", robot_id=k, msg_id=1))
            move = messages.encode(
                "move", robot_id=k, msg_id=2, look_msg_id=1, displacement=[0.0, 0.0, 1.0], case="bench"
            )
            _ask(router, keys.move(k), move)
        idle0 = _cpu_s(procs[0].pid)
        time.sleep(1.0)  # the world's idle cost (Zenoh's threads, the 20 Hz state), to subtract
        idle_cpu_per_s = _cpu_s(procs[0].pid) - idle0
        cpu0, echo0, t0 = _cpu_s(procs[0].pid), _cpu_s(procs[1].pid), time.monotonic()
        out = subprocess.run(
            [sys.executable, str(me), "--role", "probe", "--endpoint", endpoint, "--run-id", run_id,
             "--samples", str(samples), "--warmup", str(max(samples // 10, 50))],
            cwd=REPO, capture_output=True, text=True, timeout=600, check=True,
        )  # fmt: skip
        data = json.loads(out.stdout.strip().splitlines()[-1])
        probe_s = time.monotonic() - t0
        world_cpu_s = _cpu_s(procs[0].pid) - cpu0
        echo_cpu_s = _cpu_s(procs[1].pid) - echo0
        status = _ask(router, keys.world_control, messages.encode("control", command="status"))
        _ask(router, keys.world_control, messages.encode("control", command="stop", reason="stopped"))
        procs[0].wait(timeout=20.0)
    finally:
        for p in procs:
            stop(p)
    look, bare = data["look_us"], data["bare_us"]
    return {
        "n": n,
        "moving": int(sum(status["moving"])),
        "points": data["points"],
        "snapshot_bytes": snapshot_size,
        "samples": len(look),
        "look_p50_us": _pct(look, 50),
        "look_p99_us": _pct(look, 99),
        "bare_p50_us": _pct(bare, 50),
        "bare_p99_us": _pct(bare, 99),
        "ratio_p50": statistics.median(look) / statistics.median(bare),
        "world_cpu_us_per_look": world_cpu_s / (len(look) + max(samples // 10, 50)) * 1e6,
        "world_idle_cpu_share": idle_cpu_per_s,
        "probe_s": probe_s,
        "echo_cpu_us_per_query": echo_cpu_s / (len(look) + max(samples // 10, 50)) * 1e6,
        "log_bytes": (run_dir / EVENTS_FILE).stat().st_size,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 200], help="robots per world")
    parser.add_argument("--samples", type=int, default=2000, help="timed Looks (and bare queries) per size")
    parser.add_argument("--moving", type=float, default=0.5, help="share of the other robots kept mid-move")
    parser.add_argument("--role", choices=("driver", "echo", "probe"), default="driver", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--size", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--run-id", help=argparse.SUPPRESS)
    parser.add_argument("--warmup", type=int, default=100, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "echo":
        return echo_main(args.endpoint, args.size)
    if args.role == "probe":
        return probe_main(args.endpoint, args.run_id, args.samples, args.warmup)
    endpoint = free_loopback_endpoint()
    print(f"{'N':>4} {'moving':>6} {'snapshot B':>10} {'look p50 us':>11} {'look p99 us':>11} "
          f"{'bare p50 us':>11} {'bare p99 us':>11} {'p50 ratio':>9} {'world CPU us/look':>17} "
          f"{'echo CPU us/q':>13} {'world idle CPU':>14}")  # fmt: skip
    rows = []
    with open_session(router_spec([endpoint])) as router, tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            row = bench_size(router, endpoint, n, samples=args.samples, moving=args.moving, tmp=Path(tmp))
            rows.append(row)
            print(f"{n:>4} {row['moving']:>6} {row['snapshot_bytes']:>10} {row['look_p50_us']:>11.0f} "
                  f"{row['look_p99_us']:>11.0f} {row['bare_p50_us']:>11.0f} {row['bare_p99_us']:>11.0f} "
                  f"{row['ratio_p50']:>9.2f} {row['world_cpu_us_per_look']:>17.0f} "
                  f"{row['echo_cpu_us_per_query']:>13.0f} {row['world_idle_cpu_share']:>13.1%}",
                  flush=True)  # fmt: skip
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
