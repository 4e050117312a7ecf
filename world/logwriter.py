"""The world's event log, written by its own thread so that no query waits for it.

Zenoh delivers a query's reply only when the queryable's callback returns
(measured: work done after ``query.reply`` inside the callback, even after
``query.drop()``, delays the reply by as long). So the world's handlers only
*queue* events, under the world's lock, in the order things happen: a queued
event is appended to a deque, which wakes nobody. This thread wakes every
:data:`BATCH_S` (or at once when someone waits in :meth:`AsyncEventLog.flush`),
and encodes, writes, flushes and publishes everything queued since, in order;
a burst of Looks costs it one wake-up, not one per reply (waking it on every
reply added about a quarter of a bare query's time to each Look). A killed
world loses at most the last batch. :meth:`AsyncEventLog.flush` waits until
everything queued is on disk; :meth:`AsyncEventLog.close` drains and closes.
With ``threaded=False`` (the sim engine: no queries to keep waiting) every
event is encoded at once, in the caller's thread, and the file is flushed by
:meth:`~AsyncEventLog.flush` and :meth:`~AsyncEventLog.close` only.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gather3d.errors import LogError
from gather3d.eventlog import EventLogWriter
from gather3d.events import Event

log = logging.getLogger(__name__)

BATCH_S = 0.005
"""The longest an event waits in the queue before the log thread writes it (and publishes it live)."""


class AsyncEventLog:
    """An append-only event log at ``path``; ``publish(event)`` (when given) is called for every event written."""

    def __init__(self, path: Path, *, publish: Callable[[Event], None] | None, threaded: bool = True) -> None:
        self._writer = EventLogWriter(path, flush_each=False)
        self._publish = publish
        self._items: deque[tuple[str, float, dict[str, Any]]] = deque()
        self._queued = 0  # events queued so far (puts are serialised by the caller's lock)
        self._written = 0  # events the thread has written and flushed
        self._done = threading.Condition()
        self._kick = threading.Event()
        self._closing = False
        self._closed = False
        self.failure: str | None = None
        """The first write that failed (the log has a hole from there on): the run must fail loudly."""
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="world-eventlog", daemon=True)
            self._thread.start()

    def put(self, kind: str, *, t_s: float, fields: dict[str, Any]) -> None:
        """Queue one event (written in the order queued). Ignored after :meth:`close`."""
        if self._closing:
            return
        if self._thread is None:
            self._write(kind, t_s, fields)
            return
        self._items.append((kind, t_s, fields))
        self._queued += 1

    def put_records(self, records: list[list[Any]], *, events: int, placed: dict[int, list[float]]) -> None:
        """Write records built elsewhere (:meth:`gather3d.eventlog.EventLogWriter.append_records`), at once:
        only for a log written in the caller's thread (the sim engine); a failed write is raised (LogError)."""
        if self._thread is not None:
            raise RuntimeError("records are written at once only by a log without its own thread")
        if self._closing:
            return
        try:
            self._writer.append_records(records, events=events, placed=placed)
        except (OSError, ValueError, TypeError) as exc:
            self._failed(f"could not write {events} events: {exc}")

    @property
    def writer(self) -> EventLogWriter:
        """The writer underneath (its positions are where the log leaves the robots)."""
        return self._writer

    def flush(self) -> None:
        """Wait until every event queued so far is written and flushed."""
        if self._thread is None:
            try:
                self._writer.flush()
            except OSError as exc:
                self._failed(f"could not flush the event log: {exc}")
            return
        target = self._queued
        with self._done:
            self._kick.set()
            self._done.wait_for(lambda: self._written >= target or not self._thread_alive())

    def close(self) -> None:
        """Write what is queued, stop the thread, close the file; safe to call twice."""
        if self._closed:
            return
        self._closing = True
        if self._thread is not None:
            self._kick.set()
            self._thread.join()
        self._closed = True
        try:
            self._writer.close()
        except OSError as exc:
            self._failed(f"could not close the event log: {exc}")

    def _thread_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _write(self, kind: str, t_s: float, fields: dict[str, Any]) -> None:
        try:
            if self._publish is None:
                self._writer.append(kind, t_s, fields)
                return
            event = self._writer.write(kind, t_s=t_s, **fields)
        except (OSError, ValueError, TypeError) as exc:
            self._failed(f"could not write a {kind} event: {exc}")
            return
        try:
            self._publish(event)
        except Exception:  # a failed live publication must not stop the record
            log.exception("could not publish a %s event", kind)

    def _failed(self, reason: str) -> None:
        """A write failed: remembered (the first), logged; in the caller's thread (the sim), raised."""
        if self.failure is None:
            self.failure = reason
            log.error("%s: the event log has a hole from here on", reason)
        if self._thread is None:
            raise LogError(reason)

    def _drain(self) -> None:
        wrote = 0
        while self._items:
            self._write(*self._items.popleft())
            wrote += 1
        if wrote:
            try:
                self._writer.flush()
            except OSError as exc:
                self._failed(f"could not flush the event log: {exc}")
        with self._done:
            self._written += wrote
            self._done.notify_all()

    def _run(self) -> None:
        while True:
            self._kick.wait(BATCH_S)
            self._kick.clear()
            closing = self._closing  # read before draining: whatever was queued before close is written
            self._drain()
            if closing:
                return
