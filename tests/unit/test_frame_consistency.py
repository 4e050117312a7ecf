"""Frame consistency: robots in different frames deciding about the same
near-degenerate configuration must agree (issue 2, sections 3 and 6).

Each configuration has one feature ``f * eps`` away from degenerate, where
``eps = REL_TOL * snapshot_scale`` is the rule's tolerance: the middle of three
top positions off their line, one top position below the top plane, one
co-circular position off the circle. A snapshot is decided in 1,000 random
frames (seeded; frame k belongs to robot k mod n, with its origin at that
robot, any yaw, mirrored or not, unit 1e-3..1e3), mapped back to the world and
compared with the world-frame decision. Below the tolerance (f < 1) agreement
must be 100%; around it the rates are reported, not asserted.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from gather3d.frames import LocalFrame
from gather3d.geometry import snapshot_scale
from gather3d.rule import Decision, gathering3d
from gather3d.tolerance import REL_TOL

FRAMES = 1000


def _eps(points: np.ndarray) -> float:
    return REL_TOL * snapshot_scale(points)


def nearly_collinear(f: float) -> np.ndarray:
    """Three top positions, the middle one f * eps off the line of the others."""
    p = np.array([[-2.0, 0.0, 1.0], [0.5, 0.0, 1.0], [2.0, 0.0, 1.0], [0.3, 0.7, -1.0], [-1.2, -0.4, -0.5]])
    p[1, 1] += f * _eps(p)
    return p


def hair_below_top(f: float) -> np.ndarray:
    """Two top positions and a third f * eps below their plane (3 on top, or 2)."""
    p = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.1, 0.5, 1.0], [0.3, -0.6, -1.0]])
    p[2, 2] -= f * _eps(p)
    return p


def off_circle(f: float) -> np.ndarray:
    """Five top positions on a radius-2 circle, one pushed f * eps outwards."""
    a = np.array([0.0, 1.1, 2.3, 3.9, 5.0])
    p = np.vstack([np.column_stack([2 * np.cos(a), 2 * np.sin(a), np.ones(5)]), [[0.4, -0.1, -1.0]]])
    p[1, :2] *= (2.0 + f * _eps(p)) / 2.0
    return p


CONFIGS: dict[str, Callable[[float], np.ndarray]] = {
    "nearly-collinear": nearly_collinear,
    "hair-below-top": hair_below_top,
    "off-circle": off_circle,
}


def _signature(d: Decision) -> tuple[object, ...]:
    kind = None if d.circle is None else d.circle.kind
    return (d.case, d.top_count, len(d.positions), len(d.on_circle), kind)


def agreement(points: np.ndarray, *, seed: int) -> tuple[float, float, float]:
    """(share of frames with the same case and circle, share that also agree on the
    destination within 1e-9 relative, largest relative destination gap)."""
    rng = np.random.default_rng(seed)
    n = len(points)
    refs = [gathering3d(points, self_index=i) for i in range(n)]
    same_case = same_dest = 0
    worst = 0.0
    for k in range(FRAMES):
        i = k % n
        frame = LocalFrame.random(rng, origin_in_world=tuple(points[i]), unit_range=(1e-3, 1e3))
        d = gathering3d(frame.local_from_world(points), self_index=i)
        ref = refs[i]
        size = ref.tolerance.scale + float(np.linalg.norm(ref.destination - points[i]))
        gap = float(np.linalg.norm(frame.world_from_local(d.destination) - ref.destination)) / size
        worst = max(worst, gap)
        if _signature(d) == _signature(ref):
            same_case += 1
            same_dest += gap <= 1e-9
    return same_case / FRAMES, same_dest / FRAMES, worst


@pytest.mark.parametrize("f", [0.1, 0.5, 0.9])
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_frames_agree_below_the_tolerance(name: str, f: float, record_property, agreement_report) -> None:
    case_rate, dest_rate, worst = agreement(CONFIGS[name](f), seed=1000 + int(100 * f))
    row = f"{name:<17} f={f:<5} same case {case_rate:7.1%}  same destination {dest_rate:7.1%}  worst gap {worst:.1e}"
    agreement_report.append(row + "  (asserted 100%)")
    record_property("agreement", dest_rate)
    print(row)
    assert case_rate == 1.0
    assert dest_rate == 1.0


def test_agreement_around_the_tolerance_is_reported(record_property, agreement_report) -> None:
    # Exactly at the tolerance rounding decides, so frames split; just above it
    # the nearly-collinear triple is "co-circular" on a circle ~1e8 times the
    # configuration, whose cone vertex rounding moves by ~1e-8 of its height.
    # Only the far side (f = 1e3) is asserted.
    rates: dict[tuple[str, float], float] = {}
    for name in sorted(CONFIGS):
        for f in (0.99, 1.0, 1.01, 10.0, 1e3):
            case_rate, dest_rate, worst = agreement(CONFIGS[name](f), seed=7)
            rates[(name, f)] = dest_rate
            row = (
                f"{name:<17} f={f:<5g} same case {case_rate:7.1%}  same destination {dest_rate:7.1%}"
                f"  worst gap {worst:.1e}  (report only)"
            )
            agreement_report.append(row)
            print(row)
    record_property("agreement_around_tolerance", {f"{k[0]}@{k[1]:g}": v for k, v in rates.items()})
    for name in CONFIGS:
        assert rates[(name, 0.99)] == 1.0
        assert rates[(name, 1e3)] == 1.0
    assert all(0.0 <= r <= 1.0 and not math.isnan(r) for r in rates.values())
