"""The one tolerance model used by every geometric predicate of the core.

A robot's snapshot has no absolute unit of length (each robot has its own), so
every "equal", "on the plane" or "on the circle" test compares a length with
``eps = REL_TOL * scale`` where ``scale`` is a size of the snapshot that every
robot computes alike, whatever its frame:

    scale = hypot(z_extent, horizontal_mec_diameter)

``z_extent`` is the spread of heights (Z is agreed by all robots) and
``horizontal_mec_diameter`` is the diameter of the minimum enclosing circle of
the points projected on a horizontal plane. Both are invariant under rotation
about Z, mirroring, translation, permutation and duplicated points, and scale
linearly with the unit of length, so two robots looking at the same
configuration derive the same ``eps`` in world units (up to rounding).
``scale`` lies between the configuration's diameter and twice it.

``REL_TOL = 1e-9``: rounding in the frame changes is about ``1e-16`` of the
coordinates (a few ``1e-15`` relative after a rotation, a mirror and a change
of unit), six orders of magnitude below ``eps``; yet ``eps`` is far below any
distance a move produces (moves are at least ``delta``, a fixed share of the
initial size). Points closer than ``eps`` are one point; a point within
``eps`` of a plane or circle lies on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

REL_TOL = 1e-9
"""Relative tolerance of every predicate, as a fraction of the snapshot's scale."""


@dataclass(frozen=True)
class Tolerance:
    """Absolute tolerance ``eps`` (in the snapshot's length unit) and the scale it came from."""

    scale: float
    eps: float

    @classmethod
    def from_scale(cls, scale: float, *, rel_tol: float = REL_TOL) -> Tolerance:
        """The tolerance of a snapshot whose scale (see module docstring) is ``scale``.

        ``rel_tol`` other than :data:`REL_TOL` is for studying decision
        boundaries (tests, benches); robots always use the default.
        """
        if not (scale >= 0.0 and math.isfinite(scale)):
            raise ValueError(f"scale must be finite and >= 0, got {scale!r}")
        if not (rel_tol >= 0.0 and math.isfinite(rel_tol)):
            raise ValueError(f"rel_tol must be finite and >= 0, got {rel_tol!r}")
        return cls(scale=scale, eps=rel_tol * scale)
