"""The robot's seam to the world: one small interface, a Zenoh implementation elsewhere.

:class:`WorldLink` is everything the robot loop may do with the outside world;
:mod:`robot_agent.zenoh_link` implements it over Zenoh and the unit tests with
a scripted in-memory fake. Replies are plain values, never exceptions, so the
loop reads as the protocol does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from gather3d.geometry import Array
from gather3d.messages import Refusal

__all__ = ["Accepted", "LookReply", "MoveReply", "NoReply", "Refusal", "Snapshot", "WorldLink"]


@dataclass(slots=True)
class Snapshot:
    """A Look's reply: positions relative to the robot, in world axes (itself is the origin)."""

    msg_id: int
    points_rel: Array


@dataclass(slots=True)
class Accepted:
    """A Move request was accepted; a ``move_end`` will follow, about ``duration_s`` seconds later."""

    msg_id: int
    duration_s: float


@dataclass(frozen=True)
class NoReply:
    """No usable reply in time (world absent, timed out, or a reply we could not decode)."""

    reason: str


LookReply = Snapshot | Refusal | NoReply
MoveReply = Accepted | Refusal | NoReply


class WorldLink(Protocol):
    """What a robot can do: look, ask to move, hear its move end, publish telemetry.

    ``stop_requested`` becomes true when the robot must leave its loop (a
    ``stop`` control, the world gone, a signal); every wait returns early then.
    """

    @property
    def stop_requested(self) -> bool: ...

    def sleep(self, duration_s: float) -> None:
        """Wait ``duration_s`` seconds of real time, or less if a stop is requested."""

    def wait_start(self, timeout_s: float) -> bool:
        """True once the start was announced (at once if it was); False on timeout or stop.

        A start announced before the robot subscribed is not heard: the loop then
        learns it from its Looks (refused ``not_started`` until the run starts).
        """

    def look(self, *, msg_id: int, timeout_s: float) -> LookReply: ...

    def move(
        self, *, msg_id: int, look_msg_id: int, displacement: tuple[float, float, float], case: str, timeout_s: float
    ) -> MoveReply: ...

    def wait_move_end(self, *, msg_id: int, timeout_s: float) -> bool:
        """True when the world said the move ``msg_id`` ended; False on timeout or stop."""

    def publish_decision(self, *, msg_id: int, look_msg_id: int, decision: dict[str, Any]) -> None:
        """Telemetry for observers (may be dropped; robots never read it)."""
