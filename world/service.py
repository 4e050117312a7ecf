"""``python -m world``: the world process of one run, serving :class:`~world.core.WorldCore` over Zenoh.

Declares the queryables ``keys.look_pattern`` and ``keys.move_pattern`` (one
each for every robot's own key: the robot is the one its key names, see
:func:`gather3d.keys.parse_robot_id`) and ``keys.world_control``, the
publishers (``move_end`` per robot and ``keys.control`` with congestion
control BLOCK; ``keys.world_events`` with DROP, and only while someone subscribes), a
liveliness subscriber on ``keys.robot_alive_pattern`` (joins and crashes) and
one on ``keys.orchestrator_alive`` (``gather3d run`` gone: the run ends,
``orchestrator_lost``), then the world's own liveliness token
``keys.world_alive``: the sign it is ready. With access control on (``transport/security.py``) only the world may
declare these queryables and publish on these keys, and robot k may ask
only on its own keys.

For processes started elsewhere (``gather3d world``, docs in
``deploy/README.md``) it also serves ``keys.world_config`` (the run's
configuration: other hosts need no copy of ``config.json``), ``keys.claim``
(robot ids for robot hosts, :class:`world.id_claims.ClaimDesk`; with
``--secrets`` the reply carries the robot's credentials) and
``keys.world_log`` (the event log by offset). After the run ends it goes on
serving the log for up to ``--linger`` seconds (until it has been read to its
end), robots already gone: ``gather3d drive`` reads it from another host.
``--resume`` continues a run whose world died: the state is rebuilt from the
log in ``--out`` (:mod:`world.resume`), which it appends to. ``--lifetime
own`` makes the process independent of its parent (started from a login
shell, a container); ``parent`` (the default, for ``gather3d run``'s
children) stops it when its parent dies, the run's end being ``orchestrator_lost``.

``--robots-listen ENDPOINT`` makes the world's session the robots' router as
well (``gather3d run`` does so on one machine): a router of the run listening
on ``ENDPOINT`` and linked to ``--connect`` like any router of the run, its
``--credentials`` the run's ``router`` login. With them it authenticates the
robots against ``OUT/secrets`` and enforces the run's access control
(:func:`transport.security.acl_settings`, the same table as every router of
the run). A robot's Look and Move then cross no third process: measured at
100 robots, a Look p50 0.65 ms against 1.31 ms through the run's router
(with the scheduler's wake-ups cut too, docs/performance.md).

Threads: Zenoh's threads run the callbacks; one scheduler thread sleeps on
:attr:`WorldCore.wake` until the next move end, planned crash or state tick;
the main thread only waits for a stop (a ``stop`` command, SIGINT, SIGTERM).
Exit status 0 after a stop, 2 on a bad configuration or an unreachable router.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from gather3d import messages
from gather3d.config import RunConfig
from gather3d.errors import ConfigError, Gather3dError
from gather3d.eventlog import EVENTS_FILE, has_log
from gather3d.keys import RunKeys
from transport.lifecycle import StopEvent, add_lifetime_arg, stop_event
from transport.router import run_security
from transport.security import RunSecrets
from transport.session import SessionSpec, add_session_args, fleet_settings, open_session, router_spec, spec_from_args
from world.core import Respond, WorldCore
from world.id_claims import ClaimDesk, config_reply, log_chunk
from world.look_timing import timer_from_env
from world.resume import resume_core

CLAIMS_FILE = "id_claims.json"
VANISHED_GRACE_S = 10.0
"""How long after a restart the world waits for the tokens of the robots still alive before it crashes
those it has not seen (:func:`_crash_the_vanished`)."""
VANISHED_QUERY_S = 10.0
"""How long the router's list of robot tokens is waited for, at most (the answer ends the wait)."""
LOG_READ_GRACE_S = 5.0
"""How long the world lingers after its log was read to the end (a lost reply is asked again)."""

log = logging.getLogger("world")


class ZenohSink:
    """The world's publications on an open session (see :class:`world.core.Sink`), encoded here."""

    live = True

    def __init__(self, session: zenoh.Session, keys: RunKeys) -> None:
        self._session = session
        self._keys = keys
        self._move_end: dict[int, Any] = {}
        self._control = session.declare_publisher(keys.control, congestion_control=zenoh.CongestionControl.BLOCK)
        self._events = session.declare_publisher(keys.world_events, congestion_control=zenoh.CongestionControl.DROP)
        self._started_token: Any = None

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        fields: dict[str, Any] = {"robot_id": robot_id, "msg_id": msg_id}
        if crashed:
            fields["crashed"] = True
        pub = self._move_end.get(robot_id)
        if pub is None:
            pub = self._session.declare_publisher(
                self._keys.move_end(robot_id), congestion_control=zenoh.CongestionControl.BLOCK
            )
            self._move_end[robot_id] = pub
        pub.put(messages.encode("move_end", **fields))

    def control(self, command: str) -> None:
        if command == "start":
            self.mark_started()
        self._control.put(messages.encode("control", command=command))

    def mark_started(self) -> None:
        """Declare ``keys.run_started`` (once): the run has started, for robots that subscribe late."""
        if self._started_token is None:
            self._started_token = self._session.liveliness().declare_token(self._keys.run_started)

    def event(self, event: dict[str, Any]) -> None:
        # Nobody subscribed (no observer): no encoding, no put. (The stubs say bool; it is a MatchingStatus.)
        status: Any = self._events.matching_status
        if getattr(status, "matching", status):
            self._events.put(messages.encode("event", event=event))


def _payload(query: zenoh.Query) -> bytes:
    """The query's payload (empty when it has none, or it cannot be read: the handler refuses it)."""
    try:
        return query.payload.to_bytes() if query.payload is not None else b""
    except Exception:
        return b""


def _responder(query: zenoh.Query) -> Respond:
    """``respond(ok, data)`` for ``query``: its reply, or its error reply."""

    def respond(ok: bool, data: bytes) -> None:
        if ok:
            query.reply(query.key_expr, data)
        else:
            query.reply_err(data)

    return respond


def _serve(handler: Callable[[bytes, Respond], None]) -> Callable[[zenoh.Query], None]:
    """A queryable callback answering with ``handler``."""

    def serve(query: zenoh.Query) -> None:
        try:
            handler(_payload(query), _responder(query))
        except Exception:  # the core answers its own errors; this is the last guard of Zenoh's thread
            log.exception("error while serving %s", query.key_expr)

    return serve


def _serve_robot(
    robot_key: Callable[[int], str], n_robots: int, handler: Callable[[int | None, bytes, Respond], None]
) -> Callable[[zenoh.Query], None]:
    """A queryable callback for ``.../robot/*/<leaf>``: the robot named by the query's key (``robot_key(k)``
    is robot k's key; None for a key naming no robot of the run) and its payload to ``handler``.

    The robot is looked up in a table of the run's keys made here once, not parsed per query: robot k's
    own key, for the canonical ids below ``n_robots`` that :meth:`~gather3d.keys.RunKeys.robot_id_of`
    accepts; any other key is None (a leading zero, robot ``n_robots``, and a wildcard leaf such as
    ``robot/0/*``, which the parse took for robot 0).
    A Look is served on Zenoh's thread in this one frame (issue 10: every Python step before the
    reply is on each robot's round trip)."""
    robot_of = {robot_key(k): k for k in range(n_robots)}

    def serve(query: zenoh.Query) -> None:
        try:
            handler(robot_of.get(str(query.key_expr)), _payload(query), _responder(query))
        except Exception:  # the core answers its own errors; this is the last guard of Zenoh's thread
            log.exception("error while serving %s", query.key_expr)

    return serve


def _scheduler(core: WorldCore) -> None:
    """Process move ends and planned crashes at their times, until the run ends."""
    while not core.stop_requested.is_set():
        with core.wake:
            wait_s = core.tick()
            if wait_s > 0.0 and not core.stop_requested.is_set():
                core.wake.wait(wait_s)


def _crash_the_vanished(core: WorldCore, session: zenoh.Session, keys: RunKeys, seen: Callable[[], set[int]]) -> None:
    """A restarted world, :data:`VANISHED_GRACE_S` after it came up: robots that had joined, are alive
    in the log, and whose token it has not seen since (``seen``: the tokens its liveliness
    subscriber reported, history included, and those the router lists now) died while no world was
    up (nobody saw their token vanish): they crash (cause ``killed``), as they would have.

    Why a grace and two sources: measured, one liveliness ``get`` right after the restart listed 2 of
    4 live robots' tokens on a loaded machine. If no token at all was seen, nobody is crashed: a
    live robot must never be declared dead."""
    present = seen()
    try:
        for reply in session.liveliness().get(keys.robot_alive_pattern, timeout=VANISHED_QUERY_S):
            if reply.ok is not None:
                robot_id = keys.robot_id_of(str(reply.ok.key_expr), n_robots=core.model.n_robots)
                if robot_id is not None:
                    present.add(robot_id)
    except zenoh.ZError as exc:
        log.warning("could not list the robots' tokens after the restart: %s", exc)
        return
    if not present:
        # No token at all: every robot dead, or a router that did not answer; which, nobody can tell.
        log.warning("no robot token after the restart: crashing nobody")
        return
    log.warning("after the restart: %d robot token(s) present", len(present))
    with core.lock:
        joined, alive = core.model.joined, core.model.alive
    for robot_id in range(core.model.n_robots):
        if joined[robot_id] and alive[robot_id] and robot_id not in present:
            log.warning("robot %d died while no world was up", robot_id)
            core.crash_now(robot_id)  # the grace was the wait above: no second one


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m world", description="The world process of a gather3d run.")
    p.add_argument("--config", type=Path, required=True, help="the run's config.json (RunConfig)")
    p.add_argument("--out", type=Path, required=True, help="the run directory: events.msgpack is written there")
    p.add_argument(
        "--secrets",
        type=Path,
        default=None,
        metavar="DIR",
        help="the run's secrets directory (gather3d credentials): a claimed robot gets its credentials from it",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="after the run ends, keep serving the event log this long, or until it is read to its end (default: 0)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run whose event log is in --out (its world died): the state is rebuilt from the "
        "log, which is appended to (docs/world.md, World restart)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument(
        "--robots-listen",
        default=None,
        metavar="ENDPOINT",
        help="be the robots' router too: listen on ENDPOINT for their sessions, linked to --connect as a router "
        "of the run (with --credentials, the run's router.json: the robots log in with OUT/secrets and the "
        "run's access control applies)",
    )
    add_lifetime_arg(p)
    add_session_args(p)
    return p


def session_spec(args: argparse.Namespace, config: RunConfig) -> SessionSpec:
    """The world's session: as the Zenoh flags say, or, with ``--robots-listen``, a router of the run
    that the robots connect to (ConfigError on flags that contradict it or on missing secrets)."""
    spec = spec_from_args(args)
    if args.robots_listen is None:
        return spec
    if spec.mode != "client" or spec.listen:
        raise ConfigError("--robots-listen makes the world a router listening there: drop --zenoh-mode and --listen")
    if not spec.connect:
        raise ConfigError("--robots-listen needs --connect ENDPOINT: the run's router, which the world links to")
    extra = fleet_settings(config.n_robots)
    if spec.credentials is not None:  # a secured run: the robots log in here, and the run's table applies
        extra.update(run_security(args.out, config=config))
    router = router_spec([args.robots_listen], **extra)
    return dataclasses.replace(spec, mode=router.mode, listen=router.listen, extra=router.extra)


def _serve_fixed(answer: Callable[[bytes], tuple[bool, bytes]]) -> Callable[[bytes, Respond], None]:
    """A handler for :func:`_serve` from a function of the payload to (ok, reply)."""

    def handler(payload: bytes, respond: Respond) -> None:
        respond(*answer(payload))

    return handler


def run(
    core: WorldCore,
    session: zenoh.Session,
    keys: RunKeys,
    stop: StopEvent,
    *,
    desk: ClaimDesk,
    events_path: Path,
    linger_s: float = 0.0,
    resumed: bool = False,
) -> None:
    """Declare everything on ``session``, announce readiness, serve until ``stop`` or the run's end,
    then serve the event log for up to ``linger_s`` more seconds (until it is read to its end).
    ``resumed``: a restarted world, which first crashes the robots that died while it was down."""
    log_read_to_end = threading.Event()
    seen: set[int] = set()  # robots whose token was seen (a restarted world crashes the others, later)
    seen_lock = threading.Lock()

    def seen_now() -> set[int]:
        with seen_lock:
            return set(seen)

    def on_token(sample: zenoh.Sample) -> None:
        robot_id = keys.robot_id_of(str(sample.key_expr), n_robots=core.model.n_robots)
        present = sample.kind != zenoh.SampleKind.DELETE
        if present and robot_id is not None:
            desk.joined(robot_id)
            with seen_lock:
                seen.add(robot_id)
        core.on_robot_token(robot_id, present=present)

    def on_orchestrator(sample: zenoh.Sample) -> None:
        core.on_orchestrator_token(present=sample.kind != zenoh.SampleKind.DELETE)

    def serve_log(payload: bytes) -> tuple[bool, bytes]:
        ok, reply = log_chunk(events_path, payload, complete=core.closed)
        if ok and messages.decode(reply)["complete"]:
            log_read_to_end.set()
        return ok, reply

    config = config_reply(core.config)
    n = core.model.n_robots
    timing = timer_from_env(core.lock)  # benchmarks only (world/look_timing.py)
    handle_look = core.handle_look if timing is None else timing[0].wrap(core.handle_look)
    handle_move = core.handle_move if timing is None else timing[0].wrap(core.handle_move, is_move=True)
    robot_facing: list[Any] = [
        session.declare_queryable(keys.look_pattern, _serve_robot(keys.look, n, handle_look)),
        session.declare_queryable(keys.move_pattern, _serve_robot(keys.move, n, handle_move)),
        session.declare_queryable(keys.claim, _serve(_serve_fixed(desk.handle))),
        session.liveliness().declare_subscriber(keys.robot_alive_pattern, on_token, history=True),
        session.liveliness().declare_subscriber(keys.orchestrator_alive, on_orchestrator, history=True),
    ]
    for_everyone: list[Any] = [
        session.declare_queryable(keys.world_control, _serve(core.handle_control)),
        session.declare_queryable(keys.world_config, _serve(_serve_fixed(lambda payload: (True, config)))),
        session.declare_queryable(keys.world_log, _serve(_serve_fixed(serve_log))),
    ]
    vanished: threading.Timer | None = None
    if resumed:
        vanished = threading.Timer(VANISHED_GRACE_S, _crash_the_vanished, args=(core, session, keys, seen_now))
        vanished.daemon = True
        vanished.start()
    scheduler = threading.Thread(target=_scheduler, args=(core,), name="world-scheduler", daemon=True)
    scheduler.start()
    token = session.liveliness().declare_token(keys.world_alive)
    log.info("world ready: %d robots, run %s", core.model.n_robots, keys.run_id)
    try:
        while not stop.is_set() and not core.stop_requested.is_set():
            stop.wait(0.2)
    finally:
        if vanished is not None:
            vanished.cancel()
        # A no-op when the run already ended (a stop command, the orchestrator's token gone).
        core.shutdown(reason="orchestrator_lost" if stop.parent_gone else "stopped")
        scheduler.join(timeout=5.0)
        token.undeclare()  # the robots still running see the world go
        for d in robot_facing:
            d.undeclare()
        if timing is not None:
            timing[0].write(timing[1])
        if linger_s > 0.0 and not stop.is_set():
            log.info("run ended: serving the event log for up to %.0f s", linger_s)
            deadline = time.monotonic() + linger_s
            while not (log_read_to_end.is_set() or stop.is_set()) and time.monotonic() < deadline:
                log_read_to_end.wait(0.2)
            # The last reply may be lost on its way (a reply is dropped when a link's queue is full):
            # the reader asks again, so serve a little longer.
            stop.wait(max(0.0, min(LOG_READ_GRACE_S, deadline - time.monotonic())))
        for d in for_everyone:
            d.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s world %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    stop = stop_event(watch_parent=args.lifetime == "parent")
    if not (args.linger >= 0.0):
        print(f"world: error: --linger must be >= 0, got {args.linger}", file=sys.stderr)
        return 2
    try:
        config = RunConfig.load(args.config)
        secrets = None if args.secrets is None else RunSecrets(directory=args.secrets, n_robots=config.n_robots)
        desk = ClaimDesk(config, secrets=secrets)
        if has_log(args.out) and not args.resume:  # the log is appended to: two runs in one would mix
            print(f"world: error: --out {args.out} already holds an event log ({EVENTS_FILE})", file=sys.stderr)
            return 2
        if args.resume and not (args.out / EVENTS_FILE).exists():
            print(f"world: error: --resume: {args.out} holds no event log ({EVENTS_FILE}) to resume", file=sys.stderr)
            return 2
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"world: error: --out {args.out}: cannot create it ({exc.strerror})", file=sys.stderr)
            return 2
        keys = RunKeys(config.run_id)
        session = open_session(session_spec(args, config))
    except (Gather3dError, OSError) as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return 2
    try:
        sink = ZenohSink(session, keys)
        try:
            if args.resume:
                core = resume_core(config, out_dir=args.out, sink=sink, clock=time.monotonic, wall_clock=time.time)
                sink.mark_started()  # only a started run resumes: robots that join from now on need not wait
            else:
                core = WorldCore(config, out_dir=args.out, sink=sink, clock=time.monotonic, wall_clock=time.time)
        except (OSError, ConfigError) as exc:  # the event log cannot be opened, or not resumed
            print(f"world: error: {exc}", file=sys.stderr)
            return 2
        try:
            run(core, session, keys, stop, desk=desk, events_path=args.out / EVENTS_FILE, linger_s=args.linger,
                resumed=args.resume)  # fmt: skip
        finally:
            core.shutdown(reason="stopped")
            (args.out / CLAIMS_FILE).write_text(json.dumps(desk.stats()) + "\n", encoding="utf-8")
    finally:
        session.close()
    if core.log_failure is not None:
        print(f"world: error: the event log is incomplete: {core.log_failure}", file=sys.stderr)
        return 1
    return 0
