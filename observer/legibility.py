"""How much of a swarm a picture can show robot by robot, for the report and the recording alike.

Up to :data:`MAX_SHOWN_IDS` robots each one's id is written beside it; up to
:data:`MAX_DRAWN_PATHS` each one's path is drawn as a line. Above that a picture
of one line per robot is a hairball: the report draws the paths' density instead,
and the recording keeps the ids for hover only. Light to import (numpy only).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gather3d.geometry import Array

MAX_SHOWN_IDS = 20
"""Robots' ids are written beside them up to this many robots (beyond, on hover only)."""
MAX_DRAWN_PATHS = 50
"""The report draws one path per robot up to this many robots, a density of the paths beyond."""


def id_labels(positions: Array, *, taken: Sequence[Array] = (), near: float = 0.0) -> list[str]:
    """One label per robot (``positions`` in robot order) that does not pile up on another.

    Robots at exactly the same point share one label, on the lowest id among them
    (``robot 3`` alone, ``robots 3, 5`` for two or three, ``7 robots`` for more); the
    others get ``""``. Robots within ``near`` (world units) of a point in ``taken``
    (where another label is already written, e.g. the gathering point's or a decision's
    target, computed in another frame and so not always bit for bit a robot's position)
    get ``""`` too.
    """
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    labels = [""] * len(pts)
    if len(pts) == 0:
        return labels
    _, first, groups = np.unique(pts, axis=0, return_index=True, return_inverse=True)
    groups = groups.reshape(-1)
    members: dict[int, list[int]] = {}
    for robot_id, g in enumerate(groups.tolist()):
        members.setdefault(g, []).append(robot_id)
    blocked = [np.asarray(t, dtype=np.float64).reshape(3) for t in taken]
    for g, ids in members.items():
        head = int(first[g])
        if any(float(np.linalg.norm(pts[head] - t)) <= near for t in blocked):
            continue
        if len(ids) == 1:
            labels[head] = f"robot {head}"
        elif len(ids) <= 3:
            labels[head] = "robots " + ", ".join(str(k) for k in ids)
        else:
            labels[head] = f"{len(ids)} robots"
    return labels


def point_text(point: Any, *, scale: float, digits: int = 6) -> str:
    """``(x, y, z)`` for people: ``digits`` significant digits, and rounding noise (below 1e-12 of the
    configuration's ``scale``, e.g. 1.11022e-16 where the point is at 0) shown as 0."""
    noise = 1e-12 * scale
    return "(" + ", ".join(f"{(0.0 if abs(float(v)) <= noise else float(v)):.{digits}g}" for v in point) + ")"
