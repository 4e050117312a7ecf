"""Adversarial findings on the sim engine (docs/experiments.md, "What we tried to break").

1. The paper's rule calls any three non-collinear top positions co-circular
   (docs/algorithm.md, choice 4). For a nearly collinear top triple the circle
   of co-circularity is huge, its cone vertex V is as high as the circle is
   wide, and under fsync with the ``min`` truncation all three climb in
   lockstep and stay co-circular on the same cone (Observation 1): the swarm
   needs about R sqrt(2) / delta rounds and meets at V, R above the top plane,
   however small the configuration. Correct (it gathers) but unbounded in the
   configuration's size; the MEC variant does not have it.
2. Float trouble that did not break anything: a 1e-6 configuration 1e8 from
   the origin still gathers, with no invariant violation, and replays exactly.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gather3d import rule as rule_mod
from gather3d.config import RunConfig
from gather3d.geometry import diameter
from orchestrator.replay_cmd import replay_run
from sim import run_sim

_BELOW = [[0.2, 0.1, -1.0], [-0.3, 0.2, -1.5], [0.1, -0.4, -2.0]]


def _nearly_collinear(h: float) -> np.ndarray:
    """Three top robots at (-1, 0, 0), (1, 0, 0), (0, h, 0) and three below."""
    return np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, h, 0.0], *_BELOW])


def _config(positions: np.ndarray, *, truncation: str, algorithm: str, time_limit_s: float = 600.0) -> RunConfig:
    size = diameter(positions)
    return RunConfig(
        run_id="adversarial",
        seed=0,
        positions=tuple(tuple(p) for p in positions.tolist()),
        delta=0.1 * size,
        truncation=truncation,
        speed=size / 0.5,
        time_limit_s=time_limit_s,
        algorithm=algorithm,
    )


def _run(out: Path, config: RunConfig, scheduler: str) -> dict[str, Any]:
    """One sim run into ``out`` with its config.json, as ``gather3d run --engine sim`` writes it."""
    out.mkdir()
    (out / "config.json").write_text(json.dumps(config.to_dict()), encoding="utf-8")
    return run_sim(config, out_dir=out, scheduler=scheduler).summary


def test_nearly_collinear_top_climbs_a_cone_as_tall_as_its_huge_circle() -> None:
    """Rule level: fsync steps of exactly delta keep the triple co-circular on one cone."""
    h = 0.05
    radius = (1.0 + h * h) / (2.0 * h)  # circumradius of the triple: about 1 / (2h)
    vertex = np.array([0.0, (h * h - 1.0) / (2.0 * h), radius])
    pts = _nearly_collinear(h)
    delta = 0.2
    for step in range(10):
        decisions = [rule_mod.gathering3d(pts, self_index=k) for k in range(3)]
        for d in decisions:
            assert d.case is rule_mod.Case.TO_CONE_VERTEX
            assert d.circle is not None
            assert d.circle.kind is rule_mod.CircleKind.CO_CIRCLE
            np.testing.assert_allclose(d.destination, vertex, atol=1e-9)
            assert d.circle.radius == pytest.approx(radius - step * delta / math.sqrt(2.0), rel=1e-9)
        for k, d in enumerate(decisions):  # every top robot moves exactly delta towards V
            way = d.destination - pts[k]
            pts[k] = pts[k] + delta * way / np.linalg.norm(way)
    # The MEC variant's circle is the one on the two ends: radius 1, V one unit up.
    mec = rule_mod.gathering3d_mec(_nearly_collinear(h), self_index=0)
    assert mec.circle is not None
    assert mec.circle.radius == pytest.approx(1.0)


def test_paper_rule_needs_radius_over_delta_rounds_under_fsync_min(tmp_path: Path) -> None:
    """Sim level: the paper's rule gathers at V after ~R sqrt(2) / delta rounds; the MEC variant fast."""
    h = 0.05
    radius = (1.0 + h * h) / (2.0 * h)
    pos = _nearly_collinear(h)
    epochs: dict[str, int] = {}
    for algorithm in ("gathering3d", "gathering3d-mec"):
        out = tmp_path / algorithm
        s = _run(out, _config(pos, truncation="min", algorithm=algorithm), "fsync")
        assert s["gathered"]
        assert s["invariant_violations"] == 0
        epochs[algorithm] = s["epochs"]
        if algorithm == "gathering3d":
            np.testing.assert_allclose(s["gathering_point"], [0.0, (h * h - 1.0) / (2.0 * h), radius], atol=1e-9)
        assert not replay_run(out).mismatches
    delta = 0.1 * diameter(pos)
    assert epochs["gathering3d"] >= 0.9 * radius * math.sqrt(2.0) / delta  # about 64 rounds of the climb
    assert epochs["gathering3d-mec"] * 3 < epochs["gathering3d"]


@pytest.mark.parametrize("scheduler", ["async", "midmove"])
def test_tiny_configuration_far_from_the_origin_gathers_and_replays(tmp_path: Path, scheduler: str) -> None:
    """Size 1e-6 at 1e8 from the origin: coordinate rounding (1.5e-8) is 1e-2 of the size."""
    rng = np.random.default_rng(1)
    base = np.vstack([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.5, 0.8, 1.0]], rng.normal(size=(5, 3)) - [0.0, 0.0, 3.0]])
    pos = base * 1e-6 + np.array([1e8, -1e8, 5e7])
    out = tmp_path / "run"
    s = _run(out, _config(pos, truncation="min", algorithm="gathering3d", time_limit_s=30.0), scheduler)
    assert s["gathered"]
    assert s["invariant_violations"] == 0
    assert s["distance_over_initial_diameter"] < 10.0
    assert not replay_run(out).mismatches


def test_a_run_ended_by_the_look_budget_says_so(tmp_path: Path) -> None:
    """h = 2e-8: V is 2.5e7 up; the robots that arrived spin null moves while the rest still fly.

    Unbounded here, the run ends by the Look budget with reason "stopped" (at
    20,000 Looks per robot it took 110 s of wall time); the summary tells it
    apart from a run where nothing more can happen.
    """
    pos = _nearly_collinear(2e-8)
    config = _config(pos, truncation="rigid", algorithm="gathering3d", time_limit_s=1e10)
    out = tmp_path / "run"
    out.mkdir()
    s = run_sim(config, out_dir=out, scheduler="async", max_cycles_per_robot=100).summary
    assert not s["gathered"]
    assert s["end_reason"] == "stopped"
    assert s["sim"]["look_budget_exhausted"] is True
    assert s["sim"]["looks"] == 100 * len(pos)
    assert s["invariant_violations"] == 0
    ok_config = _config(_nearly_collinear(0.05), truncation="rigid", algorithm="gathering3d")
    gathered = _run(tmp_path / "ok", ok_config, "async")
    assert gathered["gathered"]
    assert gathered["sim"]["look_budget_exhausted"] is False
