"""What a hostile robot costs the world: CPU per rejected message while a real secured run cycles.

    .venv/bin/python bench/bench_fuzz.py [--fuzz 10000] [--baseline 10] [--robots 10] [--time-limit 300]

Starts a real secured ``gather3d run --robots 10 --seed 1 --until time-limit
--time-limit T --no-observer`` and waits for its start and for the swarm to
gather (so that the swarm does the same work, null moves, before and during
the fuzz). Then:

1. *baseline*: the world's CPU seconds (``/proc/<pid>/stat``, the pid from
   ``RUN_DIR/processes.json``) over ``--baseline`` seconds of the swarm alone;
2. *fuzz*: ``tests/integration/hostile_client.py RUN_DIR --as robot-3 --fuzz M
   --report FILE``: M hostile queries (random bytes, truncated msgpack, wrong
   types and versions, huge ints, NaN, 1 MB payloads, replays, another robot's
   id) on robot 3's own look and move keys, the only ones its credentials
   reach, 32 in flight. The fuzz window runs from the fuzzer's start until it
   has exited and the world has logged a ``rejected`` event for robot 3 per
   message sent (or 10 s more), so that the log thread's share is in it.

World CPU per rejected message = (CPU in the fuzz window - the baseline's CPU
rate x the fuzz window's length) / rejected messages. The baseline is a rate
so that the two windows need not be equal; choose ``--baseline`` near the fuzz
window (printed) to compare like with like. The swarm's own Looks per second
in both windows are printed too: if the fuzz starves the robots, the world
serves fewer of their Looks and the figure is an underestimate.

Then the run is stopped (SIGTERM, its Ctrl-C path: ``summary.json`` is still
written) and the bench prints the fuzzer's rate (from its report), the world's
CPU figures, the rejected count (``summary.json`` ``rejected_total``), the
breakdown of rejection codes (the world's, from ``summary.json``, and the
fuzzer's replies from its report), and one JSON line. Asserts nothing. Every
process it starts is stopped on the way out (Ctrl-C and SIGTERM included).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from procs import REPO, cpu_s, run_main, sigterm_as_interrupt, spawn, stop, stop_run, wait_event

from gather3d.eventlog import EVENTS_FILE, read_events

HOSTILE = REPO / "tests" / "integration" / "hostile_client.py"
FUZZ_ROBOT = 3


class EventTail:
    """The kinds of the event log's events (and robot 3's rejections), as the log grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.kinds: Counter[str] = Counter()
        self.fuzz_rejected = 0

    def poll(self) -> None:
        # The whole log again (read_events skips a half-written last record): a short bench run's.
        self.kinds = Counter()
        self.fuzz_rejected = 0
        for event in read_events(self.path):
            self.kinds[event["kind"]] += 1
            if event["kind"] == "rejected" and event.get("robot_id") == FUZZ_ROBOT:
                self.fuzz_rejected += 1


def measure(pid: int, tail: EventTail) -> tuple[float, float, Counter[str]]:
    """(wall, world CPU seconds, event kinds so far) now."""
    seconds = cpu_s(pid)
    if seconds is None:
        raise SystemExit("bench_fuzz: the world exited during the measurement")
    tail.poll()
    return time.monotonic(), seconds, Counter(tail.kinds)


def bench(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    out = tmp / "run"
    run_args = ["-m", "orchestrator", "run", "--robots", str(args.robots), "--scenario", "ball", "--seed", "1",
                "--until", "time-limit", "--time-limit", str(args.time_limit), "--no-observer", "--quiet",
                "--out", str(out)]  # fmt: skip
    report_path = tmp / "fuzz.json"
    run: subprocess.Popen[bytes] | None = None
    fuzzer: subprocess.Popen[bytes] | None = None
    try:
        run = spawn(run_args, tmp / "run.log")
        if not wait_event(out / EVENTS_FILE, run, 120.0, "run_start"):
            raise SystemExit(f"bench_fuzz: the run did not start:\n{(tmp / 'run.log').read_text()[-3000:]}")
        if not wait_event(out / EVENTS_FILE, run, 30.0, "gathered"):
            print("bench_fuzz: warning: the swarm had not gathered 30 s after the start", file=sys.stderr)
        world_pid = json.loads((out / "processes.json").read_text())["world"]
        tail = EventTail(out / EVENTS_FILE)
        base0 = measure(world_pid, tail)
        time.sleep(args.baseline)
        base1 = measure(world_pid, tail)
        fuzz_args = [str(HOSTILE), str(out), "--as", f"robot-{FUZZ_ROBOT}", "--fuzz", str(args.fuzz),
                     "--report", str(report_path)]  # fmt: skip
        fuzzer = spawn(fuzz_args, tmp / "fuzz.log")
        fuzz0 = measure(world_pid, tail)
        fuzzer.wait(timeout=args.time_limit)
        deadline = time.monotonic() + 10.0
        while tail.fuzz_rejected < args.fuzz and time.monotonic() < deadline:
            time.sleep(0.05)
            tail.poll()
        fuzz1 = measure(world_pid, tail)
        if fuzzer.returncode != 0:
            raise SystemExit(f"bench_fuzz: the fuzzer failed:\n{(tmp / 'fuzz.log').read_text()[-3000:]}")
    finally:
        if fuzzer is not None:
            stop(fuzzer)
        if run is not None:
            stop_run(run, out)
    report = json.loads(report_path.read_text())["fuzz"]
    summary = json.loads((out / "summary.json").read_text())
    base_s, base_cpu = base1[0] - base0[0], base1[1] - base0[1]
    fuzz_s, fuzz_cpu = fuzz1[0] - fuzz0[0], fuzz1[1] - fuzz0[1]
    excess_cpu = fuzz_cpu - base_cpu / base_s * fuzz_s
    rejected = summary["rejected_total"]
    in_window = (fuzz1[2] - fuzz0[2])["rejected"]
    return {
        "robots": args.robots,
        "fuzz_sent": report["sent"],
        "fuzz_elapsed_s": report["elapsed_s"],
        "fuzz_messages_per_s": report["messages_per_s"],
        "fuzz_replies": report["results"],
        "baseline_s": base_s,
        "baseline_world_cpu_s": base_cpu,
        "baseline_world_cpu_share": base_cpu / base_s,
        "fuzz_window_s": fuzz_s,
        "fuzz_world_cpu_s": fuzz_cpu,
        "fuzz_world_cpu_share": fuzz_cpu / fuzz_s,
        "excess_world_cpu_s": excess_cpu,
        "rejected_total": rejected,
        "rejected_in_fuzz_window": in_window,
        "rejected_by_code": summary["rejected"],
        "world_cpu_us_per_rejected": 1e6 * excess_cpu / rejected if rejected else float("nan"),
        "swarm_looks_per_s_baseline": (base1[2] - base0[2])["look"] / base_s,
        "swarm_looks_per_s_fuzz": (fuzz1[2] - fuzz0[2])["look"] / fuzz_s,
        "internal_errors": summary["internal_errors"],
        "gathered": summary["gathered"],
        "crashed": summary["crashed"],
        "invariant_violations": summary["invariant_violations"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz", type=int, default=10_000, help="hostile messages to send (M)")
    ap.add_argument("--baseline", type=float, default=10.0, help="seconds of the swarm alone before the fuzz")
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=300.0, help="the run's --time-limit (the bench stops it)")
    args = ap.parse_args()
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}; {args.robots} robots; "
          f"{args.fuzz} hostile messages; {time.strftime('%Y-%m-%d %H:%M:%S %Z')}", flush=True)  # fmt: skip
    with sigterm_as_interrupt(), tempfile.TemporaryDirectory(prefix="bench_fuzz_") as tmp:
        r = bench(args, Path(tmp))
    print(f"fuzzer: {r['fuzz_sent']} messages in {r['fuzz_elapsed_s']:.2f} s = {r['fuzz_messages_per_s']:.0f}/s")
    print(f"world CPU: baseline {r['baseline_world_cpu_s']:.2f} s in {r['baseline_s']:.1f} s "
          f"({100 * r['baseline_world_cpu_share']:.0f}% of a core); fuzz window {r['fuzz_world_cpu_s']:.2f} s in "
          f"{r['fuzz_window_s']:.1f} s ({100 * r['fuzz_world_cpu_share']:.0f}%); "
          f"excess {r['excess_world_cpu_s']:.2f} s")  # fmt: skip
    print(f"rejected: {r['rejected_total']} in the run ({r['rejected_in_fuzz_window']} logged in the fuzz window); "
          f"world CPU per rejected message {r['world_cpu_us_per_rejected']:.0f} us")  # fmt: skip
    print(f"swarm Looks/s: baseline {r['swarm_looks_per_s_baseline']:.0f}, during the fuzz "
          f"{r['swarm_looks_per_s_fuzz']:.0f}")  # fmt: skip
    print("rejection codes (world):", ", ".join(f"{k} {v}" for k, v in sorted(r["rejected_by_code"].items())))
    print("fuzzer's replies:", ", ".join(f"{k} {v}" for k, v in sorted(r["fuzz_replies"].items())))
    print(f"internal errors {r['internal_errors']}, crashed {r['crashed']}, gathered {r['gathered']}, "
          f"invariant violations {r['invariant_violations']}")  # fmt: skip
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    run_main(main)
