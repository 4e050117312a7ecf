"""The zenoh engine's run driver: an embedded, secured router, the world, the robots, the observer, the summary.

:class:`RunDriver` is what ``gather3d run`` does for ``--engine zenoh``
(``orchestrator/run_cmd.py`` parses the options and resolves the
configuration; ``orchestrator/sim_run.py`` is the sim engine's counterpart).
It creates the run's credentials (``OUT/secrets/``, one Zenoh user per
process) and opens an embedded Zenoh router on a free loopback port that
authenticates every session and enforces the run's access control
(``transport/security.py``; ``insecure`` turns both off). The world's own
session is a second router of the run, linked to that one and listening on
another loopback port: the robots connect to it, that router's port second
(a robot whose world died reconnects there and reaches the restarted world
through it), so that a Look or a Move crosses only the robot's process and the
world's (``world --robots-listen``). Each robot gets its
own share of the run in ``OUT/robots/robot-K.json`` (no positions). It starts
``python -m world`` and one ``python -m robot_agent`` per robot, waits until
every one has declared its liveliness token, starts the run, shows progress,
and stops when the world reports the swarm gathered (and no planned crash is
pending) or at the time limit. Then it stops the world (which tells the robots
to stop) and SIGTERMs then SIGKILLs whatever is left; a signal takes the same
path. ``OUT/summary.json`` is computed from the world's event log. Its session
holds the liveliness token ``keys.orchestrator_alive``: if this process is
killed (``kill -9``, the embedded router with it) the world sees the token, or
its parent, go and ends the run itself (``run_end.reason``
``orchestrator_lost``, the robots leaving then no crashes); ``gather3d report
OUT`` then rebuilds the summary from the log.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from gather3d.chaos import parse_chaos
from gather3d.config import CONFIG_FILE, OBSERVER_STATS_FILE, RECORDING_FILE, RobotSpec, RunConfig
from gather3d.errors import ConfigError, TransportError
from gather3d.geometry import diameter
from gather3d.keys import RunKeys
from observer.web_viewer import WebAddress
from orchestrator.chaos import ChaosMonkey, verify
from orchestrator.launch import Child, ProcessGroup
from orchestrator.observer_launch import ObserverLauncher
from orchestrator.progress import Progress
from orchestrator.steering import Outcome, report, stop_world, wait_for_robots, watch, write_summary
from orchestrator.world_client import WorldClient
from orchestrator.world_keeper import DEFAULT_WORLD_RESTARTS, WorldKeeper
from transport.security import ROUTER, SECRETS_DIR, RunSecrets, router_security_settings
from transport.session import SessionSpec, fleet_settings, free_loopback_endpoint, open_session, router_spec

log = logging.getLogger(__name__)

ZENOH_FILE = "zenoh.json"
INSECURE_WARNING = (
    "gather3d run: WARNING: --insecure: no authentication and no access control. Any process that reaches "
    "the router can move, crash or stop robots, fake the world and stop the run."
)
ROBOT_NICE = 19
"""Robots run at the lowest CPU priority, below the world and the router, which serve
them all: with many more robots than cores, equal shares starve the world (measured
at 100 robots on 2 cores: the world got a quarter of a core and Looks queued). Each
robot leads its own session, so it lowers its autogroup's priority too
(:func:`transport.priority.lower_priority`): until it did, its nice value changed
nothing, and at 100 robots Looks queued in front of the world while it waited for a core."""


STARTUP_GRACE_S = 1.0
"""How long children may take to leave by themselves when the run ends before it started."""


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
        web: WebAddress | None = None,
        insecure: bool = False,
        router: SessionSpec | None = None,
        world_restarts: int = DEFAULT_WORLD_RESTARTS,
    ) -> None:
        """``router`` None: an embedded router (and new credentials in ``out/secrets``); else the
        processes connect as ``router`` says, to a router serving this run (its credentials already
        in ``out/secrets``, from ``gather3d credentials``, unless ``insecure``). A world that dies
        once the run has started is restarted from its log up to ``world_restarts`` times."""
        self.config = config
        self.router = router
        self.insecure = insecure
        self.with_observer = observer
        self.viewer = viewer
        self.web = web
        self.observer: ObserverLauncher | None = None
        self.until_time_limit = until_time_limit
        self.robot_stats = robot_stats
        self.out = out
        self.keys = RunKeys(config.run_id)
        self.progress = progress
        self.abort = threading.Event()
        self.outcome = Outcome()
        self.world_restarts = world_restarts
        self.keeper: WorldKeeper | None = None
        self.robots_endpoint: str | None = None
        """Where the robots connect first: the world's own router (embedded runs), None: the run's router."""
        self.chaos: ChaosMonkey | None = None
        self._pids: list[int] = []
        self._steering: Any = None  # the orchestrator's liveliness token (keys.orchestrator_alive)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.outcome.interrupted = True
        self.abort.set()

    def execute(self) -> int:
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        try:
            with self._router() as (child, secrets):

                def as_(user: str) -> SessionSpec:
                    return child.with_credentials(None if secrets is None else secrets.path_for(user))

                own = open_session(as_("orchestrator"))
                try:
                    # Its going (this process killed, the router with it) ends the run as orchestrator_lost;
                    # held until the session closes, after the world was stopped.
                    self._steering = own.liveliness().declare_token(self.keys.orchestrator_alive)
                    client = WorldClient(own, keys=self.keys, n_robots=self.config.n_robots)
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
        except (TransportError, ConfigError) as exc:  # credentials or the router could not be set up
            self.outcome.error = str(exc)
        finally:
            wall_s = time.monotonic() - t0
            for s, h in handlers.items():
                signal.signal(s, h)
        self.progress.done()
        return self._report(wall_s)

    @contextlib.contextmanager
    def _router(self) -> Iterator[tuple[SessionSpec, RunSecrets | None]]:
        """The children's session spec (without credentials) and the run's secrets, while the router is up."""
        n = self.config.n_robots
        if self.router is not None:
            secrets = None if self.insecure else RunSecrets(directory=self.out / SECRETS_DIR, n_robots=n)
            if secrets is not None and not secrets.dictionary_file.exists():
                raise ConfigError(f"--connect: {secrets.directory} holds no credentials (gather3d credentials first)")
            self._write_attach(self.router.connect, secrets)
            yield self.router.with_credentials(None), secrets
            return
        endpoint = free_loopback_endpoint()
        self.robots_endpoint = free_loopback_endpoint()
        secrets = None if self.insecure else RunSecrets.create(self.out, n_robots=n)
        settings = fleet_settings(n)
        if secrets is not None:
            settings.update(router_security_settings(secrets, self.keys, n_robots=n))
            # The world's router opens the link to this one, so it knows this one by its id only.
            settings["id"] = secrets.router_ids()[0]
        router = open_session(router_spec([endpoint], **settings))
        try:
            self._write_attach((endpoint,), secrets)
            yield SessionSpec(mode="client", connect=(endpoint,)), secrets
        finally:
            router.close()

    def _write_attach(self, endpoints: tuple[str, ...], secrets: RunSecrets | None) -> None:
        """Where to attach to this run (a viewer, a debugging client, the tests): ``zenoh.json``."""
        attach: dict[str, Any] = {"connect": endpoints[0] if endpoints else None, "run_id": self.config.run_id}
        if self.robots_endpoint is not None:  # the world's router, where the robots connect
            attach["robots_connect"] = self.robots_endpoint
        if secrets is not None:
            attach["credentials_dir"] = str(secrets.directory)
        (self.out / ZENOH_FILE).write_text(json.dumps(attach) + "\n", encoding="utf-8")

    # -- the run ----------------------------------------------------------------------
    def _drive(self, client: WorldClient, group: ProcessGroup, as_: Callable[[str], SessionSpec]) -> None:
        config, out = self.config, self.out
        n = config.n_robots
        world_args = ["--config", str(out / CONFIG_FILE), "--out", str(out)]
        if self.robots_endpoint is None:
            world_args += as_("world").to_args()
        else:  # the robots' router, a router of the run: it logs in to the run's router as one
            world_args += [*as_(ROUTER).to_args(), "--robots-listen", self.robots_endpoint]
        self.keeper = keeper = WorldKeeper(group, client, world_args=world_args, max_restarts=self.world_restarts)
        world = keeper.child
        if self.observer is not None:
            self.observer.start(
                group, config_path=out / CONFIG_FILE, out=out, child=as_("observer"), viewer=self.viewer, web=self.web
            )
        t_spawn = time.monotonic()
        if not client.wait_for(lambda: client.world_up or not world.running(), timeout_s=30.0, abort=self.abort):
            if self.abort.is_set():
                return
            raise TransportError("the world did not declare its liveliness token within 30 s (see logs/world.log)")
        if not world.running():
            raise TransportError(f"the world exited with status {world.popen.returncode} (see logs/world.log)")
        RobotSpec.save_all(config, out)  # what each robot may know: its own share, no positions
        robots = [self._start_robot(group, k, as_=as_) for k in range(n)]
        group.write_pids()
        ready_timeout_s = 20.0 + 0.3 * n  # ~0.25 s of CPU to start each interpreter, on a shared machine
        self.progress.message(f"started the world and {n} robots; waiting for them (up to {ready_timeout_s:.0f} s)")

        world_failure = keeper.failure

        try:
            ready = wait_for_robots(
                client,
                n_robots=n,
                timeout_s=ready_timeout_s,
                abort=self.abort,
                progress=self.progress,
                world_failure=world_failure,
                robot_nice=ROBOT_NICE,
            )
        except TransportError as exc:
            dead = [r.name for r in robots if not r.running()]
            raise TransportError(f"{exc}" + (f" ({', '.join(dead[:5])} exited: see logs/)" if dead else "")) from None
        if not ready:
            return
        if self.observer is not None and self.observer.wait_ready(abort=self.abort) and self.web is not None:
            self.progress.message(f"web viewer (while the run records): open {self.web.page_url}", always=True)
        self.outcome.ready_s = time.monotonic() - t_spawn
        keeper.resumable = True  # the run starts in watch: from then on a dead world is restarted from its log
        if config.chaos:

            def restart_robot(robot_id: int) -> Child:
                child = self._start_robot(group, robot_id, as_=as_)
                group.write_pids()
                return child

            size = diameter(np.array(config.positions, dtype=np.float64))
            faults = parse_chaos(config.chaos, n_robots=n, seed=config.seed, crossing_s=(size or 1.0) / config.speed)
            self.chaos = ChaosMonkey(faults, group=group, restart_robot=restart_robot)
            self.chaos.start()
        watch(
            client,
            self.outcome,
            n_robots=n,
            time_limit_s=config.time_limit_s,
            until_time_limit=self.until_time_limit,
            abort=self.abort,
            progress=self.progress,
            world_failure=world_failure,
            busy=None if self.chaos is None else self.chaos.busy,
            world_restarting=lambda: keeper.restarting,
        )

    def _start_robot(self, group: ProcessGroup, robot_id: int, *, as_: Callable[[str], SessionSpec]) -> Child:
        """Robot ``robot_id``'s process, logged in as itself (``as_``), below the world's priority from its
        first instruction: a swarm starting must not starve the world, or the robots of a run beside it."""
        name = f"robot-{robot_id}"
        spec = as_(name)
        if self.robots_endpoint is not None:  # the world's router first; the run's if the world is down
            spec = dataclasses.replace(spec, connect=(self.robots_endpoint, *spec.connect))
        return group.start(name, "robot_agent", [*spec.to_args(), *self._robot_args(robot_id)], nice=ROBOT_NICE)

    def _robot_args(self, robot_id: int) -> list[str]:
        """Robot ``robot_id``'s flags: its spec file (written before the robots start) and more."""
        args = ["--spec", str(RobotSpec.path_in(self.out, robot_id))]  # its priority: set by _start_robot
        if self.robot_stats:
            args += ["--stats-out", str(self.out / "stats" / f"robot-{robot_id}.json")]
        return args

    def _shutdown(self, client: WorldClient, group: ProcessGroup) -> None:
        """Stop the world (it logs run_end and tells the robots to stop); nothing is left running after this.

        Robots also stop by themselves when the world's token goes; any that do
        not are SIGTERMed, then SIGKILLed.
        """
        if self.chaos is not None:
            self.chaos.close()  # no fault from now on, and no robot left stopped (it could not stop)
        world = None if self.keeper is None else self.keeper.child
        if world is not None and world.running() and client.world_up:
            stop_world(client, self.outcome)
        if self.keeper is not None:
            self.outcome.world_restarts = [r.as_dict() for r in self.keeper.restarts]
        # Robots leave by themselves once the world tells them the run is over, but before the start
        # (a Ctrl-C while they are still importing) most cannot hear it yet: SIGTERM them soon.
        grace_s = 5.0 + 0.02 * self.config.n_robots if self.outcome.started else STARTUP_GRACE_S
        self.outcome.shutdown = group.shutdown(grace_s=grace_s)
        self._pids = [c.pid for c in group.children]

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

    def _observer_losses(self) -> None:
        """Say so when the observer fell behind (it drops the oldest messages rather than slow the run)."""
        try:
            stats = json.loads((self.out / OBSERVER_STATS_FILE).read_text(encoding="utf-8"))
            dropped, skipped, received = int(stats["dropped"]), int(stats["skipped_at_stop"]), int(stats["received"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"gather3d run: warning: no usable {OBSERVER_STATS_FILE} from the observer ({exc})", file=sys.stderr)
            return
        if dropped or skipped:
            print(
                f"gather3d run: warning: the observer fell behind: of {received} messages it dropped {dropped} "
                f"and skipped {skipped} at the stop, so {RECORDING_FILE} lacks them "
                f"(gather3d record {self.out} rebuilds it whole from the event log)",
                file=sys.stderr,
            )

    def _report(self, wall_s: float) -> int:
        chaos = None if self.chaos is None else self._chaos_checks
        summary = write_summary(self.out, self.outcome, wall_s=wall_s, progress=self.progress, extra=chaos)
        observer = self.observer.child if self.observer is not None else None
        if observer is not None and observer.popen.returncode not in (None, 0):
            self._rebuild_recording(observer.popen.returncode)
        elif observer is not None:
            self._observer_losses()
        status = report(self.out, self.outcome, summary, prog="gather3d run")
        if "chaos" in summary:
            failed = {name: c for name, c in summary["chaos"]["checks"].items() if not c["ok"]}
            for name, c in failed.items():
                print(f"gather3d run: chaos check {name} failed: {c['detail']}", file=sys.stderr)
            applied = sum(1 for f in summary["chaos"]["faults"] if f.get("applied"))
            print(f"chaos: {applied} of {len(summary['chaos']['faults'])} fault(s) applied; "
                  + ("every check held" if not failed else f"{len(failed)} check(s) failed"))  # fmt: skip
            if failed and status == 0:
                return 1
        return status

    def _chaos_checks(self, summary: dict[str, Any]) -> dict[str, Any]:
        """The summary's ``chaos`` table: the faults applied and :func:`orchestrator.chaos.verify`."""
        assert self.chaos is not None
        planned = {c.robot_id for c in self.config.crashes}
        checks = verify(
            self.out,
            self.chaos.record,
            summary=summary,
            pids=self._pids,
            unreachable_s=self.config.unreachable_s,
            planned_crashes=planned,
        )
        return {"chaos": {"plan": self.config.chaos, **checks}}
