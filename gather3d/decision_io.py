"""A :class:`~gather3d.rule.Decision` as plain data (JSON and msgpack friendly).

The same map is printed by ``gather3d decide``, sent as robot telemetry and
stored in event logs. Points are mapped into the output frame by ``to_out``
(for a robot, its ``world_from_local``) and lengths multiplied by
``unit_length`` (the length, in the output frame, of one unit of the
decision's frame).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from gather3d.geometry import Array
from gather3d.rule import Decision


def _identity(points: Array) -> Array:
    return points


def decision_to_dict(
    decision: Decision,
    *,
    to_out: Callable[[Array], Array] = _identity,
    unit_length: float = 1.0,
) -> dict[str, Any]:
    """Every field of ``decision``, with points as ``[x, y, z]`` lists in the output frame."""

    def pts(a: Array) -> list[list[float]]:
        if len(a) == 0:
            return []
        out: list[list[float]] = np.asarray(to_out(np.atleast_2d(a)), dtype=np.float64).tolist()
        return out

    def pt(a: Array | None) -> list[float] | None:
        return None if a is None else pts(np.asarray(a)[None, :])[0]

    circle = decision.circle
    height_point = np.array([0.0, 0.0, decision.top_height])
    # The top plane's height in the output frame (Z is shared, so any point of
    # the local plane maps to the same output height).
    top_height = pts(height_point[None, :])[0][2]
    return {
        "destination": pt(decision.destination),
        "case": decision.case.value,
        "null_move": decision.is_null_move,
        "on_top_plane": decision.on_top_plane,
        "top_count": decision.top_count,
        "top_height": top_height,
        "top_positions": pts(decision.top_positions),
        "circle": None
        if circle is None
        else {"centre": pt(circle.centre), "radius": circle.radius * unit_length, "kind": circle.kind.value},
        "on_circle": pts(decision.on_circle),
        "cone_vertex": pt(decision.cone_vertex),
        "triangle_peak": pt(decision.triangle_peak),
        "candidates": pts(decision.candidates),
        "tolerance": {"scale": decision.tolerance.scale * unit_length, "eps": decision.tolerance.eps * unit_length},
    }
