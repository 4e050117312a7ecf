"""The live observer's loop: Zenoh callbacks fill a bounded inbox, one thread logs.

Callbacks (on Zenoh's threads) only copy the payload into :class:`Inbox`;
when it is full the oldest item is dropped and counted, so a slow observer
loses frames and never slows the world or the robots. :class:`LiveObserver`
runs on one thread (the process's main thread): it decodes, replays the
events into the :class:`~observer.recording.SwarmRecorder` and logs the
decisions the :class:`~observer.matching.DecisionMatcher` has matched.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

from gather3d import messages
from gather3d.errors import ProtocolError
from observer.matching import DecisionMatcher, Ready
from observer.recording import SwarmRecorder

log = logging.getLogger(__name__)

EVENT, TELEMETRY = "event", "telemetry"
_RUN_END = b"run_end"  # as the msgpack of an event's kind holds it


class Inbox:
    """A bounded FIFO of ``(channel, payload)``: at most ``capacity`` items and
    ``max_bytes`` of payload (a Look event carries every robot's position); a put
    into a full inbox drops the oldest items and counts them."""

    def __init__(self, capacity: int, *, max_bytes: int = 64 * 2**20) -> None:
        if capacity < 1 or max_bytes < 1:
            raise ValueError(f"inbox capacity and max_bytes must be >= 1, got {capacity}, {max_bytes}")
        self._items: deque[tuple[str, bytes]] = deque()
        self._kept: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()
        self.capacity = capacity
        self.max_bytes = max_bytes
        self._bytes = 0
        self.received = 0
        self.dropped = 0

    def put(self, channel: str, payload: bytes) -> None:
        with self._cond:
            self.received += 1
            if channel == EVENT and _RUN_END in payload:
                # The run's last event is what tells the observer to finish: it is never
                # dropped. Zenoh orders nothing across keys, so telemetry sent before it
                # may still arrive after it and would otherwise push it out.
                self._kept.append((channel, payload))
                self._cond.notify()
                return
            self._items.append((channel, payload))
            self._bytes += len(payload)
            while len(self._items) > 1 and (len(self._items) > self.capacity or self._bytes > self.max_bytes):
                _, old = self._items.popleft()
                self._bytes -= len(old)
                self.dropped += 1
            self._cond.notify()

    def take(self, *, timeout_s: float) -> list[tuple[str, bytes]]:
        """Everything queued (a kept ``run_end`` last), waiting up to ``timeout_s`` for something."""
        with self._cond:
            if not self._items and not self._kept:
                self._cond.wait(timeout_s)
            out = list(self._items) + self._kept
            self._items.clear()
            self._kept = []
            self._bytes = 0
            return out

    def empty(self) -> bool:
        with self._cond:
            return not self._items and not self._kept

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class LiveObserver:
    """Logs what arrives in ``inbox`` until ``stop`` is set or the run has ended."""

    def __init__(self, *, recorder: SwarmRecorder, matcher: DecisionMatcher, inbox: Inbox) -> None:
        self.recorder = recorder
        self.matcher = matcher
        self.inbox = inbox
        self.events = 0
        self.telemetry = 0
        self.malformed = 0
        self.logging_s = 0.0

    @property
    def ended(self) -> bool:
        return self.recorder.state.ended is not None

    def run(self, stop: threading.Event, *, poll_s: float = 0.1) -> None:
        """Log until ``stop`` is set, or the run has ended and no decision still waits for
        its telemetry (which travels apart from the events; it is waited for as long as
        the matcher's ``wait_s``)."""
        ended_at: float | None = None
        while not stop.is_set():
            now = time.monotonic()
            if self.ended:
                ended_at = now if ended_at is None else ended_at
                if not self.matcher.waiting or now - ended_at >= self.matcher.wait_s:
                    break
            batch = self.inbox.take(timeout_s=poll_s)
            t0 = time.perf_counter()
            for channel, payload in batch:
                self.handle(channel, payload, now_s=time.monotonic())
            self._log(self.matcher.expire(time.monotonic(), caught_up=self.inbox.empty()))
            self.logging_s += time.perf_counter() - t0
        self.finish()

    def handle(self, channel: str, payload: bytes, *, now_s: float = 0.0) -> None:
        """Decode one item and log it; a malformed one is counted and skipped."""
        try:
            msg = messages.decode(payload, expect=EVENT if channel == EVENT else "decision")
        except ProtocolError as exc:
            self.malformed += 1
            log.warning("skipping a malformed %s message: %s", channel, exc)
            return
        if channel == EVENT:
            event = msg.get("event")
            if not isinstance(event, dict) or not isinstance(event.get("seq"), int):
                self.malformed += 1
                return
            self.events += 1
            self.recorder.log_event(event)
            self._log(self.matcher.on_event(event, now_s=now_s))
        else:
            self.telemetry += 1
            self._log(self.matcher.on_telemetry(msg))

    def _log(self, ready: list[Ready]) -> None:
        for r in ready:
            self.recorder.log_decision(r.geometry, seq=r.seq, t_s=r.t_s)

    def finish(self) -> None:
        """Drain what is still queued, then log decisions whose telemetry never came."""
        for channel, payload in self.inbox.take(timeout_s=0.0):
            self.handle(channel, payload)
        self._log(self.matcher.flush())

    def stats(self) -> dict[str, Any]:
        state = self.recorder.state
        return {
            "received": self.inbox.received,
            "dropped": self.inbox.dropped,
            "events": self.events,
            "telemetry": self.telemetry,
            "malformed": self.malformed,
            "seq_gaps": state.seq_gaps,
            "frames": self.recorder.frames,
            "decisions_logged": self.recorder.decisions,
            **self.matcher.counts(),
            "logging_s": round(self.logging_s, 6),
            "ended": state.ended,
        }
