"""Where a Look's time goes inside the world process: per-query timestamps, for the benchmarks.

Set :data:`LOOK_TIMES_ENV` to a file path in the environment of ``python -m
world`` (``gather3d run`` passes its environment on) and the world wraps its
Look queryable's callback in a :class:`LookTimer`: for every Look query it
records, on the system-wide monotonic clock (``time.monotonic``, the same in
every process of the machine, so a prober can line its own send and receive
times up with them):

- ``arrived``: the callback began (Zenoh's thread got the query and the GIL);
- ``locked``: the world's lock was free (the timer takes and releases it once
  before the handler takes it: the time between is the wait for the lock);
- ``replied``: the handler called ``respond`` (its work done, under the lock): the reply
  leaves then, and a robot, which reads the first reply, may hold it before ``done``;
- ``done``: the callback returned (Zenoh sends the query's final then).

The records are written as JSON (``{"robot_id": [...], "arrived": [...],
...}``) when the world stops (:meth:`LookTimer.write`); at most
:data:`MAX_RECORDS` are kept. Unset (every real run), nothing is wrapped.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from world.core import Respond

LOOK_TIMES_ENV = "GATHER3D_LOOK_TIMES"
MAX_RECORDS = 500_000
FIELDS = ("robot_id", "arrived", "locked", "replied", "done", "is_move")

LookHandler = Callable[[int | None, bytes, Respond], None]


class LookTimer:
    """Timestamps of each Look query served through :meth:`wrap` (see the module docstring)."""

    def __init__(self, lock: threading.Lock) -> None:
        self._lock = lock
        self._records: list[tuple[int, float, float, float, float, bool]] = []

    def wrap(self, handler: LookHandler, *, is_move: bool = False) -> LookHandler:
        """``handler`` (the world's ``handle_look``, or ``handle_move`` with ``is_move``), timed."""

        def timed(robot_id: int | None, payload: bytes, respond: Respond) -> None:
            arrived = time.monotonic()
            with self._lock:
                locked = time.monotonic()
            replied = [0.0]

            def respond_timed(ok: bool, data: bytes) -> None:
                replied[0] = time.monotonic()
                respond(ok, data)

            handler(robot_id, payload, respond_timed)
            done = time.monotonic()
            if len(self._records) < MAX_RECORDS:
                self._records.append((-1 if robot_id is None else robot_id, arrived, locked, replied[0], done, is_move))

        return timed

    def write(self, path: Path) -> None:
        """The records so far, as JSON columns, to ``path``."""
        records = list(self._records)  # a callback still running may append meanwhile
        columns = {name: [r[i] for r in records] for i, name in enumerate(FIELDS)}
        path.write_text(json.dumps(columns), encoding="utf-8")


def timer_from_env(lock: threading.Lock) -> tuple[LookTimer, Path] | None:
    """A :class:`LookTimer` on ``lock`` and the file to write it to, when :data:`LOOK_TIMES_ENV` is set."""
    path = os.environ.get(LOOK_TIMES_ENV)
    return None if not path else (LookTimer(lock), Path(path))
