"""The world's publications leave its lock: queued under it, in order, and sent by their own thread.

The world's handlers run under :attr:`world.core.WorldCore.lock`. A Zenoh put
with congestion control BLOCK waits while the link's queue is full (a
congested or cut link: up to the link's ``wait_before_close``), and a put made
under the lock made every Look and Move of every robot wait as long. So the
core hands its publications (``move_end``, ``control``) to an :class:`Outbox`:
queuing appends to a deque and wakes the sender thread, which calls the real
:class:`~world.core.Sink` in the order queued (one thread: the order per key,
and across keys, is the order things happened under the lock). A stalled put
now stalls only the publications behind it, never a request.

The queue is bounded (:data:`CAPACITY_PER_ROBOT` per robot, at least
:data:`MIN_CAPACITY`): each robot has at most one move in flight, so only a
sender stalled for many robot timeouts fills it; a publication over the bound
is dropped and counted in :attr:`Outbox.dropped` (what that costs is in
docs/protocol.md, Congestion control). The event publications are not queued
here: the log's own thread (:mod:`world.logwriter`) publishes them, already
outside the lock. With ``threaded`` False (the sim engine: nobody waits on a
link) every call goes straight to the sink.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from world.core import Sink

log = logging.getLogger(__name__)

CAPACITY_PER_ROBOT = 4
MIN_CAPACITY = 1024
CLOSE_TIMEOUT_S = 5.0
"""How long :meth:`Outbox.close` waits for a stalled sender before the world exits without it."""


class Outbox:
    """``sink``'s publications, sent in order by a thread of their own (see the module docstring).

    Implements the :class:`~world.core.Sink` protocol: the core calls it as it
    would the sink, under its lock, and nothing here blocks.
    """

    def __init__(self, sink: Sink, *, n_robots: int, threaded: bool = True) -> None:
        self.live = sink.live
        self._sink = sink
        self._capacity = max(MIN_CAPACITY, CAPACITY_PER_ROBOT * n_robots)
        self._items: deque[Callable[[], None]] = deque()
        self._cond = threading.Condition()
        self._queued = 0
        self._sent = 0
        self._closing = False
        self.dropped = 0
        """Publications dropped because the queue was full (the sender stalled on a congested link)."""
        self.failed = 0
        """Publications whose put raised (a closing session): logged, the world goes on."""
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="world-outbox", daemon=True)
            self._thread.start()

    # -- the Sink protocol (called under the world's lock) ------------------------------------
    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        self._queue(lambda: self._sink.move_end(robot_id, msg_id, crashed=crashed))

    def control(self, command: str) -> None:
        self._queue(lambda: self._sink.control(command))

    def event(self, event: dict[str, Any]) -> None:
        self._sink.event(event)  # the log's thread calls this, outside the lock: no queue needed

    # -- the rest -------------------------------------------------------------------------------
    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until everything queued so far is sent; False if ``timeout_s`` passed first."""
        if self._thread is None:
            return True
        with self._cond:
            target = self._queued
            return self._cond.wait_for(lambda: self._sent >= target or not self._thread_alive(), timeout=timeout_s)

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
        """Send what is queued (waiting at most ``timeout_s``) and stop the thread; False if it had to be left."""
        sent = self.flush(timeout_s)
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None and sent:
            self._thread.join(timeout_s)
        if not sent:
            log.warning("%d publication(s) still unsent after %.0f s: a link is stalled", len(self._items), timeout_s)
        return sent

    def _thread_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _queue(self, send: Callable[[], None]) -> None:
        if self._thread is None:
            self._send(send)
            return
        with self._cond:
            if self._closing:
                return
            if len(self._items) >= self._capacity:
                self.dropped += 1
                if self.dropped == 1:
                    log.warning("the world's publication queue is full (%d): dropping publications", self._capacity)
                return
            self._items.append(send)
            self._queued += 1
            self._cond.notify_all()

    def _send(self, send: Callable[[], None]) -> None:
        try:
            send()
        except Exception as exc:  # the session may be closing: the robots also see the world's token go
            self.failed += 1
            if self.failed <= 3:
                log.warning("could not publish: %s", exc)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._items or self._closing)
                if not self._items:
                    return
                send = self._items.popleft()
            self._send(send)
            with self._cond:
                self._sent += 1
                self._cond.notify_all()
