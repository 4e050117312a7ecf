"""Geometry of the core: MEC against brute force, circumcircle, collinearity,
co-circularity, plane grouping, merging, and the tolerance scale's invariances."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from gather3d import kernel
from gather3d.frames import LocalFrame
from gather3d.geometry import (
    _drop_interior,
    circumcircle,
    cocircle,
    collinear,
    horizontal_planes,
    merge_coincident,
    min_enclosing_circle,
    snapshot_scale,
    top_plane,
)


def brute_force_mec(xy: np.ndarray) -> float:
    """Radius of the smallest circle through 2 or 3 of the points that holds them all."""
    best = math.inf
    slack = 1e-9 * (1.0 + float(np.abs(xy).max()))

    def holds(cx: float, cy: float, r: float) -> bool:
        return bool(np.all(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) <= r + slack))

    if len(xy) == 1:
        return 0.0
    for a, b in itertools.combinations(range(len(xy)), 2):
        cx, cy = (xy[a] + xy[b]) / 2.0
        r = float(np.hypot(*(xy[a] - xy[b]))) / 2.0
        if r < best and holds(cx, cy, r):
            best = r
    for a, b, c in itertools.combinations(range(len(xy)), 3):
        circle = circumcircle(xy[a], xy[b], xy[c])
        if circle is not None and circle.radius < best and holds(circle.centre_x, circle.centre_y, circle.radius):
            best = circle.radius
    return best


def _random_sets(seed: int, count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    sets = []
    for t in range(count):
        n = int(rng.integers(1, 13))
        kind = t % 4
        if kind == 0:
            xy = rng.normal(size=(n, 2))
        elif kind == 1:  # co-circular
            a = rng.uniform(0, 2 * math.pi, size=n)
            xy = np.column_stack([np.cos(a), np.sin(a)]) * 3.0 + 1.0
        elif kind == 2:  # collinear
            s = rng.normal(size=n)
            xy = np.column_stack([s, 2.0 * s + 1.0])
        else:  # on a coarse grid, with duplicates
            xy = rng.integers(-2, 3, size=(n, 2)).astype(np.float64)
        sets.append(xy)
    return sets


@pytest.mark.parametrize("xy", _random_sets(seed=7, count=240))
def test_min_enclosing_circle_matches_brute_force(xy: np.ndarray) -> None:
    mec = min_enclosing_circle(xy)
    assert mec.radius == pytest.approx(brute_force_mec(xy), rel=1e-9, abs=1e-12)
    assert np.all(mec.distances(xy) <= mec.radius * (1 + 1e-9) + 1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_min_enclosing_circle_of_many_points(seed: int) -> None:
    # Large sets go through the 32-direction prefilter and the numpy scans: the
    # dropped points are strictly inside, and the circle is the brute-force
    # one of the points kept.
    rng = np.random.default_rng(seed)
    xy = rng.normal(size=(1000, 2)) if seed % 2 else rng.uniform(-1, 1, size=(1000, 2))
    mec = min_enclosing_circle(xy)
    kept = _drop_interior(xy)
    assert len(kept) < len(xy) / 4
    dropped = np.array([p for p in xy if not np.any(np.all(kept == p, axis=1))])
    assert np.all(mec.distances(dropped) < mec.radius)
    assert mec.radius == pytest.approx(brute_force_mec(kept), rel=1e-9)
    assert np.all(mec.distances(xy) <= mec.radius * (1 + 1e-9))


def test_min_enclosing_circle_does_not_depend_on_order() -> None:
    rng = np.random.default_rng(3)
    xy = rng.normal(size=(300, 2))
    a = min_enclosing_circle(xy)
    b = min_enclosing_circle(xy[rng.permutation(300)])
    assert (a.centre_x, a.centre_y, a.radius) == pytest.approx((b.centre_x, b.centre_y, b.radius), rel=1e-12)


def test_circumcircle_of_a_right_triangle_is_on_the_hypotenuse() -> None:
    # Thales: the hypotenuse (0,0)-(4,3)... here legs 4 and 3 from (0,0):
    # centre = midpoint of (4,0)-(0,3) = (2, 1.5), radius = 5 / 2.
    c = circumcircle(np.array([0.0, 0.0]), np.array([4.0, 0.0]), np.array([0.0, 3.0]))
    assert c is not None
    assert (c.centre_x, c.centre_y, c.radius) == pytest.approx((2.0, 1.5, 2.5))


def test_circumcircle_of_collinear_points_is_none() -> None:
    assert circumcircle(np.array([0.0, 0.0]), np.array([1.0, 1.0]), np.array([3.0, 3.0])) is None


def test_collinear_within_and_beyond_eps() -> None:
    line = np.array([[-2.0, 0.0], [0.5, 0.0], [2.0, 0.0]])
    assert collinear(line, eps=1e-9)
    assert collinear(line + np.array([[0.0, 0.0], [0.0, 0.5e-9], [0.0, 0.0]]), eps=1e-9)
    assert not collinear(line + np.array([[0.0, 0.0], [0.0, 2e-9], [0.0, 0.0]]), eps=1e-9)
    assert collinear(line[:2], eps=0.0)
    assert collinear(np.zeros((4, 2)), eps=0.0)


def test_cocircle_of_a_square_and_its_perturbations() -> None:
    square = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    c = cocircle(square, eps=1e-9)
    assert c is not None
    assert (c.centre_x, c.centre_y, c.radius) == pytest.approx((0.0, 0.0, math.sqrt(2.0)))
    # One corner pushed out along its radius by half / twice eps.
    unit = square[0] / math.sqrt(2.0)
    assert cocircle(np.vstack([square[:1] + 0.5e-9 * unit, square[1:]]), eps=1e-9) is not None
    assert cocircle(np.vstack([square[:1] + 2e-9 * unit, square[1:]]), eps=1e-9) is None
    # With the centre added: not co-circular.
    assert cocircle(np.vstack([square, [[0.0, 0.0]]]), eps=1e-9) is None


def test_any_three_non_collinear_points_are_cocircular() -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        xy = rng.normal(size=(3, 2))
        c = cocircle(xy, eps=1e-9)
        assert c is not None
        assert np.allclose(c.distances(xy), c.radius)
    assert cocircle(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), eps=1e-9) is None
    assert cocircle(np.array([[0.0, 0.0], [1.0, 0.0]]), eps=1e-9) is None


def test_horizontal_planes_group_by_height_from_the_top() -> None:
    points = np.array([[0, 0, 0.0], [1, 0, 2.0], [2, 0, 0.0], [3, 0, 2.0 - 1e-10], [4, 0, -1.0]])
    planes = horizontal_planes(points, eps=1e-9)
    assert [p.tolist() for p in planes] == [[1, 3], [0, 2], [4]]
    assert top_plane(points, eps=1e-9).tolist() == [1, 3]
    # Heights eps apart chain into one plane; a gap of 2 eps cuts.
    chain = np.array([[0, 0, 0.0], [0, 1, -1e-9], [0, 2, -2e-9], [0, 3, -4.5e-9]])
    assert [p.tolist() for p in horizontal_planes(chain, eps=1e-9)] == [[0, 1, 2], [3]]
    assert top_plane(chain, eps=1e-9).tolist() == [0, 1, 2]
    # A plane of more distinct heights than the kernel walks down one by one (then it sorts them).
    steps = kernel.TOP_WALK_STEPS + 3
    long_chain = np.array([[0, k, -0.9e-9 * k] for k in range(steps)] + [[0, 0, -1.0]])
    assert top_plane(long_chain, eps=1e-9).tolist() == list(range(steps))
    assert top_plane(long_chain[::-1], eps=1e-9).tolist() == list(range(1, steps + 1))


def test_top_plane_is_the_first_horizontal_plane() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        points = rng.normal(size=(n, 3))
        points[:, 2] = rng.integers(-3, 3, size=n) * float(rng.choice([1.0, 1e-9, 0.5e-9]))
        eps = float(rng.choice([0.0, 1e-9]))
        assert top_plane(points, eps=eps).tolist() == horizontal_planes(points, eps=eps)[0].tolist()


def test_merge_keeps_distinct_points_and_merges_coincident_ones() -> None:
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.4e-9], [5.0, 5.0, 5.0]])
    merged, k = merge_coincident(p, eps=1e-9, keep=3)
    # Groups in order of first appearance: {0, 2}, {1, 3}, {4}; the observer's
    # group (3) is represented exactly by the observer's own position.
    assert merged.tolist() == [[0.0, 0.0, 0.0], [1.0, 0.0, 0.4e-9], [5.0, 5.0, 5.0]]
    assert k == 1
    merged, k = merge_coincident(p, eps=1e-9, keep=4)
    assert k == 2
    assert merged[1].tolist() == [1.0, 0.0, 0.2e-9]  # the mean of the group
    distinct = np.random.default_rng(0).normal(size=(50, 3))
    same, k = merge_coincident(distinct, eps=1e-9, keep=7)
    assert same is distinct
    assert k == 7


def test_merge_of_exact_duplicates_is_exact() -> None:
    p = np.array([[0.1, 0.7, 0.3]] * 3 + [[2.0, 2.0, 2.0]])
    merged, k = merge_coincident(p, eps=1e-9, keep=3)
    assert merged.tolist() == [[0.1, 0.7, 0.3], [2.0, 2.0, 2.0]]
    assert k == 1


def test_merge_is_transitive() -> None:
    p = np.array([[0.0, 0.0, 0.0], [0.8e-9, 0.0, 0.0], [1.6e-9, 0.0, 0.0]])
    merged, k = merge_coincident(p, eps=1e-9, keep=0)
    assert len(merged) == 1
    assert merged[0].tolist() == [0.0, 0.0, 0.0]
    assert k == 0


def test_snapshot_scale_invariances() -> None:
    rng = np.random.default_rng(9)
    points = rng.normal(size=(40, 3))
    # hypot(z spread, horizontal MEC diameter), by definition.
    expected = math.hypot(np.ptp(points[:, 2]), 2.0 * min_enclosing_circle(points[:, :2]).radius)
    assert snapshot_scale(points) == pytest.approx(expected, rel=1e-15)
    for frame in (LocalFrame.random(np.random.default_rng(s), origin_in_world=(5.0, -3.0, 2.0)) for s in range(20)):
        local = frame.local_from_world(points)
        assert snapshot_scale(local) * frame.unit_length == pytest.approx(expected, rel=1e-12)
    assert snapshot_scale(points[rng.permutation(40)]) == pytest.approx(expected, rel=1e-12)
    assert snapshot_scale(np.vstack([points, points[:10]])) == pytest.approx(expected, rel=1e-12)
    assert snapshot_scale(points[:1]) == 0.0
    # Between the configuration's diameter and twice it.
    diameter = max(np.linalg.norm(a - b) for a, b in itertools.combinations(points, 2))
    assert diameter <= expected <= 2.0 * diameter


def test_merge_ignores_how_many_robots_share_a_point() -> None:
    # Group {A, A, A, B} with B 0.6e-9 from A: the representative is the mean of the
    # distinct points A and B, (A + B) / 2, not (3A + B) / 4.
    a, b = [1.0, 2.0, 3.0], [1.0, 2.0, 3.0 + 0.6e-9]
    merged, k = merge_coincident(np.array([a, a, [9.0, 9.0, 9.0], a, b]), eps=1e-9, keep=2)
    assert k == 1
    assert merged[0].tolist() == pytest.approx([1.0, 2.0, 3.0 + 0.3e-9], abs=1e-15)
    assert merged[1].tolist() == [9.0, 9.0, 9.0]


def test_merge_of_a_gathered_swarm() -> None:
    # Hundreds of robots on one point and a few elsewhere: as many groups as distinct points.
    rng = np.random.default_rng(2)
    others = rng.normal(size=(5, 3))
    p = np.vstack([np.repeat([[0.5, 0.5, 0.5]], 800, axis=0), others, others[:2]])
    merged, k = merge_coincident(p, eps=1e-9, keep=803)
    assert merged.tolist() == [[0.5, 0.5, 0.5], *others.tolist()]
    assert k == 4


def test_min_enclosing_circle_of_many_cocircular_points() -> None:
    # Every point is on the hull, so the prefilter keeps all; the circle is the one they lie on.
    a = np.random.default_rng(4).uniform(0.0, 2.0 * math.pi, size=400)
    xy = np.column_stack([3.0 * np.cos(a) - 1.0, 3.0 * np.sin(a) + 2.0])
    assert len(_drop_interior(xy)) == 400
    mec = min_enclosing_circle(xy)
    assert (mec.centre_x, mec.centre_y, mec.radius) == pytest.approx((-1.0, 2.0, 3.0), abs=1e-3)
    assert np.all(mec.distances(xy) <= mec.radius * (1 + 1e-9))
