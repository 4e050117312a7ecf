"""The world's event log, written by its own thread so that no query waits for it.

Zenoh delivers a query's reply only when the queryable's callback returns
(measured: work done after ``query.reply`` inside the callback, even after
``query.drop()``, delays the reply by as long), and encoding a Look's
snapshot as JSON was the slowest part of a Look (about 0.2 ms for 100 robots:
CPython's float-to-text) while Looks logged it (now only with
``GATHER3D_LOG_SNAPSHOTS=1``, see :mod:`world.core`). So the world's handlers only *queue* events, under
the world's lock, in the order things happen; this thread numbers, encodes,
writes, flushes and publishes them in that order (:class:`~gather3d.eventlog.
EventLogWriter` flushes every line). :meth:`AsyncEventLog.flush` waits until
everything queued is on disk; :meth:`AsyncEventLog.close` drains and closes.
With ``threaded=False`` (the sim engine: no queries to keep waiting, and no
thread hand-off per event) every event is written at once, in the caller's thread.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.eventlog import Event, EventLogWriter

log = logging.getLogger(__name__)

_CLOSE = object()


def _plain(value: Any) -> Any:
    """Numpy arrays (kept as such while queued: converting is part of the cost we defer) to lists."""
    return value.tolist() if isinstance(value, np.ndarray) else value


class AsyncEventLog:
    """An append-only event log at ``path``; ``publish(event)`` (when given) is called for every line written."""

    def __init__(self, path: Path, *, publish: Callable[[Event], None] | None, threaded: bool = True) -> None:
        self._writer = EventLogWriter(path)
        self._publish = publish
        self._queue: queue.Queue[Any] = queue.Queue()
        self._closed = False
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="world-eventlog", daemon=True)
            self._thread.start()

    def put(self, kind: str, *, t_s: float, fields: dict[str, Any]) -> None:
        """Queue one event (written in the order queued). Ignored after :meth:`close`."""
        if self._closed:
            return
        if self._thread is None:
            self._write(kind, t_s, fields)
        else:
            self._queue.put((kind, t_s, fields))

    def flush(self) -> None:
        """Wait until every event queued so far is written and flushed."""
        self._queue.join()

    def close(self) -> None:
        """Write what is queued, stop the thread, close the file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._thread is None:
            self._writer.close()
            return
        self._queue.put(_CLOSE)
        self._thread.join()

    def _write(self, kind: str, t_s: float, fields: dict[str, Any]) -> None:
        try:
            event = self._writer.write(kind, t_s=t_s, **{k: _plain(v) for k, v in fields.items()})
        except (OSError, ValueError, TypeError):
            log.exception("could not write a %s event", kind)
            return
        if self._publish is None:
            return
        try:
            self._publish(event)
        except Exception:  # a failed live publication must not stop the record
            log.exception("could not publish a %s event", kind)

    def _run(self) -> None:
        try:
            while True:
                item = self._queue.get()
                try:
                    if item is _CLOSE:
                        return
                    self._write(*item)
                finally:
                    self._queue.task_done()
        finally:
            self._writer.close()
