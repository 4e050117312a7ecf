"""The world process of a ``gather3d run``, restarted from its event log when it dies mid-run.

:class:`WorldKeeper` starts ``python -m world`` and, once the run has
started (its log holds ``run_start``), answers :meth:`WorldKeeper.failure`
for the steering loop: a world that dies (a signal, an unexpected exit
status) is started again with ``--resume`` (it rebuilds its state from the
log and appends to it, docs/world.md), at most ``max_restarts`` times; the
robots meanwhile retry their requests. Not restarted: a world that exits 0
(it ended the run itself) or 2 (a configuration or a log it refuses: a
restart would fail the same way), or one that dies before the run started
(its log is empty: there is nothing to resume).

Each restart is recorded (:class:`Restart`): the dead world's exit status and
the time without a world as the orchestrator saw it, from noticing the death
to the new world's liveliness token. The log's own account is its
``world_restarted`` events (``down_s``: from the log's last event before the
death to the restart), which the summary counts.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

from orchestrator.launch import Child, ProcessGroup
from orchestrator.world_client import WorldClient

log = logging.getLogger(__name__)

DEFAULT_WORLD_RESTARTS = 3
"""How many times ``gather3d run`` restarts a world that died before the run fails (``--world-restarts``)."""
MAX_WORLD_RESTARTS = 100
REFUSED = 2
"""The world's exit status for a configuration or a log it refuses."""


@dataclass
class Restart:
    """One restart: the dead world's ``exit_status`` (negative: the signal), when it was noticed (seconds
    since the keeper started) and ``down_s``, until the new world's token appeared (None: it never did)."""

    exit_status: int
    noticed_s: float
    down_s: float | None = None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


class WorldKeeper:
    """Run ``python -m world world_args`` in ``group``; restart it with ``--resume`` when it dies (see module)."""

    def __init__(self, group: ProcessGroup, client: WorldClient, *, world_args: list[str], max_restarts: int) -> None:
        self._group = group
        self._client = client
        self._args = world_args
        self.max_restarts = max_restarts
        self.restarts: list[Restart] = []
        self.resumable = False
        """Set by the caller once the run has started: from then on a dead world is restarted."""
        self._t0 = time.monotonic()
        self._ups_before = 0  # the client's count of world tokens when the pending restart began
        self.child: Child = group.start("world", "world", world_args)

    @property
    def restarting(self) -> bool:
        """A restarted world is starting: its token has not appeared yet (status queries go unanswered)."""
        return bool(self.restarts) and self.restarts[-1].down_s is None

    def failure(self) -> str | None:
        """None while the world runs or is being restarted; else why the run cannot go on.

        Called by the steering loop every status period: it notices the death,
        starts the new world and, when its token appears, records the down time.
        """
        if self.child.running():
            if self.restarting and self._client.world_ups > self._ups_before:
                pending = self.restarts[-1]
                pending.down_s = time.monotonic() - self._t0 - pending.noticed_s
                log.warning("the world is back after %.2f s (restart %d)", pending.down_s, len(self.restarts))
            return None
        status = self.child.popen.returncode
        where = "logs/world.log" if not self.restarts else f"logs/world-restart-{len(self.restarts)}.log"
        if not self.resumable or status in (0, REFUSED):
            return f"the world exited with status {status} (see {where})"
        if len(self.restarts) >= self.max_restarts:
            return (
                f"the world died (status {status}, see {where}) after {len(self.restarts)} restart(s): "
                f"the limit (--world-restarts {self.max_restarts})"
            )
        self.restarts.append(Restart(exit_status=status, noticed_s=time.monotonic() - self._t0))
        self._ups_before = self._client.world_ups
        log_name = f"world-restart-{len(self.restarts)}"
        log.warning("the world died (status %s): restarting it from its log (logs/%s.log)", status, log_name)
        self.child = self._group.start("world", "world", [*self._args, "--resume"], log_name=log_name)
        self._group.write_pids()
        return None
