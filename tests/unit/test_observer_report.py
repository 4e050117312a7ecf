"""``gather3d report`` on real event logs (no processes): the table and the pictures."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import make_config, simulate

from gather3d.config import CrashSpec
from gather3d.errors import ConfigError
from gather3d.metrics import final_state
from observer.report import replay, write_report


def _distinct_colours(png: Path) -> int:
    import matplotlib.image

    image = matplotlib.image.imread(png)
    return len(np.unique((image[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0))


def test_report_of_a_run_with_a_crash(tmp_path: Path) -> None:
    config = make_config(scenario="cocircular-top", n=8, seed=6, crashes=(CrashSpec(robot_id=7, at_s=0.05),))
    sim = simulate(tmp_path / "run", config)
    files = write_report(sim.run_dir)  # no summary.json: computed from the log
    text = files.report.read_text()
    assert "| gathered | yes |" in text
    assert "| robots | 8 |" in text
    assert "| crashed robots | 1 |" in text
    assert "| invariant violations | 0 |" in text
    for png in (files.trajectories, files.metrics):
        assert f"]({png.name})" in text
        assert _distinct_colours(png) > 50
    r = replay(sim.events)
    final, alive = final_state(sim.events)
    np.testing.assert_array_equal(np.array([p[-1] for p in r.paths]), final)
    np.testing.assert_array_equal(r.alive, alive)
    assert r.gathering_point is not None
    assert len(r.crash_t_s) == 1
    # The top height never decreases, and the live robots' diameter ends at zero.
    assert all(b >= a for a, b in zip(r.top_height, r.top_height[1:], strict=False))
    assert r.diameter_live[-1] == pytest.approx(0.0, abs=1e-9)


def test_report_refuses_what_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a run directory"):
        write_report(tmp_path / "missing")
    with pytest.raises(ConfigError, match="no event log"):
        write_report(tmp_path)
    (tmp_path / "events.jsonl").write_text('{"seq": 0, "t_s": 0.0, "kind": "join", "robot_id": 0}\n')
    with pytest.raises(ConfigError, match="run_start"):
        write_report(tmp_path)


def test_paths_are_thinned_evenly_and_keep_their_ends() -> None:
    from observer.report import _thin, max_path_points

    path = [np.array([float(k), 0.0, 0.0]) for k in range(11)]
    _thin(path)
    assert [float(p[0]) for p in path] == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
    assert max_path_points(10) == 20_000
    assert max_path_points(100_000) == 20


def test_the_report_says_what_was_run(tmp_path: Path) -> None:
    from dataclasses import replace

    from observer.run_config import run_parameters

    config = replace(make_config(scenario="two-top", n=6, seed=4, crashes=(CrashSpec(robot_id=2, at_s=0.05),)),
                     engine="sim", scheduler="midmove")  # fmt: skip
    simulate(tmp_path / "run", config)
    write_report(tmp_path / "run")
    text = (tmp_path / "run" / "report.md").read_text()
    params = text.splitlines()[2]
    for part in ("scenario two-top", "seed 4", "delta 0.05", "rigid truncation", "speed 4/s", "gathering3d",
                 "sim engine, midmove scheduler", "1 crash(es) planned"):  # fmt: skip
        assert part in params, (part, params)
    zenoh = replace(config, engine="zenoh", scheduler="async", crashes=())
    assert "zenoh engine (processes), no crash planned" in run_parameters(zenoh)


def test_a_large_swarm_is_drawn_as_a_density_a_small_one_robot_by_robot(tmp_path: Path) -> None:
    from observer.legibility import MAX_DRAWN_PATHS, MAX_SHOWN_IDS

    small = simulate(tmp_path / "small", make_config(scenario="ball", n=8, seed=3))
    files = write_report(small.run_dir)
    assert files.paths_picture is not None
    assert not files.paths_picture.density
    assert files.paths_picture.ids_shown == 8 <= MAX_SHOWN_IDS
    assert "with the robot's id" in files.report.read_text()
    n = MAX_DRAWN_PATHS + 10
    large = simulate(tmp_path / "large", make_config(scenario="ball", n=n, seed=3), max_events=4000)
    files = write_report(large.run_dir)
    assert files.paths_picture is not None
    assert files.paths_picture.density
    assert files.paths_picture.ids_shown == 0
    text = files.report.read_text()
    assert f"More than {MAX_DRAWN_PATHS} robots" in text
    assert f"More than {MAX_DRAWN_PATHS} robots" in files.html.read_text()
    assert _distinct_colours(files.trajectories) > 50  # the density's shades, not a blank picture


def test_the_density_is_the_paths_length_cell_by_cell() -> None:
    from observer.report import DENSITY_BINS, path_density

    bounds = ((0.0, 4.0), (0.0, 4.0))
    # An L-shaped path of length 3 + 2 in the x-y plane, and a robot that never moved.
    path = [np.array([0.5, 0.5, 9.0]), np.array([3.5, 0.5, 9.0]), np.array([3.5, 2.5, 0.0])]
    still = [np.array([1.0, 1.0, 1.0])]
    grid = path_density([path, still], (0, 1), bounds=bounds)
    assert grid.shape == (DENSITY_BINS, DENSITY_BINS)
    assert grid.sum() == pytest.approx(5.0)
    cell = 4.0 / DENSITY_BINS
    rows, cols = np.nonzero(grid)
    xs, ys = (rows + 0.5) * cell, (cols + 0.5) * cell
    on_path = (np.abs(ys - 0.5) < cell) | (np.abs(xs - 3.5) < cell)
    assert on_path.all()
    # Seen from the side (x-z), the second leg is a vertical drop of 9: the length as that view sees it.
    assert path_density([path], (0, 2), bounds=((0.0, 4.0), (0.0, 10.0))).sum() == pytest.approx(3.0 + 9.0)


def test_panels_that_never_change_say_so_and_counts_spanning_decades_are_logarithmic(tmp_path: Path) -> None:
    from observer.report import is_constant, spread_of, wants_log_scale

    assert is_constant([1, 1, 1])
    assert not is_constant([1, 1, 2])
    assert wants_log_scale([1000, 400, 3, 1])
    assert not wants_log_scale([10, 4, 1])
    assert not wants_log_scale([0, 1000])  # a zero has no place on a log axis
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    lo, mid, hi, top = spread_of(pts, towards=np.zeros(3))
    assert (mid, top) == (1.0, 3.0)
    assert lo == pytest.approx(0.2)
    assert hi == pytest.approx(2.6)
    assert spread_of(pts)[3] == pytest.approx(3.0 - 4.0 / 3.0)  # to the centroid
    sim = simulate(tmp_path / "run", make_config(scenario="ball", n=8, seed=3))
    r = replay(sim.events, towards=sim.events[-1].get("point") or _gathering_point(sim.events))
    assert r.spread_to == "the gathering point"
    assert r.spread[-1] == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-9)
    assert r.spread[0][3] > 0.0


def _gathering_point(events: list) -> list:
    return next(e["point"] for e in events if e["kind"] == "gathered")
