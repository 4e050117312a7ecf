"""The Compute step of a robot, pure: a snapshot relative to the robot -> a displacement.

Frames: ``points_rel_in_world`` are the served positions minus the robot's own,
in world axes (the robot itself is ``[0, 0, 0]``). The robot maps them into its
local frame (origin at itself), runs the rule there, and maps the destination
back as a displacement in world axes. Nothing here reads a clock or does I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.decision_io import decision_to_dict
from gather3d.frames import LocalFrame
from gather3d.geometry import Array
from gather3d.rule import Decision, Rule

TELEMETRY_FRAME = "world_axes_at_robot"
"""Telemetry points are in world axes with the origin at the robot at its Look."""


@dataclass(slots=True)
class Plan:
    """What a robot decided from one snapshot."""

    decision: Decision
    """In the robot's local frame."""
    displacement_in_world: tuple[float, float, float]
    """Destination minus the robot's position, world axes; exactly zero for a null move."""

    @property
    def is_null_move(self) -> bool:
        return self.decision.is_null_move


def self_index_of(points_rel: Array) -> int:
    """Index of the robot itself: the first point exactly at the origin.

    The world serves the asker as exactly ``[0, 0, 0]``; when that point is
    missing (a malformed snapshot) the robot is inserted by the caller.
    """
    # One comparison and the ufunc's own reduce (no wrapper): at n = 10 about half the cost of three
    # column tests and a flatnonzero, and less at n = 100; argmax is the first True row.
    if len(points_rel) == 0:
        return -1
    at_origin = np.logical_and.reduce(points_rel == 0.0, axis=1)
    first = int(at_origin.argmax())
    return first if at_origin[first] else -1


def plan_move(points_rel_in_world: Array, *, frame: LocalFrame, rule: Rule) -> Plan:
    """Run ``rule`` in ``frame`` on a snapshot relative to the robot (world axes)."""
    rel = np.asarray(points_rel_in_world, dtype=np.float64).reshape(-1, 3)
    me = self_index_of(rel)
    if me < 0:
        rel = np.vstack([np.zeros((1, 3)), rel])
        me = 0
    points_in_local = frame.local_from_world_vectors(rel)
    decision = rule(points_in_local, self_index=me)
    if decision.is_null_move:
        disp = (0.0, 0.0, 0.0)
    else:
        # The robot is exactly the local origin (the merge keeps its own point),
        # so the local destination is the displacement, in local axes and units.
        w = frame.world_from_local_vectors(decision.destination)
        disp = (float(w[0]), float(w[1]), float(w[2]))
    return Plan(decision=decision, displacement_in_world=disp)


def telemetry_decision(plan: Plan, *, frame: LocalFrame) -> dict[str, Any]:
    """The decision as telemetry: world axes, origin at the robot at its Look."""
    return decision_to_dict(plan.decision, to_out=frame.world_from_local_vectors, unit_length=frame.unit_length)
