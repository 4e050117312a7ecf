"""Where the robots are at a time, and the order a Look serves them in: shared by the world and its readers.

The world (:class:`world.model.WorldModel`) and whoever rebuilds a Look's
snapshot from the event log (:mod:`gather3d.replay`) call the same pure
function on the same floats, so the rebuilt snapshot is the served one, bit
for bit. Times are *model* times (the world's own clock, logged as ``tm`` and
``t_end_m``), not the log's ``t_s``: ``t_s`` is model time minus the start
time, and interpolating from it would round differently. Points compare here
too (:func:`same_point`, :func:`same_bits`): the world's "a robot moved", and
the event log's "the robot is where the log has it", which leaves a position out.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

WORLD_STREAM_TAG = 0x57_4F_52_44
""""WORD": keeps the world's random streams apart from the robots' ``[seed, k]``."""
TRUNCATION_STREAM = 1
SHUFFLE_STREAM = 2


def shuffle_rng(seed: int) -> np.random.Generator:
    """The generator of a run's snapshot shuffles: one ``permutation(n)`` per served Look, in order."""
    return np.random.default_rng([seed, WORLD_STREAM_TAG, SHUFFLE_STREAM])


def positions_at(start: Array, stop: Array, t0: Array, t1: Array, moving: NDArray[np.bool_], t: float) -> Array:
    """Every robot's position at model time ``t`` (a new ``(n, 3)`` array).

    Robot k is at ``stop[k]`` unless ``moving[k]``; then it moves from
    ``start[k]`` (at ``t0[k]``) to ``stop[k]`` (at ``t1[k]``) at constant speed,
    ``start + (stop - start) * (t - t0) / (t1 - t0)``, and is at ``stop[k]``
    from ``t1[k]`` on. Rows of robots not moving need no meaningful ``t0``, ``t1``.
    Compiled by numba for the sim's async pass (:func:`sim.compiled_async.compiled_async_pass`), same bits.
    """
    if not moving.any():
        return stop.copy()  # static robots: stop point == position
    # Whole-array arithmetic that numba also compiles (the sim's async pass runs this very function):
    # the fraction is 1 where a move has no duration, and clipped to [0, 1].
    dur = t1 - t0
    has_dur = dur > 0.0
    frac = np.ones(len(stop))
    frac[has_dur] = (t - t0[has_dur]) / dur[has_dur]
    en_route = moving & (frac < 1.0)
    interp = start + (stop - start) * np.clip(frac, 0.0, 1.0)[:, None]
    out: Array = np.where(en_route[:, None], interp, stop)
    return out


def same_point(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> bool:
    """Whether two points are equal as floats compare (``-0.0`` equals ``0.0``)."""
    return ax == bx and ay == by and az == bz


def same_bits(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> bool:
    """Whether two points are equal bit for bit (``-0.0`` is not ``0.0``; a NaN equals nothing)."""
    if not same_point(ax, ay, az, bx, by, bz):
        return False
    return (
        math.copysign(1.0, ax) == math.copysign(1.0, bx)
        and math.copysign(1.0, ay) == math.copysign(1.0, by)
        and math.copysign(1.0, az) == math.copysign(1.0, bz)
    )


MOTION_FUNCTIONS = ("positions_at", "same_point", "same_bits")
"""The functions the sim's compiled pass compiles (:func:`sim.compiled_async.compiled_async_pass`)."""
