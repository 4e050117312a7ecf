"""``python -m transport.lowered INCREMENT -- PROGRAM [ARGS...]``: PROGRAM at a lower CPU priority from the start.

A robot process imports numpy and Zenoh before it can read its ``--nice``
(0.20 s of CPU here, at the priority it was started with; this launcher
0.03 s): a hundred robots starting beside a running swarm were 20 CPU seconds at nice 0, enough
to starve the swarm's own robots (at nice 19) past their lease on two cores.
This launcher imports nothing heavy: it lowers its priority and its
autogroup's (:func:`transport.priority.lower_priority`: it must lead its own
session, as every child of a run does) and replaces itself with PROGRAM
(``os.execvp``: the same process, the same pid and session), which inherits
both. Exit status 2 for bad arguments, 127 when PROGRAM cannot be run.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from transport.priority import lower_priority

USAGE = "usage: python -m transport.lowered INCREMENT -- PROGRAM [ARGS...]"


def main(argv: Sequence[str] | None = None) -> int:
    """Lower the priority by ``argv[0]`` and exec ``argv[2:]``; returns only when it cannot."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 3 or args[1] != "--":
        print(f"transport.lowered: error: {USAGE}", file=sys.stderr)
        return 2
    try:
        increment = int(args[0])
        lower_priority(increment)
    except ValueError as exc:
        print(f"transport.lowered: error: INCREMENT must be an int >= 0 ({exc})", file=sys.stderr)
        return 2
    program = args[2:]
    try:
        os.execvp(program[0], program)
    except OSError as exc:
        print(f"transport.lowered: error: cannot run {program[0]!r}: {exc}", file=sys.stderr)
        return 127


if __name__ == "__main__":
    sys.exit(main())
