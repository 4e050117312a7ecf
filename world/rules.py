"""The world model's arithmetic as plain functions of numbers and arrays: one source, two runs.

:class:`world.model.WorldModel` calls these interpreted (numpy does the work
of the array ones); the sim engine's compiled async pass
(:mod:`sim.async_pass`) calls the very same functions compiled by numba
(:func:`sim.compiled_async.compiled_async_pass`). So a move's length, its
truncation, where it stops, the snap onto a static robot and the gathering
judgement are computed by one implementation, to the same bits, whichever
engine runs. Everything is in the world frame; nothing here keeps state,
reads a clock or does I/O. Only numpy operations numba compiles are used,
with no reduction whose order numba could choose differently.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gather3d.kernel import _norm3

Array = NDArray[np.float64]

RIGID = 0
MIN = 1
RANDOM = 2
TRUNCATION_CODES = {"rigid": RIGID, "min": MIN, "random": RANDOM}
"""The truncation policy's name (``config.truncation``) -> its code here."""


def move_length(dx: float, dy: float, dz: float) -> float:
    """A displacement's length, with no underflow for tiny ones nor overflow for huge ones."""
    return _norm3(dx, dy, dz)


def truncated_length(full: float, delta: float, truncation: int, rng: np.random.Generator) -> float:
    """How far a move of length ``full`` travels under the policy coded ``truncation``.

    A move no longer than ``delta`` goes all the way, as every move does under
    ``rigid``; a longer one stops after ``delta`` (``min``) or after a distance
    drawn uniformly in [delta, full] from ``rng`` (``random``: one draw).
    """
    if full <= delta or truncation == RIGID:
        return full
    if truncation == MIN:
        return delta
    return float(rng.uniform(delta, full))


def stop_point(
    sx: float, sy: float, sz: float, dx: float, dy: float, dz: float, full: float, actual: float, null_move: bool
) -> tuple[float, float, float]:
    """Where a move from ``s`` by ``d`` (length ``full``) stops after ``actual``: on the same line."""
    if null_move:
        return sx, sy, sz
    if actual < full:
        f = actual / full
        return sx + dx * f, sy + dy * f, sz + dz * f
    return sx + dx, sy + dy, sz + dz


def snap_index(pos: Array, x: float, y: float, z: float, moving: NDArray[np.bool_], tol: float) -> int:
    """The static robot a move stopping at ``(x, y, z)`` snaps onto, or -1.

    The nearest robot not ``moving`` (the mover itself is moving), if it is
    within ``tol``; the first of equally near ones. Distances are
    ``np.linalg.norm(pos - p, axis=1)`` bit for bit: ``(x*x + y*y) + z*z``,
    then the root.
    """
    sq = pos - np.array((x, y, z))
    sq *= sq
    dist = np.sqrt(sq[:, 0] + sq[:, 1] + sq[:, 2])
    dist[moving] = np.inf
    best = int(dist.argmin())
    return best if dist[best] <= tol else -1


def gathered_at(
    pos: Array,
    alive: NDArray[np.bool_],
    moving: NDArray[np.bool_],
    null_epoch: NDArray[np.int64],
    epoch: int,
    tol: float,
) -> int:
    """The gathering judgement on ground truth: the first live robot (its position is the point), or -1.

    Gathered: some robot is alive; no live robot moves; every live robot's last
    completed cycle was a null move decided from a Look of the current
    configuration (``null_epoch`` = ``epoch``); every live robot is within
    ``tol`` of the first live robot.
    """
    live = np.nonzero(alive)[0]
    if len(live) == 0 or moving[live].any():
        return -1
    if not np.all(null_epoch[live] == epoch):
        return -1
    first = int(live[0])
    d = pos[live] - pos[first]
    d *= d
    far = np.sqrt(d[:, 0] + d[:, 1] + d[:, 2])
    if float(far.max()) > tol:
        return -1
    return first


RULE_FUNCTIONS = (
    "move_length",
    "truncated_length",
    "stop_point",
    "snap_index",
    "gathered_at",
)
"""Every function of this module, as :func:`sim.compiled_async.compiled_async_pass` compiles them."""
