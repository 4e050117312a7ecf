"""Process faults during a zenoh run (``gather3d run --chaos PLAN``), and the checks made after it.

:class:`ChaosMonkey` is a thread of the orchestrator that applies a plan
(:func:`gather3d.chaos.parse_chaos`) to the run's real processes with real
signals, at the plan's wall times after the start, and keeps a record of what
it did (a fault whose target is no longer running, or that falls after the run
ended, is recorded as skipped, with why). :func:`verify` then checks the run
against what happened, from the files the run left:

- ``log_contiguous``: the event log's sequence numbers are 0, 1, 2, ... (no event lost or
  written twice, across world restarts);
- ``crashes``: every killed robot, and every robot stopped for longer than the run's unreachable
  threshold, is crashed in the log; no robot restarted or stopped for less is (a planned crash
  of the config may add crashes; stops within :data:`THRESHOLD_MARGIN_S` of the threshold may go
  either way and are not judged);
- ``world_restarts``: as many ``world_restarted`` events as worlds killed;
- ``no_orphans``: no process of any process group the run started is left;
- ``summary``: the summary's live count agrees with the crashes in the log.

Every check gives ``ok`` and a ``detail`` a person can act on; the summary's
``chaos`` table holds the plan, the record and the checks.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gather3d.chaos import Fault
from gather3d.eventlog import events_path, read_events
from orchestrator.launch import Child, ProcessGroup

log = logging.getLogger(__name__)

THRESHOLD_MARGIN_S = 1.0
"""A stop this close to the unreachable threshold is not judged: the lease's own timer is that coarse."""


class ChaosMonkey:
    """Applies ``faults`` to ``group``'s processes from :meth:`start` on, in a thread of its own.

    ``restart_robot(robot_id)`` starts a new process for robot ``robot_id`` (the same id and
    credentials) and returns its child. :meth:`close` stops the thread and resumes any robot still
    stopped, so that the run's shutdown can end it; it is safe to call more than once.
    """

    def __init__(
        self, faults: tuple[Fault, ...], *, group: ProcessGroup, restart_robot: Callable[[int], Child]
    ) -> None:
        self.faults = faults
        self.group = group
        self.restart_robot = restart_robot
        self.record: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._stopped: dict[int, Child] = {}  # robot id -> its stopped process
        self._due: list[tuple[float, int, str, Fault]] = []
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    def start(self) -> None:
        """Start the clock of the plan (the run's start) and the thread."""
        self._t0 = time.monotonic()
        self._due = [(f.at_s, k, "apply", f) for k, f in enumerate(self.faults)]
        heapq.heapify(self._due)
        self._thread = threading.Thread(target=self._run, name="chaos", daemon=True)
        self._thread.start()

    def busy(self) -> bool:
        """True while a fault is still to come or a robot is still stopped (the run should not end yet)."""
        with self._lock:
            return bool(self._due) or bool(self._stopped)

    def close(self) -> None:
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        with self._lock:
            for robot_id in list(self._stopped):
                self._resume(robot_id, note="resumed at the end of the run")
            for _, _, action, fault in self._due:
                if action == "apply":
                    self.record.append({**fault.to_dict(), "applied": False, "why": "the run ended first"})
            self._due = []

    def _elapsed(self) -> float:
        return time.monotonic() - self._t0

    def _run(self) -> None:
        while not self._quit.is_set():
            with self._lock:
                if not self._due:
                    return
                when, k, action, fault = self._due[0]
                wait_s = when - self._elapsed()
                if wait_s <= 0.0:
                    heapq.heappop(self._due)
                    try:
                        self._act(action, fault, k)
                    except OSError as exc:  # a process that vanished between the check and the signal
                        self.record.append({**fault.to_dict(), "applied": False, "why": f"signal failed: {exc}"})
                    continue
            self._quit.wait(min(wait_s, 0.05))

    def _child(self, name: str) -> Child | None:
        running = [c for c in self.group.children if c.name == name and c.running()]
        return running[-1] if running else None

    def _act(self, action: str, fault: Fault, order: int) -> None:
        if action == "resume":
            assert fault.robot_id is not None
            self._resume(fault.robot_id, note="resumed")
            return
        name = {"kill-world": "world", "kill-observer": "observer"}.get(fault.kind, f"robot-{fault.robot_id}")
        child = self._child(name)
        entry: dict[str, Any] = {**fault.to_dict(), "applied_s": round(self._elapsed(), 3), "process": name}
        if child is None:
            self.record.append({**entry, "applied": False, "why": f"{name} was not running"})
            return
        entry["pid"] = child.pid
        if fault.kind == "stop-robot":
            assert fault.robot_id is not None
            assert fault.stop_s is not None
            os.killpg(child.pid, signal.SIGSTOP)
            self._stopped[fault.robot_id] = child
            heapq.heappush(self._due, (fault.at_s + fault.stop_s, order, "resume", fault))
        else:
            os.killpg(child.pid, signal.SIGKILL)
            child.popen.wait()
        if fault.kind == "restart-robot":
            assert fault.robot_id is not None
            entry["new_pid"] = self.restart_robot(fault.robot_id).pid
        log.info("chaos: %s on %s (pid %d) at %.2f s", fault.kind, name, child.pid, entry["applied_s"])
        self.record.append({**entry, "applied": True})

    def _resume(self, robot_id: int, *, note: str) -> None:
        child = self._stopped.pop(robot_id)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGCONT)
        for entry in self.record:
            if entry.get("robot_id") == robot_id and entry["kind"] == "stop-robot":
                entry["resumed_s"] = round(self._elapsed(), 3)
                entry["resume"] = note


def _check(ok: bool, detail: str) -> dict[str, Any]:
    return {"ok": ok, "detail": detail}


def _group_alive(pid: int) -> bool:
    """Whether any process of the group ``pid`` led is left (each child leads its own group)."""
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def verify(
    run_dir: Path,
    record: list[dict[str, Any]],
    *,
    summary: dict[str, Any],
    pids: list[int],
    unreachable_s: float,
    planned_crashes: set[int],
) -> dict[str, Any]:
    """The checks of the module docstring, for the run in ``run_dir`` after its processes ended.

    ``record`` is :attr:`ChaosMonkey.record`; ``pids`` every process the run started (restarts
    included); ``planned_crashes`` the robots the config crashes itself.
    """
    checks: dict[str, dict[str, Any]] = {}
    expected_seq = 0
    bad_seq: str | None = None
    crashed: set[int] = set()
    restarts = 0
    try:
        for event in read_events(events_path(run_dir)):
            if event["seq"] != expected_seq and bad_seq is None:
                bad_seq = f"event {expected_seq} is numbered {event['seq']}"
            expected_seq = event["seq"] + 1
            if event["kind"] == "crash":
                crashed.add(int(event["robot_id"]))
            elif event["kind"] == "world_restarted":
                restarts += 1
    except (OSError, ValueError) as exc:
        bad_seq = f"the event log cannot be read: {exc}"
    checks["log_contiguous"] = _check(
        bad_seq is None, bad_seq or f"{expected_seq} events, numbered 0..{expected_seq - 1}"
    )

    applied = [e for e in record if e.get("applied")]
    must = {int(e["robot_id"]) for e in applied if e["kind"] == "kill-robot"}
    unjudged: set[int] = set()  # stops too close to the threshold to call
    for e in applied:
        if e["kind"] == "stop-robot":
            if e["stop_s"] > unreachable_s + THRESHOLD_MARGIN_S:
                must.add(int(e["robot_id"]))
            elif e["stop_s"] >= unreachable_s - THRESHOLD_MARGIN_S:
                unjudged.add(int(e["robot_id"]))
    missing = sorted(must - crashed)
    extra = sorted(crashed - must - unjudged - planned_crashes)
    checks["crashes"] = _check(
        not missing and not extra,
        f"crashed in the log: {sorted(crashed)}; caused: {sorted(must)}, planned: {sorted(planned_crashes)}"
        + (f"; not crashed: {missing}" if missing else "")
        + (f"; crashed without cause: {extra}" if extra else ""),
    )
    killed_worlds = sum(1 for e in applied if e["kind"] == "kill-world")
    checks["world_restarts"] = _check(
        restarts == killed_worlds, f"{restarts} world_restarted event(s) for {killed_worlds} world(s) killed"
    )
    left = [pid for pid in pids if _group_alive(pid)]
    checks["no_orphans"] = _check(
        not left, f"process groups still alive: {left}" if left else f"{len(pids)} processes, all gone"
    )
    n_robots = summary.get("n_robots")
    alive = summary.get("alive")
    consistent = isinstance(n_robots, int) and alive == n_robots - len(crashed)
    checks["summary"] = _check(consistent, f"summary: {alive} live of {n_robots}; the log crashed {len(crashed)}")
    return {"faults": record, "checks": checks, "ok": all(c["ok"] for c in checks.values())}
