"""The event log on disk: a compact binary file of the events of :mod:`gather3d.events`.

Both engines write it (``events.msgpack`` in the run directory) and everything
downstream (summary, observer's ``record``, ``report``, ``replay``, ``gather3d
events``, which prints it as JSON Lines) reads it through :func:`read_events`,
which yields the events as maps, one at a time (memory independent of the
log's length).

Format: a stream of msgpack values. The first is the header
``{"format": "gather3d-events", "version": 2}``; every other is one record,
an array ``[code, t_s, v1, v2, ...]`` holding the values of the kind's fields
in the schema's order (``seq`` is not stored: it is the record's index), then,
if the event has any of the kind's optional fields, a map of them. A Move's
``decision`` and ``move_start`` (written together by the world, at one
instant) are stored as one record of code :data:`MOVE_CODE`, from which both
events are rebuilt exactly (the decision's ``destination`` is the move's
``to``, ``duration_s`` is ``t_end_m - tm`` as the world computes it). A
robot Looks and Moves standing still, where the log's last ``run_start``,
``move_end`` or ``crash`` put it, so a ``look`` and a move whose ``pos`` or
``from`` is that position, bit for bit, leave it out (codes
:data:`LOOK_HERE_CODE`, :data:`MOVE_HERE_CODE`; the reader puts it back from
:class:`RobotPositions`); the writer checks, and stores a position that is
not there. Floats are stored as float64, so a log reads back bit for bit. A
robot cycle (``look``, ``decision``, ``move_start``, ``move_end``) takes
about 200 bytes, whatever the number of robots. Version 1 logs (every
position stored: about 260 bytes a cycle) still read, but are not appended to.

Crash consistency: a writer killed mid-record leaves a torn last record; the
reader detects it (the stream ends inside a value) and skips it. Malformed data
anywhere else is a :class:`~gather3d.errors.ConfigError` naming the file and
the record. Non-finite numbers are refused at writing (ValueError), so they
never reach a log.

Logs written before this format (``events.jsonl``: one JSON object per line,
carrying ``seq``) still read: :func:`read_events` takes either and
:func:`events_path` finds whichever a run directory holds.
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgpack
import numpy as np
import orjson

from gather3d.errors import ConfigError
from gather3d.events import BY_CODE, BY_NAME, EVENT_KINDS, Event, Kind, kind_of
from gather3d.motion import same_bits

EVENTS_FILE = "events.msgpack"
LEGACY_EVENTS_FILE = "events.jsonl"
FORMAT = "gather3d-events"
VERSION = 2
HEADER = {"format": FORMAT, "version": VERSION}
READS_VERSIONS = (1, 2)
"""Version 1 logs (before looks and moves left out the position the log already holds) read as well."""
MOVE_CODE = 11
"""The record of a ``decision`` and its ``move_start`` together."""
LOOK_HERE_CODE = 14
"""A ``look`` whose ``pos`` is where the log has the robot (version 2): ``pos`` is not stored."""
MOVE_HERE_CODE = 15
"""A :data:`MOVE_CODE` record whose ``from`` is where the log has the robot (version 2): not stored."""

_MOVE_FIELDS = (
    "robot_id",
    "msg_id",
    "look_msg_id",
    "case",
    "null_move",
    "from",
    "to",
    "stop_at",
    "requested_distance",
    "actual_distance",
    "truncated",
    "tm",
    "t_end_m",
)
_move_values = operator.itemgetter(*_MOVE_FIELDS)
_LOOK_POS = 4  # where ``pos`` sits in a look record: [code, t_s, robot_id, msg_id, pos, tm, ...]
_MOVE_FROM = 2 + _MOVE_FIELDS.index("from")


class RobotPositions:
    """Where each robot stands according to the events so far: the ``run_start`` positions, then each
    ``move_end`` and ``crash`` position (world frame, the logged floats themselves).

    A robot Looks and Moves only while it stands still (the world refuses a Look while it moves,
    and a Move answers the robot's latest Look), so a ``look``'s ``pos`` and a ``move_start``'s
    ``from`` are this position: version 2 of the log stores them only when they are not (which the
    world never logs, but the writer checks rather than assumes). The writer and the readers keep
    one each, fed the same events in the same order.
    """

    def __init__(self) -> None:
        self._at: list[list[float] | None] = []  # None: a position the log gave as no point (damage)

    def observe(self, kind: str, fields: dict[str, Any]) -> None:
        """Take in one event (``kind`` and its fields, as written or as read; a read one is untrusted:
        a position that is no point leaves the robot unplaced, so what leaves it out is unreadable)."""
        if kind == "move_end" or kind == "crash":
            robot_id = fields.get("robot_id")
            if type(robot_id) is int and 0 <= robot_id < len(self._at):
                self._at[robot_id] = _point_or_none(fields.get("pos"))
        elif kind == "run_start":
            positions = fields.get("positions")
            self._at = [_point_or_none(p) for p in positions] if isinstance(positions, list) else []

    def holds(self, robot_id: Any, point: Any) -> bool:
        """Whether ``point`` is bit for bit where the robot stands (``-0.0`` is not ``0.0`` here)."""
        if type(robot_id) is not int or not 0 <= robot_id < len(self._at):
            return False
        here = self._at[robot_id]
        if here is None:
            return False
        try:
            x, y, z = point
            return same_bits(x, y, z, *here)
        except (TypeError, ValueError):  # not three numbers
            return False

    def place(self, robot_id: int, point: list[float]) -> None:
        """Robot ``robot_id`` now stands at ``point`` (a record that placed it, written elsewhere)."""
        self._at[robot_id] = list(point)

    def at(self, robot_id: Any) -> list[float]:
        """A copy of where the robot stands; ValueError for a robot the log has not placed."""
        here = self._at[robot_id] if type(robot_id) is int and 0 <= robot_id < len(self._at) else None
        if here is None:
            raise ValueError(f"a record that leaves out where robot {robot_id!r} is, before the log placed it")
        return list(here)


def _point_or_none(value: Any) -> list[float] | None:
    if isinstance(value, list | tuple) and len(value) == 3:
        return list(value)
    return None


_FLOATY = frozenset({"time", "float", "point", "points", "positions"})


@dataclass(frozen=True)
class _Layout:
    """A kind's fields as the writer needs them: stored names, the numeric ones, the optional ones."""

    names: tuple[str, ...]
    floaty: tuple[str, ...]
    optional: tuple[str, ...]
    allowed: frozenset[str]
    values: Callable[[dict[str, Any]], tuple[Any, ...]]
    """The stored fields' values of an event's map, in order (KeyError for a missing one)."""


def _values_of(names: tuple[str, ...]) -> Callable[[dict[str, Any]], tuple[Any, ...]]:
    if len(names) == 1:  # itemgetter of one name returns the value itself, not a tuple of it
        (name,) = names
        return lambda fields: (fields[name],)
    return operator.itemgetter(*names)


_LAYOUTS = {
    k.name: _Layout(
        names=k.names,
        floaty=tuple(name for name, tag in k.fields if tag in _FLOATY),
        optional=tuple(name for name, _ in k.optional),
        allowed=frozenset(k.names) | {name for name, _ in k.optional},
        values=_values_of(k.names),
    )
    for k in BY_NAME.values()
}


def events_path(run_dir: Path) -> Path:
    """The event log of a run directory: ``events.msgpack``, else an older ``events.jsonl``, else
    the path ``events.msgpack`` would have (reading it then says there is no log)."""
    path = run_dir / EVENTS_FILE
    if not path.exists() and (run_dir / LEGACY_EVENTS_FILE).exists():
        return run_dir / LEGACY_EVENTS_FILE
    return path


def has_log(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds an event log (of either format)."""
    return (run_dir / EVENTS_FILE).exists() or (run_dir / LEGACY_EVENTS_FILE).exists()


def _check_finite(value: Any, name: str) -> None:
    """ValueError unless ``value`` (a number, a point or a list of points) is made of finite numbers."""
    try:
        if isinstance(value, int | float):
            ok = math.isfinite(value)
        elif isinstance(value, np.ndarray) or (len(value) and not isinstance(value[0], int | float)):
            ok = bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))
        else:  # a point: a sum of finite numbers is finite (fsum raises when it would overflow)
            ok = math.isfinite(math.fsum(value))
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be finite numbers, got {value!r}")


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


def _plain_or_fail(value: Any) -> Any:
    """What msgpack cannot pack itself: numpy arrays and scalars, as lists and Python numbers."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} cannot be logged")


class EventLogWriter:
    """Appends events to a binary log (a new file, or one this format already holds).

    ``flush_each``: flush after every event (a killed process then loses at most
    the event it was writing); otherwise :meth:`flush` decides (the world's log
    thread flushes whenever its queue is empty, the sim engine at the end).
    """

    def __init__(self, path: Path, *, flush_each: bool = True) -> None:
        self.path = path
        self._seq = 0
        self._positions = RobotPositions()
        if path.exists() and path.stat().st_size > 0 and path.suffix != ".jsonl":
            with path.open("rb") as f:
                _, header = _unpacker(f)
            if isinstance(header, dict) and _header_refusal(header) is None:
                _check_appendable(path, header)
        if path.exists() and path.stat().st_size > 0:
            for event in read_events(path):  # appending (a restarted world): where the log left the robots
                self._positions.observe(event["kind"], event)
                self._seq += 1
        new = not path.exists() or path.stat().st_size == 0
        self._file: IO[bytes] = path.open("ab")
        self._packer = msgpack.Packer(use_bin_type=True, default=_plain_or_fail)
        self._flush_each = flush_each
        self._pending: tuple[float, dict[str, Any]] | None = None  # a decision waiting for its move_start
        if new:
            self._file.write(self._packer.pack(HEADER))
            self._file.flush()

    @property
    def count(self) -> int:
        """Events written so far (the next event's ``seq``)."""
        return self._seq

    def write(self, kind: str, *, t_s: float, **fields: Any) -> Event:
        """Append one event; returns it as a reader will see it (``seq``, ``t_s``, ``kind``, fields)."""
        seq = self.append(kind, t_s, fields)
        return {"seq": seq, "t_s": t_s, "kind": kind, **{k: _plain(v) for k, v in fields.items()}}

    def append(self, kind: str, t_s: float, fields: dict[str, Any]) -> int:
        """Append one event given as a map of its fields; returns its ``seq``.

        ValueError (nothing written) for an unknown kind, a missing or unknown
        field, or a number that is not finite.
        """
        spec = kind_of(kind)
        if not math.isfinite(t_s):
            raise ValueError(f"event time must be finite, got {t_s!r}")
        record = self._record(spec, t_s, fields)
        if self._pending is not None:
            d_t, decision = self._pending
            if (
                kind == "move_start"
                and t_s == d_t
                and fields["robot_id"] == decision["robot_id"]
                and fields["msg_id"] == decision["msg_id"]
                and list(fields["to"]) == list(decision["destination"])
                and fields["duration_s"] == fields["t_end_m"] - fields["tm"]
            ):
                self._pending = None
                move = [MOVE_CODE, t_s, *_move_values({**decision, **fields})]
                if self._positions.holds(move[2], move[_MOVE_FROM]):
                    del move[_MOVE_FROM]
                    move[0] = MOVE_HERE_CODE
                self._emit(move)
                self._seq += 1
                return self._seq - 1
            self._emit_pending()
        if kind == "decision":
            self._pending = (t_s, fields)
        else:
            if kind == "look" and self._positions.holds(record[2], record[_LOOK_POS]):
                del record[_LOOK_POS]
                record[0] = LOOK_HERE_CODE
            self._emit(record)
            self._positions.observe(kind, fields)
        self._seq += 1
        return self._seq - 1

    def append_records(self, records: list[list[Any]], *, events: int, placed: dict[int, list[float]]) -> None:
        """Append records already in this format's layout (the sim's compiled pass builds them: ``look``,
        the move's record, ``move_end``, each compacted as :meth:`append` would), holding ``events`` events;
        ``placed``: where their ``move_end`` records left robots (the positions the next records leave out).

        The caller vouches for the records (their numbers finite, their compaction against where this
        writer has the robots): they are packed as they are.
        """
        self._emit_pending()
        pack = self._packer.pack
        self._file.write(b"".join([pack(record) for record in records]))
        if self._flush_each:
            self._file.flush()
        self._seq += events
        for robot_id, point in placed.items():
            self._positions.place(robot_id, point)

    @property
    def positions(self) -> RobotPositions:
        """Where the records so far leave each robot (read by the sim's compiled pass, which continues them)."""
        return self._positions

    def flush(self) -> None:
        """Everything appended so far on disk (a decision still waiting for its move is written alone)."""
        self._emit_pending()
        self._file.flush()

    def close(self) -> None:
        """Flush and close; the file is closed even when the flush fails (which is raised: OSError)."""
        if self._file.closed:
            return
        try:
            self.flush()
        finally:
            try:
                self._file.close()
            except OSError:
                self._file.raw.close()  # type: ignore[attr-defined]  # the buffer could not be written out
                raise

    def __enter__(self) -> EventLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _record(self, spec: Kind, t_s: float, fields: dict[str, Any]) -> list[Any]:
        layout = _LAYOUTS[spec.name]
        try:
            record = [spec.code, t_s, *layout.values(fields)]
        except KeyError as exc:
            raise ValueError(f"{spec.name} event without {exc.args[0]!r}") from None
        if len(fields) != len(layout.names):
            unknown = set(fields) - layout.allowed
            if unknown:
                raise ValueError(f"{spec.name} event with unknown fields {sorted(unknown)}")
            extra = {name: fields[name] for name in layout.optional if fields.get(name) is not None}
            for name in extra:
                _check_finite(extra[name], f"{spec.name} {name}")
            if extra:
                record.append(extra)
        # One sum over every number: NaN or an infinity anywhere makes it non-finite (a finite
        # overflow, near 1e308, is told apart by checking each value).
        total = 0.0
        try:
            for name in layout.floaty:
                value = fields[name]
                if value is None:
                    continue
                total += value if type(value) is float else math.fsum(value)
        except (TypeError, ValueError, OverflowError):
            total = math.nan
        if not math.isfinite(total):
            for name in layout.floaty:
                if fields[name] is not None:
                    _check_finite(fields[name], f"{spec.name} {name}")
        return record

    def _emit_pending(self) -> None:
        if self._pending is not None:
            t_s, decision = self._pending
            self._pending = None
            self._emit(self._record(BY_NAME["decision"], t_s, decision))

    def _emit(self, record: list[Any]) -> None:
        self._file.write(self._packer.pack(record))
        if self._flush_each:
            self._file.flush()


@dataclass(frozen=True)
class Unreadable:
    """A part of a log that is not an event: ``where`` (file and record or line), ``reason``;
    ``fatal``: nothing after it can be read (a binary stream that lost its framing)."""

    where: str
    reason: str
    fatal: bool = False


Progress = Callable[[int, int], None]
"""``progress(bytes_read, bytes_total)``, called every :data:`PROGRESS_EVERY` events."""
PROGRESS_EVERY = 500


def read_events(path: Path, *, progress: Progress | None = None) -> Iterator[Event]:
    """Events of a log in order, one at a time (memory independent of the log's length).

    Takes the binary format or an older JSON Lines log (``*.jsonl``). A torn
    last record (a writer killed mid-record) is skipped; anything else that is
    not an event raises ConfigError naming the file and the record.
    """
    for item in scan_events(path, progress=progress):
        if isinstance(item, Unreadable):
            raise ConfigError(f"{item.where}: {item.reason}")
        yield item


def scan_events(
    path: Path, *, progress: Progress | None = None, max_record_bytes: int | None = None
) -> Iterator[Event | Unreadable]:
    """Like :func:`read_events`, but what is not an event is yielded as :class:`Unreadable` and the
    reading goes on where it can (the next line of a JSON log; nothing after a binary record that
    breaks the stream's framing). ``max_record_bytes``: longer records are :class:`Unreadable` too."""
    if not path.exists():
        raise ConfigError(f"no event log at {path}")
    if path.suffix == ".jsonl":
        yield from _scan_jsonl(path, progress=progress, max_record_bytes=max_record_bytes)
        return
    total = path.stat().st_size
    with path.open("rb") as f:
        unpacker, header = _unpacker(f)
        if header is None:
            return
        refusal = _header_refusal(header)
        if refusal is not None:
            yield Unreadable(str(path), refusal, fatal=True)
            return
        seq = 0
        positions = RobotPositions()
        for index, before, record in _framed(unpacker):
            if record is None:
                return
            where = f"{path}: record {index}"
            if isinstance(record, Unreadable):
                yield Unreadable(where, record.reason, fatal=True)
                return
            if max_record_bytes is not None and unpacker.tell() - before > max_record_bytes:
                yield Unreadable(where, f"a record of {unpacker.tell() - before} bytes (limit {max_record_bytes})")
                continue
            try:
                decoded = _decode(record, seq=seq, positions=positions)
            except ValueError as exc:
                yield Unreadable(where, str(exc))
                continue
            for event in decoded:
                positions.observe(event["kind"], event)
                yield event
                seq += 1
                if progress is not None and seq % PROGRESS_EVERY == 0:
                    progress(unpacker.tell(), total)


@dataclass(frozen=True)
class LogTail:
    """What :func:`check_log` found: ``events`` in the whole records, which end at byte ``whole_bytes``;
    ``torn_bytes`` after them (a torn last record, 0 if none)."""

    events: int
    whole_bytes: int
    torn_bytes: int


MIN_TORN_LIMIT_BYTES = 1024 * 1024
"""A torn last record is at most this long, or twice the log's longest record if that is longer
(``run_end`` of many robots): a longer unreadable tail is damage, not one interrupted write."""


def check_log(path: Path) -> LogTail:
    """Check that a binary log is whole records, perhaps followed by one torn record (a writer killed
    with ``kill -9`` mid-write). ConfigError, naming the record and its byte offset, for anything else:
    bytes that are not a record before the end, or an unreadable tail too long to be one record."""
    if not path.exists():
        raise ConfigError(f"no event log at {path}")
    if path.suffix == ".jsonl":
        raise ConfigError(f"{path}: a JSON Lines log (an older format) cannot be appended to")
    total = path.stat().st_size
    with path.open("rb") as f:
        unpacker, header = _unpacker(f)
        if header is None:
            return LogTail(events=0, whole_bytes=0, torn_bytes=total)
        refusal = _header_refusal(header)
        if refusal is not None:
            raise ConfigError(f"{path}: {refusal}")
        _check_appendable(path, header)
        seq = 0
        longest = 0
        positions = RobotPositions()
        for index, before, record in _framed(unpacker):
            if record is None:
                torn = total - before
                if torn > max(MIN_TORN_LIMIT_BYTES, 2 * longest):
                    raise ConfigError(
                        f"{path}: the last {torn} bytes (from byte {before}, record {index}) are no record: "
                        "too long for one torn record, the log is damaged"
                    )
                return LogTail(events=seq, whole_bytes=before, torn_bytes=torn)
            where = f"{path}: record {index} (byte {before})"
            if isinstance(record, Unreadable):
                raise ConfigError(f"{where}: {record.reason}: the log is damaged before its end")
            try:
                decoded = _decode(record, seq=seq, positions=positions)
                for event in decoded:
                    positions.observe(event["kind"], event)
                seq += len(decoded)
            except ValueError as exc:
                raise ConfigError(f"{where}: {exc}: the log is damaged before its end") from None
            longest = max(longest, unpacker.tell() - before)
    raise AssertionError("unreachable: _framed ends with the stream's end")


def cut_torn_tail(path: Path) -> LogTail:
    """:func:`check_log`, then the torn last record (if any) cut away so that appending is safe (a
    record written after torn bytes would be unreadable); the file is synced. ConfigError as there."""
    tail = check_log(path)
    if tail.torn_bytes:
        with path.open("r+b") as f:
            f.truncate(tail.whole_bytes)
            f.flush()
            os.fsync(f.fileno())
    return tail


_MAX_BUFFER = 64 * 1024 * 1024
"""The largest record a reader holds (the ``run_start`` of 100,000 robots is about 3 MB)."""


def _unpacker(f: IO[bytes]) -> tuple[msgpack.Unpacker, Any]:
    """An unpacker on a binary log and its first value, the header (None, Unreadable: see :func:`_next`)."""
    unpacker = msgpack.Unpacker(f, raw=False, strict_map_key=True, max_buffer_size=_MAX_BUFFER)
    return unpacker, _next(unpacker)


def _framed(unpacker: msgpack.Unpacker) -> Iterator[tuple[int, int, Any]]:
    """``(index, byte offset, value)`` of each record after the header (value as :func:`_next` gives
    it); the last has value None, at the offset where the whole records end."""
    index = 0
    while True:
        before = unpacker.tell()
        record = _next(unpacker)
        yield index, before, record
        if record is None:
            return
        index += 1


def _next(unpacker: msgpack.Unpacker) -> Any:
    """The next value; None at the end of the stream (a torn last value included); Unreadable when
    the bytes are not msgpack."""
    try:
        return unpacker.unpack()
    except msgpack.OutOfData:
        return None
    except (ValueError, msgpack.UnpackException) as exc:
        return Unreadable("", f"not a gather3d event ({type(exc).__name__}: {exc})")


def _header_refusal(header: Any) -> str | None:
    """Why ``header`` does not open a log this reader takes (None: it does)."""
    if not isinstance(header, dict) or header.get("format") != FORMAT or set(header) != {"format", "version"}:
        return "not a gather3d event log (no header)"
    if header["version"] not in READS_VERSIONS:
        known = ", ".join(map(str, READS_VERSIONS))
        return (f"a gather3d event log of version {header['version']!r}, which this gather3d does not read "
                f"(it reads versions {known}): read it with the gather3d that wrote it")  # fmt: skip
    return None


def _check_appendable(path: Path, header: dict[str, Any]) -> None:
    """ConfigError unless a writer of this version may append to the log of ``header`` (its own version)."""
    if header != HEADER:
        raise ConfigError(f"{path}: a version {header['version']} log cannot be appended to (this gather3d "
                          f"writes version {VERSION}): start a new run")  # fmt: skip


def _decode(record: Any, *, seq: int, positions: RobotPositions) -> list[Event]:
    """The events of one record (two for a move); ValueError when it is not one. ``positions``: where
    the events before it left the robots (for the records that leave a robot's position out)."""
    if not isinstance(record, list) or len(record) < 2 or type(record[0]) is not int:
        raise ValueError("not a gather3d event")
    code, t_s, values = record[0], record[1], record[2:]
    if code == LOOK_HERE_CODE:
        if len(values) not in (3, 4):
            raise ValueError(f"a look record of {len(values)} values, not 3")
        values = [values[0], values[1], positions.at(values[0]), *values[2:]]
        code = BY_NAME["look"].code
    elif code == MOVE_HERE_CODE:
        if len(values) != len(_MOVE_FIELDS) - 1:
            raise ValueError(f"a move record of {len(values)} values, not {len(_MOVE_FIELDS) - 1}")
        values.insert(_MOVE_FROM - 2, positions.at(values[0]))
        code = MOVE_CODE
    if code == MOVE_CODE:
        if len(values) != len(_MOVE_FIELDS):
            raise ValueError(f"a move record of {len(values)} values, not {len(_MOVE_FIELDS)}")
        m = dict(zip(_MOVE_FIELDS, values, strict=True))
        try:
            duration_s = m["t_end_m"] - m["tm"]
        except TypeError:
            raise ValueError("a move record whose times are not numbers") from None
        decision: Event = {
            "seq": seq,
            "t_s": t_s,
            "kind": "decision",
            "robot_id": m["robot_id"],
            "msg_id": m["msg_id"],
            "look_msg_id": m["look_msg_id"],
            "case": m["case"],
            "destination": m["to"],
            "null_move": m["null_move"],
        }
        start: Event = {
            "seq": seq + 1,
            "t_s": t_s,
            "kind": "move_start",
            "robot_id": m["robot_id"],
            "msg_id": m["msg_id"],
            "from": m["from"],
            "to": m["to"],
            "stop_at": m["stop_at"],
            "requested_distance": m["requested_distance"],
            "actual_distance": m["actual_distance"],
            "truncated": m["truncated"],
            "duration_s": duration_s,
            "tm": m["tm"],
            "t_end_m": m["t_end_m"],
        }
        return [decision, start]
    spec = BY_CODE.get(code)
    if spec is None:
        raise ValueError(f"unknown kind code {code!r}")
    n = len(spec.fields)
    extra: Any = {}
    if len(values) == n + 1 and spec.optional:
        extra = values[n]
        values = values[:n]
    if len(values) != n or not isinstance(extra, dict):
        raise ValueError(f"a {spec.name} record of {len(values)} values, not {n}")
    event: Event = {"seq": seq, "t_s": t_s, "kind": spec.name}
    event.update(zip(spec.names, values, strict=True))
    event.update(extra)
    return [event]


def _scan_jsonl(path: Path, *, progress: Progress | None, max_record_bytes: int | None) -> Iterator[Event | Unreadable]:
    total = path.stat().st_size
    count = 0
    with path.open("rb") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            if max_record_bytes is not None and len(line) > max_record_bytes:
                yield Unreadable(where, f"a line of {len(line)} bytes (limit {max_record_bytes})")
                continue
            try:
                event = orjson.loads(line)
            except orjson.JSONDecodeError as exc:
                if not line.endswith(b"\n"):  # only the last line can lack its newline: a torn one
                    return
                yield Unreadable(where, f"not a JSON event ({exc})")
                continue
            if not isinstance(event, dict) or event.get("kind") not in EVENT_KINDS:
                yield Unreadable(where, "not a gather3d event")
                continue
            yield event
            count += 1
            if progress is not None and count % PROGRESS_EVERY == 0:
                progress(f.tell(), total)


def to_json_line(event: Event) -> bytes:
    """One event as a line of JSON (``gather3d events``), keys in the schema's order."""
    return orjson.dumps(event) + b"\n"
