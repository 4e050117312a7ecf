"""A full disk under the event log: the run fails loudly (exit status, stderr, summary) instead of going on
with a hole in its record. The disk is a tiny tmpfs this test mounts and unmounts (skipped where it
cannot mount: not root, or no tmpfs)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from gather3d.errors import LogError
from world.logwriter import AsyncEventLog

pytestmark = pytest.mark.integration


@pytest.fixture
def tiny_disk() -> Iterator[Path]:
    where = Path(tempfile.mkdtemp(prefix="g3-tinyfs-"))
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                             capture_output=True, text=True, check=False)  # fmt: skip
    if mounted.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield where
    finally:
        # A file a failed test left open keeps it busy: detach it then (lazily), never leave it mounted.
        if subprocess.run(["umount", str(where)], capture_output=True, check=False).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], check=True)
        where.rmdir()


def _join(k: int) -> dict[str, object]:
    return {"robot_id": k}


def test_a_full_disk_is_the_logs_failure_remembered_or_raised(tiny_disk: Path) -> None:
    big = {"robot_id": None, "code": "x", "reason": "y" * 200, "request": "look"}
    threaded = AsyncEventLog(tiny_disk / "a.msgpack", publish=None, threaded=True)
    for k in range(3000):  # ~700 KB: more than the disk holds
        threaded.put("rejected", t_s=float(k), fields=big)
    threaded.flush()
    threaded.close()
    assert threaded.failure is not None
    assert "No space left on device" in threaded.failure
    (tiny_disk / "a.msgpack").unlink()
    inline = AsyncEventLog(tiny_disk / "b.msgpack", publish=None, threaded=False)

    def fill() -> None:
        for k in range(3000):
            inline.put("rejected", t_s=float(k), fields=big)
            inline.flush()

    with pytest.raises(LogError, match="No space left on device"):
        fill()
    assert inline.failure is not None
    with pytest.raises(LogError):
        inline.close()  # the buffered rest cannot be written either: said, and the file is closed


def test_a_sim_run_whose_log_fills_the_disk_fails_loudly(tiny_disk: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run", "--engine", "sim", "-n", "200", "--out", "r", "-q"],
        cwd=tiny_disk, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "gather3d run: error: the event log could not be written" in result.stderr
    assert "No space left on device" in result.stderr
    assert "Traceback" not in result.stderr
    assert result.stdout == ""  # no outcome line: a result read from a log with a hole would be a lie
