"""``gather3d sweep FILE.toml``: a grid of runs, in parallel, resumable, one row per run.

The grid (see :mod:`orchestrator.sweep_grid`; FILE may also name a built-in
campaign, ``--list`` shows them) runs into ``OUT`` (default
``sweeps/NAME``): ``OUT/runs/KEY/`` is each run's own directory
(``config.json``, ``events.msgpack``, ``summary.json``, as ``gather3d run``
writes it), ``OUT/results.jsonl`` gets one line per finished run, appended
and flushed as it finishes, and ``OUT/results.csv`` and
``OUT/results.parquet`` hold the same rows as tables (every parameter and
every scalar summary metric). Sim runs go to a pool of ``workers`` processes;
zenoh runs (``gather3d run`` subprocesses, 1 + n processes each) at most
``zenoh_workers`` at a time. With ``--executor dask`` the (sim) rows go to the
workers of a Dask cluster instead (:mod:`orchestrator.sweep_dask`), recorded
here alike. Progress and an ETA go to stderr.

An OUT holding rows of another grid is refused (its tables would lose
them); a grid may grow (more seeds, more n), its finished rows kept.
Resumable: run again with the same FILE and OUT and the finished rows in
``results.jsonl`` are kept, not redone (a run cut off half-way leaves no row
and is redone from scratch; an ``error`` row is tried again, and the later
line for a key wins). With ``expect = "gathered"`` every row is
checked (every live robot gathered) and failures are listed with the command
that reproduces each.

Exit status: 0 every run finished (and met the expectation), 1 otherwise,
2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import multiprocessing
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from pathlib import Path
from types import FrameType
from typing import IO, Any

from gather3d.config import CONFIG_FILE, SUMMARY_FILE
from gather3d.errors import ConfigError
from gather3d.eventlog import has_log
from orchestrator.sweep_grid import RunParams, SweepSpec, builtin_campaigns, load_sweep, resolve_run
from sim.compiled_async import warm

RESULTS_JSONL = "results.jsonl"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"
DASK_CONNECT_TIMEOUT_S = 10.0
"""``--executor dask``: how long the driver waits for the scheduler to answer, then for a first worker."""
ZENOH_GRACE_S = 120.0
"""A zenoh run is given its time limit plus this long (start-up, shutdown) before it is killed."""


# ----------------------------------------------------------------- one run (in a worker)


def _flatten(summary: dict[str, Any]) -> dict[str, Any]:
    """Every scalar metric of a summary; nested tables one level deep; lists as counts the tables can hold."""
    row: dict[str, Any] = {}
    for k, v in summary.items():
        if isinstance(v, bool | int | float | str) or v is None:
            row[k] = v
        elif isinstance(v, dict):
            for k2, v2 in v.items():
                if isinstance(v2, bool | int | float | str) or v2 is None:
                    row[f"{k}_{k2}"] = v2
    cycles = summary.get("cycles_per_robot") or []
    row["cycles_total"] = int(sum(cycles))
    row["cycles_min"] = int(min(cycles)) if cycles else 0
    crashes = summary.get("crashes") or []
    row["crashes_mid_move"] = sum(1 for c in crashes if c.get("mid_move"))
    point = summary.get("gathering_point")
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        row[f"gathering_point_{axis}"] = float(point[i]) if point else None
    chaos = summary.get("chaos")
    if isinstance(chaos, dict):
        row["chaos_failed"] = ",".join(name for name, c in chaos.get("checks", {}).items() if not c.get("ok"))
    row.pop("run_id", None)
    return row


def reproduce_command(p: RunParams, run_dir: Path) -> str:
    """A ``gather3d run`` command line that runs row ``p`` again from its resolved config."""
    args = ["gather3d", "run", "--config", str(run_dir / CONFIG_FILE), "--out", f"runs/repro-{p.key}"]
    if p.engine == "sim":
        args += ["--engine", "sim", "--scheduler", p.scheduler]
    return shlex.join(args)


def _run_zenoh(run_dir: Path, p: RunParams) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "orchestrator", "run", "--config", str(run_dir / CONFIG_FILE)]
    cmd += ["--out", str(run_dir), "--quiet"]
    if not p.chaos:  # the observer is one of the processes chaos strikes
        cmd.append("--no-observer")
    with (run_dir / "sweep-run.log").open("wb") as log:
        proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            proc.wait(timeout=p.time_limit_s + ZENOH_GRACE_S)
        except subprocess.TimeoutExpired:
            pass
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)  # the orchestrator's clean shutdown path
                try:
                    proc.wait(timeout=30.0)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    summary_path = run_dir / SUMMARY_FILE
    if not summary_path.exists():
        raise RuntimeError(f"gather3d run exited with status {proc.returncode} and no summary (see {log.name})")
    data: dict[str, Any] = json.loads(summary_path.read_text(encoding="utf-8"))
    return data


def row_head(p: RunParams, run_dir: Path) -> dict[str, Any]:
    """The first fields of row ``p``'s results row: its parameters, where its files are, how to rerun it."""
    return {**p.to_dict(), "run_dir": str(run_dir), "command": reproduce_command(p, run_dir)}


def execute_row(p: RunParams, runs_dir: Path) -> dict[str, Any]:
    """Run row ``p`` into ``runs_dir/KEY`` (from scratch) and return its results row.

    The one run function of a sweep: the local pool calls it, and so does a Dask worker
    (:func:`orchestrator.sweep_dask.run_row_remotely`, into a scratch directory of its own).
    """
    from sim.run import run_sim

    run_dir = runs_dir / p.key
    if run_dir.exists():
        shutil.rmtree(run_dir)  # left by a sweep killed half-way through this run
    run_dir.mkdir(parents=True)
    row = row_head(p, run_dir)
    t0 = time.perf_counter()
    try:
        config = resolve_run(p)
        config.save(run_dir / CONFIG_FILE)
        if p.engine == "sim":
            summary = run_sim(config, out_dir=run_dir, scheduler=p.scheduler).summary
        else:
            summary = _run_zenoh(run_dir, p)
        row.update(_flatten(summary))
        row["status"] = "ok"
        row["error"] = None
    except Exception as exc:  # one broken row must not stop the sweep: it is recorded as an error row
        row["status"] = "error"
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["sweep_wall_s"] = time.perf_counter() - t0
    return row


# ----------------------------------------------------------------- results


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of ``results.jsonl``; a torn last line (a killed sweep) is dropped."""
    if not path.exists():
        return []
    rows: list[dict[str, Any]] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def write_tables(rows: list[dict[str, Any]], out: Path) -> None:
    """``results.csv`` and ``results.parquet``: one row per run, columns the union of every row's keys."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: list[str] = []
    for r in rows:
        columns.extend(k for k in r if k not in columns)
    tmp = out / (RESULTS_CSV + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in columns})
    tmp.replace(out / RESULTS_CSV)
    table = pa.Table.from_pylist([{k: r.get(k) for k in columns} for r in rows])
    pq.write_table(table, out / (RESULTS_PARQUET + ".tmp"))
    (out / (RESULTS_PARQUET + ".tmp")).replace(out / RESULTS_PARQUET)


def expectation_met(row: dict[str, Any], expect: str | None) -> bool | None:
    """Whether the row met the sweep's expectation (None: no expectation)."""
    if expect is None:
        return None
    gathered = row.get("status") == "ok" and row.get("gathered") and int(row.get("alive") or 0) > 0
    return bool(gathered and row.get("chaos_ok") is not False)  # a chaos row's checks must hold too


# ----------------------------------------------------------------- progress


class SweepProgress:
    """A progress bar with an ETA on ``stream``; a plain line now and then when it is not a terminal."""

    def __init__(
        self,
        stream: IO[str],
        *,
        total: int,
        already: int,
        enabled: bool = True,
        todo_by_engine: dict[str, int] | None = None,
    ) -> None:
        self.stream = stream
        self.total = total
        self.done = already
        self.already = already
        self.failed = 0
        # The engines' pools run side by side at very different paces (a sim run takes milliseconds,
        # a zenoh run seconds): each gets its own rate, and the ETA is the slowest pool's.
        self.todo = dict(todo_by_engine or {"": total - already})
        self.new_by_engine = dict.fromkeys(self.todo, 0)
        self.enabled = enabled
        self.tty = stream.isatty()
        self.t0 = time.monotonic()
        self._last = -math.inf

    def line(self) -> str:
        width = 30
        share = self.done / self.total if self.total else 1.0
        bar = "#" * int(width * share) + "." * (width - int(width * share))
        elapsed = time.monotonic() - self.t0
        return (
            f"[{bar}] {self.done}/{self.total} runs, {self.failed} failed, {_duration(elapsed)} elapsed, "
            f"ETA {self.eta(elapsed)}"
        )

    def eta(self, elapsed: float) -> str:
        """The time left: for each engine with runs left, its runs left at its own pace so far; the
        longest ("--" while an engine with runs left has finished none: no pace to go by)."""
        left_s = 0.0
        for engine, todo in self.todo.items():
            done = self.new_by_engine[engine]
            if todo - done <= 0:
                continue
            if done == 0:
                return "--"
            left_s = max(left_s, elapsed / done * (todo - done))
        return _duration(left_s)

    def update(self, *, failed: bool, engine: str = "") -> None:
        self.done += 1
        self.failed += failed
        key = engine if engine in self.new_by_engine else next(iter(self.new_by_engine))
        self.new_by_engine[key] += 1
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
        elif now - self._last >= 5.0 or self.done == self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last = now

    def finish(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f}s"
    if s < 3600:
        return f"{int(s // 60)}m{int(s % 60):02d}s"
    return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m"


# ----------------------------------------------------------------- the sweep


def _submit_all(spec: SweepSpec, todo: list[RunParams], runs_dir: Path) -> Iterator[dict[str, Any]]:
    """Rows of ``todo`` as they finish: sim rows in a process pool (or inline), zenoh rows a few at a time."""
    sim = [p for p in todo if p.engine == "sim"]
    zen = [p for p in todo if p.engine == "zenoh"]
    executors: list[Executor] = []
    futures: set[Future[dict[str, Any]]] = set()
    try:
        if zen:
            zpool = ThreadPoolExecutor(max_workers=max(1, min(spec.zenoh_workers, len(zen))))
            executors.append(zpool)
            futures |= {zpool.submit(execute_row, p, runs_dir) for p in zen}
        if sim and spec.workers > 0:
            # The compiled rule and async pass once here: the workers load them from the cache, not each compiling.
            warm(lambda text: print(text, file=sys.stderr, flush=True))
            # spawn: never fork a process that may hold threads (and, for zenoh rows, sessions).
            ctx = multiprocessing.get_context("spawn")
            pool = ProcessPoolExecutor(max_workers=min(spec.workers, len(sim)), mp_context=ctx)
            executors.append(pool)
            futures |= {pool.submit(execute_row, p, runs_dir) for p in sim}
        elif sim:
            for p in sim:
                yield execute_row(p, runs_dir)
        while futures:
            finished, futures = wait(futures, return_when=FIRST_COMPLETED)
            for fut in finished:
                yield fut.result()
    finally:
        for ex in executors:
            ex.shutdown(wait=True, cancel_futures=True)


RowsOf = Callable[[list[RunParams], Path], Iterator[dict[str, Any]]]
"""An executor of a sweep: ``rows_of(todo, runs_dir)`` yields each row's results row as it finishes,
its files under ``runs_dir/KEY``."""


def run_sweep(
    spec: SweepSpec,
    out: Path,
    *,
    progress: bool = True,
    stream: IO[str] = sys.stderr,
    rows_of: RowsOf | None = None,
) -> list[dict[str, Any]]:
    """Run every row of ``spec`` not already in ``out/results.jsonl``; returns the rows of the grid.

    The rows run on ``rows_of`` (default: the local pool of ``spec.workers`` processes, zenoh rows
    ``spec.zenoh_workers`` at a time); this function alone records them, whichever ran them.

    Raises :class:`ConfigError`, before anything is written, when the grid is empty or when
    ``out`` holds rows of another grid (the tables would lose them): a grid may only grow.
    """
    if not spec.runs:
        raise ConfigError(f"the grid has no run that can exist ({spec.dropped} impossible grid point(s) dropped)")
    results = out / RESULTS_JSONL
    wanted = {p.key for p in spec.runs}
    previous = read_rows(results)
    foreign = {r.get("key") for r in previous} - wanted
    if foreign:
        raise ConfigError(
            f"--out {out} holds {len(foreign)} run(s) of a different sweep grid ({RESULTS_JSONL}); "
            "choose another --out (a grid may only grow: same parameters, more values)"
        )
    if has_log(out):
        raise ConfigError(
            f"--out {out} is a run directory (it holds an event log), not a sweep's; choose another --out"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        runs_dir = out / "runs"
        runs_dir.mkdir(exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the sweep directory ({exc.strerror})") from None
    # Finished rows are kept; error rows (a zenoh run that failed to start, say) are tried again.
    done = {r["key"]: r for r in previous if r.get("status") == "ok"}
    todo = [p for p in spec.runs if p.key not in done]
    todo_by_engine = {e: sum(1 for p in todo if p.engine == e) for e in sorted({p.engine for p in todo})}
    bar = SweepProgress(
        stream, total=len(spec.runs), already=len(done), enabled=progress, todo_by_engine=todo_by_engine or None
    )
    if progress and done:
        stream.write(f"resuming: {len(done)} of {len(spec.runs)} runs already done in {out}\n")
    try:
        with results.open("a", encoding="utf-8") as f:
            execute = rows_of or (lambda todo, runs_dir: _submit_all(spec, todo, runs_dir))
            for row in execute(todo, runs_dir):
                met = expectation_met(row, spec.expect)
                row["expected_ok"] = met
                f.write(json.dumps(row, allow_nan=False) + "\n")
                f.flush()
                os.fsync(f.fileno())
                done[row["key"]] = row
                bar.update(failed=row["status"] != "ok" or met is False, engine=str(row.get("engine", "")))
    finally:
        bar.finish()
        # From the file itself, not from memory: a Ctrl-C between a row's fsync and its entry in ``done``
        # left the tables without a row the results file holds.
        for r in read_rows(results):  # in write order: a later attempt of a key replaces an earlier error
            key = r.get("key")
            if key in wanted and done.get(key, {}).get("status") != "ok":
                done[key] = r
        rows = [done[p.key] for p in spec.runs if p.key in done]
        if rows:
            write_tables(rows, out)
    return rows


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a grid of runs (a sweep or fault-campaign TOML file) in parallel, resumably; results as CSV/Parquet",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog="The file's format: docs/experiments.md. Run again with the same FILE and --out to resume. "
        "exit status: 0 every run finished (and met the expectation), 1 otherwise, 2 bad input, 130 interrupted",
    )
    p.add_argument("file", nargs="?", metavar="FILE.toml|CAMPAIGN", help="sweep file, or a built-in campaign name")
    p.add_argument("--out", type=Path, default=None, help="results directory (default: sweeps/NAME)")
    p.add_argument("--workers", type=int, default=None, help="sim runs in parallel (default: the file's, or 2)")
    p.add_argument("--list", action="store_true", help="list the built-in campaigns and exit")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="where the rows run: a local process pool (default) or a Dask distributed cluster "
        "(sim rows only; needs gather3d[dask] and --scheduler-address)",
    )
    p.add_argument("--scheduler-address", metavar="ADDR", help="the Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"seconds to wait for the Dask scheduler and a first worker (default {DASK_CONNECT_TIMEOUT_S:g})",
    )
    p.set_defaults(func=run)


def _check_executor_args(args: argparse.Namespace) -> None:
    """The executor's options make sense together (else :class:`ConfigError`)."""
    if args.executor != "dask":
        for flag, value in (
            ("--scheduler-address", args.scheduler_address),
            ("--scheduler-timeout", args.scheduler_timeout),
        ):
            if value is not None:
                raise ConfigError(f"{flag} is for --executor dask")
        return
    if not args.scheduler_address:
        raise ConfigError("--executor dask needs --scheduler-address ADDR (the Dask scheduler, e.g. tcp://HOST:8786)")
    if args.workers is not None:
        raise ConfigError("--workers sizes the local pool; with --executor dask the cluster's workers run the rows")
    timeout_s = args.scheduler_timeout
    if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ConfigError(f"--scheduler-timeout must be a number of seconds > 0, got {timeout_s}")


def _on_term(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    if args.list:
        for name in builtin_campaigns():  # each with its size and engines: a zenoh campaign takes real time
            spec = load_sweep(name)
            engines = "+".join(sorted({p.engine for p in spec.runs}))
            print(f"{name:<28} {len(spec.runs):>4} runs  {engines:<10} {spec.description}")
        return 0
    if not args.file:
        raise ConfigError("give a sweep file (or a built-in campaign: --list)")
    spec = load_sweep(args.file)
    if args.workers is not None:
        if args.workers < 0:
            raise ConfigError(f"--workers must be >= 0, got {args.workers}")
        spec = dataclasses.replace(spec, workers=args.workers)
    out: Path = args.out if args.out is not None else Path("sweeps") / spec.name
    _check_executor_args(args)
    if not args.quiet:
        sys.stderr.write(
            f"sweep {spec.name}: {len(spec.runs)} runs ({spec.dropped} impossible grid points dropped) into {out}\n"
        )
    previous = signal.signal(signal.SIGTERM, _on_term)
    try:
        if args.executor == "dask":
            from orchestrator.sweep_dask import DaskRows, refuse_zenoh

            refuse_zenoh(spec.runs)
            timeout_s = DASK_CONNECT_TIMEOUT_S if args.scheduler_timeout is None else args.scheduler_timeout
            with DaskRows.connect(args.scheduler_address, timeout_s=timeout_s) as cluster:
                if not args.quiet:
                    sys.stderr.write(f"rows run on the Dask cluster at {cluster.address}\n")
                rows = run_sweep(spec, out, progress=not args.quiet, rows_of=cluster.rows)
        else:
            rows = run_sweep(spec, out, progress=not args.quiet)
    finally:
        signal.signal(signal.SIGTERM, previous)
    errors = [r for r in rows if r.get("status") != "ok"]
    failed = [r for r in rows if r.get("expected_ok") is False]
    gathered = sum(1 for r in rows if r.get("gathered"))
    print(
        f"{len(rows)} runs: {gathered} gathered, {len(errors)} error(s)"
        + (f", {len(failed)} failed the expectation ({spec.expect})" if spec.expect else "")
        + f"; results in {out / RESULTS_CSV} and {out / RESULTS_PARQUET}"
    )
    for r in failed or errors:
        why = r.get("error") or f"gathered={r.get('gathered')} end={r.get('end_reason')} alive={r.get('alive')}"
        print(f"  FAILED {r['key']} ({r['engine']} {r['scheduler']} {r['scenario']} n={r['n']} f={r['f']} "
              f"{r['crash']} seed={r['seed']}): {why}\n    reproduce: {r['command']}")  # fmt: skip
    return 0 if not errors and not failed else 1
