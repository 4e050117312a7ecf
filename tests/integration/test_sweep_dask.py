"""``gather3d sweep --executor dask`` on a real local Dask cluster: a scheduler and two worker
processes (``dask scheduler`` / ``dask worker``, loopback only, each in its own process group,
ended with the module even when a test fails), against the same grid on the local pool."""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from distributed import Client, LocalCluster
from proc_helpers import Child, start_child, stop_group, wait_for

from orchestrator.cli import main
from transport.session import free_loopback_endpoint

pytestmark = pytest.mark.integration

SWEEP = """
name = "on-dask"
workers = 1
time_limit_s = 60
[grid]
n = [24]
truncation = ["min"]
scheduler = ["midmove", "async"]
scenario = ["ball"]
seeds = 5
"""
ROWS = 10
WALL_CLOCK_FIELDS = {"wall_s", "sweep_wall_s", "sim_rule_cpu_s", "sim_cycles_per_wall_s"}
"""Timings of this machine's run, not results of the run: they differ from one run to the next."""
WHERE_FIELDS = {"run_dir", "command"}
"""They name the sweep's own OUT."""
_LIST_DASK = (
    "import sys; print('imported:', sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
)


def _dask_cli(command: str, *args: str) -> list[str]:
    """``dask COMMAND ARGS`` with this interpreter (the ``dask`` script beside it runs the same module)."""
    return [sys.executable, "-m", f"distributed.cli.dask_{command}", *args]


def _scheduler_address(scheduler: Child, info: Path) -> str:
    """The address the scheduler wrote to ``info`` (its ``--scheduler-file``) once it listens."""

    def address() -> str | None:
        if scheduler.proc.poll() is not None:
            pytest.fail(f"the scheduler exited with {scheduler.proc.returncode}\n{scheduler.output()}")
        try:
            return str(json.loads(info.read_text())["address"])
        except (OSError, ValueError, KeyError):
            return None  # not written yet, or half-written

    return str(wait_for(address, timeout_s=60.0, what="the Dask scheduler"))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The address of a scheduler (on a loopback port the system picks) with two single-threaded
    worker processes registered. Every process is stopped by its group, whatever happened."""
    out_dir = tmp_path_factory.mktemp("dask-cluster")
    info = out_dir / "scheduler.json"
    # --idle-timeout and --death-timeout: should this test process die unannounced, the cluster ends by itself.
    scheduler_args = ["--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(info)]
    children = [
        start_child(_dask_cli("scheduler", *scheduler_args, "--idle-timeout", "180"), out_dir=out_dir, name="scheduler")
    ]
    try:
        address = _scheduler_address(children[0], info)
        _start_workers(address, out_dir=out_dir, children=children, count=2)
        with Client(address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        _kill(children)


def _start_workers(address: str, *, out_dir: Path, children: list[Child], count: int) -> None:
    """``count`` single-threaded worker processes of the scheduler at ``address``, added to ``children``."""
    for i in range(count):
        worker_args = ["--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
        worker_args += ["--name", f"w{i}", "--local-directory", str(out_dir / f"w{i}"), "--death-timeout", "60"]
        children.append(start_child(_dask_cli("worker", address, *worker_args), out_dir=out_dir, name=f"w{i}"))


def _kill(children: list[Child]) -> None:
    """SIGKILL at once: nothing of a test cluster's is kept, and a worker told to stop while its
    scheduler closes was seen hanging in its own close (so a SIGTERM would cost a timeout)."""
    for child in children:
        child.signal_group(signal.SIGKILL)
    for child in children:
        stop_group(child)  # reaps it


def _lines(out: Path) -> list[str]:
    """The lines of ``out/results.jsonl`` so far."""
    results = out / "results.jsonl"
    return results.read_text().splitlines() if results.exists() else []


def _table(out: Path) -> list[dict[str, Any]]:
    return pq.read_table(out / "results.parquet").to_pylist()


def _comparable(rows: list[dict[str, Any]], out: Path) -> dict[str, dict[str, Any]]:
    """Rows by key without their timings, after checking that their files are under ``out``."""
    by_key = {}
    for r in rows:
        assert r["run_dir"] == str(out / "runs" / r["key"])
        assert (out / "runs" / r["key"] / "events.msgpack").stat().st_size > 0
        by_key[r["key"]] = {k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS | WHERE_FIELDS}
    return by_key


@dataclass(frozen=True)
class LocalRun:
    """The grid on the local pool: its rows as :func:`_comparable` has them, its OUT, and what it imported of Dask."""

    rows: dict[str, dict[str, Any]]
    keys: list[str]
    out: Path
    imported: str


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> LocalRun:
    """The grid on the default local pool, by the entry point ``gather3d`` runs."""
    out_dir = tmp_path_factory.mktemp("local-pool")
    sweep = out_dir / "sweep.toml"
    sweep.write_text(SWEEP)
    script = (
        "import sys; from orchestrator.entry import main; "
        f"rc = main(['sweep', {str(sweep)!r}, '--out', {str(out_dir / 'out')!r}, '-q']); {_LIST_DASK}; sys.exit(rc)"
    )
    child = start_child([sys.executable, "-c", script], out_dir=out_dir, name="local")
    try:
        assert child.proc.wait(timeout=180.0) == 0, child.output()
    finally:
        stop_group(child)
    rows = _table(out_dir / "out")
    keys = [r["key"] for r in rows]
    return LocalRun(_comparable(rows, out_dir / "out"), keys, out_dir / "out", child.stdout.read_text())


def test_the_local_pool_does_not_import_dask(local_run: LocalRun) -> None:
    assert "imported: []" in local_run.imported


def _dask_argv(sweep: Path, out: Path, address: str, *more: str) -> list[str]:
    """``gather3d``'s arguments for a sweep of ``sweep`` into ``out`` on the scheduler at ``address``."""
    return ["sweep", str(sweep), "--out", str(out), "--executor", "dask", "--scheduler-address", address, *more]


def _sweep_args(tmp_path: Path, address: str) -> list[str]:
    """A ``gather3d sweep`` child's arguments: the grid into ``tmp_path/out`` on the scheduler at ``address``."""
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    return ["-m", "orchestrator", *_dask_argv(sweep, tmp_path / "out", address)]


def test_a_dask_sweep_gives_the_local_pools_table_row_for_row(
    cluster: str, local_run: LocalRun, spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    child = spawn(_sweep_args(tmp_path, cluster), name="dask-sweep")
    assert child.proc.wait(timeout=180.0) == 0, child.output()
    err = child.stderr.read_text()
    assert f"rows run on the Dask cluster at {cluster}" in err
    assert f"{ROWS}/{ROWS} runs, 0 failed" in err  # the local pool's progress line
    rows = _table(out)
    assert [r["key"] for r in rows] == local_run.keys  # the grid's order
    assert _comparable(rows, out) == local_run.rows
    assert all(r["gathered"] for r in rows)
    for key in local_run.keys:  # the sim engine is deterministic: the run's files came back whole
        for name in ("config.json", "events.msgpack"):
            assert (out / "runs" / key / name).read_bytes() == (local_run.out / "runs" / key / name).read_bytes()
    assert len((out / "results.jsonl").read_text().splitlines()) == ROWS


def test_a_killed_dask_driver_resumes_without_redoing_or_losing_rows(
    cluster: str, local_run: LocalRun, spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    first = spawn(_sweep_args(tmp_path, cluster), name="first")
    wait_for(lambda: len(_lines(out)) >= 2 or first.proc.poll() is not None, timeout_s=120.0, what="2 rows")
    first.signal_group(signal.SIGKILL)  # the driver alone: no clean-up, its client vanishes
    first.proc.wait(timeout=10.0)
    finished = [json.loads(line)["key"] for line in _lines(out) if line.endswith("}")]
    assert 2 <= len(finished) < ROWS, "the kill should land half-way"
    stamps = {k: (out / "runs" / k / "events.msgpack").stat().st_mtime_ns for k in finished}
    assert not (out / "results.parquet").exists()

    second = spawn(_sweep_args(tmp_path, cluster), name="second")
    assert second.proc.wait(timeout=180.0) == 0, second.output()
    assert f"resuming: {len(finished)} of {ROWS} runs already done" in second.stderr.read_text()
    keys = [json.loads(line)["key"] for line in _lines(out)]
    assert len(keys) == len(set(keys)) == ROWS  # none lost, none twice
    assert keys[: len(finished)] == finished  # kept, in order, not redone
    assert stamps == {k: (out / "runs" / k / "events.msgpack").stat().st_mtime_ns for k in finished}
    assert _comparable(_table(out), out) == local_run.rows


def test_a_lost_scheduler_ends_the_sweep_in_one_line_keeping_the_finished_rows(
    spawn: Callable[..., Child], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    # A scheduler in this process (it can be closed at will, and it is quick to start), one worker process.
    lost = LocalCluster(
        n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address="127.0.0.1:0"
    )
    workers: list[Child] = []
    try:
        _start_workers(lost.scheduler_address, out_dir=tmp_path, children=workers, count=1)
        lost.wait_for_workers(1, timeout=120)
        driver = spawn(_sweep_args(tmp_path, lost.scheduler_address), name="driver")
        wait_for(lambda: len(_lines(out)) >= 2 or driver.proc.poll() is not None, timeout_s=120.0, what="2 rows")
        lost.close()
        assert driver.proc.wait(timeout=120.0) == 2, driver.output()
    finally:
        lost.close()
        _kill(workers)
    rows = [json.loads(line) for line in _lines(out)]
    assert 2 <= len(rows) < ROWS, "the scheduler should be lost half-way"
    assert all(r["status"] == "ok" for r in rows)  # the rows it did not run got no row
    assert "Traceback" not in driver.stderr.read_text()
    assert driver.stderr.read_text().splitlines()[-1] == (
        f"gather3d sweep: error: lost the Dask scheduler at {lost.scheduler_address}: {ROWS - len(rows)} row(s) "
        "not run (the finished ones are kept: run the same command again to resume)"
    )
    assert [r["key"] for r in _table(out)] == [r["key"] for r in rows]  # the tables hold what finished


def test_no_scheduler_or_no_worker_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    nobody = "tcp://" + free_loopback_endpoint().removeprefix("tcp/")  # a port nothing listens on
    assert main(_dask_argv(sweep, tmp_path / "out", nobody, "--scheduler-timeout", "2", "-q")) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(
        f"gather3d sweep: error: --scheduler-address {nobody}: no Dask scheduler answered within 2 s"
    )
    # A real scheduler on loopback (in this process, so that it is quick to start) that no worker joined.
    with LocalCluster(
        n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address="127.0.0.1:0"
    ) as lonely:
        address = lonely.scheduler_address
        assert main(_dask_argv(sweep, tmp_path / "out", address, "--scheduler-timeout", "2", "-q")) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(
        f"gather3d sweep: error: --scheduler-address {address}: the scheduler has no worker after 2 s"
    )
    assert not (tmp_path / "out").exists()


def test_without_dask_installed_the_executor_is_a_one_line_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    monkeypatch.setitem(sys.modules, "distributed", None)  # every ``import distributed`` fails, as without it
    assert main(_dask_argv(sweep, tmp_path / "out", "tcp://127.0.0.1:8786", "-q")) == 2
    assert capsys.readouterr().err.splitlines() == [
        "gather3d sweep: error: --executor dask needs Dask distributed, which is not installed "
        "(pip install 'gather3d[dask]')"
    ]
    assert not (tmp_path / "out").exists()
