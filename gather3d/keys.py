"""Every Zenoh key expression of gather3d, built here and nowhere else, and the one robot-id rule.

All keys of one run live under ``gather3d/run/<run_id>/`` so that several runs
can share one router without seeing each other. A robot's own requests and
notices carry its id in the key, so the router's access control can give
robot k its own keys and nothing else (``transport/security.py``):

    gather3d/run/<run_id>/world/alive           liveliness token of the world
    gather3d/run/<run_id>/world/control         queryable (world): start, status, stop (orchestrator asks)
    gather3d/run/<run_id>/world/events          publication (world): every event-log line, live
    gather3d/run/<run_id>/world/config          queryable (world): the run's configuration (observer, orchestrator)
    gather3d/run/<run_id>/world/log             queryable (world): the event log, read by offset (orchestrator)
    gather3d/run/<run_id>/world/claim           queryable (world): a robot id for a robot host (claimant asks)
    gather3d/run/<run_id>/control               publication (world -> robots): start, stop
    gather3d/run/<run_id>/observer/alive        liveliness token of the observer (subscribed, recording open)
    gather3d/run/<run_id>/orchestrator/alive    liveliness token of gather3d run (gone: the run lost its steering)
    gather3d/run/<run_id>/robot/<id>/look       queryable (world): robot <id>'s Look
    gather3d/run/<run_id>/robot/<id>/move       queryable (world): robot <id>'s Move request
    gather3d/run/<run_id>/robot/<id>/move_end   publication (world -> robot <id>): its move ended
    gather3d/run/<run_id>/robot/<id>/alive      liveliness token of robot <id>
    gather3d/run/<run_id>/robot/<id>/decision   publication (robot <id>): decision telemetry

Robot ids in keys (and anywhere else text names a robot) follow
:func:`parse_robot_id`: ASCII digits, no sign, no leading zero, below n.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "gather3d/run"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_ROBOT_ID = re.compile(r"0|[1-9][0-9]{0,8}")
"""Canonical decimal: ``str.isdigit`` accepts ``04`` and ``٦`` (and ``int`` reads both), this does not."""


def parse_robot_id(text: str, *, n_robots: int | None = None) -> int | None:
    """The robot id written in ``text``, or None unless it is canonical and below ``n_robots``.

    Canonical: ASCII digits only, no sign, no whitespace, no leading zero (``0``
    itself is fine), at most nine digits. ``n_robots`` None checks the form only.
    """
    if not isinstance(text, str) or _ROBOT_ID.fullmatch(text) is None:
        return None
    robot_id = int(text)
    if n_robots is not None and robot_id >= n_robots:
        return None
    return robot_id


@dataclass(frozen=True)
class RunKeys:
    """Key expressions of the run ``run_id`` (letters, digits, ``_ . -``; at most 64)."""

    run_id: str

    def __post_init__(self) -> None:
        if not _RUN_ID.match(self.run_id):
            raise ValueError(f"run_id must match {_RUN_ID.pattern}, got {self.run_id!r}")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    @property
    def world_control(self) -> str:
        return f"{self.prefix}/world/control"

    @property
    def world_events(self) -> str:
        return f"{self.prefix}/world/events"

    @property
    def world_config(self) -> str:
        return f"{self.prefix}/world/config"

    @property
    def world_log(self) -> str:
        return f"{self.prefix}/world/log"

    @property
    def claim(self) -> str:
        return f"{self.prefix}/world/claim"

    @property
    def everything(self) -> str:
        """Every key of the run (what a router linking two routers of the run may carry)."""
        return f"{self.prefix}/**"

    @property
    def world_alive(self) -> str:
        return f"{self.prefix}/world/alive"

    @property
    def run_started(self) -> str:
        """The world's liveliness token from the run's start on: a robot that joins late finds it at once
        (the ``start`` publication reaches only those already subscribed)."""
        return f"{self.prefix}/world/started"

    @property
    def observer_alive(self) -> str:
        return f"{self.prefix}/observer/alive"

    @property
    def orchestrator_alive(self) -> str:
        return f"{self.prefix}/orchestrator/alive"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    def _robot(self, robot_id: int, leaf: str) -> str:
        return f"{self.prefix}/robot/{_check_robot_id(robot_id)}/{leaf}"

    def _robots(self, leaf: str) -> str:
        return f"{self.prefix}/robot/*/{leaf}"

    def look(self, robot_id: int) -> str:
        return self._robot(robot_id, "look")

    @property
    def look_pattern(self) -> str:
        return self._robots("look")

    def move(self, robot_id: int) -> str:
        return self._robot(robot_id, "move")

    @property
    def move_pattern(self) -> str:
        return self._robots("move")

    def robot_alive(self, robot_id: int) -> str:
        return self._robot(robot_id, "alive")

    @property
    def robot_alive_pattern(self) -> str:
        return self._robots("alive")

    def move_end(self, robot_id: int) -> str:
        return self._robot(robot_id, "move_end")

    def telemetry(self, robot_id: int) -> str:
        return self._robot(robot_id, "decision")

    @property
    def telemetry_pattern(self) -> str:
        return self._robots("decision")

    def robot_id_of(self, key: str, *, n_robots: int | None = None) -> int | None:
        """The robot id of a ``.../robot/<id>/<leaf>`` key of this run (see :func:`parse_robot_id`), or None."""
        head = f"{self.prefix}/robot/"
        if not key.startswith(head):
            return None
        part, sep, leaf = key[len(head) :].partition("/")
        if not sep or not leaf or "/" in leaf:
            return None
        return parse_robot_id(part, n_robots=n_robots)


def _check_robot_id(robot_id: int) -> int:
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or not 0 <= robot_id < 10**9:
        raise ValueError(f"robot_id must be an int in [0, 1e9), got {robot_id!r}")
    return robot_id
