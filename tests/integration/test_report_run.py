"""A real ``gather3d run`` seen by the observer, then ``record``, ``report`` and ``view``.

The run is real (world, robots and observer processes over Zenoh). Its live
recording is checked against its event log and against the recording that
``gather3d record`` rebuilds from that log; the report's pictures must exist
and not be blank.
"""

from __future__ import annotations

import base64
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from proc_helpers import REPO, Child
from run_helpers import Run, assert_all_live_gathered, start_run

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import frame_events, labelled_rows, rrd_entities, rrd_rows

from gather3d.metrics import final_state

pytestmark = pytest.mark.integration


def _cli(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        start_new_session=True,
        check=False,
    )


def _not_blank(png: Path) -> None:
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[0] > 200
    assert image.shape[1] > 200
    # Many distinct colours and a real spread: lines, markers and text were drawn.
    pixels = image[..., :3].reshape(-1, 3)
    assert len(np.unique((pixels * 255).astype(np.uint8), axis=0)) > 50
    assert float(pixels.std()) > 0.05


def test_a_run_is_recorded_live_rebuilt_alike_and_reported(spawn: Callable[..., Child], tmp_path: Path) -> None:
    # Not start_run: its fast options turn the observer off, and this run is about it.
    out = tmp_path / "run"
    args = ["--robots", "7", "--scenario", "cocircular-top", "--seed", "4", "--crash", "6@0.2", "--quiet"]
    run = Run(child=spawn(["-m", "orchestrator", "run", "--out", str(out), *args], name="run"), out=out)
    summary = assert_all_live_gathered(run)
    events = run.events()
    assert any(e["kind"] == "crash" for e in events)

    stats = json.loads((run.out / "observer.json").read_text())
    assert stats["events"] == len(events)
    assert (stats["dropped"], stats["seq_gaps"], stats["malformed"]) == (0, 0, 0)
    assert stats["ended"] == summary["end_reason"]
    decisions = sum(e["kind"] == "decision" for e in events)
    assert stats["decisions_from_telemetry"] + stats["decisions_recomputed"] == decisions
    assert stats["decisions_from_telemetry"] >= 1

    live = run.out / "recording.rrd"
    rows = rrd_rows(live, "/world/robots", "Points3D:positions")
    assert [s for s, _ in rows] == [e["seq"] for e in frame_events(events)]
    final, alive = final_state(events)
    np.testing.assert_allclose(np.array(rows[-1][1]), final, rtol=1e-6, atol=1e-6)
    classes = rrd_rows(live, "/world/robots", "Points3D:class_ids")
    assert (np.array(classes[-1][1]) == 2).tolist() == (~alive).tolist()  # class 2: crashed
    point = summary["gathering_point"]
    gathered = rrd_rows(live, "/world/gathering_point", "Points3D:positions")
    np.testing.assert_allclose(gathered[-1][1][0], point, rtol=1e-6, atol=1e-6)

    done = _cli("record", str(run.out), "--out", str(tmp_path / "rebuilt.rrd"))
    assert done.returncode == 0, done.stderr
    rebuilt = tmp_path / "rebuilt.rrd"
    assert rrd_entities(rebuilt) == rrd_entities(live)
    np.testing.assert_array_equal(
        np.array(rrd_rows(rebuilt, "/world/robots", "Points3D:positions")[-1][1]), np.array(rows[-1][1])
    )

    done = _cli("report", str(run.out))
    assert done.returncode == 0, done.stderr
    report = (run.out / "report.md").read_text()
    assert "| gathered | yes |" in report
    assert "| crashed robots | 1 |" in report
    for png in ("trajectories.png", "metrics.png"):
        assert f"]({png})" in report
        _not_blank(run.out / png)
    # The same in one self-contained HTML file: both pictures embedded, byte for byte, no link outside it.
    page = (run.out / "report.html").read_text()
    for png in ("trajectories.png", "metrics.png"):
        assert base64.b64encode((run.out / png).read_bytes()).decode() in page
    assert 'src="http' not in page
    assert "<td>yes</td>" in page
    assert "zenoh engine (processes)" in page


def test_a_run_without_observer_can_be_recorded_and_viewed_later(spawn: Callable[..., Child], tmp_path: Path) -> None:
    run = start_run(spawn, tmp_path, ["--robots", "4", "--scenario", "two-top", "--seed", "3", "--no-observer"])
    assert_all_live_gathered(run)
    assert not (run.out / "recording.rrd").exists()
    assert not (run.out / "observer.json").exists()
    done = _cli("view", str(run.out), "--print-command")
    assert done.returncode == 0, done.stderr
    viewer, recording = done.stdout.split()
    assert Path(viewer).is_file()
    assert Path(recording) == run.out / "recording.rrd"
    lines = labelled_rows(Path(recording), "/world/decision/lines", "LineStrips3D")
    assert any("equilateral triangle" in parts for _, parts in lines)
    version = subprocess.run([viewer, "--version"], capture_output=True, text=True, timeout=60, check=False)
    assert version.returncode == 0
    assert "rerun" in version.stdout.lower()


def test_bad_run_directories_get_one_line_errors(tmp_path: Path) -> None:
    for command in ("record", "report", "view"):
        done = _cli(command, str(tmp_path / "nowhere"))
        assert done.returncode == 2
        assert done.stderr.strip().count("\n") == 0, done.stderr
        assert f"gather3d {command}: error:" in done.stderr
