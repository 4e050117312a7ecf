"""The event log at scale: bytes per robot cycle, and the readers' memory and time on a large log.

    .venv/bin/python bench/bench_log.py [--robots 100] [--mb 1000] [--dir DIR] [--commands summary,report,replay,record]

Makes (once: a ``--dir`` that already holds one is reused) a sim run of
``--robots`` robots that keeps cycling (``min`` truncation, a tiny delta,
``--until time-limit``) until its log is about ``--mb`` MB, then runs each
reader on it in a process of its own and prints its wall time and peak RSS
(the reader's ``VmHWM``, polled every 0.1 s): ``summary`` (``summarize`` of the log, what a
run writes as ``summary.json``), ``report``, ``replay`` and ``record``
(``gather3d report``/``replay``/``record``). Memory must not grow with the
log: compare two sizes (``--mb 100`` then ``--mb 1000``), or, with ``--rss-every S``, read the
samples taken every S seconds along one reader's pass (its RSS and how far into the log it has
read, from the log's file offset in ``/proc/PID/fdinfo``). Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from procs import REPO, run_main

from gather3d.eventlog import EVENTS_FILE, read_events
from orchestrator.run_options import RunRequest, resolve
from sim.run import run_sim

SUMMARY = "import sys; from pathlib import Path; from gather3d.eventlog import read_events; " \
          "from gather3d.metrics import summarize; s = summarize(read_events(Path(sys.argv[1]))); " \
          "print(s['looks'], sum(s['cycles_per_robot']))"  # fmt: skip
READERS = {
    "summary": [sys.executable, "-c", SUMMARY, "{log}"],
    "report": [sys.executable, "-m", "orchestrator", "report", "{dir}"],
    "replay": [sys.executable, "-m", "orchestrator", "replay", "{dir}"],
    "record": [sys.executable, "-m", "orchestrator", "record", "{dir}", "--out", "{tmp}/bench.rrd"],
}


def make_log(run_dir: Path, *, robots: int, mb: float) -> dict[str, float]:
    """A sim run into ``run_dir`` whose log is about ``mb`` MB; its figures."""
    config = resolve(
        RunRequest(
            robots=robots,
            scenario="ball",
            seed=1,
            truncation="min",
            delta=1e-6,
            time_limit_s=1e9,
            run_id="log",
            engine="sim",
        )
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(config.to_dict()))
    # A pilot run gives the bytes per cycle, hence the cycles that make the wanted size.
    pilot = Path(tempfile.mkdtemp(prefix="bench-log-pilot-"))
    run_sim(config, out_dir=pilot, max_cycles_per_robot=20, until_gathered=False, write_summary=False)
    per_cycle = (pilot / EVENTS_FILE).stat().st_size / max(1, sum(1 for e in read_events(pilot / EVENTS_FILE)
                                                                  if e["kind"] == "move_end"))  # fmt: skip
    cycles = int(mb * 1e6 / per_cycle)
    t0, c0 = time.perf_counter(), time.process_time()
    last = [t0]

    def progress(engine: object) -> None:
        now = time.perf_counter()
        if now - last[0] > 10.0:
            size = (run_dir / EVENTS_FILE).stat().st_size / 1e6
            print(f"bench_log: writing the log: {size:.0f}/{mb:.0f} MB", file=sys.stderr, flush=True)
            last[0] = now

    run_sim(config, out_dir=run_dir, max_cycles_per_robot=max(1, cycles // robots), until_gathered=False,
            progress=progress)  # fmt: skip
    size = (run_dir / EVENTS_FILE).stat().st_size
    moves = json.loads((run_dir / "summary.json").read_text())["cycles_per_robot"]
    return {
        "log_mb": size / 1e6,
        "cycles": sum(moves),
        "bytes_per_cycle": size / max(1, sum(moves)),
        "write_wall_s": time.perf_counter() - t0,
        "write_cpu_s": time.process_time() - c0,
    }


def _status_kb(pid: int, field: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _offset_in(pid: int, path: Path) -> int | None:
    """How far process ``pid`` has read into ``path`` (the offset of its descriptor open on it)."""
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            if fd.resolve() == path.resolve():
                for line in Path(f"/proc/{pid}/fdinfo/{fd.name}").read_text().splitlines():
                    if line.startswith("pos:"):
                        return int(line.split()[1])
    except OSError:
        pass
    return None


def run_reader(name: str, run_dir: Path, tmp: Path, *, rss_every_s: float | None = None) -> dict[str, object]:
    args = [a.format(dir=run_dir, log=run_dir / EVENTS_FILE, tmp=tmp) for a in READERS[name]]
    t0 = time.perf_counter()
    out_path, err_path = tmp / f"{name}.out", tmp / f"{name}.err"
    with out_path.open("wb") as out_f, err_path.open("wb") as err_f:
        proc = subprocess.Popen(args, cwd=REPO, stdout=out_f, stderr=err_f)
        # The child's own high-water mark (VmHWM starts afresh at exec; wait4's ru_maxrss would
        # count this process's memory, which the child shares until its exec).
        peak_kb = 0
        samples: list[dict[str, float]] = []
        next_sample = t0 + (rss_every_s or 0.0)
        while proc.poll() is None:
            peak_kb = max(peak_kb, _status_kb(proc.pid, "VmHWM"))
            if rss_every_s is not None and time.perf_counter() >= next_sample:
                next_sample += rss_every_s
                read = _offset_in(proc.pid, run_dir / EVENTS_FILE)
                if read is not None:
                    rss_mb = _status_kb(proc.pid, "VmRSS") / 1024
                    samples.append({"t_s": round(time.perf_counter() - t0, 1), "log_mb_read": round(read / 1e6, 1),
                                    "rss_mb": round(rss_mb, 1)})  # fmt: skip
                    print(f"bench_log: {name}: {samples[-1]}", file=sys.stderr, flush=True)
            time.sleep(0.1)
    wall = time.perf_counter() - t0
    out, err = out_path.read_text(errors="replace"), err_path.read_text(errors="replace")
    code = proc.returncode
    return {
        "reader": name,
        "exit": code,
        "wall_s": wall,
        "peak_rss_mb": peak_kb / 1024,
        "said": (out.strip().splitlines() or [""])[-1][:100] if code == 0 else err.strip()[-300:],
        **({"samples": samples} if rss_every_s is not None else {}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--mb", type=float, default=1000.0)
    ap.add_argument("--dir", type=Path, default=None, help="where the run is (reused if it holds a log)")
    ap.add_argument("--commands", default="summary,report,replay,record")
    ap.add_argument("--rss-every", type=float, default=None, metavar="S",
                    help="also sample each reader's RSS and position in the log every S seconds")  # fmt: skip
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-log-"))
    run_dir = args.dir or tmp / "run"
    if not (run_dir / EVENTS_FILE).exists():
        made = make_log(run_dir, robots=args.robots, mb=args.mb)
        print(json.dumps({"log": made}))
    else:
        print(json.dumps({"log_mb": (run_dir / EVENTS_FILE).stat().st_size / 1e6, "reused": str(run_dir)}))
    for name in args.commands.split(","):
        print(json.dumps(run_reader(name, run_dir, tmp, rss_every_s=args.rss_every)), flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
