"""One robot decision's geometry in the world frame, from telemetry or recomputed.

Two sources give the same :class:`DecisionGeometry`:

- live, a robot's telemetry (:func:`from_telemetry`): the decision map of
  :func:`gather3d.decision_io.decision_to_dict` in world axes with its origin at
  the robot at its Look, to which the robot's position from the world's
  ``look`` event is added;
- from the event log alone (:func:`from_look_event`): the pure rule run again
  on the ``look`` event's snapshot in world coordinates (rebuilt from the
  log by :mod:`gather3d.replay`, or the one an old log's event carries). The rule is
  equivariant under the robots' frame changes, so this is what the robot
  computed, up to rounding, except which of several tied candidates it chose
  (ties are broken in the robot's own frame): the destination is therefore
  taken from the world's ``decision`` event.

Also here: the polylines that draw the circle S, the 45-degree cone and the
equilateral triangle. Pure numpy; no Rerun.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.decision_io import decision_to_dict
from gather3d.errors import ProtocolError
from gather3d.events import Event
from gather3d.geometry import Array
from gather3d.messages import MAX_COORDINATE, check_point
from gather3d.rule import Rule

_EMPTY = np.zeros((0, 3), dtype=np.float64)


@dataclass(frozen=True)
class DecisionGeometry:
    """Why robot ``robot_id`` at ``pos`` chose ``destination``; every point in the world frame.

    ``circle_kind`` is ``co_circle`` or ``min_enclosing`` when S exists (three or
    more positions on the top plane), else None.
    """

    robot_id: int
    pos: Array
    destination: Array
    case: str
    top_height: float
    top_positions: Array
    on_circle: Array
    circle_centre: Array | None
    circle_radius: float | None
    circle_kind: str | None
    cone_vertex: Array | None
    triangle_peak: Array | None
    candidates: Array
    source: str
    """``telemetry`` (what the robot said) or ``recomputed`` (the rule run again on its Look)."""


_NUMBERS = (int, float)
"""The leaf types of a point on the wire (``type(v) in``: a bool is not a number here, nor a numeric string)."""


def points_array(value: Any, name: str, *, max_points: int | None = None) -> Array:
    """A list of points as an ``(n, 3)`` array, each checked as :func:`check_point` checks one, and at
    most ``max_points`` of them when given. Raises ProtocolError naming ``name``."""
    if not isinstance(value, list | tuple):
        raise ProtocolError(f"{name} must be a list of points")
    if max_points is not None and len(value) > max_points:
        raise ProtocolError(f"{name} holds {len(value)} points (at most {max_points})")
    if not value:
        return _EMPTY
    try:
        # Fast path (snapshots hold every robot): numpy converts, the leaves are checked to be numbers
        # (numpy would also read "3" or True as one).
        pts = np.array(value, dtype=np.float64)
        ok = pts.shape == (len(value), 3) and all(type(v) in _NUMBERS for p in value for v in p)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if ok and np.all(np.isfinite(pts)) and np.all(np.abs(pts) <= MAX_COORDINATE):
        return pts
    # Slow path, for a precise error (check_point raises on the first bad point).
    return np.array([check_point(p, name=f"{name}[{i}]") for i, p in enumerate(value)], dtype=np.float64)


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters: refusals quote untrusted input, which may be huge."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def _opt_point(value: Any, name: str) -> Array | None:
    return None if value is None else np.array(check_point(value, name=f"decision {name}"), dtype=np.float64)


def _number(value: Any, name: str, *, minimum: float = -MAX_COORDINATE) -> float:
    """A finite number in [``minimum``, MAX_COORDINATE] (a length or a height, world units)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not minimum <= value <= MAX_COORDINATE:
        bounds = f"[{minimum:g}, {MAX_COORDINATE:g}]"
        raise ProtocolError(f"decision field {name!r} must be a number in {bounds}, got {short(value)}")
    return float(value)


def parse_decision(
    decision: Any,
    *,
    robot_id: int,
    origin: Array,
    source: str,
    destination: Array | None = None,
    max_points: int | None = None,
) -> DecisionGeometry:
    """A decision map (``decision_to_dict`` layout) whose points are relative to ``origin``
    (world axes), as world-frame geometry. ``destination`` overrides the map's own; each list
    of points (top positions, points on the circle, tied candidates) holds at most
    ``max_points`` when given (a robot sees at most every robot).
    Raises ProtocolError on a malformed map."""
    if not isinstance(decision, Mapping):
        raise ProtocolError("decision must be a map")
    o = np.asarray(origin, dtype=np.float64)
    dest = _opt_point(decision.get("destination"), "destination")
    if dest is None:
        raise ProtocolError("decision has no destination")
    case = decision.get("case")
    if not isinstance(case, str):
        raise ProtocolError(f"decision field 'case' must be a string, got {short(case)}")
    circle = decision.get("circle")
    centre: Array | None = None
    radius: float | None = None
    kind: str | None = None
    if circle is not None:
        if not isinstance(circle, Mapping):
            raise ProtocolError("decision field 'circle' must be a map or null")
        c = _opt_point(circle.get("centre"), "circle.centre")
        if c is None:
            raise ProtocolError("decision circle has no centre")
        centre = c + o
        radius = _number(circle.get("radius"), "circle.radius", minimum=0.0)
        kind = circle.get("kind")
        if not isinstance(kind, str):
            raise ProtocolError(f"decision field 'circle.kind' must be a string, got {short(kind)}")
    vertex = _opt_point(decision.get("cone_vertex"), "cone_vertex")
    peak = _opt_point(decision.get("triangle_peak"), "triangle_peak")
    return DecisionGeometry(
        robot_id=robot_id,
        pos=o.copy(),
        destination=(dest + o) if destination is None else np.asarray(destination, dtype=np.float64),
        case=case,
        top_height=_number(decision.get("top_height"), "top_height") + float(o[2]),
        top_positions=points_array(decision.get("top_positions", []), "top_positions", max_points=max_points) + o,
        on_circle=points_array(decision.get("on_circle", []), "on_circle", max_points=max_points) + o,
        circle_centre=centre,
        circle_radius=radius,
        circle_kind=kind,
        cone_vertex=None if vertex is None else vertex + o,
        triangle_peak=None if peak is None else peak + o,
        candidates=points_array(decision.get("candidates", []), "candidates", max_points=max_points) + o,
        source=source,
    )


def from_telemetry(message: Mapping[str, Any], *, pos_at_look: Array) -> DecisionGeometry:
    """A ``decision`` telemetry message, placed at the robot's position at its Look."""
    robot_id = message.get("robot_id")
    if isinstance(robot_id, bool) or not isinstance(robot_id, int):
        raise ProtocolError("telemetry has no robot_id")
    if message.get("frame", "world_axes_at_robot") != "world_axes_at_robot":
        raise ProtocolError(f"telemetry frame {message.get('frame')!r} is not world_axes_at_robot")
    return parse_decision(message.get("decision"), robot_id=robot_id, origin=pos_at_look, source="telemetry")


def self_index_of(snapshot: Array, pos: Array) -> int:
    """The index of the snapshot point nearest ``pos`` (the robot itself)."""
    return int(np.argmin(np.linalg.norm(snapshot - pos, axis=1)))


def from_look_event(
    look: Event, *, rule: Rule, destination: Array | None, snapshot: Array | None = None
) -> DecisionGeometry:
    """The rule run again, in world coordinates, on the snapshot of a ``look`` event.

    ``snapshot`` is the one it was served (:class:`gather3d.replay.SnapshotReplay`),
    else the event's own ``snapshot`` (an old log). ``destination`` (from the
    world's ``decision`` event) replaces the recomputed one, which may differ
    among tied candidates. Raises ProtocolError when the event lacks a usable
    ``pos`` or there is no snapshot.
    """
    robot_id = look.get("robot_id")
    if isinstance(robot_id, bool) or not isinstance(robot_id, int):
        raise ProtocolError("look event has no robot_id")
    pos = np.array(check_point(look.get("pos"), name="look pos"), dtype=np.float64)
    if snapshot is None:
        if look.get("snapshot") is None:
            raise ProtocolError("look event has no snapshot and none was rebuilt")
        snapshot = points_array(look.get("snapshot"), "snapshot")
    if len(snapshot) == 0:
        raise ProtocolError("look event has an empty snapshot")
    # The rule merges coincident points anyway; dropping exact duplicates first
    # keeps a gathered swarm's snapshot small.
    unique = np.unique(snapshot, axis=0)
    decision = rule(unique, self_index=self_index_of(unique, pos))
    as_dict = decision_to_dict(decision, to_out=lambda p: p - pos)
    return parse_decision(as_dict, robot_id=robot_id, origin=pos, source="recomputed", destination=destination)


def circle_polyline(centre: Array, radius: float, *, segments: int = 64) -> Array:
    """A closed horizontal polyline (``segments + 1`` points) around ``centre``."""
    a = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.full(len(a), centre[2])])


def cone_lines(centre: Array, radius: float, vertex: Array, *, generators: int = 16) -> list[Array]:
    """Line segments from the circle S up to the cone's vertex V (its generators)."""
    a = np.linspace(0.0, 2.0 * math.pi, generators, endpoint=False)
    rim = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.full(len(a), centre[2])])
    return [np.vstack([p, vertex]) for p in rim]


def triangle_polyline(top_positions: Array, peak: Array) -> Array:
    """The closed equilateral triangle on the two top positions and its peak T."""
    a, b = top_positions[0], top_positions[1]
    return np.vstack([a, b, peak, a])
