"""The ``gather3d`` command line: one sub-command per module of this package.

Each command module exposes ``add_parser(subparsers)`` (which registers its
arguments and sets ``func``) and a function ``func(args) -> int``. Bad
arguments and the errors gather3d raises on purpose print one line on stderr
and exit with status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from typing import NoReturn

from gather3d import __version__
from gather3d.errors import Gather3dError
from orchestrator import (
    certs_cmd,
    claims_cmd,
    credentials_cmd,
    decide_cmd,
    drive_cmd,
    events_cmd,
    observer_cmd,
    record_cmd,
    replay_cmd,
    report_cmd,
    robots_cmd,
    router_cmd,
    run_cmd,
    script_cmd,
    sweep_cmd,
    sweep_report_cmd,
    view_cmd,
    world_cmd,
)

COMMANDS = [
    decide_cmd,
    run_cmd,
    events_cmd,
    record_cmd,
    view_cmd,
    report_cmd,
    replay_cmd,
    script_cmd,
    sweep_cmd,
    sweep_report_cmd,
    claims_cmd,
    certs_cmd,
    credentials_cmd,
    router_cmd,
    world_cmd,
    robots_cmd,
    observer_cmd,
    drive_cmd,
]


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (status 2), not the usage block and a line."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="gather3d",
        description="Emulate oblivious asynchronous robots gathering in 3D (Bhagat, Gan Chaudhuri, Mukhopadhyaya).",
    )
    parser.add_argument("--version", action="version", version=f"gather3d {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (repeat for debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(args.func(args))
    except Gather3dError as exc:
        print(f"gather3d {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine refused a write or a read (a read-only or full disk): one line
        where = f": {exc.filename}" if exc.filename else ""
        print(f"gather3d {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"gather3d {args.command}: interrupted", file=sys.stderr)
        return 130
