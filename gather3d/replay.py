"""A Look's snapshot rebuilt from the event log: the motion events replayed, one event at a time.

A ``look`` event does not copy the snapshot the world served (it would make
the log grow as n per Look): what a robot saw follows from the events before
it. :class:`SnapshotReplay` keeps, from ``run_start``, ``move_start``
(``from``, ``stop_at``, model times ``tm`` and ``t_end_m``), ``move_end``
(``pos``, after snapping) and ``crash`` (``pos``), each robot's static
position or motion, and gives the snapshot at each ``look`` (model time
``tm``) with :func:`gather3d.motion.positions_at`, the world's own function
on the same floats: every row is the served one, bit for bit.

Order: the world serves the rows shuffled (one permutation per Look from
:func:`gather3d.motion.shuffle_rng`). Given the run's ``seed``, the replay
draws the same permutations, so on a whole log the rows also come in the
served order (``gather3d replay`` needs it: the rule's floats depend on the
order); without it the rows are in robot order. Other readers use only the
set of rows (metrics, the observer).

Old logs, whose ``look`` events carry ``snapshot``: that one is used as it is.
An event stream with gaps (a live subscriber may miss events) is tolerated:
a ``look`` places its robot where it says, a ``move_start`` restarts its
robot's motion, so a robot is right again from its next event; a snapshot in
between may hold a robot where it was. Events without model times (none of
the world's) fall back on ``t_s`` (``t_s + duration_s`` for a move's end):
right to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gather3d.events import Event
from gather3d.motion import Array, positions_at, shuffle_rng


class SnapshotReplay:
    """Every robot's position or motion, from the events fed to :meth:`apply` in log order (world frame).

    ``positions``: the initial ones (robot k at row k), replaced by each
    ``run_start``'s; ``seed``: the run's, to give rows in the served order.
    """

    def __init__(self, positions: Any, *, seed: int | None = None) -> None:
        pts = np.array(positions, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        self.n_robots = n
        self._seed = seed
        self._rng = None if seed is None else shuffle_rng(seed)
        self._start = pts
        self._stop = pts.copy()
        self._t0 = np.zeros(n)
        self._t1 = np.zeros(n)
        self._moving = np.zeros(n, dtype=np.bool_)

    @classmethod
    def from_run_start(cls, event: Event, *, served_order: bool = True) -> SnapshotReplay:
        """The replay of a run from its ``run_start`` event (its positions, and its config's seed
        when ``served_order``)."""
        config = event.get("config")
        seed = config.get("seed") if served_order and isinstance(config, dict) else None
        return cls(event["positions"], seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else None)

    @property
    def moving(self) -> NDArray[np.bool_]:
        return self._moving.copy()

    def positions_at(self, t_m: float) -> Array:
        """Every robot's position at model time ``t_m`` (robot k at row k)."""
        return positions_at(self._start, self._stop, self._t0, self._t1, self._moving, t_m)

    def apply(self, event: Event) -> Array | None:
        """Replay one event; for a ``look``, the snapshot it was served (``(n, 3)``), else None.

        Raises ValueError or TypeError (KeyError for a missing field) on an
        event whose fields are not what the world writes.
        """
        kind = event.get("kind")
        if kind == "look":
            return self._look(event)
        if kind == "run_start":
            self._reset(event["positions"])
        elif kind == "move_start":
            r = self._robot(event)
            self._start[r] = _point(event["from"])
            self._stop[r] = _point(event["stop_at"])
            t0 = _time(event, "tm")
            t_end = event.get("t_end_m")
            t1 = float(t_end) if t_end is not None else _time(event, "t_s") + float(event.get("duration_s", 0.0))
            self._t0[r] = t0
            self._t1[r] = t1
            self._moving[r] = True
        elif kind in ("move_end", "crash"):
            self._place(self._robot(event), event["pos"])
        return None

    def _look(self, event: Event) -> Array:
        r = self._robot(event)
        self._place(r, event["pos"])  # a no-op on a whole log: the looker is static there
        order = None if self._rng is None else self._rng.permutation(self.n_robots)  # in step with the world
        logged = event.get("snapshot")
        if logged is not None:  # an old log: the snapshot as served
            snapshot: Array = np.asarray(logged, dtype=np.float64).reshape(-1, 3)
            return snapshot
        here = self.positions_at(_time(event, "tm"))
        return here if order is None else here[order]

    def _reset(self, positions: Any) -> None:
        pts = np.array(positions, dtype=np.float64).reshape(-1, 3)
        if pts.shape != (self.n_robots, 3):
            raise ValueError(f"run_start holds {len(pts)} positions, the replay {self.n_robots}")
        self._start = pts
        self._stop = pts.copy()
        self._moving[:] = False

    def _place(self, r: int, point: Any) -> None:
        p = _point(point)
        self._start[r] = p
        self._stop[r] = p
        self._moving[r] = False

    def _robot(self, event: Event) -> int:
        r = event["robot_id"]
        if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r < self.n_robots:
            raise ValueError(f"{event.get('kind')} event names no robot of this run: {r!r}")
        return r


def _point(value: Any) -> Array:
    p = np.array(value, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"not a finite point: {value!r}")
    return p


def _time(event: Event, name: str) -> float:
    """Model time ``name`` of ``event``, else its ``t_s`` (a log without model times: right to rounding)."""
    value = event.get(name)
    t = float(event["t_s"] if value is None else value)
    if not math.isfinite(t):
        raise ValueError(f"{event.get('kind')} event time is not finite: {t!r}")
    return t


def looks_with_snapshots(events: Iterable[Event]) -> Iterator[tuple[Event, Array]]:
    """``(look event, snapshot)`` of every ``look`` of ``events`` (an iterable of a whole log, in order)."""
    replay: SnapshotReplay | None = None
    for e in events:
        if replay is None and e.get("kind") == "run_start":
            replay = SnapshotReplay.from_run_start(e)
            continue
        if replay is None:
            continue
        snapshot = replay.apply(e)
        if snapshot is not None:
            yield e, snapshot
