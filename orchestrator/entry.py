"""The ``gather3d`` command's entry point: quiet on a Ctrl-C even while it is still importing.

Importing the commands (numpy, zenoh, the rule) takes about a second; a Ctrl-C in that second
used to print a traceback from the import machinery. From this module's import until
:func:`orchestrator.cli.main` is running, SIGINT ends the process at once with status 130 and one
line; from then on the commands handle it themselves (they stop what they started and say what
was kept).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Sequence
from types import FrameType


def _interrupted_while_starting(signum: int, frame: FrameType | None) -> None:
    print("gather3d: interrupted", file=sys.stderr)
    raise SystemExit(130)


# Set on import, the one thing this module does: its importer's next step is main(), and a Ctrl-C
# arriving in between must already be handled.
_PREVIOUS = signal.signal(signal.SIGINT, _interrupted_while_starting)


def main(argv: Sequence[str] | None = None) -> int:
    from orchestrator.cli import main as cli_main  # the heavy imports

    signal.signal(signal.SIGINT, _PREVIOUS)
    return cli_main(argv)
