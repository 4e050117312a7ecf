"""``python -m transport.router``: a standalone Zenoh router for multi-machine runs.

No ``zenohd`` binary comes with the Python package, but a router-mode Python
session routes clients, peers and other routers. Run one per machine (see
``deploy/``), point processes at it with ``--connect``, and link routers to
each other with ``--connect`` too. Prints ``READY <endpoints> zid=<id>`` on stdout once
listening; SIGINT or SIGTERM closes the session and exits 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from gather3d.errors import Gather3dError
from transport.session import SessionSpec, open_session


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m transport.router", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to link to")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help="JSON5 router config")
    p.add_argument(
        "--no-shm",
        action="store_true",
        help="disable shared memory (needed past ~350 local sessions)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.listen and args.zenoh_config is None:
        print("transport.router: error: give --listen ENDPOINT or --zenoh-config FILE", file=sys.stderr)
        return 2
    extra = {"transport/shared_memory/enabled": False} if args.no_shm else {}
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        spec = SessionSpec(
            mode="router",
            listen=tuple(args.listen),
            connect=tuple(args.connect),
            config_file=args.zenoh_config,
            extra=extra,
        )
        session = open_session(spec)
    except Gather3dError as exc:
        print(f"transport.router: error: {exc}", file=sys.stderr)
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
