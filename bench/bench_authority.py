"""What the world as the authority costs: the robots' Looks in a secured run against an insecure one.

    .venv/bin/python bench/bench_authority.py [--sizes 10 100] [--window 15] [--repeats 1] [--no-observer]

For each N it runs the real thing twice (or ``2 x --repeats`` times) in one
invocation: ``gather3d run --robots N --scenario ball --seed 1 --until
time-limit --time-limit W --robot-stats``, once secured (the default: usrpwd
authentication, every process its own user, the router's default-deny access
control, ``transport/security.py``) and once with ``--insecure``. The order
alternates (secured first for the first size, insecure first for the next,
and flips again on each repeat) so that a drift of the machine's load does not
always fall on the same side. The observer runs (as ``gather3d run`` starts
it) unless ``--no-observer``.

From each run: every robot's Look round trips (``stats/robot-K.json``
``look_rtt_s``, measured in the robot process, so they include its wait for
a core at nice 19), the CPU share over the window of the world, the
orchestrator, the observer and the robots together (``/proc/<pid>/stat``; the
embedded router lives in the orchestrator's process, so its share is where
the router's authentication and access control would show) and each one's
CPU per swarm cycle, whole swarm cycles per second, and signs of lost
publications: robots' ``move_end`` timeouts, Looks or Moves with no reply,
and the events the observer received against those the world logged.

Prints a row per run, then per N the pooled Look p50 and p99 of each mode,
their ratios secured / insecure (aim of issue 8: at most 1.10 at p50), the
ratio of the medians over runs of each run's p50 (less swayed by one run hit
by a burst of load), and one JSON line per N. Asserts nothing. Every process
it starts is stopped on the way out (Ctrl-C and SIGTERM included); run
directories live in a temporary directory that is removed at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from procs import cpu_s, pct, run_main, sigterm_as_interrupt, spawn, stop_run, wait_event

from gather3d.eventlog import EVENTS_FILE, read_events

MODES = ("secured", "insecure")
COMPONENTS = ("world", "orchestrator", "observer", "robots")


def component_cpu_s(orchestrator_pid: int, pids: dict[str, int]) -> dict[str, float] | None:
    """CPU seconds so far of the run's orchestrator, world, observer and robots (summed); None if one is gone."""
    out = dict.fromkeys(COMPONENTS, 0.0)
    for name, pid in [("orchestrator", orchestrator_pid), *pids.items()]:
        seconds = cpu_s(pid)
        if seconds is None:
            return None
        out[name if name in COMPONENTS else "robots"] += seconds
    return out


def run_once(
    n: int, *, secured: bool, window_s: float, clock_scale: float, observer: bool, out: Path
) -> dict[str, Any]:
    """One ``gather3d run`` of ``n`` robots in ``out``; its Look round trips and CPU shares."""
    args = ["-m", "orchestrator", "run", "--robots", str(n), "--scenario", "ball", "--seed", "1",
            "--until", "time-limit", "--time-limit", str(window_s), "--robot-stats", "--quiet",
            "--clock-scale", str(clock_scale), "--out", str(out)]  # fmt: skip
    if not secured:
        args.append("--insecure")
    if not observer:
        args.append("--no-observer")
    load = os.getloadavg()[0]
    log = out.with_name(out.name + ".log")
    run: subprocess.Popen[bytes] | None = None
    # (wall, CPU seconds per component: world, orchestrator (with the embedded router), observer, robots summed)
    samples: list[tuple[float, dict[str, float]]] = []
    try:
        run = spawn(args, log)
        if not wait_event(out / EVENTS_FILE, run, 60.0 + 0.5 * n, "run_start"):
            raise SystemExit(f"N={n}: the run did not start:\n{log.read_text(errors='replace')[-3000:]}")
        t_start = time.monotonic()
        pids = json.loads((out / "processes.json").read_text())
        while run.poll() is None:
            now = time.monotonic()
            if now <= t_start + window_s:
                cpu = component_cpu_s(run.pid, pids)
                if cpu is not None:
                    samples.append((now, cpu))
            time.sleep(0.25)
    finally:
        if run is not None:
            stop_run(run, out)
    summary = json.loads((out / "summary.json").read_text())
    looks: list[float] = []
    lost = {"move_end_timeouts": 0, "no_replies": 0, "refusals": 0}
    stats_files = sorted((out / "stats").glob("robot-*.json"))
    for f in stats_files:
        doc = json.loads(f.read_text())
        looks.extend(doc["look_rtt_s"])
        for k in lost:
            lost[k] += int(doc["stats"].get(k, 0))
    shares = dict.fromkeys(COMPONENTS, float("nan"))
    if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
        (t0, c0), (t1, c1) = samples[0], samples[-1]
        shares = {k: (c1[k] - c0[k]) / (t1 - t0) for k in COMPONENTS}
    cycles_per_s = sum(summary["cycles_per_robot"]) / (summary["run_t_s"] or float("nan"))
    events = sum(1 for _ in read_events(out / EVENTS_FILE))
    observed = observer_dropped = None
    if (out / "observer.json").exists():
        doc = json.loads((out / "observer.json").read_text())
        observed, observer_dropped = doc.get("events"), doc.get("dropped")
    return {
        "n": n,
        "mode": "secured" if secured else "insecure",
        "load_avg_1m": load,
        "looks": len(looks),
        "look_rtt_s": looks,
        "look_p50_ms": 1e3 * pct(looks, 0.50),
        "look_p99_ms": 1e3 * pct(looks, 0.99),
        "world_cpu_share": shares["world"],
        "orchestrator_cpu_share": shares["orchestrator"],
        "observer_cpu_share": shares["observer"],
        "robots_cpu_share": shares["robots"],
        "cycles_per_s": cycles_per_s,
        # CPU per whole swarm cycle, by component (microseconds): where a secured cycle spends more.
        "cpu_us_per_cycle": {k: 1e6 * v / cycles_per_s for k, v in shares.items()},
        "gathered": summary["gathered"],
        "ready_s": summary["orchestrator"]["ready_s"],
        "robot_stats_files": len(stats_files),
        **lost,
        "rejected": summary["rejected_total"],
        "world_events": events,
        "observer_events": observed,
        "observer_dropped": observer_dropped,
    }


COLS = [("N", 4), ("mode", 8), ("load", 5), ("looks", 6), ("p50 ms", 7), ("p99 ms", 7), ("world cpu", 9),
        ("router+orch", 11), ("robots cpu", 10), ("cyc/s", 6), ("ready s", 7), ("gathered", 8), ("end t/o", 7),
        ("no reply", 8), ("obs/world ev", 13), ("obs drop", 8)]  # fmt: skip


def row(r: dict[str, Any]) -> str:
    obs = "-" if r["observer_events"] is None else f"{r['observer_events']}/{r['world_events']}"
    cells = [r["n"], r["mode"], f"{r['load_avg_1m']:.1f}", r["looks"], f"{r['look_p50_ms']:.2f}",
             f"{r['look_p99_ms']:.1f}", f"{100 * r['world_cpu_share']:.0f}%",
             f"{100 * r['orchestrator_cpu_share']:.0f}%", f"{100 * r['robots_cpu_share']:.0f}%",
             f"{r['cycles_per_s']:.0f}", f"{r['ready_s']:.1f}",
             "yes" if r["gathered"] else "no", r["move_end_timeouts"], r["no_replies"], obs,
             "-" if r["observer_dropped"] is None else r["observer_dropped"]]  # fmt: skip
    return " ".join(f"{c!s:>{w}}" for c, (_, w) in zip(cells, COLS, strict=True))


def compare(n: int, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled figures per mode for size ``n`` and the ratios secured / insecure."""
    out: dict[str, Any] = {"n": n, "runs_per_mode": len(runs) // 2}
    for mode in MODES:
        mine = [r for r in runs if r["mode"] == mode]
        looks = [x for r in mine for x in r["look_rtt_s"]]
        out[mode] = {
            "looks": len(looks),
            "look_p50_ms": 1e3 * pct(looks, 0.50),
            "look_p99_ms": 1e3 * pct(looks, 0.99),
            "run_look_p50_ms": [r["look_p50_ms"] for r in mine],
            "world_cpu_share": [r["world_cpu_share"] for r in mine],
            "orchestrator_cpu_share": [r["orchestrator_cpu_share"] for r in mine],
            "cycles_per_s": [r["cycles_per_s"] for r in mine],
            "cpu_us_per_cycle_median": {
                k: statistics.median(r["cpu_us_per_cycle"][k] for r in mine) for k in COMPONENTS
            },
            "move_end_timeouts": sum(r["move_end_timeouts"] for r in mine),
            "no_replies": sum(r["no_replies"] for r in mine),
            "observer_events": [r["observer_events"] for r in mine],
            "observer_dropped": [r["observer_dropped"] for r in mine],
            "world_events": [r["world_events"] for r in mine],
            "load_avg_1m": [r["load_avg_1m"] for r in mine],
        }
    sec, ins = out["secured"], out["insecure"]
    out["ratio_p50"] = sec["look_p50_ms"] / ins["look_p50_ms"]
    # Less swayed by one run under a burst of load: the median over runs of each run's p50.
    out["ratio_median_run_p50"] = statistics.median(sec["run_look_p50_ms"]) / statistics.median(ins["run_look_p50_ms"])
    out["ratio_p99"] = sec["look_p99_ms"] / ins["look_p99_ms"]
    out["aim_p50_at_most_1_10"] = out["ratio_p50"] <= 1.10
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--window", type=float, default=15.0, help="seconds each run cycles after its start")
    ap.add_argument("--repeats", type=int, default=1, help="secured/insecure pairs per size")
    ap.add_argument("--clock-scale", type=float, default=1.0, help="robots' waits (0: none)")
    ap.add_argument("--no-observer", action="store_true", help="runs without the observer process")
    args = ap.parse_args()
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}; window {args.window} s; "
          f"{args.repeats} pair(s) per size; observer {'off' if args.no_observer else 'on'}; "
          f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}")  # fmt: skip
    print(" ".join(f"{c:>{w}}" for c, w in COLS), flush=True)
    results = []
    with sigterm_as_interrupt(), tempfile.TemporaryDirectory(prefix="bench_authority_") as tmp:
        for i, n in enumerate(args.sizes):
            runs = []
            for rep in range(args.repeats):
                order = (True, False) if (i + rep) % 2 == 0 else (False, True)
                for secured in order:
                    out = Path(tmp) / f"n{n}-{rep}-{'secured' if secured else 'insecure'}"
                    r = run_once(n, secured=secured, window_s=args.window, clock_scale=args.clock_scale,
                                 observer=not args.no_observer, out=out)  # fmt: skip
                    print(row(r), flush=True)
                    runs.append(r)
            results.append(compare(n, runs))
    print()
    print(f"{'N':>4} {'looks sec/ins':>13} {'p50 sec':>8} {'p50 ins':>8} {'ratio':>6} {'p99 sec':>8} {'p99 ins':>8} "
          f"{'ratio':>6} {'run-p50 ratio':>13} {'world cpu sec/ins':>17}")  # fmt: skip
    for c in results:
        sec, ins = c["secured"], c["insecure"]
        cpu = "/".join(f"{100 * sum(m['world_cpu_share']) / len(m['world_cpu_share']):.0f}%" for m in (sec, ins))
        print(f"{c['n']:>4} {sec['looks']:>6}/{ins['looks']:<6} {sec['look_p50_ms']:>8.2f} {ins['look_p50_ms']:>8.2f} "
              f"{c['ratio_p50']:>6.2f} {sec['look_p99_ms']:>8.1f} {ins['look_p99_ms']:>8.1f} {c['ratio_p99']:>6.2f} "
              f"{c['ratio_median_run_p50']:>13.2f} {cpu:>17}")  # fmt: skip
    print("\nCPU per swarm cycle (us, median over runs), secured / insecure:")
    for c in results:
        cells = [
            f"{k} {c['secured']['cpu_us_per_cycle_median'][k]:.0f} / {c['insecure']['cpu_us_per_cycle_median'][k]:.0f}"
            for k in COMPONENTS
        ]
        print(f"{c['n']:>4} " + "; ".join(cells))
    for c in results:
        print(json.dumps(c))
    return 0


if __name__ == "__main__":
    run_main(main)
