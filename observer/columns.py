"""Temporal rows held per entity and sent to Rerun as columns: few chunks, memory bounded.

An open Rerun file sink keeps metadata of every chunk it has written (the manifest of
the file's footer, some hundreds of bytes to kilobytes a chunk) until it closes, and
``rr.log`` makes chunks by wall time (the batcher's 200 ms tick): a long ``record``
wrote one chunk per entity and tick, so its memory grew with the run's length
(docs/performance.md, "record in bounded memory"). :class:`ColumnBuffer` holds rows
as plain arrays and sends them with ``send_columns``: one chunk for each run of
consecutive rows of an entity with the same fields, at most ``max_rows`` rows an
entity, and, when all entities together hold ``max_buffered_rows`` rows or
``max_buffered_bytes`` bytes, the rows of the entity holding the most: so the chunks (and
the sink's metadata) grow with the data, not the time, and the buffer's memory is bounded.

Rows of one entity are sent in the order they were added (one Rerun row id after the
other, as ``rr.log`` gives them), and a direct ``rr.log`` to an entity must come after
its buffered rows: call :meth:`ColumnBuffer.send` for that entity (and its children,
for a recursive clear) first. Every call must come from one thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

MAX_ROWS = 4096
"""An entity's buffered rows are sent once it holds this many."""
MAX_BUFFERED_ROWS = 16384
"""When all entities together hold this many rows, the largest entity's are sent."""
MAX_BUFFERED_BYTES = 32 << 20
"""When all entities' rows together hold about this many bytes, the largest entity's are sent."""
_ITEM_BYTES = 64
"""What a list item (a label, a strip) is counted for, besides a string's characters."""


@dataclass
class _Row:
    seq: int | None
    t_s: float
    fields: dict[str, Any]


@dataclass
class _Entity:
    archetype: Any
    rows: list[_Row] = field(default_factory=list)
    nbytes: int = 0


class ColumnBuffer:
    """Rows added with :meth:`add`, sent to ``rec`` as columns (see the module docstring).

    ``max_age_s``: when given, everything is sent once the oldest buffered row is that many
    seconds old (by ``clock``), checked in :meth:`add` and :meth:`send_due`, so that a viewer
    watching a live recording lags by about that much; ``None`` sends by size alone.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        max_rows: int = MAX_ROWS,
        max_buffered_rows: int = MAX_BUFFERED_ROWS,
        max_buffered_bytes: int = MAX_BUFFERED_BYTES,
        max_age_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.rec = rec
        self.max_rows = max_rows
        self.max_buffered_rows = max_buffered_rows
        self.max_buffered_bytes = max_buffered_bytes
        self.max_age_s = max_age_s
        self.clock = clock
        self.chunks_sent = 0
        self._entities: dict[str, _Entity] = {}
        self._buffered = 0
        self._buffered_bytes = 0
        self._oldest_s: float | None = None

    def add(self, entity_path: str, archetype: Any, *, seq: int | None, t_s: float, **fields: Any) -> None:
        """Buffer one row of ``archetype`` (``rr.Points3D``...) at ``t_s`` on ``time`` and ``seq`` on
        ``seq`` (``None``: on ``time`` alone). Each field is the row's instances as an array or a list
        (``positions=`` an (n, 3) array, ``labels=`` n strings, ``fill_mode=`` one name...)."""
        entity = self._entities.get(entity_path)
        if entity is None or entity.archetype is not archetype:
            self.send(entity_path)
            entity = self._entities.setdefault(entity_path, _Entity(archetype))
            entity.archetype = archetype
        entity.rows.append(_Row(seq, t_s, fields))
        nbytes = sum(_nbytes(v) for v in fields.values())
        entity.nbytes += nbytes
        self._buffered += 1
        self._buffered_bytes += nbytes
        if self._oldest_s is None:
            self._oldest_s = self.clock()
        if len(entity.rows) >= self.max_rows:
            self.send(entity_path)
        if self._buffered >= self.max_buffered_rows:
            self._send_largest(key=lambda e: len(e.rows))
        elif self._buffered_bytes >= self.max_buffered_bytes:
            self._send_largest(key=lambda e: e.nbytes)
        self.send_due()

    def _send_largest(self, *, key: Callable[[_Entity], int]) -> None:
        """Send the rows of the entity that holds the most (by ``key``): a large chunk, not one per entity."""
        path = max(self._entities, key=lambda p: key(self._entities[p]))
        self._send_entity(path, self._entities[path])

    def send_due(self) -> None:
        """Send everything if the oldest buffered row is older than ``max_age_s``."""
        if (
            self.max_age_s is not None
            and self._oldest_s is not None
            and self.clock() - self._oldest_s >= self.max_age_s
        ):
            self.send_all()

    def send(self, entity_path: str, *, with_children: bool = False) -> None:
        """Send the rows buffered for ``entity_path`` (and for the entities under it when ``with_children``)."""
        paths = [entity_path] if entity_path in self._entities else []
        if with_children:
            prefix = entity_path.rstrip("/") + "/"
            paths += [p for p in self._entities if p.startswith(prefix)]
        for path in paths:
            self._send_entity(path, self._entities[path])

    def send_all(self) -> None:
        """Send every buffered row."""
        for path, entity in self._entities.items():
            self._send_entity(path, entity)
        self._oldest_s = None

    def _send_entity(self, path: str, entity: _Entity) -> None:
        rows, entity.rows = entity.rows, []
        self._buffered -= len(rows)
        self._buffered_bytes -= entity.nbytes
        entity.nbytes = 0
        start = 0
        for end in range(1, len(rows) + 1):
            if end == len(rows) or _shape(rows[end]) != _shape(rows[start]):
                self._send_run(path, entity.archetype, rows[start:end])
                start = end
        if self._buffered == 0:
            self._oldest_s = None

    def _send_run(self, path: str, archetype: Any, rows: Sequence[_Row]) -> None:
        """One ``send_columns`` (one chunk) for consecutive rows with the same fields and timelines."""
        indexes = []
        if rows[0].seq is not None:
            indexes.append(rr.TimeColumn("seq", sequence=[row.seq or 0 for row in rows]))  # all set in a run
        indexes.append(rr.TimeColumn("time", duration=[row.t_s for row in rows]))
        columns: list[Any] = []
        for name in rows[0].fields:
            values = [row.fields[name] for row in rows]
            lengths = [len(v) for v in values]
            if all(isinstance(v, np.ndarray) for v in values):
                data: Any = np.concatenate(values)
            else:
                data = [item for v in values for item in v]
            columns += archetype.columns(**{name: data}).partition(lengths)
        self.rec.send_columns(path, indexes=indexes, columns=columns)
        self.chunks_sent += 1


def _nbytes(value: Any) -> int:
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    return sum(_ITEM_BYTES + (len(item) if isinstance(item, str) else _nbytes(item)) for item in value)


def _shape(row: _Row) -> tuple[bool, tuple[str, ...]]:
    return row.seq is not None, tuple(row.fields)
