"""The robot's Look -> Compute -> Move loop: a thin shell around the pure rule.

The loop talks to the world only through a :class:`~robot_agent.link.WorldLink`
and waits only through it, so it can be driven by a scripted fake in tests and
by Zenoh for real. Per cycle:

    Look     link.look -> points relative to the robot, world axes
    wait     look_to_compute_s x drift
    Compute  plan_move: the rule in the robot's local frame
    wait     compute_to_move_s x drift
    Move     link.move(displacement in world axes, naming its Look); on accept
             publish telemetry and wait for move_end (timeout: twice the move's
             duration given by the world's ack plus a margin; on timeout carry
             on: the world refuses a Look while the robot is still moving, code
             ``moving``, and the robot retries)
    idle     idle_s x drift

Refusals: ``crashed`` ends cycling for good (the robot stays alive and idle
until it is stopped, as a crashed robot in the model does nothing);
``not_started`` waits for the start (a start announced before the robot
subscribed is learned this way); anything else (``moving``, ``stale_look``, a
lost reply) starts the cycle again with a new Look after ``retry_s``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from gather3d.frames import LocalFrame
from gather3d.rule import Rule
from robot_agent.clock import RobotClock
from robot_agent.compute import plan_move, telemetry_decision
from robot_agent.link import Accepted, NoReply, Refused, Snapshot, WorldLink

log = logging.getLogger(__name__)

CRASHED = "crashed"
NOT_STARTED = "not_started"


@dataclass(frozen=True, kw_only=True)
class AgentTimeouts:
    """Seconds the robot waits for the world before retrying."""

    look_s: float = 5.0
    move_s: float = 5.0
    move_end_margin_s: float = 2.0
    retry_s: float = 0.05
    """Pause after a refused or unanswered request, before the next Look."""
    start_poll_s: float = 5.0
    """How long to wait for the start publication before trying a Look (a fallback: the
    subscription is declared before the token the orchestrator waits for, so it is not missed)."""


@dataclass
class AgentStats:
    """What the loop did (for the process's last log line and for tests)."""

    cycles: int = 0
    looks: int = 0
    moves: int = 0
    null_moves: int = 0
    refusals: int = 0
    no_replies: int = 0
    move_end_timeouts: int = 0
    crashed: bool = False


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
        self._next_msg_id = 0

    def _msg_id(self) -> int:
        self._next_msg_id += 1
        return self._next_msg_id

    def run(self) -> AgentStats:
        """Wait for the start, cycle until stopped (idle once crashed); returns the stats."""
        self.link.wait_start(self.timeouts.start_poll_s)
        while not self.link.stop_requested:
            if self.stats.crashed:
                self.link.sleep(3600.0)
                continue
            self.cycle()
        return self.stats

    def _refused(self, reply: Refused | NoReply) -> None:
        if isinstance(reply, Refused):
            self.stats.refusals += 1
            if reply.code == CRASHED:
                log.info("robot %d: crashed (%s); idle until stopped", self.robot_id, reply.reason)
                self.stats.crashed = True
                return
            if reply.code == NOT_STARTED:
                self.link.wait_start(self.timeouts.start_poll_s)
                return
            log.debug("robot %d: refused %s: %s", self.robot_id, reply.code, reply.reason)
        else:
            self.stats.no_replies += 1
            log.debug("robot %d: no reply: %s", self.robot_id, reply.reason)
        self.link.sleep(self.timeouts.retry_s)

    def cycle(self) -> bool:
        """One Look -> Compute -> Move -> idle; True when it completed a whole cycle."""
        link = self.link
        look_msg_id = self._msg_id()
        seen = link.look(msg_id=look_msg_id, timeout_s=self.timeouts.look_s)
        if not isinstance(seen, Snapshot):
            self._refused(seen)
            return False
        self.stats.looks += 1
        link.sleep(self.clock.look_to_compute_s())
        if link.stop_requested:
            return False
        plan = plan_move(seen.points_rel, frame=self.frame, rule=self.rule)
        link.sleep(self.clock.compute_to_move_s())
        if link.stop_requested:
            return False
        move_msg_id = self._msg_id()
        reply = link.move(
            msg_id=move_msg_id,
            look_msg_id=look_msg_id,
            displacement=plan.displacement_in_world,
            case=plan.decision.case.value,
            timeout_s=self.timeouts.move_s,
        )
        if not isinstance(reply, Accepted):
            self._refused(reply)
            return False
        link.publish_decision(
            msg_id=move_msg_id, look_msg_id=look_msg_id, decision=telemetry_decision(plan, frame=self.frame)
        )
        if plan.is_null_move:
            self.stats.null_moves += 1
        else:
            self.stats.moves += 1
            timeout_s = 2.0 * reply.duration_s + self.timeouts.move_end_margin_s
            if not link.wait_move_end(msg_id=move_msg_id, timeout_s=timeout_s):
                if link.stop_requested:
                    return False
                self.stats.move_end_timeouts += 1
                log.warning("robot %d: no move_end for move %d in %.1f s", self.robot_id, move_msg_id, timeout_s)
        self.stats.cycles += 1
        link.sleep(self.clock.idle_s())
        return True
