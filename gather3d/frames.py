"""Local frames of robots: all agree on Z (up), nothing else.

A :class:`LocalFrame` is a robot's coordinate system expressed in the world:
its origin, its rotation about Z (``yaw_rad``, the world angle of its X axis),
whether it is mirrored (its Y axis points the other way: opposite handedness)
and its unit of length (``unit_length``: how long one local unit is in world
units). Z is never rotated or flipped, since all robots agree on "up".

    p_in_local = M @ (p_in_world - origin_in_world) / unit_length
    p_in_world = origin_in_world + unit_length * M.T @ p_in_local

with M orthonormal (a rotation about Z, composed with a flip of Y when mirrored).

M's rows are ``(c, s, 0)``, ``(a, b, 0)`` and ``(0, 0, 1)``, and the maps are
written out element by element (:func:`local_from_world_rows`,
:func:`world_from_local_vector`) rather than as matrix products: BLAS may
fuse or reorder a product's sums, numba cannot call it, and the sim engine's
compiled pass runs these very functions. So a robot process, the sim engine
and ``replay`` map a snapshot to the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def local_from_world_rows(v: Array, c: float, s: float, a: float, b: float, unit_length: float) -> Array:
    """World-axes displacements (rows of ``v``, shape ``(n, 3)``) in the local axes of the frame whose
    rotation rows are ``(c, s, 0)`` and ``(a, b, 0)``, in its unit (a new array)."""
    out = np.empty_like(v)
    x = v[:, 0]
    y = v[:, 1]
    out[:, 0] = (x * c + y * s) / unit_length
    out[:, 1] = (x * a + y * b) / unit_length
    out[:, 2] = v[:, 2] / unit_length
    return out


def world_from_local_vector(
    x: float, y: float, z: float, c: float, s: float, a: float, b: float, unit_length: float
) -> tuple[float, float, float]:
    """A local displacement ``(x, y, z)`` in world axes and units (the inverse of :func:`local_from_world_rows`)."""
    ux = x * unit_length
    uy = y * unit_length
    return ux * c + uy * a, ux * s + uy * b, z * unit_length


FRAME_FUNCTIONS = ("local_from_world_rows", "world_from_local_vector")
"""The functions the sim's compiled pass compiles (:func:`sim.compiled_async.compiled_async_pass`)."""


@dataclass(frozen=True)
class LocalFrame:
    """A robot's frame in the world (see module docstring for the maps)."""

    origin_in_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    mirrored: bool = False
    unit_length: float = 1.0
    _local_from_world_rot: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.unit_length) and self.unit_length > 0.0):
            raise ValueError(f"unit_length must be finite and > 0, got {self.unit_length!r}")
        if not math.isfinite(self.yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {self.yaw_rad!r}")
        if len(self.origin_in_world) != 3 or not all(math.isfinite(v) for v in self.origin_in_world):
            raise ValueError(f"origin_in_world must be 3 finite numbers, got {self.origin_in_world!r}")
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        # Rows are the local axes expressed in world coordinates.
        x_axis = (c, s, 0.0)
        y_axis = (-s, c, 0.0) if not self.mirrored else (s, -c, 0.0)
        rot = np.array([x_axis, y_axis, (0.0, 0.0, 1.0)], dtype=np.float64)
        object.__setattr__(self, "_local_from_world_rot", rot)

    @property
    def rotation_terms(self) -> tuple[float, float, float, float]:
        """``(c, s, a, b)``: M's first two rows, ``(c, s, 0)`` and ``(a, b, 0)``."""
        m = self._local_from_world_rot
        return float(m[0, 0]), float(m[0, 1]), float(m[1, 0]), float(m[1, 1])

    @property
    def local_from_world_rotation(self) -> Array:
        """The 3x3 orthonormal M: directions in world -> directions in local."""
        return np.array(self._local_from_world_rot, dtype=np.float64)

    def local_from_world(self, points_in_world: ArrayLike) -> Array:
        """Map points (shape ``(3,)`` or ``(n, 3)``) from world to this frame."""
        p = np.asarray(points_in_world, dtype=np.float64)
        return self.local_from_world_vectors(p - np.asarray(self.origin_in_world, dtype=np.float64))

    def world_from_local(self, points_in_local: ArrayLike) -> Array:
        """Map points (shape ``(3,)`` or ``(n, 3)``) from this frame to world."""
        origin: Array = np.asarray(self.origin_in_world, dtype=np.float64)
        return origin + self.world_from_local_vectors(points_in_local)

    def local_from_world_vectors(self, vectors_in_world: ArrayLike) -> Array:
        """Map displacements (no origin shift) from world to this frame."""
        v = np.asarray(vectors_in_world, dtype=np.float64)
        out = local_from_world_rows(v.reshape(-1, 3), *self.rotation_terms, self.unit_length)
        return out.reshape(v.shape)

    def world_from_local_vectors(self, vectors_in_local: ArrayLike) -> Array:
        """Map displacements (no origin shift) from this frame to world."""
        v = np.asarray(vectors_in_local, dtype=np.float64)
        rows = v.reshape(-1, 3)
        out = np.empty_like(rows)
        c, s, a, b = self.rotation_terms
        for i, (x, y, z) in enumerate(rows.tolist()):
            out[i] = world_from_local_vector(x, y, z, c, s, a, b, self.unit_length)
        return out.reshape(v.shape)

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        *,
        origin_in_world: tuple[float, float, float] = (0.0, 0.0, 0.0),
        unit_range: tuple[float, float] = (0.1, 10.0),
    ) -> LocalFrame:
        """A frame with uniform yaw, a fair-coin mirror and a log-uniform unit in ``unit_range``."""
        lo, hi = unit_range
        if not 0.0 < lo <= hi:
            raise ValueError(f"unit_range must satisfy 0 < lo <= hi, got {unit_range!r}")
        return cls(
            origin_in_world=origin_in_world,
            yaw_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
            mirrored=bool(rng.integers(0, 2)),
            unit_length=float(math.exp(rng.uniform(math.log(lo), math.log(hi)))),
        )
