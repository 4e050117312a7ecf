"""``gather3d observer``: record a run whose world runs elsewhere, from any router.

Asks the world for the run's configuration (``--run-id``; no copy of
``config.json`` needed), writes it to ``OUT/config.json`` and runs the
observer (:mod:`observer.main`) into ``OUT`` (``recording.rrd``,
``observer.json``). It stops at the run's end, when the world goes, on SIGINT
or SIGTERM, not with its parent. ``--credentials``: the run's ``observer`` user.
``--web-viewer [PORT]`` also serves the web viewer while it records (in a
container: ``--web-bind 0.0.0.0``, both ports published as they are).
"""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Any

from gather3d.config import CONFIG_FILE
from gather3d.errors import ConfigError
from observer.main import main as observer_main
from observer.web_viewer import add_web_viewer_args, web_address_of, web_viewer_argv
from orchestrator.observer_launch import add_wait_world_arg
from orchestrator.robots_cmd import run_keys
from orchestrator.world_client import fetch_config
from transport.session import add_session_args, open_session, spec_from_args


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "observer",
        help="record a run whose world runs elsewhere (recording.rrd)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="config.json, recording.rrd, observer.json")
    p.add_argument("--viewer-url", default=None, metavar="URL", help="also stream to the Rerun viewer at URL")
    add_web_viewer_args(p)
    add_wait_world_arg(p)
    add_session_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    web = web_address_of(args)  # bad flags fail here, before the world is asked
    keys = run_keys(args.run_id)
    session = open_session(spec_from_args(args))
    try:
        config = fetch_config(session, keys, timeout_s=args.wait_world, abort=threading.Event())
    finally:
        session.close()
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create it ({exc.strerror})") from None
    config.save(out / CONFIG_FILE)
    argv = ["--config", str(out / CONFIG_FILE), "--out", str(out), "--lifetime", "own", *spec_from_args(args).to_args()]
    if args.viewer_url:
        argv += ["--viewer-url", args.viewer_url]
    if web is not None:
        argv += web_viewer_argv(web)
    return observer_main(argv)
