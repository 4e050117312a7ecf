"""``gather3d replay RUN_DIR``: feed every logged Look back through the rule and check the logged decisions.

For each ``look`` event of ``RUN_DIR/events.msgpack`` whose ``decision`` was
logged (same robot, ``look_msg_id``), the robot is rebuilt from
``RUN_DIR/config.json`` as both engines build it (its frame from
``default_rng([seed, k])``), the served snapshot (rebuilt from the log by
:mod:`gather3d.replay`, rows in the served order) is made relative to the
robot (``snapshot - pos``, world axes, as the world served it), and
:func:`robot_agent.compute.plan_move` runs the rule in the robot's frame. The
replayed destination (``pos`` + displacement, world frame) must equal the
logged one within ``--tol`` times the snapshot's scale, and the case must be
the same. Works on runs of either engine (both log the same events).

Exit status: 0 every decision agrees, 1 some differ, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.compiled import warm
from gather3d.config import CONFIG_FILE, RobotSpec, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import Progress as LogProgress
from gather3d.eventlog import events_path, read_events
from gather3d.events import Event
from gather3d.frames import LocalFrame
from gather3d.geometry import Array, snapshot_scale
from gather3d.replay import SnapshotReplay
from gather3d.rule import RULES, rule_for
from orchestrator.progress import Progress, log_progress
from robot_agent.clock import robot_frame_and_clock
from robot_agent.compute import plan_move

DEFAULT_TOL = 1e-9
"""Share of the snapshot's scale by which a replayed destination may differ (floats are logged exactly)."""
MAX_SHOWN = 20


@dataclass(frozen=True)
class Mismatch:
    """A logged decision that the rule, replayed, does not reproduce (points in the world frame)."""

    robot_id: int
    look_msg_id: int
    look_seq: int
    logged_case: str
    replayed_case: str
    logged_destination: list[float]
    replayed_destination: list[float]
    distance: float
    """Between the two destinations, world units."""


@dataclass
class ReplayReport:
    algorithm: str
    looks: int = 0
    checked: int = 0
    undecided: int = 0
    """Looks with no logged decision (the robot crashed, or the run ended first)."""
    max_rel_error: float = 0.0
    """Largest destination difference over the snapshot's scale, among agreeing decisions."""
    mismatches: list[Mismatch] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mismatch_count"] = len(self.mismatches or [])
        return d


def replay_events(
    events: Iterable[Event], config: RunConfig, *, algorithm: str | None = None, tol: float = DEFAULT_TOL
) -> ReplayReport:
    """Replay every decided Look of ``events`` (a run of ``config``) through ``algorithm`` (default: the run's).

    One pass, streaming: memory grows with the number of robots, not with the log's length.
    """
    name = algorithm or config.algorithm
    if name not in RULES:
        raise ConfigError(f"unknown algorithm {name!r} (known: {', '.join(sorted(RULES))})")
    rule = rule_for(name, compiled=True)  # the kernel the sim engine runs (compiled; interpreted without numba)
    frames: dict[int, LocalFrame] = {}
    looks: dict[int, tuple[Event, Array]] = {}  # robot -> its latest Look not yet decided, with its snapshot
    mismatches: list[Mismatch] = []
    report = ReplayReport(algorithm=name, mismatches=mismatches)
    # Rows in the served order (the run's seed draws the world's shuffles again): the rule's floats depend on it.
    seen = SnapshotReplay(config.positions, seed=config.seed)
    for e in events:
        snap = seen.apply(e)
        if e["kind"] == "look" and snap is not None:
            if looks.pop(int(e["robot_id"]), None) is not None:
                report.undecided += 1  # a Move answers only a robot's latest Look: that one never will
            looks[int(e["robot_id"])] = (e, snap)
            report.looks += 1
            continue
        if e["kind"] != "decision":
            continue
        robot_id = int(e["robot_id"])
        found = looks.get(robot_id)
        if found is None or int(found[0]["msg_id"]) != int(e["look_msg_id"]):
            continue  # a decision from a Look the log does not hold
        del looks[robot_id]
        look, snapshot = found
        if robot_id not in frames:
            frames[robot_id] = robot_frame_and_clock(RobotSpec.for_robot(config, robot_id))[0]
        pos = np.asarray(look["pos"], dtype=np.float64)
        plan = plan_move(snapshot - pos, frame=frames[robot_id], rule=rule)
        replayed = pos + np.asarray(plan.displacement_in_world)
        logged = np.asarray(e["destination"], dtype=np.float64)
        scale = max(snapshot_scale(snapshot), 1e-300)
        dist = float(np.linalg.norm(replayed - logged))
        report.checked += 1
        case = plan.decision.case.value
        if dist > tol * scale or case != e.get("case"):
            mismatches.append(
                Mismatch(
                    robot_id=robot_id,
                    look_msg_id=int(e["look_msg_id"]),
                    look_seq=int(look.get("seq", -1)),
                    logged_case=str(e.get("case")),
                    replayed_case=case,
                    logged_destination=logged.tolist(),
                    replayed_destination=replayed.tolist(),
                    distance=dist,
                )
            )
        else:
            report.max_rel_error = max(report.max_rel_error, dist / scale)
    report.undecided += len(looks)
    return report


def replay_run(
    run_dir: Path, *, algorithm: str | None = None, tol: float = DEFAULT_TOL, progress: LogProgress | None = None
) -> ReplayReport:
    """:func:`replay_events` on ``run_dir`` (its ``config.json`` and event log), streaming;
    ``progress(bytes_read, bytes_total)`` as :func:`gather3d.eventlog.read_events` calls it."""
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a run directory")
    config = RunConfig.load(run_dir / CONFIG_FILE)
    count = 0

    def counted() -> Iterator[Event]:
        nonlocal count
        for event in read_events(events_path(run_dir), progress=progress):
            count += 1
            yield event

    report = replay_events(counted(), config, algorithm=algorithm, tol=tol)
    if count == 0:  # "0 of 0 differ" would read as a pass
        raise ConfigError(f"{events_path(run_dir)} holds no events")
    return report


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="feed every logged Look back through the rule; report decisions that differ from the logged ones",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (either engine)")
    p.add_argument(
        "--algorithm", choices=sorted(RULES), default=None, help="replay through this rule (default: the run's)"
    )
    p.add_argument("--tol", type=float, default=DEFAULT_TOL, help="relative tolerance (default: %(default)g)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.tol) and args.tol >= 0.0):
        raise ConfigError(f"--tol must be a finite number >= 0, got {args.tol}")
    warm(lambda text: print(text, file=sys.stderr, flush=True))
    bar = Progress(sys.stderr, period_s=2.0)
    try:
        report = replay_run(
            args.run_dir, algorithm=args.algorithm, tol=args.tol, progress=log_progress(bar, "replaying")
        )
    finally:
        bar.done()
    mismatches = report.mismatches or []
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(
            f"replayed {report.checked} decision(s) of {report.looks} look(s) through {report.algorithm}: "
            f"{len(mismatches)} differ; {report.undecided} look(s) had no decision; "
            f"largest agreeing difference {report.max_rel_error:.3g} x scale"
        )
        for m in mismatches[:MAX_SHOWN]:
            print(
                f"  robot {m.robot_id} look {m.look_msg_id} (event {m.look_seq}): logged {m.logged_case} "
                f"-> {m.logged_destination}, replayed {m.replayed_case} -> {m.replayed_destination} "
                f"(off by {m.distance:.3g})"
            )
        if len(mismatches) > MAX_SHOWN:
            print(f"  ... and {len(mismatches) - MAX_SHOWN} more (--json lists all)")
    return 0 if not mismatches else 1
