"""``gather3d robots``: robot processes on this host, for a run whose world runs elsewhere.

``--ids 0-49`` (ranges and lists: ``0-4,9``) asks the world for those robots;
``--claim N`` for any N free ones (identical containers, ``docker compose up
--scale robot=N``). Either way the world decides (an id is given once: a
second host asking for it is refused) and answers with each robot's own share
of the run and, on a secured run, its credentials; this process logs in as
the run's ``claimant`` (``--credentials``) for that and nothing else. Every
reply is checked before anything is written. Each robot is then its own
``python -m robot_agent`` process (its files in ``--work-dir``, owner-only;
its output in ``WORK_DIR/logs/``), which stops when the world stops the run
or goes, and also if this process dies. SIGINT or SIGTERM here stops them all
(SIGTERM, then SIGKILL). This process does not stop with its own parent.

Exit status: 0 when every robot exited by itself with status 0, 1 when one
failed or had to be killed, 2 when the claims failed (nothing started).
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from gather3d import messages
from gather3d.config import RobotSpec
from gather3d.errors import ConfigError, Gather3dError, TransportError
from gather3d.keys import RunKeys
from orchestrator.launch import ProcessGroup
from orchestrator.observer_launch import add_wait_world_arg
from orchestrator.world_client import ask
from orchestrator.zenoh_run import ROBOT_NICE
from transport.security import Credentials, robot_user, write_credentials
from transport.session import SessionSpec, add_session_args, open_session, spec_from_args

_IDS = re.compile(r"^\d+(-\d+)?(,\d+(-\d+)?)*$")
MAX_IDS = 10_000


def parse_ids(text: str) -> list[int]:
    """``0-4,9`` -> ``[0, 1, 2, 3, 4, 9]``; ConfigError for anything else, a reversed range, or a repeat."""
    if not _IDS.match(text.replace(" ", "")):
        raise ConfigError(f"--ids {text!r}: expected ids and ranges like 0-49 or 0-4,9")
    out: list[int] = []
    for part in text.replace(" ", "").split(","):
        lo, _, hi = part.partition("-")
        first, last = int(lo), int(hi or lo)
        if last < first:
            raise ConfigError(f"--ids {text!r}: the range {part} goes backwards")
        if last - first + len(out) >= MAX_IDS:
            raise ConfigError(f"--ids {text!r}: more than {MAX_IDS} robots")
        out += range(first, last + 1)
    if len(set(out)) != len(out):
        raise ConfigError(f"--ids {text!r}: an id is listed twice")
    return out


def run_keys(run_id: str) -> RunKeys:
    """The keys of ``--run-id``; ConfigError for a malformed id."""
    try:
        return RunKeys(run_id)
    except ValueError as exc:
        raise ConfigError(f"--run-id: {exc}") from None


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "robots",
        help="robot processes on this host for a run whose world runs elsewhere (--ids or --claim)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--ids", default=None, metavar="IDS", help="these robots: 0-49, or 0-4,9")
    which.add_argument("--claim", type=int, default=None, metavar="N", help="any N free robots of the run")
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument(
        "--work-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="robot specs, credentials, logs (default: a temp dir)",
    )
    add_wait_world_arg(p)
    p.add_argument("--nice", type=int, default=ROBOT_NICE, help="the robots' CPU priority (default: %(default)s)")
    add_session_args(p)
    p.set_defaults(func=run)


def claim(session: Any, keys: RunKeys, robot_id: int | None) -> tuple[RobotSpec, Credentials | None]:
    """Ask the world for ``robot_id`` (None: any free one); the checked spec and credentials, or TransportError."""
    payload = messages.encode("claim") if robot_id is None else messages.encode("claim", robot_id=robot_id)
    msg = ask(session, keys.claim, payload, expect="claimed", timeout_s=5.0)
    if msg is None:
        raise TransportError("the world did not answer a claim")
    try:
        granted = messages.field_int(msg, "robot_id")
        raw = msg.get("spec")
        spec = RobotSpec.from_dict(raw)  # type: ignore[arg-type]
        creds_raw = msg.get("credentials")
        creds = None
        if creds_raw is not None:
            if not isinstance(creds_raw, dict) or set(creds_raw) != {"user", "password"}:
                raise ConfigError("credentials must be {user, password}")
            creds = Credentials(user=creds_raw["user"], password=creds_raw["password"])
    except (Gather3dError, TypeError, ValueError) as exc:
        raise TransportError(f"the world's claim reply is malformed: {str(exc)[:200]}") from None
    if spec.run_id != keys.run_id or spec.robot_id != granted or (robot_id is not None and granted != robot_id):
        raise TransportError(f"the world's claim reply names another robot or run ({spec.run_id}/{granted})")
    if creds is not None and creds.user != robot_user(granted):
        raise TransportError(f"the world's claim reply carries the credentials of {creds.user!r}")
    return spec, creds


def claim_all(
    args: argparse.Namespace, keys: RunKeys, stop: threading.Event
) -> list[tuple[RobotSpec, Credentials | None]]:
    """Every robot asked for, claimed (the world waited for up to ``--wait-world``)."""
    wanted: list[int | None] = list(parse_ids(args.ids)) if args.ids is not None else [None] * args.claim
    if args.claim is not None and not 1 <= args.claim <= MAX_IDS:
        raise ConfigError(f"--claim must be in 1..{MAX_IDS}, got {args.claim}")
    session = open_session(spec_from_args(args))
    try:
        world_up = threading.Event()

        def on_world(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                world_up.set()

        sub = session.liveliness().declare_subscriber(keys.world_alive, on_world, history=True)
        try:
            deadline = time.monotonic() + args.wait_world
            while not world_up.wait(0.2):
                if stop.is_set() or time.monotonic() >= deadline:
                    raise TransportError(f"no world of run {keys.run_id} within {args.wait_world:.0f} s")
            return [claim(session, keys, robot_id) for robot_id in wanted]
        finally:
            sub.undeclare()
    finally:
        session.close()


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    keys = run_keys(args.run_id)
    base = spec_from_args(args)
    try:
        claimed = claim_all(args, keys, stop)
    except TransportError as exc:
        print(f"gather3d robots: error: {exc}", file=sys.stderr)
        return 2
    work: Path = args.work_dir if args.work_dir is not None else Path(tempfile.mkdtemp(prefix="gather3d-robots-"))
    group = ProcessGroup(work)
    for spec, creds in claimed:
        spec_path = RobotSpec.path_in(work, spec.robot_id)
        spec_path.parent.mkdir(parents=True, exist_ok=True)
        spec.save(spec_path)
        child: SessionSpec = base.with_credentials(None)
        if creds is not None:
            creds_path = work / "secrets" / f"{creds.user}.json"
            write_credentials(creds_path, creds)
            child = base.with_credentials(creds_path)
        args_k = [*child.to_args(), "--spec", str(spec_path)]
        group.start(f"robot-{spec.robot_id}", "robot_agent", args_k, nice=args.nice)  # lowered from its start
    group.write_pids()
    ids = ", ".join(str(spec.robot_id) for spec, _ in claimed)
    print(f"gather3d robots: robots {ids} of run {keys.run_id} started (logs in {work}/logs)", file=sys.stderr)
    while group.running() and not stop.wait(0.2):
        pass
    asked = stop.is_set()
    if asked:
        group.signal(group.running(), signal.SIGTERM)
    counts = group.shutdown(grace_s=10.0)
    failed = [c.name for c in group.children if c.popen.returncode not in (0, -signal.SIGTERM if asked else 0)]
    if failed or counts["killed"]:
        print(f"gather3d robots: {', '.join(failed) or 'some robots'} did not stop cleanly (see {work}/logs)",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0
