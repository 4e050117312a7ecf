"""``python -m transport.router``: a standalone Zenoh router for multi-machine runs.

No ``zenohd`` binary comes with the Python package, but a router-mode Python
session routes clients, peers and other routers. Run one per machine (see
``deploy/``), point processes at it with ``--connect``, and link routers to
each other with ``--connect`` too. ``--run-dir RUN_DIR`` serves one run
securely: the users of ``RUN_DIR/secrets/`` (``gather3d credentials``) must
log in, and the run's access control (``transport/security.py``, default
deny) decides who may say what; ``--router-index I`` gives it the run's I-th
router id (``RUN_DIR/secrets/router-ids.txt``), by which the other routers of
the run recognise it, and ``--credentials`` (the run's ``router`` user) logs
it in to the routers it links to. Prints ``READY <endpoints> zid=<id>`` on
stdout once listening; SIGINT or SIGTERM closes the session and exits 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from gather3d.config import RunConfig
from gather3d.errors import ConfigError, Gather3dError
from gather3d.keys import RunKeys
from transport.security import SECRETS_DIR, RunSecrets, router_security_settings
from transport.session import SessionSpec, open_session


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m transport.router", description=__doc__.split("\n\n")[0])
    add_router_args(p)
    return p


def add_router_args(p: argparse.ArgumentParser) -> None:
    """The router's flags (also ``gather3d router``'s)."""
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to link to")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help="JSON5 router config")
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="authenticate the users of RUN_DIR/secrets and enforce the run's access control (RUN_DIR/config.json)",
    )
    p.add_argument(
        "--no-shm",
        action="store_true",
        help="disable shared memory (needed past ~350 local sessions)",
    )
    p.add_argument(
        "--router-index",
        type=int,
        default=None,
        metavar="I",
        help="with --run-dir: take the run's I-th router id (0..7), so the run's other routers trust the link",
    )
    p.add_argument(
        "--credentials",
        type=Path,
        default=None,
        metavar="FILE",
        help="this router's login on the routers it links to (the run's router.json)",
    )


def run_security(run_dir: Path, *, router_index: int | None = None, config: RunConfig | None = None) -> dict[str, Any]:
    """The router settings that authenticate the run in ``run_dir`` and enforce its access control
    (and, with ``router_index``, give the router that one of the run's router ids). ``config``: the
    run's configuration when the caller has it (else ``run_dir/config.json``)."""
    if config is None:
        config = RunConfig.load(run_dir / "config.json")
    secrets = RunSecrets(directory=run_dir / SECRETS_DIR, n_robots=config.n_robots)
    if not secrets.dictionary_file.exists():
        raise ConfigError(f"{run_dir}: no {secrets.dictionary_file} (gather3d credentials first)")
    settings = router_security_settings(secrets, RunKeys(config.run_id), n_robots=config.n_robots)
    if router_index is not None:
        ids = secrets.router_ids()
        if not 0 <= router_index < len(ids):
            raise ConfigError(f"--router-index {router_index}: the run has router ids 0..{len(ids) - 1}")
        settings["id"] = ids[router_index]
    return settings


def main(argv: Sequence[str] | None = None) -> int:
    return serve(build_parser().parse_args(argv), prog="transport.router")


def serve(args: argparse.Namespace, *, prog: str) -> int:
    """Run the router of ``args`` (see :func:`add_router_args`) until SIGINT or SIGTERM."""
    if not args.listen and args.zenoh_config is None:
        print(f"{prog}: error: give --listen ENDPOINT or --zenoh-config FILE", file=sys.stderr)
        return 2
    if args.router_index is not None and args.run_dir is None:
        print(f"{prog}: error: --router-index needs --run-dir", file=sys.stderr)
        return 2
    extra: dict[str, Any] = {"transport/shared_memory/enabled": False} if args.no_shm else {}
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        if args.run_dir is not None:
            extra.update(run_security(args.run_dir, router_index=args.router_index))
        spec = SessionSpec(
            mode="router",
            listen=tuple(args.listen),
            connect=tuple(args.connect),
            config_file=args.zenoh_config,
            credentials=args.credentials,
            extra=extra,
        )
        session = open_session(spec)
    except Gather3dError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    try:
        where = " ".join(args.listen) or f"(from {args.zenoh_config})"
        print(f"READY {where} zid={session.info.zid()}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
