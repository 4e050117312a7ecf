"""The world service without the transport: requests in, replies, events and publications out.

:class:`WorldCore` wraps a :class:`~world.model.WorldModel` with the wall
clock, the event log and a :class:`Sink` for what the world publishes. Every
entry point takes :attr:`WorldCore.lock`, brings the model to the current time
(move ends and planned crashes that fell due are logged and published first,
in their order), then acts. Two doors lead in: the typed requests
(:meth:`WorldCore.look`, :meth:`WorldCore.move`, :meth:`WorldCore.control`:
values in, a :class:`~world.model.Look`, :class:`~world.model.MoveStart` or a
:class:`~gather3d.messages.Refusal` out), which the sim engine calls
directly, and the byte protocol (``handle_look``, ``handle_move``,
``handle_control``: msgpack in, a ``respond(ok, payload)`` callback called
while the lock is held), which the zenoh world serves and which decodes,
calls the typed request, and encodes. Both count, log and answer refusals
the same way, so both engines write the same log. Events are only queued here, in the order they happen,
and written by the log's own thread (:mod:`world.logwriter`): Zenoh delivers
a reply when the queryable's callback returns, so a handler returns as soon
as it can. For the same reason a very short move's ``move_end`` (and a null
move's, published at once) may reach the robot before its ``move_ack``.
Publications are queued too, in order, and sent by their own thread
(:mod:`world.outbox`): no put waits on a congested link under the lock.

Times: the model runs on seconds since this core was built (never negative);
events and replies carry ``t_s`` = seconds since the ``start`` command. Events
that happen before the start (joins, rejections, a robot killed early) are
kept and written, with their negative ``t_s``, when the run starts or the
world stops, whichever comes first.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from gather3d import messages
from gather3d.config import RunConfig, crash_grace_s
from gather3d.errors import LogError, ProtocolError
from gather3d.eventlog import EVENTS_FILE
from gather3d.geometry import diameter, distinct_and_top
from gather3d.messages import Refusal
from world import events
from world.logwriter import AsyncEventLog
from world.model import MAX_MSG_ID, Crash, Gathered, Look, MoveEnd, MoveStart, Outcome, Refused, WorldModel
from world.outbox import Outbox

if TYPE_CHECKING:
    from world.resume import Rebuilt

log = logging.getLogger(__name__)
_T = TypeVar("_T")

MAX_WAIT_S = 0.5
"""The scheduler re-checks at least this often, so a stop is never waited on for long."""
STOP_REASONS = ("gathered", "time_limit", "stopped", "no_live_robot", "orchestrator_lost")
"""Why a run ended (``run_end.reason``): ``no_live_robot`` when every robot has crashed and no planned
crash is pending (nothing can happen any more: the run ends at once, not at its time limit);
``orchestrator_lost`` when the orchestrator that steered the run vanished (``gather3d run`` killed:
its token, or the world's parent, gone), robots leaving then being no crashes."""
MAX_REQUEST_BYTES = 4096
"""Looks, Moves and control commands are a few dozen bytes: anything larger is refused unread."""
MAX_CASE_CHARS = 64
"""A Move's ``case`` (the rule's case, logged) is a short name."""
MAX_REASON_CHARS = 240
"""A rejection's reason (in the reply and the ``rejected`` event) is cut to this many characters:
a refused 1 MB payload must not become a 1 MB log line."""
INTERNAL = "internal"
"""The error code of a request whose handling raised an unexpected exception (a bug): counted, never fatal."""

LOG_SNAPSHOTS_ENV = "GATHER3D_LOG_SNAPSHOTS"
"""Set to ``1``, a world also logs every Look's snapshot (see :attr:`WorldCore.log_snapshots`): how a test
makes the world processes of a real run write the old format, to compare it with the rebuilt snapshots."""

Respond = Callable[[bool, bytes], None]
"""``respond(ok, payload)``: send the reply (``ok`` False for an ``error`` reply)."""


class Sink(Protocol):
    """Where the world's publications go (a Zenoh implementation in :mod:`world.service`).

    Typed: a sink that publishes encodes. ``live`` False (the sim engine: nobody
    listens in-process) skips building the event publications at all.
    """

    live: bool

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        """Tell robot ``robot_id`` its move ``msg_id`` ended (``crashed``: it crashed in it); congestion BLOCK."""

    def control(self, command: str) -> None:
        """Tell the robots ``start`` or ``stop``; congestion BLOCK."""

    def event(self, event: dict[str, Any]) -> None:
        """Publish one event-log line as written (may be dropped)."""


def _lst(p: Any) -> list[float]:
    return [float(v) for v in p]


def _cut(text: str) -> str:
    if len(text) <= MAX_REASON_CHARS:
        return text
    return f"{text[: MAX_REASON_CHARS - 20]}... ({len(text)} chars)"


def _check_robot(robot_id: int | None, n_robots: int) -> int:
    """The asking robot: the id in the request's key (None: a key naming no robot)."""
    if robot_id is None or not 0 <= robot_id < n_robots:
        raise Refused("unknown_robot", f"the request's key names no robot of this run (there are {n_robots})")
    return robot_id


def _check_claimed(msg: messages.Message, robot_id: int | None, n_robots: int) -> None:
    """The payload's ``robot_id`` must repeat the key's."""
    asker = _check_robot(robot_id, n_robots)
    claimed = messages.field_int(msg, "robot_id", maximum=n_robots - 1)
    if claimed != asker:
        raise Refused("wrong_robot", f"robot_id {claimed} asked on robot {asker}'s key")


class WorldCore:
    """One run's world: the model, the clock, the event log in ``out_dir`` and the publications.

    ``log_in_thread`` False writes every event at once in the caller's thread
    (for the sim engine; see :mod:`world.logwriter`). ``wall_clock`` (the zenoh
    world's ``time.time``; None for the sim) is logged in ``run_start`` with the
    model time, so that a restarted world (:meth:`resume_from`) knows how long
    it was down. ``log_snapshots`` (default:
    the environment variable :data:`LOG_SNAPSHOTS_ENV` is ``1``) also logs each
    Look's snapshot, as the log did before readers rebuilt it.
    """

    def __init__(
        self,
        config: RunConfig,
        *,
        out_dir: Path,
        sink: Sink,
        clock: Callable[[], float],
        log_in_thread: bool = True,
        log_snapshots: bool | None = None,
        wall_clock: Callable[[], float] | None = None,
    ) -> None:
        self.config = config
        self.log_snapshots = os.environ.get(LOG_SNAPSHOTS_ENV) == "1" if log_snapshots is None else log_snapshots
        """Also log each Look's snapshot as served (the old format), for tests of the rebuilt ones."""
        self.model = WorldModel.from_config(config)
        self.lock = threading.Lock()
        self.wake = threading.Condition(self.lock)
        """Notified when something new may fall due (a move began, the run started) or the world stops."""
        self._asleep_until = math.inf
        """Model time up to which the scheduler sleeps (set by :meth:`tick`; until its first, every Move
        wakes it): a Move whose end is due no earlier needs no wake-up (a null move, ended at once, adds
        none: one thread switch less a cycle)."""
        self.rejected = 0
        """Refused requests (every ``error`` reply; each is also a ``rejected`` event)."""
        self.internal_errors = 0
        """Requests whose handling raised an unexpected exception (code ``internal``; also in ``rejected``)."""
        self.closed = False
        self.stop_requested = threading.Event()
        """Set once ``run_end`` is written (a ``stop`` command, or :meth:`shutdown`)."""
        self._clock = clock
        self._wall_clock = wall_clock
        self._origin = clock()
        self._start_t: float | None = None
        self._early: list[tuple[float, str, dict[str, Any]]] = []
        self._stopping = False  # a stop was announced: robot tokens vanishing are not crashes
        self._grace_s = crash_grace_s(config.unreachable_s)
        self._vanished_at: dict[int, float] = {}
        """Robot id -> model time its token vanished (not back yet). A live one among them crashes when
        :attr:`_grace_s` has passed since; a crashed one coming back is logged as trying (``rejoin``)."""
        self._outbox = Outbox(sink, n_robots=self.model.n_robots, threaded=log_in_thread)
        self._sink: Sink = self._outbox  # publications leave the lock (world/outbox.py)
        self._log = AsyncEventLog(
            out_dir / EVENTS_FILE, publish=sink.event if sink.live else None, threaded=log_in_thread
        )

    # ------------------------------------------------------------ entry points

    def look(self, robot_id: int | None, msg_id: int) -> Look | Refusal:
        """Robot ``robot_id``'s Look (None: a key naming no robot): every position, logged as ``look``.

        A refusal is counted, logged as ``rejected`` and changes nothing.
        """
        with self.lock:
            return self._guard(lambda: self._look(robot_id, msg_id), robot_id, request="look")

    def move(
        self,
        robot_id: int | None,
        *,
        msg_id: int,
        look_msg_id: int,
        displacement: tuple[float, float, float],
        case: str,
    ) -> MoveStart | Refusal:
        """Robot ``robot_id``'s Move answering its Look ``look_msg_id``: logged as ``decision`` and ``move_start``.

        ``displacement`` is in world axes from the robot's position at that Look;
        a null move ends at once (its ``move_end`` is published before this
        returns). Refusals as in :meth:`look`.
        """
        with self.lock:
            return self._guard(
                lambda: self._move(robot_id, msg_id, look_msg_id, displacement, case), robot_id, request="move"
            )

    def handle_look(self, robot_id: int | None, payload: bytes, respond: Respond) -> None:
        """A ``look`` query on robot ``robot_id``'s key: replies ``snapshot`` (positions relative to the asker).

        Anything malformed or not allowed gets an ``error`` reply and a
        ``rejected`` event, and changes nothing.
        """
        with self.lock:

            def look() -> Look | Refusal:
                msg = messages.decode(payload, expect="look", max_bytes=MAX_REQUEST_BYTES)
                _check_claimed(msg, robot_id, self.model.n_robots)
                return self._look(robot_id, messages.field_int(msg, "msg_id", maximum=MAX_MSG_ID))

            got = self._guard(look, robot_id, request="look")
            if isinstance(got, Refusal):
                respond(False, messages.error(got.code, got.reason))
            else:
                t_s = self._t(got.t_s)
                points = messages.pack_points(got.points_rel)
                respond(True, messages.encode("snapshot", msg_id=got.msg_id, t_s=t_s, points_rel=points))

    def handle_move(self, robot_id: int | None, payload: bytes, respond: Respond) -> None:
        """A ``move`` query on robot ``robot_id``'s key: replies ``move_ack`` (see docs/protocol.md).

        Refusals as in :meth:`handle_look`.
        """
        with self.lock:

            def move() -> MoveStart | Refusal:
                msg = messages.decode(payload, expect="move", max_bytes=MAX_REQUEST_BYTES)
                _check_claimed(msg, robot_id, self.model.n_robots)
                return self._move(
                    robot_id,
                    messages.field_int(msg, "msg_id", maximum=MAX_MSG_ID),
                    messages.field_int(msg, "look_msg_id", maximum=MAX_MSG_ID),
                    messages.field_point(msg, "displacement"),
                    messages.field_str(msg, "case"),  # its length: checked in _move, for both doors
                )

            got = self._guard(move, robot_id, request="move")
            if isinstance(got, Refusal):
                respond(False, messages.error(got.code, got.reason))
                return
            ack = messages.encode(
                "move_ack",
                msg_id=got.msg_id,
                accepted=True,
                null_move=got.null_move,
                truncated=got.truncated,
                duration_s=got.t_end_s - got.t_s,
            )
            respond(True, ack)

    def control(self, command: str, *, reason: str = "stopped") -> dict[str, Any] | Refusal:
        """A control command (``start``, ``status``, ``stop`` with ``reason``): its reply's fields, or a refusal."""
        with self.lock:
            return self._guard(lambda: self._control(command, reason), None, request="control")

    def handle_control(self, payload: bytes, respond: Respond) -> None:
        """A ``control`` query: ``start``, ``status`` or ``stop`` (which sets :attr:`stop_requested`)."""
        with self.lock:

            def control() -> dict[str, Any] | Refusal:
                msg = messages.decode(payload, expect="control", max_bytes=MAX_REQUEST_BYTES)
                command = messages.field_str(msg, "command", max_chars=MAX_CASE_CHARS)
                reason = msg.get("reason", "stopped")
                return self._control(command, reason)

            got = self._guard(control, None, request="control")
            if isinstance(got, Refusal):
                respond(False, messages.error(got.code, got.reason))
            else:
                respond(True, messages.encode("control", **got))

    def on_robot_token(self, robot_id: int | None, *, present: bool) -> None:
        """A robot's liveliness token appeared or vanished.

        The first appearance is a ``join``. A live robot whose token vanishes
        (unless the run is stopping) is unreachable: if its token is not back
        within the crash grace (``unreachable_s`` less the robots' lease, see
        :func:`gather3d.config.crash_grace_s`) it crashes then, cause
        ``killed``; if it is back in time it simply goes on. A token coming
        back is logged as ``rejoin`` with how long it was away and whether the
        robot had been declared crashed meanwhile (it stays crashed: its
        requests are refused ``crashed``).
        """
        with self.lock:
            if self.closed:
                return
            now = self._now()
            if robot_id is None or not 0 <= robot_id < self.model.n_robots:
                self.rejected += 1
                reason = "liveliness token on a key naming no robot of this run"
                line = events.rejected(robot_id=None, code="unknown_robot", reason=reason, request="alive")
                self._emit(now, line)
                return
            if present:
                if self.model.join(robot_id):
                    self._emit(now, ("join", {"robot_id": robot_id}))
                elif robot_id in self._vanished_at:
                    away_s = now - self._vanished_at.pop(robot_id)
                    crashed = not self.model.alive[robot_id]
                    self._emit(now, events.rejoin(robot_id=robot_id, away_s=away_s, crashed=crashed))
                    log.info("robot %d is back after %.3f s%s", robot_id, away_s, " (crashed)" if crashed else "")
            elif not self._stopping and robot_id not in self._vanished_at:
                self._vanished_at[robot_id] = now
                self.wake.notify_all()  # the scheduler wakes when the grace runs out

    def crash_now(self, robot_id: int) -> None:
        """Robot ``robot_id`` crashes now where it is (cause ``killed``; mid-move: on its segment), with no
        grace: the sim engine's crash (its adversary's), and a restarted world's for a robot that died
        while no world was up (the restart's own wait was its grace)."""
        with self.lock:
            if self.closed:
                return
            now = self._now()
            self._vanished_at.pop(robot_id, None)
            self._apply(self.model.crash(robot_id, t_s=now, cause="killed"))

    def on_orchestrator_token(self, *, present: bool) -> None:
        """The orchestrator's liveliness token (``gather3d run``'s) vanished: the run has lost its steering
        (``kill -9`` of ``gather3d run``, which also hosted the router): it ends at once, reason
        ``orchestrator_lost``; robots leaving from then on, or unreachable then, are no crashes."""
        if present:
            return
        with self.lock:
            if not self.closed:
                log.warning("the orchestrator is gone: the run ends (orchestrator_lost)")
                self._end(self._now(), reason="orchestrator_lost")

    def tick(self) -> float:
        """Scheduler step (lock held by the caller): process what fell due.

        Returns how long the caller may wait on :attr:`wake` before the next step.
        """
        if self.closed:
            return MAX_WAIT_S
        now = self._now()
        wait = MAX_WAIT_S
        for due in (self.model.next_due_s(), self._next_unreachable()[0]):
            if due is not None:
                wait = min(wait, due - now)
        wait = max(wait, 0.0)
        self._asleep_until = now + wait
        return wait

    def resume_from(self, state: Rebuilt, *, torn_bytes: int) -> None:
        """Continue the run of a world that died, from ``state`` (:func:`world.resume.rebuild` of the
        log this core appends to): the model, its counters and clock taken over, what fell due while no
        world was up processed at its own times (logged, ``move_end`` published), then
        ``world_restarted`` logged. The run's clock kept running: model time now is the latest
        (model time, wall clock) pair of the log plus the wall-clock time since, never before the log's
        last event. Call it once, on a new core, before serving."""
        if self._wall_clock is None or state.anchor_wall_s is None:
            raise ValueError("a resumed world needs a wall clock, and a log that holds one")
        with self.lock:
            self.model = state.model
            self.rejected = state.rejected
            self.internal_errors = state.internal_errors
            self._start_t = state.start_m
            wall_now = self._wall_clock()
            now_m = max(state.last_m, state.anchor_m + (wall_now - state.anchor_wall_s))
            self._origin = self._clock() - now_m
            now = self._now()  # moves and planned crashes that fell due while no world was up
            line = events.world_restarted(
                restart=state.restarts + 1, down_s=now - state.last_m, torn_bytes=torn_bytes, tm=now, wall_s=wall_now
            )
            self._emit(now, line)
            self.wake.notify_all()
        log.warning("resumed the run from its log (restart %d, %.2f s after its last event; %d torn bytes cut)",
                    state.restarts + 1, now - state.last_m, torn_bytes)  # fmt: skip

    @property
    def event_log(self) -> AsyncEventLog:
        """The run's event log (the sim's compiled pass writes its records there, in its thread)."""
        return self._log

    @property
    def start_t(self) -> float | None:
        """Model time of the ``start`` command (None before it): event time is model time minus this."""
        return self._start_t

    @property
    def log_failure(self) -> str | None:
        """Why the event log stopped being whole (the first failed write), or None."""
        return self._log.failure

    def flush_log(self) -> None:
        """Wait until every event so far is written to the log (it is written by its own thread)."""
        self._log.flush()

    def flush_publications(self) -> None:
        """Wait until every publication so far is sent (they are sent by their own thread, in order)."""
        self._outbox.flush()

    @property
    def publications_dropped(self) -> int:
        """Publications dropped because their queue was full (a sender stalled on a congested link)."""
        return self._outbox.dropped

    def shutdown(self, *, reason: str = "stopped") -> None:
        """Write ``run_end`` (if not yet written), close the log and send what is left to publish
        (waiting a few seconds at most for a stalled link); safe to call twice."""
        with self.lock:
            if not self.closed:
                self._end(self._now(), reason=reason)
        self._outbox.close()

    # ------------------------------------------------------------ internals

    def _guard(self, act: Callable[[], _T | Refusal], robot_id: int | None, *, request: str) -> _T | Refusal:
        """``act()`` (lock held), with a refusal it raises, or an unexpected exception, answered as a Refusal."""
        try:
            return act()
        except LogError:
            raise  # the record has a hole (the sim writes in this thread): the run fails, loudly
        except ProtocolError as exc:
            return self._refuse(exc, robot_id, request=request)
        except Exception as exc:  # a bug: answered and counted, the world goes on
            return self._internal(exc, robot_id, request=request)

    def _look(self, robot_id: int | None, msg_id: int) -> Look:
        asker = _check_robot(robot_id, self.model.n_robots)
        now = self._now()
        self._check_open(now)
        seen = self.model.look(asker, msg_id=msg_id, t_s=now)
        self._emit(now, events.look(seen, with_snapshot=self.log_snapshots))
        return seen

    def _move(
        self,
        robot_id: int | None,
        msg_id: int,
        look_msg_id: int,
        displacement: tuple[float, float, float],
        case: str,
    ) -> MoveStart:
        asker = _check_robot(robot_id, self.model.n_robots)
        if not isinstance(case, str) or len(case) > MAX_CASE_CHARS:
            raise ProtocolError(f"case must be a string of at most {MAX_CASE_CHARS} characters")
        now = self._now()
        self._check_open(now)
        start = self.model.begin_move(asker, displacement, msg_id=msg_id, t_s=now, look_msg_id=look_msg_id)
        self._emit(now, events.decision(start, look_msg_id=look_msg_id, case=case))
        self._emit(now, events.move_start(start))
        self._apply(self.model.complete_due(now))  # a null move ends at once
        due = self.model.next_due_s()
        if due is not None and due < self._asleep_until:
            self.wake.notify_all()
        return start

    def _control(self, command: str, reason: Any) -> dict[str, Any]:
        now = self._now()
        if command == "status":
            return {"command": "status", **self._status(now)}
        if command == "start":
            self._start(now)
            return {"command": "start", "t_s": self._t(now)}
        if command == "stop":
            if not isinstance(reason, str) or reason not in STOP_REASONS:
                raise ProtocolError(f"stop reason must be one of {', '.join(STOP_REASONS)}, got {reason!r}"[:200])
            if self.closed:
                raise Refused("stopped", "the run has already ended")
            self._end(now, reason=reason)
            return {"command": "stop", "t_s": self._t(now), "reason": reason}
        raise ProtocolError(f"unknown control command {command!r}"[:200])

    def _now(self) -> float:
        """Model time now, with everything due by then done (lock held): move ends, planned crashes and
        robots unreachable for longer than the grace, each at its own time, in time order."""
        now = max(self._clock() - self._origin, self.model.now_s)
        if self.closed:
            return now
        while True:
            due, robot_id = self._next_unreachable()
            if due is None or due > now:
                break
            at = max(due, self.model.now_s)
            self._apply(self.model.complete_due(at))
            self._apply(self.model.crash(robot_id, t_s=at, cause="killed"))
        self._apply(self.model.complete_due(now))
        return now

    def _next_unreachable(self) -> tuple[float | None, int]:
        """When the next live, unreachable robot's grace runs out, and which robot (None: none pending)."""
        if not self._vanished_at:  # the usual case, on every request: nothing to copy
            return None, -1
        alive = self.model.alive
        pending = [(t + self._grace_s, k) for k, t in self._vanished_at.items() if alive[k]]
        if not pending:
            return None, -1
        due, robot_id = min(pending)
        return due, robot_id

    def _t(self, model_t: float) -> float:
        """Model time as event time: seconds since the start (relative to now before it)."""
        if self._start_t is None:
            return model_t - self.model.now_s
        return model_t - self._start_t

    def _check_open(self, now: float) -> None:
        if self.closed:
            raise Refused("stopped", "the run has ended")
        if self._start_t is None:
            raise Refused("not_started", "the run has not started yet")

    def _start(self, now: float) -> None:
        if self._start_t is not None:
            raise Refused("already_started", "the run has already started")
        self._start_t = now
        self.model.start(t_s=now)
        self._emit_early()
        wall_s = None if self._wall_clock is None else self._wall_clock()
        self._emit(now, events.run_start(self.config, self.model, tm=now, wall_s=wall_s))
        self._sink.control("start")
        self.wake.notify_all()

    def _end(self, now: float, *, reason: str) -> None:
        self._stopping = True  # robot tokens vanishing from now on are robots leaving, not crashes
        self._vanished_at.clear()  # nor are those still within their grace
        self._emit_early()
        line = events.run_end(
            self.model, reason=reason, t_s=now, rejected_count=self.rejected, internal_errors=self.internal_errors
        )
        self._emit(now, line)
        try:
            self._sink.control("stop")
        except Exception as exc:  # the session may be closing (SIGTERM): the robots also see the world's token go
            log.warning("could not tell the robots to stop: %s", exc)
        self.closed = True
        self._log.close()
        self.stop_requested.set()
        self.wake.notify_all()

    def _emit_early(self) -> None:
        early, self._early = self._early, []
        for model_t, kind, fields in early:
            self._log.put(kind, t_s=model_t - self.model.now_s, fields=fields)

    def _emit(self, model_t: float, line: tuple[str, events.Fields]) -> None:
        if self.closed:
            return
        kind, fields = line
        if self._start_t is None and kind != "run_end":
            self._early.append((model_t, kind, fields))
            return
        self._log.put(kind, t_s=self._t(model_t), fields=fields)

    def _apply(self, outcomes: list[Outcome]) -> None:
        for o in outcomes:
            self._emit(o.t_s, events.outcome(o))
            if isinstance(o, MoveEnd):
                self._sink.move_end(o.robot_id, o.msg_id, crashed=False)
            elif isinstance(o, Crash):
                log.info("robot %d crashed (%s) at t=%.3f", o.robot_id, o.cause, self._t(o.t_s))
                if o.move_msg_id is not None:
                    # Its move will never end: say so, so the robot's next Look learns it crashed.
                    self._sink.move_end(o.robot_id, o.move_msg_id, crashed=True)
            elif isinstance(o, Gathered):
                log.info("gathered at %s (t=%.3f)", o.point, self._t(o.t_s))

    def _refuse(self, exc: ProtocolError, robot_id: int | None, *, request: str) -> Refusal:
        """Count and log a refused request (it changed nothing); the refusal to answer with.

        ``robot_id`` is the id in the request's key (None for control, or a key
        naming no robot), never one read from the refused payload.
        """
        code = exc.code if isinstance(exc, Refused) else "bad_message"
        return self._reject(code, _cut(str(exc)), robot_id, request=request)

    def _internal(self, exc: Exception, robot_id: int | None, *, request: str) -> Refusal:
        self.internal_errors += 1
        if self.internal_errors <= 3:  # the first few with their traceback; the count says the rest
            log.error("internal error serving %s (robot %s)", request, robot_id, exc_info=exc)
        return self._reject(INTERNAL, _cut(f"{type(exc).__name__}: {exc}"), robot_id, request=request)

    def _reject(self, code: str, reason: str, robot_id: int | None, *, request: str) -> Refusal:
        self.rejected += 1
        if robot_id is not None and not 0 <= robot_id < self.model.n_robots:
            robot_id = None
        line = events.rejected(robot_id=robot_id, code=code, reason=reason, request=request)
        self._emit(self._now(), line)
        log.debug("rejected %s: %s %s", request, code, reason)
        return Refusal(code=code, reason=reason)

    def _status(self, now: float) -> dict[str, Any]:
        m = self.model
        positions = m.positions_at(now)
        point = m.gathering_point()
        _, top_count = distinct_and_top(positions)
        return {
            "t_s": self._t(now) if self._start_t is not None else 0.0,
            "started": self._start_t is not None,
            "positions": positions.tolist(),
            "alive": m.alive.tolist(),
            "crashed": (~m.alive).tolist(),
            "moving": m.moving.tolist(),
            "joined": m.joined.tolist(),
            "cycles": m.cycles.tolist(),
            "gathered": point is not None,
            "gathering_point": None if point is None else _lst(point),
            "diameter": diameter(positions[m.alive]) if m.live_count else 0.0,  # of the live robots
            "top_count": top_count,
            "pending_crashes": m.pending_crashes,
            "truncated_moves": m.truncated_moves,
            "rejected": self.rejected,
            "internal_errors": self.internal_errors,
            "contact_tol": m.contact_tol,
            "log_failed": self._log.failure,
            "unreachable": sorted(k for k in self._vanished_at if m.alive[k]),
            "publications_dropped": self._outbox.dropped,
        }
