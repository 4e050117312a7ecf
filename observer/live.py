"""The live observer's loop: Zenoh callbacks fill a bounded inbox, one thread logs.

Callbacks (on Zenoh's threads) only copy the payload into :class:`Inbox`;
when it is full the oldest item is dropped and counted, so a slow observer
loses frames and never slows the world or the robots. :class:`LiveObserver`
runs on one thread (the process's main thread): it checks each message
(:mod:`observer.untrusted`), replays the events into the
:class:`~observer.recording.SwarmRecorder` and logs the decisions the
:class:`~observer.matching.DecisionMatcher` has matched. A malformed message
is skipped and counted by category; an unexpected exception while handling
one is counted in ``internal_errors``: neither stops the loop.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

from gather3d.errors import ProtocolError
from gather3d.keys import RunKeys
from observer import untrusted
from observer.decisions import short
from observer.matching import DecisionMatcher, Ready
from observer.recording import SwarmRecorder
from observer.untrusted import Faults

log = logging.getLogger(__name__)

EVENT, TELEMETRY = "event", "telemetry"
"""Inbox channels: the world's events, and telemetry from a sender the caller does not know. Live
telemetry goes in on the channel of its key expression instead (``keys.telemetry(k)``), which names its robot."""
_RUN_END = b"run_end"  # as the msgpack of an event's kind holds it
STOP_DRAIN_S = 1.0
"""After a stop (SIGINT, SIGTERM, the world gone) the observer logs what is still queued for at most
this long and counts the rest as ``skipped_at_stop``: a run's orchestrator SIGKILLs it 2 s after SIGTERM,
and a killed observer leaves a recording without its footer."""
BUFFER_AGE_S = 1.0
"""The live recorder sends the rows it holds (:mod:`observer.columns`) once the oldest is this old (seconds):
a viewer watching the run lags by about this much, and the recording's chunks grow with the run's
data, not with its length in time as at the stream's own 0.2 s tick (docs/performance.md)."""
MAX_KEPT = 16
"""Payloads that may be ``run_end`` kept past the inbox's bounds; more (a flood of payloads that merely
contain the bytes ``run_end``) queue with the rest and may be dropped."""


class Inbox:
    """A bounded FIFO of ``(channel, payload)``: at most ``capacity`` items and
    ``max_bytes`` of payload (a Look event carries every robot's position); a put
    into a full inbox drops the oldest items and counts them. Up to :data:`MAX_KEPT`
    events that may be the run's ``run_end`` are never dropped."""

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
            if channel == EVENT and _RUN_END in payload and len(self._kept) < MAX_KEPT:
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
    """Logs what arrives in ``inbox`` until ``stop`` is set or the run has ended.

    ``keys`` (the run's) lets telemetry arrive on the channel of its key
    expression: the robot it names must be the one the message claims to be.
    ``faults`` counts what is refused or fails (shared with the Zenoh callbacks
    and the matcher); one is made when not given.
    """

    def __init__(
        self,
        *,
        recorder: SwarmRecorder,
        matcher: DecisionMatcher,
        inbox: Inbox,
        keys: RunKeys | None = None,
        faults: Faults | None = None,
    ) -> None:
        self.recorder = recorder
        self.matcher = matcher
        self.inbox = inbox
        self.keys = keys
        self.faults = faults if faults is not None else Faults()
        self.events = 0
        self.telemetry = 0
        self.logging_s = 0.0
        self.skipped_at_stop = 0

    @property
    def n_robots(self) -> int:
        return self.recorder.state.n_robots

    @property
    def malformed(self) -> int:
        """Messages refused, every category together."""
        return self.faults.counts()["malformed"]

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
            self._expire(time.monotonic())
            self.recorder.send_due()  # a viewer watching sees the rows held back at most ~BUFFER_AGE_S late
            self.logging_s += time.perf_counter() - t0
        self.finish(budget_s=STOP_DRAIN_S if stop.is_set() else None)

    def handle(self, channel: str, payload: bytes, *, now_s: float = 0.0) -> None:
        """Check one item and log it. Never raises: a malformed item is counted (``malformed_events``
        or ``malformed_telemetry``) and skipped before it changes anything; any other exception is
        counted in ``internal_errors`` (see :class:`~observer.untrusted.Faults`)."""
        category = "events" if channel == EVENT else "telemetry"
        try:
            if channel == EVENT:
                event = untrusted.event_message(payload, n_robots=self.n_robots)
            else:
                msg = untrusted.telemetry_message(payload, n_robots=self.n_robots, sender=self._sender(channel))
        except ProtocolError as exc:
            self.faults.refuse(category, exc)
            return
        except Exception as exc:  # a bug in the checks: this message is lost, the observer goes on
            self.faults.internal_error(f"checking {category}", exc)
            return
        try:
            if channel == EVENT:
                self.events += 1
                self.recorder.log_event(event)
                self._log(self.matcher.on_event(event, now_s=now_s))
            else:
                self.telemetry += 1
                self._log(self.matcher.on_telemetry(msg))
        except Exception as exc:  # checked input that still failed: a bug, counted
            self.faults.internal_error(f"handling {category}", exc)

    def _sender(self, channel: str) -> int | None:
        """The robot a telemetry channel names (None for :data:`TELEMETRY`, sender unknown)."""
        if channel == TELEMETRY:
            return None
        robot_id = None if self.keys is None else self.keys.robot_id_of(channel, n_robots=self.n_robots)
        if self.keys is None or robot_id is None or channel != self.keys.telemetry(robot_id):
            raise ProtocolError(f"telemetry on a key naming no robot of this run: {short(channel)}")
        return robot_id

    def _log(self, ready: list[Ready]) -> None:
        for r in ready:
            try:
                self.recorder.log_decision(r.geometry, seq=r.seq, t_s=r.t_s)
            except Exception as exc:
                self.faults.internal_error("logging a decision", exc)

    def _expire(self, now_s: float) -> None:
        try:
            self._log(self.matcher.expire(now_s, caught_up=self.inbox.empty()))
        except Exception as exc:  # the matcher counts its own per-decision failures: this is any other
            self.faults.internal_error("expiring decisions", exc)

    def finish(self, *, budget_s: float | None = None) -> None:
        """Drain what is still queued (for at most ``budget_s``, the rest counted in ``skipped_at_stop``),
        then log decisions whose telemetry never came."""
        deadline = None if budget_s is None else time.monotonic() + budget_s
        batch = self.inbox.take(timeout_s=0.0)
        for i, (channel, payload) in enumerate(batch):
            if deadline is not None and time.monotonic() >= deadline:
                self.skipped_at_stop = len(batch) - i
                log.warning("stopped with %d message(s) still queued: skipped (the observer was behind)",
                            self.skipped_at_stop)  # fmt: skip
                break
            self.handle(channel, payload)
        try:
            self._log(self.matcher.flush())
        except Exception as exc:
            self.faults.internal_error("flushing decisions", exc)
        try:
            self.recorder.flush()
        except Exception as exc:
            self.faults.internal_error("sending the buffered rows", exc)

    def stats(self) -> dict[str, Any]:
        """The figures of ``observer.json``: what was received, dropped, refused (``malformed`` in all
        and ``malformed_<category>``), failed (``internal_errors``) and logged."""
        state = self.recorder.state
        return {
            "received": self.inbox.received,
            "dropped": self.inbox.dropped,
            "skipped_at_stop": self.skipped_at_stop,
            "events": self.events,
            "telemetry": self.telemetry,
            **self.faults.counts(),
            "seq_gaps": state.seq_gaps,
            "frames": self.recorder.frames,
            "decisions_logged": self.recorder.decisions,
            **self.matcher.counts(),
            "logging_s": round(self.logging_s, 6),
            "ended": state.ended,
        }
