"""The robot's Look -> Compute -> Move loop, written once: a generator of actions that any driver runs.

:func:`robot_loop` yields what the robot does next and is sent what came of
it. Two drivers run it: :class:`robot_agent.agent.RobotAgent` over a
:class:`~robot_agent.link.WorldLink` (a robot process, real time) and the sim
engine's ``async`` scheduler (simulated time, typed calls into the world
core). Per cycle:

    Look(msg_id)                 -> Snapshot | Refusal | NoReply
    Wait(look_to_compute_s)      -> None
    Compute                      (the rule in the robot's own frame: no action, no time)
    Wait(compute_to_move_s)      -> None
    Move(msg_id, look_msg_id...) -> Accepted | Refusal | NoReply
    WaitMoveEnd(msg_id, timeout) -> bool (not for a null move: it ends at once)
    Wait(idle_s)                 -> None

Each wait is drawn by the robot's :class:`~robot_agent.clock.RobotClock` when
it is yielded, in this order, so both drivers draw the same numbers. A
refusal: ``crashed`` ends the loop (the generator returns: the robot does
nothing more, as a crashed robot in the model); ``not_started`` yields
:class:`WaitStart`; anything else (``moving``, ``stale_look``, a lost reply)
yields ``Wait(retry_s)`` and starts again with a new Look. The loop keeps
:class:`AgentStats`; it reads no clock and does no I/O.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from dataclasses import dataclass

from gather3d.frames import LocalFrame
from gather3d.geometry import Array
from gather3d.messages import Refusal
from gather3d.rule import Rule
from robot_agent.clock import RobotClock
from robot_agent.compute import Plan, plan_move
from robot_agent.link import Accepted, NoReply, Snapshot

log = logging.getLogger(__name__)

CRASHED = "crashed"
NOT_STARTED = "not_started"


@dataclass(frozen=True, kw_only=True)
class AgentTimeouts:
    """Seconds the robot waits for the world before retrying (none depends on the run's speed)."""

    look_s: float = 5.0
    move_s: float = 5.0
    move_end_margin_s: float = 2.0
    retry_s: float = 0.05
    """Pause after a refused or unanswered request, before the next Look."""
    start_wait_s: float = 60.0
    """How long a robot waits for the start before its first Look: it hears the start publication, or
    finds the world's ``run_started`` token when it joins a started run, so it does not Look early and
    get refused ``not_started`` (then it polls every ``start_poll_s``)."""
    start_poll_s: float = 5.0
    """How long to wait for the start publication before trying a Look (a fallback: the
    subscription is declared before the token the orchestrator waits for, so it is not missed)."""


@dataclass
class AgentStats:
    """What the loop did (for the process's last log line, the sim's figures and tests)."""

    cycles: int = 0
    looks: int = 0
    moves: int = 0
    null_moves: int = 0
    refusals: int = 0
    no_replies: int = 0
    move_end_timeouts: int = 0
    crashed: bool = False


@dataclass(slots=True)
class Look:
    msg_id: int
    timeout_s: float


@dataclass(slots=True)
class Wait:
    duration_s: float


@dataclass(slots=True)
class WaitStart:
    timeout_s: float


@dataclass(slots=True)
class Move:
    """Ask to move by ``plan.displacement_in_world`` (world axes), answering Look ``look_msg_id``."""

    msg_id: int
    look_msg_id: int
    plan: Plan
    timeout_s: float


@dataclass(slots=True)
class WaitMoveEnd:
    msg_id: int
    timeout_s: float


Action = Look | Wait | WaitStart | Move | WaitMoveEnd
Reply = Snapshot | Accepted | Refusal | NoReply | bool | None
Loop = Generator[Action, Reply, None]


def robot_loop(
    robot_id: int,
    *,
    frame: LocalFrame,
    clock: RobotClock,
    rule: Rule,
    timeouts: AgentTimeouts,
    stats: AgentStats,
    compute: Callable[[Array], Plan] | None = None,
) -> Loop:
    """Robot ``robot_id``'s cycles for ever (until a ``crashed`` refusal), as actions (module docstring).

    ``compute(points_rel)`` is the Compute step; by default
    :func:`~robot_agent.compute.plan_move` with ``frame`` and ``rule`` (a driver
    may pass the same call wrapped, e.g. to time it).
    """
    if compute is None:

        def compute(points_rel: Array) -> Plan:
            return plan_move(points_rel, frame=frame, rule=rule)

    next_id = 0

    def refused(reply: Reply) -> Loop:
        if isinstance(reply, Refusal):
            stats.refusals += 1
            if reply.code == CRASHED:
                log.info("robot %d: crashed (%s)", robot_id, reply.reason)
                stats.crashed = True
                return
            if reply.code == NOT_STARTED:
                yield WaitStart(timeouts.start_poll_s)
                return
            log.debug("robot %d: refused %s: %s", robot_id, reply.code, reply.reason)
        else:
            stats.no_replies += 1
            log.debug("robot %d: no reply: %s", robot_id, reply)
        yield Wait(timeouts.retry_s)

    while not stats.crashed:
        next_id += 1
        look_msg_id = next_id
        seen = yield Look(look_msg_id, timeouts.look_s)
        if not isinstance(seen, Snapshot):
            yield from refused(seen)
            continue
        stats.looks += 1
        yield Wait(clock.look_to_compute_s())
        plan = compute(seen.points_rel)
        # Hold no snapshot while waiting: the sim engine keeps n loops alive at once, and n
        # snapshots of n points each (2 GB at n = 5,000) would make its memory grow as n^2.
        del seen
        yield Wait(clock.compute_to_move_s())
        next_id += 1
        move_msg_id = next_id
        reply = yield Move(move_msg_id, look_msg_id, plan, timeouts.move_s)
        if not isinstance(reply, Accepted):
            yield from refused(reply)
            continue
        null_move = plan.is_null_move
        del plan  # its decision holds the local snapshot (see above)
        if null_move:
            stats.null_moves += 1
        else:
            stats.moves += 1
            ended = yield WaitMoveEnd(move_msg_id, 2.0 * reply.duration_s + timeouts.move_end_margin_s)
            if not ended:
                stats.move_end_timeouts += 1
                log.warning("robot %d: no move_end for move %d", robot_id, move_msg_id)
        stats.cycles += 1
        yield Wait(clock.idle_s())
