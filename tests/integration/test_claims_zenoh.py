"""``gather3d claims`` on the zenoh engine: the claims watched on real robot processes, from the world's log."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_helpers import Child

from gather3d.config import SUMMARY_FILE

pytestmark = pytest.mark.integration

# The full set's zenoh-cone part, one seed: six co-circular robots, climbs stopped at delta.
CLAIMS = """
[[part]]
name = "zenoh-cone"
zenoh_workers = 1
time_limit_s = 40
[part.grid]
engine = ["zenoh"]
n = [6]
delta = [0.1]
truncation = ["min"]
scenario = ["hexagon"]
seeds = [0]
"""


def test_the_claims_are_watched_on_real_processes(spawn: Callable[..., Child], tmp_path: Path) -> None:
    path = tmp_path / "claims.toml"
    path.write_text(CLAIMS)
    out = tmp_path / "out"
    child = spawn(["-m", "orchestrator", "claims", "--file", str(path), "--out", str(out), "--quiet",
                   "--no-recordings"], name="claims")  # fmt: skip
    assert child.proc.wait(timeout=180.0) == 0, child.output()
    data = json.loads((out / "claims.json").read_text())
    assert (data["runs"], data["errors"]) == (1, 0)
    (line,) = (out / "zenoh-cone" / "results.jsonl").read_text().splitlines()
    row = json.loads(line)
    assert row["engine"] == "zenoh"
    summary = json.loads((Path(row["run_dir"]) / SUMMARY_FILE).read_text())
    claims = summary["claims"]
    assert set(claims) >= {"observation1", "lemma1", "lemma2", "collisions"}
    # Six positions on the top plane at the start: Lemma 2's premise, resolved at once (they are on S).
    assert claims["lemma2"]["premise"] >= 1
    assert claims["lemma2"]["status"] == "held"
    assert summary["gathered"]
    assert data["claims"]["theorem"]["held"] == 1
    assert claims["collisions"]["meetings"] >= claims["collisions"]["final_meetings"] == 15  # C(6, 2)
