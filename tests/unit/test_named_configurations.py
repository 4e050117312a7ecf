"""Named configurations with destinations worked out by hand (issue 2, section 6).

The arithmetic is written next to each expected value. Positions come from
the built-in scenarios where one fits (``gather3d.scenarios``), so the runtime
starts from configurations whose first moves are checked here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gather3d.rule import Case, CircleKind, gathering3d, gathering3d_mec
from gather3d.scenarios import SCENARIOS

SQRT3 = math.sqrt(3.0)


def positions(name: str, n: int | None = None) -> np.ndarray:
    return SCENARIOS[name].positions(n, seed=0)


def test_one_robot_on_top() -> None:
    p = positions("unique-top", 7)
    # Robot 0 is alone on the top plane z = 1; everyone else is in a ball of
    # radius 1 around (0, 0, -3), i.e. at z <= -2.
    d = gathering3d(p, self_index=0)
    assert d.case is Case.STAY_UNIQUE_TOP
    assert d.is_null_move
    assert d.destination.tolist() == [0.3, -0.2, 1.0]
    for i in range(1, 7):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_UNIQUE_TOP
        assert d.destination.tolist() == [0.3, -0.2, 1.0]


def test_two_robots_on_top() -> None:
    p = np.vstack([positions("two-top", 5), [[0.5, 3.0, -2.0]]])
    # Top: A = (-1, 0, 1), B = (1, 0, 1); |AB| = 2, so the peak is
    # sqrt(3)/2 * 2 = sqrt(3) above the midpoint (0, 0, 1): T = (0, 0, 1 + sqrt(3)).
    for i in (0, 1):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_TRIANGLE_PEAK
        assert d.destination == pytest.approx([0.0, 0.0, 1.0 + SQRT3])
        assert d.triangle_peak is not None
        assert d.top_count == 2
    # The added robot at (0.5, 3, -2): |.-A|^2 - |.-B|^2 = (x+1)^2 - (x-1)^2 = 4x = 2 > 0,
    # so B is nearer.
    d = gathering3d(p, self_index=5)
    assert d.case is Case.TO_CLOSEST_OF_TWO
    assert d.destination.tolist() == [1.0, 0.0, 1.0]
    # The same arithmetic for the scenario's own robots below: the sign of x decides.
    for i in (2, 3, 4):
        expected = [1.0, 0.0, 1.0] if p[i, 0] > 0 else [-1.0, 0.0, 1.0]
        assert gathering3d(p, self_index=i).destination.tolist() == expected


def test_cocircular_top_and_its_cone_vertex() -> None:
    p = np.vstack([positions("cocircular-top", 8), [[0.0, 0.0, -3.0]]])
    # Five top robots on the circle of radius 2 about (0, 0) at z = 1: S is that
    # circle (co-circle), the 45-degree cone on it has its vertex one radius up:
    # V = (0, 0, 1 + 2).
    for i in range(5):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_CONE_VERTEX
        assert d.circle is not None
        assert d.circle.kind is CircleKind.CO_CIRCLE
        assert d.circle.radius == pytest.approx(2.0)
        assert d.destination == pytest.approx([0.0, 0.0, 3.0])
        assert len(d.on_circle) == 5
    # The added robot at (0, 0, -3) is equidistant (sqrt(4 + 16)) from all five:
    # a five-way tie, broken by the smallest X in its own frame. The X are
    # 2cos(0)=2, 2cos(1.1)=0.91, 2cos(2.3)=-1.33, 2cos(3.9)=-1.45, 2cos(5.0)=0.57,
    # so it picks the one at angle 3.9.
    d = gathering3d(p, self_index=8)
    assert d.case is Case.TO_CIRCLE_FROM_BELOW
    assert len(d.candidates) == 5
    assert d.destination == pytest.approx([2.0 * math.cos(3.9), 2.0 * math.sin(3.9), 1.0])


def test_cube() -> None:
    p = positions("cube")
    # Top plane z = 1 holds the square (+-1, +-1): co-circular about (0, 0) with
    # radius sqrt(2), so V = (0, 0, 1 + sqrt(2)).
    # A bottom corner (x, y, -1) is 2 from (x, y, 1) and sqrt(8) or sqrt(12)
    # from the other top corners: it goes straight up.
    for i, (x, y, z) in enumerate(p):
        d = gathering3d(p, self_index=i)
        if z > 0:
            assert d.case is Case.TO_CONE_VERTEX
            assert d.destination == pytest.approx([0.0, 0.0, 1.0 + math.sqrt(2.0)])
        else:
            assert d.case is Case.TO_CIRCLE_FROM_BELOW
            assert d.destination.tolist() == [x, y, 1.0]


def test_collinear_top() -> None:
    p = np.vstack([positions("collinear-top", 3), [[-1.0, 0.5, -1.0]]])
    # Top: (-2,0,1), (0.5,0,1), (2,0,1) are collinear, hence not co-circular: S is the
    # minimum enclosing circle, on the diameter (-2,0)-(2,0): centre (0,0), radius 2,
    # V = (0, 0, 1 + 2). CS is the two ends; the middle robot is inside S.
    for i in (0, 2):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_CONE_VERTEX
        assert d.circle is not None
        assert d.circle.kind is CircleKind.MIN_ENCLOSING
        assert d.destination == pytest.approx([0.0, 0.0, 3.0])
        assert len(d.on_circle) == 2
    # The middle one: 1.5 to (2,0,1), 2.5 to (-2,0,1).
    d = gathering3d(p, self_index=1)
    assert d.case is Case.TO_CIRCLE_FROM_INSIDE
    assert d.destination.tolist() == [2.0, 0.0, 1.0]
    # The robot at (-1, 0.5, -1): squared distances 1 + 0.25 + 4 = 5.25 to (-2,0,1),
    # 9 + 0.25 + 4 = 13.25 to (2,0,1).
    d = gathering3d(p, self_index=3)
    assert d.case is Case.TO_CIRCLE_FROM_BELOW
    assert d.destination.tolist() == [-2.0, 0.0, 1.0]


def test_arc_shorter_than_a_semicircle_cocircle_versus_mec() -> None:
    p = positions("arc-top", 4)
    # Four robots at 0, 40, 80 and 120 degrees on the radius-2 circle about (0, 0), z = 1.
    # The rule: co-circular, S = that circle, V = (0, 0, 1 + 2) for all four.
    for i in range(4):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_CONE_VERTEX
        assert d.circle is not None
        assert d.circle.kind is CircleKind.CO_CIRCLE
        assert d.destination == pytest.approx([0.0, 0.0, 3.0])
    # The MEC variant: the arc spans 120 < 180 degrees, so the MEC is on the chord
    # A = (2, 0) to B = (2cos120, 2sin120) = (-1, sqrt3): centre (0.5, sqrt3/2),
    # radius |AB|/2 = sqrt(9 + 3)/2 = sqrt3. The 40- and 80-degree robots are
    # 1.11 from that centre (< sqrt3): inside. V_mec = (0.5, sqrt3/2, 1 + sqrt3).
    for i in (0, 3):
        d = gathering3d_mec(p, self_index=i)
        assert d.case is Case.TO_CONE_VERTEX
        assert d.circle is not None
        assert d.circle.kind is CircleKind.MIN_ENCLOSING
        assert d.circle.radius == pytest.approx(SQRT3)
        assert d.destination == pytest.approx([0.5, SQRT3 / 2.0, 1.0 + SQRT3])
    # Inside robots go to the nearer end: the chord to an end 40 degrees away is
    # 4 sin(20) = 1.37, to the one 80 degrees away 4 sin(40) = 2.57.
    d = gathering3d_mec(p, self_index=1)
    assert d.case is Case.TO_CIRCLE_FROM_INSIDE
    assert d.destination.tolist() == [2.0, 0.0, 1.0]
    d = gathering3d_mec(p, self_index=2)
    assert d.destination == pytest.approx([-1.0, SQRT3, 1.0])


def test_planar_regular_hexagon() -> None:
    p = positions("hexagon")
    # All six on the top plane z = 0, co-circular about (0, 0) with radius 1:
    # every robot climbs to V = (0, 0, 0 + 1).
    for i in range(6):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_CONE_VERTEX
        assert d.top_count == 6
        assert len(d.on_circle) == 6
        assert d.destination == pytest.approx([0.0, 0.0, 1.0])


def test_vertical_line() -> None:
    p = positions("vertical-line", 5)
    # (0, 0, k) for k = 0..4: the top plane holds (0, 0, 4) alone.
    assert gathering3d(p, self_index=4).is_null_move
    for i in range(4):
        d = gathering3d(p, self_index=i)
        assert d.case is Case.TO_UNIQUE_TOP
        assert d.destination.tolist() == [0.0, 0.0, 4.0]


def test_robot_inside_the_minimum_enclosing_circle() -> None:
    p = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.2, 0.1, 0.0]])
    # Square plus an inner point: not co-circular, S = MEC of the square, centre (0,0),
    # radius sqrt2, V = (0, 0, sqrt2). The inner robot: squared distances
    # 0.64 + 0.81 = 1.45 to (1,1), 0.64 + 1.21 = 1.85 to (1,-1), 1.44 + 0.81 = 2.25
    # to (-1,1): it goes to (1, 1, 0).
    for i in range(4):
        assert gathering3d(p, self_index=i).destination == pytest.approx([0.0, 0.0, math.sqrt(2.0)])
    d = gathering3d(p, self_index=4)
    assert d.case is Case.TO_CIRCLE_FROM_INSIDE
    assert d.circle is not None
    assert d.circle.kind is CircleKind.MIN_ENCLOSING
    assert d.destination.tolist() == [1.0, 1.0, 0.0]


def test_three_on_top_are_always_cocircular() -> None:
    p = np.array([[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    # An obtuse triangle: its circumcircle has centre (0, k) with 4 + k^2 = (0.5 - k)^2,
    # so k = -3.75 and radius sqrt(4 + 3.75^2) = 4.25: V = (0, -3.75, 4.25).
    for i in range(3):
        d = gathering3d(p, self_index=i)
        assert d.circle is not None
        assert d.circle.kind is CircleKind.CO_CIRCLE
        assert d.destination == pytest.approx([0.0, -3.75, 4.25])
    # The MEC variant: the circle on (-2,0)-(2,0), V = (0, 0, 2); the apex robot is inside
    # and tied between the two ends (both sqrt(4.25) away): smallest X wins, (-2, 0, 0).
    assert gathering3d_mec(p, self_index=0).destination == pytest.approx([0.0, 0.0, 2.0])
    d = gathering3d_mec(p, self_index=2)
    assert len(d.candidates) == 2
    assert d.destination.tolist() == [-2.0, 0.0, 0.0]
