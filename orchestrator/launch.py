"""Starting and stopping the processes of a run, leaving none behind.

Every child is started with ``subprocess.Popen(..., start_new_session=True)``
(its own process group: a Ctrl-C in the terminal reaches only the
orchestrator, which then stops the children in order) with its output in
``RUN_DIR/logs/<name>.log``. Never fork: the orchestrator holds an open Zenoh
session, and a forked child of such a process hangs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

PROCESSES_FILE = "processes.json"


@dataclass
class Child:
    name: str
    popen: subprocess.Popen[bytes]

    @property
    def pid(self) -> int:
        return self.popen.pid

    def running(self) -> bool:
        return self.popen.poll() is None


class ProcessGroup:
    """The children of one run; :meth:`shutdown` ends every one of them."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.log_dir = run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []

    def start(
        self, name: str, module: str, args: Sequence[str], *, log_name: str | None = None, nice: int = 0
    ) -> Child:
        """Run ``python -m module args`` as child ``name``, output to ``logs/<log_name or name>.log``
        (a process started again under its name, a restarted world, keeps the first one's log).

        ``nice`` > 0: at that CPU priority from its first instruction, its autogroup too
        (:mod:`transport.lowered`), not only once it has imported what it needs."""
        cmd = [sys.executable, "-m", module, *args]
        if nice > 0:
            cmd = [sys.executable, "-m", "transport.lowered", str(nice), "--", *cmd]
        with (self.log_dir / f"{log_name or name}.log").open("wb") as out:
            popen = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )
        child = Child(name, popen)
        self.children.append(child)
        return child

    def write_pids(self) -> None:
        """``processes.json``: name -> pid of every child (for people and tests checking on them)."""
        data = {c.name: c.pid for c in self.children}
        (self.run_dir / PROCESSES_FILE).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")

    def running(self) -> list[Child]:
        return [c for c in self.children if c.running()]

    def wait(self, timeout_s: float, children: Sequence[Child] | None = None) -> list[Child]:
        """Wait up to ``timeout_s`` for ``children`` (default all) to exit; returns those still running."""
        pending = list(self.children if children is None else children)
        deadline = time.monotonic() + timeout_s
        while True:
            pending = [c for c in pending if c.running()]
            if not pending or time.monotonic() >= deadline:
                return pending
            time.sleep(0.02)

    def signal(self, children: Sequence[Child], signum: int) -> None:
        for c in children:
            if c.running():
                # The child's whole group (it leads its own session); signalled only
                # while the child is unreaped, so the group id cannot be reused.
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(c.pid, signum)

    def shutdown(self, *, grace_s: float, kill_after_s: float = 2.0) -> dict[str, Any]:
        """End every child: wait ``grace_s`` (they were asked to stop), then SIGTERM, then SIGKILL.

        Returns how many exited by themselves, on SIGTERM and on SIGKILL, and
        the names of those that had to be signalled (``signalled``).
        """
        left = self.wait(grace_s)
        counts: dict[str, Any] = {"exited": len(self.children) - len(left), "terminated": 0, "killed": 0}
        counts["signalled"] = [c.name for c in left]
        if left:
            log.info("%d process(es) still running after %.1f s: SIGTERM", len(left), grace_s)
            self.signal(left, signal.SIGTERM)
            still = self.wait(kill_after_s, left)
            counts["terminated"] = len(left) - len(still)
            if still:
                log.warning("SIGKILL to %s", ", ".join(c.name for c in still))
                self.signal(still, signal.SIGKILL)
                self.wait(kill_after_s, still)
                counts["killed"] = len(still)
        for c in self.children:
            if c.running():
                c.popen.kill()
            c.popen.wait()
        return counts
