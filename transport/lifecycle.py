"""How every gather3d child process learns it must stop.

:func:`stop_event` returns an event that is set by SIGINT, SIGTERM, or the
death of the process's parent (the orchestrator): children run in their own
session (``start_new_session=True``), so a ``kill -9`` of ``gather3d run``
reaches none of them, and without this watch they would run on forever with
no one left to stop them. A parent's death shows as a change of
``os.getppid()`` (the orphan is re-parented to init or a subreaper).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from types import FrameType

log = logging.getLogger(__name__)

PARENT_POLL_S = 0.5
"""How often the parent is checked: an orphan stops within about this long."""


LIFETIMES = ("parent", "own")


def add_lifetime_arg(parser: argparse.ArgumentParser) -> None:
    """``--lifetime parent|own``: stop when the parent dies (a child of ``gather3d run``, the default),
    or live on its own (started by hand, from a login shell, in a container)."""
    parser.add_argument(
        "--lifetime",
        choices=LIFETIMES,
        default="parent",
        help="parent: stop when the parent process dies (default, for gather3d run's children); own: independent of it",
    )


class StopEvent(threading.Event):
    """Set when the process must stop; :attr:`parent_gone` says it was because its parent died."""

    def __init__(self) -> None:
        super().__init__()
        self.parent_gone = False


def stop_event(*, watch_parent: bool = True) -> StopEvent:
    """An event set on SIGINT, SIGTERM or (when ``watch_parent``) the parent's death (then with
    :attr:`StopEvent.parent_gone`: a world tells its run's end from a stop that way).

    Call it from the main thread (signal handlers can only be installed there).
    """
    stop = StopEvent()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if watch_parent:
        parent_pid = os.getppid()

        def watch() -> None:
            while not stop.wait(PARENT_POLL_S):
                if os.getppid() != parent_pid:
                    log.warning("parent process %d is gone: stopping", parent_pid)
                    stop.parent_gone = True
                    stop.set()

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return stop
