"""``gather3d router``: a standalone Zenoh router for runs whose processes are started on several hosts.

The same router as ``python -m transport.router`` (see :mod:`transport.router`):
``--listen`` where clients and other routers dial it, ``--connect`` to link to
another router, ``--run-dir`` to authenticate a run's users and enforce its
access control, ``--router-index`` and ``--credentials`` when it is one of
several routers of the run. It lives on its own (no parent watch) until
SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
from typing import Any

from transport.router import add_router_args, serve


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "router",
        help="a standalone Zenoh router (for processes on several hosts)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    add_router_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return serve(args, prog="gather3d router")
