"""Real event logs for the observer's tests, without processes: the sim engine, and helpers to read recordings.

:func:`simulate` runs a configuration on the sim engine (the world's own core
and the robots' own loop, in simulated time), so the log is the one the world
writes; it also returns each decision's telemetry message, as the robot
processes publish it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gather3d.config import CrashSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, Event, read_events
from gather3d.scenarios import SCENARIOS
from sim.run import run_sim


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
    delta: float = 0.05,
) -> RunConfig:
    positions = SCENARIOS[scenario].positions(n, seed=seed)
    return RunConfig(
        run_id=run_id,
        seed=seed,
        positions=tuple(tuple(float(v) for v in p) for p in positions),
        delta=delta,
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
    """Run ``config`` on the sim engine (async scheduler) and write ``run_dir/{config.json,events.msgpack}``.

    The world's own core writes the log, so its events are the zenoh world's,
    field for field. With ``until_gathered`` False the swarm keeps cycling
    (null moves) until ``time_limit_s`` or about ``max_events`` events, as
    ``gather3d run --until time-limit`` does.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    config = RunConfig.from_dict({**config.to_dict(), "time_limit_s": time_limit_s})
    config.save(run_dir / "config.json")
    # Every cycle writes four events (look, decision, move_start, move_end): the Look budget bounds them.
    looks = max(1, max_events // (4 * config.n_robots))
    result = run_sim(
        config,
        out_dir=run_dir,
        write_summary=False,
        max_cycles_per_robot=looks,
        until_gathered=until_gathered,
        record_telemetry=True,
    )
    return SimRun(run_dir, config, list(read_events(run_dir / EVENTS_FILE)), result.telemetry)


def rrd_rows(path: Path, entity: str, component: str, *, timeline: str = "seq") -> list[tuple[Any, Any]]:
    """Every temporal row of ``entity`` holding ``component``, as ``(time, value)`` sorted by the
    ``timeline``'s time (``seq``, or ``time`` for the figures, which are on it alone), read back
    with Rerun's own reader."""
    from rerun.chunk import RrdReader

    out: list[tuple[int, Any]] = []
    for chunk in RrdReader(path).stream().filter(content=entity, is_static=False).to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        column = batch.column(timeline)
        # Durations as integer nanoseconds (pyarrow refuses timedelta for sub-microsecond values).
        seqs = column.cast("int64").to_pylist() if timeline == "time" else column.to_pylist()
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
