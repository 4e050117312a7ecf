"""The world's rules as a pure model: ground truth, motion, delta truncation, contact, crashes, gathering.

One implementation serves both engines: the zenoh world process (wall time, a
lock around the model) and the seeded sim engine (simulated time). Nothing
here reads a clock, does I/O or knows about Zenoh: every action takes the
time ``t_s`` (seconds since the run started) and every change is returned as
data (:class:`MoveStart`, :class:`MoveEnd`, :class:`Crash`, :class:`Gathered`)
for the caller to log and publish. All points are in the world frame.

Time only goes forward. Before any action at ``t_s`` the caller must have
called :meth:`WorldModel.complete_due` with ``t_s`` (or later), so that moves
and planned crashes due before ``t_s`` have happened in their order; actions
check this and raise :class:`RuntimeError` otherwise.

Randomness (truncation draws, snapshot shuffles) comes from generators seeded
from the run's seed on streams no robot uses (robot k uses ``[seed, k]``).
See ``docs/world.md`` for the rules in prose.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gather3d.config import TRUNCATIONS, CrashSpec, RunConfig
from gather3d.errors import ProtocolError
from gather3d.geometry import snapshot_scale
from gather3d.motion import TRUNCATION_STREAM, WORLD_STREAM_TAG, shuffle_rng
from gather3d.motion import positions_at as _positions_at
from gather3d.tolerance import REL_TOL
from world import rules

Array = NDArray[np.float64]
Point = tuple[float, float, float]

MAX_MOVE_SCALES = 10.0 / REL_TOL
"""A Move longer than this many times the initial configuration's scale (1e10) is refused (``too_far``).
The paper's circle through three nearly collinear top robots is about 1/(2h) times the swarm
(docs/algorithm.md, "Found by the adversarial search"), but h below the rule's tolerance REL_TOL
makes them collinear: no destination of the rule lies farther than ~1/(2 REL_TOL) scales, while a
"teleport" of 1e12 would leave the robot moving for ever."""
_STALE = object()
MAX_MSG_ID = 2**53
"""Message ids are ints in [0, MAX_MSG_ID] (exact in a JSON reader's double as well as in int64)."""


class Refused(ProtocolError):
    """A request the rules do not allow; ``code`` is the error code of the reply
    (``unknown_robot``, ``crashed``, ``moving``, ``stale_look``)."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


@dataclass(slots=True, kw_only=True)
class Look:
    """What robot ``robot_id`` sees at ``t_s``: every robot's position, shuffled.

    ``snapshot_in_world`` has one row per robot (crashed ones included, moving
    ones where they are) in an order drawn afresh for every Look, so row order
    leaks no identity; ``pos_in_world`` is the asker's own position (one of the rows).
    """

    robot_id: int
    msg_id: int
    t_s: float
    pos_in_world: Point
    snapshot_in_world: Array

    @property
    def points_rel(self) -> Array:
        """What the robot is served: the snapshot minus its own position (world axes; itself exactly 0)."""
        rel: Array = self.snapshot_in_world - np.asarray(self.pos_in_world)
        return rel


@dataclass(slots=True, kw_only=True)
class MoveStart:
    """A move request accepted at ``t_s``; it ends at ``t_end_s`` at ``stop_at`` unless the robot crashes.

    ``to`` is the requested destination, ``stop_at`` where the truncation policy
    stops it; a null move has ``to == stop_at == from_`` and ``t_end_s == t_s``.
    """

    robot_id: int
    msg_id: int
    t_s: float
    from_: Point
    to: Point
    stop_at: Point
    requested_distance: float
    actual_distance: float
    truncated: bool
    null_move: bool
    t_end_s: float


@dataclass(slots=True, kw_only=True)
class MoveEnd:
    """Robot ``robot_id``'s move ``msg_id`` ended at ``t_s`` at ``pos`` after ``distance``.

    ``snapped`` is True when the stop point was within the contact tolerance of a
    static robot and ``pos`` was set exactly onto that robot's position.
    """

    robot_id: int
    msg_id: int
    t_s: float
    pos: Point
    distance: float
    snapped: bool
    null_move: bool


@dataclass(slots=True, kw_only=True)
class Crash:
    """Robot ``robot_id`` crashed at ``t_s`` at ``pos`` (``cause`` ``plan`` or ``killed``).

    ``move_msg_id`` is the move it was making (``mid_move``), else None.
    """

    robot_id: int
    t_s: float
    pos: Point
    cause: Literal["plan", "killed"]
    mid_move: bool
    move_msg_id: int | None


@dataclass(slots=True, kw_only=True)
class Gathered:
    """The gathering judgement became true at ``t_s`` with every live robot at ``point``."""

    t_s: float
    point: Point


Outcome = MoveEnd | Crash | Gathered


def crashed_refusal(robot_id: int) -> Refused:
    """What a crashed robot's Look or Move is refused with (the sim's compiled pass logs the same)."""
    return Refused("crashed", f"robot {robot_id} has crashed")


def _check_msg_id(value: int, *, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= MAX_MSG_ID:
        raise Refused("bad_message", f"{name} must be an int in [0, {MAX_MSG_ID}], got {value!r}")


def _three_finite(values: Any) -> Point:
    """``values`` as 3 finite floats; ValueError otherwise."""
    try:
        x, y, z = values
        p = (float(x), float(y), float(z))
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"displacement must be 3 finite numbers, got {values!r}"[:200]) from None
    if not math.isfinite(p[0] + p[1] + p[2]) and not all(math.isfinite(v) for v in p):
        raise ValueError(f"displacement must be 3 finite numbers, got {values!r}"[:200])
    return p


def _pt(a: Array) -> Point:
    return float(a[0]), float(a[1]), float(a[2])


def contact_tolerance(initial_positions: Array) -> float:
    """The world's contact tolerance: ``REL_TOL`` times the initial configuration's scale.

    The scale is :func:`gather3d.geometry.snapshot_scale` of the initial positions
    (between their diameter and twice it), the measure the robots' own
    tolerances use, so contact and the robots' "same point" agree in order of size.
    """
    return REL_TOL * snapshot_scale(np.asarray(initial_positions, dtype=np.float64))


@dataclass(slots=True, kw_only=True)
class _OpenLook:
    msg_id: int
    epoch: int
    pos_in_world: Point


@dataclass(frozen=True, kw_only=True)
class _PlannedCrash:
    robot_id: int
    at_s: float
    after_gathering: bool


class WorldModel:
    """Ground truth of one run: positions, motions, crashes, cycles and the gathering judgement.

    Robot k starts at ``initial_positions[k]``, static, alive, not joined. A
    move travels, at ``speed`` world units per second along the straight line
    to its destination, as far as the truncation policy lets it (see
    :meth:`begin_move`). ``contact_tol`` is :func:`contact_tolerance` of the
    initial positions.
    """

    def __init__(
        self,
        initial_positions: Array,
        *,
        delta: float,
        truncation: str,
        speed: float,
        seed: int,
        crashes: tuple[CrashSpec, ...] = (),
    ) -> None:
        pos = np.array(initial_positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0 or not np.all(np.isfinite(pos)):
            raise ValueError(f"initial positions must be a finite (n, 3) array with n >= 1, got shape {pos.shape}")
        if truncation not in TRUNCATIONS:
            raise ValueError(f"truncation must be one of {', '.join(TRUNCATIONS)}, got {truncation!r}")
        if not (math.isfinite(delta) and delta > 0.0) or not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"delta and speed must be finite and > 0, got {delta!r}, {speed!r}")
        n = len(pos)
        self.n_robots = n
        self.delta = float(delta)
        self.truncation = truncation
        self._truncation_code = rules.TRUNCATION_CODES[truncation]
        self.speed = float(speed)
        self.contact_tol = contact_tolerance(pos)
        scale = snapshot_scale(pos)
        self.max_move = MAX_MOVE_SCALES * scale if scale > 0.0 else math.inf
        self._trunc_rng = np.random.default_rng([seed, WORLD_STREAM_TAG, TRUNCATION_STREAM])
        self._shuffle_rng = shuffle_rng(seed)
        self.initial_positions = pos.copy()
        self.initial_positions.setflags(write=False)
        # Static position, or the start of the current move.
        self._pos = pos
        self._stop = pos.copy()
        self._t0 = np.zeros(n)
        self._t1 = np.zeros(n)
        self._moving = np.zeros(n, dtype=bool)
        self._move_msg = np.full(n, -1, dtype=np.int64)
        self._move_null = np.zeros(n, dtype=bool)
        self._move_look_epoch = np.full(n, -1, dtype=np.int64)
        self._alive = np.ones(n, dtype=bool)
        self.live_count = n
        """Robots not crashed (kept as a count: the sim asks it at every step)."""
        self._joined = np.zeros(n, dtype=bool)
        self._cycles = np.zeros(n, dtype=np.int64)
        self._truncated_moves = 0
        self.next_move_length: float | None = None
        """Set by a scripted adversary (the sim engine's ``script`` scheduler): how far the next move that
        starts travels instead of what the truncation policy says (at least ``delta``, at most the whole
        move: checked by the caller); the move consumes it."""
        # Epoch: bumped whenever any robot's position changes; a Look records the
        # epoch it saw, so "the Look came after the configuration arose" is
        # "the Look's epoch is the current epoch" (no ties between equal times).
        self._epoch = 0
        # robot_id -> its latest Look not yet answered by a Move: a Move must name it (one Move per Look).
        self._open_look: dict[int, _OpenLook] = {}
        self._null_epoch = np.full(n, -1, dtype=np.int64)  # epoch of the Look of the last null cycle
        self._now = -math.inf
        self._started = False
        self._plan = [
            _PlannedCrash(robot_id=c.robot_id, at_s=c.at_s, after_gathering=c.after_gathering) for c in crashes
        ]
        for c in self._plan:
            if not 0 <= c.robot_id < n:
                raise ValueError(f"crash plan names robot {c.robot_id}, there are {n}")
        self._armed: list[tuple[float, int]] = []  # (due t_s, robot_id), kept sorted
        # (end t_s, robot_id) of every move started, a heap: the next end without a pass over n robots.
        # An entry whose robot is no longer in that move (it crashed in it) is dropped when it surfaces.
        self._ends: list[tuple[float, int]] = []
        self._due_cache: float | object | None = _STALE
        self._gathered_points: list[Point] = []
        self._first_gathered_t: float | None = None

    @classmethod
    def from_config(cls, config: RunConfig) -> WorldModel:
        """The model of a run: positions, delta, truncation, speed, crash plan and seed from ``config``."""
        return cls(
            np.array(config.positions, dtype=np.float64),
            delta=config.delta,
            truncation=config.truncation,
            speed=config.speed,
            seed=config.seed,
            crashes=config.crashes,
        )

    # ----------------------------------------------------------------- queries

    @property
    def now_s(self) -> float:
        """The latest time the model has been brought to (``-inf`` before any)."""
        return self._now

    @property
    def started(self) -> bool:
        return self._started

    @property
    def alive(self) -> NDArray[np.bool_]:
        return self._alive.copy()

    @property
    def moving(self) -> NDArray[np.bool_]:
        return self._moving.copy()

    @property
    def joined(self) -> NDArray[np.bool_]:
        return self._joined.copy()

    @property
    def cycles(self) -> NDArray[np.int64]:
        """Completed cycles per robot (a cycle completes when its move ends, null moves at once)."""
        return self._cycles.copy()

    @property
    def truncated_moves(self) -> int:
        return self._truncated_moves

    @property
    def pending_crashes(self) -> int:
        """Planned crashes not yet happened (armed or waiting for the start or for gathering)."""
        return len(self._plan) + len(self._armed)

    @property
    def gathered_points(self) -> list[Point]:
        """Every point at which the swarm was judged gathered, in order."""
        return list(self._gathered_points)

    def positions_at(self, t_s: float) -> Array:
        """Every robot's position at ``t_s`` (shape ``(n, 3)``), moving robots interpolated.

        A moving robot is on the segment from its start to its stop point, at
        ``speed * (t_s - start)`` from the start (its stop point from its end time on).
        """
        return _positions_at(self._pos, self._stop, self._t0, self._t1, self._moving, t_s)

    def next_due_s(self) -> float | None:
        """The time of the next move end or armed crash, or None when nothing is due.

        Cached: asked a dozen times a cycle, it changes only when a move starts
        or ends, a robot crashes or a crash is armed (each clears the cache).
        """
        if self._due_cache is _STALE:
            due = math.inf
            ends, moving, t1 = self._ends, self._moving, self._t1
            while ends and not (moving[ends[0][1]] and t1[ends[0][1]] == ends[0][0]):
                heapq.heappop(ends)
            if ends:
                due = ends[0][0]
            if self._armed:
                due = min(due, self._armed[0][0])
            self._due_cache = None if due == math.inf else due
        return self._due_cache  # type: ignore[return-value]

    def gathering_point(self) -> Point | None:
        """The gathering judgement on ground truth, or None when it does not hold.

        Gathered: at least one robot is alive; every live robot is within the
        contact tolerance of the first live robot's position (returned); none
        is moving; and every live robot's last completed cycle was a null move
        decided from a Look of the current configuration (made after the last
        change of any robot's position).
        """
        first = rules.gathered_at(self._pos, self._alive, self._moving, self._null_epoch, self._epoch, self.contact_tol)
        return None if first < 0 else _pt(self._pos[first])

    # ----------------------------------------------------------------- actions

    def join(self, robot_id: int) -> bool:
        """Mark ``robot_id`` as joined (its process is up); True the first time."""
        self._check_id(robot_id)
        if self._joined[robot_id]:
            return False
        self._joined[robot_id] = True
        return True

    def start(self, *, t_s: float) -> None:
        """The run starts at ``t_s``: crashes planned at times are armed at ``t_s + at_s``."""
        if self._started:
            raise RuntimeError("the run has already started")
        self._advance_clock(t_s)
        self._started = True
        for c in [c for c in self._plan if not c.after_gathering]:
            self._arm(t_s + c.at_s, c.robot_id)
            self._plan.remove(c)

    def look(self, robot_id: int, *, msg_id: int, t_s: float) -> Look:
        """Robot ``robot_id``'s Look at ``t_s``: every position, shuffled.

        Refused (:class:`Refused`, nothing changed) for an unknown or crashed robot,
        a robot that is moving (``moving``: a cycle's Look comes after its Move's
        end) and a message id outside [0, MAX_MSG_ID]. The Look replaces the
        robot's previous one: only the latest Look may be answered by a Move.
        """
        self._check_live(robot_id)
        _check_msg_id(msg_id, name="msg_id")
        if self._moving[robot_id]:
            raise Refused("moving", f"robot {robot_id} is moving (move {int(self._move_msg[robot_id])}): no Look")
        self._check_advanced(t_s)
        positions = self.positions_at(t_s)
        order = self._shuffle_rng.permutation(self.n_robots)
        pos = _pt(positions[robot_id])
        # A Look during someone's move sees a configuration that the move's end replaces (a new epoch).
        self._open_look[robot_id] = _OpenLook(msg_id=msg_id, epoch=self._epoch, pos_in_world=pos)
        return Look(
            robot_id=robot_id,
            msg_id=msg_id,
            t_s=t_s,
            pos_in_world=pos,
            snapshot_in_world=positions[order],
        )

    def begin_move(
        self, robot_id: int, displacement: tuple[float, float, float], *, msg_id: int, t_s: float, look_msg_id: int
    ) -> MoveStart:
        """Start robot ``robot_id``'s move by ``displacement`` (world axes) at ``t_s``, answering its Look.

        ``look_msg_id`` must name the robot's latest Look, not yet answered by a
        Move (``stale_look`` otherwise: a replay, a second Move for one Look, or a
        Move computed from an older snapshot). The requested destination is the
        robot's position at that Look plus ``displacement`` (the robot cannot
        have moved since: no Look while moving, one Move per Look). A move no
        longer than ``delta`` goes all the way; a longer one stops, along the
        same line, after ``delta`` (``min``), after a distance drawn uniformly in
        [delta, full] (``random``) or at the end (``rigid``). An exactly zero
        displacement is a null move: it ends at ``t_s`` (the caller's next
        :meth:`complete_due` reports its end).

        Every check comes before any change: a refusal (:class:`Refused` for an
        unknown, crashed or moving robot, a stale Look or a bad message id;
        ``too_far`` for one longer than :attr:`max_move`; ValueError for a
        displacement that is not 3 finite numbers) leaves the model exactly as
        it was.
        """
        self._check_live(robot_id)
        _check_msg_id(msg_id, name="msg_id")
        _check_msg_id(look_msg_id, name="look_msg_id")
        if self._moving[robot_id]:
            raise Refused("moving", f"robot {robot_id} is still moving (move {int(self._move_msg[robot_id])})")
        self._check_advanced(t_s)
        # Plain floats for one 3-vector: the same IEEE operations numpy would do, element by element,
        # at a fraction of the cost (this runs once per robot cycle).
        dx, dy, dz = _three_finite(displacement)
        look = self._open_look.get(robot_id)
        if look is None or look.msg_id != look_msg_id:
            latest = "none open" if look is None else f"the open one is {look.msg_id}"
            raise Refused("stale_look", f"move {msg_id} names Look {look_msg_id}; {latest}")
        sx, sy, sz = start = look.pos_in_world
        full = rules.move_length(dx, dy, dz)
        null_move = dx == 0.0 and dy == 0.0 and dz == 0.0
        to = (sx + dx, sy + dy, sz + dz)
        if not (math.isfinite(full) and all(math.isfinite(v) for v in to)):
            raise ValueError(f"displacement {displacement!r} from {look.pos_in_world!r} leaves finite space")
        if full > self.max_move:
            raise Refused("too_far", f"a move of {full:.6g} (limit {self.max_move:.6g}: 1e10 x the swarm's scale)")
        # Checks done: from here on nothing raises, every change is committed.
        actual = self._truncated_length(full)
        truncated = actual < full
        stop = rules.stop_point(sx, sy, sz, dx, dy, dz, full, actual, null_move)
        duration = actual / self.speed
        move = MoveStart(
            robot_id=robot_id,
            msg_id=msg_id,
            t_s=t_s,
            from_=start,
            to=to,
            stop_at=stop,
            requested_distance=full,
            actual_distance=actual,
            truncated=truncated,
            null_move=null_move,
            t_end_s=t_s + duration,
        )
        self._commit_move(move, epoch=look.epoch)
        return move

    def apply_move(self, move: MoveStart, *, look_msg_id: int) -> None:
        """Start a move as the event log recorded it (a world rebuilding its state from its log,
        :mod:`world.resume`): the same changes as the :meth:`begin_move` that logged it, the same
        truncation draw consumed, so the generators continue where they were.

        ValueError, nothing changed, when the log disagrees with the model: the robot cannot
        move then (crashed, moving, the Look named not open, ``from`` not where it looked), or the
        truncation policy gives another distance than the logged one (the move was not this
        model's: another configuration, or a scripted adversary's length).
        """
        r = move.robot_id
        self._check_id(r)
        look = self._open_look.get(r)
        if not self._alive[r] or self._moving[r] or look is None or look.msg_id != look_msg_id:
            raise ValueError(f"the log's move {move.msg_id} of robot {r} answers no open Look {look_msg_id}")
        if look.pos_in_world != move.from_:
            raise ValueError(f"the log's move {move.msg_id} of robot {r} starts where the robot was not")
        self._check_advanced(move.t_s)
        trunc_state = self._trunc_rng.bit_generator.state
        actual = self._truncated_length(move.requested_distance)
        if actual != move.actual_distance or move.t_end_s != move.t_s + actual / self.speed:
            self._trunc_rng.bit_generator.state = trunc_state
            raise ValueError(
                f"the log's move {move.msg_id} of robot {r} travels {move.actual_distance!r}, "
                f"the model's truncation says {actual!r}"
            )
        self._commit_move(move, epoch=look.epoch)

    def _commit_move(self, move: MoveStart, *, epoch: int) -> None:
        """Every change a move's start makes (``epoch``: that of the Look it answers)."""
        r = move.robot_id
        del self._open_look[r]
        self._stop[r] = move.stop_at
        self._t0[r] = move.t_s
        self._t1[r] = move.t_end_s
        self._moving[r] = True
        heapq.heappush(self._ends, (move.t_end_s, r))
        self._due_cache = _STALE
        self._move_msg[r] = move.msg_id
        self._move_null[r] = move.null_move
        self._move_look_epoch[r] = epoch
        if move.stop_at != move.from_:
            self._epoch += 1
        if move.truncated:
            self._truncated_moves += 1

    def complete_due(self, t_s: float) -> list[Outcome]:
        """Bring the model to ``t_s``: every move end and armed crash due by then, in time order.

        Each happens at its own due time (not at ``t_s``); move ends before
        crashes at the same instant, robots by id. After each change the
        gathering judgement is made, and a :class:`Gathered` is returned the
        first time it holds at a point (which also arms the crashes planned
        after gathering).
        """
        if t_s < self._now:
            raise ValueError(f"time went backwards: {t_s!r} < {self._now!r}")
        out: list[Outcome] = []
        while True:
            due = self.next_due_s()
            if due is None or due > t_s:
                break
            self._now = max(self._now, due)
            ends = self._ends
            if ends and ends[0][0] == due:  # the heap's top is a move in flight (next_due_s dropped the rest)
                ending = []
                while ends and ends[0][0] == due:
                    _, k = heapq.heappop(ends)
                    if self._moving[k] and self._t1[k] == due:
                        ending.append(k)
                ending.sort()  # moves ending at one instant end by robot id
                for k in ending:
                    out.append(self._end_move(k, t_s=due))
                    out.extend(self._judge(due, ended=k))
                continue
            _, robot_id = self._armed.pop(0)
            self._due_cache = _STALE
            if self._alive[robot_id]:
                out.append(self._crash(robot_id, t_s=due, cause="plan"))
                out.extend(self._judge(due))
        self._now = t_s
        return out

    def crash(self, robot_id: int, *, t_s: float, cause: Literal["plan", "killed"] = "killed") -> list[Outcome]:
        """Crash robot ``robot_id`` at ``t_s`` where it is (mid-move: on its segment), forever.

        Returns the :class:`Crash` (and a :class:`Gathered` if the crash makes the
        judgement hold), or nothing if the robot had already crashed.
        """
        self._check_id(robot_id)
        self._check_advanced(t_s)
        if not self._alive[robot_id]:
            return []
        return [self._crash(robot_id, t_s=t_s, cause=cause), *self._judge(t_s)]

    # ----------------------------------------------------------------- internals

    def _truncated_length(self, full: float) -> float:
        scripted, self.next_move_length = self.next_move_length, None
        if scripted is not None:
            return min(full, scripted)
        return rules.truncated_length(full, self.delta, self._truncation_code, self._trunc_rng)

    def _end_move(self, robot_id: int, *, t_s: float) -> MoveEnd:
        pos = self._pos
        # The robot's start and stop as plain floats: a cycle's scalar work without numpy scalars.
        start = pos[robot_id].tolist()
        stop_row = self._stop[robot_id]
        null_move = bool(self._move_null[robot_id])
        snapped = False
        if not null_move and self.n_robots > 1:
            # The nearest static robot (the moving ones, itself included, ruled out), if it is in contact.
            x, y, z = stop_row.tolist()
            best = rules.snap_index(pos, x, y, z, self._moving, self.contact_tol)
            if best >= 0:
                stop_row = pos[best]
                snapped = True
        stop = stop_row.tolist()
        pos[robot_id] = stop
        self._stop[robot_id] = stop
        self._moving[robot_id] = False
        self._due_cache = _STALE
        self._cycles[robot_id] += 1
        self._null_epoch[robot_id] = self._move_look_epoch[robot_id] if null_move else -1
        if stop != start:  # element by element, as floats compare
            self._epoch += 1
        msg_id = int(self._move_msg[robot_id])
        self._move_msg[robot_id] = -1
        return MoveEnd(
            robot_id=robot_id,
            msg_id=msg_id,
            t_s=t_s,
            pos=(stop[0], stop[1], stop[2]),
            distance=rules.move_length(stop[0] - start[0], stop[1] - start[1], stop[2] - start[2]),
            snapped=snapped,
            null_move=null_move,
        )

    def _crash(self, robot_id: int, *, t_s: float, cause: Literal["plan", "killed"]) -> Crash:
        mid_move = bool(self._moving[robot_id])
        move_msg_id: int | None = None
        if mid_move:
            move_msg_id = int(self._move_msg[robot_id])
            here = self.positions_at(t_s)[robot_id]
            if not np.array_equal(here, self._pos[robot_id]):
                self._epoch += 1
            self._pos[robot_id] = here
            self._stop[robot_id] = here
            self._moving[robot_id] = False
            self._due_cache = _STALE
            self._move_msg[robot_id] = -1
        self._alive[robot_id] = False
        self.live_count -= 1
        return Crash(
            robot_id=robot_id,
            t_s=t_s,
            pos=_pt(self._pos[robot_id]),
            cause=cause,
            mid_move=mid_move,
            move_msg_id=move_msg_id,
        )

    def _judge(self, t_s: float, *, ended: int | None = None) -> list[Gathered]:
        """The gathering judgement after a change (``ended``: the robot whose move just ended)."""
        if ended is not None and self._null_epoch[ended] != self._epoch:
            return []  # its last cycle was no null move of the current configuration: not gathered
        point = self.gathering_point()
        if point is None or point in self._gathered_points:
            return []
        self._gathered_points.append(point)
        if self._first_gathered_t is None:
            self._first_gathered_t = t_s
            for c in [c for c in self._plan if c.after_gathering]:
                self._arm(t_s + c.at_s, c.robot_id)
                self._plan.remove(c)
        return [Gathered(t_s=t_s, point=point)]

    def _arm(self, due_s: float, robot_id: int) -> None:
        self._armed.append((due_s, robot_id))
        self._armed.sort()
        self._due_cache = _STALE

    def _advance_clock(self, t_s: float) -> None:
        self._check_advanced(t_s)
        self._now = max(self._now, t_s)

    def _check_advanced(self, t_s: float) -> None:
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if t_s < self._now:
            raise ValueError(f"time went backwards: {t_s!r} < {self._now!r}")
        due = self.next_due_s()
        if due is not None and due <= t_s:
            raise RuntimeError(f"complete_due({t_s!r}) first: something was due at {due!r}")

    def _check_id(self, robot_id: int) -> None:
        if (
            isinstance(robot_id, bool)
            or not isinstance(robot_id, int | np.integer)
            or not 0 <= robot_id < self.n_robots
        ):
            raise Refused("unknown_robot", f"no robot {robot_id!r} (there are {self.n_robots})")

    def _check_live(self, robot_id: int) -> None:
        self._check_id(robot_id)
        if not self._alive[robot_id]:
            raise crashed_refusal(robot_id)
