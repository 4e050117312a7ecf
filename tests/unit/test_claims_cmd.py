"""``gather3d claims``: the quick set raises every claim's premise; a failure is listed with a command that
reproduces it and a recording of it."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from gather3d.config import SUMMARY_FILE
from gather3d.errors import ConfigError
from orchestrator.claims_cmd import ROWS, load_parts
from orchestrator.cli import main

# Found by the full set (docs/claims.md): robot 5 comes from below to a top position where another robot
# stands, and one of them leaves it later: a meeting that is not the final gathering.
COLLIDING = """
[[part]]
name = "colliding"
workers = 0
time_limit_s = 30
[part.grid]
engine = ["sim"]
n = [6]
delta = [0.05]
truncation = ["rigid"]
scheduler = ["async"]
scenario = ["two-top"]
seeds = [1]
"""


def test_the_quick_set_raises_every_premise_and_counts_every_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "quick"
    assert main(["claims", "--quick", "--out", str(out), "--quiet", "--no-recordings"]) == 0
    data = json.loads((out / "claims.json").read_text())
    assert (data["runs"], data["errors"]) == (14, 0)
    for name in ROWS:
        row = data["claims"][name]
        assert row["premise"] > 0, name
        assert row["held"] + row["failed"] + row["open"] == row["premise"], name
        assert len(row["failures"]) == row["failed"]
    printed = capsys.readouterr().out
    assert "| claim | premise occurred | held | failed | open |" in printed
    assert printed.startswith((out / "claims.md").read_text())
    # Resumable, as sweeps are: nothing is run again.
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/runs/*/" + SUMMARY_FILE)}
    assert main(["claims", "--quick", "--out", str(out), "--quiet", "--no-recordings"]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/runs/*/" + SUMMARY_FILE)} == before


def test_a_failure_is_listed_with_the_command_reproducing_it_and_a_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "claims.toml"
    path.write_text(COLLIDING)
    out = tmp_path / "out"
    assert main(["claims", "--file", str(path), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    row = json.loads((out / "claims.json").read_text())["claims"]["collisions"]
    assert (row["premise"], row["failed"]) == (1, 1)
    (failure,) = row["failures"]
    assert Path(failure["recording"]).stat().st_size > 10_000
    assert Path(failure["schedule"]) == Path(failure["run_dir"]) / "schedule.json"
    assert Path(failure["picture"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"`{failure['command']}`" in (out / "claims.md").read_text()
    summary = json.loads((Path(failure["run_dir"]) / SUMMARY_FILE).read_text())
    # The command runs it again, and the collision comes back at the same time.
    again = tmp_path / "again"
    args = shlex.split(failure["command"])[1:]
    args[args.index("--out") + 1] = str(again)
    assert main([*args, "--quiet"]) == 0
    capsys.readouterr()
    rerun = json.loads((again / SUMMARY_FILE).read_text())["claims"]["collisions"]
    assert rerun["collisions"] == summary["claims"]["collisions"]["collisions"] >= 1
    assert rerun["first_failure"] == summary["claims"]["collisions"]["first_failure"]
    # And so does its schedule, replayed by the script scheduler.
    scripted = tmp_path / "scripted"
    assert main(["script", "replay", failure["schedule"], "--config", failure["run_dir"], "--out", str(scripted)]) == 0
    replayed = json.loads((scripted / SUMMARY_FILE).read_text())
    assert replayed["script"]["largest_distance"] == 0.0
    assert replayed["claims"]["collisions"]["first_failure"] == summary["claims"]["collisions"]["first_failure"]


def test_a_claims_file_must_hold_named_parts(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\n')
    with pytest.raises(ConfigError, match=r"\[\[part\]\]"):
        load_parts(path)
    path.write_text("[[part]]\n[part.grid]\nn = [3]\n")
    with pytest.raises(ConfigError, match="needs a name"):
        load_parts(path)
