"""``python -m observer``: record a running swarm into ``RUN_DIR/recording.rrd``.

    python -m observer --config RUN_DIR/config.json --out RUN_DIR --connect tcp/127.0.0.1:P

Subscribes to the world's events (``keys.world_events``) and the robots'
decision telemetry (``keys.telemetry_pattern``), then declares
``keys.observer_alive``: once that token is up, nothing the world logs is
missed unless the observer is too slow (then it drops and counts). Everything
received is untrusted (:mod:`observer.untrusted`): a malformed message is
skipped and counted, an unexpected exception in handling one (on the
observer's thread or in a Zenoh callback) is counted in ``internal_errors``;
neither stops the observer. Streams to
a Rerun viewer only when asked (``--viewer`` spawns one, ``--viewer-url``
connects to one): streaming to an absent viewer stalls. ``--web-viewer [PORT]``
serves the web viewer (:mod:`observer.web_viewer`) for browsers while it
records, streaming to it once it listens; it stops with the observer. Stops at the run's
``run_end`` event, when the world's token has been gone for ``--world-gone-s``
(default :data:`WORLD_GONE_GRACE_S`: a world that died may be restarted from its log
and carry on: the observer goes on with it), or on SIGINT/SIGTERM;
always flushes and closes the recording, writes ``RUN_DIR/observer.json``
(what it received, dropped, refused and logged; its last log line says the
same, at WARNING when anything was refused or failed) and closes its Zenoh session.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import zenoh

from gather3d.config import OBSERVER_STATS_FILE, RECORDING_FILE, RunConfig
from gather3d.errors import ConfigError, Gather3dError
from gather3d.keys import RunKeys
from gather3d.rule import RULES
from observer.live import BUFFER_AGE_S, EVENT, Inbox, LiveObserver
from observer.matching import DecisionMatcher
from observer.recording import SwarmRecorder, blueprint, open_recording, robot_radius_for
from observer.untrusted import Faults
from observer.web_viewer import WebAddress, WebViewerServer, add_web_viewer_args, viewer_binary, web_address_of
from transport.lifecycle import add_lifetime_arg, stop_event
from transport.priority import lower_priority
from transport.session import add_session_args, open_session, spec_from_args

log = logging.getLogger("observer")

STATS_FILE = OBSERVER_STATS_FILE
READY_LINE = "observer: READY"
WEB_LINE = "observer: web viewer at"
WORLD_GONE_GRACE_S = 60.0
"""How long the observer waits for a world whose token vanished (and whose ``run_end`` it has not seen) to come
back: ``gather3d run`` restarts a world that dies, which takes a few seconds."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m observer", description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--config", type=Path, required=True, help="the run's config.json")
    p.add_argument("--out", type=Path, required=True, help="run directory (recording.rrd and observer.json go here)")
    p.add_argument("--viewer", action="store_true", help="also stream to a Rerun viewer spawned for this run")
    p.add_argument("--viewer-url", default=None, metavar="URL", help="also stream to the Rerun viewer at URL")
    p.add_argument("--queue", type=int, default=20000, help="inbox capacity before the oldest is dropped")
    p.add_argument("--nice", type=int, default=0, metavar="INCREMENT", help="lower this process's CPU priority")
    p.add_argument(
        "--world-gone-s",
        type=float,
        default=WORLD_GONE_GRACE_S,
        metavar="SECONDS",
        help="stop when the world's token has been gone this long (default: %(default)s)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_web_viewer_args(p)
    add_lifetime_arg(p)
    add_session_args(p)
    return p


def _sinks(
    rec: rr.RecordingStream, path: Path, args: argparse.Namespace, initial: np.ndarray, *, web: WebAddress | None
) -> None:
    urls = [args.viewer_url] if args.viewer_url else []
    if args.viewer:
        rr.spawn(connect=False, recording=rec, executable_path=str(viewer_binary()))
        urls = urls or ["rerun+http://127.0.0.1:9876/proxy"]
    if web is not None:
        urls.append(web.grpc_url)
    if urls:
        sinks: list[rr.FileSink | rr.GrpcSink] = [rr.FileSink(str(path)), *(rr.GrpcSink(url) for url in urls)]
        rec.set_sinks(*sinks, default_blueprint=blueprint(initial))


def run(args: argparse.Namespace, stop: threading.Event) -> int:
    config = RunConfig.load(args.config)
    keys = RunKeys(config.run_id)
    spec = spec_from_args(args)  # bad flags fail here, before anything is written
    web = web_address_of(args)
    if config.algorithm not in RULES:
        raise ConfigError(f"unknown algorithm {config.algorithm!r} in {args.config}")
    with contextlib.ExitStack() as serving:
        if web is not None:
            # Started before the Zenoh session: no thread of ours runs while the child is forked.
            serving.enter_context(WebViewerServer(web))
            print(f"{WEB_LINE} {web.page_url}", flush=True)
        session = open_session(spec)
        try:
            return _observe(args, config, keys, session, stop, web=web)
        finally:
            session.close()


def _observe(
    args: argparse.Namespace,
    config: RunConfig,
    keys: RunKeys,
    session: zenoh.Session,
    stop: threading.Event,
    *,
    web: WebAddress | None,
) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / RECORDING_FILE
    initial = np.array(config.positions, dtype=np.float64)
    rec = open_recording(path, run_id=config.run_id, initial_positions=initial)
    _sinks(rec, path, args, initial, web=web)
    recorder = SwarmRecorder(
        rec,
        initial_positions=initial,
        robot_radius=robot_radius_for(initial),
        config=config,
        max_buffer_age_s=BUFFER_AGE_S,
    )
    inbox = Inbox(args.queue)
    faults = Faults()
    matcher = DecisionMatcher(RULES[config.algorithm], use_telemetry=True, faults=faults)
    observer = LiveObserver(recorder=recorder, matcher=matcher, inbox=inbox, keys=keys, faults=faults)
    world_seen = threading.Event()
    gone: list[threading.Timer] = []  # the pending stop while the world's token is away (Zenoh's thread only)

    def guarded(where: str, callback: Callable[[zenoh.Sample], None]) -> Callable[[zenoh.Sample], None]:
        """``callback`` with any exception counted as an internal error (Zenoh's thread goes on)."""

        def run_callback(sample: zenoh.Sample) -> None:
            try:
                callback(sample)
            except Exception as exc:
                faults.internal_error(where, exc)

        return run_callback

    def on_event(sample: zenoh.Sample) -> None:
        inbox.put(EVENT, sample.payload.to_bytes())

    def on_telemetry(sample: zenoh.Sample) -> None:
        # The channel is the key: the observer's thread checks the robot it names against the message.
        inbox.put(str(sample.key_expr), sample.payload.to_bytes())

    def stop_now() -> None:
        stop.set()
        inbox.wake()

    def on_world(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) != keys.world_alive:
            faults.refuse("liveliness", f"a liveliness sample on {str(sample.key_expr)[:80]!r}")
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            if world_seen.is_set() and not gone:
                # The world's last events (run_end) may still be on their way, or it is being restarted.
                log.info("the world's token is gone: stopping unless it is back in %.0f s", args.world_gone_s)
                gone.append(threading.Timer(args.world_gone_s, stop_now))
                gone[0].daemon = True
                gone[0].start()
        else:
            world_seen.set()
            if gone:
                log.info("the world is back")
                gone.pop().cancel()

    entities: list[Any] = []
    try:
        entities += [
            session.declare_subscriber(keys.world_events, guarded("receiving events", on_event)),
            session.declare_subscriber(keys.telemetry_pattern, guarded("receiving telemetry", on_telemetry)),
            session.liveliness().declare_subscriber(
                keys.world_alive, guarded("watching the world's token", on_world), history=True
            ),
        ]
        entities.append(session.liveliness().declare_token(keys.observer_alive))
        print(READY_LINE, flush=True)
        observer.run(stop)
    finally:
        for entity in reversed(entities):
            entity.undeclare()
        try:
            recorder.flush()  # already done by a finished observer; not by one that failed
            rec.flush()
        except Exception as exc:  # a viewer that went away makes flush raise; the file is still closed below
            log.warning("flushing the recording: %s", exc)
        rec.disconnect()
        stats = {"recording": str(path), **observer.stats()}
        (args.out / STATS_FILE).write_text(json.dumps(stats, indent=2) + "\n", encoding="utf-8")
        troubled = stats["malformed"] or stats["internal_errors"]
        log.log(logging.WARNING if troubled else logging.INFO, "observer: %s", stats)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    if not args.world_gone_s > 0.0:
        print(f"observer: error: --world-gone-s must be > 0, got {args.world_gone_s}", file=sys.stderr)
        return 2
    if args.nice > 0:
        lower_priority(args.nice)  # its autogroup's too: it leads its own session (transport/priority.py)
    stop = stop_event(watch_parent=args.lifetime == "parent")
    try:
        return run(args, stop)
    except Gather3dError as exc:
        print(f"observer: error: {exc}", file=sys.stderr)
        return 2
