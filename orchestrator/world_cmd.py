"""``gather3d world``: the world of a run whose other processes are started elsewhere (other hosts, containers).

The run is ``--config FILE`` (kept as it is, run id included: a router may
already serve its credentials) or resolved from the same options as
``gather3d run``; it is written to ``OUT/config.json`` and the event log to
``OUT/events.msgpack``. The world serves the configuration over Zenoh (the
observer and ``gather3d drive`` on other hosts need no copy), hands robot ids
to robot hosts (``gather3d robots --claim``), and after the run keeps serving
its event log for ``--linger`` seconds so ``gather3d drive`` can write the
results anywhere. When ``OUT/secrets`` holds the run's credentials
(``gather3d credentials --out OUT``) the world logs in as ``world`` and gives
claimed robots their credentials; ``--credentials`` and ``--secrets`` name
other files. It does not stop with its parent (a login shell, a container's
init), only at the run's end, on SIGINT or on SIGTERM.

``--resume RUN_DIR`` restarts the world of a run whose world died (``kill
-9``, a host lost): the same ``config.json``, keys and credentials, the
state rebuilt from ``RUN_DIR/events.msgpack``, to which it appends (a
``world_restarted`` event first; docs/world.md, World restart). The robots,
the observer and ``gather3d drive`` need nothing: they retry until a world
answers again.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from gather3d.config import CONFIG_FILE
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE
from orchestrator.run_cmd import add_run_options, config_from_args, given_run_options, prepare_out
from orchestrator.run_options import check_fleet_size
from transport.security import SECRETS_DIR, WORLD, RunSecrets
from transport.session import add_session_args, spec_from_args
from world.service import main as world_main

DEFAULT_LINGER_S = 60.0


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "world",
        help="the world of a run whose robots, observer and driver run elsewhere",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    add_run_options(p)
    p.add_argument("--config", type=Path, default=None, metavar="FILE|DIR", help="the run's config.json, as it is")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="where config.json and events.msgpack go")
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="restart the world of the run in RUN_DIR (its world died) from its event log, appending to it",
    )
    p.add_argument(
        "--secrets", type=Path, default=None, metavar="DIR", help="the run's secrets (default: OUT/secrets if there)"
    )
    p.add_argument(
        "--linger",
        type=float,
        default=DEFAULT_LINGER_S,
        metavar="SECONDS",
        help="after the run, serve the event log this long or until read (default: %(default)s)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no line on stderr when ready")
    add_session_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if (args.out is None) == (args.resume is None):
        raise ConfigError("give --out DIR (a new run) or --resume RUN_DIR (a run whose world died), one of them")
    resume: Path | None = args.resume
    if resume is not None:
        given = given_run_options(args) + (["--config"] if args.config is not None else [])
        if given:
            raise ConfigError(
                f"--resume RUN_DIR continues the run of RUN_DIR/config.json: {', '.join(given)} cannot change it"
            )
        if not (resume / EVENTS_FILE).exists():
            raise ConfigError(f"--resume {resume}: no event log ({EVENTS_FILE}) there to resume")
        args.config = resume / CONFIG_FILE  # as it is: any other run option is refused, as with --config
    config = config_from_args(args, rerun=False)
    check_fleet_size(config.n_robots, engine="zenoh")
    out: Path = args.out if resume is None else resume
    if resume is None:
        prepare_out(out)
        config.save(out / CONFIG_FILE)
    secrets_dir: Path | None = args.secrets
    if secrets_dir is None and (out / SECRETS_DIR).is_dir():
        secrets_dir = out / SECRETS_DIR
    argv = ["--config", str(out / CONFIG_FILE), "--out", str(out), "--lifetime", "own", "--linger", str(args.linger)]
    if resume is not None:
        argv.append("--resume")
    credentials: Path | None = args.credentials
    if secrets_dir is not None:
        secrets = RunSecrets(directory=secrets_dir, n_robots=config.n_robots)
        if not secrets.dictionary_file.exists():
            raise ConfigError(f"--secrets {secrets_dir}: no {secrets.dictionary_file.name} (gather3d credentials)")
        argv += ["--secrets", str(secrets_dir)]
        credentials = credentials or secrets.path_for(WORLD)
    argv += spec_from_args(args).with_credentials(credentials).to_args()
    if not args.quiet:
        what = "resuming run" if resume is not None else "run"
        print(f"gather3d world: {what} {config.run_id}, {config.n_robots} robots, results in {out}", file=sys.stderr)
    return world_main(argv)
