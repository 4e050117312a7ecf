"""Built-in starting configurations, by name, in world coordinates (Z up).

The named ones are the configurations of the core's tests (their destinations
are worked out by hand there); the random ones are drawn from a seeded
``numpy.random.Generator``. Robot k starts at the k-th position. Every
scenario yields distinct positions (the paper's robots start at distinct
points).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gather3d.errors import ConfigError
from gather3d.geometry import Array


def _ring(n: int, *, radius: float, z: float, phase: float = 0.0, arc: float = 2.0 * math.pi) -> Array:
    """n points on a horizontal circle (or an arc of it, ends included when the arc is partial)."""
    full = math.isclose(arc, 2.0 * math.pi)
    steps = n if full else max(n - 1, 1)
    angles = phase + arc * np.arange(n) / steps
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.full(n, z)])


def unique_top(n: int, rng: np.random.Generator) -> Array:
    """One robot above all others: the others lie in a ball below it."""
    below = _ball(n - 1, rng) - np.array([0.0, 0.0, 3.0])
    return np.vstack([[[0.3, -0.2, 1.0]], below])


def two_top(n: int, rng: np.random.Generator) -> Array:
    """Two robots share the top plane z = 1, two units apart; the rest are below."""
    below = _ball(n - 2, rng) - np.array([0.0, 0.0, 3.0])
    return np.vstack([[[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]], below])


def cocircular_top(n: int, rng: np.random.Generator) -> Array:
    """Five robots on a circle of radius 2 at z = 1 (unevenly spaced); the rest below."""
    angles = np.array([0.0, 1.1, 2.3, 3.9, 5.0])
    top = np.column_stack([2.0 * np.cos(angles), 2.0 * np.sin(angles), np.ones(5)])
    below = _ball(n - 5, rng) - np.array([0.0, 0.0, 3.0])
    return np.vstack([top, below])


def cube(n: int, rng: np.random.Generator) -> Array:
    """The eight corners of the cube [-1, 1]^3 (n = 8)."""
    return np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])


def collinear_top(n: int, rng: np.random.Generator) -> Array:
    """Three robots on one line of the top plane z = 1 (at x = -2, 0.5, 2); the rest below."""
    top = np.array([[-2.0, 0.0, 1.0], [0.5, 0.0, 1.0], [2.0, 0.0, 1.0]])
    below = _ball(n - 3, rng) - np.array([0.0, 0.0, 3.0])
    return np.vstack([top, below])


def arc_top(n: int, rng: np.random.Generator) -> Array:
    """Four top robots on a 120-degree arc of a radius-2 circle: co-circle and MEC differ."""
    top = _ring(4, radius=2.0, z=1.0, phase=0.0, arc=2.0 * math.pi / 3.0)
    below = _ball(n - 4, rng) - np.array([0.0, 0.0, 3.0])
    return np.vstack([top, below])


def near_collinear_top(n: int, rng: np.random.Generator) -> Array:
    """Three top robots nearly collinear, (-1, 0, 0), (1, 0, 0), (0, 0.05, 0), and three below (n = 6): the
    circle of co-circularity has radius 10 while the configuration's diameter is about 2.5 (the adversarial
    search's finding, docs/algorithm.md)."""
    return np.array(
        [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.05, 0.0], [0.2, 0.1, -1.0], [-0.3, 0.2, -1.5], [0.1, -0.4, -2.0]]
    )


def hexagon(n: int, rng: np.random.Generator) -> Array:
    """A planar regular hexagon of radius 1 (n = 6): all on the top plane, co-circular."""
    return _ring(6, radius=1.0, z=0.0)


def vertical_line(n: int, rng: np.random.Generator) -> Array:
    """n robots on the Z axis, one unit apart: the highest is the unique top."""
    return np.column_stack([np.zeros(n), np.zeros(n), np.arange(n, dtype=np.float64)])


def _ball(n: int, rng: np.random.Generator, *, radius: float = 1.0) -> Array:
    if n <= 0:
        return np.zeros((0, 3))
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = radius * rng.uniform(0.0, 1.0, size=(n, 1)) ** (1.0 / 3.0)
    return np.asarray(v * r, dtype=np.float64)


def ball(n: int, rng: np.random.Generator) -> Array:
    """n robots uniform in a ball of radius 2."""
    return _ball(n, rng, radius=2.0)


def plane(n: int, rng: np.random.Generator) -> Array:
    """n robots uniform in a disc of radius 2, all on the plane z = 0."""
    r = 2.0 * np.sqrt(rng.uniform(0.0, 1.0, size=n))
    a = rng.uniform(0.0, 2.0 * math.pi, size=n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n)])


def random_cocircular_top(n: int, rng: np.random.Generator) -> Array:
    """max(3, n // 3) robots at random angles on a radius-2 circle at z = 1; the rest in a ball below."""
    k = min(n, max(3, n // 3))
    a = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=k))
    top = np.column_stack([2.0 * np.cos(a), 2.0 * np.sin(a), np.ones(k)])
    below = _ball(n - k, rng, radius=1.5) - np.array([0.0, 0.0, 3.0])
    return np.vstack([top, below])


@dataclass(frozen=True)
class Scenario:
    """A named generator of starting positions; ``fixed_n`` when the shape fixes the count."""

    name: str
    make: Callable[[int, np.random.Generator], Array]
    min_n: int
    fixed_n: int | None = None

    def positions(self, n: int | None, *, seed: int) -> Array:
        """Starting positions for ``n`` robots (None: the scenario's own count or 10)."""
        if self.fixed_n is not None:
            if n is not None and n != self.fixed_n:
                raise ConfigError(f"scenario {self.name!r} has exactly {self.fixed_n} robots, not {n}")
            n = self.fixed_n
        n = 10 if n is None else n
        if n < self.min_n:
            raise ConfigError(f"scenario {self.name!r} needs at least {self.min_n} robots, got {n}")
        return self.make(n, np.random.default_rng(seed))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("unique-top", unique_top, 1),
        Scenario("two-top", two_top, 2),
        Scenario("cocircular-top", cocircular_top, 5),
        Scenario("cube", cube, 8, fixed_n=8),
        Scenario("collinear-top", collinear_top, 3),
        Scenario("arc-top", arc_top, 4),
        Scenario("hexagon", hexagon, 6, fixed_n=6),
        Scenario("near-collinear-top", near_collinear_top, 6, fixed_n=6),
        Scenario("vertical-line", vertical_line, 1),
        Scenario("ball", ball, 1),
        Scenario("plane", plane, 1),
        Scenario("random-cocircular-top", random_cocircular_top, 3),
    )
}
