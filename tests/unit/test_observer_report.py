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
