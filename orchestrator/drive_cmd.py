"""``gather3d drive``: steer a run whose world, robots and observer were started elsewhere.

Asks the world for the run's configuration (``--run-id``), waits for every
robot (``--ready-timeout``, with a progress line; ``--wait-observer`` also
for the observer), starts the run, shows its progress, and stops it when the
world reports the swarm gathered, at the time limit (the run's, or
``--time-limit``) or on Ctrl-C / SIGTERM. Then it reads the world's event log
over Zenoh and writes the results directory: ``config.json``,
``events.msgpack`` and ``summary.json`` (the same summary as ``gather3d run``'s).
``--credentials``: the run's ``orchestrator`` user.

Exit status: 0 gathered, 1 not gathered (time limit, the world failed),
2 bad options or no world, 130 interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from gather3d.config import CONFIG_FILE
from gather3d.errors import ConfigError, TransportError
from gather3d.eventlog import EVENTS_FILE
from orchestrator.observer_launch import ObserverLauncher
from orchestrator.progress import Progress
from orchestrator.robots_cmd import run_keys
from orchestrator.run_cmd import prepare_out
from orchestrator.steering import Outcome, report, stop_world, wait_for_robots, watch, write_summary
from orchestrator.world_client import WorldClient, fetch_config, fetch_log
from transport.session import add_session_args, open_session, spec_from_args

LOG_TIMEOUT_S = 60.0
STATUS_MISSES = 6
"""Unanswered status queries (5 s each) before drive gives up on the world: across a network the world
can stay silent for a while without being gone (measured: ~10 s while Zenoh's routers give up on the
links of a host cut off mid-run, docs/performance.md)."""


DEFAULT_WORLD_GONE_S = 60.0
"""How long drive waits for a world whose token vanished to come back (restarted by hand from its log)."""


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "drive",
        help="steer a run whose processes were started elsewhere; write its results",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog="exit status: 0 gathered, 1 not gathered, 2 bad options or no world, 130 interrupted",
    )
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the results directory")
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=120.0,
        metavar="SECONDS",
        help="how long to wait for the world and then for every robot (default: %(default)s)",
    )
    p.add_argument("--time-limit", type=float, default=None, help="seconds before giving up (default: the run's)")
    p.add_argument("--wait-observer", action="store_true", help="start only once the observer is up")
    p.add_argument(
        "--until",
        choices=("gathered", "time-limit"),
        default="gathered",
        help="stop when gathered (default), or keep the swarm cycling until the time limit",
    )
    p.add_argument(
        "--world-gone-s",
        type=float,
        default=DEFAULT_WORLD_GONE_S,
        metavar="SECONDS",
        help="how long the world's token may be gone (a world restarted by hand: gather3d world --resume) "
        "before the run fails (default: %(default)s)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines (the outcome line is still printed)")
    add_session_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    keys = run_keys(args.run_id)
    if args.time_limit is not None and not args.time_limit > 0.0:
        raise ConfigError(f"--time-limit must be > 0, got {args.time_limit}")
    if not args.world_gone_s >= 0.0:
        raise ConfigError(f"--world-gone-s must be >= 0, got {args.world_gone_s}")
    out: Path = args.out
    prepare_out(out)
    progress = Progress(sys.stderr, enabled=not args.quiet)
    outcome = Outcome()
    abort = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        outcome.interrupted = True
        abort.set()

    handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    session = open_session(spec_from_args(args))
    try:
        try:
            progress.message(f"waiting for the world of run {keys.run_id} (up to {args.ready_timeout:.0f} s)")
            config = fetch_config(session, keys, timeout_s=args.ready_timeout, abort=abort)
        except TransportError as exc:
            if outcome.interrupted:
                return 130
            print(f"gather3d drive: error: {exc}", file=sys.stderr)
            return 2
        config.save(out / CONFIG_FILE)
        n = config.n_robots
        client = WorldClient(session, keys=keys, n_robots=n)
        observer = ObserverLauncher(session, keys=keys) if args.wait_observer else None
        time_limit_s = args.time_limit or config.time_limit_s
        try:
            _steer(client, outcome, observer, args=args, n_robots=n, time_limit_s=time_limit_s, abort=abort,
                   progress=progress)  # fmt: skip
        finally:
            if observer is not None:
                observer.close()
            client.close()
        # A world that failed may never serve its log: do not wait on it as long.
        log_timeout_s = LOG_TIMEOUT_S if outcome.error is None else 10.0
        try:
            (out / EVENTS_FILE).write_bytes(fetch_log(session, keys, timeout_s=log_timeout_s))
        except TransportError as exc:
            outcome.error = outcome.error or f"event log: {exc}"
    finally:
        session.close()
        for s, h in handlers.items():
            signal.signal(s, h)
    progress.done()
    summary = write_summary(out, outcome, wall_s=time.monotonic() - t0)
    return report(out, outcome, summary, prog="gather3d drive")


def _steer(
    client: WorldClient,
    outcome: Outcome,
    observer: ObserverLauncher | None,
    *,
    args: argparse.Namespace,
    n_robots: int,
    time_limit_s: float,
    abort: threading.Event,
    progress: Progress,
) -> None:
    """Wait, start, watch and stop the run; failures end in ``outcome.error``."""

    gone_since: list[float] = []  # when the world's token was first seen gone (empty while it is up)

    def world_failure() -> str | None:
        if client.world_up:
            gone_since.clear()
            return None
        if not gone_since:
            gone_since.append(time.monotonic())
        if time.monotonic() - gone_since[0] < args.world_gone_s:
            return None  # a world may be restarted from its log meanwhile (gather3d world --resume)
        return (
            f"the world's liveliness token has been gone for {args.world_gone_s:.0f} s "
            "(the world stopped or is cut off)"
        )

    t_wait = time.monotonic()
    try:
        if not client.wait_for(lambda: client.world_up, timeout_s=args.ready_timeout, abort=abort):
            if not abort.is_set():
                outcome.error = f"the world's liveliness token did not appear within {args.ready_timeout:.0f} s"
            return
        ready = wait_for_robots(client, n_robots=n_robots, timeout_s=args.ready_timeout, abort=abort,
                                progress=progress, world_failure=world_failure)  # fmt: skip
        if not ready:
            return
        if observer is not None:
            observer.wait_ready(abort=abort)
        outcome.ready_s = time.monotonic() - t_wait
        watch(client, outcome, n_robots=n_robots, time_limit_s=time_limit_s,
              until_time_limit=args.until == "time-limit", abort=abort, progress=progress,
              world_failure=world_failure, status_misses=STATUS_MISSES,
              world_restarting=lambda: not client.world_up)  # fmt: skip
    except TransportError as exc:
        outcome.error = str(exc)
    finally:
        if client.world_up:
            stop_world(client, outcome)
