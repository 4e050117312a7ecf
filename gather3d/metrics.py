"""Metrics of a run, as pure functions of its event list (see :mod:`gather3d.eventlog`).

Both engines and the observer compute the same numbers from the same log:
final positions and who crashed, whole cycles and epochs, distances, truncated
moves, Looks that saw someone mid-move, and an invariant monitor. All points
are in the world frame, times are the log's ``t_s`` (seconds since the start).

Definitions:

- A *cycle* of robot r is its Look (``look`` event) and the move decided from
  it (``decision`` with that ``look_msg_id``) up to that move's ``move_end``;
  it spans [look time, move end time].
- *Epochs* (as in the paper): the first starts at ``run_start``; each ends at
  the earliest time by which every robot still alive has completed a whole
  cycle lying inside the epoch (a robot that crashes within it is not waited
  for); the next starts there. An unfinished last interval is not an epoch.
- *Invariants* the rule guarantees, checked on the log: no robot's height
  ever decreases (its Looks, moves and crash), no move is requested downwards,
  and the top height of the configuration (the highest robot in each served
  snapshot, rebuilt by :mod:`gather3d.replay`, and in the replayed positions)
  never decreases. Heights are
  compared with a tolerance of ``INVARIANT_REL_TOL`` times the initial scale.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.events import Event
from gather3d.geometry import Array, diameter, snapshot_scale
from gather3d.replay import SnapshotReplay

INVARIANT_REL_TOL = 1e-7
"""Height drops smaller than this share of the initial scale are rounding, not breaches."""

MAX_LISTED = 100
"""At most this many violations or epoch intervals are listed in full in a summary."""


@dataclass(frozen=True)
class Cycle:
    """One whole cycle of ``robot_id``: Look at ``look_t_s``, its move ended at ``end_t_s``."""

    robot_id: int
    look_msg_id: int
    move_msg_id: int
    look_t_s: float
    end_t_s: float
    null_move: bool


def _run_start(events: Sequence[Event]) -> Event:
    for e in events:
        if e["kind"] == "run_start":
            return e
    raise ValueError("the event log has no run_start event")


def initial_positions(events: Sequence[Event]) -> Array:
    """Robot k's starting position is row k (world frame)."""
    return np.array(_run_start(events)["positions"], dtype=np.float64).reshape(-1, 3)


def final_state(events: Sequence[Event]) -> tuple[Array, np.ndarray[Any, np.dtype[np.bool_]]]:
    """Every robot's last known position (move ends and crashes replayed) and whether it is alive."""
    pos = initial_positions(events).copy()
    alive = np.ones(len(pos), dtype=bool)
    for e in events:
        kind = e["kind"]
        if kind == "move_end" or kind == "crash":
            pos[e["robot_id"]] = e["pos"]
            if kind == "crash":
                alive[e["robot_id"]] = False
    return pos, alive


def cycles(events: Sequence[Event]) -> list[Cycle]:
    """Every whole cycle in the log, in order of completion."""
    look_t: dict[tuple[int, int], float] = {}
    decided: dict[tuple[int, int], tuple[int, bool]] = {}
    out: list[Cycle] = []
    for e in events:
        kind = e["kind"]
        if kind == "look":
            look_t[(e["robot_id"], e["msg_id"])] = float(e["t_s"])
        elif kind == "decision":
            decided[(e["robot_id"], e["msg_id"])] = (int(e["look_msg_id"]), bool(e.get("null_move", False)))
        elif kind == "move_end":
            r, m = int(e["robot_id"]), int(e["msg_id"])
            got = decided.pop((r, m), None)
            if got is None:
                continue
            look_msg_id, null_move = got
            t_look = look_t.get((r, look_msg_id))
            if t_look is not None:
                out.append(Cycle(r, look_msg_id, m, t_look, float(e["t_s"]), null_move))
    return out


def cycles_per_robot(events: Sequence[Event]) -> list[int]:
    counts = [0] * len(initial_positions(events))
    for c in cycles(events):
        counts[c.robot_id] += 1
    return counts


def epochs(events: Sequence[Event]) -> list[tuple[float, float]]:
    """The successive epochs [start, end] (seconds) of the run (see module docstring)."""
    n = len(initial_positions(events))
    t0 = float(_run_start(events)["t_s"])
    crash_t = np.full(n, math.inf)
    for e in events:
        if e["kind"] == "crash":
            crash_t[e["robot_id"]] = min(crash_t[e["robot_id"]], float(e["t_s"]))
    by_robot: list[list[Cycle]] = [[] for _ in range(n)]
    for c in cycles(events):
        by_robot[c.robot_id].append(c)
    for lst in by_robot:
        lst.sort(key=lambda c: (c.look_t_s, c.end_t_s))
    cursor = [0] * n
    out: list[tuple[float, float]] = []
    start = t0
    while True:
        if not np.any(crash_t > start):
            return out  # nobody is alive to complete anything
        end = -math.inf
        for r in range(n):
            if crash_t[r] <= start:
                continue
            lst = by_robot[r]
            i = cursor[r]
            while i < len(lst) and lst[i].look_t_s < start:
                i += 1
            cursor[r] = i
            # Earliest end among cycles starting inside the epoch (ends are
            # sorted with looks, since a robot's cycles never overlap).
            done = lst[i].end_t_s if i < len(lst) else math.inf
            end = max(end, min(done, crash_t[r]))
        if not math.isfinite(end):
            return out
        out.append((start, end))
        if end <= start:  # every remaining robot crashed at the start: nothing more to wait for
            return out
        start = end


def looks_seeing_motion(events: Sequence[Event]) -> int:
    """How many Looks happened while some other robot was mid-move (a real, non-null move)."""
    starts: dict[tuple[int, int], float] = {}
    intervals: list[tuple[float, float, int]] = []
    for e in events:
        kind = e["kind"]
        if kind == "move_start" and float(e.get("actual_distance", 0.0)) > 0.0:
            starts[(e["robot_id"], e["msg_id"])] = float(e["t_s"])
        elif kind == "move_end":
            t = starts.pop((e["robot_id"], e["msg_id"]), None)
            if t is not None:
                intervals.append((t, float(e["t_s"]), int(e["robot_id"])))
        elif kind == "crash":
            for key in [k for k in starts if k[0] == e["robot_id"]]:
                intervals.append((starts.pop(key), float(e["t_s"]), key[0]))
    intervals = [(a, b, r) for a, b, r in intervals if b > a]
    looks = [(float(e["t_s"]), int(e["robot_id"])) for e in events if e["kind"] == "look"]
    if not intervals or not looks:
        return 0
    # Moves in progress at t: started before t and ending after it. Counted with
    # sorted starts and ends (O((looks + moves) log moves)), for all robots and
    # for the looking robot alone, whose own move does not count.
    t_look = np.array([t for t, _ in looks])
    who = np.array([r for _, r in looks])
    starts_all = np.sort([a for a, _, _ in intervals])
    ends_all = np.sort([b for _, b, _ in intervals])
    active = np.searchsorted(starts_all, t_look, side="left") - np.searchsorted(ends_all, t_look, side="right")
    own = np.zeros(len(looks), dtype=np.int64)
    by_robot: dict[int, list[tuple[float, float]]] = {}
    for a, b, r in intervals:
        by_robot.setdefault(r, []).append((a, b))
    for r, mine in by_robot.items():
        sel = who == r
        if not sel.any():
            continue
        a_r = np.sort([a for a, _ in mine])
        b_r = np.sort([b for _, b in mine])
        own[sel] = np.searchsorted(a_r, t_look[sel], side="left") - np.searchsorted(b_r, t_look[sel], side="right")
    return int(np.count_nonzero(active - own > 0))


def invariant_violations(events: Sequence[Event]) -> list[dict[str, Any]]:
    """Breaches of the height invariants (see module docstring), in log order."""
    init = initial_positions(events)
    tol = INVARIANT_REL_TOL * max(snapshot_scale(init), 1e-300)
    height = init[:, 2].copy()
    pos = init.copy()
    top = float(height.max())
    top_seen = -math.inf
    out: list[dict[str, Any]] = []
    seen = SnapshotReplay(init)  # each Look's snapshot, rebuilt (only its heights matter here: no order)

    def robot_at(e: Event, r: int, z: float, what: str) -> None:
        if z < height[r] - tol:
            out.append(
                {
                    "kind": "robot_height_decreased",
                    "seq": e.get("seq"),
                    "t_s": e["t_s"],
                    "robot_id": r,
                    "from_z": float(height[r]),
                    "to_z": z,
                    "at": what,
                }
            )
        height[r] = max(height[r], z)

    for e in events:
        kind = e["kind"]
        snap = seen.apply(e)
        if kind == "look":
            r = int(e["robot_id"])
            robot_at(e, r, float(e["pos"][2]), "look")
            if snap is not None and len(snap):
                z = float(snap[:, 2].max())
                if z < top_seen - tol:
                    out.append({"kind": "top_height_decreased", "seq": e.get("seq"), "t_s": e["t_s"],
                                "from_z": top_seen, "to_z": z, "at": "snapshot"})  # fmt: skip
                top_seen = max(top_seen, z)
        elif kind == "move_start":
            r = int(e["robot_id"])
            robot_at(e, r, float(e["from"][2]), "move_start")
            if float(e["to"][2]) < float(e["from"][2]) - tol:
                out.append({"kind": "move_requested_downwards", "seq": e.get("seq"), "t_s": e["t_s"],
                            "robot_id": r, "from_z": float(e["from"][2]), "to_z": float(e["to"][2]),
                            "at": "move_start"})  # fmt: skip
        elif kind in ("move_end", "crash"):
            r = int(e["robot_id"])
            robot_at(e, r, float(e["pos"][2]), kind)
            pos[r] = e["pos"]
            z = float(pos[:, 2].max())
            if z < top - tol:
                out.append({"kind": "top_height_decreased", "seq": e.get("seq"), "t_s": e["t_s"],
                            "from_z": top, "to_z": z, "at": kind})  # fmt: skip
            top = max(top, z)
    return out


def summarize(events: Iterable[Event], *, wall_s: float | None = None) -> dict[str, Any]:
    """The ``summary.json`` of a run, from its event log alone (plus the measured wall time).

    ``gathered`` holds when the log judged the swarm gathered and every live
    robot's final position is within tolerance of the last gathering point.
    """
    ev = list(events)
    init = initial_positions(ev)
    n = len(init)
    pos, alive = final_state(ev)
    scale = snapshot_scale(init)
    tol = INVARIANT_REL_TOL * max(scale, 1e-300)
    gathered_events = [e for e in ev if e["kind"] == "gathered"]
    point = np.array(gathered_events[-1]["point"], dtype=np.float64) if gathered_events else None
    gathered = bool(
        point is not None and alive.any() and float(np.max(np.linalg.norm(pos[alive] - point, axis=1))) <= tol
    )
    run_end = next((e for e in reversed(ev) if e["kind"] == "run_end"), None)
    last_t = float(ev[-1]["t_s"]) if ev else 0.0
    gathered_t = float(gathered_events[0]["t_s"]) if gathered_events else None
    intervals = epochs(ev)
    epochs_to_gather = sum(1 for a, _ in intervals if a < gathered_t) if gathered_t is not None else len(intervals)
    distance = sum(float(e["distance"]) for e in ev if e["kind"] == "move_end")
    d0 = diameter(init)
    crashes = [e for e in ev if e["kind"] == "crash"]
    rejected: dict[str, int] = {}
    for e in ev:
        if e["kind"] == "rejected":
            rejected[str(e.get("code"))] = rejected.get(str(e.get("code")), 0) + 1
    violations = invariant_violations(ev)
    moves = [e for e in ev if e["kind"] == "move_start"]
    real_moves = [e for e in moves if float(e.get("requested_distance", 0.0)) > 0.0]
    return {
        "run_id": _run_start(ev).get("run_id"),
        "n_robots": n,
        "gathered": gathered,
        "gathering_point": None if point is None or not gathered else point.tolist(),
        "gathered_t_s": gathered_t,
        "end_reason": None if run_end is None else run_end.get("reason"),
        "wall_s": float(wall_s) if wall_s is not None else last_t,
        "run_t_s": last_t,
        "robots": [
            {"robot_id": k, "pos": pos[k].tolist(), "alive": bool(alive[k]), "crashed": not bool(alive[k])}
            for k in range(n)
        ],
        "alive": int(alive.sum()),
        "crashed": n - int(alive.sum()),
        "crashes": [
            {"robot_id": e["robot_id"], "t_s": e["t_s"], "cause": e.get("cause"), "mid_move": e.get("mid_move")}
            for e in crashes
        ],
        "epochs": epochs_to_gather,
        "epochs_complete": len(intervals),
        "epoch_intervals_s": [list(iv) for iv in intervals[:MAX_LISTED]],
        "cycles_per_robot": cycles_per_robot(ev),
        "looks": sum(1 for e in ev if e["kind"] == "look"),
        "looks_seeing_motion": looks_seeing_motion(ev),
        "moves": len(real_moves),
        "null_moves": len(moves) - len(real_moves),
        "truncated_moves": sum(1 for e in moves if e.get("truncated")),
        "initial_diameter": d0,
        "final_diameter_alive": diameter(pos[alive]) if alive.any() else 0.0,
        "total_distance": distance,
        "distance_over_initial_diameter": distance / d0 if d0 > 0.0 else 0.0,
        "rejected": rejected,
        "rejected_total": sum(rejected.values()),
        # Requests whose handling raised (code "internal"): a bug of the world, never a refused input.
        "internal_errors": rejected.get("internal", 0),
        "invariant_violations": len(violations),
        "invariant_violation_list": violations[:MAX_LISTED],
    }
