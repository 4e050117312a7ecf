"""Process helpers shared by the benchmarks that start real processes (Linux /proc)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

from gather3d.eventlog import read_events

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def spawn(args: list[str], log: Path, *, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """``python ARGS`` from the repository root in its own session, stdout and stderr to ``log``;
    ``env``: variables set in the child's environment besides this process's."""
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=None if env is None else {**os.environ, **env},
        )


def stop(proc: subprocess.Popen[bytes], *, timeout_s: float = 10.0) -> None:
    """SIGTERM the process's group, SIGKILL it after ``timeout_s``."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def stop_run(proc: subprocess.Popen[bytes], run_dir: Path, *, timeout_s: float = 60.0) -> None:
    """Stop a ``gather3d run`` and make sure none of its children outlives it.

    The orchestrator is SIGTERMed (its Ctrl-C path: it stops the world, the
    robots and the observer, and writes ``summary.json``). Its children run in
    sessions of their own, so a SIGKILLed orchestrator would leave them: any
    pid of ``RUN_DIR/processes.json`` still alive afterwards whose command line
    names ``run_dir`` (so never a recycled pid) is SIGKILLed.
    """
    stop(proc, timeout_s=timeout_s)
    try:
        pids = json.loads((run_dir / "processes.json").read_text())
    except (OSError, ValueError):
        return
    for pid in pids.values():
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if str(run_dir).encode() in cmdline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt like Ctrl-C, so ``finally`` clauses stop the children."""

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far, or None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def run_queue_wait(pid: int) -> dict[int, tuple[float, int]] | None:
    """For each thread of process ``pid`` alive now: the seconds it has spent runnable but waiting
    for a core, and how many times it was given one (``/proc/PID/task/TID/schedstat``); None once
    the process is gone. See :func:`core_wait_ms`."""
    waits: dict[int, tuple[float, int]] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return None
    for task in tasks:
        try:
            _, wait_ns, n = (task / "schedstat").read_text().split()
        except (OSError, ValueError):
            continue  # a thread that ended meanwhile
        waits[int(task.name)] = (int(wait_ns) / 1e9, int(n))
    return waits


def core_wait_ms(before: dict[int, tuple[float, int]] | None, after: dict[int, tuple[float, int]] | None) -> float:
    """A process's mean wait for a core each time one of its threads was given one, between two
    :func:`run_queue_wait` samples (threads that ended between them are not counted); NaN if unknown."""
    if before is None or after is None:
        return float("nan")
    waited = slices = 0.0
    for tid, (wait_s, n) in after.items():
        wait_0, n_0 = before.get(tid, (0.0, 0))
        waited += wait_s - wait_0
        slices += n - n_0
    return 1e3 * waited / slices if slices > 0 else float("nan")


def wait_file(path: Path, proc: subprocess.Popen[bytes], timeout_s: float, text: str | None = None) -> bool:
    """Wait until ``path`` exists (and holds ``text``), while ``proc`` runs; False on timeout or exit."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and (text is None or text in path.read_text(errors="replace")):
            return True
        time.sleep(0.05)
    return False


def wait_event(path: Path, proc: subprocess.Popen[bytes], timeout_s: float, kind: str) -> bool:
    """Wait until the event log at ``path`` holds an event of ``kind``, while ``proc`` runs; False on
    timeout or exit. (Reads the log from its start each time: for the first minutes of a run.)"""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and any(e["kind"] == kind for e in read_events(path)):
            return True
        time.sleep(0.05)
    return False


def pct(values: list[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ``values`` (nearest rank, no interpolation); NaN when empty."""
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def run_main(main: Callable[[], int]) -> None:
    """Exit with ``main()``'s status, or 130 on Ctrl-C (the bench stopped every child on the way out)."""
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
