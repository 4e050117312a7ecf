"""Local frames (maps, handedness, seeded draws) and a decision as plain data in another frame."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gather3d.decision_io import decision_to_dict
from gather3d.frames import LocalFrame
from gather3d.rule import gathering3d


def test_maps_are_inverse_and_keep_z_up() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20, 3)) * 5.0
    for _ in range(50):
        frame = LocalFrame.random(rng, origin_in_world=tuple(rng.normal(size=3)), unit_range=(1e-3, 1e3))
        local = frame.local_from_world(pts)
        assert np.allclose(frame.world_from_local(local), pts, rtol=0, atol=1e-12)
        # Heights: shifted by the origin's height and divided by the unit, nothing else.
        assert np.allclose(local[:, 2], (pts[:, 2] - frame.origin_in_world[2]) / frame.unit_length)
        # Distances scale by 1 / unit_length.
        d_world = np.linalg.norm(pts[3] - pts[7])
        assert np.linalg.norm(local[3] - local[7]) == pytest.approx(d_world / frame.unit_length, rel=1e-12)
        m = frame.local_from_world_rotation
        assert np.allclose(m @ m.T, np.eye(3))
        assert np.linalg.det(m) == pytest.approx(-1.0 if frame.mirrored else 1.0)


def test_a_quarter_turn_and_a_mirror_by_hand() -> None:
    # Yaw 90 degrees: the local X axis is the world Y axis, so world (0, 1, 0) is local (1, 0, 0);
    # world (1, 0, 0) is local (0, -1, 0), or (0, 1, 0) in the mirrored frame.
    turn = LocalFrame(yaw_rad=math.pi / 2.0)
    mirror = LocalFrame(yaw_rad=math.pi / 2.0, mirrored=True)
    assert turn.local_from_world([0.0, 1.0, 0.0]) == pytest.approx([1.0, 0.0, 0.0])
    assert turn.local_from_world([1.0, 0.0, 0.0]) == pytest.approx([0.0, -1.0, 0.0])
    assert mirror.local_from_world([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    scaled = LocalFrame(origin_in_world=(1.0, 2.0, 3.0), unit_length=2.0)
    assert scaled.local_from_world([3.0, 2.0, 5.0]) == pytest.approx([1.0, 0.0, 1.0])
    assert scaled.world_from_local_vectors([1.0, 0.0, 0.0]) == pytest.approx([2.0, 0.0, 0.0])


def test_random_frames_are_a_function_of_the_seed() -> None:
    a = [LocalFrame.random(np.random.default_rng(5)) for _ in range(2)]
    assert a[0] == a[1]
    draws = [LocalFrame.random(np.random.default_rng(s)) for s in range(200)]
    assert 60 < sum(f.mirrored for f in draws) < 140
    assert all(0.1 <= f.unit_length <= 10.0 for f in draws)


@pytest.mark.parametrize(
    "kwargs",
    [{"unit_length": 0.0}, {"unit_length": math.inf}, {"yaw_rad": math.nan}, {"origin_in_world": (0.0, math.nan, 0.0)}],
)
def test_bad_frames_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="must be"):
        LocalFrame(**kwargs)  # type: ignore[arg-type]


def test_decision_as_data_in_the_world_frame() -> None:
    # A robot of the two-on-top configuration decides in its own frame; mapped to the
    # world, the dict must say what the world-frame decision says.
    world = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, -2.0], [3.0, 1.0, -1.0]])
    frame = LocalFrame(origin_in_world=tuple(world[0]), yaw_rad=1.0, mirrored=True, unit_length=0.25)
    local_decision = gathering3d(frame.local_from_world(world), self_index=0)
    as_world = decision_to_dict(local_decision, to_out=frame.world_from_local, unit_length=frame.unit_length)
    direct = decision_to_dict(gathering3d(world, self_index=0))
    # T = midpoint (0, 0, 1) + sqrt(3)/2 * 2 up.
    assert as_world["destination"] == pytest.approx([0.0, 0.0, 1.0 + math.sqrt(3.0)])
    for key in ("destination", "triangle_peak", "top_height"):
        assert as_world[key] == pytest.approx(direct[key])
    assert as_world["tolerance"]["eps"] == pytest.approx(direct["tolerance"]["eps"], rel=1e-12)
    assert as_world["case"] == direct["case"] == "to_triangle_peak"
    assert sorted(map(tuple, np.round(as_world["top_positions"], 12))) == sorted(
        map(tuple, np.round(direct["top_positions"], 12))
    )
    json.dumps(as_world)  # plain data


def test_circle_radius_and_tolerance_are_lengths_in_the_output_frame() -> None:
    # The cube's top square: S has radius sqrt(2) in world; a frame whose unit is
    # 0.5 world units sees radius 2 sqrt(2), and reports sqrt(2) once mapped out.
    cube = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    frame = LocalFrame(origin_in_world=tuple(cube[1]), yaw_rad=0.3, unit_length=0.5)
    d = gathering3d(frame.local_from_world(cube), self_index=1)
    assert d.circle is not None
    assert d.circle.radius == pytest.approx(2.0 * math.sqrt(2.0))
    out = decision_to_dict(d, to_out=frame.world_from_local, unit_length=frame.unit_length)
    assert out["circle"]["radius"] == pytest.approx(math.sqrt(2.0))
    assert out["circle"]["centre"] == pytest.approx([0.0, 0.0, 1.0])
    assert out["cone_vertex"] == pytest.approx([0.0, 0.0, 1.0 + math.sqrt(2.0)])
    assert out["top_height"] == pytest.approx(1.0)
