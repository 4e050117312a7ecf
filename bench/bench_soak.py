"""Soak: a long zenoh run with the swarm cycling, its processes' memory sampled; prints a table.

    .venv/bin/python bench/bench_soak.py [--robots 200] [--minutes 10] [--every 10]

Runs ``gather3d run --robots N --until time-limit --time-limit MINUTES*60`` (an embedded router in
the orchestrator's process, the world, the observer, N robot processes) and every ``--every``
seconds samples the resident memory (VmRSS, MB) of the orchestrator (which hosts the router), the
world, the observer and three robots (0, N/2, N-1), and the event log's size. At the end it prints
the table, each process's growth after the first minute (the largest sample after minute one
against the sample at minute one: the aim is at most 10 %), the requests the world refused
(``rejected_total``), the robots lost (crashed), and what the observer dropped or refused
(``observer.json``). Asserts nothing: the figures go to docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from procs import run_main, sigterm_as_interrupt, spawn, stop_run, wait_file

from gather3d.eventlog import events_path

AIM_GROWTH = 0.10


def rss_mb(pid: int) -> float | None:
    """Resident memory of ``pid`` in MB, None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=200)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directory here (default: a temporary one)")
    args = ap.parse_args()
    n, seconds = args.robots, args.minutes * 60.0
    out = args.keep or Path(tempfile.mkdtemp(prefix="bench-soak-"))
    run_dir = out / "run"
    cmd = ["-m", "orchestrator", "run", "--robots", str(n), "--seed", "1", "--until", "time-limit"]
    cmd += ["--time-limit", str(seconds), "--out", str(run_dir), "--quiet"]
    print(f"soak: {n} robots for {args.minutes:g} min, a sample every {args.every:g} s (run in {run_dir})", flush=True)
    rows: list[dict[str, float | None]] = []
    names: dict[str, str] = {}
    with sigterm_as_interrupt():
        out.mkdir(parents=True, exist_ok=True)
        proc = spawn(cmd, out / "run.log")
        try:
            if not wait_file(run_dir / "processes.json", proc, timeout_s=60.0 + 0.5 * n):
                print(f"soak: the run did not start its processes (see {out / 'run.log'})", file=sys.stderr)
                return 1
            if not wait_file(events_path(run_dir), proc, timeout_s=60.0 + 0.5 * n, text=None):
                return 1
            while len(json.loads((run_dir / "processes.json").read_text())) < n + 2 and proc.poll() is None:
                time.sleep(0.5)
            pids = json.loads((run_dir / "processes.json").read_text())
            watched = {"router": proc.pid, "world": pids["world"], "observer": pids["observer"]}
            for k in (0, n // 2, n - 1):
                watched[f"robot-{k}"] = pids[f"robot-{k}"]
            names = {name: name for name in watched}
            t0 = time.monotonic()
            while proc.poll() is None:
                row: dict[str, float | None] = {"t_s": time.monotonic() - t0}
                for name, pid in watched.items():
                    row[name] = rss_mb(pid)
                if row["world"] is None:
                    break  # the run is over: the orchestrator now summarizes the log (not the run's memory)
                log_path = events_path(run_dir)
                row["log_mb"] = log_path.stat().st_size / 1e6 if log_path.exists() else None
                rows.append(row)
                print("  " + "  ".join(_cell(k, v) for k, v in row.items()), flush=True)
                deadline = time.monotonic() + args.every
                while proc.poll() is None and time.monotonic() < deadline:
                    time.sleep(0.2)
            proc.wait()
        finally:
            stop_run(proc, run_dir)
    _report(rows, names, run_dir, status=proc.returncode)
    if args.keep is None:
        shutil.rmtree(out, ignore_errors=True)
    return 0


def _cell(name: str, value: float | None) -> str:
    if value is None:
        return f"{name} -"
    return f"{name} {value:.0f}" if name == "t_s" else f"{name} {value:.1f}"


def _report(rows: list[dict[str, float | None]], names: dict[str, str], run_dir: Path, *, status: int | None) -> None:
    print(f"\nrun exit status {status}")
    header = ["t (s)", *names, "log MB"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        cells = [f"{row['t_s']:.0f}", *(_mb(row.get(name)) for name in names), _mb(row.get("log_mb"))]
        print("| " + " | ".join(cells) + " |")
    after = [r for r in rows if (r["t_s"] or 0.0) >= 60.0]
    if after:
        print("\ngrowth after the first minute (largest sample / the sample at 1 min - 1; aim <= 10 %):")
        for name in names:
            base = after[0].get(name)
            later = [r[name] for r in after if r.get(name) is not None]
            if base and later:
                growth = max(later) / base - 1.0  # type: ignore[type-var,operator]
                verdict = "flat" if growth <= AIM_GROWTH else "GROWS"
                print(f"  {name}: {base:.1f} -> max {max(later):.1f} MB ({growth * 100:+.1f} %, {verdict})")  # type: ignore[type-var]
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        print(
            f"\ncycles {sum(summary.get('cycles_per_robot') or [])}, refused requests {summary.get('rejected_total')} "
            f"{summary.get('rejected')}, robots lost {summary['n_robots'] - summary['alive']} of {summary['n_robots']}"
        )
    except (OSError, ValueError, KeyError) as exc:
        print(f"no usable summary.json: {exc}")
    try:
        obs = json.loads((run_dir / "observer.json").read_text())
        print(
            f"observer: received {obs.get('received')}, dropped {obs.get('dropped')}, events {obs.get('events')}, "
            f"seq gaps {obs.get('seq_gaps')}, malformed {obs.get('malformed')}, ended {obs.get('ended')}"
        )
    except (OSError, ValueError) as exc:
        print(f"no usable observer.json: {exc}")


def _mb(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


if __name__ == "__main__":
    run_main(main)
