"""The per-host commands on loopback: router(s), world, robots (--ids and --claim), observer and drive.

Each "host" is a port of its own on 127.0.0.1; every process gets only its
own credentials file, as on separate machines (``deploy_helpers.py``). Both
topologies gather and leave a complete results directory; claims are decided
by the world (a taken id, no free id and a malformed claim are refused and
counted, and change nothing); a robot's credentials cannot claim; ``gather3d
run --connect`` uses an existing router; processes started by hand outlive
their parent.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from deploy_helpers import Host, deploy, fast_config, wait_exit
from proc_helpers import Child, ask, wait_for

from gather3d import messages
from gather3d.eventlog import EVENTS_FILE, read_events
from gather3d.keys import RunKeys
from transport.session import SessionSpec, free_loopback_endpoint, open_session

pytestmark = pytest.mark.integration


def _loopback_host(name: str) -> Host:
    return Host(name=name, port=int(free_loopback_endpoint().rsplit(":", 1)[1]))


@pytest.mark.parametrize("per_host_routers", [False, True], ids=["central-router", "router-per-host"])
def test_a_run_deployed_host_by_host_gathers_and_writes_its_results(
    tmp_path: Path, spawn: Callable[..., Child], per_host_routers: bool
) -> None:
    config = fast_config("byhost", 6)
    hosts = {name: _loopback_host(name) for name in ("hub", "world", "robots-a", "robots-b", "observer")}
    dep = deploy(
        spawn, tmp_path, config=config, router_host=hosts["hub"], world_host=hosts["world"],
        robot_hosts=[hosts["robots-a"], hosts["robots-b"]], observer_host=hosts["observer"],
        drive_host=hosts["observer"], per_host_routers=per_host_routers,
    )  # fmt: skip
    drive = dep.children["drive"]
    assert wait_exit(drive, timeout_s=120.0) == 0, drive.output()
    assert "gathered: 6 live robot(s) of 6" in drive.output()
    summary = dep.summary()
    assert summary["gathered"] is True
    assert summary["orchestrator"]["stop_reason"] == "gathered"
    assert summary["orchestrator"]["error"] is None
    assert json.loads((dep.results / "config.json").read_text()) == json.loads(
        (dep.run_dir / "config.json").read_text()
    )
    # The log drive wrote is the world's, byte for byte, and complete.
    assert (dep.results / EVENTS_FILE).read_bytes() == (dep.run_dir / EVENTS_FILE).read_bytes()
    assert list(read_events(dep.results / EVENTS_FILE))[-1]["kind"] == "run_end"
    # Everything else stops by itself: the world once its log was read, the robots with the run.
    for role in ("world", "robots-robots-a", "robots-robots-b", "observer"):
        child = dep.children[role]
        assert wait_exit(child, timeout_s=60.0) == 0, f"{role}:\n{child.output()}"
        assert "Traceback" not in child.output(), f"{role}:\n{child.output()}"
    assert (dep.observer_dir / "recording.rrd").stat().st_size > 0
    claims = json.loads((dep.run_dir / "id_claims.json").read_text())
    assert sorted(claims["granted"]) == list(range(6))
    assert claims["granted"][:3] == [0, 1, 2]  # the --ids host's
    assert claims["refused"] == {}


def test_claims_are_decided_by_the_world_and_refusals_change_nothing(
    tmp_path: Path, spawn: Callable[..., Child]
) -> None:
    config = fast_config("claims", 4)
    hub, world, a, b = (_loopback_host(name) for name in ("hub", "world", "a", "b"))
    dep = deploy(spawn, tmp_path, config=config, router_host=hub, world_host=world, robot_hosts=[a, b],
                 observer_host=hub, drive_host=hub, per_host_routers=False)  # fmt: skip
    launcher = dep.children["robots-b"]
    wait_for(lambda: "started" in launcher.output() or launcher.proc.poll() is not None, timeout_s=60.0,
             what="the --claim host's claims")  # fmt: skip
    secrets = dep.run_dir / "secrets"
    keys = RunKeys(config.run_id)
    claimant = open_session(SessionSpec(connect=(hub.endpoint,), credentials=secrets / "claimant.json"))
    robot = open_session(SessionSpec(connect=(hub.endpoint,), credentials=secrets / "robot-3.json"))
    try:
        assert ask(claimant, keys.claim, messages.encode("claim", robot_id=0))[1]["code"] == "taken"
        assert ask(claimant, keys.claim, messages.encode("claim"))[1]["code"] == "no_free_robot"
        assert ask(claimant, keys.claim, messages.encode("claim", robot_id=99))[1]["code"] == "unknown_robot"
        assert ask(claimant, keys.claim, b"\xc1not msgpack")[1]["code"] == "bad_request"
        assert ask(claimant, keys.claim, messages.encode("claim", robot_id="0"))[1]["code"] == "bad_request"
        # A robot's own credentials reach its own keys only: a claim gets no answer at all.
        assert list(robot.get(keys.claim, payload=messages.encode("claim"), timeout=2.0)) == []
    finally:
        robot.close()
        claimant.close()
    drive = dep.children["drive"]
    assert wait_exit(drive, timeout_s=120.0) == 0, drive.output()
    assert wait_exit(dep.children["world"], timeout_s=60.0) == 0
    claims = json.loads((dep.run_dir / "id_claims.json").read_text())
    assert sorted(claims["granted"]) == [0, 1, 2, 3]
    assert claims["refused"] == {"taken": 1, "no_free_robot": 1, "unknown_robot": 1, "bad_request": 2}


def test_run_connect_uses_an_existing_router(tmp_path: Path, spawn: Callable[..., Child]) -> None:
    hub = _loopback_host("hub")
    config = fast_config("connected", 4)
    config.save(tmp_path / "given.json")
    run_dir = tmp_path / "run"
    creds = spawn(hub.gather3d("credentials", "--config", str(tmp_path / "given.json"), "--out", str(run_dir)))
    assert creds.proc.wait(timeout=60) == 0, creds.output()
    router = spawn(hub.gather3d("router", "--listen", hub.endpoint, "--run-dir", str(run_dir)), name="router")
    wait_for(lambda: "READY" in router.output() or router.proc.poll() is not None, what="the router")
    run = spawn(hub.gather3d("run", "--connect", hub.endpoint, "--out", str(run_dir), "--quiet"), name="run")
    assert wait_exit(run, timeout_s=120.0) == 0, run.output()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["gathered"] is True
    assert json.loads((run_dir / "zenoh.json").read_text())["connect"] == hub.endpoint
    assert (run_dir / "recording.rrd").exists()
    assert router.proc.poll() is None, "the router is not the run's: it stays up"
    # Without credentials for the run in OUT, --connect is refused in one line.
    refused = spawn(hub.gather3d("run", "--connect", hub.endpoint, "--out", str(tmp_path / "elsewhere")), name="no")
    assert wait_exit(refused, timeout_s=30.0) == 2
    assert "--connect" in refused.output()
    assert len(refused.output().strip().splitlines()) == 1


def test_processes_started_by_hand_outlive_their_parent_and_run_children_do_not(
    tmp_path: Path, spawn: Callable[..., Child]
) -> None:
    hub = _loopback_host("hub")
    router = spawn(hub.gather3d("router", "--listen", hub.endpoint), name="router")
    wait_for(lambda: "READY" in router.output() or router.proc.poll() is not None, what="the router")
    common = ["--robots", "3", "--connect", hub.endpoint]
    own = hub.gather3d("world", "--out", str(tmp_path / "own"), "--run-id", "own", *common)
    child_of_run = [sys.executable, "-m", "world"]  # as gather3d run starts it
    config = fast_config("tied", 3)
    config.save(tmp_path / "tied.json")
    tied = [*child_of_run, "--config", str(tmp_path / "tied.json"), "--out", str(tmp_path / "tied"), "--connect",
            hub.endpoint]  # fmt: skip
    # A parent that starts both, prints their pids and exits once told (the login shell that logs out).
    go = tmp_path / "go"
    script = (f"{' '.join(own)} >/dev/null 2>&1 & echo $!; {' '.join(tied)} >/dev/null 2>&1 & echo $!; "
              f"while [ ! -e {go} ]; do sleep 0.05; done")  # fmt: skip
    parent = spawn(["sh", "-c", script], name="parent")
    session = open_session(SessionSpec(connect=(hub.endpoint,)))
    try:
        for run_id in ("own", "tied"):
            wait_for(lambda r=run_id: any(x.ok for x in session.liveliness().get(RunKeys(r).world_alive, timeout=1.0)),
                     timeout_s=30.0, what=f"world {run_id}")  # fmt: skip
        own_pid, tied_pid = (int(line) for line in parent.stdout.read_text().split())
        go.touch()
        assert wait_exit(parent, timeout_s=10.0) == 0
        wait_for(lambda: not _alive(tied_pid), timeout_s=10.0, what="the tied world to notice its parent is gone")
        assert _alive(own_pid), "gather3d world died with its parent"
    finally:
        session.close()


def test_a_robot_host_stops_its_robots_cleanly_on_sigterm(tmp_path: Path, spawn: Callable[..., Child]) -> None:
    hub = _loopback_host("hub")
    router = spawn(hub.gather3d("router", "--listen", hub.endpoint), name="router")
    wait_for(lambda: "READY" in router.output() or router.proc.poll() is not None, what="the router")
    world = spawn(hub.gather3d("world", "--out", str(tmp_path / "w"), "--run-id", "term", "--robots", "3",
                               "--connect", hub.endpoint), name="world")  # fmt: skip
    work = tmp_path / "robots"
    robots = spawn(hub.gather3d("robots", "--claim", "2", "--run-id", "term", "--work-dir", str(work),
                                "--connect", hub.endpoint), name="robots")  # fmt: skip
    wait_for(lambda: "started" in robots.output() or robots.proc.poll() is not None, what="the claims")
    pids = json.loads((work / "processes.json").read_text())
    assert sorted(pids) == ["robot-0", "robot-1"]
    session = open_session(SessionSpec(connect=(hub.endpoint,)))
    try:
        for k in (0, 1):
            wait_for(lambda k=k: any(x.ok for x in session.liveliness().get(RunKeys("term").robot_alive(k),
                                                                             timeout=1.0)),
                     timeout_s=30.0, what=f"robot {k}")  # fmt: skip
    finally:
        session.close()
    robots.proc.send_signal(signal.SIGTERM)  # the launcher only, as docker stop does
    assert wait_exit(robots, timeout_s=30.0) == 0, robots.output()
    assert not any(_alive(pid) for pid in pids.values())
    for k in (0, 1):
        log = (work / "logs" / f"robot-{k}.log").read_text()
        assert "Traceback" not in log, log
    assert world.proc.poll() is None, "the world goes on: its robots crashed, it was not stopped"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    return state != "Z"
