"""The sim engine: the zenoh engine's world service on a simulated clock, robots in-process.

One :class:`world.core.WorldCore` (the world process's own request handling,
event log and :class:`~world.model.WorldModel`) runs on a :class:`SimClock`
that only the scheduler moves. Requests reach it as typed calls
(:meth:`WorldCore.look`, :meth:`WorldCore.move`: the checks, refusals and
events of the byte protocol, without encoding anything); its publications
land in an in-process inbox (only ``move_end`` matters: it tells a robot its
move ended; nothing else is built, ``live`` is False). Robot k is
:class:`SimRobot`: the frame and clock ``robot_agent`` draws from its own
seed, the same :func:`robot_agent.compute.plan_move` (the rule
``RULES[config.algorithm]`` in the robot's local frame, its kernel compiled by
numba when installed: see :func:`gather3d.rule.rule_for`), and the same message
ids (1, 2, 3, ... per robot, a Look then its Move).

A scheduler (:mod:`sim.schedulers`) decides when each robot Looks and Moves,
through :meth:`SimEngine.advance_to`, :meth:`SimEngine.look` and
:meth:`SimEngine.move`. Times are simulated seconds since the start; the run
directory gets ``events.msgpack`` (written by the world core) and the caller
writes ``summary.json`` from it with :func:`gather3d.metrics.summarize`.
Nothing reads the wall clock except to report ``wall_s``: the same config and
scheduler give the same event log, byte for byte.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gather3d.config import RobotSpec, RunConfig
from gather3d.errors import ConfigError
from gather3d.frames import LocalFrame
from gather3d.geometry import Array
from gather3d.messages import Refusal
from gather3d.rule import RULES, rule_for
from robot_agent.clock import RobotClock, robot_frame_and_clock
from robot_agent.compute import TELEMETRY_FRAME, Plan, plan_move, telemetry_decision
from robot_agent.link import Accepted, Snapshot
from world import rules
from world.core import WorldCore

PROGRESS_EVERY = 500
DEFAULT_MAX_CYCLES_PER_ROBOT = 20_000
"""Guard against a rule that never settles at one instant of simulated time: Looks per robot, then stop."""


class SimClock:
    """Simulated seconds; the world core reads it, only the engine sets it (never backwards)."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


@dataclass(slots=True)
class MoveEndNotice:
    """The world said robot ``robot_id``'s move ``msg_id`` ended at ``t_s`` (``crashed``: it crashed in it)."""

    robot_id: int
    msg_id: int
    t_s: float
    crashed: bool


class _Inbox:
    """The world core's :class:`~world.core.Sink`: keeps ``move_end`` for the robots, drops the rest.

    ``event`` publications are for observers, and there are none in-process
    (``live`` False: the core does not even build them); ``control``
    (start, stop) is for robot processes, which the engine drives directly.
    """

    live = False

    def __init__(self, clock: SimClock) -> None:
        self._clock = clock
        self.ended: list[MoveEndNotice] = []

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        self.ended.append(MoveEndNotice(robot_id, msg_id, self._clock.t_s, crashed))

    def control(self, command: str) -> None:
        pass

    def event(self, event: dict[str, Any]) -> None:
        pass


@dataclass
class SimRobot:
    """Robot ``robot_id`` as ``robot_agent`` builds it: its frame and clock from its own seed."""

    robot_id: int
    frame: LocalFrame
    clock: RobotClock
    crashed: bool = False
    """Learned from a ``crashed`` refusal: the robot stops cycling for good."""
    last_msg_id: int = 0

    def new_msg_id(self) -> int:
        self.last_msg_id += 1
        return self.last_msg_id


@dataclass(slots=True)
class Pending:
    """A Look's outcome waiting to be sent as a Move: the plan and the Look it came from."""

    look_msg_id: int
    plan: Plan


@dataclass
class SimStats:
    looks: int = 0
    moves: int = 0
    refusals: int = 0
    rule_cpu_s: float = 0.0
    """CPU seconds spent in the Compute step (plan_move: frame maps and the rule), for profiling; the
    compiled async pass (``extra["async_driver"]`` ``compiled``) does not time it."""
    records_cpu_s: float = 0.0
    """CPU seconds the compiled async pass's records took to write (the Python side of its log), for profiling."""
    extra: dict[str, Any] = field(default_factory=dict)


class SimEngine:
    """One run of ``config`` in ``out_dir`` on simulated time; a scheduler drives it."""

    def __init__(
        self,
        config: RunConfig,
        *,
        out_dir: Path,
        max_cycles_per_robot: int = DEFAULT_MAX_CYCLES_PER_ROBOT,
        until_gathered: bool = True,
        record_telemetry: bool = False,
    ) -> None:
        if config.algorithm not in RULES:
            raise ConfigError(f"unknown algorithm {config.algorithm!r} (known: {', '.join(sorted(RULES))})")
        self.config = config
        self.out_dir = out_dir
        self.rule = rule_for(config.algorithm, compiled=True)  # the same kernel the robots run, compiled
        self.clock = SimClock()
        self._inbox = _Inbox(self.clock)
        # The log written inline: there are no queries to keep waiting, and a thread hand-off per event costs.
        self.core = WorldCore(config, out_dir=out_dir, sink=self._inbox, clock=self.clock, log_in_thread=False)
        self.model = self.core.model
        self.robots: list[SimRobot] = []
        for k in range(config.n_robots):
            frame, clock = robot_frame_and_clock(RobotSpec.for_robot(config, k))  # as robot_agent draws them
            self.robots.append(SimRobot(k, frame, clock))
            self.core.on_robot_token(k, present=True)
        self.stats = SimStats()
        self.on_progress: Callable[[SimEngine], None] | None = None
        """Called every ``PROGRESS_EVERY`` Looks (a long run shows progress; the run never depends on it)."""
        self.max_looks = max_cycles_per_robot * config.n_robots
        self.time_limit_s = config.time_limit_s
        self.until_gathered = until_gathered
        """False: the swarm keeps cycling after gathering, to the time limit (``gather3d run --until time-limit``)."""
        self.telemetry: list[dict[str, Any]] | None = [] if record_telemetry else None
        """With ``record_telemetry``: each accepted decision's telemetry, as the robot process publishes it
        (without ``v``/``type``), in order."""
        self._started = False

    # ------------------------------------------------------------ time

    @property
    def now_s(self) -> float:
        return self.clock.t_s

    def next_due_s(self) -> float | None:
        """When the world next has something to do by itself (a move end, a planned crash)."""
        return self.model.next_due_s()

    def advance_to(self, t_s: float) -> list[MoveEndNotice]:
        """Move simulated time to ``t_s``: every move end and crash due by then happens at its own time.

        Returns the move ends the robots were told of, in order, each with its time.
        """
        if t_s < self.clock.t_s:
            raise ValueError(f"simulated time cannot go backwards ({t_s!r} < {self.clock.t_s!r})")
        while True:
            due = self.model.next_due_s()
            if due is None or due > t_s:
                break
            self.clock.t_s = max(self.clock.t_s, due)
            with self.core.lock:
                self.core.tick()
        # Nothing is due by t_s now; the world core brings its model to the clock at its next request.
        self.clock.t_s = t_s
        return self.take_ended()

    def take_ended(self) -> list[MoveEndNotice]:
        """Move ends the robots were told of since the last call (a null move ends within :meth:`move`)."""
        ended, self._inbox.ended = self._inbox.ended, []
        return ended

    # ------------------------------------------------------------ robots' requests

    def start(self) -> None:
        got = self.core.control("start")
        if isinstance(got, Refusal):
            raise RuntimeError(f"the world refused to start: {got}")
        self._started = True

    def look(self, robot_id: int, msg_id: int | None = None) -> Snapshot | Refusal:
        """Robot ``robot_id`` Looks now (``msg_id``: its next message id by default); the snapshot it is served."""
        robot = self.robots[robot_id]
        seen = self.core.look(robot_id, robot.new_msg_id() if msg_id is None else msg_id)
        if isinstance(seen, Refusal):
            self._refused(robot, seen)
            return seen
        robot.last_msg_id = max(robot.last_msg_id, seen.msg_id)
        self.stats.looks += 1
        if self.on_progress is not None and self.stats.looks % PROGRESS_EVERY == 0:
            self.on_progress(self)
        return Snapshot(msg_id=seen.msg_id, points_rel=seen.points_rel)

    def plan(self, robot_id: int, snapshot: Snapshot) -> Pending:
        """Robot ``robot_id`` Computes its move from ``snapshot`` (see :meth:`compute`)."""
        return Pending(snapshot.msg_id, self.compute(robot_id, snapshot.points_rel))

    def compute(self, robot_id: int, points_rel: Array) -> Plan:
        """Robot ``robot_id``'s Compute step on ``points_rel``; its CPU time is counted in ``stats.rule_cpu_s``."""
        t0 = time.process_time()  # CPU time: on a shared machine wall time measures the neighbours
        plan = plan_move(points_rel, frame=self.robots[robot_id].frame, rule=self.rule)
        if self.telemetry is None:
            plan.decision.drop_reasons()  # only telemetry reads them; n robots' snapshots would be held till Move
        self.stats.rule_cpu_s += time.process_time() - t0
        return plan

    def move(
        self, robot_id: int, pending: Pending, msg_id: int | None = None, *, length: float | None = None
    ) -> Accepted | Refusal:
        """Robot ``robot_id`` sends its Move now; accepted with the move's duration (s), or refused (it crashed).

        ``length``: the adversary stops this move after that distance instead of the truncation policy
        (the whole move when it is shorter, ``math.inf`` for the whole move; ValueError below delta for a
        move longer than delta).
        """
        robot = self.robots[robot_id]
        if length is not None:
            full = rules.move_length(*pending.plan.displacement_in_world)  # as the world measures it
            if not length >= min(self.config.delta, full):  # NaN fails too
                raise ValueError(f"robot {robot_id}: a move of {full!r} cannot stop after {length!r} (delta "
                                 f"{self.config.delta!r})")  # fmt: skip
            self.model.next_move_length = length
        got = self.core.move(
            robot_id,
            msg_id=robot.new_msg_id() if msg_id is None else msg_id,
            look_msg_id=pending.look_msg_id,
            displacement=pending.plan.displacement_in_world,
            case=pending.plan.decision.case.value,
        )
        self.model.next_move_length = None  # consumed by the move; a refused one leaves nothing behind
        if isinstance(got, Refusal):
            self._refused(robot, got)
            return got
        robot.last_msg_id = max(robot.last_msg_id, got.msg_id)
        self.stats.moves += 1
        if self.telemetry is not None:
            self.telemetry.append(
                {
                    "robot_id": robot_id,
                    "msg_id": got.msg_id,
                    "look_msg_id": pending.look_msg_id,
                    "frame": TELEMETRY_FRAME,
                    "decision": telemetry_decision(pending.plan, frame=robot.frame),
                }
            )
        return Accepted(msg_id=got.msg_id, duration_s=got.t_end_s - got.t_s)

    def crash(self, robot_id: int) -> None:
        """Robot ``robot_id`` crashes now, where it is (mid-move included): as when its process is killed
        and the world gave up on it (the zenoh world's grace for an unreachable robot has no sim twin)."""
        self.core.crash_now(robot_id)

    def _refused(self, robot: SimRobot, refusal: Refusal) -> None:
        self.stats.refusals += 1
        if refusal.code == "crashed":
            robot.crashed = True
        else:  # anything else is a bug of the engine or the scheduler, not of the run
            raise RuntimeError(f"robot {robot.robot_id}: the world refused: {refusal.code}: {refusal.reason}")

    # ------------------------------------------------------------ judgement

    def live_robots(self) -> list[int]:
        """Robots that have not learned they crashed (a crashed one learns at its next request)."""
        return [r.robot_id for r in self.robots if not r.crashed]

    def settled(self) -> bool:
        """The zenoh orchestrator's stop test: the world judges the swarm gathered and no planned crash is pending."""
        # The judgement can only hold once the model has announced it (``gathered_points``): cheap test first.
        m = self.model
        if not self.until_gathered:
            return False
        return m.pending_crashes == 0 and bool(m.gathered_points) and m.gathering_point() is not None

    def no_live_robot(self) -> bool:
        """Every robot has crashed and no planned crash is pending: nothing can happen any more."""
        m = self.model
        return m.live_count == 0 and m.pending_crashes == 0

    def exhausted(self) -> bool:
        """The Look budget is spent (a guard against rules that loop at one instant)."""
        return self.stats.looks >= self.max_looks

    def stop(self, reason: str) -> None:
        """End the run (``run_end`` with ``reason``) and close the event log."""
        got = self.core.control("stop", reason=reason)
        if isinstance(got, Refusal):
            raise RuntimeError(f"the world refused to stop: {got}")
