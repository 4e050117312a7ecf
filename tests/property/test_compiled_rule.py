"""The compiled rule (numba, the sim engine's) decides exactly as the interpreted one.

Both run the one source, :mod:`gather3d.kernel`; this checks that compiling it
changes nothing: on a few thousand snapshots of every shape of
``strategies.SHAPES`` (in random frames, so coordinates are not round), plus
large built-in scenarios, every field of the Decision is equal to the last bit.
Without numba the compiled path falls back to the interpreted one, with a notice.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from strategies import SHAPES, make_snapshot

from gather3d import compiled as compiled_mod
from gather3d.frames import LocalFrame
from gather3d.rule import RULES, Decision, decide, rule_for
from gather3d.scenarios import SCENARIOS
from gather3d.tolerance import REL_TOL

SEEDS_PER_SHAPE = 500


def _bits(a: np.ndarray | None) -> bytes | None:
    return None if a is None else np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _fields(d: Decision) -> tuple[object, ...]:
    """Every field of a Decision, arrays as their bytes (so -0.0 and 0.0 differ)."""
    circle = d.circle
    return (
        d.case,
        _bits(d.destination),
        d.is_null_move,
        d.on_top_plane,
        _bits(d.positions),
        d.self_index,
        d.top_count,
        _bits(np.array([d.top_height])),
        _bits(d.top_positions),
        _bits(d.on_circle),
        None if circle is None else (_bits(circle.centre), _bits(np.array([circle.radius])), circle.kind),
        _bits(d.cone_vertex),
        _bits(d.triangle_peak),
        _bits(d.candidates),
        (d.tolerance.scale, d.tolerance.eps),
    )


def _snapshots() -> list[tuple[np.ndarray, int]]:
    rng = np.random.default_rng(2026)
    out = []
    for shape in SHAPES:
        for seed in range(SEEDS_PER_SHAPE):
            points = make_snapshot(shape, seed, int(rng.integers(0, 7)))
            frame = LocalFrame.random(rng, origin_in_world=tuple(points[0]), unit_range=(1e-3, 1e3))
            local = frame.local_from_world(points)
            if seed % 5 == 0:  # duplicates and near-duplicates: the merge
                extra = local[rng.integers(0, len(local), size=3)]
                local = np.vstack([local, extra, extra + 1e-12 * float(np.abs(local).max())])
            out.append((local, int(rng.integers(0, len(local)))))
    for name in ("ball", "random-cocircular-top", "cocircular-top", "collinear-top"):
        for n in (100, 1000):
            points = SCENARIOS[name].positions(n, seed=n)
            out.extend((points, i) for i in (0, n // 2, n - 1))
    return out


def test_compiled_and_interpreted_decisions_are_identical() -> None:
    pytest.importorskip("numba")
    snaps = _snapshots()
    assert len(snaps) > 3000
    mismatches = []
    for k, (points, i) in enumerate(snaps):
        for use_cocircle in (True, False):
            for rel_tol in (REL_TOL, REL_TOL * 1e3):
                a = decide(points, self_index=i, use_cocircle=use_cocircle, rel_tol=rel_tol)
                b = decide(points, self_index=i, use_cocircle=use_cocircle, rel_tol=rel_tol, compiled=True)
                if _fields(a) != _fields(b):
                    mismatches.append((k, use_cocircle, rel_tol))
    assert not mismatches, f"{len(mismatches)} differing decisions, first {mismatches[:5]}"


def test_rule_for_selects_the_compiled_rule() -> None:
    pytest.importorskip("numba")
    points = SCENARIOS["cube"].positions(None, seed=0)
    for name in RULES:
        fast = rule_for(name, compiled=True)
        assert _fields(fast(points, self_index=3)) == _fields(RULES[name](points, self_index=3))
        assert rule_for(name) is RULES[name]


def test_compiled_rule_raises_like_the_interpreted_one() -> None:
    pytest.importorskip("numba")
    bad = np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 1.0]])
    for compiled in (False, True):
        with pytest.raises(ValueError, match="finite"):
            decide(bad, self_index=0, compiled=compiled)
        with pytest.raises(ValueError, match="out of range"):
            decide(bad[:1], self_index=1, compiled=compiled)


def test_without_numba_the_compiled_rule_is_the_interpreted_one(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setitem(__import__("sys").modules, "numba", None)  # import numba raises ImportError
    monkeypatch.setattr(compiled_mod, "_compiled", {})
    points = SCENARIOS["cube"].positions(None, seed=0)
    with caplog.at_level(logging.WARNING, logger="gather3d.compiled"):
        assert rule_for("gathering3d", compiled=True) is RULES["gathering3d"]
        d = decide(points, self_index=0, compiled=True)
    assert _fields(d) == _fields(decide(points, self_index=0))
    notices = [r for r in caplog.records if r.name == "gather3d.compiled"]
    assert len(notices) == 1
    assert "numba is not installed" in notices[0].getMessage()


def test_a_first_compile_is_announced_and_a_warm_cache_is_not(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    monkeypatch.setattr(compiled_mod, "_compiled", {})  # as in a new process
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert compiled_mod.will_compile()
    (tmp_path / "gather3d_x").mkdir()
    (tmp_path / "gather3d_x" / "kernel.decide-524.py311.nbi").write_bytes(b"")
    assert not compiled_mod.will_compile()
