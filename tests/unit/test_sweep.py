"""Sweeps and campaigns in this process: the grid, its rows, resumption, the tables, failures, the plots."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from gather3d.errors import ConfigError
from gather3d.eventlog import read_events
from gather3d.rule import RULES, Decision, gathering3d
from orchestrator.cli import main
from orchestrator.sweep_cmd import RESULTS_JSONL, read_rows, run_sweep
from orchestrator.sweep_grid import builtin_campaigns, load_sweep, parse_sweep, resolve_run

SMALL = {
    "workers": 0,
    "time_limit_s": 30.0,
    "grid": {
        "algorithm": ["gathering3d", "gathering3d-mec"],
        "n": [4, 6],
        "f": [0, 1],
        "truncation": ["min"],
        "scheduler": ["async", "midmove"],
        "scenario": ["cocircular-top", "ball"],
        "seeds": 1,
    },
}


def test_the_grid_is_the_product_minus_impossible_points() -> None:
    spec = parse_sweep(SMALL)
    # cocircular-top needs 5 robots: n = 4 is dropped for it.
    assert len(spec.runs) == 2 * 2 * 2 * 2 * 2 - 2 * 1 * 2 * 2
    assert spec.dropped == 8
    assert len({p.key for p in spec.runs}) == len(spec.runs)
    assert parse_sweep(SMALL).runs == spec.runs  # keys are stable


def test_zenoh_rows_only_take_the_async_scheduler_and_f_stays_below_n() -> None:
    spec = parse_sweep(
        {"grid": {"engine": ["sim", "zenoh"], "scheduler": ["async", "fsync"], "n": [3], "f": [0, 2, 3, "n-1"]}}
    )
    assert all(not (p.engine == "zenoh" and p.scheduler != "async") for p in spec.runs)
    assert {p.f for p in spec.runs} == {0, 2}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"grid": {"n": [0]}}, "grid.n"),
        ({"grid": {"scheduler": ["lockstep"]}}, "grid.scheduler"),
        ({"grid": {"colour": ["red"]}}, "unknown key"),
        ({"grid": {"delta": [-1]}}, "grid.delta"),
        ({"grid": {"seeds": 0}}, "grid.seeds"),
        ({"expect": "miracles"}, "expect"),
        ({"workers": "two"}, "workers"),
    ],
)
def test_bad_sweep_files_name_the_bad_field(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_sweep(data)


def test_rows_resolve_delta_as_a_share_of_the_diameter_and_each_crash_kind() -> None:
    grid = {"scenario": ["cocircular-top"], "n": [8], "f": [2], "crash": ["random", "top", "after"], "delta": [0.05]}
    rows = {p.crash: p for p in parse_sweep({"grid": grid}).runs}
    random_, top, after = (resolve_run(rows[k]) for k in ("random", "top", "after"))
    pos = np.array(top.positions)
    d0 = float(np.max(np.linalg.norm(pos[:, None] - pos[None], axis=2)))
    assert top.delta == pytest.approx(0.05 * d0)
    assert len(random_.crashes) == 2
    assert not any(c.after_gathering for c in random_.crashes)
    assert sorted(c.robot_id for c in top.crashes) == [0, 1, 2, 3, 4]  # the five co-circular top robots
    assert len(after.crashes) == 2
    assert all(c.after_gathering for c in after.crashes)


def test_a_sweep_writes_one_row_per_run_and_resumes_without_redoing(tmp_path: Path) -> None:
    spec = parse_sweep(SMALL)
    rows = run_sweep(spec, tmp_path, progress=False)
    assert len(rows) == len(spec.runs)
    assert all(r["status"] == "ok" and r["gathered"] for r in rows)
    for r in rows:  # every parameter and the summary's metrics
        for k in ("engine", "algorithm", "n", "f", "delta", "truncation", "scheduler", "scenario", "seed"):
            assert k in r
        for k in ("epochs", "distance_over_initial_diameter", "truncated_moves", "invariant_violations", "wall_s"):
            assert k in r
    table = pq.read_table(tmp_path / "results.parquet").to_pylist()
    with (tmp_path / "results.csv").open() as f:
        from_csv = list(csv.DictReader(f))
    assert [r["key"] for r in table] == [r["key"] for r in rows] == [r["key"] for r in from_csv]
    assert [r["epochs"] for r in table] == [int(r["epochs"]) for r in from_csv]
    # Again: nothing is redone (no new lines, no run directory rewritten).
    stamp = {r["key"]: (tmp_path / "runs" / r["key"] / "events.msgpack").stat().st_mtime_ns for r in rows}
    again = run_sweep(spec, tmp_path, progress=False)
    assert len(read_rows(tmp_path / RESULTS_JSONL)) == len(rows)
    assert again == rows
    assert stamp == {r["key"]: (tmp_path / "runs" / r["key"] / "events.msgpack").stat().st_mtime_ns for r in rows}


def test_a_torn_results_line_and_its_half_run_are_redone(tmp_path: Path) -> None:
    spec = parse_sweep({**SMALL, "grid": {**SMALL["grid"], "algorithm": ["gathering3d"], "scenario": ["ball"]}})
    run_sweep(spec, tmp_path, progress=False)
    lines = (tmp_path / RESULTS_JSONL).read_text().splitlines()
    lost = json.loads(lines[-1])["key"]
    # As a kill would leave it: the last line half-written, its run's log cut short.
    (tmp_path / RESULTS_JSONL).write_text("\n".join(lines[:-1]) + "\n" + lines[-1][: len(lines[-1]) // 2])
    log = tmp_path / "runs" / lost / "events.msgpack"
    log.write_bytes(log.read_bytes()[:100])
    rows = run_sweep(spec, tmp_path, progress=False)
    assert [r["key"] for r in rows] == [p.key for p in spec.runs]
    assert all(r["gathered"] for r in rows)
    assert sum(1 for _ in read_events(log)) > 10


def _frozen(points: np.ndarray, *, self_index: int) -> Decision:
    """A broken rule: it always stays where it is, so a swarm that is not gathered never gathers."""
    d = gathering3d(points, self_index=self_index)
    return dataclasses.replace(d, destination=d.positions[d.self_index].copy())


def test_a_campaign_row_that_fails_is_reported_with_the_command_reproducing_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(RULES, "frozen", _frozen)
    sweep = tmp_path / "campaign.toml"
    sweep.write_text(
        'name = "broken"\nworkers = 0\ntime_limit_s = 2.0\nexpect = "gathered"\n'
        '[grid]\nalgorithm = ["gathering3d", "frozen"]\nn = [5]\nf = [1]\nscenario = ["ball"]\nseeds = 1\n'
    )
    status = main(["sweep", str(sweep), "--out", str(tmp_path / "out"), "--quiet"])
    out = capsys.readouterr().out
    assert status == 1
    rows = read_rows(tmp_path / "out" / RESULTS_JSONL)
    ok = {r["algorithm"]: r["expected_ok"] for r in rows}
    assert ok == {"gathering3d": True, "frozen": False}
    bad = next(r for r in rows if r["algorithm"] == "frozen")
    assert f"FAILED {bad['key']}" in out
    assert f"reproduce: {bad['command']}" in out
    assert "gathered=False end=time_limit" in out
    # The command really reproduces the failure.
    assert main([*bad["command"].split()[1:-2], "--out", str(tmp_path / "again"), "--quiet"]) == 1


def test_the_builtin_campaigns_load_and_their_first_rows_meet_the_expectation(tmp_path: Path) -> None:
    names = builtin_campaigns()
    assert {"crashes-random", "crashes-top", "crashes-after-gathering"} <= set(names)
    for name in names:
        spec = load_sweep(name)
        assert spec.expect == "gathered"
        if name == "chaos":
            continue  # real processes and real signals: tests/integration/test_chaos.py
        assert len(spec.runs) >= 30
        first = dataclasses.replace(spec, workers=0, runs=spec.runs[:2])
        rows = run_sweep(first, tmp_path / name, progress=False)
        assert all(r["expected_ok"] for r in rows), rows
        assert all(r["crashed"] >= 1 for r in rows)


def test_sweep_report_draws_the_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = parse_sweep({**SMALL, "grid": {**SMALL["grid"], "scenario": ["ball"]}})
    run_sweep(spec, tmp_path, progress=False)
    assert main(["sweep-report", str(tmp_path)]) == 0
    for name in ("sweep_by_n.png", "sweep_by_f.png", "sweep_by_f_share.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 20_000
    out = capsys.readouterr().out
    assert "algorithm gathering3d-mec, scheduler midmove" in out
    assert "fixed parameters: seed 0, engine sim, truncation min, scenario ball" in out
    assert main(["sweep-report", str(tmp_path / "results.csv"), "--out", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "sweep_by_n.png").exists()
    assert main(["sweep-report", str(tmp_path / "nothing")]) == 2


def test_sweep_report_never_pools_what_differs_against_f() -> None:
    """A made-up crashes-random grid, f up to n - 1: success falls with n, not with f. Pooled over n (as
    the report once did), f = 4 would hold n = 5 alone and show a dip that is an n effect."""
    from orchestrator.sweep_report_cmd import fixed_parameters, group_series, wilson

    rows = []
    for n, rate in ((5, 0.5), (10, 1.0)):
        for f in range(n):
            for seed in range(4):
                rows.append({"n": n, "f": f, "seed": seed, "gathered": seed < 4 * rate, "epochs": 3,
                             "distance_over_initial_diameter": 1.0, "engine": "sim", "algorithm": "gathering3d",
                             "scheduler": "async", "truncation": "min", "scenario": "ball", "crash": "random",
                             "delta": 0.1, "status": "ok"})  # fmt: skip
    by_f = group_series(rows, "f")
    assert sorted(by_f) == ["n 10", "n 5"]  # one line per n: never a mix
    assert {p[0] for p in by_f["n 5"]["success"]} == {0.0, 1.0, 2.0, 3.0, 4.0}
    assert all(p[1] == 0.5 for p in by_f["n 5"]["success"])
    assert all(p[1] == 1.0 for p in by_f["n 10"]["success"])  # flat in f: no f effect shown
    by_share = group_series(rows, "f_share")
    assert max(p[0] for p in by_share["n 5"]["success"]) == 0.8
    by_n = group_series(rows, "n")
    assert len(by_n) == 10  # one line per f (f = 5..9 exist only at n = 10)
    assert fixed_parameters(rows)["scenario"] == "ball"
    assert "n" not in fixed_parameters(rows)
    # The Wilson interval: sound at 0 and at 1, inside [0, 1], and the textbook value at 8 of 10.
    assert wilson(0, 10)[0] == 0.0 < wilson(0, 10)[1] < 0.31
    assert 0.69 < wilson(10, 10)[0] < wilson(10, 10)[1] == 1.0
    low, high = wilson(8, 10)
    assert abs(low - 0.4902) < 1e-3
    assert abs(high - 0.9433) < 1e-3


def test_the_eta_of_a_mixed_grid_goes_by_each_engines_own_pace() -> None:
    """24 fast sim runs done of 48 used to give an ETA of seconds while the slow zenoh ones were still to come."""
    import io

    from orchestrator.sweep_cmd import SweepProgress

    bar = SweepProgress(io.StringIO(), total=48, already=0, enabled=False, todo_by_engine={"sim": 40, "zenoh": 8})
    for _ in range(24):
        bar.update(failed=False, engine="sim")
    assert bar.eta(elapsed=2.0) == "--"  # no zenoh run finished yet: no pace to go by
    bar.update(failed=False, engine="zenoh")
    # zenoh: 1 done in 20 s, 7 left -> 140 s; sim: 24 done in 20 s, 16 left -> 13 s: the slower one.
    assert bar.eta(elapsed=20.0) == "2m20s"


def test_the_list_of_campaigns_says_what_each_is_and_how_big(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--list"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert set(lines) == set(builtin_campaigns())
    chaos = lines["chaos"]
    assert f"{len(load_sweep('chaos').runs)} runs" in chaos
    assert "zenoh" in chaos
    assert "process faults" in chaos
    assert " sim " in lines["crashes-random"] + " "
