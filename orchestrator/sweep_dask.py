"""``gather3d sweep --executor dask``: a sweep's rows on the workers of a Dask distributed cluster.

Only this module imports Dask, and only inside its functions, which only ``--executor dask``
calls: the default local pool runs without it (``pip install 'gather3d[dask]'`` brings it in).

Each row runs on a worker through :func:`orchestrator.sweep_cmd.execute_row`, the local pool's
own run function, into a scratch directory of the worker's (its Dask local directory); the
worker returns the results row together with the bytes of the run directory's files, and the
driver checks both before it writes the files under ``OUT/runs/KEY`` and the row into
``results.jsonl``. So workers need no shared file system with the driver (they may be on other
hosts), and the driver's ``OUT`` is the only place a sweep's results end up, exactly as with
the local pool. The price is that every run's event log crosses the network once. A row the
cluster fails, or whose result is refused, is an ``error`` row (tried again by the next run); a
lost scheduler ends the sweep, the rows it had not finished left for the next run.

Zenoh rows are refused: a zenoh run is 1 + n processes on a loopback router, paced by the wall
clock, and a worker's threads would run as many side by side as it has, which no sweep file's
``zenoh_workers`` bounds; run them on the local pool.
"""

from __future__ import annotations

import logging
import math
import re
import shutil
import tempfile
from collections.abc import Iterator
from concurrent.futures import CancelledError
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from gather3d.errors import ConfigError, TransportError
from orchestrator.sweep_cmd import DASK_CONNECT_TIMEOUT_S, execute_row, row_head
from orchestrator.sweep_grid import RunParams

if TYPE_CHECKING:
    from distributed import Client

MAX_RUN_FILES = 64
"""A run directory holds a handful of files (config, event log, summary): more is not a run's."""
_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
_ROW_STATUSES = ("ok", "error")


class InvalidResult(ValueError):
    """What a worker sent back is not a row of the sweep's (nothing of it was written)."""


def run_row_remotely(p: RunParams) -> tuple[dict[str, Any], dict[str, bytes]]:
    """On a Dask worker: row ``p`` run by :func:`execute_row` into a scratch directory, and
    returned as ``(results row, {file name: bytes})`` of its run directory (the scratch removed)."""
    scratch = Path(tempfile.mkdtemp(prefix="gather3d-row-", dir=_scratch_root()))
    try:
        row = execute_row(p, scratch)
        run_dir = scratch / p.key
        entries = sorted(run_dir.iterdir())
        nested = [e.name for e in entries if not e.is_file()]
        if nested:  # the driver would lose them: say so instead
            raise RuntimeError(f"run directory {run_dir} holds more than files: {', '.join(nested)}")
        return row, {e.name: e.read_bytes() for e in entries}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _scratch_root() -> str | None:
    """The worker's Dask local directory (None outside a worker: the system's temporary directory)."""
    try:
        from distributed import get_worker

        return str(get_worker().local_directory)
    except (ImportError, ValueError):
        return None


def accept_result(p: RunParams, result: object, *, runs_dir: Path) -> dict[str, Any]:
    """Row ``p``'s results row from what a worker returned, its files written to ``runs_dir/KEY``.

    The row then reads as the local pool's would (``run_dir`` and ``command`` name the driver's
    directory). Raises :class:`InvalidResult`, having written nothing, when ``result`` is not a
    row of ``p`` (another key or parameters, fields a results table cannot hold, a status other
    than ok/error) with files of a run directory (plain names, bytes, at most
    :data:`MAX_RUN_FILES`).
    """
    if not (isinstance(result, tuple) and len(result) == 2):
        raise InvalidResult(f"not a (row, files) pair but {type(result).__name__}")
    row, files = result
    if not isinstance(row, dict):
        raise InvalidResult(f"the row is a {type(row).__name__}, not a table")
    for name, value in row.items():
        if not isinstance(name, str):
            raise InvalidResult(f"a field named {name!r}, not by a string")
        if not (
            value is None or isinstance(value, bool | int | str) or (isinstance(value, float) and math.isfinite(value))
        ):
            raise InvalidResult(f"field {name!r} holds {type(value).__name__} {value!r}, not a finite scalar")
    for name, value in p.to_dict().items():
        if row.get(name) != value:
            raise InvalidResult(f"field {name!r} is {row.get(name)!r}, not the row's {value!r}")
    if row.get("status") not in _ROW_STATUSES:
        raise InvalidResult(f"status {row.get('status')!r} is not one of {', '.join(_ROW_STATUSES)}")
    if not isinstance(files, dict) or len(files) > MAX_RUN_FILES:
        raise InvalidResult(f"the run's files are not a table of at most {MAX_RUN_FILES} files")
    for name, data in files.items():
        if not (isinstance(name, str) and _FILE_NAME.fullmatch(name)):
            raise InvalidResult(f"file name {name!r} is not a plain file name")
        if not isinstance(data, bytes):
            raise InvalidResult(f"file {name} holds {type(data).__name__}, not bytes")
    run_dir = runs_dir / p.key
    if run_dir.exists():
        shutil.rmtree(run_dir)  # left by a driver killed while writing this run's files
    run_dir.mkdir(parents=True)
    for name, data in files.items():
        (run_dir / name).write_bytes(data)
    return {**row, **row_head(p, run_dir)}


def failed_row(p: RunParams, *, runs_dir: Path, why: str) -> dict[str, Any]:
    """An ``error`` row for ``p`` (tried again by the next run of the sweep), for a row the cluster did not run."""
    return {**row_head(p, runs_dir / p.key), "status": "error", "error": why}


def refuse_zenoh(runs: list[RunParams]) -> None:
    """Raises :class:`ConfigError` when ``runs`` hold a zenoh row (see the module's docstring for why)."""
    zenoh = sum(1 for p in runs if p.engine != "sim")
    if zenoh:
        raise ConfigError(
            f"--executor dask runs sim rows only, and the grid has {zenoh} zenoh row(s): "
            'run those with the local pool (a sweep file with engine = ["zenoh"], no --executor)'
        )


def _one_line(record: logging.LogRecord) -> bool:
    """A log filter: a record's traceback folded into one line (its exception's type and first line)."""
    if record.exc_info and record.exc_info[1] is not None:
        exc = record.exc_info[1]
        first = (str(exc).splitlines() or [""])[0]
        record.msg = f"{record.getMessage() or 'error'}: {type(exc).__name__}: {first}".replace("%", "%%")
        record.args = ()
        record.exc_info = None
        record.exc_text = None
    return True


class DaskRows:
    """A driver's connection to a Dask scheduler that runs a sweep's rows (:meth:`rows`)."""

    def __init__(self, client: Client, *, address: str) -> None:
        self._client = client
        self.address = address

    @classmethod
    def connect(cls, address: str, *, timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> DaskRows:
        """Connected to the scheduler at ``address`` with at least one worker.

        Raises :class:`ConfigError` (one line for the user) when Dask is not installed, or the
        scheduler does not answer, or has no worker, within ``timeout_s``.
        """
        try:
            from distributed import Client
            from distributed.comm.addressing import resolve_address
        except ImportError:
            raise ConfigError(
                "--executor dask needs Dask distributed, which is not installed (pip install 'gather3d[dask]')"
            ) from None
        try:
            # Checked first: a Client given a malformed address fails later, and noisily, on garbage collection.
            resolve_address(address)
        except (ValueError, OSError) as exc:
            raise ConfigError(f"--scheduler-address {address}: not a reachable Dask address ({exc})") from None
        try:
            client = Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as exc:  # OSError or TimeoutError, as distributed's version has it
            raise ConfigError(
                f"--scheduler-address {address}: no Dask scheduler answered within {timeout_s:g} s "
                f"({type(exc).__name__}: {exc})"
            ) from None
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except Exception as exc:  # TimeoutError; or the scheduler went away meanwhile
            client.close()
            raise ConfigError(
                f"--scheduler-address {address}: the scheduler has no worker after {timeout_s:g} s "
                f"({type(exc).__name__})"
            ) from None
        # The client logs a full traceback for each failed attempt to reach a lost scheduler; the
        # sweep says what happened in one line of its own (see rows), so one line each is enough.
        logging.getLogger("distributed.client").addFilter(_one_line)
        return cls(client, address=address)

    def __enter__(self) -> DaskRows:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._client.close()

    def rows(self, todo: list[RunParams], runs_dir: Path) -> Iterator[dict[str, Any]]:
        """Rows of ``todo`` as the cluster finishes them, their files under ``runs_dir``; a row the
        cluster failed to run, or whose result is refused, comes back as an ``error`` row.

        Raises :class:`TransportError` at the end when the scheduler was lost: the rows it had not
        finished get no row at all (they never ran), so running the sweep again resumes them.
        """
        from distributed import as_completed

        refuse_zenoh(todo)
        # pure=False: a row rerun after a driver was killed must not meet the dead driver's task.
        futures = {self._client.submit(run_row_remotely, p, pure=False): p for p in todo}
        not_run = 0
        try:
            for fut in as_completed(list(futures), loop=self._client.loop):
                p = futures[fut]
                try:
                    result = fut.result()
                except CancelledError:  # the scheduler went away: the row never ran, so it gets no row
                    not_run += 1
                    continue
                except Exception as exc:  # the worker died (more often than Dask retries), ...
                    why = (str(exc).splitlines() or [""])[0]
                    yield failed_row(
                        p, runs_dir=runs_dir, why=f"the Dask cluster failed it: {type(exc).__name__}: {why}"
                    )
                    continue
                finally:
                    fut.release()  # the run's files leave the cluster's memory
                try:
                    row = accept_result(p, result, runs_dir=runs_dir)
                except InvalidResult as exc:
                    row = failed_row(p, runs_dir=runs_dir, why=f"refused the worker's result: {exc}")
                yield row
        finally:
            self._client.cancel(list(futures))
        if not_run:
            raise TransportError(
                f"lost the Dask scheduler at {self.address}: {not_run} row(s) not run "
                "(the finished ones are kept: run the same command again to resume)"
            )
