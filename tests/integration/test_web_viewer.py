"""Watching from a browser: ``gather3d view RUN_DIR --web`` serves the Rerun web viewer, and a real
browser (headless Chromium, Debian's ``chromium``, software WebGL2) draws the swarm from it.

Without Chromium, or when its software renderer offers no WebGL2 here, the browser test
skips and says why; once the page has WebGL2, a blank or robot-less picture fails.
"""

from __future__ import annotations

import io
import re
import signal
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from browser import HeadlessChromium, chromium_path
from proc_helpers import Child, wait_for
from sim_fixtures import make_config, simulate

from observer.rebuild import rebuild_recording
from observer.recording import IDLE, MOVING, ROBOT_CLASSES
from transport.session import free_loopback_endpoint

pytestmark = pytest.mark.integration

LIVE_RGB = [np.array(rgb, dtype=np.float64) for cls, _, rgb in ROBOT_CLASSES if cls in (IDLE, MOVING)]
"""The colours of live robots (idle and moving) in the recording."""
RENDER_TIMEOUT_S = 90.0
CELL_PX = 6
"""The 3D view is cut into cells this wide to find the robots in it."""


def free_port() -> int:
    return int(free_loopback_endpoint().rsplit(":", 1)[1])


def listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0):
            return True
    except OSError:
        return False


def robot_patches(png: bytes) -> tuple[int, int]:
    """(separate patches of a live robot's colour in the 3D view, distinct colours in the whole page).

    A pixel has a robot's colour when it is that colour (idle or moving) lit more or less
    brightly; the 3D view is the blueprint's upper left (its first column, above the events).
    The view is cut into :data:`CELL_PX` cells; a cell with a sixth of its pixels of a robot's
    colour counts, and touching cells (8-neighbours) are one patch: a robot, or its label."""
    import matplotlib.image

    image = matplotlib.image.imread(io.BytesIO(png), format="png")
    rgb = image[..., :3].astype(np.float64) * 255
    colours = len(np.unique((rgb + 0.5).astype(np.uint8).reshape(-1, 3), axis=0))
    h, w = rgb.shape[:2]
    view = rgb[int(0.1 * h) : int(0.75 * h), : int(0.55 * w)]
    near = np.zeros(view.shape[:2], dtype=bool)
    for colour in LIVE_RGB:
        brightness = (view @ colour) / (colour @ colour)
        off = np.linalg.norm(view - brightness[..., None] * colour, axis=-1)
        near |= (brightness > 0.5) & (brightness < 1.2) & (off < 25)
    rows, cols = near.shape[0] // CELL_PX, near.shape[1] // CELL_PX
    cells = near[: rows * CELL_PX, : cols * CELL_PX].reshape(rows, CELL_PX, cols, CELL_PX).mean(axis=(1, 3)) > 1 / 6
    seen = np.zeros_like(cells)
    patches = 0
    for start in zip(*np.nonzero(cells), strict=True):
        if seen[start]:
            continue
        patches += 1
        seen[start] = True
        stack = [start]
        while stack:
            y, x = stack.pop()
            for ny in range(max(y - 1, 0), min(y + 2, rows)):
                for nx in range(max(x - 1, 0), min(x + 2, cols)):
                    if cells[ny, nx] and not seen[ny, nx]:
                        seen[ny, nx] = True
                        stack.append((ny, nx))
    return patches, colours


def see_the_swarm(url: str, *, n_robots: int, shot: Path) -> None:
    """Open ``url`` in headless Chromium until the 3D view shows at least half the robots apart
    (the screenshot goes to ``shot``); skip, saying why, when the browser has no WebGL2 here."""
    chromium = chromium_path()
    if chromium is None:
        pytest.skip("no Chromium here (apt install chromium): the web viewer is not tried in a browser")
    with HeadlessChromium(chromium, log_path=shot.with_suffix(".log")) as browser:
        if not browser.evaluate("!!document.createElement('canvas').getContext('webgl2')"):
            pytest.skip("headless Chromium has no WebGL2 here (SwiftShader unavailable): the viewer cannot render")
        t0 = time.monotonic()
        browser.navigate(url)
        while True:
            png = browser.screenshot()
            patches, colours = robot_patches(png)
            if patches >= n_robots // 2 and colours > 200:
                break
            if time.monotonic() - t0 > RENDER_TIMEOUT_S:
                shot.write_bytes(png)
                text = browser.evaluate("document.body.innerText") or ""
                pytest.fail(
                    f"no swarm in the browser after {RENDER_TIMEOUT_S:.0f} s: {patches} robot patches, "
                    f"{colours} colours (see {shot}); page text: {text[:300]!r}"
                )
            time.sleep(0.5)
        shot.write_bytes(png)
        print(f"rendered in {time.monotonic() - t0:.1f} s: {patches} robot patches, {colours} colours; {shot}")


def serve(spawn: Callable[..., Child], target: Path, *, port: int, grpc_port: int) -> tuple[Child, str]:
    """``gather3d view TARGET --web`` on loopback ports; the child and the address it prints."""
    child = spawn(
        ["-m", "orchestrator", "view", str(target), "--web", "--port", str(port), "--grpc-port", str(grpc_port)],
        name="view-web",
    )

    def address() -> str | None:
        assert child.proc.poll() is None, child.output()
        found = re.search(r"open (http://\S+)", child.stdout.read_text())
        return found.group(1) if found else None

    return child, wait_for(address, timeout_s=90.0, what="gather3d view --web's address")


def two_free_ports() -> tuple[int, int]:
    port = free_port()
    other = wait_for(lambda: p if (p := free_port()) != port else None, timeout_s=5.0, what="a second free port")
    return port, other


def test_a_browser_draws_the_swarm_that_view_web_serves(spawn: Callable[..., Child], tmp_path: Path) -> None:
    if chromium_path() is None:  # before the run is made: the skip costs nothing
        pytest.skip("no Chromium here (apt install chromium): the web viewer is not tried in a browser")
    n = 10
    # Stopped before gathering (0.15 s of simulated time): the robots stand apart at the end,
    # where the web viewer opens, not under the gathering point.
    sim = simulate(tmp_path / "run", make_config(scenario="ball", n=n, seed=5, run_id="web-test"), time_limit_s=0.15)
    assert not any(e["kind"] == "gathered" for e in sim.events)
    rebuild_recording(sim.run_dir)
    port = free_port()
    grpc_port = wait_for(lambda: p if (p := free_port()) != port else None, timeout_s=5.0, what="a second free port")
    child, url = serve(spawn, sim.run_dir, port=port, grpc_port=grpc_port)
    assert url == f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    see_the_swarm(url, n_robots=n, shot=tmp_path / "web-viewer.png")
    child.signal_group(signal.SIGINT)
    assert child.proc.wait(timeout=30.0) == 0, child.output()
    assert "gather3d view: stopped serving" in child.stdout.read_text()
    assert "Traceback" not in child.output()
    assert not listening(port), "the web viewer's page outlived gather3d view"
    assert not listening(grpc_port), "the web viewer's data server outlived gather3d view"


def test_view_web_leaves_no_viewer_behind_when_it_is_killed(spawn: Callable[..., Child], tmp_path: Path) -> None:
    sim = simulate(tmp_path / "run", make_config(scenario="two-top", n=4, seed=2, run_id="web-kill"))
    port, grpc_port = two_free_ports()
    child, _ = serve(spawn, sim.run_dir, port=port, grpc_port=grpc_port)  # rebuilds the recording first
    assert listening(port)
    assert listening(grpc_port)
    child.proc.kill()  # SIGKILL to gather3d alone: no handler runs, the viewer learns it from the kernel
    child.proc.wait(timeout=10.0)
    wait_for(
        lambda: not listening(port) and not listening(grpc_port), timeout_s=20.0, what="the orphaned viewer to stop"
    )


def test_view_web_refuses_a_port_in_use_and_a_missing_recording_in_one_line(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    sim = simulate(tmp_path / "run", make_config(scenario="two-top", n=4, seed=2, run_id="web-busy"))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        child = spawn(["-m", "orchestrator", "view", str(sim.run_dir), "--web", "--port", str(port)], name="busy")
        assert child.proc.wait(timeout=90.0) == 2
    assert child.stderr.read_text().splitlines() == [
        f"gather3d view: error: web viewer: port {port} on 127.0.0.1 is in use: choose another port"
    ]
    assert not (sim.run_dir / "recording.rrd").exists(), "refused, yet it rebuilt the recording"
    missing = tmp_path / "nothing.rrd"
    child = spawn(["-m", "orchestrator", "view", str(missing), "--web", "--port", str(free_port())], name="missing")
    assert child.proc.wait(timeout=90.0) == 2
    assert child.stderr.read_text().splitlines() == [f"gather3d view: error: no recording at {missing}"]


def test_a_live_run_serves_the_web_viewer_while_it_records(spawn: Callable[..., Child], tmp_path: Path) -> None:
    if chromium_path() is None:
        pytest.skip("no Chromium here (apt install chromium): the web viewer is not tried in a browser")
    n = 6
    port, grpc_port = two_free_ports()
    out = tmp_path / "run"
    # Slow robots (0.05 units/s, a full move takes a minute): the swarm is still spread out while the browser looks.
    args = ["-m", "orchestrator", "run", "-n", str(n), "--seed", "4", "--speed", "0.05", "--time-limit", "120"]
    args += ["--web-viewer", str(port), "--web-grpc-port", str(grpc_port), "--out", str(out)]
    child = spawn(args, name="live-web")

    def address() -> str | None:
        assert child.proc.poll() is None, child.output()
        found = re.search(r"web viewer \(while the run records\): open (http://\S+)", child.stderr.read_text())
        return found.group(1) if found else None

    url = wait_for(address, timeout_s=90.0, what="the run's web viewer address")
    assert url == f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    see_the_swarm(url, n_robots=n, shot=tmp_path / "live-web-viewer.png")
    assert child.proc.poll() is None, "the run ended before the browser saw it: not a live view"
    child.signal_group(signal.SIGINT)
    assert child.proc.wait(timeout=60.0) == 130, child.output()
    assert "Traceback" not in child.output()
    assert (out / "recording.rrd").stat().st_size > 0
    assert not listening(port), "the web viewer's page outlived the run"
    assert not listening(grpc_port), "the web viewer's data server outlived the run"
