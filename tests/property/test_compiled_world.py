"""The functions the sim's compiled pass shares with the interpreted engines give the same bits compiled.

The world's arithmetic (``world/rules.py``), where the robots are
(``gather3d.motion.positions_at``) and the frame maps (``gather3d.frames``)
run interpreted in the world and robot processes and compiled by numba in the
sim's async pass (``sim.compiled_async.compiled_shared``). Seeded inputs over
many magnitudes, signs and zeros; every result compared as its bytes (so
``-0.0`` and ``0.0`` differ), and the random generators' states after a draw.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from gather3d import frames, motion
from gather3d.frames import LocalFrame
from sim.compiled_async import compiled_shared
from world import rules

SHARED = compiled_shared()
pytestmark = pytest.mark.skipif(SHARED is None, reason="numba is not installed: nothing is compiled")
CASES = 300


def _c(name: str) -> Any:
    assert SHARED is not None
    return SHARED[name]


def _bits(value: Any) -> bytes:
    return np.asarray(value, dtype=np.float64).tobytes()


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    scale = 10.0 ** rng.uniform(-8, 8)
    p = rng.normal(size=(n, 3)) * scale
    p[rng.random((n, 3)) < 0.1] = 0.0  # zeros, and the signs of zeros, on some coordinates
    p[rng.random((n, 3)) < 0.05] *= -0.0
    return p


def test_positions_at_compiled_is_the_same_bits() -> None:
    rng = np.random.default_rng(11)
    for _ in range(CASES):
        n = int(rng.integers(1, 40))
        start, stop = _points(rng, n), _points(rng, n)
        t0 = rng.uniform(0.0, 5.0, n)
        t1 = t0 + rng.uniform(0.0, 2.0, n) * (rng.random(n) < 0.8)  # some moves of no duration
        moving = rng.random(n) < 0.6
        t = float(rng.uniform(0.0, 7.0))
        got = _c("positions_at")(start, stop, t0, t1, moving, t)
        assert _bits(got) == _bits(motion.positions_at(start, stop, t0, t1, moving, t))


def test_frame_maps_compiled_are_the_same_bits() -> None:
    rng = np.random.default_rng(12)
    for _ in range(CASES):
        frame = LocalFrame.random(rng, unit_range=(1e-3, 1e3))
        c, s, a, b = frame.rotation_terms
        v = _points(rng, int(rng.integers(1, 30)))
        local = frames.local_from_world_rows(v, c, s, a, b, frame.unit_length)
        assert _bits(_c("local_from_world_rows")(v, c, s, a, b, frame.unit_length)) == _bits(local)
        x, y, z = v[0].tolist()
        world = frames.world_from_local_vector(x, y, z, c, s, a, b, frame.unit_length)
        assert _bits(_c("world_from_local_vector")(x, y, z, c, s, a, b, frame.unit_length)) == _bits(world)


def test_move_arithmetic_compiled_is_the_same_bits_and_draws() -> None:
    rng = np.random.default_rng(13)
    for k in range(CASES):
        s0, d = _points(rng, 2)
        if k % 10 == 0:
            d = d * 1e-160  # lengths whose squares underflow
        full = rules.move_length(*d.tolist())
        assert _bits(_c("move_length")(*d.tolist())) == _bits(full)
        assert math.isclose(full, math.hypot(*d.tolist()), rel_tol=1e-15)
        delta = float(10.0 ** rng.uniform(-3, 1)) * max(full, 1e-300)
        for truncation in (rules.RIGID, rules.MIN, rules.RANDOM):
            seed = int(rng.integers(2**32))
            mine, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
            actual = rules.truncated_length(full, delta, truncation, mine)
            assert _bits(_c("truncated_length")(full, delta, truncation, theirs)) == _bits(actual)
            assert mine.bit_generator.state == theirs.bit_generator.state  # the same draws, no more
            null = bool(rng.random() < 0.1)
            args = (*s0.tolist(), *d.tolist(), full, actual, null)
            assert _bits(_c("stop_point")(*args)) == _bits(rules.stop_point(*args))


def test_snap_and_gathering_judgement_compiled_decide_alike() -> None:
    rng = np.random.default_rng(14)
    for _ in range(CASES):
        n = int(rng.integers(1, 30))
        pos = _points(rng, n) * 1e-6
        if rng.random() < 0.5:
            pos[:] = pos[0]  # gathered, or nearly
            pos += rng.normal(size=pos.shape) * 1e-12 * (rng.random() < 0.5)
        moving = rng.random(n) < 0.3
        alive = rng.random(n) < 0.9
        tol = float(10.0 ** rng.uniform(-13, -5))
        epoch = int(rng.integers(0, 3))
        null_epoch = rng.integers(0, 3, n)
        x, y, z = (pos[int(rng.integers(n))] + rng.normal(size=3) * tol).tolist()
        assert _c("snap_index")(pos, x, y, z, moving, tol) == rules.snap_index(pos, x, y, z, moving, tol)
        args = (pos, alive, moving, null_epoch, epoch, tol)
        assert _c("gathered_at")(*args) == rules.gathered_at(*args)
        p, q = pos[0].tolist(), (pos[0] * np.where(rng.random(3) < 0.5, 1.0, -1.0)).tolist()
        assert _c("same_bits")(*p, *q) == motion.same_bits(*p, *q)
        assert _c("same_point")(*p, *q) == motion.same_point(*p, *q)
