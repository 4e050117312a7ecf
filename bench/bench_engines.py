"""Robot cycles per second: the sim engine against the zenoh engine, in one run; prints figures, asserts nothing.

    .venv/bin/python bench/bench_engines.py [--sizes 10,100,1000] [--zenoh-sizes 10,100]
                                            [--schedulers async,fsync,midmove] [--repeats 3] [--breakdown]

Sim: for each n and scheduler, a ``ball`` swarm with ``min`` truncation and a
tiny delta (so it cycles for a long time without gathering) runs until
``--cycles`` robot cycles (moves sent) or a simulated-time budget; the figure
is cycles per wall second of the scheduler loop (median over ``--repeats``)
and per CPU second of this process (what one core does, on a shared machine),
with the CPU time spent in the Compute step (``plan_move``: frame maps and
the rule) per cycle and all the rest per cycle (world core: message coding,
model, event log; the scheduler). The bare rule's CPU time per decision on
one snapshot of the same n is measured beside it. Zenoh: ``gather3d run --until time-limit`` with n robot
processes; cycles are the summary's whole cycles over the run's time (the
swarm keeps cycling: null moves once gathered). n = 1,000 is not run on the
zenoh engine: 1,000 robot processes need ~40 GB of RSS and a router refuses
sessions past about 350 (docs/performance.md).

``async`` runs the compiled pass (:mod:`sim.async_pass`) and ``async-interp`` the same run
through the interpreted loop; after the table, one line per n gives the compiled pass's cycles per
CPU second against issue 10's target and the interpreted loop, and its CPU per cycle split into
the rule (the bare compiled kernel's time per decision, measured apart), the log (the Python side
writing the pass's records, timed in the run) and the rest (the world and the robots' loops, in
the pass).

``--breakdown``: after the rates, one more interpreted async run per n under cProfile,
its time split by where it was spent (each function's own time, by the file
it is in: :data:`PARTS`), printed as CPU microseconds per cycle scaled to the
unprofiled run's CPU per cycle, and as shares. cProfile's cost per call
weighs on the parts that make many small calls, so the shares are a guide,
not a measurement to the microsecond.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gather3d.compiled import compiled_decide
from gather3d.eventlog import EVENTS_FILE
from gather3d.rule import gathering3d
from gather3d.scenarios import SCENARIOS
from gather3d.tolerance import REL_TOL
from orchestrator.run_options import RunRequest, resolve
from sim.engine import SimEngine
from sim.schedulers import AsyncScheduler, make_scheduler

INTERPRETED = "async-interp"
"""The async scheduler's interpreted loop (the compiled pass turned off): ``--schedulers async,async-interp``."""

PARTS: dict[str, tuple[str, ...]] = {
    "rule": ("gather3d/kernel.py", "gather3d/rule.py", "robot_agent/compute.py", "gather3d/frames.py"),
    "world": ("world/model.py", "world/core.py", "gather3d/motion.py", "world/outbox.py", "sim/engine.py"),
    "log": ("gather3d/eventlog.py", "world/logwriter.py", "world/events.py"),
    "loop": ("robot_agent/loop.py", "robot_agent/clock.py", "sim/schedulers.py"),
}
"""Where a cycle's CPU goes, by the source file of the function that spent it (the rest: numpy's
Python wrappers, builtins, C methods: "other"). The sim engine's own calls into the world core
count as the world's."""


TARGETS = {10: 50_000, 100: 20_000, 1000: 2_000}
"""Issue 10's targets: async cycles per CPU second, the full event log on."""


def breakdown(n: int, *, cycles: int, cpu_us_per_cycle: float) -> dict[str, float]:
    """CPU microseconds per cycle by part (:data:`PARTS`, then "other"), from one profiled async run
    of n robots, scaled so that the parts add up to ``cpu_us_per_cycle`` (the unprofiled figure)."""
    prof = cProfile.Profile()
    prof.enable()
    sim_rate(n, INTERPRETED, cycles=cycles)  # the compiled pass is one call: cProfile sees into the loop only
    prof.disable()
    spent = dict.fromkeys([*PARTS, "other"], 0.0)
    for (path, _, _), (_, _, own_s, _, _) in pstats.Stats(prof).stats.items():  # type: ignore[attr-defined]
        part = next((name for name, files in PARTS.items() if path.replace(os.sep, "/").endswith(files)), "other")
        spent[part] += own_s
    total = sum(spent.values()) or 1.0
    return {part: cpu_us_per_cycle * s / total for part, s in spent.items()}


def bare_rule_us(n: int) -> float:
    """CPU microseconds per decision of the bare rule on one ``ball`` snapshot of n robots."""
    p = SCENARIOS["ball"].positions(n, seed=1)
    calls = max(20, 20_000 // n)
    t0 = time.process_time()
    for k in range(calls):
        gathering3d(p, self_index=k % n)
    return (time.process_time() - t0) / calls * 1e6


def sim_rate(n: int, scheduler: str, *, cycles: int) -> dict[str, float]:
    config = resolve(
        RunRequest(robots=n, scenario="ball", seed=1, truncation="min", delta=0.001, run_id="bench", engine="sim")
    )
    out = Path(tempfile.mkdtemp(prefix="bench-sim-"))
    try:
        engine = SimEngine(config, out_dir=out, max_cycles_per_robot=max(1, cycles // n))
        engine.start()
        t0, c0 = time.perf_counter(), time.process_time()
        if scheduler == INTERPRETED:
            AsyncScheduler(config, compiled=False).drive(engine)
        else:
            make_scheduler(scheduler, config).drive(engine)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        engine.stop("stopped")
        moves = engine.stats.moves
        log_mb = (out / EVENTS_FILE).stat().st_size / 1e6
    finally:
        shutil.rmtree(out, ignore_errors=True)
    compiled = engine.stats.extra.get("async_driver") == "compiled"
    # The compiled pass times no Compute step of its own: its rule figure is the bare compiled kernel's.
    rule_s = compiled_rule_us(n) * 1e-6 * engine.stats.looks if compiled else engine.stats.rule_cpu_s
    log_s = engine.stats.records_cpu_s
    return {
        "cycles": moves,
        "cycles_per_s": moves / wall,
        "cycles_per_cpu_s": moves / cpu,
        "rule_us": rule_s / max(engine.stats.looks, 1) * 1e6,
        "other_us": (cpu - rule_s) / max(moves, 1) * 1e6,
        "log_write_us": log_s / max(moves, 1) * 1e6,
        "log_mb": log_mb,
        "compiled": compiled,
    }


_compiled_rule_us: dict[int, float] = {}


def compiled_rule_us(n: int) -> float:
    """CPU microseconds per call of the compiled kernel alone (what the compiled pass calls), on ``ball``
    snapshots of n robots, each robot deciding in turn."""
    if n not in _compiled_rule_us:
        fast = compiled_decide()
        flat = np.ascontiguousarray(SCENARIOS["ball"].positions(n, seed=1), dtype=np.float64).reshape(-1)
        calls = max(50, 50_000 // n)
        t0 = time.process_time()
        for k in range(calls):
            fast(flat, k % n, True, REL_TOL)  # type: ignore[misc]
        _compiled_rule_us[n] = (time.process_time() - t0) / calls * 1e6
    return _compiled_rule_us[n]


def zenoh_rate(n: int, *, seconds: float) -> dict[str, float] | str:
    out = Path(tempfile.mkdtemp(prefix="bench-zenoh-")) / "run"
    cmd = [sys.executable, "-m", "orchestrator", "run", "-n", str(n), "--scenario", "ball", "--seed", "1"]
    cmd += ["--truncation", "min", "--until", "time-limit", "--time-limit", str(seconds), "--no-observer", "-q"]
    cmd += ["--out", str(out)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120 + 0.3 * n, check=False)
        summary_path = out / "summary.json"
        if not summary_path.exists():
            return f"no summary (exit {proc.returncode}): {proc.stderr.strip()[-200:]}"
        s = json.loads(summary_path.read_text())
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)
    cycles = sum(s["cycles_per_robot"])
    return {"cycles": cycles, "cycles_per_s": cycles / max(s["run_t_s"], 1e-9), "run_t_s": s["run_t_s"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10,100,1000")
    ap.add_argument("--zenoh-sizes", default="10,100")
    ap.add_argument("--schedulers", default=f"async,{INTERPRETED},fsync,midmove")
    ap.add_argument("--cycles", type=int, default=20_000, help="sim cycles per measurement (n = 10; scaled down)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--zenoh-seconds", type=float, default=10.0)
    ap.add_argument("--breakdown", action="store_true", help="also split each n's async cycle by part (cProfile)")
    args = ap.parse_args()
    sizes = [int(v) for v in args.sizes.split(",") if v]
    zsizes = [int(v) for v in args.zenoh_sizes.split(",") if v]
    print(f"{'engine':<8} {'scheduler':<9} {'n':>5} {'cycles/s':>10} {'per CPU s':>10} {'rule us':>9} {'other us':>9} "
          f"{'bare rule us':>12} {'cycles':>7} {'log MB':>7} {'log B/cycle':>11}")  # fmt: skip
    sim_at: dict[int, float] = {}
    per_cpu: dict[int, list[float]] = {}
    per_cpu_interp: dict[int, list[float]] = {}
    split: dict[int, tuple[float, float, float]] = {}  # n -> compiled pass: rule, log, whole CPU us per cycle
    cpu_at: dict[int, tuple[int, float]] = {}  # n -> (cycles measured, CPU us per async cycle)
    for n in sizes:
        bare = bare_rule_us(n)
        # Fewer cycles for big swarms (a cycle costs ~n), but at least 5 per robot: every robot's first
        # Look is at t = 0 and a run stopped by the Look budget leaves up to n Looks without their Move,
        # so with 2 per robot (as before) a quarter of the Looks measured at n = 1,000 had no cycle counted.
        cycles = max(5 * n, int(args.cycles * min(1.0, 10 / n) * (4 if n >= 100 else 1)))
        for sched in args.schedulers.split(","):
            runs = [sim_rate(n, sched, cycles=cycles) for _ in range(args.repeats if n <= 100 else 1)]
            med = sorted(runs, key=lambda r: r["cycles_per_s"])[len(runs) // 2]
            spread = [r["cycles_per_s"] for r in runs]
            if sched == "async":
                sim_at[n] = statistics.median(spread)
                cpu_at[n] = (cycles, 1e6 / med["cycles_per_cpu_s"])
                per_cpu[n] = [r["cycles_per_cpu_s"] for r in runs]
                split[n] = (med["rule_us"], med["log_write_us"], 1e6 / med["cycles_per_cpu_s"])
            if sched == INTERPRETED:
                per_cpu_interp[n] = [r["cycles_per_cpu_s"] for r in runs]
            print(
                f"{'sim':<8} {sched:<9} {n:>5} {med['cycles_per_s']:>10,.0f} {med['cycles_per_cpu_s']:>10,.0f} "
                f"{med['rule_us']:>9.0f} "
                f"{med['other_us']:>9.0f} {bare:>12.0f} {int(med['cycles']):>7} {med['log_mb']:>7.1f} "
                f"{med['log_mb'] * 1e6 / max(med['cycles'], 1):>11,.0f}"
                + (f"   (min..max {min(spread):,.0f}..{max(spread):,.0f})" if len(runs) > 1 else "")
            )
    for n, rates in per_cpu.items():
        target = TARGETS.get(n)
        line = f"async n = {n}: {statistics.median(rates):,.0f} cycles per CPU s (median of {len(rates)})"
        if target:
            line += f", target {target:,}: {'met' if statistics.median(rates) >= target else 'NOT met'}"
        if n in per_cpu_interp:
            ratio = statistics.median(rates) / statistics.median(per_cpu_interp[n])
            line += f"; {ratio:.2f}x the interpreted loop"
        if n in split:
            rule_us, log_us, whole_us = split[n]
            line += (f"; per cycle {whole_us:.1f} us = rule {rule_us:.1f} + log {log_us:.1f} "
                     f"+ world and loop {whole_us - rule_us - log_us:.1f}")  # fmt: skip
        print(line)
    if args.breakdown:
        print(f"{'async cycle, CPU us':<22} {'n':>5} " + " ".join(f"{p:>14}" for p in [*PARTS, "other"]))
        for n, (cycles, cpu_us) in cpu_at.items():
            parts = breakdown(n, cycles=cycles, cpu_us_per_cycle=cpu_us)
            cells = " ".join(f"{us:>7.1f} ({100 * us / cpu_us:>3.0f}%)" for us in parts.values())
            print(f"{'':<22} {n:>5} {cells}")
    for n in zsizes:
        z = zenoh_rate(n, seconds=args.zenoh_seconds)
        if isinstance(z, str) or z["cycles"] == 0:
            z = z if isinstance(z, str) else f"no whole cycle in {z['run_t_s']:.1f} s (robots not ready in time?)"
            print(f"{'zenoh':<8} {'async':<9} {n:>5}   failed: {z}")
            continue
        ratio = f"   sim async / zenoh = {sim_at[n] / z['cycles_per_s']:.1f}x" if n in sim_at else ""
        print(f"{'zenoh':<8} {'async':<9} {n:>5} {z['cycles_per_s']:>10,.0f} {'':>10} {'':>9} {'':>9} {'':>12} "
              f"{int(z['cycles']):>7} {'':>7}{ratio}")  # fmt: skip
    for n in sizes:
        if n not in zsizes:
            print(f"{'zenoh':<8} {'async':<9} {n:>5}   not run (see the docstring: {n} robot processes)")
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load {load:.1f}, numpy {np.__version__}, python {sys.version.split()[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
