"""Who acts when: the sim engine's schedulers, by name.

Every scheduler drives a :class:`~sim.engine.SimEngine` until the swarm is
settled (gathered, no planned crash pending: reason ``gathered``), simulated
time passes ``config.time_limit_s`` (``time_limit``), or nothing more can
happen or the Look budget is spent (``stopped``). Choices a scheduler makes
come from its own generator, ``default_rng([seed, SCHED_TAG])``, apart from
the robots' own streams and the world's.

- ``async``: every robot on its own clock, as the zenoh engine's robot
  processes are: Look, wait ``look_to_compute_s``, Compute, wait
  ``compute_to_move_s``, Move, wait for the move's end, idle ``idle_s``
  (each drawn by the robot's :class:`~robot_agent.clock.RobotClock`, times its
  drift). All robots first Look at the start.
- ``fsync``: rounds; in each, every live robot Looks at the same instant, then
  all Move at that instant; the next round starts when every move has ended
  (and at least ``delta / speed`` later, so null rounds still let time pass).
- ``ssync``: as ``fsync``, but each round activates a random non-empty subset
  of the live robots (each independently with probability 1/2).
- ``midmove`` (adversarial): robots Look while others are mid-move as often as
  possible, and act on stale snapshots. At each step every idle robot Looks
  (seeing whoever is in mid-air; if nobody is and someone holds a snapshot,
  the Looks wait for the next step), then the robot holding the oldest snapshot
  starts its Move. The next step comes halfway through that move; if it was a
  null move, when the first move in flight ends; with nothing in flight,
  ``delta / speed`` later. A robot thus moves on what it saw steps ago, while
  others Look at it moving. Fair: holders are released first-in first-out
  and every idle robot Looks at every step.

The ``min`` truncation policy (every move longer than delta stopped at exactly
delta) is the world's, chosen by ``config.truncation``; it combines with any
scheduler here.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections import deque
from typing import Protocol

import numpy as np

from gather3d.config import SCHEDULERS, RunConfig
from gather3d.errors import ConfigError
from robot_agent.link import Accepted, Snapshot
from robot_agent.loop import (
    AgentStats,
    AgentTimeouts,
    Look,
    Loop,
    Move,
    Reply,
    Wait,
    WaitMoveEnd,
    WaitStart,
    robot_loop,
)
from sim.engine import MoveEndNotice, Pending, SimEngine

SCHED_TAG = 0x53_43_48_44  # "SCHD": the schedulers' own stream of the run's seed


class Scheduler(Protocol):
    name: str

    def drive(self, engine: SimEngine) -> str:
        """Run the started ``engine`` to its end; returns the end reason for ``run_end``."""


def _min_round_s(config: RunConfig) -> float:
    """The shortest step of the round-based schedulers: one move of length delta."""
    return config.delta / config.speed


def _end_reason(engine: SimEngine, *, t_s: float, limit_s: float) -> str | None:
    """Why a stepping scheduler stops before the step at ``t_s``, or None to go on."""
    if engine.settled():
        return "gathered"
    if engine.no_live_robot():
        return "no_live_robot"
    if engine.exhausted():
        return "stopped"
    if t_s > limit_s:
        engine.advance_to(limit_s)
        return "time_limit"
    return None


class AsyncScheduler:
    """Every robot on its own clock: the robot processes' own loop (:func:`robot_agent.loop.robot_loop`)."""

    name = "async"

    def __init__(self, config: RunConfig, *, compiled: bool = True) -> None:
        self.config = config
        self.compiled = compiled
        """Drive the run with the compiled pass (:mod:`sim.async_pass`) when it can: the same log, faster."""

    def drive(self, engine: SimEngine) -> str:
        if self.compiled:
            from sim.compiled_async import compiled_pass_for

            fast = compiled_pass_for(engine)
            if fast is not None:
                engine.stats.extra["async_driver"] = "compiled"
                return fast.drive()
        engine.stats.extra["async_driver"] = "interpreted"
        return self._drive_interpreted(engine)

    def _drive_interpreted(self, engine: SimEngine) -> str:
        queue: list[tuple[float, int, int]] = []  # (t_s, tie-break, robot_id): robot_id's next action is due
        loops: dict[int, Loop] = {}
        due: dict[int, Look | Move] = {}  # each robot's next request
        waiting: dict[int, int] = {}  # robot -> the move it waits to see end
        order = 0

        def resume(k: int, t_s: float, reply: Reply) -> None:
            """Run robot k's loop from ``reply`` at ``t_s`` to its next request or wait (waits add up)."""
            nonlocal order
            delay_s = 0.0
            try:
                action = loops[k].send(reply)
                while isinstance(action, Wait):
                    delay_s += action.duration_s
                    action = loops[k].send(None)
            except StopIteration:  # crashed: it stops cycling
                return
            if isinstance(action, WaitMoveEnd):
                waiting[k] = action.msg_id
                return
            if isinstance(action, WaitStart):  # the run has started: nothing to wait for
                raise RuntimeError(f"robot {k}: told the run has not started, in a started run")
            due[k] = action
            heapq.heappush(queue, (t_s + delay_s, order, k))
            order += 1

        def ended(events: list[MoveEndNotice]) -> None:
            for e in events:
                if waiting.get(e.robot_id) == e.msg_id:
                    del waiting[e.robot_id]
                    resume(e.robot_id, e.t_s, True)

        for k in range(self.config.n_robots):
            robot = engine.robots[k]
            loops[k] = robot_loop(
                k,
                frame=robot.frame,
                clock=robot.clock,
                rule=engine.rule,
                timeouts=AgentTimeouts(),
                stats=AgentStats(),
                compute=functools.partial(engine.compute, k),
            )
            first = next(loops[k])
            assert isinstance(first, Look)
            due[k] = first
            heapq.heappush(queue, (0.0, order, k))
            order += 1
        limit = engine.time_limit_s
        while True:
            if engine.settled():
                return "gathered"
            if engine.no_live_robot():
                return "no_live_robot"
            if engine.exhausted():
                return "stopped"
            world_due = engine.next_due_s()
            t_next = queue[0][0] if queue else math.inf
            if world_due is not None and world_due <= t_next:
                # The world's own events first (move ends before Looks at the same instant).
                if world_due > limit:
                    engine.advance_to(limit)
                    return "time_limit"
                ended(engine.advance_to(world_due))
                continue
            if not queue:
                return "stopped"
            t_s, _, k = heapq.heappop(queue)
            if t_s > limit:
                engine.advance_to(limit)
                return "time_limit"
            ended(engine.advance_to(t_s))
            action = due.pop(k)
            if isinstance(action, Look):
                resume(k, t_s, engine.look(k, action.msg_id))
            else:
                resume(k, t_s, engine.move(k, Pending(action.look_msg_id, action.plan), action.msg_id))
                ended(engine.take_ended())  # a null move ends at once


class RoundScheduler:
    """``fsync`` (every live robot each round) or ``ssync`` (a random non-empty subset)."""

    def __init__(self, config: RunConfig, *, subset: bool) -> None:
        self.config = config
        self.subset = subset
        self.name = "ssync" if subset else "fsync"
        self.rng = np.random.default_rng([config.seed, SCHED_TAG])
        self.rounds = 0

    def _active(self, live: list[int]) -> list[int]:
        if not self.subset or len(live) <= 1:
            return live
        mask = self.rng.random(len(live)) < 0.5
        if not mask.any():
            mask[int(self.rng.integers(len(live)))] = True
        return [k for k, on in zip(live, mask, strict=True) if on]

    def drive(self, engine: SimEngine) -> str:
        limit = engine.time_limit_s
        step_s = _min_round_s(self.config)
        t_s = 0.0
        while True:
            reason = _end_reason(engine, t_s=t_s, limit_s=limit)
            if reason is not None:
                return reason
            engine.advance_to(t_s)
            live = engine.live_robots()
            if not live:
                return "stopped"
            self.rounds += 1
            engine.stats.extra["rounds"] = self.rounds
            looked = [(k, engine.look(k)) for k in self._active(live)]
            plans = [(k, engine.plan(k, seen)) for k, seen in looked if isinstance(seen, Snapshot)]
            longest_s = 0.0
            for k, pending in plans:
                got = engine.move(k, pending)
                if isinstance(got, Accepted):
                    longest_s = max(longest_s, got.duration_s)
            t_s += max(longest_s, step_s)


class MidMoveScheduler:
    """The adversary that makes robots Look at others in mid-move (see module docstring)."""

    name = "midmove"

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.looks_mid_move = 0

    def drive(self, engine: SimEngine) -> str:
        limit = engine.time_limit_s
        idle_step_s = _min_round_s(self.config)
        holding: deque[tuple[int, Pending]] = deque()
        held: set[int] = set()
        ends: dict[int, float] = {}  # robot -> when its move in progress ends
        busy: set[int] = set()  # moving, or told nothing yet about its move's end
        t_s = 0.0
        while True:
            reason = _end_reason(engine, t_s=t_s, limit_s=limit)
            if reason is not None:
                return reason
            ended: list[MoveEndNotice] = engine.advance_to(t_s)
            for e in ended:
                busy.discard(e.robot_id)
                ends.pop(e.robot_id, None)
            idle = [k for k in engine.live_robots() if k not in held and k not in busy]
            if not idle and not holding and not busy:
                return "stopped"
            in_flight = bool(ends)  # moves due to end after now (those ending by now were just ended)
            if in_flight or not holding:
                # With nobody in mid-air and someone to release, Looks wait for the release's midpoint.
                for k in idle:
                    seen = engine.look(k)
                    if isinstance(seen, Snapshot):
                        holding.append((k, engine.plan(k, seen)))
                        held.add(k)
                        self.looks_mid_move += in_flight
            released_s = 0.0
            if holding:
                k, got = holding.popleft()
                held.discard(k)
                moved = engine.move(k, got)
                if isinstance(moved, Accepted):
                    busy.add(k)  # a null move ends at once: its end comes with the next advance
                    if moved.duration_s > 0.0:
                        ends[k] = t_s + moved.duration_s
                        released_s = moved.duration_s
            engine.stats.extra["looks_during_moves"] = self.looks_mid_move
            if released_s > 0.0:
                t_s += released_s / 2.0  # the next Looks catch the robot just released halfway
            elif ends:
                t_s = min(ends.values())  # no new mover: let the first move in flight end (no Zeno)
            else:
                t_s += idle_step_s  # nobody moving: let time (and planned crashes) go on


def make_scheduler(name: str, config: RunConfig) -> Scheduler:
    """The scheduler called ``name`` for a run of ``config``."""
    if name == "async":
        return AsyncScheduler(config)
    if name == "fsync":
        return RoundScheduler(config, subset=False)
    if name == "ssync":
        return RoundScheduler(config, subset=True)
    if name == "midmove":
        return MidMoveScheduler(config)
    raise ConfigError(f"unknown scheduler {name!r} (known: {', '.join(SCHEDULERS)})")
