"""Metrics of a run, computed in one streaming pass over its events (see :mod:`gather3d.eventlog`).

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
- *Claims* of the paper (Observation 1, Lemma 1, Lemma 2, collisions), watched
  by :class:`gather3d.claims.ClaimMonitor` in the same pass: the summary's ``claims``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.claims import ClaimMonitor
from gather3d.compiled import will_compile
from gather3d.events import Event
from gather3d.geometry import Array, diameter, snapshot_scale
from gather3d.replay import SnapshotReplay
from gather3d.tolerance import REL_TOL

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


class RunMetrics:
    """Every figure of :func:`summarize`, computed in one pass over a run's events, in log order.

    Memory grows with the number of robots (and the number of epochs), not with
    the log's length: a 1 GB log is read once, streaming. Feed every event to
    :meth:`add` (the world writes them in time order, which the epochs and the
    Looks seeing motion rely on), then read :meth:`summary`.
    """

    def __init__(self) -> None:
        self._started = False
        self.n_robots = 0
        self.events = 0
        self.last_t_s = 0.0
        self.run_id: Any = None
        self.end_reason: Any = None
        self.first_gathered_t: float | None = None
        self.last_gathered_point: list[float] | None = None
        self.looks = 0
        self.moves = 0
        self.null_moves = 0
        self.truncated_moves = 0
        self.total_distance = 0.0
        self.looks_seeing_motion = 0
        self.rejected: dict[str, int] = {}
        self.crashes: list[dict[str, Any]] = []
        self.violations: list[dict[str, Any]] = []
        self.violation_count = 0
        self.epoch_intervals: list[tuple[float, float]] = []
        self.epochs_complete = 0
        self._epochs_before_gathering = 0  # epochs that began before the first gathering judgement
        self._unsure_epoch_start: float | None = None  # an epoch closed at the instant it began
        self.world_restarts = 0
        self.world_down_s = 0.0
        self.completed: list[Cycle] | None = None
        """With ``keep_cycles()``: every whole cycle, in order of completion (for tests and tools)."""

    def keep_cycles(self) -> RunMetrics:
        """Also keep every whole cycle (memory then grows with the log)."""
        self.completed = []
        return self

    # ------------------------------------------------------------ feeding

    def add(self, e: Event) -> None:
        """One event, in log order."""
        kind = e["kind"]
        self.events += 1
        self.last_t_s = float(e["t_s"])
        if kind == "run_start":
            self._start(e)
            return
        if not self._started:
            if kind == "rejected":
                self._count_rejected(e)
            return  # joins and refusals before the start: no robot has a position yet
        snap = self._replay.apply(e)
        self.claims.add(e, snap)
        if kind == "look":
            self._look(e, snap)
        elif kind == "decision":
            r = int(e["robot_id"])
            look = self._last_look.get(r)
            if look is not None and look[0] == int(e["look_msg_id"]):
                self._decided[r] = (int(e["msg_id"]), look[0], look[1], bool(e.get("null_move", False)))
        elif kind == "move_start":
            self._move_start(e)
        elif kind == "move_end":
            self._move_end(e)
        elif kind == "crash":
            self._crash(e)
        elif kind == "rejected":
            self._count_rejected(e)
        elif kind == "gathered":
            if self.first_gathered_t is None:
                self.first_gathered_t = float(e["t_s"])
            self.last_gathered_point = list(e["point"])
        elif kind == "run_end":
            self.end_reason = e.get("reason")
        elif kind == "world_restarted":
            self.world_restarts += 1
            self.world_down_s += float(e["down_s"])

    def _start(self, e: Event) -> None:
        if self._started:
            return
        self._started = True
        self.run_id = e.get("run_id")
        init = np.array(e["positions"], dtype=np.float64).reshape(-1, 3)
        n = len(init)
        self.n_robots = n
        self.initial = init
        self.pos = init.copy()
        self.alive = np.ones(n, dtype=bool)
        self.cycles_per_robot = [0] * n
        self._tol = INVARIANT_REL_TOL * max(snapshot_scale(init), 1e-300)
        self._height = init[:, 2].copy()
        self._top = float(self._height.max()) if n else 0.0
        self._top_seen = -math.inf
        self._replay = SnapshotReplay(init)  # each Look's snapshot, rebuilt (only its heights matter: no order)
        config = e.get("config")
        algorithm = config.get("algorithm", "gathering3d") if isinstance(config, dict) else "gathering3d"
        contact_tol = float(e.get("contact_tol", REL_TOL * snapshot_scale(init)))  # the world's (gather3d.tolerance)
        # The rule's compiled kernel where it is ready (cached, or loaded by the sim engine), never compiled here.
        ready = not will_compile()
        self.claims = ClaimMonitor(self._replay, algorithm=str(algorithm), contact_tol=contact_tol, compiled=ready)
        self._last_look: dict[int, tuple[int, float]] = {}  # robot -> (msg id, t_s) of its latest Look
        self._decided: dict[int, tuple[int, int, float, bool]] = {}  # robot -> (move, look msg, look t, null)
        self._moving_since: dict[tuple[int, int], float] = {}  # real moves under way (robot, msg) -> start t_s
        self._epoch_start = float(e["t_s"])
        self._need = set(range(n))  # live robots still to complete a cycle inside the current epoch
        self._epoch_end = -math.inf
        self._epochs_over = n == 0
        self._instant: tuple[float, list[tuple[int, float]]] = (math.nan, [])  # cycles ended at the latest t

    def _look(self, e: Event, snap: Array | None) -> None:
        r = int(e["robot_id"])
        t = float(e["t_s"])
        self.looks += 1
        self._last_look[r] = (int(e["msg_id"]), t)
        # Another robot mid-move (a real move started strictly before, not yet ended: the world
        # completes every move due by t before it serves a Look at t).
        if any(k[0] != r and t0 < t for k, t0 in self._moving_since.items()):
            self.looks_seeing_motion += 1
        self._robot_at(e, r, float(e["pos"][2]), "look")
        if snap is not None and len(snap):
            z = float(snap[:, 2].max())
            if z < self._top_seen - self._tol:
                self._violation({"kind": "top_height_decreased", "seq": e.get("seq"), "t_s": e["t_s"],
                                 "from_z": self._top_seen, "to_z": z, "at": "snapshot"})  # fmt: skip
            self._top_seen = max(self._top_seen, z)

    def _move_start(self, e: Event) -> None:
        r = int(e["robot_id"])
        if float(e.get("requested_distance", 0.0)) > 0.0:
            self.moves += 1
        else:
            self.null_moves += 1
        if e.get("truncated"):
            self.truncated_moves += 1
        if float(e.get("actual_distance", 0.0)) > 0.0:
            self._moving_since[(r, int(e["msg_id"]))] = float(e["t_s"])
        from_z, to_z = float(e["from"][2]), float(e["to"][2])
        self._robot_at(e, r, from_z, "move_start")
        if to_z < from_z - self._tol:
            self._violation({"kind": "move_requested_downwards", "seq": e.get("seq"), "t_s": e["t_s"],
                             "robot_id": r, "from_z": from_z, "to_z": to_z, "at": "move_start"})  # fmt: skip

    def _move_end(self, e: Event) -> None:
        r, m = int(e["robot_id"]), int(e["msg_id"])
        t = float(e["t_s"])
        self.total_distance += float(e["distance"])
        self._moving_since.pop((r, m), None)
        self._placed(e, r, "move_end")
        got = self._decided.get(r)
        if got is not None and got[0] == m:
            del self._decided[r]
            _, look_msg_id, look_t, null_move = got
            self.cycles_per_robot[r] += 1
            if self.completed is not None:
                self.completed.append(Cycle(r, look_msg_id, m, look_t, t, null_move))
            if self._instant[0] != t:
                self._instant = (t, [])
            self._instant[1].append((r, look_t))
            if look_t >= self._epoch_start:
                self._done(r, t)

    def _crash(self, e: Event) -> None:
        r = int(e["robot_id"])
        t = float(e["t_s"])
        for key in [key for key in self._moving_since if key[0] == r]:
            del self._moving_since[key]
        self._placed(e, r, "crash")
        if self.alive[r]:
            self.crashes.append(
                {"robot_id": r, "t_s": e["t_s"], "cause": e.get("cause"), "mid_move": e.get("mid_move")}
            )
        self.alive[r] = False
        if t <= self._epoch_start:
            self._need.discard(r)  # crashed by the epoch's start: not waited for, no contribution
            self._maybe_close()
        else:
            self._done(r, t)  # crashed inside the epoch: not waited for beyond its crash

    def _done(self, r: int, t: float) -> None:
        if r in self._need:
            self._need.discard(r)
            self._epoch_end = max(self._epoch_end, t)
            self._maybe_close()

    def _maybe_close(self) -> None:
        if self._need or self._epochs_over:
            return
        start, end = self._epoch_start, self._epoch_end
        if not math.isfinite(end) or (end <= start and not self.alive.any()):
            self._epochs_over = True  # nobody left to complete anything
            return
        self.epochs_complete += 1
        if self.first_gathered_t is None:
            # Events come in time order: no judgement yet means none before ``end``. An epoch of
            # length zero ends where it began, so a judgement at that instant may still come.
            if start < end:
                self._epochs_before_gathering += 1
            else:
                self._unsure_epoch_start = start
        elif start < self.first_gathered_t:
            self._epochs_before_gathering += 1
        if len(self.epoch_intervals) < MAX_LISTED:
            self.epoch_intervals.append((start, end))
        if end <= start:  # every remaining robot crashed at the start: nothing more to wait for
            self._epochs_over = True
            return
        self._epoch_start = end
        self._epoch_end = -math.inf
        self._need = {int(k) for k in np.flatnonzero(self.alive)}
        self._epochs_over = not self._need
        # A cycle that both began and ended at this instant lies inside the new epoch too.
        if self._instant[0] == end:
            for r, look_t in list(self._instant[1]):
                if look_t >= end:
                    self._done(r, end)

    def _placed(self, e: Event, r: int, what: str) -> None:
        p = e["pos"]
        self._robot_at(e, r, float(p[2]), what)
        self.pos[r] = p
        z = float(self.pos[:, 2].max())
        if z < self._top - self._tol:
            self._violation({"kind": "top_height_decreased", "seq": e.get("seq"), "t_s": e["t_s"],
                             "from_z": self._top, "to_z": z, "at": what})  # fmt: skip
        self._top = max(self._top, z)

    def _robot_at(self, e: Event, r: int, z: float, what: str) -> None:
        if z < self._height[r] - self._tol:
            self._violation({"kind": "robot_height_decreased", "seq": e.get("seq"), "t_s": e["t_s"], "robot_id": r,
                             "from_z": float(self._height[r]), "to_z": z, "at": what})  # fmt: skip
        self._height[r] = max(self._height[r], z)

    def _violation(self, v: dict[str, Any]) -> None:
        self.violation_count += 1
        if len(self.violations) < MAX_LISTED:
            self.violations.append(v)

    def _count_rejected(self, e: Event) -> None:
        code = str(e.get("code"))
        self.rejected[code] = self.rejected.get(code, 0) + 1

    # ------------------------------------------------------------ results

    def summary(self, *, wall_s: float | None = None) -> dict[str, Any]:
        """The ``summary.json`` of the events fed so far (see :func:`summarize`)."""
        if not self._started:
            raise ValueError("the event log has no run_start event")
        n, pos, alive = self.n_robots, self.pos, self.alive
        point = None if self.last_gathered_point is None else np.array(self.last_gathered_point, dtype=np.float64)
        gathered = bool(
            point is not None and alive.any() and float(np.max(np.linalg.norm(pos[alive] - point, axis=1))) <= self._tol
        )
        gathered_t = self.first_gathered_t
        epochs_complete = self.epochs_complete
        epochs_to_gather = self._epochs_before_gathering
        unsure = self._unsure_epoch_start
        if unsure is not None and (gathered_t is None or unsure < gathered_t):
            epochs_to_gather += 1
        d0 = diameter(self.initial)
        return {
            "run_id": self.run_id,
            "n_robots": n,
            "gathered": gathered,
            "gathering_point": None if point is None or not gathered else point.tolist(),
            "gathered_t_s": gathered_t if gathered else None,
            "end_reason": self.end_reason,
            "wall_s": float(wall_s) if wall_s is not None else self.last_t_s,
            "run_t_s": self.last_t_s,
            "robots": [
                {"robot_id": k, "pos": pos[k].tolist(), "alive": bool(alive[k]), "crashed": not bool(alive[k])}
                for k in range(n)
            ],
            "alive": int(alive.sum()),
            "crashed": n - int(alive.sum()),
            "crashes": list(self.crashes),
            "epochs": epochs_to_gather,
            "epochs_complete": epochs_complete,
            "epoch_intervals_s": [list(iv) for iv in self.epoch_intervals],
            "cycles_per_robot": list(self.cycles_per_robot),
            "looks": self.looks,
            "looks_seeing_motion": self.looks_seeing_motion,
            "moves": self.moves,
            "null_moves": self.null_moves,
            "truncated_moves": self.truncated_moves,
            "initial_diameter": d0,
            "final_diameter_alive": diameter(pos[alive]) if alive.any() else 0.0,
            "total_distance": self.total_distance,
            "distance_over_initial_diameter": self.total_distance / d0 if d0 > 0.0 else 0.0,
            "rejected": dict(self.rejected),
            "rejected_total": sum(self.rejected.values()),
            # Requests whose handling raised (code "internal"): a bug of the world, never a refused input.
            "internal_errors": self.rejected.get("internal", 0),
            # A world that died and was restarted from the log: how often, and the time from the log's last
            # event before each death to the restart (the run's clock kept running).
            "world_restarts": self.world_restarts,
            "world_down_s": self.world_down_s,
            "invariant_violations": self.violation_count,
            "invariant_violation_list": list(self.violations),
            "claims": self.claims.summary(gathering_point=None if point is None or not gathered else point.tolist()),
        }


def _fed(events: Iterable[Event], *, keep_cycles: bool = False) -> RunMetrics:
    m = RunMetrics()
    if keep_cycles:
        m.keep_cycles()
    for e in events:
        m.add(e)
    if not m._started:
        raise ValueError("the event log has no run_start event")
    return m


def summarize(events: Iterable[Event], *, wall_s: float | None = None) -> dict[str, Any]:
    """The ``summary.json`` of a run, from its event log alone (plus the measured wall time), in one
    streaming pass (:class:`RunMetrics`).

    ``gathered`` holds when the log judged the swarm gathered and every live
    robot's final position is within tolerance of the last gathering point;
    ``gathered_t_s`` (the first judgement's time) is given only then.
    """
    return _fed(events).summary(wall_s=wall_s)


def initial_positions(events: Iterable[Event]) -> Array:
    """Robot k's starting position is row k (world frame)."""
    for e in events:
        if e["kind"] == "run_start":
            return np.array(e["positions"], dtype=np.float64).reshape(-1, 3)
    raise ValueError("the event log has no run_start event")


def final_state(events: Iterable[Event]) -> tuple[Array, np.ndarray[Any, np.dtype[np.bool_]]]:
    """Every robot's last known position (move ends and crashes replayed) and whether it is alive."""
    m = _fed(events)
    return m.pos.copy(), m.alive.copy()


def cycles(events: Iterable[Event]) -> list[Cycle]:
    """Every whole cycle in the log, in order of completion."""
    completed = _fed(events, keep_cycles=True).completed
    assert completed is not None
    return completed


def cycles_per_robot(events: Iterable[Event]) -> list[int]:
    return _fed(events).cycles_per_robot


def epochs(events: Iterable[Event]) -> list[tuple[float, float]]:
    """The successive epochs [start, end] (seconds) of the run (see module docstring; the first
    ``MAX_LISTED``)."""
    return _fed(events).epoch_intervals


def looks_seeing_motion(events: Iterable[Event]) -> int:
    """How many Looks happened while some other robot was mid-move (a real, non-null move)."""
    return _fed(events).looks_seeing_motion


def invariant_violations(events: Iterable[Event]) -> list[dict[str, Any]]:
    """Breaches of the height invariants (see module docstring), in log order (the first ``MAX_LISTED``)."""
    return _fed(events).violations
