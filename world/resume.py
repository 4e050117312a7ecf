"""A world's state rebuilt from its event log, by the world's own model: how a world restarts.

:func:`rebuild` drives a fresh :class:`~world.model.WorldModel` with the
log's inputs, each at its logged model time, through the model's own methods:
``join``, ``look`` (which draws the same shuffle permutation as the world did
when it served it), :meth:`~world.model.WorldModel.apply_move` (a move as
logged, consuming the same truncation draw), ``crash`` (a killed robot, at
the crash's ``tm``), ``start`` (at ``run_start.tm``, arming the planned
crashes). The world's outcomes (``move_end``, planned ``crash``,
``gathered``) are not applied but *recomputed*: the model is stepped to its
next due time and what it produces must equal the logged event, field for
field (the same builders, :mod:`world.events`, bit for bit). So the rebuilt
model is the one that wrote the log, random generators included, or the
rebuild fails with a ConfigError naming the event (a log of another
configuration, a scripted adversary's lengths, damage the format cannot
see).

Why not :class:`gather3d.replay.SnapshotReplay`, the readers' replay: it
keeps positions and motions only; a world also needs epochs, open Looks,
planned and armed crashes, cycles and the generators' positions, which only
the model's own methods produce. The tests check the two agree on positions
and motions.

Model time after a restart: the run's clock keeps running while no world is
up. ``run_start`` (and each ``world_restarted``) pairs a model time ``tm``
with the wall clock ``wall_s`` then; the restarted world's model time now is
``tm + (wall clock now - wall_s)`` of the latest pair (never before the log's
last event: a wall clock stepped back), and it processes everything that fell
due while it was down, at its own due time, before it serves anything.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gather3d.config import RunConfig
from gather3d.errors import ConfigError, ProtocolError
from gather3d.eventlog import EVENTS_FILE, cut_torn_tail, read_events
from gather3d.events import Event
from world import events as lines
from world.core import INTERNAL, Sink, WorldCore
from world.model import Crash, MoveStart, Outcome, WorldModel

OUTCOME_KINDS = frozenset({"move_end", "gathered"})
"""Kinds the model recomputes (and a planned ``crash``); the rest are inputs it is given."""


@dataclass(frozen=True, kw_only=True)
class Rebuilt:
    """The state of a run as its log leaves it.

    ``start_m``: model time of the start; ``last_m``: the latest model time the
    log shows (the world died after it); ``anchor_m`` and ``anchor_wall_s``: the
    latest pair of model time and wall clock (None: a log without one, the sim's).
    """

    model: WorldModel
    start_m: float
    last_m: float
    anchor_m: float
    anchor_wall_s: float | None
    restarts: int
    rejected: int
    internal_errors: int
    events: int


def _tuple3(value: Any) -> tuple[float, float, float]:
    x, y, z = value
    return float(x), float(y), float(z)


def _logged_move(decision: Event, start: Event) -> MoveStart:
    return MoveStart(
        robot_id=start["robot_id"],
        msg_id=start["msg_id"],
        t_s=float(start["tm"]),
        from_=_tuple3(start["from"]),
        to=_tuple3(start["to"]),
        stop_at=_tuple3(start["stop_at"]),
        requested_distance=float(start["requested_distance"]),
        actual_distance=float(start["actual_distance"]),
        truncated=bool(start["truncated"]),
        null_move=bool(decision["null_move"]),
        t_end_s=float(start["t_end_m"]),
    )


class _Rebuild:
    """One pass over a log; :meth:`feed` each event in order, then :meth:`result`."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.model = WorldModel.from_config(config)
        self.produced: deque[Outcome] = deque()  # recomputed outcomes the log has not shown yet
        self.decision: Event | None = None
        self.start_m: float | None = None
        self.last_m = -float("inf")
        self.anchor: tuple[float, float | None] | None = None
        self.restarts = 0
        self.rejected = 0
        self.internal_errors = 0
        self.count = 0

    def feed(self, e: Event) -> None:
        kind = e["kind"]
        self.count += 1
        if kind == "run_end":
            raise ConfigError(f"the log ends its run (run_end, seq {e['seq']}): there is nothing to resume")
        if kind in OUTCOME_KINDS or (kind == "crash" and e["cause"] == "plan"):
            self._match(e)
            return
        if self.produced:
            raise ConfigError(f"seq {e['seq']}: the log lacks the model's {type(self.produced[0]).__name__}")
        if kind == "join":
            self.model.join(e["robot_id"])
        elif kind == "rejected":
            self.rejected += 1
            self.internal_errors += e["code"] == INTERNAL
        elif kind == "run_start":
            self._start(e)
        elif kind == "look":
            self._to(float(e["tm"]), e)
            seen = self.model.look(e["robot_id"], msg_id=e["msg_id"], t_s=float(e["tm"]))
            if list(seen.pos_in_world) != list(e["pos"]):
                raise ConfigError(f"seq {e['seq']}: the log's Look sees robot {e['robot_id']} elsewhere")
        elif kind == "decision":
            self.decision = e
        elif kind == "move_start":
            if self.decision is None or self.decision["msg_id"] != e["msg_id"]:
                raise ConfigError(f"seq {e['seq']}: a move_start without its decision")
            move = _logged_move(self.decision, e)
            self._to(move.t_s, e)
            try:
                self.model.apply_move(move, look_msg_id=self.decision["look_msg_id"])
            except ValueError as exc:
                raise ConfigError(f"seq {e['seq']}: {exc}") from None
            self.decision = None
        elif kind == "crash":
            self._crash(e)
        elif kind == "world_restarted":
            self._to(float(e["tm"]), e)
            self.anchor = (float(e["tm"]), float(e["wall_s"]))
            self.restarts += 1

    def _start(self, e: Event) -> None:
        if RunConfig.from_dict(e["config"]) != self.config:
            raise ConfigError(f"seq {e['seq']}: the log's run_start holds another configuration than config.json")
        tm = e.get("tm")
        if tm is None:
            raise ConfigError("the log's run_start has no model time (a log from before restarts): cannot resume")
        self._to(float(tm), e)
        self.model.start(t_s=float(tm))
        self.start_m = float(tm)
        wall = e.get("wall_s")
        self.anchor = (float(tm), None if wall is None else float(wall))

    def _crash(self, e: Event) -> None:
        tm = e.get("tm")
        if tm is None:
            raise ConfigError(f"seq {e['seq']}: a crash without its model time (a log from before restarts)")
        self._to(float(tm), e)
        got = self.model.crash(e["robot_id"], t_s=float(tm), cause=e["cause"])
        if not got or not isinstance(got[0], Crash):
            raise ConfigError(f"seq {e['seq']}: the log crashes robot {e['robot_id']}, which had crashed")
        self.produced.extend(got)
        self._match(e)

    def _to(self, t_m: float, e: Event) -> None:
        """Bring the model to ``t_m``, where the log acts next: nothing may fall due unlogged."""
        try:
            missed = self.model.complete_due(t_m)
        except ValueError as exc:
            raise ConfigError(f"seq {e['seq']}: {exc}") from None
        if missed:
            raise ConfigError(f"seq {e['seq']}: the log lacks the model's {type(missed[0]).__name__} before it")
        self.last_m = max(self.last_m, t_m)

    def _match(self, e: Event) -> None:
        """The logged outcome ``e`` must be the model's next one (stepped to its next due time if needed)."""
        if not self.produced:
            due = self.model.next_due_s()
            if due is None:
                raise ConfigError(f"seq {e['seq']}: a {e['kind']} the model has no reason for")
            self.produced.extend(self.model.complete_due(due))
            self.last_m = max(self.last_m, due)
        o = self.produced.popleft()
        kind, fields = lines.outcome(o)
        logged = {name: e.get(name) for name in fields}
        if kind != e["kind"] or logged != fields:
            raise ConfigError(f"seq {e['seq']}: the log's {e['kind']} {logged} is not the model's {kind} {fields}")

    def result(self) -> Rebuilt:
        if self.start_m is None or self.anchor is None:
            raise ConfigError("the log has no run_start: the run never started, there is nothing to resume")
        if self.produced:
            # Outcomes the model produced with the log's last input, whose events were not written.
            raise ConfigError(f"the log lacks the model's {type(self.produced[0]).__name__} at its end")
        return Rebuilt(
            model=self.model,
            start_m=self.start_m,
            last_m=max(self.last_m, self.model.now_s),
            anchor_m=self.anchor[0],
            anchor_wall_s=self.anchor[1],
            restarts=self.restarts,
            rejected=self.rejected,
            internal_errors=self.internal_errors,
            events=self.count,
        )


def rebuild(config: RunConfig, log: Iterable[Event]) -> Rebuilt:
    """The model of the run ``config`` as the events of ``log`` (a whole log, in order) leave it.

    ConfigError (naming the event) when the log is not this model's: another
    configuration, an event the model would not produce, an outcome missing,
    a run that has ended (``run_end``) or never started.
    """
    state = _Rebuild(config)
    for e in log:
        try:
            state.feed(e)
        except (KeyError, TypeError, ValueError, RuntimeError, ProtocolError) as exc:
            # ProtocolError: the model refuses what the log says it did (e.g. a Look of a crashed robot).
            raise ConfigError(f"seq {e.get('seq')}: a {e.get('kind')} the model refuses ({exc})") from None
    return state.result()


def resume_core(config: RunConfig, *, out_dir: Path, sink: Sink, clock: Callable[[], float],
                wall_clock: Callable[[], float]) -> WorldCore:  # fmt: skip
    """The world of the run ``config`` whose log is in ``out_dir``, restarted: a torn last record cut
    away (``cut_torn_tail``), the state rebuilt (:func:`rebuild`), what fell due while no world was up
    processed, a ``world_restarted`` event appended; ready to serve. ConfigError when the log cannot be
    resumed (damaged before its end, another run's, ended, never started)."""
    path = out_dir / EVENTS_FILE
    tail = cut_torn_tail(path)
    state = rebuild(config, read_events(path))
    if state.anchor_wall_s is None:
        raise ConfigError(f"{path}: the log holds no wall-clock time (a sim engine's run): cannot resume it live")
    core = WorldCore(config, out_dir=out_dir, sink=sink, clock=clock, wall_clock=wall_clock)
    core.resume_from(state, torn_bytes=tail.torn_bytes)
    return core
