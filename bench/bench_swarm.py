"""The running swarm: Look round trips from robot processes, throughput, CPU, memory, readiness.

    .venv/bin/python bench/bench_swarm.py [--sizes 10 100 200] [--window 8] [--clock-scale 1] [--insecure]
                                          [--probe-nice 0] [--repeats 1]

For each N it runs the real thing, ``gather3d run --robots N`` (the seeded
``ball`` scenario, a world and N robot processes on an embedded router, no
observer; secured, i.e. usrpwd authentication and the run's access control,
unless ``--insecure``), kept cycling for ``--window`` seconds after the start
(``--until time-limit``), with ``--robot-stats`` so that every robot records
the round trip of each of its Look and Move queries.

Beside the swarm a prober process takes turns at a real Look and three bare queries:

- the Look goes where the robots' go, to the world's own router
  (``zenoh.json`` ``robots_connect``: one hop, the robot's process to the
  world's; the run's router when the run has none), as robot 0 (``keys.look(0)``,
  payload ``robot_id`` 0), logged in with ``RUN_DIR/secrets/robot-0.json``
  when the run has credentials: holding robot 0's credentials is being robot
  0, and robot 0's own keys are the only Look key the access control lets a
  robot ask. It starts once the swarm has gathered (or half-way through the
  window), and robot 0's own process is frozen (SIGSTOP, for at most 4 s,
  well within the run's ``--unreachable-s``, 10 s) while it probes, so that the prober is robot 0
  alone (otherwise, with 100 robots not yet gathered, most of its Looks were
  refused ``moving``: robot 0's process was mid-move).
- the bare query (``bare``) goes to an echo server process that answers at
  once with a payload of the size of an N-robot snapshot (two client hops,
  like a Look, but no world behind it), through a **second, plain router**
  that this bench opens in its own process (no authentication, no access
  control), idle but for the prober. This is the baseline of issue 10's
  target, as measured since the issue was filed.
- the *one-hop* query (``direct``) goes to a third echo process whose own
  session is a router listening for the prober, as the world's is for the
  robots: the Look's path with an idle echo instead of the world.
- the query *beside the world* goes to a second echo process on the **run's
  own router**, loaded by the swarm and enforcing its access control: the
  echo and the prober's second session log in as the run's ``router``
  principal (``RUN_DIR/secrets/router.json``), the one row of the access
  control that allows any key of the run, so no rule is loosened for the
  bench; the echo answers on ``<run prefix>/bench/echo``, a key no robot
  asks. Look / beside is what the world adds; beside / bare what the loaded
  router adds. What the security alone costs is measured by
  ``bench/bench_authority.py``, on the robots' own Looks.
- after each Look, a *held* Look: the same query with Zenoh's default
  consolidation, whose reply Zenoh hands over only with the query's final
  (when the world's callback has returned): what robots waited before they
  asked with ``REQUEST_CONSOLIDATION``. Not matched to stages.

The run's world is started with ``GATHER3D_LOOK_TIMES`` (``world/look_timing.py``):
it timestamps every Look query (callback entered, world lock free, reply
sent, callback returned) on the machine's monotonic clock, which the prober
reads too, so each of the prober's Looks splits into stages: ``to_world``
(the router, the world's Zenoh thread and its waits for the GIL and a core),
``lock_wait``, ``handler`` and ``back`` (from the world's ``query.reply`` to
the prober holding it, its wait for a core included), and ``after_reply`` (the
rest of the callback). The prober asks the Look and both echoes as a robot asks
(``robot_agent/zenoh_link.py``: consolidation ``REQUEST_CONSOLIDATION``, the
first reply taken as it arrives, not held until the query's final, which
Zenoh sends when the callback returns).

The prober runs at the world's CPU priority (nice 0) unless ``--probe-nice``
says otherwise (lowered with :func:`transport.priority.lower_priority`,
autogroup included; ``19`` is the robots', ``ROBOT_NICE``): at the robots'
priority each of its round trips is mostly its own wait for a core, behind
every other process of the machine, which hides what the path costs (and
before robots lowered their autogroups, a prober at "nice 19" had in fact
the world's share). The robots' own Looks, waits included, are the first
columns. While the run goes the bench
samples, from ``/proc``, the world's and the orchestrator's (the embedded
router's) CPU time, their waits for a core (``schedstat``: the mean wait each
time one of their threads was given a core) and every robot's memory
(resident, proportional share, private).

Prints per run one table row, a line of the other queries, the held
Look's p50, the stage p50s, router CPU, waits for a core and the load average;
with ``--repeats K`` (K runs of each N, one after the other) a line of the
medians over the K runs, each ratio the median of the runs' own ratios (the
bare query's own p50 moves by a factor 1.5-2 from run to run on a machine
that 100 robot processes load, so one run's ratio says little); and at the
end one JSON line per run:
Look p50/p99 as the robots measured them (this includes each robot's own wait
for a core: with 100 Python robots on two cores they queue for the CPU), the
prober's bare query and Look p50s and their ratio, swarm cycles per second
(whole cycles in the event log over the run), world CPU (share of one core),
robot memory (median RSS, PSS, private), the time until N robots were ready,
and whether and when the swarm gathered. Asserts nothing. Run on a quiet
machine for figures worth quoting. Every process it starts is stopped on the
way out (Ctrl-C and SIGTERM included).
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import os
import signal
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from procs import (
    core_wait_ms,
    cpu_s,
    pct,
    run_main,
    run_queue_wait,
    sigterm_as_interrupt,
    spawn,
    stop,
    stop_run,
    wait_event,
)

from gather3d.eventlog import EVENTS_FILE
from gather3d.keys import RunKeys
from orchestrator.zenoh_run import ROBOT_NICE
from transport.security import ROUTER, SECRETS_DIR
from transport.session import free_loopback_endpoint, open_session, router_spec
from world.look_timing import FIELDS, LOOK_TIMES_ENV

REPO = Path(__file__).resolve().parents[1]
ECHO_KEY = "bench/echo"

ECHO = r"""
import signal, struct, sys, threading, time
from pathlib import Path
from transport.session import SessionSpec, open_session, router_spec
endpoint, credentials, key, size, mode = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
pad = b"x" * max(0, size - 8)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
if mode == "router":  # listening for the prober itself, as the world's router does for the robots
    spec = router_spec([endpoint])
else:
    spec = SessionSpec(mode="client", connect=(endpoint,), credentials=Path(credentials) if credentials else None)
def answer(query):  # the reply starts with the query's arrival time, on the machine's monotonic clock
    query.reply(query.key_expr, struct.pack("<d", time.monotonic()) + pad)
with open_session(spec) as session:
    q = session.declare_queryable(key, answer)
    token = session.liveliness().declare_token(key + "/alive")
    stop.wait()
"""

PROBE = r"""
import json, os, struct, sys, threading, time
from pathlib import Path
import zenoh
from gather3d import messages
from robot_agent.zenoh_link import REQUEST_CONSOLIDATION
from transport.priority import lower_priority
from transport.session import SessionSpec, open_session
run_endpoint, credentials, router_credentials, bare_endpoint, echo_key, run_echo_key, look_key = sys.argv[1:8]
duration_s, period_s = float(sys.argv[8]), float(sys.argv[9])
robots_endpoint, direct_endpoint = sys.argv[11], sys.argv[12]
lower_priority(int(sys.argv[10]))  # the robots' priority: every round trip waits for a core alike
def spec(endpoint, creds):
    return SessionSpec(mode="client", connect=(endpoint,), credentials=Path(creds) if creds else None)
def ask(session, key, payload, consolidation=REQUEST_CONSOLIDATION):  # as a robot asks (robot_agent/zenoh_link.py)
    return next(iter(session.get(key, payload=payload, timeout=5.0, consolidation=consolidation)), None)
with (open_session(spec(robots_endpoint, credentials)) as run, open_session(spec(bare_endpoint, "")) as plain,
      open_session(spec(run_endpoint, router_credentials)) as beside,
      open_session(spec(direct_endpoint, "")) as direct):
    for session, key in ((plain, echo_key), (beside, run_echo_key), (direct, echo_key)):
        seen = threading.Event()
        sub = session.liveliness().declare_subscriber(key + "/alive", lambda s: seen.set(), history=True)
        seen.wait(20.0)
        sub.undeclare()
    bare, beside_s, looks, look_times, refused, reasons, held = [], [], [], [], 0, {}, []
    direct_s, bare_way, beside_way, direct_way = [], [], [], []  # (to the echo, back) of each bare query
    msg_id = 10**9
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        echoes = ((plain, echo_key, bare, bare_way), (beside, run_echo_key, beside_s, beside_way),
                  (direct, echo_key, direct_s, direct_way))
        for session, key, into, way in echoes:
            sent = time.monotonic()
            t0 = time.perf_counter()
            reply = ask(session, key, b"ping")
            if reply is not None and reply.ok is not None:
                into.append(time.perf_counter() - t0)
                arrived = struct.unpack("<d", reply.ok.payload.to_bytes()[:8])[0]
                way.append((arrived - sent, time.monotonic() - arrived))
            time.sleep(period_s)
        msg_id += 1
        look = messages.encode("look", robot_id=0, msg_id=msg_id)
        sent = time.monotonic()
        t0 = time.perf_counter()
        reply = ask(run, look_key, look)
        if reply is not None and reply.ok is not None:
            looks.append(time.perf_counter() - t0)
            look_times.append((sent, time.monotonic()))
        else:
            refused += 1
            why = "no reply"
            if reply is not None:
                try:
                    why = messages.decode(bytes(reply.err.payload)).get("code", "?")
                except Exception:  # Zenoh's own "Timeout" error is no message of the world's
                    why = bytes(reply.err.payload)[:40].decode("utf-8", "replace")
            reasons[why] = reasons.get(why, 0) + 1
        time.sleep(period_s)
        msg_id += 1  # the same Look with Zenoh's default consolidation: its reply is held until the final
        t0 = time.perf_counter()
        reply = ask(run, look_key, messages.encode("look", robot_id=0, msg_id=msg_id), zenoh.ConsolidationMode.AUTO)
        if reply is not None and reply.ok is not None:
            held.append(time.perf_counter() - t0)
        time.sleep(period_s)
print(json.dumps({"bare": bare, "beside": beside_s, "bare_way": bare_way, "beside_way": beside_way,
                  "direct": direct_s, "direct_way": direct_way,
                  "looks": looks, "look_times": look_times, "refused": refused, "held": held,
                  "reasons": reasons}))
"""


def look_stages(look_times: list[list[float]], world: dict[str, list[float]]) -> dict[str, list[float]]:
    """The prober's Looks split at the world's timestamps (``world/look_timing.py``), each matched to the
    world's record of robot 0's Look that arrived between its send and its reply: ``to_world`` (the
    router, the world's Zenoh thread and its wait for the GIL), ``lock_wait``, ``handler`` (the
    handler's work under the lock), ``back`` (from ``query.reply`` to the prober holding the reply:
    its way, and the prober's wait for a core) and, beside the path, ``after_reply`` (the rest of
    the callback, which only the reply's *final* waits for: a robot takes the first reply)."""
    columns = zip(*(world[f] for f in FIELDS), strict=True)
    records = sorted((a, lk, rp, d) for rid, a, lk, rp, d, move in columns if rid == 0 and not move)
    arrivals = [r[0] for r in records]
    stages: dict[str, list[float]] = {k: [] for k in ("to_world", "lock_wait", "handler", "after_reply", "back")}
    for sent, received in look_times:
        i = bisect.bisect_left(arrivals, sent)
        if i == len(records) or records[i][0] > received:
            continue
        arrived, locked, replied, done = records[i]
        for k, v in zip(stages, (arrived - sent, locked - arrived, replied - locked, done - replied,
                                 received - replied), strict=True):  # fmt: skip
            stages[k].append(v)
    return stages


def proc_rss_mb(pid: int) -> tuple[float, float, float] | None:
    """(VmRSS, Pss, RssAnon) in MB: resident memory, its fair share (shared pages split
    among the processes mapping them: the robots share numpy's and zenoh's libraries),
    and the private part."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
        rollup = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
    except OSError:
        return None
    kb = {ln.split(":")[0]: int(ln.split()[1]) for ln in lines if ln.startswith(("VmRSS", "RssAnon"))}
    pss = next((int(ln.split()[1]) for ln in rollup if ln.startswith("Pss:")), 0)
    return kb.get("VmRSS", 0) / 1024.0, pss / 1024.0, kb.get("RssAnon", 0) / 1024.0


def cpu_share(samples: list[tuple[float, float]]) -> float:
    """CPU seconds per wall second between the first and the last (wall, cpu s) sample; NaN if too few."""
    if len(samples) < 2:
        return float("nan")
    (t0, c0), (t1, c1) = samples[0], samples[-1]
    return (c1 - c0) / (t1 - t0) if t1 > t0 else float("nan")


def bench_one(
    n: int, *, window_s: float, clock_scale: float, insecure: bool, probe_nice: int, bare_endpoint: str, tmp: Path
) -> dict[str, Any]:
    out = tmp / f"swarm-{n}"
    run_args = ["-m", "orchestrator", "run", "--robots", str(n), "--scenario", "ball", "--seed", "1",
                "--until", "time-limit", "--time-limit", str(window_s), "--robot-stats", "--quiet", "--no-observer",
                "--clock-scale", str(clock_scale), "--out", str(out)]  # fmt: skip
    if insecure:
        run_args.append("--insecure")
    run: subprocess.Popen[bytes] | None = None
    helpers: list[subprocess.Popen[bytes]] = []
    samples: list[tuple[float, float]] = []  # (wall, world cpu s)
    rss: list[tuple[float, float, float]] = []
    router_cpu: list[tuple[float, float]] = []  # (wall, orchestrator + embedded router cpu s)
    frozen: int | None = None
    # The world's and the router's waits for a core over the probe: (s, times scheduled) each.
    queue_before: tuple[dict[int, tuple[float, int]] | None, ...] = (None, None)
    queue_after = queue_before
    world_times = tmp / f"look-times-{n}.json"
    try:
        run = spawn(run_args, tmp / f"run-{n}.log", env={LOOK_TIMES_ENV: str(world_times)})
        if not wait_event(out / EVENTS_FILE, run, 60.0 + 0.5 * n, "run_start"):
            raise SystemExit(f"N={n}: the run did not start:\n{(tmp / f'run-{n}.log').read_text()[-3000:]}")
        attach = json.loads((out / "zenoh.json").read_text())
        pids = json.loads((out / "processes.json").read_text())
        keys = RunKeys(attach["run_id"])
        secured = "credentials_dir" in attach
        credentials = str(Path(attach["credentials_dir"]) / "robot-0.json") if secured else ""
        # The echo beside the world, on the run's own router: logged in as the run's `router` principal,
        # the only one whose access-control row allows any key of the run (no rule is loosened for it).
        router_credentials = str(out / SECRETS_DIR / f"{ROUTER}.json") if secured else ""
        run_echo_key = f"{keys.prefix}/{ECHO_KEY}"
        snapshot_bytes = 8 * 3 * n + 40  # the packed snapshot: float64s
        echo_args = ["-c", ECHO, bare_endpoint, "", ECHO_KEY, str(snapshot_bytes), "client"]
        helpers.append(spawn(echo_args, tmp / f"echo-{n}.log"))
        direct_endpoint = free_loopback_endpoint()
        direct_args = ["-c", ECHO, direct_endpoint, "", ECHO_KEY, str(snapshot_bytes), "router"]
        helpers.append(spawn(direct_args, tmp / f"echo-direct-{n}.log"))
        beside_args = ["-c", ECHO, attach["connect"], router_credentials, run_echo_key, str(snapshot_bytes), "client"]
        helpers.append(spawn(beside_args, tmp / f"echo-beside-{n}.log"))
        t_start = time.monotonic()
        # The prober's Looks (as robot 0) would keep the world from judging robot 0's cycles:
        # it starts once the swarm has gathered (or half-way through the window).
        wait_event(out / EVENTS_FILE, run, window_s / 2.0, "gathered")
        # Robot 0's own process is frozen (SIGSTOP) while the prober is robot 0, so that the two do not
        # take turns (a Look of one refused "moving" while the other's move runs); for at most 4 s,
        # well within the run's unreachable_s (10 s) after which a silent robot counts as crashed.
        probe_s = min(4.0, max(1.0, window_s - (time.monotonic() - t_start) - 1.5))
        robot_0 = pids["robot-0"]
        os.kill(robot_0, signal.SIGSTOP)
        frozen = robot_0
        probe_args = ["-c", PROBE, attach["connect"], credentials, router_credentials, bare_endpoint, ECHO_KEY,
                      run_echo_key, keys.look(0), str(probe_s), "0.005", str(probe_nice),
                      attach.get("robots_connect") or attach["connect"], direct_endpoint]  # fmt: skip
        world_pid = pids["world"]
        queue_before = run_queue_wait(world_pid), run_queue_wait(run.pid)
        probe = spawn(probe_args, tmp / f"probe-{n}.log")
        helpers.append(probe)
        robot_pids = [pid for name, pid in pids.items() if name.startswith("robot-")]
        while run.poll() is None:
            if frozen is not None:  # the prober runs: the waits so far (a process gone keeps its last)
                now = run_queue_wait(world_pid), run_queue_wait(run.pid)
                queue_after = tuple(a if a is not None else b for a, b in zip(now, queue_after, strict=True))
            if frozen is not None and probe.poll() is not None:
                os.kill(frozen, signal.SIGCONT)  # the prober is done: robot 0 is itself again
                frozen = None
            cpu, router = cpu_s(world_pid), cpu_s(run.pid)
            if cpu is not None:
                samples.append((time.monotonic(), cpu))
            if router is not None:
                router_cpu.append((time.monotonic(), router))
            if len(rss) < n and len(samples) >= 4:  # once, mid-run
                rss = [r for r in (proc_rss_mb(p) for p in robot_pids) if r is not None]
            time.sleep(0.25)
        probe.wait(timeout=30.0)
        probed = json.loads((tmp / f"probe-{n}.log").read_text().strip().splitlines()[-1])
        bare, beside, probe_looks = probed["bare"], probed["beside"], probed["looks"]
    finally:
        if frozen is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(frozen, signal.SIGCONT)
        for h in helpers:
            stop(h)
        if run is not None:
            stop_run(run, out)
    summary = json.loads((out / "summary.json").read_text())
    looks: list[float] = []
    for f in sorted((out / "stats").glob("robot-*.json")):
        looks.extend(json.loads(f.read_text())["look_rtt_s"])
    stages = look_stages(probed["look_times"], json.loads(world_times.read_text())) if world_times.exists() else {}
    cycles = sum(summary["cycles_per_robot"])
    run_t = summary["run_t_s"] or float("nan")
    return {
        "n": n,
        "look_p50_ms": 1e3 * pct(looks, 0.50),
        "look_p99_ms": 1e3 * pct(looks, 0.99),
        "looks": len(looks),
        "probe_look_p50_ms": 1e3 * pct(probe_looks, 0.50),
        "probe_look_p99_ms": 1e3 * pct(probe_looks, 0.99),
        "bare_p50_ms": 1e3 * pct(bare, 0.50),
        "bare_p99_ms": 1e3 * pct(bare, 0.99),
        "bare_queries": len(bare),
        "beside_p50_ms": 1e3 * pct(beside, 0.50),
        "direct_p50_ms": 1e3 * pct(probed["direct"], 0.50),
        "direct_to_echo_p50_ms": 1e3 * pct([w[0] for w in probed["direct_way"]], 0.5),
        "direct_back_p50_ms": 1e3 * pct([w[1] for w in probed["direct_way"]], 0.5),
        "look_over_direct_p50": pct(probe_looks, 0.5) / pct(probed["direct"], 0.5)
        if probed["direct"]
        else float("nan"),
        "look_hops": "world's router" if "robots_connect" in attach else "run's router",
        "beside_p99_ms": 1e3 * pct(beside, 0.99),
        "held_look_p50_ms": 1e3 * pct(probed["held"], 0.50),
        "look_over_beside_p50": pct(probe_looks, 0.5) / pct(beside, 0.5) if beside else float("nan"),
        "stage_p50_ms": {k: 1e3 * pct(v, 0.5) for k, v in stages.items()},
        "beside_to_echo_p50_ms": 1e3 * pct([w[0] for w in probed["beside_way"]], 0.5),
        "beside_back_p50_ms": 1e3 * pct([w[1] for w in probed["beside_way"]], 0.5),
        "bare_to_echo_p50_ms": 1e3 * pct([w[0] for w in probed["bare_way"]], 0.5),
        "bare_back_p50_ms": 1e3 * pct([w[1] for w in probed["bare_way"]], 0.5),
        "stages_matched": len(stages.get("back", [])),
        "probe_looks": len(probe_looks),
        "probe_refused": probed["refused"],
        "probe_refusal_codes": probed["reasons"],
        "probe_look_over_bare_p50": pct(probe_looks, 0.5) / pct(bare, 0.5) if bare else float("nan"),
        "cycles_per_s": cycles / run_t,
        "world_cpu_share": cpu_share(samples),
        "world_core_wait_ms_per_slice": core_wait_ms(queue_before[0], queue_after[0]),
        "router_core_wait_ms_per_slice": core_wait_ms(queue_before[1], queue_after[1]),
        "router_cpu_share": cpu_share(router_cpu),
        "load_average_end": os.getloadavg()[0],
        "robot_rss_mb_median": statistics.median(r[0] for r in rss) if rss else float("nan"),
        "robot_pss_mb_median": statistics.median(r[1] for r in rss) if rss else float("nan"),
        "robot_private_mb_median": statistics.median(r[2] for r in rss) if rss else float("nan"),
        "ready_s": summary["orchestrator"]["ready_s"],
        "gathered": summary["gathered"],
        "gathered_t_s": summary["gathered_t_s"],
        "epochs": summary["epochs"],
        "rejected": summary["rejected_total"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 200])
    ap.add_argument("--window", type=float, default=8.0, help="seconds each swarm runs after its start")
    ap.add_argument("--clock-scale", type=float, default=1.0, help="robots' waits (0: none)")
    ap.add_argument("--insecure", action="store_true", help="runs without authentication and access control")
    probe_help = f"the prober's CPU priority (default: the world's, %(default)s; {ROBOT_NICE}: the robots')"
    ap.add_argument("--probe-nice", type=int, default=0, help=probe_help)
    ap.add_argument("--repeats", type=int, default=1, help="runs per N, then their medians (default: %(default)s)")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}; window {args.window} s; "
          f"clock scale {args.clock_scale}; {'insecure' if args.insecure else 'secured'} runs; "
          f"prober at nice {args.probe_nice}")  # fmt: skip
    cols = ["N", "look p50", "p99", "bare p50", "p99", "probe look", "ratio", "cyc/s", "world cpu", "rss MB",
            "pss MB", "priv MB", "ready s", "gathered"]  # fmt: skip
    widths = [4, 9, 8, 9, 8, 10, 6, 7, 9, 7, 7, 7, 7, 9]
    head = " ".join(f"{c:>{w}}" for c, w in zip(cols, widths, strict=True))
    print(head)
    rows = []
    bare_endpoint = free_loopback_endpoint()
    with (
        sigterm_as_interrupt(),
        tempfile.TemporaryDirectory(prefix="bench_swarm_") as tmp,
        open_session(router_spec([bare_endpoint])),  # the plain router of the bare-query baseline
    ):
        for n in args.sizes:
            of_n = []
            for repeat in range(args.repeats):
                (Path(tmp) / f"repeat-{repeat}").mkdir(exist_ok=True)
                r = bench_one(n, window_s=args.window, clock_scale=args.clock_scale, insecure=args.insecure,
                              probe_nice=args.probe_nice, bare_endpoint=bare_endpoint,
                              tmp=Path(tmp) / f"repeat-{repeat}")  # fmt: skip
                print_row(r, widths)
                of_n.append(r)
            if args.repeats > 1:
                print_medians(of_n)
            rows.extend(of_n)
    for r in rows:
        print(json.dumps(r))
    return 0


def print_medians(runs: list[dict[str, Any]]) -> None:
    """One line: the medians over the runs of one N, each ratio the median of the runs' own ratios."""

    def med(key: str) -> float:
        return statistics.median(r[key] for r in runs)

    ratios = ", ".join(f"{r['probe_look_over_bare_p50']:.2f}" for r in runs)

    print(
        f"  N={runs[0]['n']}, median of {len(runs)} runs: prober's look p50 {med('probe_look_p50_ms'):.2f} ms, "
        f"bare {med('bare_p50_ms'):.2f} ms, look / bare {med('probe_look_over_bare_p50'):.2f} "
        f"(runs {ratios}); one-hop echo "
        f"{med('direct_p50_ms'):.2f} ms, look / it {med('look_over_direct_p50'):.2f}; robots' own look p50 "
        f"{med('look_p50_ms'):.2f} ms; {med('cycles_per_s'):.0f} cycles/s; world cpu "
        f"{100 * med('world_cpu_share'):.0f}%, run's router {100 * med('router_cpu_share'):.0f}%; robot private "
        f"{med('robot_private_mb_median'):.2f} MB",
        flush=True,
    )


def print_row(r: dict[str, Any], widths: list[int]) -> None:
    """The table row of one run, and its line of the other queries, stages, CPU and waits."""
    n = r["n"]
    g = f"{r['gathered_t_s']:.2f}s" if r["gathered"] else "no"
    mem = " ".join(f"{r[k]:>7.1f}" for k in ("robot_rss_mb_median", "robot_pss_mb_median", "robot_private_mb_median"))
    cells = [
        f"{n}",
        f"{r['look_p50_ms']:.2f}ms",
        f"{r['look_p99_ms']:.1f}ms",
        f"{r['bare_p50_ms']:.2f}ms",
        f"{r['bare_p99_ms']:.1f}ms",
        f"{r['probe_look_p50_ms']:.2f}ms",
        f"{r['probe_look_over_bare_p50']:.2f}",
        f"{r['cycles_per_s']:.0f}",
        f"{100 * r['world_cpu_share']:.0f}%",
        *mem.split(),
        f"{r['ready_s']:.1f}",
        g,
    ]
    print(" ".join(f"{c:>{w}}" for c, w in zip(cells, widths, strict=True)), flush=True)
    split = ", ".join(f"{k} {v:.2f}" for k, v in r["stage_p50_ms"].items())
    print(
        f"     echo beside the world p50 {r['beside_p50_ms']:.2f} ms (to it {r['beside_to_echo_p50_ms']:.2f}, "
        f"back {r['beside_back_p50_ms']:.2f}; bare: to {r['bare_to_echo_p50_ms']:.2f}, back "
        f"{r['bare_back_p50_ms']:.2f}; look / it "
        f"{r['look_over_beside_p50']:.2f}); one-hop echo p50 {r['direct_p50_ms']:.2f} ms (to it "
        f"{r['direct_to_echo_p50_ms']:.2f}, back {r['direct_back_p50_ms']:.2f}; look / it "
        f"{r['look_over_direct_p50']:.2f}); the look through the {r['look_hops']}; "
        f"look held to its final p50 {r['held_look_p50_ms']:.2f} ms; "
        f"look stage p50s (ms, {r['stages_matched']} looks): {split}; "
        f"router cpu {100 * r['router_cpu_share']:.0f}%; wait for a core: world "
        f"{r['world_core_wait_ms_per_slice']:.2f} ms, router "
        f"{r['router_core_wait_ms_per_slice']:.2f} ms a time; "
        f"load {r['load_average_end']:.1f}",
        flush=True,
    )


if __name__ == "__main__":
    run_main(main)
