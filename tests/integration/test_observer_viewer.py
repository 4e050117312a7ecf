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
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from observer_sim import make_config, simulate

from observer.rebuild import rebuild_recording
from orchestrator.view_cmd import viewer_binary
from transport.session import free_loopback_endpoint

LAVAPIPE = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not LAVAPIPE.exists(), reason="no software Vulkan driver (apt install mesa-vulkan-drivers)"),
]

EXPECTED_VIEWS = {
    "swarm",
    "events",
    "configuration diameter",
    "distinct positions",
    "positions on the top plane",
    "top height",
    "cycles done",
    "live robots",
}


def test_the_viewer_renders_the_recording_without_errors(tmp_path: Path) -> None:
    import matplotlib.image
    from rerun.experimental import ViewerClient

    sim = simulate(tmp_path / "run", make_config(scenario="cocircular-top", n=7, seed=8, run_id="viewer-test"))
    rebuild_recording(sim.run_dir)
    cone_seq = next(e["seq"] for e in sim.events if e["kind"] == "decision" and e["case"] == "to_cone_vertex")
    port = int(free_loopback_endpoint().rsplit(":", 1)[1])
    cmd = [str(viewer_binary()), "--headless", "--port", str(port), "--window-size", "960x540", "--bind", "127.0.0.1"]
    with (tmp_path / "viewer.log").open("wb") as log:
        viewer = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        client = None
        while client is None:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            except Exception:
                assert viewer.poll() is None, (tmp_path / "viewer.log").read_text(errors="replace")
                assert time.monotonic() < deadline, "the headless viewer did not answer in 60 s"
                time.sleep(0.2)
        client.open(str(sim.run_dir / "recording.rrd"))
        client.set_time("seq", sequence=cone_seq, play_state="paused")
        state = client.get_state()
        while state.loading or {v.name for v in state.views} != EXPECTED_VIEWS:
            assert time.monotonic() < deadline, f"views: {[v.name for v in state.views]}"
            time.sleep(0.2)
            state = client.get_state()
        time.sleep(2.0)  # the software rasterizer needs a moment for the first frames
        png = client.take_screenshot()
        reports = {v.name: v.reports for v in client.get_state().views if v.reports}
        assert reports == {}
    finally:
        os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait(timeout=10)
    image = matplotlib.image.imread(io.BytesIO(png), format="png")
    assert image.shape[:2] == (540, 960)
    pixels = (image[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    # The 3D view and six plots drew many colours, not a blank or an error screen.
    assert len(np.unique(pixels, axis=0)) > 200
    (tmp_path / "screenshot.png").write_bytes(png)
