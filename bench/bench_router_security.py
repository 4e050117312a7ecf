"""What the run's router security costs one query: plain, usrpwd only, and usrpwd + the run's ACL by fleet size.

    .venv/bin/python bench/bench_router_security.py [--acl-sizes 10 100 500] [--samples 3000] [--reply-bytes 2740]

No world, no swarm: the cost of the router alone. For each configuration a
router process (a router-mode session on a free loopback port, as ``gather3d
run`` embeds it), and on each an echo process logged in as ``world`` whose
queryable on ``robot/*/look`` answers at once with ``--reply-bytes`` (default:
the size of a 100-robot snapshot). Configurations:

- ``plain``: no authentication, no access control (``gather3d run --insecure``);
- ``usrpwd``: the run's user dictionary only;
- ``acl-N``: the dictionary and the run's access control for N robots
  (``transport.security.router_security_settings``: 20 rules for the world,
  observer and orchestrator, 6 per robot, and a policy per principal).

One prober process, logged in as ``robot-0`` where there is authentication,
queries ``robot/0/look`` (a Look-sized request) on every router in turn,
rotating which one goes first in each round, so that every configuration sees
the same moments of the machine. Prints per configuration the round trip p50
and p99 (microseconds), the ratio of p50s to ``plain``, and the router
process's CPU time per query (user + system; the router's own threads only).
One JSON line per configuration. Asserts nothing. Every process it starts is
stopped on the way out (Ctrl-C and SIGTERM included).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from procs import cpu_s, pct, run_main, sigterm_as_interrupt, spawn, stop, wait_file

from gather3d.keys import RunKeys
from transport.security import WORLD, RunSecrets, robot_user, router_security_settings
from transport.session import free_loopback_endpoint

RUN_ID = "bench-router-security"

ROUTER = r"""
import json, signal, sys, threading
from transport.session import open_session, router_spec
endpoint, settings = sys.argv[1], json.loads(open(sys.argv[2]).read())
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
with open_session(router_spec([endpoint], **settings)):
    print("READY", flush=True)
    stop.wait()
"""

ECHO = r"""
import signal, sys, threading
from pathlib import Path
from transport.session import SessionSpec, open_session
endpoint, credentials, key, size = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
reply = b"x" * size
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
spec = SessionSpec(mode="client", connect=(endpoint,), credentials=Path(credentials) if credentials else None)
with open_session(spec) as session:
    q = session.declare_queryable(key, lambda query: query.reply(query.key_expr, reply))
    print("READY", flush=True)
    stop.wait()
"""

PROBE = r"""
import json, sys, time
from pathlib import Path
from gather3d import messages
from transport.session import SessionSpec, open_session
targets, key, samples, warmup = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sessions = []
for name, endpoint, credentials in targets:
    spec = SessionSpec(mode="client", connect=(endpoint,), credentials=Path(credentials) if credentials else None)
    sessions.append((name, open_session(spec)))
def ask(session):
    payload = messages.encode("look", robot_id=0, msg_id=1)
    t0 = time.perf_counter()
    ok = [r for r in session.get(key, payload=payload, timeout=5.0) if r.ok is not None]
    return time.perf_counter() - t0 if ok else None
for name, session in sessions:  # every echo is reachable before timing starts
    deadline = time.monotonic() + 30.0
    while ask(session) is None:
        if time.monotonic() > deadline:
            raise SystemExit(f"no echo reply through {name}")
        time.sleep(0.05)
print("READY", flush=True)
sys.stdin.readline()  # the bench reads the routers' CPU, then lets the timing start
rtt = {name: [] for name, _ in sessions}
for i in range(warmup + samples):
    shift = i % len(sessions)
    for name, session in sessions[shift:] + sessions[:shift]:
        got = ask(session)
        if i >= warmup and got is not None:
            rtt[name].append(got)
for _, session in sessions:
    session.close()
print(json.dumps(rtt), flush=True)
"""


def configurations(acl_sizes: list[int], tmp: Path) -> list[tuple[str, dict[str, Any], Path | None, Path | None]]:
    """(name, router settings, echo credentials, prober credentials) per configuration."""
    keys = RunKeys(RUN_ID)
    out: list[tuple[str, dict[str, Any], Path | None, Path | None]] = [("plain", {}, None, None)]
    base = RunSecrets.create(tmp / "usrpwd", n_robots=1)
    users_only = {"transport/auth/usrpwd/dictionary_file": str(base.dictionary_file)}
    out.append(("usrpwd", users_only, base.path_for(WORLD), base.path_for(robot_user(0))))
    for n in acl_sizes:
        secrets = RunSecrets.create(tmp / f"acl-{n}", n_robots=n)
        settings = router_security_settings(secrets, keys, n_robots=n)
        out.append((f"acl-{n}", settings, secrets.path_for(WORLD), secrets.path_for(robot_user(0))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--acl-sizes", type=int, nargs="+", default=[10, 100, 500], help="robots in the ACL")
    ap.add_argument("--samples", type=int, default=3000, help="timed queries per configuration")
    ap.add_argument("--reply-bytes", type=int, default=9 * 3 * 100 + 40, help="echo reply size")
    args = ap.parse_args()
    when = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}; {args.samples} queries per "
          f"configuration; reply {args.reply_bytes} B; {when}", flush=True)  # fmt: skip
    keys = RunKeys(RUN_ID)
    procs: list[subprocess.Popen[bytes]] = []
    with sigterm_as_interrupt(), tempfile.TemporaryDirectory(prefix="bench_router_security_") as tmp_name:
        tmp = Path(tmp_name)
        try:
            routers: dict[str, subprocess.Popen[bytes]] = {}
            targets = []
            rules: dict[str, int] = {}
            for name, settings, echo_creds, probe_creds in configurations(args.acl_sizes, tmp):
                endpoint = free_loopback_endpoint()
                rules[name] = len(settings.get("access_control", {}).get("rules", []))
                (tmp / f"{name}.json").write_text(json.dumps(settings))
                router = spawn(["-c", ROUTER, endpoint, str(tmp / f"{name}.json")], tmp / f"router-{name}.log")
                procs.append(router)
                if not wait_file(tmp / f"router-{name}.log", router, 30.0, "READY"):
                    raise SystemExit(f"router {name} did not start:\n{(tmp / f'router-{name}.log').read_text()}")
                routers[name] = router
                echo_args = ["-c", ECHO, endpoint, str(echo_creds or ""), keys.look_pattern, str(args.reply_bytes)]
                procs.append(spawn(echo_args, tmp / f"echo-{name}.log"))
                targets.append((name, endpoint, str(probe_creds or "")))
            probe_log = tmp / "probe.log"
            probe_cmd = [sys.executable, "-c", PROBE, json.dumps(targets), keys.look(0), str(args.samples),
                         str(max(100, args.samples // 10))]  # fmt: skip
            with probe_log.open("wb") as log:
                probe = subprocess.Popen(
                    probe_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, start_new_session=True
                )
            procs.append(probe)
            assert probe.stdin is not None
            assert probe.stdout is not None
            if probe.stdout.readline().strip() != b"READY":
                raise SystemExit(f"the prober did not start:\n{probe_log.read_text()}")
            cpu0 = {name: cpu_s(r.pid) or 0.0 for name, r in routers.items()}
            t0 = time.monotonic()
            probe.stdin.write(b"go\n")
            probe.stdin.flush()
            rtt = json.loads(probe.stdout.readline())
            wall_s = time.monotonic() - t0
            cpu1 = {name: cpu_s(r.pid) or 0.0 for name, r in routers.items()}
            probe.wait(timeout=30.0)
        finally:
            for p in reversed(procs):
                stop(p)
    warm = max(100, args.samples // 10)
    plain_p50 = pct(rtt["plain"], 0.5)
    print(f"{'config':>9} {'rules':>5} {'queries':>7} {'p50 us':>7} {'p99 us':>7} {'p50 / plain':>11} "
          f"{'router CPU us/query':>19}")  # fmt: skip
    rows = []
    for name, values in rtt.items():
        r = {
            "config": name,
            "acl_rules": rules[name],
            "queries": len(values),
            "p50_us": 1e6 * pct(values, 0.5),
            "p99_us": 1e6 * pct(values, 0.99),
            "p50_over_plain": pct(values, 0.5) / plain_p50,
            # The CPU window holds the warm-up queries too.
            "router_cpu_us_per_query": 1e6 * (cpu1[name] - cpu0[name]) / (len(values) + warm),
            "wall_s": wall_s,
        }
        rows.append(r)
        print(f"{name:>9} {r['acl_rules']:>5} {r['queries']:>7} {r['p50_us']:>7.0f} {r['p99_us']:>7.0f} "
              f"{r['p50_over_plain']:>11.2f} {r['router_cpu_us_per_query']:>19.0f}")  # fmt: skip
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    run_main(main)
