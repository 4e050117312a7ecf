"""``gather3d credentials``: a run's credentials and robot specs, for processes started by hand or on other hosts.

``gather3d credentials --config FILE --out RUN_DIR [--force]`` copies the
run's ``config.json`` into ``RUN_DIR`` and writes what ``gather3d run`` writes
for its own processes: ``RUN_DIR/secrets/`` (one Zenoh user and random
password per process, owner-only files, and the router's ``user:password``
dictionary) and ``RUN_DIR/robots/robot-K.json`` (what robot K may know). A
router started with ``python -m transport.router --run-dir RUN_DIR``
authenticates those users and enforces the run's access control
(``transport/security.py``); each process is started with ``--credentials``
naming its own file. Existing credentials are refused unless ``--force``
(new passwords: every process must get its new file).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gather3d.config import CONFIG_FILE, ROBOTS_DIR, RobotSpec, RunConfig
from gather3d.errors import ConfigError
from transport.security import OBSERVER, ORCHESTRATOR, ROUTER_USERS_FILE, SECRETS_DIR, WORLD, RunSecrets, robot_user


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "credentials",
        help="write a run's credentials and robot specs for processes started by hand (other hosts)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument(
        "--config", type=Path, required=True, metavar="FILE|DIR", help="the run's config.json (or its run dir)"
    )
    p.add_argument("--out", type=Path, required=True, metavar="RUN_DIR", help="where to write them")
    p.add_argument("--force", action="store_true", help="replace existing credentials (new passwords)")
    p.set_defaults(func=run)


def write_run_files(config: RunConfig, out: Path, *, force: bool = False) -> RunSecrets:
    """``out/config.json``, ``out/secrets/`` and ``out/robots/robot-K.json`` for ``config``."""
    if (out / SECRETS_DIR / ROUTER_USERS_FILE).exists() and not force:
        raise ConfigError(f"--out {out} already holds credentials ({SECRETS_DIR}/); --force makes new ones")
    try:
        out.mkdir(parents=True, exist_ok=True)
        config.save(out / CONFIG_FILE)
        RobotSpec.save_all(config, out)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write there ({exc.strerror})") from None
    return RunSecrets.create(out, n_robots=config.n_robots)


def run(args: argparse.Namespace) -> int:
    path: Path = args.config / CONFIG_FILE if args.config.is_dir() else args.config
    config = RunConfig.load(path)
    secrets = write_run_files(config, args.out, force=args.force)
    n = config.n_robots
    out = args.out
    last = robot_user(n - 1)
    print(
        "\n".join(
            [
                f"run {config.run_id}: {n} robots; credentials in {secrets.directory} (keep them private)",
                f"  router:       python -m transport.router --run-dir {out} ...  "
                f"(reads {out}/{CONFIG_FILE} and {secrets.dictionary_file.name})",
                f"  world:        {out}/{CONFIG_FILE} + --credentials {secrets.path_for(WORLD)}",
                f"  robot K:      --spec {out}/{ROBOTS_DIR}/robot-K.json + --credentials "
                f"{secrets.directory}/robot-K.json  (K = 0..{n - 1}: {robot_user(0)} .. {last})",
                f"  observer:     {out}/{CONFIG_FILE} + --credentials {secrets.path_for(OBSERVER)}",
                f"  orchestrator: --credentials {secrets.path_for(ORCHESTRATOR)}",
                "Copy each file only to the host of the process it names.",
            ]
        )
    )
    return 0
