"""The Gathering3D rule (Bhagat, Gan Chaudhuri, Mukhopadhyaya): ComputeDestination3D
with CheckLevel3D, ComputeCircle3D, ComputeConeVertex, ComputeTrianglePeak3D and
ClosestPoint, as one pure function of a robot's snapshot.

Frame: the snapshot and every point of the returned :class:`Decision` are in the
same frame, any frame whose Z axis points up (a robot's local frame has its
origin at the robot, its own X/Y directions, handedness and unit). Nothing here
reads a clock, does I/O or keeps state. The choices made where the paper is
silent are listed, with their reasons, in ``docs/algorithm.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from gather3d.geometry import (
    Array,
    Circle2,
    cocircle,
    merge_coincident,
    min_enclosing_circle,
    snapshot_scale,
    top_plane,
)
from gather3d.tolerance import REL_TOL, Tolerance

SQRT3_2 = math.sqrt(3.0) / 2.0


class Case(StrEnum):
    """Which branch of ComputeDestination3D decided: top-plane size and the robot's level."""

    STAY_UNIQUE_TOP = "stay_unique_top"
    """|RPL1| = 1 and the robot is that position: it stays."""
    TO_UNIQUE_TOP = "to_unique_top"
    """|RPL1| = 1, robot below: it goes to the top position."""
    TO_TRIANGLE_PEAK = "to_triangle_peak"
    """|RPL1| = 2, robot on top: it climbs to the peak T of the equilateral triangle."""
    TO_CLOSEST_OF_TWO = "to_closest_of_two"
    """|RPL1| = 2, robot below: it goes to the nearer of the two top positions."""
    TO_CONE_VERTEX = "to_cone_vertex"
    """|RPL1| >= 3, robot on S: it climbs the 45-degree cone to its vertex V."""
    TO_CIRCLE_FROM_INSIDE = "to_circle_from_inside"
    """|RPL1| >= 3, robot on the top plane inside S: it goes to the nearest position of CS."""
    TO_CIRCLE_FROM_BELOW = "to_circle_from_below"
    """|RPL1| >= 3, robot below the top plane: it goes to the nearest position of CS."""


_ON_TOP_CASES = frozenset(
    {Case.STAY_UNIQUE_TOP, Case.TO_TRIANGLE_PEAK, Case.TO_CONE_VERTEX, Case.TO_CIRCLE_FROM_INSIDE}
)


class CircleKind(StrEnum):
    """Which circle S is: the circle of co-circularity or the minimum enclosing circle."""

    CO_CIRCLE = "co_circle"
    MIN_ENCLOSING = "min_enclosing"


@dataclass(frozen=True)
class Circle3:
    """The circle S on the top plane, in the snapshot's frame."""

    centre: Array
    radius: float
    kind: CircleKind


@dataclass(frozen=True)
class Decision:
    """A destination and every reason for it, in the snapshot's frame.

    ``positions`` are the distinct positions the rule worked on (after merging
    coincident points) and ``self_index`` is the robot's own among them.
    ``top_count`` is |RPL1|; ``top_positions`` those positions; ``circle`` is S
    (None when |RPL1| < 3); ``on_circle`` is CS (for |RPL1| <= 2 the top
    positions themselves); ``cone_vertex`` is V and ``triangle_peak`` T when
    computed; ``candidates`` are the CS positions tied for ClosestPoint (the
    destination is one of them; for |RPL1| = 1 and a robot below, the one top
    position) and is empty when the robot climbs or stays.
    ``top_height`` is the highest height on the top plane (its positions differ
    by at most the tolerance); V and T are built on it.
    """

    destination: Array
    case: Case
    positions: Array
    self_index: int
    top_count: int
    top_height: float
    top_positions: Array
    on_circle: Array
    circle: Circle3 | None
    cone_vertex: Array | None
    triangle_peak: Array | None
    candidates: Array
    tolerance: Tolerance

    @property
    def on_top_plane(self) -> bool:
        """Whether the robot is on the top plane PL1 (CheckLevel3D returned 1)."""
        return self.case in _ON_TOP_CASES

    @property
    def is_null_move(self) -> bool:
        """True when the destination is the robot's own position (it stays)."""
        return bool(np.array_equal(self.destination, self.positions[self.self_index]))


Rule = Callable[..., Decision]
"""A robot rule: ``rule(points, *, self_index) -> Decision`` (see :func:`gathering3d`)."""

_EMPTY = np.zeros((0, 3), dtype=np.float64)


def _validate(points: NDArray[np.float64], self_index: int) -> Array:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must have shape (n, 3) with n >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    if not 0 <= self_index < len(pts):
        raise ValueError(f"self_index {self_index} out of range for {len(pts)} points")
    return pts


def closest_point(me: Array, candidates: Array, *, eps: float) -> tuple[Array, Array]:
    """ClosestPoint: the candidate nearest ``me`` (3D Euclidean) and all those tied with it.

    Ties (distances within ``eps`` of the least) are broken by the smallest
    (X, Y, Z) in the caller's frame: deterministic for the robot, arbitrary as
    seen from outside since every robot has its own frame.
    """
    dist = np.linalg.norm(candidates - me, axis=1)
    tied = candidates[dist <= dist.min() + eps]
    if len(tied) > 1:
        tied = tied[np.lexsort((tied[:, 2], tied[:, 1], tied[:, 0]))]
    return tied[0].copy(), tied


def triangle_peak(a: Array, b: Array) -> Array:
    """ComputeTrianglePeak3D: apex T of the upward equilateral triangle on two same-height points.

    The base is the horizontal segment between ``a`` and ``b``; it is taken at
    the higher of their two heights (they differ by at most the tolerance), the
    same "top height" the cone vertex uses, so the climb never goes down.
    """
    side = math.hypot(float(a[0] - b[0]), float(a[1] - b[1]))
    base_z = max(float(a[2]), float(b[2]))
    return np.array([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, base_z + SQRT3_2 * side])


def cone_vertex(circle: Circle3) -> Array:
    """ComputeConeVertex: apex V of the upward 45-degree cone on S (height = radius)."""
    return np.asarray(circle.centre + np.array([0.0, 0.0, circle.radius]), dtype=np.float64)


def compute_circle(
    top_xy: Array, *, top_height: float, tol: Tolerance, use_cocircle: bool
) -> tuple[Circle3, NDArray[np.bool_]]:
    """ComputeCircle3D: S for the top positions and the mask of those on it (CS).

    S is the circle of co-circularity when all positions lie on one circle (within
    tolerance; any three non-collinear ones do), else their minimum enclosing
    circle. CS is every top position within tolerance of S.
    """
    circle2: Circle2 | None = cocircle(top_xy, eps=tol.eps) if use_cocircle else None
    kind = CircleKind.CO_CIRCLE
    if circle2 is None:
        circle2 = min_enclosing_circle(top_xy)
        kind = CircleKind.MIN_ENCLOSING
    if kind is CircleKind.CO_CIRCLE:
        # cocircle() checked every position, in a form that stays exact for
        # huge circles; recomputing |p - c| - r here would not.
        on = np.ones(len(top_xy), dtype=np.bool_)
    else:
        on = np.abs(circle2.distances(top_xy) - circle2.radius) <= tol.eps
    centre = np.array([circle2.centre_x, circle2.centre_y, top_height])
    return Circle3(centre=centre, radius=circle2.radius, kind=kind), on


def decide(
    points: NDArray[np.float64], *, self_index: int, use_cocircle: bool = True, rel_tol: float = REL_TOL
) -> Decision:
    """ComputeDestination3D with its knobs exposed: :func:`gathering3d` is
    ``decide(points, self_index=i)``, :func:`gathering3d_mec` adds
    ``use_cocircle=False``. ``rel_tol`` scales the tolerance (see
    :mod:`gather3d.tolerance`); anything but the default is for studying
    decision boundaries, not for robots.
    """
    raw = _validate(points, self_index)
    tol = Tolerance.from_scale(snapshot_scale(raw), rel_tol=rel_tol)
    pts, me_index = merge_coincident(raw, eps=tol.eps, keep=self_index)
    me = pts[me_index]

    top_idx = top_plane(pts, eps=tol.eps)
    top = pts[top_idx]
    top_height = float(top[:, 2].max())
    on_top = bool(np.any(top_idx == me_index))  # CheckLevel3D(...) == 1
    h = len(top_idx)

    circle: Circle3 | None = None
    vertex: Array | None = None
    peak: Array | None = None
    candidates = _EMPTY
    on_circle = top
    if h == 1:
        if on_top:
            case, dest = Case.STAY_UNIQUE_TOP, me.copy()
        else:
            case, dest = Case.TO_UNIQUE_TOP, top[0].copy()
            candidates = top
    elif h == 2:
        if on_top:
            case = Case.TO_TRIANGLE_PEAK
            peak = triangle_peak(top[0], top[1])
            dest = peak.copy()
        else:
            case = Case.TO_CLOSEST_OF_TWO
            dest, candidates = closest_point(me, top, eps=tol.eps)
    else:
        circle, on_mask = compute_circle(top[:, :2], top_height=top_height, tol=tol, use_cocircle=use_cocircle)
        on_circle = top[on_mask]
        me_on_circle = on_top and bool(on_mask[int(np.nonzero(top_idx == me_index)[0][0])])
        if me_on_circle:
            case = Case.TO_CONE_VERTEX
            vertex = cone_vertex(circle)
            dest = vertex.copy()
        else:
            case = Case.TO_CIRCLE_FROM_INSIDE if on_top else Case.TO_CIRCLE_FROM_BELOW
            dest, candidates = closest_point(me, on_circle, eps=tol.eps)

    return Decision(
        destination=dest,
        case=case,
        positions=pts,
        self_index=me_index,
        top_count=h,
        top_height=top_height,
        top_positions=top,
        on_circle=on_circle,
        circle=circle,
        cone_vertex=vertex,
        triangle_peak=peak,
        candidates=candidates,
        tolerance=tol,
    )


def gathering3d(points: NDArray[np.float64], *, self_index: int) -> Decision:
    """The paper's rule: where the robot at ``points[self_index]`` goes, and why.

    ``points`` (shape ``(n, 3)``, finite) are the positions the robot sees, itself
    included, in any frame whose Z axis points up; coincident points (within
    tolerance) count once. The decision is in the same frame.
    Raises ValueError for an empty, misshapen or non-finite snapshot or a bad index.
    """
    return decide(points, self_index=self_index)


def gathering3d_mec(points: NDArray[np.float64], *, self_index: int) -> Decision:
    """Comparison variant: like :func:`gathering3d` but S is always the minimum enclosing circle."""
    return decide(points, self_index=self_index, use_cocircle=False)


RULES: dict[str, Rule] = {"gathering3d": gathering3d, "gathering3d-mec": gathering3d_mec}
"""Rules by the name ``--algorithm`` takes."""
