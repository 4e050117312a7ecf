"""The Gathering3D rule and its geometry as scalar code: one source, run interpreted or compiled.

Every function here works on plain sequences of floats (``xs``, ``ys``, ``zs``:
one coordinate each) and scalars, with loops, ``math`` and lists only. The same
source runs two ways:

- interpreted (the default, and all a robot process ever does): the inputs are
  Python lists, which CPython indexes and adds far faster than numpy scalars;
- compiled by numba (:mod:`gather3d.compiled`, only where asked): the inputs
  are numpy arrays and every function here is compiled from this very source.

So there is one implementation of the rule; :mod:`gather3d.rule` and
:mod:`gather3d.geometry` are its numpy-facing wrappers. Frames: every function
works in the frame of its input (Z up) and returns results in it. Lengths are
compared with an absolute ``eps`` (:mod:`gather3d.tolerance`).

Keep to what both runtimes do alike: no numpy calls, no ``math.hypot`` (CPython's
and the C library's differ in the last bit; :func:`_hypot` is sqrt of the sum of
squares, correctly rounded in both), no ``None`` (a flag says "no result"),
lists of one element type, tuples for results, no keyword arguments to
builtins (hence ``zip`` without ``strict=``: numba does not take it; the
sequences zipped here always have one length). Every function a kernel calls
must be listed in :data:`KERNEL_FUNCTIONS`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

# The minimum enclosing circle's inside test forgives this much relative
# rounding: it is numerical hygiene for the incremental algorithm, not a
# decision tolerance (those live in gather3d.tolerance).
MEC_SLACK = 1e-12

# Above this many points Welzl's input is shuffled (a fixed permutation per
# count), which protects its expected-linear bound against sorted input.
SHUFFLE_FROM = 16

# From this many points on, points strictly inside the polygon of the extreme
# points in 8, then 32 directions are dropped before Welzl (Akl-Toussaint):
# they cannot touch the MEC. The octagon drops ~90% of a uniform disc cheaply;
# the 32-gon, run on the survivors only (hull points always survive), leaves
# under 1%.
PREFILTER_FROM = 64
# Half of each polygon's directions: the other half are their negations.
_COS8 = tuple(math.cos(2.0 * math.pi * k / 8) for k in range(4))
_SIN8 = tuple(math.sin(2.0 * math.pi * k / 8) for k in range(4))
_COS32 = tuple(math.cos(2.0 * math.pi * k / 32) for k in range(16))
_SIN32 = tuple(math.sin(2.0 * math.pi * k / 32) for k in range(16))

SQRT3_2 = math.sqrt(3.0) / 2.0

# top_plane walks down at most this many distinct heights before it sorts them all.
TOP_WALK_STEPS = 4

# Decision cases, in the order of gather3d.rule.Case.
STAY_UNIQUE_TOP = 0
TO_UNIQUE_TOP = 1
TO_TRIANGLE_PEAK = 2
TO_CLOSEST_OF_TWO = 3
TO_CONE_VERTEX = 4
TO_CIRCLE_FROM_INSIDE = 5
TO_CIRCLE_FROM_BELOW = 6
NOT_FINITE = -1
"""Returned instead of a case when an input coordinate is not finite."""

# Kinds of S (gather3d.rule.CircleKind).
NO_CIRCLE = 0
CO_CIRCLE = 1
MIN_ENCLOSING = 2


def _hypot(a: float, b: float) -> float:
    """sqrt(a^2 + b^2), rescaled only where the squares would overflow or underflow."""
    s = a * a + b * b
    if 1e-290 < s < 1e290:
        return math.sqrt(s)
    m = max(abs(a), abs(b))
    if m == 0.0:
        return 0.0
    a /= m
    b /= m
    return m * math.sqrt(a * a + b * b)


def _norm3(a: float, b: float, c: float) -> float:
    """sqrt(a^2 + b^2 + c^2), rescaled only where the squares would overflow or underflow."""
    s = a * a + b * b + c * c
    if 1e-290 < s < 1e290:
        return math.sqrt(s)
    m = max(abs(a), abs(b), abs(c))
    if m == 0.0:
        return 0.0
    a /= m
    b /= m
    c /= m
    return m * math.sqrt(a * a + b * b + c * c)


# ---------------------------------------------------------------- circles


def circle_two(ax: float, ay: float, bx: float, by: float) -> tuple[float, float, float]:
    """The circle on the segment ab as its diameter: (centre x, centre y, radius)."""
    cx, cy = (ax + bx) / 2.0, (ay + by) / 2.0
    return cx, cy, _hypot(ax - cx, ay - cy)


def circumcentre_offset(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> tuple[bool, float, float]:
    """(ok, circumcentre of a, b, c minus a); ok is False when they are (numerically) collinear."""
    bxr, byr = bx - ax, by - ay
    cxr, cyr = cx - ax, cy - ay
    d = 2.0 * (bxr * cyr - byr * cxr)
    if d == 0.0:
        return False, 0.0, 0.0
    b2 = bxr * bxr + byr * byr
    c2 = cxr * cxr + cyr * cyr
    ux = (cyr * b2 - byr * c2) / d
    uy = (bxr * c2 - cxr * b2) / d
    if not (math.isfinite(ux) and math.isfinite(uy)):
        return False, 0.0, 0.0
    return True, ux, uy


def circle_three(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> tuple[bool, float, float, float]:
    """(ok, centre x, centre y, radius) of the circumcircle; ok is False when collinear."""
    ok, ux, uy = circumcentre_offset(ax, ay, bx, by, cx, cy)
    if not ok:
        return False, 0.0, 0.0, 0.0
    r = _hypot(ux, uy)
    if not math.isfinite(r):
        return False, 0.0, 0.0, 0.0
    return True, ax + ux, ay + uy, r


def _drop_inside_polygon(
    xs: Sequence[float], ys: Sequence[float], idx: list[int], dcos: Sequence[float], dsin: Sequence[float]
) -> list[int]:
    """The points ``idx`` not strictly inside the polygon of their extreme points along the
    directions (cos, sin) and their opposites, counter-clockwise (the first half of
    the polygon's directions: the second half are their exact negations, so each
    projection gives two extremes). Points within a relative 1e-9 of the
    polygon's edges are kept, so rounding never drops a hull point."""
    m = len(idx)
    half = len(dcos)
    px = [xs[t] for t in idx]
    py = [ys[t] for t in idx]
    # The first point of greatest and of least projection on each direction, all directions in one
    # pass over the points (compiled, five times faster than a pass per direction and extreme).
    arg = [0] * (2 * half)
    hi = [px[0] * dcos[d] + py[0] * dsin[d] for d in range(half)]
    lo = [hi[d] for d in range(half)]
    for t in range(1, m):
        x, y = px[t], py[t]
        for d in range(half):
            v = x * dcos[d] + y * dsin[d]
            if v > hi[d]:
                hi[d] = v
                arg[d] = t
            elif v < lo[d]:
                lo[d] = v
                arg[d + half] = t
    extent = 0.0
    for d in range(half):
        extent = max(extent, hi[d] - lo[d])
    ext = [arg[0]]
    for d in range(1, 2 * half):
        if ext[-1] != arg[d]:
            ext.append(arg[d])
    if len(ext) > 1 and ext[0] == ext[-1]:
        ext.pop()
    e = len(ext)
    if e < 3:
        return idx
    x0 = [px[ext[q]] for q in range(e)]
    y0 = [py[ext[q]] for q in range(e)]
    ex = [x0[(q + 1) % e] - x0[q] for q in range(e)]
    ey = [y0[(q + 1) % e] - y0[q] for q in range(e)]
    length = [_hypot(ex[q], ey[q]) for q in range(e)]
    # A shortcut for the bulk of the points: those within the polygon's inscribed
    # circle about its vertices' centroid, less 1e-6 of the extent (a thousand
    # times the edge margin below), pass every edge test, so they are not tested.
    gx = sum(x0) / e
    gy = sum(y0) / e
    r_in = -1.0
    if min(length) > 0.0:
        r_in = min([(ex[q] * (gy - y0[q]) - ey[q] * (gx - x0[q])) / length[q] for q in range(e)]) - 1e-6 * extent
    r2 = r_in * r_in if r_in > 0.0 else -1.0
    inside = [t for t in range(m) if (px[t] - gx) * (px[t] - gx) + (py[t] - gy) * (py[t] - gy) >= r2]
    kept = [False] * m  # the points strictly inside every edge are dropped
    for t in inside:
        kept[t] = True
    for q in range(e):
        margin = 1e-9 * extent * length[q]
        # Strictly left of every counter-clockwise edge, by more than the margin.
        ux, uy, vx, vy = ex[q], ey[q], x0[q], y0[q]
        inside = [t for t in inside if ux * (py[t] - vy) - uy * (px[t] - vx) > margin]
    for t in inside:
        kept[t] = False
    return [idx[t] for t in range(m) if kept[t]]


def drop_interior(xs: Sequence[float], ys: Sequence[float], idx: list[int]) -> list[int]:
    """The points ``idx`` not strictly inside the polygons of their extremes in 8, then 32 directions.

    Every dropped point is interior to the convex hull, hence strictly inside the
    minimum enclosing circle: the circle of what is kept is the same circle.
    """
    if len(idx) >= PREFILTER_FROM:
        idx = _drop_inside_polygon(xs, ys, idx, _COS8, _SIN8)
        if len(idx) >= PREFILTER_FROM:  # Welzl on fewer points is cheaper than another pass
            idx = _drop_inside_polygon(xs, ys, idx, _COS32, _SIN32)
    return idx


def _permute(idx: list[int]) -> list[int]:
    """``idx`` in a fixed pseudo-random order that depends only on its length (Fisher-Yates, LCG)."""
    n = len(idx)
    out = [idx[t] for t in range(n)]
    state = n
    for t in range(n - 1, 0, -1):
        state = (1103515245 * state + 12345) % 2147483648  # stays below 2**62: exact in int64
        j = state % (t + 1)
        out[t], out[j] = out[j], out[t]
    return out


def _next_outside(ox: list[float], oy: list[float], cx: float, cy: float, r: float, start: int, stop: int) -> int:
    """Index of the first point in [start, stop) outside circle (cx, cy, r), or -1."""
    limit = r * (1.0 + MEC_SLACK)
    for t in range(start, stop):
        dx, dy = ox[t] - cx, oy[t] - cy
        s = dx * dx + dy * dy
        d = math.sqrt(s) if 1e-290 < s < 1e290 else _hypot(dx, dy)  # _hypot, inlined: the hot loop
        if d > limit:
            return t
    return -1


def min_enclosing_circle(xs: Sequence[float], ys: Sequence[float], idx: list[int]) -> tuple[float, float, float]:
    """Smallest circle holding the points ``idx`` of (xs, ys), len(idx) >= 1: (centre x, centre y, radius).

    Welzl's randomised incremental algorithm in its iterative form: expected
    O(n). The shuffle is a fixed function of the count, so the result is a
    pure function of the input.
    """
    idx = drop_interior(xs, ys, idx)
    if len(idx) > SHUFFLE_FROM:
        idx = _permute(idx)
    n = len(idx)
    ox = [xs[t] for t in idx]
    oy = [ys[t] for t in idx]
    cx, cy, r = ox[0], oy[0], 0.0
    i = _next_outside(ox, oy, cx, cy, r, 1, n)
    while i >= 0:
        px, py = ox[i], oy[i]
        cx, cy, r = px, py, 0.0
        j = _next_outside(ox, oy, cx, cy, r, 0, i)
        while j >= 0:
            qx, qy = ox[j], oy[j]
            cx, cy, r = circle_two(px, py, qx, qy)
            k = _next_outside(ox, oy, cx, cy, r, 0, j)
            while k >= 0:
                sx, sy = ox[k], oy[k]
                ok, tx, ty, tr = circle_three(px, py, qx, qy, sx, sy)
                if ok:
                    cx, cy, r = tx, ty, tr
                else:
                    # Collinear: the circle on the farthest pair of the three (the first if tied).
                    d_pq = _hypot(px - qx, py - qy)
                    d_ps = _hypot(px - sx, py - sy)
                    d_qs = _hypot(qx - sx, qy - sy)
                    if d_pq >= d_ps and d_pq >= d_qs:
                        cx, cy, r = circle_two(px, py, qx, qy)
                    elif d_ps >= d_qs:
                        cx, cy, r = circle_two(px, py, sx, sy)
                    else:
                        cx, cy, r = circle_two(qx, qy, sx, sy)
                k = _next_outside(ox, oy, cx, cy, r, k + 1, j)
            j = _next_outside(ox, oy, cx, cy, r, j + 1, i)
        i = _next_outside(ox, oy, cx, cy, r, i + 1, n)
    return cx, cy, r


# ---------------------------------------------------------------- lines and co-circles


def extreme_pair(xs: Sequence[float], ys: Sequence[float]) -> tuple[int, int]:
    """Indices of two far-apart points: the farthest from the centroid, then the farthest from it.

    Frame-independent up to ties, and well conditioned as a base for line and circle tests.
    """
    n = len(xs)
    mx = 0.0
    my = 0.0
    for t in range(n):
        mx += xs[t]
        my += ys[t]
    mx /= n
    my /= n
    i = _farthest(xs, ys, mx, my)
    return i, _farthest(xs, ys, xs[i], ys[i])


def _farthest(xs: Sequence[float], ys: Sequence[float], cx: float, cy: float) -> int:
    """Index of the first point farthest from (cx, cy)."""
    at = 0
    best = -1.0
    for t in range(len(xs)):
        dx, dy = xs[t] - cx, ys[t] - cy
        s = dx * dx + dy * dy
        d = math.sqrt(s) if 1e-290 < s < 1e290 else _hypot(dx, dy)  # _hypot, inlined: the hot loop
        if d > best:
            best, at = d, t
    return at


def _line_deviations(xs: Sequence[float], ys: Sequence[float], i: int, j: int) -> list[float]:
    """Distance of every point from the line through points i and j (i != j)."""
    ax, ay = xs[i], ys[i]
    dx, dy = xs[j] - ax, ys[j] - ay
    norm = _hypot(dx, dy)
    return [abs((x - ax) * dy - (y - ay) * dx) / norm for x, y in zip(xs, ys)]  # noqa: B905


def collinear(xs: Sequence[float], ys: Sequence[float], eps: float) -> bool:
    """True when every point lies within ``eps`` of one line (or all coincide)."""
    if len(xs) <= 2:
        return True
    i, j = extreme_pair(xs, ys)
    if _hypot(xs[j] - xs[i], ys[j] - ys[i]) <= eps:
        return True
    return max(_line_deviations(xs, ys, i, j)) <= eps


def cocircle(xs: Sequence[float], ys: Sequence[float], eps: float) -> tuple[bool, float, float, float]:
    """(ok, centre x, centre y, radius) of the circle through every point within ``eps``.

    ok is False when there is none. Needs at least three points that are not
    collinear (within ``eps``). The circle is the circumcircle of a
    well-conditioned triple (two far-apart points and the point farthest from
    their line), so robots in different frames pick the same circle up to
    rounding. Any three non-collinear points are co-circular.
    """
    n = len(xs)
    if n < 3:
        return False, 0.0, 0.0, 0.0
    i, j = extreme_pair(xs, ys)
    if _hypot(xs[j] - xs[i], ys[j] - ys[i]) <= eps:
        return False, 0.0, 0.0, 0.0  # all coincide: collinear
    dev = _line_deviations(xs, ys, i, j)
    worst = max(dev)
    if worst <= eps:
        return False, 0.0, 0.0, 0.0  # collinear
    k = dev.index(worst)
    ax, ay = xs[i], ys[i]
    ok, ux, uy = circumcentre_offset(ax, ay, xs[j], ys[j], xs[k], ys[k])
    if not ok:
        return False, 0.0, 0.0, 0.0
    radius = _hypot(ux, uy)
    if not math.isfinite(radius):
        return False, 0.0, 0.0, 0.0
    # Distance from the circle as (|q - u|^2 - |u|^2) / (|q - u| + |u|) with q, u
    # relative to a point of the triple: no cancellation between two lengths
    # of the size of the radius, which for nearly collinear points is huge and
    # would drown the deviations in rounding.
    for t in range(n):
        qx, qy = xs[t] - ax, ys[t] - ay
        power = qx * (qx - 2.0 * ux) + qy * (qy - 2.0 * uy)
        if not abs(power / (_hypot(qx - ux, qy - uy) + radius)) <= eps:
            return False, 0.0, 0.0, 0.0
    return True, ax + ux, ay + uy, radius


# ---------------------------------------------------------------- merging and planes


def snapshot_scale(xs: Sequence[float], ys: Sequence[float], zs: Sequence[float]) -> float:
    """The tolerance scale: hypot(height spread, horizontal MEC diameter) (see gather3d.tolerance)."""
    n = len(zs)
    if n == 0:
        return 0.0
    z_lo, z_hi = min(zs), max(zs)
    _, _, r = min_enclosing_circle(xs, ys, list(range(n)))
    return _hypot(z_hi - z_lo, 2.0 * r)


def _root(parent: list[int], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def merge_coincident(
    xs: Sequence[float], ys: Sequence[float], zs: Sequence[float], eps: float, keep: int
) -> tuple[bool, int, list[float], list[float], list[float]]:
    """(merged, index of keep's group, merged X, Y, Z): points closer than ``eps``
    (transitively) become one, as a robot without multiplicity detection sees them.

    When nothing merges, ``merged`` is False and the lists are empty (the points
    are the input). Else each group, in order of first appearance, is the mean of
    its *distinct* points taken as ``first + mean(p - first)`` (a group of exact
    duplicates is exactly that point), except ``keep``'s group, which is exactly
    ``points[keep]`` so that "stay where I am" stays exact.
    """
    n = len(xs)
    none: list[float] = [0.0] * 0
    if n < 2:
        return False, keep, none, none, none
    # The common case: no two X within eps, so nothing coincides.
    sx = sorted(xs)
    close = False
    for t in range(n - 1):
        if sx[t + 1] - sx[t] <= eps:
            close = True
            break
    if not close:
        return False, keep, none, none, none
    # Exact duplicates always share a group: sort lexicographically and sweep over
    # the distinct points only (a gathered swarm is hundreds of copies of one point).
    keys = [(xs[t], ys[t], zs[t], t) for t in range(n)]
    keys.sort()
    # Distinct points in lexicographic (so X) order; uid[t] is point t's.
    ux = [keys[0][0]]
    uy = [keys[0][1]]
    uz = [keys[0][2]]
    uid = [0] * n
    uid[keys[0][3]] = 0
    for t in range(1, n):
        a, b = keys[t - 1], keys[t]
        if not (a[0] == b[0] and a[1] == b[1] and a[2] == b[2]):
            ux.append(b[0])
            uy.append(b[1])
            uz.append(b[2])
        uid[b[3]] = len(ux) - 1
    nu = len(ux)
    parent = list(range(nu))
    # Sweep along X: only points whose X differ by at most eps can coincide.
    for pos in range(nu - 1):
        if ux[pos + 1] - ux[pos] > eps:
            continue
        nxt = pos + 1
        while nxt < nu and ux[nxt] - ux[pos] <= eps:
            if _norm3(ux[pos] - ux[nxt], uy[pos] - uy[nxt], uz[pos] - uz[nxt]) <= eps:
                ra, rb = _root(parent, pos), _root(parent, nxt)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            nxt += 1
    group_of_root = [-1] * nu
    first = [0] * 0  # per group, its first distinct point
    count = [0] * 0  # per group, how many distinct points
    sx = [0.0] * 0  # per group, the sums of offsets from the first
    sy = [0.0] * 0
    sz = [0.0] * 0
    seen = [False] * nu
    for t in range(n):
        u = uid[t]
        r = _root(parent, u)
        g = group_of_root[r]
        if g < 0:
            g = len(first)
            group_of_root[r] = g
            first.append(u)
            count.append(0)
            sx.append(0.0)
            sy.append(0.0)
            sz.append(0.0)
        if not seen[u]:
            seen[u] = True
            f = first[g]
            count[g] += 1
            sx[g] += ux[u] - ux[f]
            sy[g] += uy[u] - uy[f]
            sz[g] += uz[u] - uz[f]
    m = len(first)
    if m == n:
        return False, keep, none, none, none
    mx = [0.0] * m
    my = [0.0] * m
    mz = [0.0] * m
    for g in range(m):
        f = first[g]
        if count[g] == 1:
            mx[g], my[g], mz[g] = ux[f], uy[f], uz[f]
        else:
            mx[g] = ux[f] + sx[g] / count[g]
            my[g] = uy[f] + sy[g] / count[g]
            mz[g] = uz[f] + sz[g] / count[g]
    keep_group = group_of_root[_root(parent, uid[keep])]
    mx[keep_group], my[keep_group], mz[keep_group] = xs[keep], ys[keep], zs[keep]
    return True, keep_group, mx, my, mz


def top_plane(zs: Sequence[float], eps: float) -> list[int]:
    """Indices (in input order) of the points on the top horizontal plane PL1: heights from
    the highest down to the first gap wider than ``eps``."""
    n = len(zs)
    if n == 0:
        return [0] * 0
    # Walk down the distinct heights from the highest, one pass each, while the step to the
    # next one is at most eps: the plane usually holds a few of them, so this beats a sort
    # (at n = 1,000, compiled: ~40 us a decision). The walk gives the z_low of the sorted
    # scan below (its only non-zero gaps are those between consecutive distinct heights);
    # a plane of many heights gets the sort.
    z_low = max(zs)
    found = False
    for _ in range(TOP_WALK_STEPS):
        below = [z for z in zs if z < z_low]
        if len(below) == 0 or z_low - max(below) > eps:
            found = True
            break
        z_low = max(below)
    if not found:
        heights = sorted([zs[t] for t in range(n)])
        z_low = heights[0]
        for t in range(n - 1, 0, -1):
            if heights[t] - heights[t - 1] > eps:
                z_low = heights[t]
                break
    return [t for t in range(n) if zs[t] >= z_low]


# ---------------------------------------------------------------- the rule

KernelDecision = tuple[
    int, float, float, float, bool, float, int, float, int, float, float, float, int, list[float], list[int],
]  # fmt: skip
"""What :func:`decide` returns (see there); :class:`gather3d.rule.Decision` reads it."""


def _closest(px: list[float], py: list[float], pz: list[float], me: int, cands: list[int], eps: float) -> list[int]:
    """ClosestPoint: the candidates (indices) tied for nearest to ``me``, smallest (X, Y, Z) first."""
    dist = [_norm3(px[c] - px[me], py[c] - py[me], pz[c] - pz[me]) for c in cands]
    least = min(dist)
    tied = [cands[t] for t in range(len(cands)) if dist[t] <= least + eps]
    # Insertion sort by (X, Y, Z): ties are rare and few.
    for t in range(1, len(tied)):
        c = tied[t]
        s = t
        while s > 0 and (px[tied[s - 1]], py[tied[s - 1]], pz[tied[s - 1]]) > (px[c], py[c], pz[c]):
            tied[s] = tied[s - 1]
            s -= 1
        tied[s] = c
    return tied


def decide(xyz: Sequence[float], self_index: int, use_cocircle: bool, rel_tol: float) -> KernelDecision:
    """ComputeDestination3D for the robot at point ``self_index`` of ``xyz`` (the points'
    coordinates, X, Y, Z of each in turn; n >= 1 points, 0 <= self_index < n).

    Returns, in this order: the case (:data:`NOT_FINITE`, the rest
    meaningless, when a coordinate is not finite); the destination; whether it is
    exactly the robot's position (a null move); the tolerance scale (the
    tolerance is ``rel_tol * scale``); the robot's index among the positions;
    the top height; the kind of S, its centre and radius (kind :data:`NO_CIRCLE`
    when not built); the number of candidates; the merged positions, flat as
    ``xyz`` (empty when nothing merged: the positions are the input); and the
    indices, into the positions: the h top positions, then h flags (1 when that
    top position is on S; all 1 for h <= 2), then the candidates (the ClosestPoint
    ties, smallest (X, Y, Z) first, the destination first; for a robot below a
    unique top, that position; none when the robot climbs or stays).
    Packed so: numba boxes two lists faster than seven.
    """
    for v in xyz:
        # v - v is 0 for a finite v and NaN for an infinite or NaN one (no fast-math in numba).
        if v - v != 0.0:
            return NOT_FINITE, 0.0, 0.0, 0.0, False, 0.0, 0, 0.0, NO_CIRCLE, 0.0, 0.0, 0.0, 0, [0.0] * 0, [0] * 0
    xs = list(xyz[0::3])
    ys = list(xyz[1::3])
    zs = list(xyz[2::3])
    scale = snapshot_scale(xs, ys, zs)
    eps = rel_tol * scale
    merged, me, mx, my, mz = merge_coincident(xs, ys, zs, eps, self_index)
    flat = [0.0] * 0
    if merged:
        px, py, pz = mx, my, mz
        flat = [0.0] * (3 * len(px))
        for t in range(len(px)):
            flat[3 * t], flat[3 * t + 1], flat[3 * t + 2] = px[t], py[t], pz[t]
    else:
        px, py, pz = xs, ys, zs
    top = top_plane(pz, eps)
    h = len(top)
    top_height = pz[top[0]]
    my_top = -1  # the robot's place among the top indices, or -1 below the plane
    for t in range(h):
        top_height = max(top_height, pz[top[t]])
        if top[t] == me:
            my_top = t
    on = [True] * h
    kind = NO_CIRCLE
    cx = cy = r = 0.0
    cands = [0] * 0
    if h == 1:
        if my_top >= 0:
            case, dx, dy, dz = STAY_UNIQUE_TOP, px[me], py[me], pz[me]
        else:
            case, dx, dy, dz = TO_UNIQUE_TOP, px[top[0]], py[top[0]], pz[top[0]]
            cands = [top[0]]
    elif h == 2:
        a, b = top[0], top[1]
        if my_top >= 0:
            case = TO_TRIANGLE_PEAK
            side = _hypot(px[a] - px[b], py[a] - py[b])
            dx, dy, dz = (px[a] + px[b]) / 2.0, (py[a] + py[b]) / 2.0, max(pz[a], pz[b]) + SQRT3_2 * side
        else:
            case = TO_CLOSEST_OF_TWO
            cands = _closest(px, py, pz, me, top, eps)
            dx, dy, dz = px[cands[0]], py[cands[0]], pz[cands[0]]
    else:
        tx = [px[t] for t in top]
        ty = [py[t] for t in top]
        ok = False
        if use_cocircle:
            ok, cx, cy, r = cocircle(tx, ty, eps)
        if ok:
            # cocircle() checked every position, in a form that stays exact for
            # huge circles; recomputing |p - c| - r here would not.
            kind = CO_CIRCLE
        else:
            kind = MIN_ENCLOSING
            cx, cy, r = min_enclosing_circle(tx, ty, list(range(h)))
            for t in range(h):
                on[t] = abs(_hypot(tx[t] - cx, ty[t] - cy) - r) <= eps
        if my_top >= 0 and on[my_top]:
            case, dx, dy, dz = TO_CONE_VERTEX, cx, cy, top_height + r
        else:
            case = TO_CIRCLE_FROM_INSIDE if my_top >= 0 else TO_CIRCLE_FROM_BELOW
            cands = _closest(px, py, pz, me, [top[t] for t in range(h) if on[t]], eps)
            dx, dy, dz = px[cands[0]], py[cands[0]], pz[cands[0]]
    null = dx == px[me] and dy == py[me] and dz == pz[me]
    indices = [0] * (2 * h + len(cands))
    for t in range(h):
        indices[t] = top[t]
        indices[h + t] = 1 if on[t] else 0
    for t in range(len(cands)):
        indices[2 * h + t] = cands[t]
    return case, dx, dy, dz, null, scale, me, top_height, kind, cx, cy, r, len(cands), flat, indices


KERNEL_FUNCTIONS = (
    "_hypot",
    "_norm3",
    "circle_two",
    "circumcentre_offset",
    "circle_three",
    "_drop_inside_polygon",
    "drop_interior",
    "_permute",
    "_next_outside",
    "min_enclosing_circle",
    "extreme_pair",
    "_farthest",
    "_line_deviations",
    "collinear",
    "cocircle",
    "snapshot_scale",
    "_root",
    "merge_coincident",
    "top_plane",
    "_closest",
    "decide",
)
"""Every function of this module, as :mod:`gather3d.compiled` compiles them."""
