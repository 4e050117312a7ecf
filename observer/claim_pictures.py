"""A picture of a claim's first failure in a run: every robot's path, the configuration where the claim
failed, and the geometry the claim talks about (Lemma 1's triangle, Lemma 2's cone, Observation 1's two
vertices, a collision's meeting point), in the world frame, as a PNG.

The paths come from the report's replay of the log (:func:`observer.report.replay`); the failure is the
``first_failure`` of the run's summary (:mod:`gather3d.claims`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.eventlog import events_path, read_events
from observer.report import _draw_paths, replay

CLAIM_COLOUR = "#d62728"
CONFIG_COLOUR = "black"


def _geometry(claim: str, failure: dict[str, Any]) -> list[np.ndarray[Any, Any]]:
    """Polylines (each ``(k, 3)``) of what ``claim`` says, for its failure record."""
    lines: list[np.ndarray[Any, Any]] = []
    if claim == "lemma1":
        r_i, peak, r_j = (np.array(p, dtype=np.float64) for p in failure["triangle"])
        lines.append(np.array([r_i, peak, r_j]))  # the non-horizontal sides
    elif claim in ("lemma2", "observation1"):
        v = np.array(failure["vertex"], dtype=np.float64)
        positions = failure.get("positions")
        base_z = float(np.max(np.array(positions)[:, 2])) if positions else v[2] - 1.0
        radius = max(v[2] - base_z, 0.0)
        angles = np.linspace(0.0, 2.0 * math.pi, 49)
        circle = np.column_stack([v[0] + radius * np.cos(angles), v[1] + radius * np.sin(angles),
                                  np.full(len(angles), base_z)])  # fmt: skip
        lines.append(circle)
        lines.extend(np.array([v, circle[k]]) for k in range(0, 48, 4))
        if claim == "observation1":
            lines.append(np.array([v, np.array(failure["circle_vertex"], dtype=np.float64)]))
    return lines


def _scatter(ax: Any, coords: list[np.ndarray[Any, Any]], **style: Any) -> None:
    """``ax.scatter`` of 2 or 3 coordinate arrays: a 3D axes takes the third where a 2D one takes sizes."""
    ax.scatter(*coords, **style)


def draw_failure(claim: str, failure: dict[str, Any], *, run_dir: Path, path: Path, title: str) -> None:
    """Write ``path`` (PNG): the run's paths, the configuration at ``failure`` and ``claim``'s geometry."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = replay(read_events(events_path(run_dir)))
    fig = plt.figure(figsize=(11, 5.2), dpi=110)
    axes = [fig.add_subplot(1, 2, 1, projection="3d"), fig.add_subplot(1, 2, 2)]
    for ax, dims in zip(axes, ((0, 1, 2), (0, 2)), strict=True):
        _draw_paths(ax, r, dims)
        positions = failure.get("positions")
        if positions:
            pts = np.array(positions, dtype=np.float64)
            _scatter(ax, [pts[:, d] for d in dims], color=CONFIG_COLOUR, s=18, zorder=6)
        for line in _geometry(claim, failure):
            ax.plot(*[line[:, d] for d in dims], color=CLAIM_COLOUR, linewidth=1.2)
        point = failure.get("point")
        if claim == "collisions" and point is not None:
            coords = [np.array([point[d]]) for d in dims]
            _scatter(ax, coords, s=200, facecolors="none", edgecolors=CLAIM_COLOUR, linewidths=2)
    axes[0].set_title("3D paths")
    axes[1].set_title("seen from the side (x, z up)")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path)
    plt.close(fig)
