"""``gather3d events RUN_DIR``: print a run's event log as JSON Lines, one event per line.

The log itself is binary (``events.msgpack``, see :mod:`gather3d.eventlog`);
this is its form for people and tools (``jq``, ``grep``). Older logs
(``events.jsonl``) print the same way. Filters keep the events of some kinds
or of one robot; the output streams, so a log of any length prints in
constant memory, and a closed pipe (``| head``) ends it quietly.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError
from gather3d.eventlog import events_path, read_events, to_json_line
from gather3d.events import EVENT_KINDS


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "events",
        help="print a run's event log as JSON Lines",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run", type=Path, metavar="RUN_DIR", help="a run directory, or an event log file")
    p.add_argument(
        "--kind",
        action="append",
        default=None,
        metavar="KIND",
        help=f"only events of this kind (repeatable; one of {', '.join(sorted(EVENT_KINDS))})",
    )
    p.add_argument("--robot", type=int, default=None, metavar="K", help="only events about robot K")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="stop after N events")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    kinds = set(args.kind) if args.kind else None
    if kinds is not None and not kinds <= EVENT_KINDS:
        unknown = ", ".join(sorted(kinds - EVENT_KINDS))
        raise ConfigError(f"--kind {unknown}: not an event kind (known: {', '.join(sorted(EVENT_KINDS))})")
    if args.limit is not None and args.limit < 0:
        raise ConfigError(f"--limit must be >= 0, got {args.limit}")
    path = events_path(args.run) if args.run.is_dir() else args.run
    out = sys.stdout.buffer
    printed = 0
    try:
        for event in read_events(path):
            if args.limit is not None and printed >= args.limit:
                break
            if kinds is not None and event["kind"] not in kinds:
                continue
            if args.robot is not None and event.get("robot_id") != args.robot:
                continue
            out.write(to_json_line(event))
            printed += 1
        out.flush()
    except BrokenPipeError:
        # The reader went away (| head): not an error. Stdout is pointed at devnull so that
        # the interpreter's final flush does not complain a second time.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0
