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


@pytest.fixture
def read_only_run(tmp_path: Path) -> Iterator[Path]:
    """A finished sim run, on a tmpfs remounted read-only (unmounted afterwards, also on failure)."""
    assert subprocess.run([sys.executable, "-m", "orchestrator", "run", "--engine", "sim", "-n", "4", "--out",
                           str(tmp_path / "r"), "-q"], capture_output=True, timeout=120).returncode == 0  # fmt: skip
    where = Path(tempfile.mkdtemp(prefix="g3-rofs-"))
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(where)], capture_output=True,
                      check=False).returncode != 0:  # fmt: skip
        where.rmdir()
        pytest.skip("cannot mount a tmpfs here")
    try:
        subprocess.run(["cp", "-r", str(tmp_path / "r"), str(where / "r")], check=True)
        subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)
        yield where / "r"
    finally:
        if subprocess.run(["umount", str(where)], capture_output=True, check=False).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], check=True)
        where.rmdir()


def test_commands_writing_into_a_read_only_place_say_so_in_one_line(read_only_run: Path, tmp_path: Path) -> None:
    before = {p.name: p.read_bytes() for p in read_only_run.iterdir()}
    table = tmp_path / "results.csv"  # a sweep's results table, for sweep-report
    table.write_text("n,f,seed,gathered,epochs,distance_over_initial_diameter,engine,algorithm,scheduler,truncation,"
                     "status\n3,0,0,True,2,1.5,sim,gathering3d,async,rigid,ok\n4,0,0,True,2,1.7,sim,gathering3d,"
                     "async,rigid,ok\n")  # fmt: skip
    for args in (["report", str(read_only_run)], ["record", str(read_only_run)],
                 ["record", str(tmp_path / "r"), "--out", str(read_only_run / "x.rrd")],
                 ["sweep-report", str(table), "--out", str(read_only_run)]):  # fmt: skip
        result = subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True, text=True,
                                timeout=120, check=False)  # fmt: skip
        assert result.returncode != 0, args
        assert "Traceback" not in result.stderr, (args, result.stderr)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, (args, result.stderr)
        assert lines[0].startswith(f"gather3d {args[0]}: error:"), lines[0]
    assert {p.name: p.read_bytes() for p in read_only_run.iterdir()} == before  # nothing lost or half-written
