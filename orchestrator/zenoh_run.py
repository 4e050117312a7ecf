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
path. ``OUT/summary.json`` is computed from the world's event log. Its session
holds the liveliness token ``keys.orchestrator_alive``: if this process is
killed (``kill -9``, the embedded router with it) the world sees the token, or
its parent, go and ends the run itself (``run_end.reason``
``orchestrator_lost``, the robots leaving then no crashes); ``gather3d report
OUT`` then rebuilds the summary from the log.
"""

from __future__ import annotations

import contextlib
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

from gather3d.config import CONFIG_FILE, RobotSpec, RunConfig
from gather3d.errors import ConfigError, TransportError
from gather3d.keys import RunKeys
from orchestrator.launch import ProcessGroup
from orchestrator.observer_launch import ObserverLauncher
from orchestrator.progress import Progress
from orchestrator.steering import Outcome, report, stop_world, wait_for_robots, watch, write_summary
from orchestrator.world_client import WorldClient
from transport.security import SECRETS_DIR, RunSecrets, router_security_settings
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec

log = logging.getLogger(__name__)

RECORDING_FILE = "recording.rrd"
ZENOH_FILE = "zenoh.json"
INSECURE_WARNING = (
    "gather3d run: WARNING: --insecure: no authentication and no access control. Any process that reaches "
    "the router can move, crash or stop robots, fake the world and stop the run."
)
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
        router: SessionSpec | None = None,
    ) -> None:
        """``router`` None: an embedded router (and new credentials in ``out/secrets``); else the
        processes connect as ``router`` says, to a router serving this run (its credentials already
        in ``out/secrets``, from ``gather3d credentials``, unless ``insecure``)."""
        self.config = config
        self.router = router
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
        secrets = None if self.insecure else RunSecrets.create(self.out, n_robots=n)
        settings = fleet_settings(n)
        if secrets is not None:
            settings.update(router_security_settings(secrets, self.keys, n_robots=n))
        router = open_session(router_spec([endpoint], **settings))
        try:
            self._write_attach((endpoint,), secrets)
            yield SessionSpec(mode="client", connect=(endpoint,)), secrets
        finally:
            router.close()

    def _write_attach(self, endpoints: tuple[str, ...], secrets: RunSecrets | None) -> None:
        """Where to attach to this run (a viewer, a debugging client, the tests): ``zenoh.json``."""
        attach: dict[str, Any] = {"connect": endpoints[0] if endpoints else None, "run_id": self.config.run_id}
        if secrets is not None:
            attach["credentials_dir"] = str(secrets.directory)
        (self.out / ZENOH_FILE).write_text(json.dumps(attach) + "\n", encoding="utf-8")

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

        def world_failure() -> str | None:
            if world.running():
                return None
            return f"the world exited with status {world.popen.returncode} (see logs/world.log)"

        try:
            ready = wait_for_robots(
                client,
                n_robots=n,
                timeout_s=ready_timeout_s,
                abort=self.abort,
                progress=self.progress,
                world_failure=world_failure,
            )
        except TransportError as exc:
            dead = [r.name for r in robots if not r.running()]
            raise TransportError(f"{exc}" + (f" ({', '.join(dead[:5])} exited: see logs/)" if dead else "")) from None
        if not ready:
            return
        if self.observer is not None:
            self.observer.wait_ready(abort=self.abort)
        self.outcome.ready_s = time.monotonic() - t_spawn
        watch(
            client,
            self.outcome,
            n_robots=n,
            time_limit_s=config.time_limit_s,
            until_time_limit=self.until_time_limit,
            abort=self.abort,
            progress=self.progress,
            world_failure=world_failure,
        )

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
            stop_world(client, self.outcome)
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
        summary = write_summary(self.out, self.outcome, wall_s=wall_s, progress=self.progress)
        observer = self.observer.child if self.observer is not None else None
        if observer is not None and observer.popen.returncode not in (None, 0):
            self._rebuild_recording(observer.popen.returncode)
        return report(self.out, self.outcome, summary, prog="gather3d run")
