"""A snapshot's points travel packed (three little-endian float64 a point): they read back bit for bit,
and a receiver refuses anything that is not whole, finite, bounded rows."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from gather3d import messages
from gather3d.errors import ProtocolError


def _through_the_wire(points: object) -> dict:
    payload = messages.encode("snapshot", msg_id=1, t_s=0.0, points_rel=messages.pack_points(points))
    return messages.decode(payload, expect="snapshot")


def test_packed_points_read_back_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(100, 3)) * 10.0 ** rng.integers(-300, 11, size=(100, 3))
    points[7] = 0.0
    points[8] = -0.0
    got = messages.field_point_rows(_through_the_wire(points), "points_rel")
    assert got.dtype == np.float64
    assert got.shape == (100, 3)
    assert got.tobytes() == points.tobytes()
    assert got.flags.writeable  # a copy the receiver owns, not a view of the payload
    assert messages.field_point_rows(_through_the_wire(np.zeros((0, 3))), "points_rel").shape == (0, 3)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ([[0.0, 0.0, 0.0]], "must be packed points"),
        ("000", "must be packed points"),
        (b"\x00" * 25, "not whole points"),
        (np.array([[math.nan, 0.0, 0.0]]).tobytes(), "non-finite"),
        (np.array([[0.0, math.inf, 0.0]]).tobytes(), "non-finite"),
        (np.array([[0.0, 0.0, 1e13]]).tobytes(), "absurd coordinate"),
        (np.zeros((5, 3)).tobytes(), "limit 4"),
    ],
)
def test_anything_but_whole_finite_bounded_rows_is_refused(value: object, says: str) -> None:
    msg = msgpack.unpackb(msgpack.packb({"points_rel": value}, use_bin_type=True), raw=False)
    with pytest.raises(ProtocolError, match=says):
        messages.field_point_rows(msg, "points_rel", max_rows=4)
