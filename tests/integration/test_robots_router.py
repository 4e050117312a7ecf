"""The robots' router is the world's own session: a Look or a Move crosses no third process.

Real processes on 127.0.0.1. In a default (secured) ``gather3d run`` each robot
process holds its Zenoh link to the port the world listens on (``zenoh.json``
``robots_connect``), none to the run's router (``connect``), and the run
gathers: the observer's, the orchestrator's and the robots' traffic crosses
the link between the two routers. The attacks on that router are in
``test_attacks.py``, a world killed and restarted (the robots then reach it
through the run's router) in ``test_world_restart.py``. ``python -m world
--robots-listen`` refuses the flags that contradict it with a one-line error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from deploy_helpers import fast_config
from proc_helpers import Child, wait_for
from run_helpers import assert_all_live_gathered, start_run

from transport.session import free_loopback_endpoint

pytestmark = pytest.mark.integration

_ESTABLISHED, _LISTEN = "01", "0A"


def _tcp_ports(pid: int, state: str) -> list[tuple[int, int]]:
    """(local port, remote port) of process ``pid``'s TCP sockets (IPv4) in ``state`` (/proc/net/tcp's code)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    ports = []
    for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, remote, st, inode = fields[1], fields[2], fields[3], fields[9]
        if st == state and inode in inodes:
            ports.append((int(local.rsplit(":", 1)[1], 16), int(remote.rsplit(":", 1)[1], 16)))
    return ports


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def test_every_robot_links_to_the_world_s_own_router(spawn: Callable[..., Child], tmp_path: Path) -> None:
    n = 4
    run = start_run(spawn, tmp_path, ["--robots", str(n), "--scenario", "unique-top", "--speed", "0.3", "--seed", "5"])
    run.wait_started()
    endpoints = json.loads((run.out / "zenoh.json").read_text())
    robots_port, run_port = _port(endpoints["robots_connect"]), _port(endpoints["connect"])
    assert robots_port != run_port
    pids = run.pids()
    assert any(local == robots_port for local, _ in _tcp_ports(pids["world"], _LISTEN)), "the world listens there"
    for k in range(n):
        links = wait_for(lambda k=k: _tcp_ports(pids[f"robot-{k}"], _ESTABLISHED), what=f"robot {k}'s link")
        remotes = {remote for _, remote in links}
        assert robots_port in remotes, (k, links)
        assert run_port not in remotes, (k, links)
    assert run.wait() == 0, run.child.output()
    summary = assert_all_live_gathered(run)
    assert summary["rejected_total"] == 0


def _world(tmp_path: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    config = fast_config("robots-router", 3)
    config.save(tmp_path / "config.json")
    argv = ["-m", "world", "--config", str(tmp_path / "config.json"), "--out", str(tmp_path / "out"), *flags]
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=60.0, check=False)


@pytest.mark.parametrize(
    ("flags", "linked", "says"),
    [
        (["--zenoh-mode", "peer"], True, "drop --zenoh-mode and --listen"),
        (["--listen", "tcp/127.0.0.1:1"], True, "drop --zenoh-mode and --listen"),
        ([], False, "needs --connect ENDPOINT"),
        (["--credentials", "{out}/secrets/router.json"], True, "router-users.txt (gather3d credentials first)"),
    ],
)
def test_robots_listen_refuses_contradicting_flags(tmp_path: Path, flags: list[str], linked: bool, says: str) -> None:
    connect = ["--connect", free_loopback_endpoint()] if linked else []
    flags = [f.replace("{out}", str(tmp_path / "out")) for f in flags]  # a run directory without secrets
    done = _world(tmp_path, "--robots-listen", free_loopback_endpoint(), *connect, *flags)
    assert done.returncode == 2, done.stderr
    assert says in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out" / "events.msgpack").exists()
