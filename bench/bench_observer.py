"""Observer logging cost per step, and recording size per minute of run, at 10, 100 and 200 robots.

A step is one event that changes what the 3D view shows (the start, a crash,
the start or end of a move that goes somewhere): the robots' cloud, a trail
segment, the figures that changed. Decisions (their geometry) and null moves
are timed apart; "per event" is the mean over every event of the log. The event
logs are real ones: the sim engine's (tests/sim_fixtures.py: the world's own
core, the robots' own loop), so their ``t_s`` follows the runtime's clock model
and "per minute" means per minute of run time. Everything goes through the
observer's one logging module, as the live process and ``gather3d record`` do.

With ``--real SECONDS`` it also runs real swarms (``gather3d run --until
time-limit``, world, robots and observer processes on this machine) and
reports what the live observer did: the events the world logged per second,
the observer's logging time per event, what it dropped, and the recording's
size per minute of that run.

    .venv/bin/python bench/bench_observer.py [--robots 10 100 200] [--events 6000] [--real 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from sim_fixtures import make_config, simulate

from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.rule import RULES
from observer.matching import DecisionMatcher
from observer.recording import SwarmRecorder, open_recording, robot_radius_for


def bench(n: int, *, max_events: int, seed: int, tmp: Path) -> dict[str, float]:
    run_dir = tmp / f"n{n}"
    # Truncation "min": every move longer than delta stops at delta, so the swarm makes many real steps.
    config = make_config(scenario="ball", n=n, seed=seed, truncation="min", run_id=f"bench-{n}")
    # The swarm keeps cycling after it gathers (as with --until time-limit): a sustained rate.
    sim = simulate(run_dir, config, max_events=max_events, until_gathered=False, time_limit_s=3600.0)
    events = sim.events
    initial = np.array(sim.config.positions)
    path = run_dir / "recording.rrd"
    rec = open_recording(path, run_id=sim.config.run_id)
    recorder = SwarmRecorder(rec, initial_positions=initial, robot_radius=robot_radius_for(initial))
    matcher = DecisionMatcher(RULES[sim.config.algorithm], use_telemetry=False)
    step_s: list[float] = []
    step_cpu_s: list[float] = []
    decision_cpu_s: list[float] = []
    t_all, cpu_all = time.perf_counter(), time.process_time()
    for e in events:
        t0, c0, frames = time.perf_counter(), time.thread_time(), recorder.frames
        recorder.log_event(e)
        if recorder.frames > frames:
            step_s.append(time.perf_counter() - t0)
            step_cpu_s.append(time.thread_time() - c0)
        c1 = time.thread_time()
        for ready in matcher.on_event(e):
            recorder.log_decision(ready.geometry, seq=ready.seq, t_s=ready.t_s)
            decision_cpu_s.append(time.thread_time() - c1)
    recorder.flush()
    rec.flush()
    rec.disconnect()
    total_s = time.perf_counter() - t_all
    # Process CPU includes Rerun's own encoder and writer threads.
    cpu_s = time.process_time() - cpu_all
    run_min = (float(events[-1]["t_s"]) - float(events[0]["t_s"])) / 60.0
    size = path.stat().st_size
    step_s.sort()
    step_cpu_s.sort()
    return {
        "robots": n,
        "events": len(events),
        "steps": len(step_s),
        "step_p50_ms": 1e3 * statistics.median(step_s),
        "step_p99_ms": 1e3 * step_s[int(0.99 * (len(step_s) - 1))],
        "step_cpu_p50_ms": 1e3 * statistics.median(step_cpu_s),
        "step_cpu_p99_ms": 1e3 * step_cpu_s[int(0.99 * (len(step_cpu_s) - 1))],
        "decision_cpu_p50_ms": 1e3 * statistics.median(decision_cpu_s),
        "process_cpu_per_event_ms": 1e3 * cpu_s / len(events),
        "events_per_s": len(events) / total_s,
        "run_min": run_min,
        "size_mib": size / 2**20,
        "mib_per_min": size / 2**20 / run_min if run_min > 0 else float("nan"),
        "kib_per_step": size / 1024 / len(step_s),
    }


def bench_real(n: int, *, window_s: float, tmp: Path) -> dict[str, float] | None:
    """The live observer's figures in a real run of ``n`` robots, or None if the run failed."""
    out = tmp / f"real-{n}"
    cmd = [sys.executable, "-m", "orchestrator", "run", "--robots", str(n), "--scenario", "ball", "--seed", "1",
           "--until", "time-limit", "--time-limit", str(window_s), "--quiet", "--out", str(out)]  # fmt: skip
    repo = Path(__file__).resolve().parents[1]
    subprocess.run(cmd, cwd=repo, timeout=window_s + 120 + n, check=False, stdout=subprocess.DEVNULL)
    if not (out / "observer.json").exists() or not (out / EVENTS_FILE).exists():
        return None
    stats = json.loads((out / "observer.json").read_text())
    lines = list(read_events(out / EVENTS_FILE))
    run_s = lines[-1]["t_s"]
    if run_s <= 0.0:
        return None
    size = (out / "recording.rrd").stat().st_size
    return {
        "robots": n,
        "events": len(lines),
        "events_per_s": len(lines) / run_s,
        "received": stats["events"],
        "dropped": stats["dropped"] + stats["seq_gaps"],
        "logging_ms_per_event": 1e3 * stats["logging_s"] / max(stats["events"], 1),
        "from_telemetry": stats["decisions_from_telemetry"],
        "recomputed": stats["decisions_recomputed"],
        "mib_per_min": size / 2**20 / (run_s / 60.0),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, nargs="+", default=[10, 100, 200])
    p.add_argument("--events", type=int, default=6000, help="event log length per size (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--real", type=float, default=0.0, metavar="SECONDS", help="also time real runs this long")
    args = p.parse_args(argv)
    print(
        f"{'robots':>6} {'events':>7} {'steps':>6} {'wall p50':>9} {'wall p99':>9} {'cpu p50':>8} {'cpu p99':>8} "
        f"{'decision':>8} {'per event':>9} {'events/s':>9} {'run min':>8} {'MiB':>6} {'MiB/min':>8} {'KiB/step':>8}"
    )
    print(
        "(ms per step: wall and the logging thread's CPU; decision: CPU p50 per decision recomputed and logged; "
        "per event: process CPU, Rerun's threads included)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            r = bench(n, max_events=args.events, seed=args.seed, tmp=Path(tmp))
            print(
                f"{r['robots']:>6} {r['events']:>7} {r['steps']:>6} {r['step_p50_ms']:>9.3f} {r['step_p99_ms']:>9.3f} "
                f"{r['step_cpu_p50_ms']:>8.3f} {r['step_cpu_p99_ms']:>8.3f} {r['decision_cpu_p50_ms']:>8.3f} "
                f"{r['process_cpu_per_event_ms']:>9.3f} "
                f"{r['events_per_s']:>9.0f} {r['run_min']:>8.3f} {r['size_mib']:>6.2f} {r['mib_per_min']:>8.1f} "
                f"{r['kib_per_step']:>8.2f}",
                flush=True,
            )
        if args.real > 0:
            print(f"\nreal runs ({args.real:g} s of swarm cycling each, observer on):")
            print(
                f"{'robots':>6} {'events':>7} {'events/s':>9} {'received':>9} {'lost':>6} {'log ms/event':>12} "
                f"{'telemetry':>9} {'recomputed':>10} {'MiB/min':>8}"
            )
            for n in args.robots:
                q = bench_real(n, window_s=args.real, tmp=Path(tmp))
                if q is None:
                    print(f"{n:>6} the run failed (see the error above)", flush=True)
                    continue
                print(
                    f"{q['robots']:>6} {q['events']:>7} {q['events_per_s']:>9.0f} {q['received']:>9} "
                    f"{q['dropped']:>6} {q['logging_ms_per_event']:>12.3f} {q['from_telemetry']:>9} "
                    f"{q['recomputed']:>10} {q['mib_per_min']:>8.1f}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
