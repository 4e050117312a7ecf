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

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property, partial

import numpy as np
from numpy.typing import NDArray

from gather3d import kernel
from gather3d.compiled import compiled_decide
from gather3d.geometry import Array
from gather3d.kernel import KernelDecision
from gather3d.tolerance import REL_TOL, Tolerance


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


CASES_BY_CODE = (
    Case.STAY_UNIQUE_TOP,
    Case.TO_UNIQUE_TOP,
    Case.TO_TRIANGLE_PEAK,
    Case.TO_CLOSEST_OF_TWO,
    Case.TO_CONE_VERTEX,
    Case.TO_CIRCLE_FROM_INSIDE,
    Case.TO_CIRCLE_FROM_BELOW,
)
"""Case by the kernel's case code (gather3d.kernel.STAY_UNIQUE_TOP ...)."""

_KINDS = {kernel.CO_CIRCLE: CircleKind.CO_CIRCLE, kernel.MIN_ENCLOSING: CircleKind.MIN_ENCLOSING}

_EMPTY = np.zeros((0, 3), dtype=np.float64)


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

    A Decision made by the rule comes from the one pass of
    :func:`gather3d.kernel.decide`; the arrays of its reasons (positions, top
    positions, CS, S, V, T, candidates, tolerance) are built from that pass's
    output when first read (:class:`_Reasons`): the sim engine reads only the
    case and the destination.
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

    @classmethod
    def _from_kernel(cls, out: KernelDecision, raw: Array, rel_tol: float) -> Decision:
        """The Decision of a kernel pass, its reasons left to :meth:`__getattr__`."""
        case, dx, dy, dz, null, _, me, top_height, _, _, _, _, n_cand, _, indices = out
        decision = object.__new__(cls)
        vars(decision).update(
            destination=np.array((dx, dy, dz)),
            case=CASES_BY_CODE[case],
            self_index=me,
            top_count=(len(indices) - n_cand) // 2,
            top_height=top_height,
            _null_move=null,
            _kernel_pass=(out, raw, rel_tol),
        )
        return decision

    def __getattr__(self, name: str) -> object:
        # Called only for an attribute not (yet) in the instance: a reason of a
        # Decision made by the rule, built now from its kernel pass and kept.
        state = vars(self)
        kernel_pass = state.get("_kernel_pass")
        if kernel_pass is None or name not in _LAZY_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        reasons = state.get("_reasons")
        if reasons is None:
            reasons = state["_reasons"] = _Reasons(*kernel_pass)
        value = state[name] = getattr(reasons, name)
        return value

    def drop_reasons(self) -> None:
        """Forget what the reasons not yet read are built from (the snapshot, n points).

        For a holder that needs only the destination and the case: the sim engine
        keeps every robot's pending decision at once, and n snapshots of n points
        made its memory grow as n^2 (2 GB at n = 5,000). A reason read afterwards
        raises AttributeError.
        """
        vars(self).pop("_kernel_pass", None)

    @property
    def on_top_plane(self) -> bool:
        """Whether the robot is on the top plane PL1 (CheckLevel3D returned 1)."""
        return self.case in _ON_TOP_CASES

    @property
    def is_null_move(self) -> bool:
        """True when the destination is the robot's own position (it stays)."""
        null = vars(self).get("_null_move")
        if null is not None:  # the kernel compared the same floats
            return bool(null)
        return bool(np.array_equal(self.destination, self.positions[self.self_index]))


class _Reasons:
    """A kernel pass's output, turned into the reason fields of its :class:`Decision` on demand."""

    def __init__(self, out: KernelDecision, raw: Array, rel_tol: float) -> None:
        self._out = out
        self._raw = raw
        self._rel_tol = rel_tol
        self._h = (len(out[14]) - out[12]) // 2

    @cached_property
    def tolerance(self) -> Tolerance:
        return Tolerance.from_scale(self._out[5], rel_tol=self._rel_tol)

    @cached_property
    def positions(self) -> Array:
        merged = self._out[13]
        if len(merged) == 0:
            return self._raw
        return np.array(merged, dtype=np.float64).reshape(-1, 3)

    @cached_property
    def _indices(self) -> NDArray[np.intp]:
        return np.asarray(self._out[14], dtype=np.intp)

    @cached_property
    def top_positions(self) -> Array:
        top: Array = self.positions[self._indices[: self._h]]
        return top

    @cached_property
    def on_circle(self) -> Array:
        on: Array = self.top_positions[self._indices[self._h : 2 * self._h] == 1]
        return on

    @cached_property
    def circle(self) -> Circle3 | None:
        kind, cx, cy, r = self._out[8:12]
        if kind == kernel.NO_CIRCLE:
            return None
        return Circle3(centre=np.array([cx, cy, self._out[7]]), radius=float(r), kind=_KINDS[int(kind)])

    @cached_property
    def cone_vertex(self) -> Array | None:
        return np.array(self._out[1:4]) if self._out[0] == kernel.TO_CONE_VERTEX else None

    @cached_property
    def triangle_peak(self) -> Array | None:
        return np.array(self._out[1:4]) if self._out[0] == kernel.TO_TRIANGLE_PEAK else None

    @cached_property
    def candidates(self) -> Array:
        cands = self._indices[2 * self._h :]
        if len(cands) == 0:
            return _EMPTY
        picked: Array = self.positions[cands]
        return picked


_LAZY_FIELDS = frozenset(
    {"positions", "top_positions", "on_circle", "circle", "cone_vertex", "triangle_peak", "candidates", "tolerance"}
)


Rule = Callable[..., Decision]
"""A robot rule: ``rule(points, *, self_index) -> Decision`` (see :func:`gathering3d`)."""


def _check_snapshot(pts: Array, self_index: int) -> None:
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must have shape (n, 3) with n >= 1, got {pts.shape}")
    if not 0 <= self_index < len(pts):
        if not np.all(np.isfinite(pts)):
            raise ValueError("points must be finite")
        raise ValueError(f"self_index {self_index} out of range for {len(pts)} points")


_TOO_FAR = "the points are too far apart for float arithmetic (their distances overflow near 1e308)"


def _overflows(pts: NDArray[np.float64]) -> bool:
    """Whether the points' extent overflows a float (coordinates of both signs near 1e308)."""
    with np.errstate(over="ignore", invalid="ignore"):
        extent = pts.max(axis=0) - pts.min(axis=0) if len(pts) else np.zeros(3)
    return not bool(np.all(np.isfinite(extent)))


def decide(
    points: NDArray[np.float64],
    *,
    self_index: int,
    use_cocircle: bool = True,
    rel_tol: float = REL_TOL,
    compiled: bool = False,
) -> Decision:
    """ComputeDestination3D with its knobs exposed: :func:`gathering3d` is
    ``decide(points, self_index=i)``, :func:`gathering3d_mec` adds
    ``use_cocircle=False``. ``rel_tol`` scales the tolerance (see
    :mod:`gather3d.tolerance`); anything but the default is for studying
    decision boundaries, not for robots. ``compiled=True`` runs the same
    kernel compiled by numba (:mod:`gather3d.compiled`; interpreted, with a
    one-line notice, when numba is missing): the same Decision, faster.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    _check_snapshot(pts, self_index)
    if not (rel_tol >= 0.0 and math.isfinite(rel_tol)):
        raise ValueError(f"rel_tol must be finite and >= 0, got {rel_tol!r}")
    # One argument type each, so numba compiles (and caches) one signature.
    args = (int(self_index), bool(use_cocircle), float(rel_tol))
    fast = compiled_decide() if compiled else None
    flat = pts.reshape(-1)
    # Compiled, the kernel takes the array; interpreted, a list (CPython indexes it far faster).
    try:
        out = fast(flat, *args) if fast is not None else kernel.decide(flat.tolist(), *args)
    except (ValueError, ArithmeticError):
        if _overflows(pts):
            raise ValueError(_TOO_FAR) from None
        raise
    if out[0] == kernel.NOT_FINITE:
        raise ValueError("points must be finite")
    if not (math.isfinite(out[1]) and math.isfinite(out[2]) and math.isfinite(out[3])):
        raise ValueError(_TOO_FAR)  # finite points so far apart that the geometry overflows
    if not math.isfinite(out[5]):
        # Only for coordinates near the float limit; Tolerance.from_scale says why.
        Tolerance.from_scale(out[5], rel_tol=rel_tol)
    return Decision._from_kernel(out, pts, rel_tol)


def gathering3d(points: NDArray[np.float64], *, self_index: int, compiled: bool = False) -> Decision:
    """The paper's rule: where the robot at ``points[self_index]`` goes, and why.

    ``points`` (shape ``(n, 3)``, finite) are the positions the robot sees, itself
    included, in any frame whose Z axis points up; coincident points (within
    tolerance) count once. The decision is in the same frame.
    Raises ValueError for an empty, misshapen or non-finite snapshot or a bad index.
    """
    return decide(points, self_index=self_index, compiled=compiled)


def gathering3d_mec(points: NDArray[np.float64], *, self_index: int, compiled: bool = False) -> Decision:
    """Comparison variant: like :func:`gathering3d` but S is always the minimum enclosing circle."""
    return decide(points, self_index=self_index, use_cocircle=False, compiled=compiled)


RULES: dict[str, Rule] = {"gathering3d": gathering3d, "gathering3d-mec": gathering3d_mec}
"""Rules by the name ``--algorithm`` takes."""


def rule_for(name: str, *, compiled: bool = False) -> Rule:
    """The rule named ``name`` (a key of :data:`RULES`), interpreted or compiled.

    ``compiled=True`` is for a process that decides for many robots (the sim
    engine): it compiles the kernel now (or loads it from numba's cache), so
    the first decision is not the slow one, and falls back to the interpreted
    rule, with a one-line notice, when numba is not installed. Robot processes
    use :data:`RULES` and never import numba.
    """
    rule = RULES[name]
    # A rule registered from elsewhere (a test's, a user's) may have no compiled form: it runs as it is.
    if compiled and "compiled" in inspect.signature(rule).parameters and compiled_decide() is not None:
        return partial(rule, compiled=True)
    return rule
