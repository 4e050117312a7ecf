"""The swarm as the event log tells it: a pure replay of events, one at a time.

:class:`SwarmState` follows every robot's position (world frame), whether it is
alive, whether it is moving, and how many cycles it has completed, from the
events of :mod:`gather3d.eventlog` in ``seq`` order. :meth:`SwarmState.apply`
says what one event changed, so the recording logs a new frame only when
something changed. No clock, no I/O, no Rerun: the live observer, ``gather3d
record`` and ``gather3d report`` all replay events through it.

Lost events (a live subscriber may miss some) are tolerated: ``look``,
``move_start``, ``move_end`` and ``crash`` all carry the robot's absolute
position, so the state catches up at the robot's next event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gather3d.events import Event
from gather3d.geometry import Array, diameter, distinct_and_top


@dataclass(frozen=True)
class Metrics:
    """Figures of one configuration (world units); ``*_live`` ones count live robots only."""

    diameter: float
    diameter_live: float
    distinct_positions: int
    top_plane_positions: int
    top_height: float
    cycles_done: int
    live_robots: int


@dataclass(frozen=True)
class Change:
    """What one event changed: ``positions`` (a robot moved, started or stopped moving,
    or crashed: the robots are drawn again), ``moved`` (a position really changed, or a
    robot crashed: the configuration's figures may change), ``counts`` (cycles or live robots), and the
    trail ``segment`` it adds (``(robot_id, from, to)`` in the world frame) when a move
    ended or was cut short."""

    positions: bool = False
    moved: bool = False
    counts: bool = False
    segment: tuple[int, Array, Array] | None = None

    @property
    def any(self) -> bool:
        return self.positions or self.counts


NOTHING = Change()


def configuration_metrics(positions: Array, alive: np.ndarray[Any, np.dtype[np.bool_]], *, cycles_done: int) -> Metrics:
    """:class:`Metrics` of robots at ``positions`` (crashed ones included: robots see them),
    with the core's own tolerance for "same point" and "same plane"."""
    distinct, top = distinct_and_top(positions)
    whole = diameter(positions)
    return Metrics(
        diameter=whole,
        diameter_live=whole if alive.all() else diameter(positions[alive]),  # O(n^2): once when none crashed
        distinct_positions=distinct,
        top_plane_positions=top,
        top_height=float(positions[:, 2].max()),
        cycles_done=cycles_done,
        live_robots=int(alive.sum()),
    )


@dataclass
class SwarmState:
    """Ground truth of one run as replayed from its events (world frame)."""

    positions: Array
    alive: np.ndarray[Any, np.dtype[np.bool_]]
    moving: np.ndarray[Any, np.dtype[np.bool_]]
    cycles: np.ndarray[Any, np.dtype[np.int64]]
    move_from: dict[int, Array] = field(default_factory=dict)
    gathering_point: Array | None = None
    ended: str | None = None
    last_seq: int = -1
    seq_gaps: int = 0
    _null_move_of: dict[int, int] = field(default_factory=dict)

    @classmethod
    def initial(cls, positions: Any) -> SwarmState:
        """Robots at ``positions`` (robot k at row k), all alive, none moving."""
        pts = np.array(positions, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        return cls(
            positions=pts,
            alive=np.ones(n, dtype=np.bool_),
            moving=np.zeros(n, dtype=np.bool_),
            cycles=np.zeros(n, dtype=np.int64),
        )

    @property
    def n_robots(self) -> int:
        return len(self.positions)

    def metrics(self) -> Metrics:
        return configuration_metrics(self.positions, self.alive, cycles_done=int(self.cycles.sum()))

    def counts(self) -> tuple[int, int]:
        """Cycles done (all robots) and live robots: cheap, unlike :meth:`metrics`."""
        return int(self.cycles.sum()), int(self.alive.sum())

    def _robot(self, event: Event) -> int | None:
        robot_id = event.get("robot_id")
        if isinstance(robot_id, int) and not isinstance(robot_id, bool) and 0 <= robot_id < self.n_robots:
            return robot_id
        return None

    def _place(self, robot_id: int, point: Any) -> bool:
        p = _point(point)
        if p is None or np.array_equal(self.positions[robot_id], p):
            return False
        self.positions[robot_id] = p
        return True

    def apply(self, event: Event) -> Change:
        """Replay one event; returns what it changed (:data:`NOTHING` for most)."""
        seq = event.get("seq")
        if isinstance(seq, int):
            if seq > self.last_seq + 1 and self.last_seq >= 0:
                self.seq_gaps += seq - self.last_seq - 1
            self.last_seq = max(self.last_seq, seq)
        kind = event.get("kind")
        if kind == "run_start":
            start = event.get("positions")
            if isinstance(start, list) and len(start) == self.n_robots:
                for k, p in enumerate(start):
                    self._place(k, p)
            return Change(positions=True, moved=True, counts=True)
        if kind == "gathered":
            self.gathering_point = _point(event.get("point"))
            return NOTHING
        if kind == "run_end":
            self.ended = str(event.get("reason"))
            return NOTHING
        robot_id = self._robot(event)
        if robot_id is None:
            return NOTHING
        if kind == "look":
            moved = self._place(robot_id, event.get("pos"))
            return Change(positions=moved, moved=moved)
        if kind == "decision":
            if event.get("null_move") is True:
                # A null move completes a cycle at once, whether or not the
                # world also logs a move for it.
                self._null_move_of[robot_id] = int(event.get("msg_id", -1))
                self.cycles[robot_id] += 1
                return Change(counts=True)
            return NOTHING
        if kind == "move_start":
            moved = self._place(robot_id, event.get("from"))
            stop_at = _point(event.get("stop_at"))
            if stop_at is not None and np.array_equal(stop_at, self.positions[robot_id]):
                # A null move (or one truncated to nothing) ends where it starts, at once:
                # nothing to draw, and its move_end adds no trail.
                return Change(positions=moved, moved=moved)
            self.move_from[robot_id] = self.positions[robot_id].copy()
            self.moving[robot_id] = True
            return Change(positions=True, moved=moved)
        if kind == "move_end":
            before = self.positions[robot_id].copy()
            start = self.move_from.pop(robot_id, None)
            moved = self._place(robot_id, event.get("pos"))
            was_moving = bool(self.moving[robot_id])
            self.moving[robot_id] = False
            if self._null_move_of.get(robot_id) == event.get("msg_id"):
                del self._null_move_of[robot_id]
            else:
                self.cycles[robot_id] += 1
            end = self.positions[robot_id].copy()
            if start is None and not moved:
                return Change(positions=was_moving, counts=True)
            return Change(
                positions=True, moved=moved, counts=True, segment=(robot_id, before if start is None else start, end)
            )
        if kind == "crash":
            start = self.move_from.pop(robot_id, None)
            self._place(robot_id, event.get("pos"))
            self.alive[robot_id] = False
            self.moving[robot_id] = False
            segment = None if start is None else (robot_id, start, self.positions[robot_id].copy())
            # The live robots' figures change even when the robot stood still.
            return Change(positions=True, moved=True, counts=True, segment=segment)
        return NOTHING


def _point(value: Any) -> Array | None:
    if not isinstance(value, list | tuple) or len(value) != 3:
        return None
    try:
        p = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return p if all(math.isfinite(v) for v in p) else None
