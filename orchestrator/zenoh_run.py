"""The zenoh engine's run driver: an embedded, secured router, the world, the robots, the observer, the summary.

:class:`RunDriver` is what ``gather3d run`` does for ``--engine zenoh``
(``orchestrator/run_cmd.py`` parses the options and resolves the
configuration; ``orchestrator/sim_run.py`` is the sim engine's counterpart).
It creates the run's credentials (``OUT/secrets/``, one Zenoh user per
process) and opens an embedded Zenoh router on a free loopback port that
authenticates every session and enforces the run's access control
(``transport/security.py``; ``insecure`` turns both off). Each robot gets its
own share of the run in ``OUT/robots/robot-K.json`` (no positions). It starts
``python -m world`` and one ``python -m robot_agent`` per robot, waits until
every one has declared its liveliness token, starts the run, shows progress,
and stops when the world reports the swarm gathered (and no planned crash is
pending) or at the time limit. Then it stops the world (which tells the robots
to stop) and SIGTERMs then SIGKILLs whatever is left; a signal takes the same
path. ``OUT/summary.json`` is computed from the world's event log.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from gather3d.config import CONFIG_FILE, SUMMARY_FILE, RobotSpec, RunConfig
from gather3d.errors import ConfigError, TransportError
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.keys import RunKeys
from gather3d.metrics import summarize
from orchestrator.launch import ProcessGroup
from orchestrator.observer_launch import ObserverLauncher
from orchestrator.progress import Progress, log_progress, point_text, status_line
from orchestrator.world_client import WorldClient
from transport.security import RunSecrets, router_security_settings
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec

log = logging.getLogger(__name__)

RECORDING_FILE = "recording.rrd"
ZENOH_FILE = "zenoh.json"
INSECURE_WARNING = (
    "gather3d run: WARNING: --insecure: no authentication and no access control. Any process that reaches "
    "the router can move, crash or stop robots, fake the world and stop the run."
)
STATUS_PERIOD_S = 0.1
STATUS_MISSES = 3
"""Consecutive unanswered status queries (5 s each) after which the run is given up."""
ROBOT_NICE = 19
"""Robots run at the lowest CPU priority, below the world and the router, which serve
them all: with many more robots than cores, equal shares starve the world (measured
at 100 robots on 2 cores: the world got a quarter of a core and Looks queued)."""


def fleet_settings(n_robots: int) -> dict[str, Any]:
    """Router settings so that n robot sessions (plus world, observer) connect at once."""
    return {
        "transport/unicast/accept_pending": max(100, 2 * n_robots),
        "transport/unicast/max_sessions": max(1000, 2 * n_robots + 10),
    }


@dataclass
class Outcome:
    """How the run ended, for the summary and the exit status."""

    reason: str = "stopped"
    error: str | None = None
    interrupted: bool = False
    ready_s: float | None = None
    started: bool = False
    last_status: dict[str, Any] = field(default_factory=dict)
    shutdown: dict[str, Any] = field(default_factory=dict)


class RunDriver:
    """One run of ``config`` in ``out``; :meth:`execute` returns the exit status."""

    def __init__(
        self,
        config: RunConfig,
        out: Path,
        *,
        progress: Progress,
        until_time_limit: bool = False,
        robot_stats: bool = False,
        observer: bool = True,
        viewer: bool = False,
        insecure: bool = False,
    ) -> None:
        self.config = config
        self.insecure = insecure
        self.with_observer = observer
        self.viewer = viewer
        self.observer: ObserverLauncher | None = None
        self.until_time_limit = until_time_limit
        self.robot_stats = robot_stats
        self.out = out
        self.keys = RunKeys(config.run_id)
        self.progress = progress
        self.abort = threading.Event()
        self.outcome = Outcome()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.outcome.interrupted = True
        self.abort.set()

    def execute(self) -> int:
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        try:
            n = self.config.n_robots
            endpoint = free_loopback_endpoint()
            secrets = None if self.insecure else RunSecrets.create(self.out, n_robots=n)
            settings = fleet_settings(n)
            if secrets is not None:
                settings.update(router_security_settings(secrets, self.keys, n_robots=n))
            router = open_session(router_spec([endpoint], **settings))
            try:
                # Where to attach to this run (a viewer, a debugging client, the tests).
                attach: dict[str, Any] = {"connect": endpoint, "run_id": self.config.run_id}
                if secrets is not None:
                    attach["credentials_dir"] = str(secrets.directory)
                (self.out / ZENOH_FILE).write_text(json.dumps(attach) + "\n", encoding="utf-8")
                child = SessionSpec(mode="client", connect=(endpoint,))

                def as_(user: str) -> SessionSpec:
                    return child.with_credentials(None if secrets is None else secrets.path_for(user))

                own = open_session(as_("orchestrator"))
                try:
                    client = WorldClient(own, keys=self.keys, n_robots=n)
                    self.observer = ObserverLauncher(own, keys=self.keys) if self.with_observer else None
                    group = ProcessGroup(self.out)
                    try:
                        self._drive(client, group, as_)
                    except (TransportError, ConfigError) as exc:
                        self.outcome.error = str(exc)
                    finally:
                        self._shutdown(client, group)
                        client.close()
                        if self.observer is not None:
                            self.observer.close()
                finally:
                    own.close()
            finally:
                router.close()
        except (TransportError, ConfigError) as exc:  # credentials or the router could not be set up
            self.outcome.error = str(exc)
        finally:
            wall_s = time.monotonic() - t0
            for s, h in handlers.items():
                signal.signal(s, h)
        self.progress.done()
        return self._report(wall_s)

    # -- the run ----------------------------------------------------------------------
    def _drive(self, client: WorldClient, group: ProcessGroup, as_: Callable[[str], SessionSpec]) -> None:
        config, out = self.config, self.out
        n = config.n_robots
        world_args = ["--config", str(out / CONFIG_FILE), "--out", str(out), *as_("world").to_args()]
        world = group.start("world", "world", world_args)
        if self.observer is not None:
            self.observer.start(
                group, config_path=out / CONFIG_FILE, out=out, child=as_("observer"), viewer=self.viewer
            )
        t_spawn = time.monotonic()
        if not client.wait_for(lambda: client.world_up or not world.running(), timeout_s=30.0, abort=self.abort):
            if self.abort.is_set():
                return
            raise TransportError("the world did not declare its liveliness token within 30 s (see logs/world.log)")
        if not world.running():
            raise TransportError(f"the world exited with status {world.popen.returncode} (see logs/world.log)")
        RobotSpec.save_all(config, out)  # what each robot may know: its own share, no positions
        robots = [
            group.start(f"robot-{k}", "robot_agent", [*as_(f"robot-{k}").to_args(), *self._robot_args(k)])
            for k in range(n)
        ]
        group.write_pids()
        ready_timeout_s = 20.0 + 0.3 * n  # ~0.25 s of CPU to start each interpreter, on a shared machine
        self.progress.message(f"started the world and {n} robots; waiting for them (up to {ready_timeout_s:.0f} s)")

        def ready() -> bool:
            return len(client.robots_up) + len(client.robots_lost - client.robots_up) >= n or not world.running()

        if not client.wait_for(ready, timeout_s=ready_timeout_s, abort=self.abort):
            if self.abort.is_set():
                return
            dead = [r.name for r in robots if not r.running()]
            raise TransportError(
                f"only {len(client.robots_up)} of {n} robots were ready after {ready_timeout_s:.0f} s"
                + (f" ({', '.join(dead[:5])} exited: see logs/)" if dead else "")
            )
        if self.observer is not None:
            self.observer.wait_ready(abort=self.abort)
        self.outcome.ready_s = time.monotonic() - t_spawn
        reply = client.start()
        self.outcome.started = True
        t_start = time.monotonic()
        self.progress.message(
            f"{n} robots ready in {self.outcome.ready_s:.1f} s; run {config.run_id} started (t_s {reply.get('t_s')})"
        )
        missed = 0
        while not self.abort.is_set():
            if not world.running():
                raise TransportError(f"the world exited with status {world.popen.returncode} (see logs/world.log)")
            try:
                status = client.command("status")
                missed = 0
            except TransportError as exc:
                # A world starved of CPU may answer late: give up only when it stays silent.
                missed += 1
                log.warning("status: %s", exc)
                if missed >= STATUS_MISSES:
                    raise
                continue
            self.outcome.last_status = status
            if status.get("log_failed"):
                raise TransportError(f"the world could not write its event log: {status['log_failed']}")
            elapsed_s = time.monotonic() - t_start
            self.progress.show(status_line(status, n_robots=n, elapsed_s=elapsed_s))
            gathered = bool(status.get("gathered")) and not status.get("pending_crashes")
            alive = status.get("alive")
            if isinstance(alive, list) and alive and not any(alive) and not status.get("pending_crashes"):
                self.outcome.reason = "no_live_robot"  # every robot crashed: nothing can happen any more
                self.progress.show(status_line(status, n_robots=n, elapsed_s=elapsed_s), force=True)
                return
            if gathered and not self.until_time_limit:
                self.outcome.reason = "gathered"
                self.progress.show(status_line(status, n_robots=n, elapsed_s=elapsed_s), force=True)
                return
            if elapsed_s >= config.time_limit_s:
                self.outcome.reason = "gathered" if gathered else "time_limit"
                self.progress.show(status_line(status, n_robots=n, elapsed_s=elapsed_s), force=True)
                return
            self.abort.wait(STATUS_PERIOD_S)

    def _robot_args(self, robot_id: int) -> list[str]:
        """Robot ``robot_id``'s flags: its spec file (written before the robots start) and more."""
        args = ["--spec", str(RobotSpec.path_in(self.out, robot_id)), "--nice", str(ROBOT_NICE)]
        if self.robot_stats:
            args += ["--stats-out", str(self.out / "stats" / f"robot-{robot_id}.json")]
        return args

    def _shutdown(self, client: WorldClient, group: ProcessGroup) -> None:
        """Stop the world (it logs run_end and tells the robots to stop); nothing is left running after this.

        Robots also stop by themselves when the world's token goes; any that do
        not are SIGTERMed, then SIGKILLed.
        """
        world = next((c for c in group.children if c.name == "world"), None)
        if world is not None and world.running() and client.world_up:
            try:
                client.command("stop", reason=self.outcome.reason, timeout_s=10.0)
            except TransportError as exc:
                log.warning("world stop: %s", exc)
        grace_s = 5.0 + 0.02 * self.config.n_robots
        self.outcome.shutdown = group.shutdown(grace_s=grace_s)

    # -- results ----------------------------------------------------------------------
    def _rebuild_recording(self, returncode: int) -> None:
        """The observer died (a signal) or failed (a status): its recording is missing or cut short,
        so it is rebuilt from the event log now, as ``gather3d record`` would."""
        how = f"was killed by signal {-returncode}" if returncode < 0 else f"failed (status {returncode})"
        target = self.out / RECORDING_FILE
        print(
            f"gather3d run: warning: the observer {how} (see {self.out}/logs/observer.log); "
            f"rebuilding {target} from the event log",
            file=sys.stderr,
        )
        from observer.rebuild import rebuild_recording  # rerun's import costs a second: only when needed

        try:
            stats = rebuild_recording(self.out)
        except (ConfigError, OSError, ValueError) as exc:
            print(
                f"gather3d run: warning: the observer failed (see {self.out}/logs/observer.log), so "
                f"{target} is missing or incomplete, and rebuilding it failed too ({exc}): "
                f"gather3d record {self.out} rebuilds it",
                file=sys.stderr,
            )
            return
        print(f"gather3d run: rebuilt {stats.path} from {stats.events} events", file=sys.stderr)

    def _report(self, wall_s: float) -> int:
        o = self.outcome
        events_path = self.out / EVENTS_FILE
        summary: dict[str, Any]
        try:
            # One streaming pass (bounded memory); a long log shows its progress.
            shown = log_progress(self.progress, "summarizing")
            summary = summarize(read_events(events_path, progress=shown), wall_s=wall_s)
            self.progress.done()
        except (ConfigError, ValueError) as exc:
            summary = {"gathered": False, "error": f"no usable event log: {exc}", "wall_s": wall_s}
        summary["orchestrator"] = {
            "stop_reason": o.reason,
            "interrupted": o.interrupted,
            "error": o.error,
            "ready_s": o.ready_s,
            "world_reported_gathered": bool(o.last_status.get("gathered")),
            "processes": o.shutdown,
        }
        (self.out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
        if o.error:
            print(f"gather3d run: error: {o.error}", file=sys.stderr)
        observer = self.observer.child if self.observer is not None else None
        if observer is not None and observer.popen.returncode not in (None, 0):
            self._rebuild_recording(observer.popen.returncode)
        gathered = bool(summary.get("gathered"))
        if gathered != bool(o.last_status.get("gathered")) and o.started and not o.error:
            print("gather3d run: warning: the event log and the world's status disagree on gathering", file=sys.stderr)
        if gathered:
            p = summary["gathering_point"]
            print(
                f"gathered: {summary['alive']} live robot(s) of {summary['n_robots']} at "
                f"{point_text(p, scale=summary['initial_diameter'] or 1.0)} at t {summary['gathered_t_s']:.2f} s, "
                f"{summary['epochs']} epoch(s), "
                f"{sum(summary['cycles_per_robot'])} cycles; results in {self.out}"
            )
        else:
            why = "interrupted" if o.interrupted else o.reason
            print(f"not gathered ({why}); results in {self.out}")
        if o.interrupted:
            return 130
        return 0 if gathered and not o.error else 1
