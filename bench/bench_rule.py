"""Throughput of the core rule, interpreted and compiled, and of ``gather3d decide``; prints figures, asserts nothing.

    .venv/bin/python bench/bench_rule.py [--repeats 7] [--lines 10000]

For snapshots of 10, 100 and 1,000 positions (the built-in ``ball`` scenario
and ``random-cocircular-top``, which exercises the co-circle branch), each
repeat times a fixed set of seeded snapshots decided for robot 0 and reports
decisions per second of this process's CPU time (the figure to quote on a
shared, busy machine: other processes' load barely moves it), median over
repeats with the spread (min..max), and the median's microseconds per
decision. Each row does so for the interpreted kernel (what robot processes
run) and, when numba is installed, the compiled one (what the sim engine
selects), repeats of the two alternating, and their ratio. The compiled
kernel is loaded (or compiled) first and the time it took is printed. Then
it pipes ``--lines`` ten-point snapshots through the real ``gather3d decide``
console script and reports lines per second of the child's CPU time and of
wall time (median of three runs; the wall time includes interpreter start-up).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gather3d.compiled import cache_dir, compiled_decide
from gather3d.rule import rule_for
from gather3d.scenarios import SCENARIOS


def _rates(rule_name: str, scenario: str, n: int, *, repeats: int, compiled: bool) -> dict[bool, list[float]]:
    """Decisions per CPU second of each repeat, interpreted (key False) and, if asked, compiled (True).

    The two paths alternate repeat by repeat, so both see the same load.
    """
    snaps = [SCENARIOS[scenario].positions(n, seed=seed) for seed in range(20)]
    paths = [False, True] if compiled else [False]
    rules = {path: rule_for(rule_name, compiled=path) for path in paths}
    calls: dict[bool, int] = {}
    for path in paths:
        # Enough calls per repeat that one repeat takes roughly 0.2 s.
        t0 = time.perf_counter()
        for p in snaps:
            rules[path](p, self_index=0)
        per_call = (time.perf_counter() - t0) / len(snaps)
        calls[path] = max(len(snaps), int(0.2 / per_call))
    rates: dict[bool, list[float]] = {path: [] for path in paths}
    for _ in range(repeats):
        for path in paths:
            c0 = time.process_time()
            for c in range(calls[path]):
                rules[path](snaps[c % len(snaps)], self_index=0)
            rates[path].append(calls[path] / (time.process_time() - c0))
    return rates


def _decide_batch(lines: int, *, runs: int) -> tuple[float, float]:
    """(median child CPU seconds, median wall seconds) of ``gather3d decide`` on ``lines`` lines."""
    exe = shutil.which("gather3d", path=str(Path(sys.executable).parent))
    if exe is None:
        raise SystemExit("bench_rule: the gather3d console script is not installed next to this python")
    rng = np.random.default_rng(0)
    payload = "".join(
        json.dumps({"points": rng.normal(size=(10, 3)).round(6).tolist(), "self": int(rng.integers(10))}) + "\n"
        for _ in range(lines)
    ).encode()
    cpus, walls = [], []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run([exe, "decide"], input=payload, capture_output=True, check=True)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        if out.stdout.count(b"\n") != lines:
            raise SystemExit("bench_rule: decide did not answer every line")
    return statistics.median(cpus), statistics.median(walls)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per case (median reported)")
    parser.add_argument("--lines", type=int, default=10_000, help="lines in the decide batch")
    args = parser.parse_args(argv)
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    compiled = compiled_decide() is not None
    if compiled:
        print(f"compiled kernel ready in {time.perf_counter() - t0:.2f} s (numba cache: {cache_dir()})")
    else:
        print("numba is not installed: interpreted figures only (pip install 'gather3d[fast]')")
    print(
        f"{'rule':<16} {'scenario':<22} {'n':>5} {'interpreted/CPU-s':>18} {'min..max':>17} "
        f"{'us':>7} {'compiled/CPU-s':>15} {'min..max':>19} {'us':>6} {'ratio':>6}"
    )
    for scenario in ("ball", "random-cocircular-top"):
        for n in (10, 100, 1000):
            for rule_name in ("gathering3d", "gathering3d-mec"):
                rates = _rates(rule_name, scenario, n, repeats=args.repeats, compiled=compiled)
                med = statistics.median(rates[False])
                row = (
                    f"{rule_name:<16} {scenario:<22} {n:>5} {med:>18,.0f} "
                    f"{min(rates[False]):>8,.0f}..{max(rates[False]):<8,.0f} {1e6 / med:>7.1f}"
                )
                if compiled:
                    fast = statistics.median(rates[True])
                    row += (
                        f" {fast:>15,.0f} {min(rates[True]):>9,.0f}..{max(rates[True]):<9,.0f}"
                        f" {1e6 / fast:>6.1f} {fast / med:>6.1f}"
                    )
                print(row)
    cpu, wall = _decide_batch(args.lines, runs=3)
    print(
        f"gather3d decide: {args.lines:,} ten-point lines: {cpu:.2f} CPU-s ({args.lines / cpu:,.0f} lines/CPU-s), "
        f"{wall:.2f} s wall ({args.lines / wall:,.0f} lines/s), median of 3"
    )
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
