"""The Dask executor's two halves in this process: a worker's run of a row, and the driver's check of it."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from gather3d.errors import ConfigError
from orchestrator.cli import main
from orchestrator.sweep_cmd import execute_row
from orchestrator.sweep_dask import MAX_RUN_FILES, InvalidResult, accept_result, refuse_zenoh, run_row_remotely
from orchestrator.sweep_grid import parse_sweep

GRID: dict[str, Any] = {"workers": 0, "grid": {"n": [5], "truncation": ["min"], "seeds": [3]}}


def _row() -> Any:
    return parse_sweep(GRID).runs[0]


def test_a_worker_returns_the_row_and_the_files_the_local_pool_writes(tmp_path: Path) -> None:
    p = _row()
    row, files = run_row_remotely(p)  # outside a worker: a scratch directory of the system's
    assert row["status"] == "ok"
    assert row["gathered"]
    assert sorted(files) == ["config.json", "events.msgpack", "summary.json"]
    assert not Path(row["run_dir"]).exists()  # the scratch is gone
    local = execute_row(p, tmp_path / "local")
    for name, data in files.items():  # the sim engine is deterministic: the same bytes
        if name != "summary.json":  # it holds wall-clock timings
            assert (tmp_path / "local" / p.key / name).read_bytes() == data, name
    accepted = accept_result(p, (row, files), runs_dir=tmp_path / "driver")
    run_dir = tmp_path / "driver" / p.key
    assert accepted["run_dir"] == str(run_dir)
    assert accepted["command"] == local["command"].replace(str(tmp_path / "local"), str(tmp_path / "driver"))
    assert {f.name: f.read_bytes() for f in run_dir.iterdir()} == files
    assert json.loads((run_dir / "summary.json").read_text())["gathered"] is True


def _bad_results(row: dict[str, Any], files: dict[str, bytes]) -> list[tuple[object, str]]:
    return [
        ("row", "not a (row, files) pair"),
        ((row, files, None), "not a (row, files) pair"),
        (([("key", row["key"])], files), "not a table"),
        (({**row, 3: "x"}, files), "named 3"),
        (({**row, "epochs": math.nan}, files), "not a finite scalar"),
        (({**row, "epochs": [1, 2]}, files), "not a finite scalar"),
        (({**row, "key": "sw-000000000000"}, files), "field 'key'"),
        (({**row, "n": row["n"] + 1}, files), "field 'n'"),
        (({**row, "status": "fine"}, files), "status 'fine'"),
        ((row, {"../escape": b"x"}), "not a plain file name"),
        ((row, {"/etc/passwd": b"x"}), "not a plain file name"),
        ((row, {"sub/file": b"x"}), "not a plain file name"),
        ((row, {".hidden": b"x"}), "not a plain file name"),
        ((row, {"events.msgpack": "text"}), "not bytes"),
        ((row, {f"f{i}": b"" for i in range(MAX_RUN_FILES + 1)}), "at most"),
        ((row, [("events.msgpack", b"")]), "at most"),
    ]


def test_the_driver_refuses_what_is_not_a_row_of_the_sweep_and_writes_nothing(tmp_path: Path) -> None:
    p = _row()
    row, files = run_row_remotely(p)
    bad = _bad_results(row, files)
    for result, why in bad:
        with pytest.raises(InvalidResult, match=re.escape(why)):
            accept_result(p, result, runs_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    assert len(bad) == 16


def test_zenoh_rows_are_refused_before_anything_runs() -> None:
    spec = parse_sweep({"grid": {"engine": ["sim", "zenoh"], "n": [4]}})
    with pytest.raises(ConfigError, match="sim rows only, and the grid has 1 zenoh row"):
        refuse_zenoh(spec.runs)
    refuse_zenoh([p for p in spec.runs if p.engine == "sim"])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--executor", "dask"], "needs --scheduler-address"),
        (["--scheduler-address", "tcp://127.0.0.1:8786"], "--scheduler-address is for --executor dask"),
        (["--scheduler-timeout", "3"], "--scheduler-timeout is for --executor dask"),
        (["--executor", "dask", "--scheduler-address", "tcp://127.0.0.1:1", "--workers", "2"], "sizes the local pool"),
        (["--executor", "dask", "--scheduler-address", "tcp://127.0.0.1:1", "--scheduler-timeout", "0"], "> 0"),
        (["--executor", "dask", "--scheduler-address", "nonsense:::"], "not a reachable Dask address"),
    ],
)
def test_executor_options_that_do_not_fit_are_one_line_errors(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text('[grid]\nn = [4]\nengine = ["sim"]\n')
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "out"), "-q", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
