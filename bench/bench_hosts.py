"""The same run deployed host by host on one machine's loopback and across network namespaces.

    .venv/bin/python bench/bench_hosts.py [--sizes 10 50] [--repeats 1] [--per-host-routers]

For each N: the ``ball`` scenario (seed 1, default speed and delta) deployed
with the per-host commands exactly as the integration tests do
(``tests/integration/deploy_helpers.py``): a router hub, the world, two robot
hosts (``--ids`` and ``--claim``), the observer and ``gather3d drive``; once
with every "host" a port on 127.0.0.1, once with every host a network
namespace on a bridge (``tests/integration/test_netns_hosts.py``'s
``Network``; needs root). Prints per run the wall time from the first process
started to drive's exit (up -> gathered, results written), the robots' ready
time as drive saw it, the run time to gathering, and the ratio namespaces /
loopback. Asserts nothing; every process and namespace is removed at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests" / "integration")]

from deploy_helpers import Host, deploy, wait_exit  # noqa: E402
from proc_helpers import Child, start_child, stop_group  # noqa: E402
from test_netns_hosts import ROUTER_CONFIG, Network  # noqa: E402

from orchestrator.run_options import RunRequest, resolve  # noqa: E402
from transport.session import free_loopback_endpoint  # noqa: E402


def _loopback_hosts() -> dict[str, Host]:
    roles = ("hub", "world", "robots-a", "robots-b", "observer", "drive")
    return {r: Host(name=r, port=int(free_loopback_endpoint().rsplit(":", 1)[1])) for r in roles}


def one_run(hosts: dict[str, Host], n: int, *, per_host_routers: bool, tag: str) -> dict[str, float]:
    children: list[Child] = []
    with tempfile.TemporaryDirectory(prefix="g3bench-") as tmp:
        tmp_path = Path(tmp)

        def spawn(args: Sequence[str], *, name: str = "child") -> Child:
            child = start_child(list(args), out_dir=tmp_path, name=f"{name}-{len(children)}")
            children.append(child)
            return child

        router_config = tmp_path / "router.json5"
        router_config.write_text(ROUTER_CONFIG)
        config = resolve(RunRequest(robots=n, seed=1, run_id=f"bench-{tag}-{n}", time_limit_s=120.0))
        t0 = time.monotonic()
        try:
            dep = deploy(spawn, tmp_path, config=config, router_host=hosts["hub"], world_host=hosts["world"],
                         robot_hosts=[hosts["robots-a"], hosts["robots-b"]], observer_host=hosts["observer"],
                         drive_host=hosts["drive"], per_host_routers=per_host_routers,
                         router_zenoh_config=router_config)  # fmt: skip
            code = wait_exit(dep.children["drive"], timeout_s=300.0)
            wall_s = time.monotonic() - t0
            summary = dep.summary()
        finally:
            for child in reversed(children):
                stop_group(child)
    orch = summary["orchestrator"]
    return {"exit": code, "gathered": bool(summary["gathered"]), "up_to_results_s": round(wall_s, 2),
            "ready_s": round(float(orch["ready_s"] or 0.0), 2),
            "gathered_t_s": round(float(summary.get("gathered_t_s") or -1.0), 2)}  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 50])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--per-host-routers", action="store_true")
    args = p.parse_args(argv)
    for n in args.sizes:
        for rep in range(args.repeats):
            loop = one_run(_loopback_hosts(), n, per_host_routers=args.per_host_routers, tag=f"lo{rep}")
            net = Network()
            try:
                net.build()
                ns = one_run(net.hosts, n, per_host_routers=args.per_host_routers, tag=f"ns{rep}")
            finally:
                net.destroy()
            ratio = ns["up_to_results_s"] / loop["up_to_results_s"]
            print(json.dumps({"n": n, "loopback": loop, "namespaces": ns, "ratio_up_to_results": round(ratio, 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
