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
from gather3d.config import RunConfig
from gather3d.errors import ConfigError, ProtocolError, TransportError
from gather3d.keys import RunKeys

log = logging.getLogger(__name__)

ZENOH_TIMEOUT = b"Timeout"
"""The payload of the error reply Zenoh itself gives when no queryable answered in time."""
MAX_CONFIG_BYTES = 8 * 1024 * 1024
MAX_LOG_CHUNK_BYTES = 2 * 1024 * 1024
ASK_PERIOD_S = 0.5


def ask(session: zenoh.Session, key: str, payload: bytes, *, expect: str, timeout_s: float) -> messages.Message | None:
    """One query on ``key``: the decoded ``expect`` reply; None when nothing answered (no queryable yet).

    A refusal or an undecodable reply raises TransportError: every reply is untrusted.
    """
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        answer = reply.ok if reply.ok is not None else reply.err
        if answer is None:
            continue
        data = answer.payload.to_bytes()
        if reply.ok is None and data == ZENOH_TIMEOUT:
            return None
        limit = MAX_CONFIG_BYTES if expect == "run_config" else MAX_LOG_CHUNK_BYTES
        try:
            msg = messages.decode(data, expect=(expect, "error"), max_bytes=limit)
        except ProtocolError as exc:
            raise TransportError(f"{key}: undecodable reply: {exc}") from None
        if msg["type"] == "error":
            raise TransportError(f"{key}: refused: {msg.get('code')}: {str(msg.get('reason'))[:200]}")
        return msg
    return None


def fetch_config(session: zenoh.Session, keys: RunKeys, *, timeout_s: float, abort: threading.Event) -> RunConfig:
    """The run's configuration as the world serves it (``keys.world_config``), asked until the world
    answers or ``timeout_s`` passes; TransportError on a timeout, an abort or a bad reply."""
    deadline = time.monotonic() + timeout_s
    while not abort.is_set():
        msg = ask(session, keys.world_config, b"", expect="run_config", timeout_s=2.0)
        if msg is not None:
            try:
                config = RunConfig.from_dict(msg.get("config"))  # type: ignore[arg-type]
            except (ConfigError, TypeError, ValueError) as exc:
                raise TransportError(f"the world served a bad run configuration: {str(exc)[:200]}") from None
            if config.run_id != keys.run_id:
                raise TransportError(f"the world of run {keys.run_id} served the configuration of {config.run_id!r}")
            return config
        if time.monotonic() >= deadline:
            break
        abort.wait(ASK_PERIOD_S)
    raise TransportError(f"no world of run {keys.run_id} answered within {timeout_s:.0f} s")


def fetch_log(session: zenoh.Session, keys: RunKeys, *, timeout_s: float) -> bytes:
    """The whole event log from the world (``keys.world_log``), once the run has ended; TransportError
    if the world does not serve it to its end within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    data = bytearray()
    while time.monotonic() < deadline:
        msg = ask(session, keys.world_log, messages.encode("log_read", offset=len(data)), expect="log_chunk",
                  timeout_s=5.0)  # fmt: skip
        if msg is None:
            time.sleep(ASK_PERIOD_S)
            continue
        chunk = msg.get("data")
        if not isinstance(chunk, bytes) or msg.get("offset") != len(data) or not isinstance(msg.get("complete"), bool):
            raise TransportError("the world served a malformed piece of the event log")
        data += chunk
        if msg["complete"]:
            return bytes(data)
        if not chunk:  # the run has not ended yet: its last lines are on their way
            time.sleep(ASK_PERIOD_S)
    raise TransportError(f"the world did not serve its whole event log within {timeout_s:.0f} s ({len(data)} bytes)")


class WorldClient:
    """Control of the run ``keys`` over ``session`` (which the caller opens and closes)."""

    def __init__(self, session: zenoh.Session, *, keys: RunKeys, n_robots: int) -> None:
        self._session = session
        self._keys = keys
        self._n_robots = n_robots
        self._cond = threading.Condition()
        self.world_up = False
        self.world_ups = 0
        """World tokens seen appearing (a restarted world's is the second)."""
        self.robots_up: set[int] = set()
        self.robots_lost: set[int] = set()
        liveliness = session.liveliness()
        self._subs = [
            liveliness.declare_subscriber(keys.world_alive, self._on_world, history=True),
            liveliness.declare_subscriber(keys.robot_alive_pattern, self._on_robot, history=True),
        ]

    @property
    def run_id(self) -> str:
        return self._keys.run_id

    def _on_world(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.world_up = False
            else:
                self.world_up = True
                self.world_ups += 1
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
