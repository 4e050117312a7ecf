"""The event-log lines of the world's outcomes, shared by both engines so their logs are alike.

Each function returns ``(kind, fields)`` for :class:`gather3d.eventlog.EventLogWriter`
(the caller adds ``t_s``: event time = seconds since the run started). Points
are ``[x, y, z]`` lists in the world frame. ``tm`` and ``t_end_m`` are model
times (the world's own clock; ``t_s`` is model time minus the start time): a
reader rebuilds a Look's snapshot from them and the motion events exactly
(:mod:`gather3d.replay`), so a Look does not copy the snapshot. The fields
are listed in ``docs/world.md``.
"""

from __future__ import annotations

from typing import Any

from gather3d.config import RunConfig
from world.model import Crash, Gathered, Look, MoveEnd, MoveStart, Outcome, WorldModel

Fields = dict[str, Any]


# The model's points (every outcome's and request's) are tuples of plain floats already
# (world/model.py): a list of the tuple is the event's point, without a float() per coordinate.
_pts = list


def run_start(config: RunConfig, model: WorldModel, *, tm: float, wall_s: float | None) -> tuple[str, Fields]:
    """``tm``: the model time of the start; ``wall_s``: the wall clock then (None: the sim's runs)."""
    fields: Fields = {
        "run_id": config.run_id,
        "config": config.to_dict(),
        "positions": model.initial_positions.tolist(),
        "contact_tol": model.contact_tol,
        "tm": tm,
    }
    if wall_s is not None:
        fields["wall_s"] = wall_s
    return "run_start", fields


def world_restarted(*, restart: int, down_s: float, torn_bytes: int, tm: float, wall_s: float) -> tuple[str, Fields]:
    return "world_restarted", {
        "restart": restart,
        "down_s": down_s,
        "torn_bytes": torn_bytes,
        "tm": tm,
        "wall_s": wall_s,
    }


def look(seen: Look, *, with_snapshot: bool = False) -> tuple[str, Fields]:
    """``with_snapshot``: also the snapshot as served (the old format; a numpy array, which the
    log's writer converts, see :mod:`world.logwriter`), for tests that check the rebuilt one."""
    fields: Fields = {"robot_id": seen.robot_id, "msg_id": seen.msg_id, "pos": _pts(seen.pos_in_world), "tm": seen.t_s}
    if with_snapshot:
        fields["snapshot"] = seen.snapshot_in_world
    return "look", fields


def decision(start: MoveStart, *, look_msg_id: int, case: str) -> tuple[str, Fields]:
    return "decision", {
        "robot_id": start.robot_id,
        "msg_id": start.msg_id,
        "look_msg_id": look_msg_id,
        "case": case,
        "destination": _pts(start.to),
        "null_move": start.null_move,
    }


def move_start(start: MoveStart) -> tuple[str, Fields]:
    return "move_start", {
        "robot_id": start.robot_id,
        "msg_id": start.msg_id,
        "from": _pts(start.from_),
        "to": _pts(start.to),
        "stop_at": _pts(start.stop_at),
        "requested_distance": start.requested_distance,
        "actual_distance": start.actual_distance,
        "truncated": start.truncated,
        "duration_s": start.t_end_s - start.t_s,
        "tm": start.t_s,
        "t_end_m": start.t_end_s,
    }


def outcome(o: Outcome) -> tuple[str, Fields]:
    """The line of a move end, a crash or a gathering judgement."""
    if isinstance(o, MoveEnd):
        return "move_end", {
            "robot_id": o.robot_id,
            "msg_id": o.msg_id,
            "pos": _pts(o.pos),
            "distance": o.distance,
            "snapped": o.snapped,
            "null_move": o.null_move,
        }
    if isinstance(o, Crash):
        return "crash", {
            "robot_id": o.robot_id,
            "pos": _pts(o.pos),
            "cause": o.cause,
            "mid_move": o.mid_move,
            "move_msg_id": o.move_msg_id,
            "tm": o.t_s,
        }
    if isinstance(o, Gathered):
        return "gathered", {"point": _pts(o.point)}
    raise TypeError(f"not an outcome: {o!r}")


def rejected(*, robot_id: int | None, code: str, reason: str, request: str) -> tuple[str, Fields]:
    return "rejected", {"robot_id": robot_id, "code": code, "reason": reason, "request": request}


def rejoin(*, robot_id: int, away_s: float, crashed: bool) -> tuple[str, Fields]:
    """Robot ``robot_id``'s token came back after ``away_s`` seconds away; ``crashed``: it had been declared
    crashed meanwhile (it stays crashed), else it simply goes on."""
    return "rejoin", {"robot_id": robot_id, "away_s": away_s, "crashed": crashed}


def run_end(
    model: WorldModel, *, reason: str, t_s: float, rejected_count: int, internal_errors: int
) -> tuple[str, Fields]:
    """``t_s`` is model time: the final positions are taken then."""
    return "run_end", {
        "reason": reason,
        "positions": model.positions_at(t_s).tolist(),
        "alive": model.alive.tolist(),
        "cycles": model.cycles.tolist(),
        "rejected": rejected_count,
        "internal_errors": internal_errors,
    }
