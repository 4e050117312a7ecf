"""Hypothesis strategies for the core's property tests (the only place they live).

Snapshots are built by numpy from a drawn seed in one of several shapes, so
that every branch of the rule is exercised (a unique top, two on top,
co-circular tops, generic tops, a planar configuration, layered heights).
:func:`stable` tells whether a snapshot is far from every decision boundary:
the rule then decides the same with a tolerance 1,000 times smaller and 1,000
times larger, so rounding from a change of frame cannot flip any predicate.
Configurations near a boundary are the subject of the frame-consistency test.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from gather3d.frames import LocalFrame
from gather3d.rule import Decision, decide
from gather3d.tolerance import REL_TOL

SHAPES = ("one_top", "two_top", "cocircular_top", "generic_top", "planar", "layers", "ball")


def _disc(rng: np.random.Generator, k: int, radius: float) -> np.ndarray:
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, size=k))
    a = rng.uniform(0.0, 2.0 * math.pi, size=k)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def make_snapshot(shape: str, seed: int, n_below: int) -> np.ndarray:
    """Positions in world (Z up) of one of :data:`SHAPES`, with ``n_below`` robots under the top."""
    rng = np.random.default_rng(seed)
    below = np.column_stack([_disc(rng, n_below, 2.0), rng.uniform(-2.5, 0.5, size=n_below)])
    if shape == "one_top":
        top = np.array([[*_disc(rng, 1, 1.0)[0], 1.0]])
    elif shape == "two_top":
        top = np.column_stack([_disc(rng, 2, 2.0), np.ones(2)])
    elif shape == "cocircular_top":
        k = int(rng.integers(3, 8))
        a = rng.uniform(0.0, 2.0 * math.pi, size=k)
        radius = float(rng.uniform(0.5, 2.0))
        centre = _disc(rng, 1, 0.5)[0]
        top = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.ones(k)])
    elif shape == "generic_top":
        k = int(rng.integers(3, 8))
        top = np.column_stack([_disc(rng, k, 2.0), np.ones(k)])
    elif shape == "planar":
        k = int(rng.integers(3, 10))
        return np.column_stack([_disc(rng, k, 2.0), np.zeros(k)])
    elif shape == "layers":
        k = int(rng.integers(2, 10))
        return np.column_stack([_disc(rng, k, 2.0), rng.integers(-2, 1, size=k).astype(np.float64)])
    elif shape == "ball":
        k = int(rng.integers(2, 10))
        return np.column_stack([_disc(rng, k, 2.0), rng.uniform(-2.0, 2.0, size=k)])
    else:
        raise ValueError(shape)
    return np.vstack([top, below])


@st.composite
def snapshots(draw: st.DrawFn, *, shapes: tuple[str, ...] = SHAPES) -> tuple[np.ndarray, int]:
    """(positions in world, index of the deciding robot)."""
    shape = draw(st.sampled_from(shapes))
    seed = draw(st.integers(0, 2**32 - 1))
    n_below = draw(st.integers(0, 6))
    points = make_snapshot(shape, seed, n_below)
    self_index = draw(st.integers(0, len(points) - 1))
    return points, self_index


@st.composite
def frames(draw: st.DrawFn, *, unit_exp: tuple[float, float] = (-3.0, 3.0)) -> LocalFrame:
    """A local frame: any yaw, mirrored or not, unit 10**[-3, 3], origin within 100 of the world's."""
    origin = tuple(draw(st.floats(-100.0, 100.0, allow_nan=False)) for _ in range(3))
    return LocalFrame(
        origin_in_world=(origin[0], origin[1], origin[2]),
        yaw_rad=draw(st.floats(0.0, 2.0 * math.pi)),
        mirrored=draw(st.booleans()),
        unit_length=10.0 ** draw(st.floats(*unit_exp)),
    )


def _signature(d: Decision) -> tuple[object, ...]:
    kind = None if d.circle is None else d.circle.kind
    return (d.case, d.top_count, len(d.positions), len(d.on_circle), kind, len(d.candidates))


def stable(points: np.ndarray, self_index: int, *, use_cocircle: bool = True, margin: float = 1e3) -> bool:
    """True when the decision is the same with the tolerance ``margin`` times smaller and
    larger, and ClosestPoint had a single candidate (no tie within the larger tolerance)."""
    lo = decide(points, self_index=self_index, use_cocircle=use_cocircle, rel_tol=REL_TOL / margin)
    hi = decide(points, self_index=self_index, use_cocircle=use_cocircle, rel_tol=REL_TOL * margin)
    if _signature(lo) != _signature(hi) or len(hi.candidates) > 1:
        return False
    gap = np.linalg.norm(lo.destination - hi.destination)
    return bool(gap <= 1e-9 * (hi.tolerance.scale + np.linalg.norm(hi.destination - hi.positions[hi.self_index])))
