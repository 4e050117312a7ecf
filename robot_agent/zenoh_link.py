"""The robot's :class:`~robot_agent.link.WorldLink` over Zenoh (docs/protocol.md).

Declares, in this order: the ``control`` subscriber (start, stop: published
by the world), the ``move_end`` subscriber on the robot's own key, a
liveliness subscriber on the world's token (the world gone for longer than
``world_gone_s`` means stop: a world that died may be restarted from its log,
docs/world.md, and the robot just retries its requests meanwhile; and a robot
frozen past its lease sees every token vanish and come back when its session
reconnects), the
telemetry publisher, and last the robot's liveliness token, which tells the
orchestrator it is ready. Looks and Moves are queries on the robot's own keys
(``keys.look(k)``, ``keys.move(k)``): with access control on, the router lets
robot k use those and nothing of another robot's. Callbacks run on Zenoh
threads and only set events; the loop runs on the caller's thread.
"""

from __future__ import annotations

import logging
import threading
import time
from array import array
from collections import OrderedDict
from typing import Any

import zenoh

from gather3d import messages
from gather3d.errors import ProtocolError
from gather3d.keys import RunKeys
from robot_agent.link import Accepted, LookReply, MoveReply, NoReply, Refusal, Snapshot

log = logging.getLogger(__name__)

_KEEP_MOVE_ENDS = 16
STOP_POLL_S = 0.1
"""How often a robot waiting for a start or a move end checks for a stop it was not told of."""
WORLD_GONE_S = 60.0
"""How long a robot waits for a world whose token vanished (without a ``stop``) to come back before it
stops: a world restarted from its log (``gather3d run`` restarts one that dies) takes a few seconds."""
REQUEST_CONSOLIDATION = zenoh.ConsolidationMode.NONE
"""How a robot's Look and Move queries are consolidated: not at all, so that the world's reply is handed
over as it arrives. Zenoh's default (``AUTO``, i.e. ``LATEST``) holds every reply until the query's final,
which the world sends only when its callback returns: measured, a queryable that replied and then held
its GIL for 2 ms gave a 2.6 ms round trip by default and 0.35-0.37 ms with ``NONE``. Only the world may
answer these keys (the access control), and the robot takes the first reply (:func:`_first_reply`)."""


def _first_reply(replies: Any, *, expect: str) -> messages.Message | Refusal | NoReply:
    """The first reply of a ``session.get``: the decoded ``expect`` message, a refusal, or nothing."""
    for reply in replies:
        ok = reply.ok
        payload = ok.payload if ok is not None else reply.err.payload
        data = payload.to_bytes()
        try:
            msg = messages.decode(data, expect=(expect, "error"))
        except ProtocolError as exc:
            text = data[:80].decode("utf-8", "replace")
            return NoReply(f"undecodable reply ({exc}): {text}")
        if msg["type"] == "error":
            return Refusal(code=str(msg.get("code"))[:40], reason=str(msg.get("reason"))[:300])
        return msg
    return NoReply("no reply")


class ZenohWorldLink:
    """Robot ``robot_id`` of the run ``keys``, on an open session (the caller closes it)."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        keys: RunKeys,
        robot_id: int,
        stop: threading.Event,
        world_gone_s: float = WORLD_GONE_S,
    ) -> None:
        self._session = session
        self._world_gone_s = world_gone_s
        self._world_gone: threading.Timer | None = None  # running while the world's token is away
        self._keys = keys
        self._robot_id = robot_id
        self._stop = stop
        self._started = threading.Event()
        self._cond = threading.Condition()
        self._ended: OrderedDict[int, None] = OrderedDict()
        # Round trips (seconds) of every answered Look and Move query, for benchmarks.
        self.look_rtt_s: array[float] = array("d")
        self.move_rtt_s: array[float] = array("d")
        self._subs = [
            session.declare_subscriber(keys.control, self._on_control),
            session.declare_subscriber(keys.move_end(robot_id), self._on_move_end),
            session.liveliness().declare_subscriber(keys.world_alive, self._on_world_alive, history=True),
            # The run's start as a state, for a robot that comes after the start publication.
            session.liveliness().declare_subscriber(keys.run_started, self._on_run_started, history=True),
        ]
        self._telemetry = session.declare_publisher(
            keys.telemetry(robot_id), congestion_control=zenoh.CongestionControl.DROP
        )
        self._token = session.liveliness().declare_token(keys.robot_alive(robot_id))

    # -- callbacks (Zenoh threads) -------------------------------------------------
    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), expect="control")
        except ProtocolError as exc:
            log.warning("robot %d: ignoring bad control message: %s", self._robot_id, exc)
            return
        command = msg.get("command")
        if command == "start":
            self._started.set()
        elif command == "stop":
            self.request_stop()

    def _on_move_end(self, sample: zenoh.Sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), expect="move_end")
            msg_id = messages.field_int(msg, "msg_id")
        except ProtocolError as exc:
            log.warning("robot %d: ignoring bad move_end: %s", self._robot_id, exc)
            return
        with self._cond:
            self._ended[msg_id] = None
            while len(self._ended) > _KEEP_MOVE_ENDS:
                self._ended.popitem(last=False)
            self._cond.notify_all()

    def _on_run_started(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            self._started.set()

    def _on_world_alive(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind != zenoh.SampleKind.DELETE:
                if self._world_gone is not None:
                    log.info("robot %d: the world is back", self._robot_id)
                    self._world_gone.cancel()
                    self._world_gone = None
                return
            if self._world_gone is None:
                log.info("robot %d: the world is gone; stopping unless it is back in %.0f s", self._robot_id,
                         self._world_gone_s)  # fmt: skip
                self._world_gone = threading.Timer(self._world_gone_s, self._world_gone_for_good)
                self._world_gone.daemon = True
                self._world_gone.start()

    def _world_gone_for_good(self) -> None:
        log.info("robot %d: the world did not come back; stopping", self._robot_id)
        self.request_stop()

    # -- WorldLink -----------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop.set()
        self._started.set()  # wake a robot waiting for the start
        with self._cond:
            self._cond.notify_all()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0.0:
            self._stop.wait(duration_s)

    def wait_start(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self._stop.is_set():  # the stop event may be set without a word to us (a signal, the parent gone)
            if self._started.wait(max(0.0, min(STOP_POLL_S, deadline - time.monotonic()))):
                break
            if time.monotonic() >= deadline:
                return False
        return self._started.is_set() and not self._stop.is_set()

    def look(self, *, msg_id: int, timeout_s: float) -> LookReply:
        payload = messages.encode("look", robot_id=self._robot_id, msg_id=msg_id)
        got = self._ask(
            "look",
            self._keys.look(self._robot_id),
            payload,
            expect="snapshot",
            timeout_s=timeout_s,
            rtt_s=self.look_rtt_s,
        )
        if isinstance(got, Refusal | NoReply):
            return got
        try:
            points = messages.field_point_rows(got, "points_rel")
        except ProtocolError as exc:
            return NoReply(f"bad snapshot: {exc}")
        return Snapshot(msg_id=msg_id, points_rel=points)

    def move(
        self, *, msg_id: int, look_msg_id: int, displacement: tuple[float, float, float], case: str, timeout_s: float
    ) -> MoveReply:
        payload = messages.encode(
            "move",
            robot_id=self._robot_id,
            msg_id=msg_id,
            look_msg_id=look_msg_id,
            displacement=list(displacement),
            case=case,
        )
        key = self._keys.move(self._robot_id)
        got = self._ask("move", key, payload, expect="move_ack", timeout_s=timeout_s, rtt_s=self.move_rtt_s)
        if isinstance(got, Refusal | NoReply):
            return got
        duration_s = got.get("duration_s")
        if isinstance(duration_s, bool) or not isinstance(duration_s, int | float) or not 0.0 <= duration_s < 1e9:
            return NoReply(f"bad move_ack: duration_s {duration_s!r}")
        return Accepted(msg_id=msg_id, duration_s=float(duration_s))

    def _ask(
        self, what: str, key: str, payload: bytes, *, expect: str, timeout_s: float, rtt_s: array[float]
    ) -> messages.Message | Refusal | NoReply:
        """Query ``key`` (the robot's ``what`` request); the first reply decoded, its round trip in ``rtt_s``."""
        t0 = time.perf_counter()
        try:
            replies = self._session.get(key, payload=payload, timeout=timeout_s, consolidation=REQUEST_CONSOLIDATION)
            got = _first_reply(replies, expect=expect)
        except zenoh.ZError as exc:
            return NoReply(f"{what} failed: {exc}")
        rtt_s.append(time.perf_counter() - t0)
        return got

    def wait_move_end(self, *, msg_id: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            # In slices: the stop event may be set without a notification (a signal, the parent gone).
            while msg_id not in self._ended and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                self._cond.wait(min(left, STOP_POLL_S))
            return msg_id in self._ended

    def publish_decision(self, *, msg_id: int, look_msg_id: int, decision: dict[str, Any]) -> None:
        self._telemetry.put(
            messages.encode(
                "decision",
                robot_id=self._robot_id,
                msg_id=msg_id,
                look_msg_id=look_msg_id,
                frame="world_axes_at_robot",
                decision=decision,
            )
        )

    def close(self) -> None:
        """Undeclare the token first (the robot is leaving), then everything else."""
        with self._cond:
            if self._world_gone is not None:
                self._world_gone.cancel()
        entities: list[Any] = [self._token, self._telemetry, *self._subs]
        for entity in entities:
            try:
                entity.undeclare()
            except zenoh.ZError as exc:  # the session may already be closing
                log.debug("undeclare: %s", exc)
