"""A robot's own clock: one drift factor and random waits, from its own generator.

Robot k's generator is ``numpy.random.default_rng([config.seed, k])``; it first
draws the robot's frame (see :func:`draw_frame`), then its drift, then every
wait, in the order the loop asks for them. Waits are seconds of the robot's own
clock: a drawn duration multiplied by its drift.
"""

from __future__ import annotations

import numpy as np

from gather3d.config import ClockSpec, RunConfig
from gather3d.frames import LocalFrame


class RobotClock:
    """Durations of one robot's waits (seconds), drawn from ``rng`` as they are asked for."""

    def __init__(self, rng: np.random.Generator, spec: ClockSpec) -> None:
        self._rng = rng
        self._spec = spec
        lo, hi = spec.drift
        self.drift = float(rng.uniform(lo, hi))

    def _draw(self, span: tuple[float, float]) -> float:
        lo, hi = span
        return self.drift * float(self._rng.uniform(lo, hi))

    def look_to_compute_s(self) -> float:
        return self._draw(self._spec.look_to_compute_s)

    def compute_to_move_s(self) -> float:
        return self._draw(self._spec.compute_to_move_s)

    def idle_s(self) -> float:
        return self._draw(self._spec.idle_s)


def draw_frame(rng: np.random.Generator, config: RunConfig) -> LocalFrame:
    """The robot's frame: origin 0 (it only ever sees positions relative to itself)."""
    return LocalFrame.random(rng, unit_range=config.unit_range)


def robot_rng(config: RunConfig, robot_id: int) -> np.random.Generator:
    """Robot ``robot_id``'s own generator (frame first, then clock)."""
    return np.random.default_rng([config.seed, robot_id])
