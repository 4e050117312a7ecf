"""Properties of the Gathering3D rule (issue 2, section 6), on snapshots away from
decision boundaries (see ``strategies.stable``).

Frames are changed with :class:`gather3d.frames.LocalFrame`: the snapshot is
mapped into a frame, decided there, and the destination mapped back to the
world, where it must equal the world decision's destination up to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from strategies import frames, snapshots, stable

from gather3d.frames import LocalFrame
from gather3d.rule import RULES, Case, Decision

RULE_NAMES = sorted(RULES)


def _close(a: np.ndarray, b: np.ndarray, d: Decision, frame: LocalFrame | None = None) -> bool:
    """Equal up to rounding, relative to the snapshot's size, the move's length and the
    coordinates' magnitude in either frame (a translation rounds even a one-point snapshot)."""
    me = d.positions[d.self_index]
    allowance = 1e-9 * (d.tolerance.scale + float(np.linalg.norm(d.destination - me)))
    origin = 0.0 if frame is None else float(np.abs(frame.origin_in_world).max())
    allowance += 1e-14 * (float(max(np.abs(a).max(), np.abs(b).max())) + origin)
    return bool(np.linalg.norm(a - b) <= allowance)


def _decide_in(frame: LocalFrame, rule_name: str, points_in_world: np.ndarray, self_index: int) -> np.ndarray:
    """The destination, in world, that a robot using ``frame`` computes."""
    d_local = RULES[rule_name](frame.local_from_world(points_in_world), self_index=self_index)
    return frame.world_from_local(d_local.destination)


@pytest.mark.parametrize("rule_name", RULE_NAMES)
@given(snap=snapshots(), frame=frames())
def test_destination_is_equivariant_under_frame_change(rule_name: str, snap, frame: LocalFrame) -> None:
    # One frame change covers rotation about Z, mirror, positive scale and translation at once.
    points, i = snap
    assume(stable(points, i, use_cocircle=rule_name == "gathering3d"))
    d = RULES[rule_name](points, self_index=i)
    assert _close(_decide_in(frame, rule_name, points, i), d.destination, d, frame)


@pytest.mark.parametrize(
    "frame",
    [
        LocalFrame(yaw_rad=2.0),
        LocalFrame(mirrored=True),
        LocalFrame(unit_length=1e-3),
        LocalFrame(unit_length=1e3),
        LocalFrame(origin_in_world=(3.0, -7.0, 11.0)),
    ],
    ids=["rotation", "mirror", "scale-1e-3", "scale-1e3", "translation"],
)
@given(snap=snapshots())
def test_destination_is_equivariant_under_each_map_alone(frame: LocalFrame, snap) -> None:
    points, i = snap
    assume(stable(points, i))
    d = RULES["gathering3d"](points, self_index=i)
    assert _close(_decide_in(frame, "gathering3d", points, i), d.destination, d, frame)


@pytest.mark.parametrize("rule_name", RULE_NAMES)
@given(snap=snapshots(), perm_seed=st.integers(0, 2**32 - 1))
def test_destination_is_invariant_under_permutation(rule_name: str, snap, perm_seed: int) -> None:
    points, i = snap
    assume(stable(points, i, use_cocircle=rule_name == "gathering3d"))
    perm = np.random.default_rng(perm_seed).permutation(len(points))
    d = RULES[rule_name](points, self_index=i)
    d_perm = RULES[rule_name](points[perm], self_index=int(np.flatnonzero(perm == i)[0]))
    assert _close(d_perm.destination, d.destination, d)
    assert d_perm.case == d.case


@given(snap=snapshots(), dup_seed=st.integers(0, 2**32 - 1), self_is_copy=st.booleans())
def test_duplicates_change_nothing(snap, dup_seed: int, self_is_copy: bool) -> None:
    points, i = snap
    assume(stable(points, i))
    rng = np.random.default_rng(dup_seed)
    extra = points[rng.integers(0, len(points), size=rng.integers(1, 2 * len(points) + 1))]
    with_dups = np.vstack([points, extra, points[i : i + 1]])
    # The deciding robot is either the original or its copy at the end.
    j = len(with_dups) - 1 if self_is_copy else i
    d = RULES["gathering3d"](points, self_index=i)
    d_dup = RULES["gathering3d"](with_dups, self_index=j)
    assert d_dup.case == d.case
    assert len(d_dup.positions) == len(d.positions)
    assert _close(d_dup.destination, d.destination, d)


@pytest.mark.parametrize("rule_name", RULE_NAMES)
@given(snap=snapshots(), frame=frames())
def test_destination_is_finite_and_never_lower(rule_name: str, snap, frame: LocalFrame) -> None:
    # No assume(): this holds for every snapshot, near a boundary or not, in any frame.
    points, i = snap
    d = RULES[rule_name](frame.local_from_world(points), self_index=i)
    me = d.positions[d.self_index]
    assert np.all(np.isfinite(d.destination))
    # Positions of one plane may differ in height by up to eps (going to a
    # neighbour on the top plane); nothing ever goes further down.
    assert d.destination[2] >= me[2] - d.tolerance.eps
    if d.case in (Case.TO_UNIQUE_TOP, Case.TO_CLOSEST_OF_TWO, Case.TO_CIRCLE_FROM_BELOW):
        assert d.destination[2] > me[2]


@given(snap=snapshots(shapes=("one_top", "ball", "layers")), frame=frames())
def test_lone_robot_on_top_plane_stays(snap, frame: LocalFrame) -> None:
    points, _ = snap
    local = frame.local_from_world(points)
    top = int(np.argmax(points[:, 2]))
    heights = np.sort(points[:, 2])[::-1]
    assume(len(points) == 1 or heights[0] - heights[1] > 1e-6)
    for rule_name in RULE_NAMES:
        d = RULES[rule_name](local, self_index=top)
        assert d.case is Case.STAY_UNIQUE_TOP
        assert d.is_null_move
        assert np.array_equal(d.destination, local[top])
