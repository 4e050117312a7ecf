"""The wire protocol: msgpack maps carrying ``"v"`` (schema version) and ``"type"``.

Every message is a map with string keys. Points travel as lists of three floats
in world axes. ``decode`` checks the version, the type and every field it
reads, and raises :class:`ProtocolError` (with a short reason) on anything
malformed: bad msgpack, wrong version, unknown type, missing or mistyped
fields, NaN, infinite or absurdly large coordinates. Receivers answer such a
message with an :func:`error` reply and count it; it changes nothing.

Types (direction; fields besides ``v`` and ``type``):

- ``look`` (robot -> world, on the robot's own look key): ``robot_id``, ``msg_id``.
- ``snapshot`` (reply): ``msg_id``, ``t_s`` (world time of the snapshot),
  ``points_rel`` (the positions seen, relative to the asking robot, in world
  axes, packed as :func:`pack_points`: bytes, three little-endian float64 a
  point; the robot learns neither its global position nor any identity;
  ``[0, 0, 0]`` is the robot itself).
- ``move`` (robot -> world, on the robot's own move key): ``robot_id``, ``msg_id``,
  ``look_msg_id`` (the Look it was computed from), ``displacement`` (world
  axes, relative to the robot; ``[0, 0, 0]`` is a null move, still a whole
  cycle), ``case`` (the rule's case, for the event log).
- ``move_ack`` (reply): ``msg_id``, ``accepted`` (always true: refusals are ``error``),
  ``null_move``, ``truncated``, ``duration_s`` (how long the move will take).
- ``move_end`` (world -> robot, published): ``robot_id``, ``msg_id``.
- ``decision`` (robot -> observers, telemetry): ``robot_id``, ``msg_id``,
  ``decision`` (see :func:`decision_to_wire`, in world coordinates).
- ``control`` (orchestrator <-> world; world -> robots): ``command`` (``start``,
  ``status``, ``stop``) and, in replies, whatever the command reports.
- ``event`` (world -> observers, published): ``event`` (one event-log line, see
  :mod:`gather3d.eventlog`).
- ``claim`` (robot host -> world, on ``world/claim``): optionally ``robot_id`` (that one, or
  refused if taken); without it the lowest free id.
- ``claimed`` (reply): ``robot_id``, ``spec`` (the robot's :class:`~gather3d.config.RobotSpec`
  as a map), ``credentials`` (``{user, password}`` of that robot, or nil on an open run).
- ``run_config`` (reply to any query on ``world/config``): ``config`` (the run's
  :class:`~gather3d.config.RunConfig` as a map).
- ``log_read`` (orchestrator -> world, on ``world/log``): ``offset`` (bytes into the event log).
- ``log_chunk`` (reply): ``offset``, ``data`` (bytes of the log from there, possibly empty),
  ``complete`` (the run has ended and ``data`` reaches the log's end).
- ``error`` (reply to anything refused): ``code``, ``reason``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from gather3d.errors import ProtocolError

SCHEMA_VERSION = 1
MAX_COORDINATE = 1e12
"""Coordinates (world units) larger than this are refused as absurd."""

TYPES = frozenset(
    {
        "look",
        "snapshot",
        "move",
        "move_ack",
        "move_end",
        "decision",
        "control",
        "event",
        "claim",
        "claimed",
        "run_config",
        "log_read",
        "log_chunk",
        "error",
    }
)

Message = dict[str, Any]


def encode(msg_type: str, **fields: Any) -> bytes:
    """A message of type ``msg_type`` as msgpack bytes."""
    if msg_type not in TYPES:
        raise ProtocolError(f"unknown message type {msg_type!r}")
    body: Message = {"v": SCHEMA_VERSION, "type": msg_type, **fields}
    return bytes(msgpack.packb(body, use_bin_type=True))


def decode(data: bytes, *, expect: str | Sequence[str] | None = None, max_bytes: int | None = None) -> Message:
    """Decode and check the envelope of a message; ``expect`` limits the accepted types.

    Raises :class:`ProtocolError` for anything but a msgpack map (of at most
    ``max_bytes`` bytes when given) with ``v`` equal to the schema version and a
    string ``type`` among the known types. The fields are checked by the
    ``field_*`` readers, at the receiver.
    """
    if max_bytes is not None and len(data) > max_bytes:
        raise ProtocolError(f"message of {len(data)} bytes (limit {max_bytes})")
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises ValueError, TypeError and its own UnpackException family
        raise ProtocolError(f"bad msgpack: {type(exc).__name__}") from None
    if not isinstance(msg, dict):
        raise ProtocolError("message is not a map")
    version = msg.get("v")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise ProtocolError(f"schema version {_short(version)} is not {SCHEMA_VERSION}")
    msg_type = msg.get("type")
    if not isinstance(msg_type, str) or msg_type not in TYPES:
        raise ProtocolError(f"unknown message type {_short(msg_type)}")
    if expect is not None:
        allowed = (expect,) if isinstance(expect, str) else tuple(expect)
        if msg_type not in allowed:
            raise ProtocolError(f"expected {'/'.join(allowed)}, got {msg_type}")
    return msg


@dataclass(frozen=True)
class Refusal:
    """A request refused: the ``code`` and ``reason`` of its ``error`` reply (codes in docs/protocol.md)."""

    code: str
    reason: str


def error(code: str, reason: str) -> bytes:
    """An ``error`` reply."""
    return encode("error", code=code, reason=reason)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters (refusals quote untrusted input)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def field_int(msg: Mapping[str, Any], name: str, *, minimum: int = 0, maximum: int | None = None) -> int:
    """An integer field in [``minimum``, ``maximum``] (booleans are not integers here)."""
    value = msg.get(name)
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or value < minimum
        or (maximum is not None and value > maximum)
    ):
        bound = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
        raise ProtocolError(f"field {name!r} must be an int {bound}, got {_short(value)}")
    return value


def field_str(msg: Mapping[str, Any], name: str, *, max_chars: int | None = None) -> str:
    """A string field of at most ``max_chars`` characters when given."""
    value = msg.get(name)
    if not isinstance(value, str):
        raise ProtocolError(f"field {name!r} must be a string, got {_short(value)}")
    if max_chars is not None and len(value) > max_chars:
        raise ProtocolError(f"field {name!r} is {len(value)} characters long (limit {max_chars})")
    return value


def check_point(value: Any, *, name: str = "point") -> tuple[float, float, float]:
    """A finite, not absurdly large 3D point from a list of three numbers."""
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ProtocolError(f"{name} must be a list of 3 numbers, got {_short(value)}")
    out: list[float] = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ProtocolError(f"{name} must hold numbers, got {_short(v)}")
        if isinstance(v, int) and abs(v) > MAX_COORDINATE:  # float() of a huge int overflows
            raise ProtocolError(f"{name} holds an absurd coordinate {_short(v)} (limit {MAX_COORDINATE:g})")
        f = float(v)
        if not math.isfinite(f):
            raise ProtocolError(f"{name} holds a non-finite coordinate {f!r}")
        if abs(f) > MAX_COORDINATE:
            raise ProtocolError(f"{name} holds an absurd coordinate {f!r} (limit {MAX_COORDINATE:g})")
        out.append(f)
    return out[0], out[1], out[2]


def field_point(msg: Mapping[str, Any], name: str) -> tuple[float, float, float]:
    return check_point(msg.get(name), name=f"field {name!r}")


POINT_ROW_BYTES = 24
"""A point in a packed array of points: three little-endian float64."""


def pack_points(points: Any) -> bytes:
    """Points (an ``(n, 3)`` array) as msgpack's ``bin``: ``n`` rows of three little-endian float64.

    A snapshot travels so: encoding it is one copy, not 3n Python floats (which
    was most of a Look's encoding at n = 100), and it reads back bit for bit.
    """
    return np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3).tobytes()


def field_point_rows(msg: Mapping[str, Any], name: str, *, max_rows: int | None = None) -> NDArray[np.float64]:
    """The ``(n, 3)`` float64 array packed by :func:`pack_points` in field ``name``; ProtocolError unless it is
    bytes of whole rows (at most ``max_rows``), every coordinate finite and at most ``MAX_COORDINATE``."""
    value = msg.get(name)
    if not isinstance(value, bytes | bytearray):
        raise ProtocolError(f"field {name!r} must be packed points (bytes), got {type(value).__name__}")
    if len(value) % POINT_ROW_BYTES:
        raise ProtocolError(f"field {name!r} holds {len(value)} bytes, not whole points of {POINT_ROW_BYTES}")
    rows = len(value) // POINT_ROW_BYTES
    if max_rows is not None and rows > max_rows:
        raise ProtocolError(f"field {name!r} holds {rows} points (limit {max_rows})")
    points = np.frombuffer(value, dtype="<f8").astype(np.float64).reshape(rows, 3)
    if not np.all(np.isfinite(points)):
        raise ProtocolError(f"field {name!r} holds a non-finite coordinate")
    if rows and float(np.abs(points).max()) > MAX_COORDINATE:
        raise ProtocolError(f"field {name!r} holds an absurd coordinate (limit {MAX_COORDINATE:g})")
    return points


def field_points(msg: Mapping[str, Any], name: str) -> list[tuple[float, float, float]]:
    value = msg.get(name)
    if not isinstance(value, list):
        raise ProtocolError(f"field {name!r} must be a list of points, got {type(value).__name__}")
    return [check_point(p, name=f"field {name!r}[{i}]") for i, p in enumerate(value)]
