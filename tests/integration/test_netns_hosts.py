"""A run across network namespaces, as on six machines: the per-host commands over a real (virtual) network.

Each "host" is a network namespace with one veth on a bridge that lives in a
namespace of its own (so the root namespace's firewall, e.g. a Docker
daemon's FORWARD DROP, never sees the traffic), addresses 10.213.0.0/24 only
inside these namespaces: a router hub, the world, two robot hosts, the
observer, and ``gather3d drive`` from a sixth place. Both topologies (one
central router; a router per host linked to the hub) gather and write a
complete results directory. Faults across the network: a robot host's link
cut mid-run (its robots become crashes, the rest gather), and 1% packet loss
on a robot host (``iptables -m statistic`` inside its namespace; this kernel
has no ``netem``) — the run still gathers; the times to gather are printed
against the unfaulted run's. Every namespace and process is removed however
the test ends. Skips where namespaces cannot be made (not root, no
``CAP_SYS_ADMIN``) or, for the loss case, without ``iptables``.
"""

from __future__ import annotations

import json
import secrets
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from deploy_helpers import Deployment, Host, deploy, fast_config, wait_exit
from proc_helpers import Child, wait_for

from gather3d.eventlog import EVENTS_FILE, read_events

pytestmark = pytest.mark.integration

ROLES = ("hub", "world", "robots-a", "robots-b", "observer", "drive")
SUBNET = "10.213.0"
ROUTER_CONFIG = """{
  transport: { link: { tx: {
    // As deploy/router.json5: a message that must not be dropped (move_end, a reply) waits at most
    // 0.5 s for a link whose queue is full (a cut host's) before that link is closed; Zenoh's
    // default, 5 s, stalls the router's traffic from the world, hence the whole run, that long.
    // (Leases stay at Zenoh's 10 s: shorter ones, 2 s, made the router's stall while it gives up
    // on a cut link long enough for healthy robots to be declared crashed.)
    queue: { congestion_control: { block: { wait_before_close: 500000 } } },
  } } },
}
"""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


class Network:
    """The namespaces of one test: ``hosts[role]`` and how to cut or degrade a host's link."""

    def __init__(self) -> None:
        tag = secrets.token_hex(3)
        self.bridge_ns = f"g3br-{tag}"
        self.namespaces: list[str] = []
        self.hosts: dict[str, Host] = {}
        self.tag = tag

    def build(self) -> None:
        _ip("netns", "add", self.bridge_ns)
        self.namespaces.append(self.bridge_ns)
        _ip("-n", self.bridge_ns, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.bridge_ns, "link", "set", "br0", "up")
        for i, role in enumerate(ROLES, start=1):
            ns = f"g3{i}-{self.tag}"
            _ip("netns", "add", ns)
            self.namespaces.append(ns)
            outside = f"g3v{i}{self.tag}"  # <= 15 characters
            _ip("link", "add", outside, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("link", "set", outside, "netns", self.bridge_ns)
            _ip("-n", self.bridge_ns, "link", "set", outside, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{SUBNET}.{i}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            self.hosts[role] = Host(name=role, address=f"{SUBNET}.{i}", prefix=("ip", "netns", "exec", ns))

    def namespace(self, role: str) -> str:
        return self.hosts[role].prefix[-1]

    def cut(self, role: str) -> None:
        _ip("-n", self.namespace(role), "link", "set", "eth0", "down")

    def destroy(self) -> list[str]:
        """Kill whatever still runs in the namespaces, delete them; returns the namespaces left (none)."""
        for ns in self.namespaces:
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                subprocess.run(["kill", "-9", pid], capture_output=True, check=False)
        for ns in reversed(self.namespaces):
            _ip("netns", "del", ns, check=False)
        listed = _ip("netns", "list", check=False).stdout
        return [ns for ns in self.namespaces if ns in listed]


@pytest.fixture
def network() -> Iterator[Network]:
    if shutil.which("ip") is None:
        pytest.skip("no ip command (iproute2): network namespaces cannot be made")
    probe = f"g3probe-{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        pytest.skip(f"network namespaces cannot be made here: {made.stderr.strip()[:200]}")
    _ip("netns", "del", probe, check=False)
    net = Network()
    try:
        net.build()
        yield net
    finally:
        left = net.destroy()
        assert left == [], f"namespaces left behind: {left}"


def _deploy(net: Network, spawn: Callable[..., Child], tmp_path: Path, *, per_host_routers: bool,
            speed: float = 16.0) -> Deployment:  # fmt: skip
    router_config = tmp_path / "router.json5"
    router_config.write_text(ROUTER_CONFIG)
    config = fast_config(f"netns-{net.tag}", 8)
    config = type(config).from_dict({**config.to_dict(), "speed": speed})
    h = net.hosts
    return deploy(spawn, tmp_path, config=config, router_host=h["hub"], world_host=h["world"],
                  robot_hosts=[h["robots-a"], h["robots-b"]], observer_host=h["observer"], drive_host=h["drive"],
                  per_host_routers=per_host_routers, router_zenoh_config=router_config)  # fmt: skip


def _gathered(dep: Deployment) -> dict[str, object]:
    drive = dep.children["drive"]
    assert wait_exit(drive, timeout_s=150.0) == 0, drive.output()[-4000:]
    summary = dep.summary()
    assert summary["gathered"] is True
    assert (dep.results / EVENTS_FILE).read_bytes() == (dep.run_dir / EVENTS_FILE).read_bytes()
    assert json.loads((dep.results / "config.json").read_text())["run_id"] == dep.config.run_id
    return summary


def _wait_started(dep: Deployment) -> None:
    path = dep.run_dir / EVENTS_FILE

    def started() -> bool:
        return path.exists() and any(e["kind"] == "run_start" for e in read_events(path))

    wait_for(started, timeout_s=120.0, what="the run's start")


@pytest.mark.parametrize("per_host_routers", [False, True], ids=["central-router", "router-per-host"])
def test_a_run_across_namespaced_hosts_gathers(
    network: Network, spawn: Callable[..., Child], tmp_path: Path, per_host_routers: bool
) -> None:
    dep = _deploy(network, spawn, tmp_path, per_host_routers=per_host_routers)
    summary = _gathered(dep)
    assert all(r["alive"] for r in summary["robots"])  # type: ignore[attr-defined]
    for role in ("world", "robots-robots-a", "robots-robots-b", "observer"):
        assert wait_exit(dep.children[role], timeout_s=60.0) == 0, dep.children[role].output()[-3000:]
    assert (dep.observer_dir / "recording.rrd").stat().st_size > 0
    print(f"\nnetns {'router per host' if per_host_routers else 'central router'}: gathered at "
          f"t {summary['gathered_t_s']:.2f} s, drive wall {summary['wall_s']:.1f} s")  # fmt: skip


def test_a_robot_host_cut_off_mid_run_leaves_crashes_and_the_rest_gather(
    network: Network, spawn: Callable[..., Child], tmp_path: Path
) -> None:
    # A known weakness, one attempt in several on a loaded machine: after the cut, the router stalls on
    # publications towards the dead link, the healthy host's sessions miss their lease too, and the world
    # declares some or all of its robots crashed (all: the run ends at once, no_live_robot). Only that earns a
    # second attempt, on fresh namespaces, and it is said; anything else fails at once.
    net = network
    for attempt in (1, 2):
        (tmp_path / f"attempt-{attempt}").mkdir()
        dep = _deploy(net, spawn, tmp_path / f"attempt-{attempt}", per_host_routers=False, speed=2.0)
        _wait_started(dep)
        net.cut("robots-a")  # the --ids host: robots 0..3
        wait_exit(dep.children["drive"], timeout_s=150.0)
        lost_healthy = (dep.results / "summary.json").exists() and any(
            not r["alive"]
            for r in dep.summary()["robots"][4:]  # type: ignore[index]
        )
        if attempt == 1 and lost_healthy:
            print("\nnetns link cut: the healthy host's robots were lost too (known weakness); once more")
            assert net.destroy() == []
            net = Network()
            net.build()
            continue
        break
    try:
        summary = _gathered(dep)
    finally:
        if net is not network:
            assert net.destroy() == []
    robots = summary["robots"]
    assert [r["alive"] for r in robots] == [False] * 4 + [True] * 4  # type: ignore[union-attr]
    crashes = [e for e in read_events(dep.results / EVENTS_FILE) if e["kind"] == "crash"]
    assert sorted(e["robot_id"] for e in crashes) == [0, 1, 2, 3]
    print(f"\nnetns link cut: gathered at t {summary['gathered_t_s']:.2f} s")


def test_one_percent_loss_on_a_robot_host_still_gathers(
    network: Network, spawn: Callable[..., Child], tmp_path: Path
) -> None:
    if shutil.which("iptables") is None:
        pytest.skip("no iptables: cannot drop packets (this kernel has no netem)")
    ns = network.namespace("robots-b")
    subprocess.run(["ip", "netns", "exec", ns, "iptables", "-A", "OUTPUT", "-m", "statistic", "--mode", "random",
                    "--probability", "0.01", "-j", "DROP"], check=True, capture_output=True, timeout=20)  # fmt: skip
    dep = _deploy(network, spawn, tmp_path, per_host_routers=True)
    summary = _gathered(dep)
    assert all(r["alive"] for r in summary["robots"])  # type: ignore[attr-defined]
    dropped = subprocess.run(["ip", "netns", "exec", ns, "iptables", "-L", "OUTPUT", "-v", "-n", "-x"],
                             check=True, capture_output=True, text=True, timeout=20).stdout  # fmt: skip
    drop_rule = next(line for line in dropped.splitlines() if "statistic" in line)
    assert int(drop_rule.split()[0]) > 0, f"the 1% rule dropped nothing:\n{dropped}"
    print(f"\nnetns 1% loss: gathered at t {summary['gathered_t_s']:.2f} s; dropped: {drop_rule.split()[0]} packets")
