"""The event log: the record of a run, one JSON object per line (``events.jsonl``).

Both engines write it and everything downstream (summary, observer's
``record``, ``report``, ``replay``) reads it. Every line holds ``seq`` (0, 1,
2, ... in write order), ``t_s`` (seconds since the run started: wall time for
the zenoh engine, simulated time for the sim engine), ``kind`` and the kind's
fields. Points are ``[x, y, z]`` in the world frame.

=============  ==============================================================
kind           fields
=============  ==============================================================
run_start      ``run_id``, ``config`` (the resolved run configuration),
               ``positions`` (initial, index = robot_id)
join           ``robot_id``
look           ``robot_id``, ``msg_id``, ``pos`` (the robot at that instant),
               ``tm`` (model time; no ``snapshot``: see below)
decision       ``robot_id``, ``msg_id``, ``look_msg_id``, ``case``,
               ``destination``, ``null_move``
move_start     ``robot_id``, ``msg_id``, ``from``, ``to`` (requested),
               ``stop_at`` (where it will really stop), ``requested_distance``,
               ``actual_distance``, ``truncated``, ``duration_s``, ``tm`` and
               ``t_end_m`` (model times of its start and end)
move_end       ``robot_id``, ``msg_id``, ``pos``, ``distance``
crash          ``robot_id``, ``pos``, ``cause`` (``plan`` or ``killed``),
               ``mid_move``
rejected       ``robot_id`` (or null), ``code``, ``reason``
gathered       ``point``
run_end        ``reason`` (``gathered``, ``time_limit``, ``stopped``)
=============  ==============================================================

``tm`` and ``t_end_m`` are the world's model times (``t_s`` is model time
minus the start time, which rounds): a Look's snapshot is not logged but
rebuilt exactly from them and the motion events by :mod:`gather3d.replay`,
the one reader of snapshots. Logs written before (a ``look`` carrying
``snapshot``, the positions in the order served) still read: that snapshot
is used.

A writer flushes every line as it goes, so a killed process loses at most the
line it was writing; the reader skips a torn last line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import orjson

from gather3d.errors import ConfigError

EVENT_KINDS = frozenset(
    {"run_start", "join", "look", "decision", "move_start", "move_end", "crash", "rejected", "gathered", "run_end"}
)
EVENTS_FILE = "events.jsonl"

Event = dict[str, Any]


class EventLogWriter:
    """Appends events to a JSON Lines file, numbering and flushing each one."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[bytes] = path.open("ab")
        self._seq = 0

    def write(self, kind: str, *, t_s: float, **fields: Any) -> Event:
        """Append one event and flush it; returns the event as written."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}")
        if not math.isfinite(t_s):
            raise ValueError(f"event time must be finite, got {t_s!r}")
        event: Event = {"seq": self._seq, "t_s": t_s, "kind": kind, **fields}
        # orjson: the stdlib encoder's float-to-text made a 100-robot Look's line
        # ~0.2 ms, the slowest part of a Look. orjson writes NaN and infinities
        # as null, so a line holding a null value is encoded again by the stdlib
        # (allow_nan=False) to refuse them; null values are rare (rejected messages).
        line = orjson.dumps(event, option=orjson.OPT_SERIALIZE_NUMPY)
        if b":null" in line or b"[null" in line or b",null" in line:
            json.dumps(event, allow_nan=False, default=_numpy_default)
        self._file.write(line + b"\n")
        self._file.flush()
        self._seq += 1
        return event

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> EventLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _numpy_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def read_events(path: Path) -> Iterator[Event]:
    """Events of a log in order, read line by line (memory independent of the log's length).

    A torn last line (a writer killed mid-line: no final newline) is skipped;
    a malformed line elsewhere raises ConfigError naming the file and line.
    """
    if not path.exists():
        raise ConfigError(f"no event log at {path}")
    with path.open("rb") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                event = orjson.loads(line)
            except orjson.JSONDecodeError as exc:
                if not line.endswith(b"\n"):  # only the last line can lack its newline
                    return
                raise ConfigError(f"{path}:{lineno}: not a JSON event ({exc})") from None
            if not isinstance(event, dict) or event.get("kind") not in EVENT_KINDS:
                raise ConfigError(f"{path}:{lineno}: not a gather3d event")
            yield event
