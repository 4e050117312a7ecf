"""Real event logs for the observer's tests, without processes.

A small discrete-event loop drives the world's pure model (world/model.py) and
each robot's pure Compute step (robot_agent/compute.py, in the robot's own
random frame) and writes the event log with gather3d.eventlog, field for field
as docs/protocol.md says the world process does. It also returns each
decision's telemetry message, as the robot would publish it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.config import CrashSpec, RobotSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, Event, EventLogWriter, read_events
from gather3d.rule import RULES
from gather3d.scenarios import SCENARIOS
from robot_agent.clock import RobotClock, draw_frame, robot_rng
from robot_agent.compute import TELEMETRY_FRAME, plan_move, telemetry_decision
from world.model import Crash, Gathered, MoveEnd, WorldModel


@dataclass
class SimRun:
    run_dir: Path
    config: RunConfig
    events: list[Event]
    telemetry: list[dict[str, Any]]
    """``decision`` telemetry messages (without ``v``/``type``), in publication order."""


def make_config(
    *,
    scenario: str = "cocircular-top",
    n: int = 8,
    seed: int = 3,
    truncation: str = "rigid",
    crashes: tuple[CrashSpec, ...] = (),
    run_id: str = "obs-test",
) -> RunConfig:
    positions = SCENARIOS[scenario].positions(n, seed=seed)
    return RunConfig(
        run_id=run_id,
        seed=seed,
        positions=tuple(tuple(float(v) for v in p) for p in positions),
        delta=0.05,
        truncation=truncation,
        speed=4.0,
        crashes=crashes,
        scenario=scenario,
    )


def simulate(
    run_dir: Path,
    config: RunConfig,
    *,
    time_limit_s: float = 30.0,
    max_events: int = 20000,
    until_gathered: bool = True,
) -> SimRun:
    """Run ``config`` to gathering (or the limit) and write ``run_dir/{config.json,events.jsonl}``.

    With ``until_gathered`` False the swarm keeps cycling (null moves) until
    ``time_limit_s`` or ``max_events``, as ``gather3d run --until time-limit`` does."""
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir / "config.json")
    rule = RULES[config.algorithm]
    model = WorldModel.from_config(config)
    n = config.n_robots
    specs = [RobotSpec.for_robot(config, k) for k in range(n)]
    rngs = [robot_rng(specs[k]) for k in range(n)]
    frames = [draw_frame(rngs[k], specs[k]) for k in range(n)]
    clocks = [RobotClock(rngs[k], config.clock) for k in range(n)]
    msg_ids = [0] * n
    next_action = np.array([clocks[k].idle_s() for k in range(n)])
    pending: dict[int, tuple[Any, Any]] = {}  # robot -> (look, plan) waiting for its Move
    telemetry: list[dict[str, Any]] = []
    with EventLogWriter(run_dir / EVENTS_FILE) as log:
        for k in range(n):
            model.join(k)
            log.write("join", t_s=-0.5, robot_id=k)
        log.write(
            "run_start",
            t_s=0.0,
            run_id=config.run_id,
            config=config.to_dict(),
            positions=model.initial_positions.tolist(),
        )
        model.start(t_s=0.0)
        done = gathered = False
        while not done and log._seq < max_events:
            due = model.next_due_s()
            k = int(np.argmin(next_action))
            t = float(next_action[k])
            if due is not None and due <= t:
                for out in model.complete_due(due):
                    gathered |= _log_outcome(log, out, next_action, clocks)
                done = gathered and until_gathered
                continue
            if t > time_limit_s:
                break
            for out in model.complete_due(t):
                gathered |= _log_outcome(log, out, next_action, clocks)
            done = gathered and until_gathered
            if done:
                break
            if not model.alive[k]:
                next_action[k] = math.inf
                pending.pop(k, None)
                continue
            if k not in pending:
                msg_ids[k] += 1
                look = model.look(k, msg_id=msg_ids[k], t_s=t)
                log.write(
                    "look",
                    t_s=t,
                    robot_id=k,
                    msg_id=look.msg_id,
                    pos=list(look.pos_in_world),
                    snapshot=look.snapshot_in_world.tolist(),
                )
                rel = look.snapshot_in_world - np.array(look.pos_in_world)
                pending[k] = (look, plan_move(rel, frame=frames[k], rule=rule))
                next_action[k] = t + clocks[k].look_to_compute_s() + clocks[k].compute_to_move_s()
                continue
            look, plan = pending.pop(k)
            msg_ids[k] += 1
            move_id = msg_ids[k]
            pos = np.array(look.pos_in_world)
            disp = np.array(plan.displacement_in_world)
            log.write(
                "decision",
                t_s=t,
                robot_id=k,
                msg_id=move_id,
                look_msg_id=look.msg_id,
                case=plan.decision.case.value,
                destination=(pos + disp).tolist(),
                null_move=plan.is_null_move,
            )
            start = model.begin_move(k, plan.displacement_in_world, msg_id=move_id, t_s=t, look_msg_id=look.msg_id)
            log.write(
                "move_start",
                t_s=t,
                robot_id=k,
                msg_id=move_id,
                **{"from": list(start.from_)},
                to=list(start.to),
                stop_at=list(start.stop_at),
                requested_distance=start.requested_distance,
                actual_distance=start.actual_distance,
                truncated=start.truncated,
            )
            telemetry.append(
                {
                    "robot_id": k,
                    "msg_id": move_id,
                    "look_msg_id": look.msg_id,
                    "frame": TELEMETRY_FRAME,
                    "decision": telemetry_decision(plan, frame=frames[k]),
                }
            )
            next_action[k] = math.inf
        t_end = max(float(e["t_s"]) for e in read_events(run_dir / EVENTS_FILE))
        log.write("run_end", t_s=t_end, reason="gathered" if done else "time_limit")
    return SimRun(run_dir, config, list(read_events(run_dir / EVENTS_FILE)), telemetry)


def _log_outcome(log: EventLogWriter, out: object, next_look: np.ndarray, clocks: list[RobotClock]) -> bool:
    if isinstance(out, MoveEnd):
        log.write(
            "move_end", t_s=out.t_s, robot_id=out.robot_id, msg_id=out.msg_id, pos=list(out.pos), distance=out.distance
        )
        next_look[out.robot_id] = out.t_s + clocks[out.robot_id].idle_s()
    elif isinstance(out, Crash):
        log.write(
            "crash", t_s=out.t_s, robot_id=out.robot_id, pos=list(out.pos), cause=out.cause, mid_move=out.mid_move
        )
        next_look[out.robot_id] = math.inf
    elif isinstance(out, Gathered):
        log.write("gathered", t_s=out.t_s, point=list(out.point))
        return True
    return False


def rrd_rows(path: Path, entity: str, component: str) -> list[tuple[int, Any]]:
    """Every temporal row of ``entity`` holding ``component``, as ``(seq, value)`` sorted by seq,
    read back with Rerun's own reader."""
    from rerun.chunk import RrdReader

    out: list[tuple[int, Any]] = []
    for chunk in RrdReader(path).stream().filter(content=entity, is_static=False).to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        seqs = batch.column("seq").to_pylist()
        values = batch.column(component).to_pylist()
        out += [(s, v) for s, v in zip(seqs, values, strict=True) if v is not None]
    out.sort(key=lambda row: row[0])
    return out


def labelled_rows(path: Path, entity: str, archetype: str) -> list[tuple[int, dict[str, Any]]]:
    """Rows of a labelled Points3D or LineStrips3D entity as ``(seq, {label: [items]})``."""
    field = "positions" if archetype == "Points3D" else "strips"
    items = dict(rrd_rows(path, entity, f"{archetype}:{field}"))
    labels = dict(rrd_rows(path, entity, f"{archetype}:labels"))
    out: list[tuple[int, dict[str, Any]]] = []
    for seq in sorted(items):
        parts: dict[str, Any] = {}
        for label, item in zip(labels.get(seq, []), items[seq], strict=True):
            parts.setdefault(label, []).append(item)
        out.append((seq, parts))
    return out


def rrd_entities(path: Path) -> set[str]:
    """The entity paths of a recording (needs its footer)."""
    from rerun.chunk import RrdReader

    return {str(p) for p in RrdReader(path).store().schema().entity_paths()}


def _real_moves(events: list[Event]) -> set[tuple[int, int]]:
    return {(e["robot_id"], e["msg_id"]) for e in events if e["kind"] == "move_start" and e["stop_at"] != e["from"]}


def frame_events(events: list[Event]) -> list[Event]:
    """The events after which the robots' point cloud is logged again: the start, crashes,
    and the start and end of every move that goes somewhere (null moves change nothing)."""
    real = _real_moves(events)
    return [
        e
        for e in events
        if e["kind"] in ("run_start", "crash")
        or (e["kind"] in ("move_start", "move_end") and (e["robot_id"], e["msg_id"]) in real)
    ]


def trail_events(events: list[Event]) -> list[Event]:
    """The events that add a trail segment: the end of every real move, and crashes in mid-move."""
    real = _real_moves(events)
    return [
        e
        for e in events
        if (e["kind"] == "move_end" and (e["robot_id"], e["msg_id"]) in real)
        or (e["kind"] == "crash" and e["mid_move"])
    ]
