"""Local frames of robots: all agree on Z (up), nothing else.

A :class:`LocalFrame` is a robot's coordinate system expressed in the world:
its origin, its rotation about Z (``yaw_rad``, the world angle of its X axis),
whether it is mirrored (its Y axis points the other way: opposite handedness)
and its unit of length (``unit_length``: how long one local unit is in world
units). Z is never rotated or flipped, since all robots agree on "up".

    p_in_local = M @ (p_in_world - origin_in_world) / unit_length
    p_in_world = origin_in_world + unit_length * M.T @ p_in_local

with M orthonormal (a rotation about Z, composed with a flip of Y when mirrored).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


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
    def local_from_world_rotation(self) -> Array:
        """The 3x3 orthonormal M: directions in world -> directions in local."""
        return np.array(self._local_from_world_rot, dtype=np.float64)

    def local_from_world(self, points_in_world: ArrayLike) -> Array:
        """Map points (shape ``(3,)`` or ``(n, 3)``) from world to this frame."""
        p = np.asarray(points_in_world, dtype=np.float64)
        rel: Array = p - np.asarray(self.origin_in_world, dtype=np.float64)
        return (rel @ self._local_from_world_rot.T) / self.unit_length

    def world_from_local(self, points_in_local: ArrayLike) -> Array:
        """Map points (shape ``(3,)`` or ``(n, 3)``) from this frame to world."""
        p = np.asarray(points_in_local, dtype=np.float64)
        return np.asarray(self.origin_in_world) + (p * self.unit_length) @ self._local_from_world_rot

    def local_from_world_vectors(self, vectors_in_world: ArrayLike) -> Array:
        """Map displacements (no origin shift) from world to this frame."""
        v = np.asarray(vectors_in_world, dtype=np.float64)
        return (v @ self._local_from_world_rot.T) / self.unit_length

    def world_from_local_vectors(self, vectors_in_local: ArrayLike) -> Array:
        """Map displacements (no origin shift) from this frame to world."""
        v = np.asarray(vectors_in_local, dtype=np.float64)
        return (v * self.unit_length) @ self._local_from_world_rot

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
