"""The robot process's driver of the robot loop: each action of :func:`robot_agent.loop.robot_loop` over a link.

The loop talks to the world only through a :class:`~robot_agent.link.WorldLink`
and waits only through it, so it can be driven by a scripted fake in tests and
by Zenoh for real. An accepted Move is followed by the decision's telemetry
(for observers). Once the loop ends (a ``crashed`` refusal) the robot stays
alive and idle until it is stopped.
"""

from __future__ import annotations

import logging

from gather3d.frames import LocalFrame
from gather3d.rule import Rule
from robot_agent.clock import RobotClock
from robot_agent.compute import telemetry_decision
from robot_agent.link import Accepted, WorldLink
from robot_agent.loop import (
    Action,
    AgentStats,
    AgentTimeouts,
    Look,
    Move,
    Reply,
    Wait,
    WaitStart,
    robot_loop,
)

log = logging.getLogger(__name__)

__all__ = ["AgentStats", "AgentTimeouts", "RobotAgent"]

IDLE_S = 3600.0
"""A crashed robot's sleep between checks for a stop."""


class RobotAgent:
    """Robot ``robot_id`` running ``rule`` in ``frame``, talking to the world through ``link``."""

    def __init__(
        self,
        robot_id: int,
        *,
        frame: LocalFrame,
        clock: RobotClock,
        rule: Rule,
        link: WorldLink,
        timeouts: AgentTimeouts | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.frame = frame
        self.clock = clock
        self.rule = rule
        self.link = link
        self.timeouts = timeouts or AgentTimeouts()
        self.stats = AgentStats()
        self._loop = robot_loop(robot_id, frame=frame, clock=clock, rule=rule, timeouts=self.timeouts, stats=self.stats)
        self._next: Action | None = None

    def run(self) -> AgentStats:
        """Wait for the start, cycle until stopped (idle once crashed); returns the stats."""
        self.link.wait_start(self.timeouts.start_wait_s)
        while not self.link.stop_requested:
            if self.stats.crashed:
                self.link.sleep(IDLE_S)
                continue
            self.cycle()
        return self.stats

    def cycle(self) -> bool:
        """Run the loop up to its next Look (one cycle, or one failed attempt); True when a cycle completed."""
        before = self.stats.cycles
        if self._next is not None:
            action: Action = self._next
            self._next = None
        else:
            try:
                action = next(self._loop)
            except StopIteration:  # crashed before: nothing more to do
                return False
        started = False
        while not self.link.stop_requested:
            if isinstance(action, Look):
                if started:
                    self._next = action  # the next cycle's Look: this one is over
                    break
                started = True
            reply = self._do(action)
            try:
                action = self._loop.send(reply)
            except StopIteration:  # crashed: the loop is over
                break
        return self.stats.cycles > before

    def _do(self, action: Action) -> Reply:
        link = self.link
        if isinstance(action, Look):
            return link.look(msg_id=action.msg_id, timeout_s=action.timeout_s)
        if isinstance(action, Wait):
            link.sleep(action.duration_s)
            return None
        if isinstance(action, WaitStart):
            link.wait_start(action.timeout_s)
            return None
        if isinstance(action, Move):
            plan = action.plan
            reply = link.move(
                msg_id=action.msg_id,
                look_msg_id=action.look_msg_id,
                displacement=plan.displacement_in_world,
                case=plan.decision.case.value,
                timeout_s=action.timeout_s,
            )
            if isinstance(reply, Accepted):
                decision = telemetry_decision(plan, frame=self.frame)
                link.publish_decision(msg_id=action.msg_id, look_msg_id=action.look_msg_id, decision=decision)
            return reply
        return link.wait_move_end(msg_id=action.msg_id, timeout_s=action.timeout_s)
