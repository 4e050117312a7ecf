"""Geometry the Gathering3D rule needs, frame-free: every function works in the
frame of its input (any frame whose Z axis points up) and returns results in it.

Arrays are ``float64`` of shape ``(n, 3)`` for points in space and ``(n, 2)`` for
points of a horizontal plane (their X and Y). Lengths compared with a tolerance
take an absolute ``eps`` from :mod:`gather3d.tolerance`. The algorithms are
written once, as scalar code, in :mod:`gather3d.kernel` (which the rule also
runs, interpreted or compiled); these are their numpy-facing wrappers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gather3d import kernel
from gather3d.tolerance import Tolerance

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Circle2:
    """A circle of a horizontal plane: centre (X, Y) and radius, in the input's unit."""

    centre_x: float
    centre_y: float
    radius: float

    def distances(self, xy: Array) -> Array:
        """Distance of each point of ``xy`` (shape ``(n, 2)``) from the centre."""
        return np.hypot(xy[:, 0] - self.centre_x, xy[:, 1] - self.centre_y)


def _columns(xy: Array) -> tuple[list[float], list[float]]:
    xs, ys = np.asarray(xy, dtype=np.float64)[:, :2].T.tolist()
    return xs, ys


def circumcircle(a: Array, b: Array, c: Array) -> Circle2 | None:
    """The circle through three horizontal points, or None if they are collinear."""
    ok, cx, cy, r = kernel.circle_three(float(a[0]), float(a[1]), float(b[0]), float(b[1]), float(c[0]), float(c[1]))
    return Circle2(cx, cy, r) if ok else None


def _drop_interior(xy: Array) -> Array:
    """The points of ``xy`` not strictly inside the polygons of its extremes in 8, then 32 directions
    (from 64 points on; see :func:`gather3d.kernel.drop_interior`)."""
    xs, ys = _columns(xy)
    kept: Array = xy[np.asarray(kernel.drop_interior(xs, ys, list(range(len(xy)))), dtype=np.intp)]
    return kept


def min_enclosing_circle(xy: Array) -> Circle2:
    """Smallest circle containing every point of ``xy`` (shape ``(n, 2)``, n >= 1).

    Welzl's randomised incremental algorithm in its iterative form, expected
    O(n), after dropping points that cannot touch the circle; a pure function
    of the input (see :func:`gather3d.kernel.min_enclosing_circle`).
    """
    n = len(xy)
    if n == 0:
        raise ValueError("min_enclosing_circle needs at least one point")
    xs, ys = _columns(xy)
    return Circle2(*kernel.min_enclosing_circle(xs, ys, list(range(n))))


def collinear(xy: Array, *, eps: float) -> bool:
    """True when every point of ``xy`` lies within ``eps`` of one line (or all coincide)."""
    if len(xy) <= 2:
        return True
    xs, ys = _columns(xy)
    return kernel.collinear(xs, ys, eps)


def cocircle(xy: Array, *, eps: float) -> Circle2 | None:
    """The circle through every point of ``xy`` within ``eps``, or None if there is none.

    Needs at least three points that are not collinear (within ``eps``); any
    three non-collinear points are co-circular. See :func:`gather3d.kernel.cocircle`.
    """
    if len(xy) < 3:
        return None
    xs, ys = _columns(xy)
    ok, cx, cy, r = kernel.cocircle(xs, ys, eps)
    return Circle2(cx, cy, r) if ok else None


def snapshot_scale(points: Array) -> float:
    """The tolerance scale of a snapshot: hypot(height spread, horizontal MEC diameter).

    See :mod:`gather3d.tolerance` for why this measure.
    """
    if len(points) == 0:
        return 0.0
    xs, ys, zs = np.asarray(points, dtype=np.float64).T.tolist()
    return kernel.snapshot_scale(xs, ys, zs)


def merge_coincident(points: Array, *, eps: float, keep: int) -> tuple[Array, int]:
    """Merge points closer than ``eps`` (transitively) into one, as a robot without
    multiplicity detection sees them.

    Each group becomes the mean of its *distinct* points (so how many robots
    share a point does not weigh in), taken as ``first + mean(p - first)`` so
    that a group of exact duplicates becomes exactly that point; except the
    group holding ``points[keep]`` (the observing robot), which becomes exactly
    ``points[keep]`` so that "stay where I am" stays exact. Returns the merged
    points, in order of first appearance (``points`` itself when nothing
    merges), and the index of ``keep``'s group among them.
    """
    if len(points) < 2:
        return points, keep
    xs, ys, zs = np.asarray(points, dtype=np.float64).T.tolist()
    merged, keep_group, mx, my, mz = kernel.merge_coincident(xs, ys, zs, eps, keep)
    if not merged:
        return points, keep
    return np.array([mx, my, mz], dtype=np.float64).T.copy(), keep_group


def top_plane(points: Array, *, eps: float) -> NDArray[np.intp]:
    """Indices (in input order) of the points on the top horizontal plane PL1.

    The same plane as ``horizontal_planes(points, eps=eps)[0]`` (heights from
    the highest down to the first gap wider than ``eps``), without splitting
    the other planes.
    """
    return np.asarray(kernel.top_plane(np.asarray(points, dtype=np.float64)[:, 2].tolist(), eps), dtype=np.intp)


def horizontal_planes(points: Array, *, eps: float) -> list[NDArray[np.intp]]:
    """Indices of the points on each horizontal plane, from the top plane downwards.

    Heights are sorted and cut wherever two successive heights differ by more
    than ``eps``; each plane's indices are in input order.
    """
    if len(points) == 0:
        return []
    order = np.argsort(-points[:, 2], kind="stable")
    z = points[order, 2]
    cuts = np.nonzero(z[:-1] - z[1:] > eps)[0] + 1
    return [np.sort(part) for part in np.split(order, cuts)]


def diameter(points: Array) -> float:
    """The largest distance between two of ``points`` (shape ``(n, 3)``, any frame); 0 for fewer than two.

    Exactly ``max |p_i - p_j|`` as numpy's norm computes it, in O(n) memory:
    duplicates are dropped (a gathered swarm is one point), squared distances
    come from the Gram matrix of the centred points in row blocks (one matrix
    product, not n x n x 3 differences), and the rows whose farthest point is
    within 1e-9 of the largest are measured again directly, so rounding in the
    Gram form cannot pick the wrong pair.
    """
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(p) < 2:
        return 0.0
    c = p - p.mean(axis=0)
    sq = np.einsum("ij,ij->i", c, c)
    block = 512
    row_max = np.empty(len(c))
    for i in range(0, len(c), block):
        d2 = sq[i : i + block, None] + sq[None, :] - 2.0 * (c[i : i + block] @ c.T)
        row_max[i : i + block] = d2.max(axis=1)
    if np.isfinite(row_max).all():
        # Only rows whose farthest point is nearly the farthest of all can hold the diameter.
        rows = np.nonzero(row_max >= float(row_max.max()) * (1.0 - 1e-9))[0]
    else:  # squares overflowed (coordinates near the float limit): measure every row directly
        rows = np.arange(len(p))
    return max(float(np.linalg.norm(p - p[r], axis=1).max()) for r in rows)


def distinct_and_top(points: Array) -> tuple[int, int]:
    """How many distinct positions ``points`` hold and how many of them lie on the top plane.

    "Distinct" and "on the top plane" with the tolerance a robot seeing these
    points would use (:class:`gather3d.tolerance.Tolerance` of their
    :func:`snapshot_scale`, the rule's own): the one count the world's status,
    the progress line and the observer all report.
    """
    unique = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(unique) == 0:
        return 0, 0
    eps = Tolerance.from_scale(snapshot_scale(unique)).eps
    distinct, _ = merge_coincident(unique, eps=eps, keep=0)
    return len(distinct), len(horizontal_planes(distinct, eps=eps)[0])
