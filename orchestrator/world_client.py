"""The orchestrator's side of the protocol: readiness, and start/status/stop of the world.

Runs on the orchestrator's own session. Liveliness tokens say who is up: the
world's ``keys.world_alive`` and each robot's ``keys.robot_alive(k)`` (a robot
process that dies loses its token at once). Commands go to the world's
``keys.world_control`` queryable; the world itself tells the robots to stop
(only the world may publish on ``keys.control``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from gather3d import messages
from gather3d.errors import ProtocolError, TransportError
from gather3d.keys import RunKeys

log = logging.getLogger(__name__)

ZENOH_TIMEOUT = b"Timeout"
"""The payload of the error reply Zenoh itself gives when no queryable answered in time."""


class WorldClient:
    """Control of the run ``keys`` over ``session`` (which the caller opens and closes)."""

    def __init__(self, session: zenoh.Session, *, keys: RunKeys, n_robots: int) -> None:
        self._session = session
        self._keys = keys
        self._n_robots = n_robots
        self._cond = threading.Condition()
        self.world_up = False
        self.robots_up: set[int] = set()
        self.robots_lost: set[int] = set()
        liveliness = session.liveliness()
        self._subs = [
            liveliness.declare_subscriber(keys.world_alive, self._on_world, history=True),
            liveliness.declare_subscriber(keys.robot_alive_pattern, self._on_robot, history=True),
        ]

    def _on_world(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.world_up = False
            else:
                self.world_up = True
            self._cond.notify_all()

    def _on_robot(self, sample: zenoh.Sample) -> None:
        robot_id = self._keys.robot_id_of(str(sample.key_expr), n_robots=self._n_robots)
        if robot_id is None:
            return
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.robots_up.discard(robot_id)
                self.robots_lost.add(robot_id)
            else:
                self.robots_up.add(robot_id)
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[], bool], *, timeout_s: float, abort: threading.Event) -> bool:
        """Wait until ``predicate()`` (read under the lock) holds; False on timeout or ``abort``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0.0 or abort.is_set():
                    return False
                self._cond.wait(min(left, 0.1))
            return True

    def command(self, command: str, *, timeout_s: float = 5.0, **fields: Any) -> messages.Message:
        """Send ``control {command}`` to the world; its reply, or TransportError."""
        payload = messages.encode("control", command=command, **fields)
        replies = self._session.get(self._keys.world_control, payload=payload, timeout=timeout_s)
        for reply in replies:
            answer = reply.ok if reply.ok is not None else reply.err
            if answer is None:
                continue
            data = answer.payload.to_bytes()
            if reply.ok is None and data == ZENOH_TIMEOUT:
                # Zenoh's own error reply when the queryable did not answer in time (the
                # world starved of CPU); it is not msgpack: decoding it reads "T" as the
                # integer 84 followed by "extra data".
                break
            try:
                msg = messages.decode(data, expect=("control", "error"))
            except ProtocolError as exc:
                raise TransportError(f"world answered {command} with an undecodable reply: {exc}") from None
            if msg["type"] == "error":
                raise TransportError(f"world refused {command}: {msg.get('code')}: {msg.get('reason')}")
            return msg
        raise TransportError(f"world did not answer {command} within {timeout_s:.1f} s")

    def start(self, *, attempts: int = 3, timeout_s: float = 10.0) -> messages.Message:
        """Send ``start``; if the world answers too late, ask whether it started before trying again.

        ``start`` is not idempotent (a second one is refused as ``already_started``), so a
        start whose reply was lost to a timeout is confirmed with ``status``.
        """
        for attempt in range(1, attempts + 1):
            try:
                return self.command("start", timeout_s=timeout_s)
            except TransportError as exc:
                if "did not answer" not in str(exc):
                    raise
                log.warning("start, attempt %d of %d: %s", attempt, attempts, exc)
            try:
                status = self.command("status", timeout_s=timeout_s)
            except TransportError as exc:
                log.warning("status after a late start: %s", exc)
                continue
            if status.get("started"):
                return {"command": "start", "t_s": None}
        raise TransportError(f"world did not start after {attempts} attempts of {timeout_s:.0f} s")

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare: %s", exc)
