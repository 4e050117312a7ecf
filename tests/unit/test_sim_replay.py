"""``gather3d replay`` on sim runs: the logged decisions are the rule's, and a different rule is caught."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.replay_cmd import replay_run
from orchestrator.run_options import RunRequest, resolve
from sim import run_sim


def _sim_run(tmp_path: Path, scenario: str, n: int, scheduler: str) -> Path:
    config = resolve(
        RunRequest(robots=n, scenario=scenario, seed=2, truncation="min", run_id="replay-test", engine="sim")
    )
    out = tmp_path / "run"
    out.mkdir()
    config.save(out / "config.json")
    run_sim(config, out_dir=out, scheduler=scheduler)
    return out


@pytest.mark.parametrize("scheduler", ["async", "midmove"])
def test_every_logged_decision_replays_exactly(tmp_path: Path, scheduler: str) -> None:
    report = replay_run(_sim_run(tmp_path, "cocircular-top", 8, scheduler))
    assert report.checked > 40
    assert report.mismatches == []
    assert report.max_rel_error == 0.0  # the log holds floats exactly


def test_replaying_through_another_rule_reports_the_differing_decisions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # On a top arc, S is the co-circle for the paper's rule and the MEC for the variant.
    run_dir = _sim_run(tmp_path, "arc-top", 7, "async")
    assert main(["replay", str(run_dir)]) == 0
    assert " 0 differ" in capsys.readouterr().out
    assert main(["replay", str(run_dir), "--algorithm", "gathering3d-mec"]) == 1
    out = capsys.readouterr().out
    assert "differ" in out
    assert "logged to_cone_vertex" in out
    report = replay_run(run_dir, algorithm="gathering3d-mec")
    assert report.mismatches
    assert all(m.distance > 0.01 for m in report.mismatches)


def test_replay_of_a_missing_directory_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "nope")]) == 2
    assert "is not a run directory" in capsys.readouterr().err
