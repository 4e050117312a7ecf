"""What a user sees: the viewer shipped with rerun-sdk renders a recording with our blueprint.

Runs only where a software Vulkan driver is installed (Debian's
``mesa-vulkan-drivers``); elsewhere it is skipped. The viewer runs headless on
a loopback port, driven by ``rerun.experimental.ViewerClient``.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from observer_swarm import Swarm, start_observer, stop, wait_ready
from sim_fixtures import make_config, rrd_entities, simulate

from observer.rebuild import rebuild_recording
from observer.web_viewer import viewer_binary
from transport.session import free_loopback_endpoint

LAVAPIPE = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not LAVAPIPE.exists(), reason="no software Vulkan driver (apt install mesa-vulkan-drivers)"),
]

EXPECTED_VIEWS = {
    "swarm",
    "swarm, every robot's id",
    "events up to the cursor",
    "parameters",
    "event log (the whole run)",
    "configuration diameter",
    "distinct positions",
    "positions on the top plane",
    "top height",
    "cycles done",
    "live robots",
}


@dataclass
class Viewer:
    url: str
    client: Any
    """A ``rerun.experimental.ViewerClient`` connected to the headless viewer."""


@pytest.fixture
def viewer(tmp_path: Path) -> Iterator[Viewer]:
    """The viewer shipped with rerun-sdk, headless on a free loopback port."""
    from rerun.experimental import ViewerClient

    port = int(free_loopback_endpoint().rsplit(":", 1)[1])
    cmd = [str(viewer_binary()), "--headless", "--port", str(port), "--window-size", "960x540", "--bind", "127.0.0.1"]
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with (tmp_path / "viewer.log").open("wb") as log:
        # TMPDIR: the viewer makes a rerun-data-* directory there, which a SIGKILL leaves behind.
        env = {**os.environ, "TMPDIR": str(tmp_path)}
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    try:
        deadline = time.monotonic() + 60.0
        client = None
        while client is None:
            try:
                client = ViewerClient.connect(url)
            except Exception:
                assert proc.poll() is None, (tmp_path / "viewer.log").read_text(errors="replace")
                assert time.monotonic() < deadline, "the headless viewer did not answer in 60 s"
                time.sleep(0.2)
        yield Viewer(url=url, client=client)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def test_the_viewer_renders_the_recording_without_errors(viewer: Viewer, tmp_path: Path) -> None:
    import matplotlib.image

    sim = simulate(tmp_path / "run", make_config(scenario="cocircular-top", n=7, seed=8, run_id="viewer-test"))
    rebuild_recording(sim.run_dir)
    cone_seq = next(e["seq"] for e in sim.events if e["kind"] == "decision" and e["case"] == "to_cone_vertex")
    client = viewer.client
    client.open(str(sim.run_dir / "recording.rrd"))
    client.set_time("seq", sequence=cone_seq, play_state="paused")
    deadline = time.monotonic() + 60.0
    state = client.get_state()
    while state.loading or {v.name for v in state.views} != EXPECTED_VIEWS:
        assert time.monotonic() < deadline, f"views: {[v.name for v in state.views]}"
        time.sleep(0.2)
        state = client.get_state()
    # The software rasterizer needs a while for the first frames: screenshots until the
    # 3D view and six plots have drawn many colours (not a blank or an error screen).
    while True:
        png = client.take_screenshot()
        image = matplotlib.image.imread(io.BytesIO(png), format="png")
        pixels = (image[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
        colours = len(np.unique(pixels, axis=0))
        if colours > 200:
            break
        assert time.monotonic() < deadline, f"the viewer drew only {colours} colours"
        time.sleep(0.2)
    (tmp_path / "screenshot.png").write_bytes(png)
    assert image.shape[:2] == (540, 960)
    reports = {v.name: v.reports for v in client.get_state().views if v.reports}
    assert reports == {}


def test_the_observer_streams_a_run_to_a_live_viewer_and_still_writes_the_file(viewer: Viewer, tmp_path: Path) -> None:
    sim = simulate(tmp_path / "run", make_config(scenario="two-top", n=5, seed=3, run_id="viewer-live"))
    out = tmp_path / "live"
    out.mkdir()
    swarm = Swarm(sim)
    try:
        proc = start_observer(swarm, out, "--viewer-url", viewer.url)
        try:
            wait_ready(swarm, proc)
            swarm.play()
            assert proc.wait(timeout=60) == 0
        finally:
            stop(proc)
    finally:
        swarm.close()
    assert "/world/robots" in rrd_entities(out / "recording.rrd")
    deadline = time.monotonic() + 30.0
    while True:
        recordings = [r for r in viewer.client.get_state().recordings if "viewer-live" in str(r.store_id)]
        if recordings and {"seq", "time"} <= {t.name for t in recordings[0].timelines}:
            break
        assert time.monotonic() < deadline, f"the viewer shows {viewer.client.get_state().recordings}"
        time.sleep(0.2)


def test_the_blueprint_opens_on_seconds_with_the_events_to_the_cursor_and_the_parameters(
    viewer: Viewer, tmp_path: Path
) -> None:
    sim = simulate(tmp_path / "run", make_config(scenario="ball", n=6, seed=2, run_id="viewer-blueprint"))
    rebuild_recording(sim.run_dir)
    client = viewer.client
    client.open(str(sim.run_dir / "recording.rrd"))
    deadline = time.monotonic() + 60.0
    state = client.get_state()
    while state.loading or not state.recordings or state.recordings[0].current_timeline is None:
        assert time.monotonic() < deadline, f"the viewer shows {state.recordings}"
        time.sleep(0.2)
        state = client.get_state()
    recording = state.recordings[0]
    assert recording.current_timeline == "time"  # not seq: the plots and the cursor in seconds
    assert {t.name: t.time_type for t in recording.timelines}["time"] == "duration"
    views = {v.name: v for v in state.views}
    assert views["events up to the cursor"].origin == "/event_list"
    assert views["parameters"].origin == "/parameters"
    # An early instant, then the end: each view draws without a report (screenshots kept for a person).
    for label, at_s in (("early", 0.01), ("end", max(e["t_s"] for e in sim.events))):
        client.set_time("time", duration=at_s, play_state="paused")
        (tmp_path / f"events-{label}.png").write_bytes(client.take_screenshot(views["events up to the cursor"].view_id))
        (tmp_path / f"whole-{label}.png").write_bytes(client.take_screenshot())
        reports = {v.name: v.reports for v in client.get_state().views if v.reports}
        assert reports == {}, label


def test_the_ids_tab_labels_every_robot_of_a_large_swarm(viewer: Viewer, tmp_path: Path) -> None:
    import io

    import matplotlib.image

    from observer.legibility import MAX_SHOWN_IDS
    from observer.recording import ID_VIEW

    n = MAX_SHOWN_IDS + 10  # the main view leaves ids to hover at this size
    sim = simulate(tmp_path / "run", make_config(scenario="ball", n=n, seed=3, run_id="ids-test"), max_events=400)
    rebuild_recording(sim.run_dir)
    client = viewer.client
    client.open(str(sim.run_dir / "recording.rrd"))
    deadline = time.monotonic() + 60.0
    state = client.get_state()
    while state.loading or ID_VIEW not in {v.name for v in state.views}:
        assert time.monotonic() < deadline, f"views: {[v.name for v in state.views]}"
        time.sleep(0.2)
        state = client.get_state()
    views = {v.name: v for v in state.views}
    client.set_time("time", duration=0.0, play_state="paused")

    def show_tab(name: str) -> None:
        """Make view ``name`` its tab container's active tab (only the active tab is drawn)."""
        bp = client.get_blueprint()
        wanted = next(
            path
            for path in bp.blueprint
            if path.startswith("/view/") and str(views[name].view_id).replace("-", "") in path.replace("-", "")
        )
        for entry in bp.blueprint.values():
            box = entry.get("ContainerBlueprint")
            if box and box.get("container_kind") == "Tabs" and wanted in box.get("contents", []):
                box["active_tab"] = wanted
        client.set_blueprint(bp.blueprint, store_id=bp.store_id)

    shots: dict[str, np.ndarray] = {}
    while True:  # the software rasterizer takes a while: until both views have drawn the swarm
        for name in ("swarm", ID_VIEW):
            show_tab(name)
            time.sleep(0.5)
            png = client.take_screenshot(views[name].view_id)
            (tmp_path / f"{'ids' if name == ID_VIEW else 'plain'}.png").write_bytes(png)
            shots[name] = matplotlib.image.imread(io.BytesIO(png))[..., :3]
        if all(len(np.unique(s.reshape(-1, 3), axis=0)) > 50 for s in shots.values()):
            break
        assert time.monotonic() < deadline, "the views did not draw"
        time.sleep(1.0)
    plain, labelled = shots["swarm"], shots[ID_VIEW]
    assert plain.shape == labelled.shape
    changed = np.any(np.abs(plain - labelled) > 0.1, axis=-1).mean()
    # The same scene from the same eye: what differs is the ids' text (n labels of ~8 characters).
    assert changed > 0.002, changed
    reports = {v.name: v.reports for v in client.get_state().views if v.reports}
    assert reports == {}
