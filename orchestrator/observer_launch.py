"""Starting the observer for ``gather3d run`` and waiting until it is ready.

The observer is ready once it declares ``keys.observer_alive`` (it does so
after its subscriptions and its recording are open), so the orchestrator
sends ``start`` only when nothing the world logs can be missed. The observer
is a helper, not part of the run: if it does not come up in time the run goes
on without it (``gather3d record RUN_DIR`` rebuilds the recording from the
event log) and a warning says so.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path

import zenoh

from gather3d.keys import RunKeys
from observer.web_viewer import WebAddress, web_viewer_argv
from orchestrator.launch import Child, ProcessGroup
from transport.session import SessionSpec

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 30.0
OBSERVER_NICE = 10
"""Below the world and the router (which serve everyone), above the robots (nice 19):
it is one process against up to hundreds of robots, and at their priority it would
get a robot's share of the CPU and drop most frames. Its load is bounded by the
event rate, and it never blocks anyone: a slow observer drops frames."""


class ObserverLauncher:
    """Watches the observer's token on ``session`` (the orchestrator's) from construction on."""

    def __init__(self, session: zenoh.Session, *, keys: RunKeys) -> None:
        self._up = threading.Event()
        self._sub = session.liveliness().declare_subscriber(keys.observer_alive, self._on_token, history=True)
        self.child: Child | None = None

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._up.set()

    def start(
        self,
        group: ProcessGroup,
        *,
        config_path: Path,
        out: Path,
        child: SessionSpec,
        viewer: bool,
        web: WebAddress | None = None,
    ) -> Child:
        """Start ``python -m observer`` as the group's child ``observer`` (serving the web viewer at ``web``)."""
        args = ["--config", str(config_path), "--out", str(out), "--nice", str(OBSERVER_NICE), *child.to_args()]
        if viewer:
            args.append("--viewer")
        if web is not None:
            args += web_viewer_argv(web)
        self.child = group.start("observer", "observer", args)
        return self.child

    def wait_ready(self, *, timeout_s: float = READY_TIMEOUT_S, abort: threading.Event) -> bool:
        """True once the observer's token is up; False (with a warning) if it exited or
        did not come up within ``timeout_s``, or when ``abort`` is set."""
        deadline = time.monotonic() + timeout_s
        while not self._up.wait(0.05):
            if abort.is_set():
                return False
            if self.child is not None and not self.child.running():
                log.warning("the observer exited (see logs/observer.log); running without a recording")
                return False
            if time.monotonic() >= deadline:
                log.warning("the observer was not ready within %.0f s; running without it", timeout_s)
                return False
        return True

    def close(self) -> None:
        self._sub.undeclare()


def add_wait_world_arg(p: argparse.ArgumentParser) -> None:
    """``--wait-world SECONDS``: how long a per-host command waits for the world to answer."""
    p.add_argument(
        "--wait-world",
        type=float,
        default=READY_TIMEOUT_S,
        metavar="SECONDS",
        help="how long to wait for the world to answer (default: %(default)s)",
    )
