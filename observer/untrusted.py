"""What the observer accepts from other processes: every message is checked before it changes anything.

The world's events (published live, or the records of the event log for a
rebuild) and the robots' decision telemetry come from other processes, any of
which may be buggy or hostile. :func:`event_message`, :func:`check_event` and
:func:`telemetry_message` return what the observer may use as it is (the
fields it reads present, of the right types, finite, bounded, robot ids in
``0..n-1``) or raise :class:`~gather3d.errors.ProtocolError` with a short
reason. :class:`Faults` counts what was refused, by category, and the
bug-level exceptions met while handling a message (``internal_errors``),
logging each kind once, so that neither kind of failure ever stops the observer.

Bounds, for a run of n robots:

- a message (msgpack payload or JSON line) holds at most :func:`message_limit`
  bytes: 64 KiB plus 512 bytes per robot (the largest anyone sends, a
  ``run_start`` with its config or a telemetry message with three lists of up to
  n points, holds about 120 bytes per robot);
- a list of points holds at most n points (an old log's snapshot holds every robot; the
  top positions, the points on the circle and the tied candidates are among them);
  a ``run_start`` holds exactly n;
- ``seq`` and message ids are ints in ``[0, 2**53]`` (exact in a JSON reader's
  double), ``t_s`` is a finite number with ``|t_s| <= 1e9`` s (Rerun's clock
  counts nanoseconds in an int64, about 9.2e9 s);
- coordinates as :func:`gather3d.messages.check_point` (finite, at most 1e12).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from gather3d import messages
from gather3d.errors import ProtocolError
from gather3d.events import KINDS, Event, FieldType
from observer.decisions import parse_decision, points_array, short

log = logging.getLogger(__name__)

MAX_ID = 2**53
MAX_T_S = 1e9
TELEMETRY_FRAME = "world_axes_at_robot"
"""Telemetry points are in world axes with the origin at the robot at its Look (docs/protocol.md)."""

CATEGORIES = ("events", "telemetry", "liveliness")
"""What :class:`Faults` counts refusals of: reported as ``malformed_<category>``."""


def message_limit(n_robots: int) -> int:
    """The largest message (bytes) accepted from anyone in a run of ``n_robots`` robots."""
    return 64 * 1024 + 512 * n_robots


# ------------------------------------------------------------------ fields

Check = Callable[[Any, str, int], Any]
"""``check(value, name, n_robots)``: the value to keep, or ProtocolError."""


def _robot(value: Any, name: str, n_robots: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < n_robots:
        raise ProtocolError(f"{name} must be a robot id in [0, {n_robots - 1}], got {short(value)}")
    return value


def _robot_or_none(value: Any, name: str, n_robots: int) -> int | None:
    return None if value is None else _robot(value, name, n_robots)


def _id(value: Any, name: str, n_robots: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ID:
        raise ProtocolError(f"{name} must be an int in [0, 2**53], got {short(value)}")
    return value


def _time(value: Any, name: str, n_robots: int) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not -MAX_T_S <= value <= MAX_T_S:
        raise ProtocolError(f"{name} must be a number of seconds in [-1e9, 1e9], got {short(value)}")
    return float(value)


def _str(value: Any, name: str, n_robots: int) -> str:
    if not isinstance(value, str):
        raise ProtocolError(f"{name} must be a string, got {short(value)}")
    return value


def _bool(value: Any, name: str, n_robots: int) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError(f"{name} must be true or false, got {short(value)}")
    return value


def _point(value: Any, name: str, n_robots: int) -> list[float]:
    return list(messages.check_point(value, name=name))


def _snapshot(value: Any, name: str, n_robots: int) -> list[Any]:
    # The points as they came (checked): converting them back from the array would cost a Look's worth.
    pts = points_array(value, name, max_points=n_robots)
    if len(pts) == 0:
        raise ProtocolError(f"{name} is empty (a snapshot holds the robot itself)")
    return list(value)


def _every_robot(value: Any, name: str, n_robots: int) -> list[Any]:
    pts = points_array(value, name, max_points=n_robots)
    if len(pts) != n_robots:
        raise ProtocolError(f"{name} holds {len(pts)} points, not one per robot ({n_robots})")
    return list(value)


def _count(value: Any, name: str, n_robots: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ID:
        raise ProtocolError(f"{name} must be a count in [0, 2**53], got {short(value)}")
    return value


def _number(value: Any, name: str, n_robots: int) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ProtocolError(f"{name} must be a finite number, got {short(value)}")
    return float(value)


def _id_or_none(value: Any, name: str, n_robots: int) -> int | None:
    return None if value is None else _id(value, name, n_robots)


def _per_robot(kind: type) -> Check:
    def check(value: Any, name: str, n_robots: int) -> list[Any]:
        if not isinstance(value, list) or len(value) != n_robots:
            raise ProtocolError(f"{name} must hold one value per robot ({n_robots})")
        for v in value:
            if type(v) is not kind or (type(v) is int and not 0 <= v <= MAX_ID):
                raise ProtocolError(f"{name} holds {short(v)}, not a {kind.__name__}")
        return list(value)

    return check


def _map(value: Any, name: str, n_robots: int) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ProtocolError(f"{name} must be a map, got {short(value)}")
    return dict(value)


CHECKS: dict[FieldType, Check] = {
    "robot": _robot,
    "robot?": _robot_or_none,
    "id": _id,
    "id?": _id_or_none,
    "int": _count,
    "time": _time,
    "float": _number,
    "bool": _bool,
    "str": _str,
    "point": _point,
    "positions": _every_robot,
    "points": _snapshot,
    "bools": _per_robot(bool),
    "ints": _per_robot(int),
    "map": _map,
}
"""How a field of each type of the schema (:data:`gather3d.events.KINDS`) is checked."""

FIELDS: dict[str, dict[str, Check]] = {k.name: {name: CHECKS[tag] for name, tag in k.fields} for k in KINDS}
"""Every kind's fields (all required), and how each is checked: the schema's."""

OPTIONAL: dict[str, dict[str, Check]] = {k.name: {name: CHECKS[tag] for name, tag in k.optional} for k in KINDS}
"""Fields checked when present (a Look's snapshot, which older logs carried)."""


# ------------------------------------------------------------------ messages


def check_event(event: Any, *, n_robots: int) -> Event:
    """A clean copy of one event (a map, as the world writes it): ``seq``, ``t_s``, ``kind`` and the
    kind's fields of :data:`FIELDS`, checked, and those of :data:`OPTIONAL` that it holds; other fields
    are left out (nothing downstream reads them).

    Raises ProtocolError on anything else: not a map, an unknown kind, a field missing or out of bounds.
    """
    if not isinstance(event, Mapping):
        raise ProtocolError(f"an event must be a map, got {type(event).__name__}")
    kind = event.get("kind")
    if not isinstance(kind, str) or kind not in FIELDS:
        raise ProtocolError(f"unknown event kind {short(kind)}")
    clean: Event = {"seq": _id(event.get("seq"), "seq", n_robots), "t_s": _time(event.get("t_s"), "t_s", n_robots)}
    clean["kind"] = kind
    for name, check in FIELDS[kind].items():
        if name not in event:
            raise ProtocolError(f"{kind} event without {name!r}")
        clean[name] = check(event[name], f"{kind} {name}", n_robots)
    for name, check in OPTIONAL.get(kind, {}).items():
        if event.get(name) is not None:
            clean[name] = check(event[name], f"{kind} {name}", n_robots)
    return clean


def _envelope(payload: bytes, *, expect: str, n_robots: int) -> messages.Message:
    limit = message_limit(n_robots)
    if len(payload) > limit:
        raise ProtocolError(f"message of {len(payload)} bytes (limit {limit})")
    msg = messages.decode(payload, expect=expect)
    if type(msg.get("v")) is not int:  # 1.0 and True equal 1
        raise ProtocolError(f"schema version {short(msg.get('v'))} is not an int")
    return msg


def event_message(payload: bytes, *, n_robots: int) -> Event:
    """The checked event (see :func:`check_event`) of an ``event`` message from ``keys.world_events``."""
    return check_event(_envelope(payload, expect="event", n_robots=n_robots).get("event"), n_robots=n_robots)


def telemetry_message(payload: bytes, *, n_robots: int, sender: int | None) -> messages.Message:
    """The checked ``decision`` telemetry message of robot ``sender`` (the robot its key names; None:
    unknown), as a clean copy of ``robot_id``, ``msg_id``, ``look_msg_id``, ``frame`` and ``decision``.

    The ``robot_id`` must be the sender's, the frame :data:`TELEMETRY_FRAME`, and the decision map
    one that :func:`~observer.decisions.parse_decision` accepts with lists of at most n points.
    """
    msg = _envelope(payload, expect="decision", n_robots=n_robots)
    robot_id = _robot(msg.get("robot_id"), "telemetry robot_id", n_robots)
    if sender is not None and robot_id != sender:
        raise ProtocolError(f"telemetry of robot {robot_id} published on robot {sender}'s key")
    clean: messages.Message = {
        "robot_id": robot_id,
        "msg_id": _id(msg.get("msg_id"), "telemetry msg_id", n_robots),
        "look_msg_id": _id(msg.get("look_msg_id"), "telemetry look_msg_id", n_robots),
    }
    frame = msg.get("frame")
    if frame != TELEMETRY_FRAME:
        raise ProtocolError(f"telemetry frame {short(frame)} is not {TELEMETRY_FRAME}")
    clean["frame"] = frame
    decision = msg.get("decision")
    parse_decision(decision, robot_id=robot_id, origin=np.zeros(3), source="telemetry", max_points=n_robots)
    clean["decision"] = decision
    return clean


# ------------------------------------------------------------------ counting


class Faults:
    """Counts of refused messages (by category, :data:`CATEGORIES`) and of internal errors (by kind).

    Thread-safe (Zenoh's callbacks report here too). The first refusal of each
    category is logged at WARNING, later ones at DEBUG; the first internal error
    of each kind (where it happened and the exception's type) is logged at ERROR
    with its traceback at DEBUG, later ones are only counted: a flood of bad
    input never floods the log.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.refused: Counter[str] = Counter()
        self.internal: Counter[str] = Counter()

    def refuse(self, category: str, reason: object) -> None:
        """Count one refused message of ``category`` (``reason``: why, for the log)."""
        if category not in CATEGORIES:
            raise ValueError(f"unknown category {category!r} (known: {', '.join(CATEGORIES)})")
        with self._lock:
            self.refused[category] += 1
            first = self.refused[category] == 1
        if first:
            log.warning("skipped a malformed %s message: %s (further ones are logged at debug level)", category, reason)
        else:
            log.debug("skipped a malformed %s message: %s", category, reason)

    def internal_error(self, where: str, exc: Exception) -> None:
        """Count one unexpected exception raised while ``where`` (a bug: the message is skipped)."""
        kind = f"{where}: {type(exc).__name__}"
        with self._lock:
            self.internal[kind] += 1
            first = self.internal[kind] == 1
        if first:
            log.error("internal error %s (%s); skipped and counted, further ones are not logged", kind, short(str(exc)))
            log.debug("traceback of the first internal error %s", kind, exc_info=exc)

    @property
    def internal_errors(self) -> int:
        with self._lock:
            return sum(self.internal.values())

    def counts(self) -> dict[str, int]:
        """``malformed`` (every refusal), ``malformed_<category>`` for each category, ``internal_errors``."""
        with self._lock:
            out = {f"malformed_{c}": self.refused[c] for c in CATEGORIES}
            return {"malformed": sum(out.values()), **out, "internal_errors": sum(self.internal.values())}
