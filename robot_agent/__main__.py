"""``python -m robot_agent``: one robot process (see :mod:`robot_agent.agent`).

Exit status 0 after a stop (control ``stop``, the world gone for longer
than ``--world-gone-s``, SIGINT or SIGTERM), 2 on a bad configuration or an
unreachable router. While the world is gone the robot retries its requests
(a world restarted from its log serves them again).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

from gather3d.config import KEEP_ALIVES_PER_LEASE, RobotSpec
from gather3d.errors import Gather3dError
from gather3d.keys import RunKeys
from gather3d.rule import RULES
from robot_agent.agent import AgentStats, RobotAgent
from robot_agent.clock import robot_frame_and_clock
from robot_agent.zenoh_link import WORLD_GONE_S, ZenohWorldLink
from transport.lifecycle import add_lifetime_arg, stop_event
from transport.priority import lower_priority
from transport.session import add_session_args, lease_settings, open_session, spec_from_args

log = logging.getLogger("robot_agent")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m robot_agent", description="One oblivious robot of a gather3d run.")
    p.add_argument(
        "--spec",
        type=Path,
        required=True,
        metavar="FILE",
        help="this robot's spec (RUN_DIR/robots/robot-K.json: its id, run id, algorithm, own seeds; no positions)",
    )
    p.add_argument(
        "--stats-out", type=Path, default=None, metavar="FILE", help="write loop counts and query round trips as JSON"
    )
    p.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="INCREMENT",
        help="lower this process's CPU priority (the world and the router serve every robot: when robots "
        "outnumber the cores they must not starve them)",
    )
    p.add_argument(
        "--world-gone-s",
        type=float,
        default=WORLD_GONE_S,
        metavar="SECONDS",
        help="stop when the world's token has been gone this long without a stop (default: %(default)s)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_lifetime_arg(p)
    add_session_args(p)
    return p


def write_stats(path: Path, *, robot_id: int, stats: AgentStats, link: ZenohWorldLink) -> None:
    """The loop's counts and every Look and Move round trip (seconds), as one JSON object."""
    data = {
        "robot_id": robot_id,
        "stats": asdict(stats),
        "look_rtt_s": list(link.look_rtt_s),
        "move_rtt_s": list(link.move_rtt_s),
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data) + "\n", encoding="utf-8")
    except OSError as exc:
        log.warning("cannot write stats to %s: %s", path, exc)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        spec = RobotSpec.load(args.spec)
    except Gather3dError as exc:
        print(f"robot_agent: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format=f"%(asctime)s robot {spec.robot_id} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    if not args.world_gone_s > 0.0:
        print(f"robot_agent: error: --world-gone-s must be > 0, got {args.world_gone_s}", file=sys.stderr)
        return 2
    stop = stop_event(watch_parent=args.lifetime == "parent")
    if args.nice > 0:
        lower_priority(args.nice)  # its autogroup's too: it leads its own session (transport/priority.py)
    try:
        if spec.algorithm not in RULES:
            raise Gather3dError(f"unknown algorithm {spec.algorithm!r} (known: {', '.join(sorted(RULES))})")
        frame, clock = robot_frame_and_clock(spec)
        given = spec_from_args(args)
        # The run's lease: a frozen robot's token vanishes after it, the world's rule does the rest.
        lease = lease_settings(spec.lease_s, keep_alives=KEEP_ALIVES_PER_LEASE)
        session = open_session(replace(given, extra={**given.extra, **lease}))
    except Gather3dError as exc:
        print(f"robot_agent: error: {exc}", file=sys.stderr)
        return 2
    try:
        link = ZenohWorldLink(
            session, keys=RunKeys(spec.run_id), robot_id=spec.robot_id, stop=stop, world_gone_s=args.world_gone_s
        )
        try:
            agent = RobotAgent(spec.robot_id, frame=frame, clock=clock, rule=RULES[spec.algorithm], link=link)
            stats = agent.run()
            log.info("stopped: %s", stats)
            if args.stats_out is not None:
                write_stats(args.stats_out, robot_id=spec.robot_id, stats=stats, link=link)
        finally:
            link.close()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
