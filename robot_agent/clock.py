"""A robot's own clock: one drift factor and random waits, from its own generator.

Robot k's generator is ``numpy.random.default_rng(spec.rng_seed)`` with
``rng_seed = [run seed, k]``; it first draws the robot's frame (see
:func:`draw_frame`), then its drift, then every wait, in the order the loop
asks for them. Waits are seconds of the robot's own clock: a drawn duration
multiplied by its drift.
"""

from __future__ import annotations

import numpy as np

from gather3d.config import ClockSpec, RobotSpec
from gather3d.frames import LocalFrame

DRAW_BATCH = 256
"""Uniform doubles the clock takes from its generator at a time (see :class:`RobotClock`)."""


class RobotClock:
    """Durations of one robot's waits (seconds), drawn from ``rng`` in the order they are asked for.

    The doubles are taken from the generator :data:`DRAW_BATCH` at a time: ``lo + (hi - lo) * u``
    on the same doubles is exactly what ``rng.uniform(lo, hi)`` returns one call at a time (numpy
    computes it so), and nothing else draws from ``rng`` after the clock is made, so the waits are
    the same, at a tenth of the cost (a scalar ``uniform`` call costs microseconds, three a cycle).
    """

    def __init__(self, rng: np.random.Generator, spec: ClockSpec) -> None:
        self._rng = rng
        self._spec = spec
        lo, hi = spec.drift
        self.drift = float(rng.uniform(lo, hi))
        self._doubles: list[float] = []
        self._next = 0

    def _draw(self, span: tuple[float, float]) -> float:
        if self._next == len(self._doubles):
            self._doubles = self._rng.random(DRAW_BATCH).tolist()
            self._next = 0
        u = self._doubles[self._next]
        self._next += 1
        lo, hi = span
        return self.drift * (lo + (hi - lo) * u)

    def look_to_compute_s(self) -> float:
        return self._draw(self._spec.look_to_compute_s)

    def compute_to_move_s(self) -> float:
        return self._draw(self._spec.compute_to_move_s)

    def idle_s(self) -> float:
        return self._draw(self._spec.idle_s)


def draw_frame(rng: np.random.Generator, spec: RobotSpec) -> LocalFrame:
    """The robot's frame: origin 0 (it only ever sees positions relative to itself)."""
    return LocalFrame.random(rng, unit_range=spec.unit_range)


def robot_rng(spec: RobotSpec) -> np.random.Generator:
    """The robot's own generator (frame first, then clock)."""
    return np.random.default_rng(list(spec.rng_seed))


def robot_frame_and_clock(spec: RobotSpec) -> tuple[LocalFrame, RobotClock]:
    """The robot's frame and clock, drawn in that order from its own generator (both engines)."""
    rng = robot_rng(spec)
    frame = draw_frame(rng, spec)
    return frame, RobotClock(rng, spec.clock)
