"""A run deployed by hand with the per-host commands, as on several hosts: router(s), world, robots, observer, drive.

:class:`Host` says how to start a process on a "host": on loopback its
prefix is empty; in a network namespace it is ``ip netns exec NS``.
:func:`deploy` starts, on the hosts given, ``gather3d router`` (one central
router, or one per host linked to the first), ``gather3d world``, two
``gather3d robots`` hosts (``--ids`` and ``--claim``), ``gather3d observer``
and ``gather3d drive``, each with only its own credentials file, all through
the ``spawn`` fixture (every process is cleaned up however the test ends).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proc_helpers import Child, wait_for

from gather3d.config import RunConfig

PORT = 7447


@dataclass(frozen=True)
class Host:
    """Where a process runs: ``prefix`` before the command (``ip netns exec NS``), ``address`` others dial."""

    name: str
    address: str = "127.0.0.1"
    prefix: tuple[str, ...] = ()
    port: int = PORT

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.address}:{self.port}"

    def gather3d(self, *args: str) -> list[str]:
        return [*self.prefix, sys.executable, "-m", "orchestrator", *args]


@dataclass
class Deployment:
    """The processes of a deployed run, by role, and where their files are."""

    run_dir: Path
    results: Path
    observer_dir: Path
    config: RunConfig
    children: dict[str, Child] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return json.loads((self.results / "summary.json").read_text())  # type: ignore[no-any-return]


def fast_config(run_id: str, n_robots: int, *, seed: int = 5, time_limit_s: float = 60.0) -> RunConfig:
    """``n_robots`` on a ring at heights 0..1, crossing in about 0.25 s: a run gathers in a few seconds."""
    positions = tuple((float((k % 4) - 1.5), float((k // 4) % 4 - 1.5), float(k % 3) * 0.5) for k in range(n_robots))
    return RunConfig(run_id=run_id, seed=seed, positions=positions, delta=0.5, speed=16.0, time_limit_s=time_limit_s)


def deploy(
    spawn: Callable[..., Child],
    tmp_path: Path,
    *,
    config: RunConfig,
    router_host: Host,
    world_host: Host,
    robot_hosts: Sequence[Host],
    observer_host: Host,
    drive_host: Host,
    per_host_routers: bool,
    zenoh_config: Path | None = None,
    router_zenoh_config: Path | None = None,
) -> Deployment:
    """Start everything (routers first, drive last); returns once drive runs (wait on ``children["drive"]``).

    ``zenoh_config`` goes to every process, ``router_zenoh_config`` (default: the same) to the routers.
    The first robot host runs ``--ids 0-(k-1)`` (k = half the robots), the
    others share the rest with ``--claim``.
    """
    n = config.n_robots
    assert len(robot_hosts) >= 2, "one --ids robot host and at least one --claim host"
    given = tmp_path / "given.json"
    config.save(given)
    run_dir = tmp_path / "run"
    creds = spawn(
        router_host.gather3d("credentials", "--config", str(given), "--out", str(run_dir)), name="credentials"
    )
    assert creds.proc.wait(timeout=60) == 0, creds.output()
    secrets = run_dir / "secrets"
    extra = ["--zenoh-config", str(zenoh_config)] if zenoh_config is not None else []
    router_config = router_zenoh_config or zenoh_config
    router_extra = ["--zenoh-config", str(router_config)] if router_config is not None else []
    dep = Deployment(run_dir=run_dir, results=tmp_path / "results", observer_dir=tmp_path / "observer", config=config)
    hosts = [router_host, world_host, *robot_hosts, observer_host, drive_host]
    routers = [router_host] + ([h for h in dict.fromkeys(hosts) if h != router_host] if per_host_routers else [])
    for index, host in enumerate(routers):
        args = ["router", "--listen", f"tcp/{'0.0.0.0' if host.prefix else host.address}:{host.port}",
                "--run-dir", str(run_dir), "--router-index", str(index), *router_extra]  # fmt: skip
        if index > 0:
            args += ["--connect", router_host.endpoint, "--credentials", str(secrets / "router.json")]
        router = spawn(host.gather3d(*args), name=f"router-{host.name}")
        dep.children[f"router-{host.name}"] = router
        wait_for(lambda r=router: "READY" in r.output() or r.proc.poll() is not None, what=f"router {host.name}")
        assert router.proc.poll() is None, router.output()

    def connect(host: Host) -> list[str]:
        return ["--connect", (host if per_host_routers else router_host).endpoint, *extra]

    def start(role: str, host: Host, *args: str) -> Child:
        child = spawn(host.gather3d(*args), name=role)
        dep.children[role] = child
        return child

    start("world", world_host, "world", "--config", str(run_dir / "config.json"), "--out", str(run_dir), "--quiet",
          *connect(world_host))  # fmt: skip
    claimant = str(secrets / "claimant.json")
    first = max(1, n // 2)
    for i, host in enumerate(robot_hosts):
        which = (
            ["--ids", f"0-{first - 1}"] if i == 0 else ["--claim", str(_share(n - first, len(robot_hosts) - 1, i - 1))]
        )
        start(f"robots-{host.name}", host, "robots", *which, "--run-id", config.run_id, "--credentials", claimant,
              "--work-dir", str(tmp_path / f"robots-{host.name}"), *connect(host))  # fmt: skip
        if i == 0:  # the --ids host claims first: the --claim hosts then get the rest
            launcher = dep.children[f"robots-{host.name}"]
            wait_for(lambda c=launcher: "started" in c.output() or c.proc.poll() is not None, timeout_s=60.0,
                     what="the first robot host's claims")  # fmt: skip
            assert launcher.proc.poll() is None, launcher.output()
    start("observer", observer_host, "observer", "--run-id", config.run_id, "--out", str(dep.observer_dir),
          "--credentials", str(secrets / "observer.json"), *connect(observer_host))  # fmt: skip
    start("drive", drive_host, "drive", "--run-id", config.run_id, "--out", str(dep.results), "--wait-observer",
          "--ready-timeout", "90", "--credentials", str(secrets / "orchestrator.json"),
          *connect(drive_host))  # fmt: skip
    return dep


def _share(total: int, hosts: int, index: int) -> int:
    """Robot host ``index``'s share of ``total`` robots over ``hosts`` hosts (the first ones get the remainder)."""
    return total // hosts + (1 if index < total % hosts else 0)


def wait_exit(child: Child, *, timeout_s: float) -> int:
    """``child``'s exit status; fails the test with its output when it is still running after ``timeout_s``."""
    wait_for(lambda: child.proc.poll() is not None, timeout_s=timeout_s, what=f"exit of\n{child.output()[-3000:]}")
    return int(child.proc.returncode)
