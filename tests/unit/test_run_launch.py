"""orchestrator.launch: children in their own process groups, ended politely, then firmly.

The children are tiny modules written to ``tmp_path`` and found through
``PYTHONPATH``, started as ``python -m NAME`` like the world and the robots.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from orchestrator.launch import ProcessGroup

MODULES = {
    "g3d_polite": "import time\nprint('up', flush=True)\ntime.sleep(60)\n",
    "g3d_stubborn": (
        "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('up', flush=True)\n"
        "while True:\n    time.sleep(1)\n"
    ),
    "g3d_quick": "print('done')\n",
}


@pytest.fixture
def group(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[ProcessGroup]:
    lib = tmp_path / "lib"
    lib.mkdir()
    for name, code in MODULES.items():
        (lib / f"{name}.py").write_text(code)
    monkeypatch.setenv("PYTHONPATH", str(lib))
    g = ProcessGroup(tmp_path / "run")
    yield g
    g.shutdown(grace_s=0.0, kill_after_s=1.0)  # whatever a failing test left


def _wait_output(path: Path, text: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in (path.read_text() if path.exists() else ""):
        assert time.monotonic() < deadline, f"no {text!r} in {path}"
        time.sleep(0.02)


def test_shutdown_waits_then_terminates_then_kills(group: ProcessGroup) -> None:
    quick = group.start("quick", "g3d_quick", [])
    polite = group.start("polite", "g3d_polite", [])
    stubborn = group.start("stubborn", "g3d_stubborn", [])
    _wait_output(group.log_dir / "polite.log", "up")
    _wait_output(group.log_dir / "stubborn.log", "up")
    assert group.wait(20.0, [quick]) == []
    # Each child leads its own session: a terminal's Ctrl-C to our group never reaches it.
    assert os.getsid(polite.pid) == polite.pid
    assert os.getpgid(stubborn.pid) == stubborn.pid
    counts = group.shutdown(grace_s=0.2, kill_after_s=1.0)
    assert counts == {"exited": 1, "terminated": 1, "killed": 1, "signalled": ["polite", "stubborn"]}
    assert quick.popen.returncode == 0
    assert polite.popen.returncode == -signal.SIGTERM
    assert stubborn.popen.returncode == -signal.SIGKILL
    assert group.running() == []


def test_children_that_leave_by_themselves_are_not_signalled(group: ProcessGroup) -> None:
    child = group.start("quick", "g3d_quick", [])
    group.write_pids()
    assert group.wait(20.0) == []
    assert group.shutdown(grace_s=1.0) == {"exited": 1, "terminated": 0, "killed": 0, "signalled": []}
    assert child.popen.returncode == 0
    assert (group.log_dir / "quick.log").read_text() == "done\n"
    assert (group.run_dir / "processes.json").read_text().strip() == f'{{\n "quick": {child.pid}\n}}'
