"""One sim run from start to summary: the engine (:mod:`sim.engine`) driven by a scheduler (:mod:`sim.schedulers`).

Kept apart from both so that neither imports the other's user: schedulers
import the engine, this module imports both.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gather3d.config import SUMMARY_FILE, RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.metrics import summarize
from sim.engine import DEFAULT_MAX_CYCLES_PER_ROBOT, SimEngine, SimStats
from sim.schedulers import Scheduler, make_scheduler


@dataclass(frozen=True)
class SimResult:
    """What a sim run produced: the end reason, the summary (also in ``summary.json``) and its cost."""

    reason: str
    summary: dict[str, Any]
    wall_s: float
    stats: SimStats
    telemetry: list[dict[str, Any]] = field(default_factory=list)
    """Each decision's telemetry (``record_telemetry``), as robot processes publish it."""


def run_sim(
    config: RunConfig,
    *,
    out_dir: Path,
    scheduler: str | Scheduler = "async",
    write_summary: bool = True,
    progress: Callable[[SimEngine], None] | None = None,
    max_cycles_per_robot: int = DEFAULT_MAX_CYCLES_PER_ROBOT,
    until_gathered: bool = True,
    record_telemetry: bool = False,
) -> SimResult:
    """Run ``config`` on the sim engine under ``scheduler`` (a name, or a scheduler such as
    :class:`sim.script.ScriptScheduler`) into ``out_dir`` (which must exist).

    Writes ``events.msgpack`` and (``write_summary``) ``summary.json``; the
    summary is computed from the written log, as the zenoh engine's is, plus
    ``engine`` = ``"sim"``, ``scheduler`` and the engine's own counters
    (``sim.look_budget_exhausted``: the guard of ``max_cycles_per_robot``
    Looks per robot, on average, was reached).
    """
    sched = make_scheduler(scheduler, config) if isinstance(scheduler, str) else scheduler
    t0 = time.perf_counter()
    engine = SimEngine(
        config,
        out_dir=out_dir,
        max_cycles_per_robot=max_cycles_per_robot,
        until_gathered=until_gathered,
        record_telemetry=record_telemetry,
    )
    engine.on_progress = progress
    engine.start()

    def finish(*, interrupted: bool = False) -> dict[str, Any]:
        wall_s = time.perf_counter() - t0
        summary = summarize(read_events(out_dir / EVENTS_FILE), wall_s=wall_s)
        summary["engine"] = "sim"
        summary["scheduler"] = sched.name
        summary["interrupted"] = interrupted
        summary["sim"] = {
            "looks": engine.stats.looks,
            "moves": engine.stats.moves,
            # The compiled async pass does not time its Compute steps: no figure rather than a zero.
            "rule_cpu_s": None if engine.stats.extra.get("async_driver") == "compiled" else engine.stats.rule_cpu_s,
            "cycles_per_wall_s": engine.stats.moves / wall_s if wall_s > 0 else 0.0,
            # A run ended by the Look budget says "stopped", as one where nothing can happen does.
            "look_budget_exhausted": engine.exhausted(),
            **engine.stats.extra,
        }
        if write_summary:
            (out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
        return summary

    try:
        reason = sched.drive(engine)
    except KeyboardInterrupt:
        engine.stop("stopped")
        finish(interrupted=True)  # Ctrl-C: the results so far stay readable, as the zenoh engine's
        raise
    except BaseException:
        with contextlib.suppress(Exception):  # the log may be what failed: the first error is the one to report
            engine.stop("stopped")
        raise
    engine.stop(reason)
    summary = finish()
    return SimResult(
        reason=reason, summary=summary, wall_s=summary["wall_s"], stats=engine.stats, telemetry=engine.telemetry or []
    )
