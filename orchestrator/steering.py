"""Steering a run whose world is up: wait for the robots, start, watch, stop, write the summary.

Shared by ``gather3d run`` (:class:`orchestrator.zenoh_run.RunDriver`, which
also starts the processes) and ``gather3d drive`` (processes started
elsewhere). Everything goes through a :class:`~orchestrator.world_client.WorldClient`
on the orchestrator's session; ``world_failure`` tells either caller's way of
noticing that the world is gone (its process exited, or its token vanished).
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gather3d.config import SUMMARY_FILE
from gather3d.errors import ConfigError, TransportError
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.metrics import summarize
from observer.legibility import point_text
from orchestrator.progress import Progress, log_progress, status_line
from orchestrator.world_client import WorldClient
from transport.priority import starved_note

log = logging.getLogger(__name__)

STATUS_PERIOD_S = 0.1
STATUS_MISSES = 3
"""Consecutive unanswered status queries (5 s each) after which a run on one machine is given up."""
READY_LINE_PERIOD_S = 1.0
MISS_PERIOD_S = 1.0


@dataclass
class Outcome:
    """How the run ended, for the summary and the exit status."""

    reason: str = "stopped"
    error: str | None = None
    interrupted: bool = False
    ready_s: float | None = None
    started: bool = False
    last_status: dict[str, Any] = field(default_factory=dict)
    shutdown: dict[str, Any] = field(default_factory=dict)
    world_restarts: list[dict[str, Any]] = field(default_factory=list)
    """Each restart of a world that died (orchestrator/world_keeper.py): exit status, time without a world."""


def wait_for_robots(
    client: WorldClient,
    *,
    n_robots: int,
    timeout_s: float,
    abort: threading.Event,
    progress: Progress,
    world_failure: Callable[[], str | None],
    robot_nice: int | None = None,
) -> bool:
    """Wait until every robot has shown its token (up, or up and already lost), with a progress line.

    False on ``abort``; TransportError when the world fails or after ``timeout_s`` (with robots on this
    machine at ``robot_nice``, saying so when it was too busy for them to start).
    """
    deadline = time.monotonic() + timeout_s

    def ready() -> bool:
        return len(client.robots_up | client.robots_lost) >= n_robots

    while True:
        failure = world_failure()
        if failure is not None:
            raise TransportError(failure)
        if client.wait_for(ready, timeout_s=READY_LINE_PERIOD_S, abort=abort):
            return True
        if abort.is_set():
            return False
        left_s = deadline - time.monotonic()
        if left_s <= 0.0:
            raise TransportError(
                f"only {len(client.robots_up)} of {n_robots} robots were ready after {timeout_s:.0f} s"
                + ("" if robot_nice is None else starved_note(robot_nice))
            )
        progress.show(f"waiting for robots: {len(client.robots_up)}/{n_robots} up ({left_s:.0f} s left)")


def watch(
    client: WorldClient,
    outcome: Outcome,
    *,
    n_robots: int,
    time_limit_s: float,
    until_time_limit: bool,
    abort: threading.Event,
    progress: Progress,
    world_failure: Callable[[], str | None],
    status_misses: int = STATUS_MISSES,
    busy: Callable[[], bool] | None = None,
    world_restarting: Callable[[], bool] = lambda: False,
) -> None:
    """Start the run, show progress, and return when it gathered, hit ``time_limit_s`` or ``abort`` is set.

    ``status_misses`` consecutive unanswered status queries end it with TransportError, except
    while ``world_restarting()`` (a world restarted from its log is starting: nobody answers yet).
    While ``busy()`` holds (faults still to come), a gathered swarm does not end the run.
    """
    reply = client.start()
    outcome.started = True
    t_start = time.monotonic()
    ready_s = outcome.ready_s or 0.0
    progress.message(
        f"{n_robots} robots ready in {ready_s:.1f} s; run {client.run_id} started (t_s {reply.get('t_s')})"
    )
    missed = 0
    while not abort.is_set():
        failure = world_failure()
        if failure is not None:
            raise TransportError(failure)
        try:
            status = client.command("status")
            missed = 0
        except TransportError as exc:
            if world_restarting():
                progress.show(f"the world died: restarting it from its log ({time.monotonic() - t_start:.0f} s)")
                abort.wait(STATUS_PERIOD_S)
                continue
            # A world starved of CPU may answer late: give up only when it stays silent. A miss
            # takes at least MISS_PERIOD_S: a query nobody serves (the world's link closed, being
            # reopened) fails at once, and would otherwise use up every miss in a millisecond.
            missed += 1
            log.warning("status: %s", exc)
            if missed >= status_misses:
                raise
            abort.wait(MISS_PERIOD_S)
            continue
        outcome.last_status = status
        if status.get("log_failed"):
            raise TransportError(f"the world could not write its event log: {status['log_failed']}")
        elapsed_s = time.monotonic() - t_start
        progress.show(status_line(status, n_robots=n_robots, elapsed_s=elapsed_s))
        gathered = bool(status.get("gathered")) and not status.get("pending_crashes")
        alive = status.get("alive")
        if isinstance(alive, list) and alive and not any(alive) and not status.get("pending_crashes"):
            outcome.reason = "no_live_robot"  # every robot crashed: nothing can happen any more
            progress.show(status_line(status, n_robots=n_robots, elapsed_s=elapsed_s), force=True)
            return
        if gathered and not until_time_limit and not (busy is not None and busy()):
            outcome.reason = "gathered"
            progress.show(status_line(status, n_robots=n_robots, elapsed_s=elapsed_s), force=True)
            return
        if elapsed_s >= time_limit_s:
            outcome.reason = "gathered" if gathered else "time_limit"
            progress.show(status_line(status, n_robots=n_robots, elapsed_s=elapsed_s), force=True)
            return
        abort.wait(STATUS_PERIOD_S)


def stop_world(client: WorldClient, outcome: Outcome) -> None:
    """Ask the world to end the run (it logs ``run_end`` and tells the robots to stop); a failure is logged."""
    try:
        client.command("stop", reason=outcome.reason, timeout_s=10.0)
    except TransportError as exc:
        log.warning("world stop: %s", exc)


def write_summary(
    out: Path,
    outcome: Outcome,
    *,
    wall_s: float,
    progress: Progress | None = None,
    extra: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """``out/summary.json``: :func:`gather3d.metrics.summarize` of the run's event log (one streaming pass,
    its progress on ``progress`` when long), how the run was steered, and ``extra(summary)``'s tables."""
    summary: dict[str, Any]
    try:
        shown = None if progress is None else log_progress(progress, "summarizing")
        summary = summarize(read_events(out / EVENTS_FILE, progress=shown), wall_s=wall_s)
        if progress is not None:
            progress.done()
    except (ConfigError, ValueError) as exc:
        summary = {"gathered": False, "error": f"no usable event log: {exc}", "wall_s": wall_s}
    summary["orchestrator"] = {
        "stop_reason": outcome.reason,
        "interrupted": outcome.interrupted,
        "error": outcome.error,
        "ready_s": outcome.ready_s,
        "world_reported_gathered": bool(outcome.last_status.get("gathered")),
        "processes": outcome.shutdown,
        "world_restarts": outcome.world_restarts,
    }
    if extra is not None:
        summary.update(extra(summary))
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary


def report(out: Path, outcome: Outcome, summary: dict[str, Any], *, prog: str) -> int:
    """The outcome lines (stdout; errors and warnings on stderr) and the exit status: 0 gathered, 1 not, 130."""
    if outcome.error:
        print(f"{prog}: error: {outcome.error}", file=sys.stderr)
    gathered = bool(summary.get("gathered"))
    if gathered != bool(outcome.last_status.get("gathered")) and outcome.started and not outcome.error:
        print(f"{prog}: warning: the event log and the world's status disagree on gathering", file=sys.stderr)
    if gathered:
        p = summary["gathering_point"]
        print(
            f"gathered: {summary['alive']} live robot(s) of {summary['n_robots']} at "
            f"{point_text(p, scale=summary['initial_diameter'] or 1.0)} at t {summary['gathered_t_s']:.2f} s, "
            f"{summary['epochs']} epoch(s), "
            f"{sum(summary['cycles_per_robot'])} cycles; results in {out}"
        )
    else:
        why = "interrupted" if outcome.interrupted else outcome.reason
        print(f"not gathered ({why}); results in {out}")
    if outcome.interrupted:
        return 130
    return 0 if gathered and not outcome.error else 1
