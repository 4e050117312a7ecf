"""Geometry the Gathering3D rule needs, frame-free: every function works in the
frame of its input (any frame whose Z axis points up) and returns results in it.

Arrays are ``float64`` of shape ``(n, 3)`` for points in space and ``(n, 2)`` for
points of a horizontal plane (their X and Y). Lengths compared with a tolerance
take an absolute ``eps`` from :mod:`gather3d.tolerance`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# The minimum enclosing circle's inside test forgives this much relative
# rounding: it is numerical hygiene for the incremental algorithm, not a
# decision tolerance (those live in gather3d.tolerance).
_MEC_SLACK = 1e-12

# Below this many points the input order is random enough for Welzl's
# expected-linear bound; above, a fixed shuffle protects against sorted input.
_SHUFFLE_FROM = 16

# From this many points on, points strictly inside the polygon of the extreme
# points in 8, then 32 directions are dropped before Welzl (Akl-Toussaint):
# they cannot touch the MEC. The octagon drops ~90% of a uniform disc cheaply;
# the 32-gon, run on the survivors only (hull points always survive), leaves
# under 1%.
_PREFILTER_FROM = 64
_PREFILTER_DIRS = tuple(
    np.array([[math.cos(2.0 * math.pi * k / m), math.sin(2.0 * math.pi * k / m)] for k in range(m)]) for m in (8, 32)
)

# Scans of at least this many points run in numpy, shorter ones in Python.
_VECTOR_FROM = 48


@dataclass(frozen=True)
class Circle2:
    """A circle of a horizontal plane: centre (X, Y) and radius, in the input's unit."""

    centre_x: float
    centre_y: float
    radius: float

    def distances(self, xy: Array) -> Array:
        """Distance of each point of ``xy`` (shape ``(n, 2)``) from the centre."""
        return np.hypot(xy[:, 0] - self.centre_x, xy[:, 1] - self.centre_y)


def _circle_two(ax: float, ay: float, bx: float, by: float) -> tuple[float, float, float]:
    cx, cy = (ax + bx) / 2.0, (ay + by) / 2.0
    return cx, cy, math.hypot(ax - cx, ay - cy)


def _circumcentre_offset(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float
) -> tuple[float, float] | None:
    """Circumcentre of three points minus the first one, or None when they are (numerically) collinear."""
    bxr, byr = bx - ax, by - ay
    cxr, cyr = cx - ax, cy - ay
    d = 2.0 * (bxr * cyr - byr * cxr)
    if d == 0.0:
        return None
    b2 = bxr * bxr + byr * byr
    c2 = cxr * cxr + cyr * cyr
    ux = (cyr * b2 - byr * c2) / d
    uy = (bxr * c2 - cxr * b2) / d
    if not (math.isfinite(ux) and math.isfinite(uy)):
        return None
    return ux, uy


def _circle_three(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float
) -> tuple[float, float, float] | None:
    """Circumcircle of three points, or None when they are (numerically) collinear."""
    off = _circumcentre_offset(ax, ay, bx, by, cx, cy)
    if off is None:
        return None
    ux, uy = off
    r = math.hypot(ux, uy)
    if not math.isfinite(r):
        return None
    return ax + ux, ay + uy, r


def circumcircle(a: Array, b: Array, c: Array) -> Circle2 | None:
    """The circle through three horizontal points, or None if they are collinear."""
    res = _circle_three(float(a[0]), float(a[1]), float(b[0]), float(b[1]), float(c[0]), float(c[1]))
    return None if res is None else Circle2(*res)


def _drop_interior(xy: Array) -> Array:
    """The points of ``xy`` not strictly inside the polygons of its extremes in 8, then 32 directions.

    Every dropped point is interior to the convex hull, hence strictly inside the
    minimum enclosing circle: the circle of what is kept is the same circle.
    """
    for dirs in _PREFILTER_DIRS:
        if len(xy) < _PREFILTER_FROM:
            break  # Welzl on this few points is cheaper than another pass
        xy = _drop_inside_polygon(xy, dirs)
    return xy


def _drop_inside_polygon(xy: Array, dirs: Array) -> Array:
    """The points of ``xy`` not strictly inside the polygon of its extreme points along ``dirs``
    (unit vectors in counter-clockwise order). Points within a relative 1e-9 of the
    polygon's edges are kept, so rounding never drops a hull point."""
    # Broadcasting, not a matrix product: no BLAS threads for a (n, 2) x (2, m) product.
    proj = xy[:, 0:1] * dirs[None, :, 0] + xy[:, 1:2] * dirs[None, :, 1]
    ext: list[int] = []
    for k in np.argmax(proj, axis=0).tolist():
        if not ext or ext[-1] != k:
            ext.append(k)
    if len(ext) > 1 and ext[0] == ext[-1]:
        ext.pop()
    if len(ext) < 3:
        return xy
    poly = xy[ext]
    edge = np.roll(poly, -1, axis=0) - poly
    extent = float(np.max(proj.max(axis=0) - proj.min(axis=0)))
    margin = 1e-9 * extent * np.hypot(edge[:, 0], edge[:, 1])
    inside = np.ones(len(xy), dtype=np.bool_)
    for (px, py), (ex, ey), m in zip(poly.tolist(), edge.tolist(), margin.tolist(), strict=True):
        # Strictly left of every counter-clockwise edge, by more than the margin.
        inside &= ex * (xy[:, 1] - py) - ey * (xy[:, 0] - px) > m
    kept: Array = xy[~inside]
    return kept


def min_enclosing_circle(xy: Array) -> Circle2:
    """Smallest circle containing every point of ``xy`` (shape ``(n, 2)``, n >= 1).

    Welzl's randomised incremental algorithm in its iterative form: expected
    O(n). The shuffle is a fixed function of ``n``, so the result is a pure
    function of the input. The scans for "the next point outside the current
    circle" run in numpy; the control flow is the textbook one.
    """
    n = len(xy)
    if n == 0:
        raise ValueError("min_enclosing_circle needs at least one point")
    if n >= _PREFILTER_FROM:
        xy = _drop_interior(xy)
        n = len(xy)
    if n > _SHUFFLE_FROM:
        xy = xy[np.random.default_rng(n).permutation(n)]
    xs = np.ascontiguousarray(xy[:, 0], dtype=np.float64)
    ys = np.ascontiguousarray(xy[:, 1], dtype=np.float64)
    xl: list[float] = xs.tolist()
    yl: list[float] = ys.tolist()

    def next_outside(c: tuple[float, float, float], start: int, stop: int) -> int:
        """Index of the first point in [start, stop) outside circle c, or -1."""
        limit = c[2] * (1.0 + _MEC_SLACK)
        if stop - start < _VECTOR_FROM:
            # Short scans: a Python loop beats numpy's per-call overhead.
            for t in range(start, stop):
                if math.hypot(xl[t] - c[0], yl[t] - c[1]) > limit:
                    return t
            return -1
        d = np.hypot(xs[start:stop] - c[0], ys[start:stop] - c[1])
        hits = np.flatnonzero(d > limit)
        return start + int(hits[0]) if len(hits) else -1

    c = (float(xs[0]), float(ys[0]), 0.0)
    i = next_outside(c, 1, n)
    while i >= 0:
        px, py = float(xs[i]), float(ys[i])
        c = (px, py, 0.0)
        j = next_outside(c, 0, i)
        while j >= 0:
            qx, qy = float(xs[j]), float(ys[j])
            c = _circle_two(px, py, qx, qy)
            k = next_outside(c, 0, j)
            while k >= 0:
                sx, sy = float(xs[k]), float(ys[k])
                three = _circle_three(px, py, qx, qy, sx, sy)
                if three is None:
                    # Collinear: the circle on the farthest pair of the three.
                    pairs = [((px, py), (qx, qy)), ((px, py), (sx, sy)), ((qx, qy), (sx, sy))]
                    far = max(pairs, key=lambda ab: math.hypot(ab[0][0] - ab[1][0], ab[0][1] - ab[1][1]))
                    three = _circle_two(far[0][0], far[0][1], far[1][0], far[1][1])
                c = three
                k = next_outside(c, k + 1, j)
            j = next_outside(c, j + 1, i)
        i = next_outside(c, i + 1, n)
    return Circle2(*c)


def _line_deviation(xy: Array, a: Array, b: Array) -> Array:
    """Distance of each point of ``xy`` from the line through ``a`` and ``b`` (a != b)."""
    d = b - a
    rel = xy - a
    dev = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / math.hypot(float(d[0]), float(d[1]))
    return np.asarray(dev, dtype=np.float64)


def _extreme_pair(xy: Array) -> tuple[int, int]:
    """Indices of two far-apart points: the farthest from the centroid, then the farthest from it.

    Frame-independent up to ties, and well conditioned as a base for line and circle tests.
    """
    centre = xy.mean(axis=0)
    i = int(np.argmax(np.hypot(*(xy - centre).T)))
    j = int(np.argmax(np.hypot(*(xy - xy[i]).T)))
    return i, j


def collinear(xy: Array, *, eps: float) -> bool:
    """True when every point of ``xy`` lies within ``eps`` of one line (or all coincide)."""
    if len(xy) <= 2:
        return True
    i, j = _extreme_pair(xy)
    if math.hypot(*(xy[j] - xy[i])) <= eps:
        return True
    return bool(np.all(_line_deviation(xy, xy[i], xy[j]) <= eps))


def cocircle(xy: Array, *, eps: float) -> Circle2 | None:
    """The circle through every point of ``xy`` within ``eps``, or None if there is none.

    Needs at least three points that are not collinear (within ``eps``). The
    circle is the circumcircle of a well-conditioned triple (two far-apart
    points and the point farthest from their line), so robots in different
    frames pick the same circle up to rounding. Any three non-collinear
    points are co-circular.
    """
    if len(xy) < 3 or collinear(xy, eps=eps):
        return None
    i, j = _extreme_pair(xy)
    k = int(np.argmax(_line_deviation(xy, xy[i], xy[j])))
    a = xy[i]
    off = _circumcentre_offset(
        float(a[0]), float(a[1]), float(xy[j][0]), float(xy[j][1]), float(xy[k][0]), float(xy[k][1])
    )
    if off is None:
        return None
    ux, uy = off
    radius = math.hypot(ux, uy)
    if not math.isfinite(radius):
        return None
    # Distance from the circle as (|q - u|^2 - |u|^2) / (|q - u| + |u|) with q, u
    # relative to a point of the triple: no cancellation between two lengths
    # of the size of the radius, which for nearly collinear points is huge and
    # would drown the deviations in rounding.
    q = xy - a
    power = q[:, 0] * (q[:, 0] - 2.0 * ux) + q[:, 1] * (q[:, 1] - 2.0 * uy)
    dev = power / (np.hypot(q[:, 0] - ux, q[:, 1] - uy) + radius)
    if np.all(np.abs(dev) <= eps):
        return Circle2(float(a[0]) + ux, float(a[1]) + uy, radius)
    return None


def snapshot_scale(points: Array) -> float:
    """The tolerance scale of a snapshot: hypot(height spread, horizontal MEC diameter).

    See :mod:`gather3d.tolerance` for why this measure.
    """
    if len(points) == 0:
        return 0.0
    z = points[:, 2]
    z_extent = float(z.max() - z.min())
    mec = min_enclosing_circle(points[:, :2])
    return math.hypot(z_extent, 2.0 * mec.radius)


def merge_coincident(points: Array, *, eps: float, keep: int) -> tuple[Array, int]:
    """Merge points closer than ``eps`` (transitively) into one, as a robot without
    multiplicity detection sees them.

    Each group becomes the mean of its *distinct* points (so how many robots
    share a point does not weigh in), taken as ``first + mean(p - first)`` so
    that a group of exact duplicates becomes exactly that point; except the
    group holding ``points[keep]`` (the observing robot), which becomes exactly
    ``points[keep]`` so that "stay where I am" stays exact. Returns the merged
    points, in order of first appearance, and the index of ``keep``'s group
    among them.
    """
    n = len(points)
    if n < 2:
        return points, keep
    # Fast path (the common case): no two X within eps, so nothing coincides.
    xs_sorted = np.sort(points[:, 0])
    if not np.any(xs_sorted[1:] - xs_sorted[:-1] <= eps):
        return points, keep
    # Exact duplicates always share a group: sweep over the distinct points only
    # (a gathered swarm is hundreds of copies of one point: the sweep would be
    # quadratic in Python), then give every point its distinct point's group.
    uniq, inverse = np.unique(points, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    nu = len(uniq)
    # Sweep along X: only points whose X differ by at most eps can coincide,
    # and only sweep positions whose next X is that close need a look at all.
    order = np.argsort(uniq[:, 0], kind="stable")
    xs = uniq[order, 0]
    starts = np.flatnonzero(xs[1:] - xs[:-1] <= eps)
    parent = list(range(nu))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for pos in starts.tolist():
        a = int(order[pos])
        nxt = pos + 1
        while nxt < nu and xs[nxt] - xs[pos] <= eps:
            b = int(order[nxt])
            if float(np.linalg.norm(uniq[a] - uniq[b])) <= eps:
                ra, rb = root(a), root(b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            nxt += 1

    root_of_uniq = [root(u) for u in range(nu)]
    roots = [root_of_uniq[u] for u in inverse.tolist()]
    if len(set(roots)) == n:
        return points, keep
    group_of: dict[int, int] = {}
    distinct: list[list[int]] = []  # per group, its distinct points (indices into uniq)
    seen: set[int] = set()
    for u, r in zip(inverse.tolist(), roots, strict=True):
        if r not in group_of:
            group_of[r] = len(distinct)
            distinct.append([])
        if u not in seen:
            seen.add(u)
            distinct[group_of[r]].append(u)
    merged = np.array(
        [uniq[m[0]] + (uniq[m] - uniq[m[0]]).mean(axis=0) if len(m) > 1 else uniq[m[0]] for m in distinct],
        dtype=np.float64,
    )
    keep_group = group_of[roots[keep]]
    merged[keep_group] = points[keep]
    return merged, keep_group


def top_plane(points: Array, *, eps: float) -> NDArray[np.intp]:
    """Indices (in input order) of the points on the top horizontal plane PL1.

    The same plane as ``horizontal_planes(points, eps=eps)[0]`` (heights from
    the highest down to the first gap wider than ``eps``), without splitting
    the other planes.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.intp)
    z = points[:, 2]
    zs = np.sort(z)[::-1]
    gaps = np.flatnonzero(zs[:-1] - zs[1:] > eps)
    z_low = zs[gaps[0]] if len(gaps) else zs[-1]
    return np.flatnonzero(z >= z_low)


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
