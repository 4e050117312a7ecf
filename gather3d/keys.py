"""Every Zenoh key expression of gather3d, built here and nowhere else.

All keys of one run live under ``gather3d/run/<run_id>/`` so that several runs
can share one router without seeing each other.

    gather3d/run/<run_id>/world/vision          queryable (world): a robot's Look
    gather3d/run/<run_id>/world/move            queryable (world): a robot's Move request
    gather3d/run/<run_id>/world/control         queryable (world): start, status, stop
    gather3d/run/<run_id>/world/state           publication (world): ground truth, for observers
    gather3d/run/<run_id>/world/events          publication (world): every event-log line, live
    gather3d/run/<run_id>/world/alive           liveliness token of the world
    gather3d/run/<run_id>/observer/alive        liveliness token of the observer (subscribed, recording open)
    gather3d/run/<run_id>/robot/<id>/alive      liveliness token of robot <id>
    gather3d/run/<run_id>/robot/<id>/move_end   publication (world -> robot <id>): its move ended
    gather3d/run/<run_id>/robot/<id>/decision   publication (robot <id>): decision telemetry
    gather3d/run/<run_id>/control               publication (orchestrator -> robots): start, stop
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "gather3d/run"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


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
    def vision(self) -> str:
        return f"{self.prefix}/world/vision"

    @property
    def move(self) -> str:
        return f"{self.prefix}/world/move"

    @property
    def world_control(self) -> str:
        return f"{self.prefix}/world/control"

    @property
    def world_state(self) -> str:
        return f"{self.prefix}/world/state"

    @property
    def world_events(self) -> str:
        return f"{self.prefix}/world/events"

    @property
    def world_alive(self) -> str:
        return f"{self.prefix}/world/alive"

    @property
    def observer_alive(self) -> str:
        return f"{self.prefix}/observer/alive"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    def robot_alive(self, robot_id: int) -> str:
        return f"{self.prefix}/robot/{_check_robot_id(robot_id)}/alive"

    @property
    def robot_alive_pattern(self) -> str:
        return f"{self.prefix}/robot/*/alive"

    def move_end(self, robot_id: int) -> str:
        return f"{self.prefix}/robot/{_check_robot_id(robot_id)}/move_end"

    def telemetry(self, robot_id: int) -> str:
        return f"{self.prefix}/robot/{_check_robot_id(robot_id)}/decision"

    @property
    def telemetry_pattern(self) -> str:
        return f"{self.prefix}/robot/*/decision"

    def robot_id_of(self, key: str) -> int | None:
        """The robot id in a ``.../robot/<id>/...`` key of this run, or None."""
        head = f"{self.prefix}/robot/"
        if not key.startswith(head):
            return None
        part = key[len(head) :].split("/", 1)[0]
        return int(part) if part.isdigit() else None


def _check_robot_id(robot_id: int) -> int:
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 0:
        raise ValueError(f"robot_id must be an int >= 0, got {robot_id!r}")
    return robot_id
