"""``gather3d run``: one gathering, on real processes over Zenoh or in simulated time.

This module is the command line: it parses the options, resolves them into a
:class:`~gather3d.config.RunConfig` (or reads one with ``--config``), refuses
bad ones in one line, prepares ``OUT`` (``OUT/config.json``), and hands the
run to its engine: :class:`orchestrator.zenoh_run.RunDriver` (a world and N
robot processes behind an embedded, authenticated and access-controlled
router) or :mod:`orchestrator.sim_run`.

Exit status: 0 gathered, 1 not gathered (time limit, a process failed),
2 bad options, 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from gather3d.config import CONFIG_FILE, DEFAULT_UNREACHABLE_S, ENGINES, SCHEDULERS, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, has_log
from gather3d.rule import RULES
from gather3d.scenarios import SCENARIOS
from observer.web_viewer import add_web_viewer_args, check_ports_free, web_address_of
from orchestrator import sim_run
from orchestrator.progress import Progress
from orchestrator.run_options import RunRequest, check_fleet_size, new_run_id, resolve
from orchestrator.view_cmd import has_display
from orchestrator.world_keeper import DEFAULT_WORLD_RESTARTS, MAX_WORLD_RESTARTS
from orchestrator.zenoh_run import INSECURE_WARNING, RunDriver
from transport.session import SessionSpec

log = logging.getLogger(__name__)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run a real gathering: a world and N robot processes over an embedded Zenoh",
        description="One asynchronous gathering: a world and N robot processes over an embedded Zenoh "
        "(--engine sim: the same rules in simulated time, in this process). Results go to --out.",
        epilog="exit status: 0 gathered, 1 not gathered (time limit, a process failed), 2 bad options, 130 interrupted",
    )
    add_run_options(p)
    p.add_argument("--out", type=Path, default=None, help="results directory (default: runs/RUN_ID)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="rerun a resolved config.json, or a run directory's: the same run, engine and scheduler included "
        "(--engine and --scheduler override them, and say so; other run options are refused)",
    )
    p.add_argument(
        "--until",
        choices=("gathered", "time-limit"),
        default="gathered",
        help="stop when gathered (default), or keep the swarm cycling until --time-limit (for measurements; "
        "--engine zenoh)",
    )
    p.add_argument(
        "--robot-stats",
        action="store_true",
        help="robots write OUT/stats/robot-K.json (query round trips; --engine zenoh)",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no Zenoh authentication and no access control (for debugging with ad-hoc clients; --engine zenoh)",
    )
    p.add_argument(
        "--world-restarts",
        type=int,
        default=None,
        metavar="K",
        help="restart a world that dies mid-run from its event log up to K times, then fail the run "
        f"(default: {DEFAULT_WORLD_RESTARTS}; 0: never; --engine zenoh)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines (the outcome line is still printed)")
    p.add_argument("--no-observer", action="store_true", help="no observer: no OUT/recording.rrd (gather3d record)")
    p.add_argument(
        "--viewer", action="store_true", help="the observer also streams to a Rerun viewer it spawns (--engine zenoh)"
    )
    add_web_viewer_args(p)
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="use this Zenoh router instead of an embedded one; OUT must hold the run's credentials "
        "(gather3d credentials --out OUT, the router started with --run-dir OUT) unless --insecure",
    )
    p.add_argument(
        "--zenoh-config", type=Path, default=None, metavar="FILE", help="with --connect: a JSON5 client config"
    )
    p.add_argument(
        "--engine", choices=ENGINES, default=None, help="zenoh: real processes; sim: simulated time (default: zenoh)"
    )
    p.add_argument("--scheduler", choices=SCHEDULERS, default=None, help="who acts when (--engine sim; default: async)")
    p.add_argument(
        "--chaos",
        default=None,
        metavar="PLAN",
        help="process faults during the run, e.g. kill-world,kill-robot,stop-robot:0.5*2,restart-robot@1.0 "
        "(KIND[:SECONDS][*COUNT][@AT]; kinds kill-world, kill-robot, restart-robot, stop-robot:S, kill-observer; "
        "robots and times drawn from --seed; checked after the run: see docs/world.md; --engine zenoh)",
    )
    p.set_defaults(func=run)


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The options that resolve a run (``gather3d run`` and ``gather3d world``): see :func:`config_from_args`."""
    p.add_argument(
        "--robots",
        "-n",
        type=int,
        default=None,
        help="number of robots (default: the scenario's, or 10; at most 500 on zenoh, 10000 on sim)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE",
        help=f"built-in ({', '.join(SCENARIOS)}) or a .toml/.json file with positions = [[x,y,z],...] "
        f"(default: {DEFAULTS['scenario']})",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of everything random in the run (default: 0)")
    p.add_argument(
        "--delta", type=float, default=None, help="truncation length delta (default: 0.1 x initial diameter)"
    )
    p.add_argument(
        "--truncation",
        choices=("rigid", "random", "min"),
        default=None,
        help="a move longer than delta goes all the way (rigid), stops uniformly in [delta, full] (random) "
        "or at delta (min) (default: rigid)",
    )
    p.add_argument(
        "--speed", type=float, default=None, help="world units per second (default: initial diameter / 0.5 s)"
    )
    p.add_argument(
        "--crash",
        default=None,
        metavar="PLAN",
        help="crash plan: ROBOT@SECONDS,... (after the start), ROBOT@g or ROBOT@g+SECONDS (after gathering), "
        "or random:F[:T] (F robots at random times in [0, T])",
    )
    p.add_argument(
        "--clock-scale",
        type=float,
        default=None,
        help="multiply the robots' random waits (0: no waits between Look, Compute, Move; default: 1)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        help="seconds before giving up (simulated on --engine sim; default: 60)",
    )
    p.add_argument(
        "--unreachable-s",
        type=float,
        default=None,
        metavar="SECONDS",
        help="how long a robot may be unreachable (frozen, killed, cut off) before it counts as crashed; one "
        f"back within it just goes on (--engine zenoh; default: {DEFAULT_UNREACHABLE_S:g})",
    )
    p.add_argument("--algorithm", choices=sorted(RULES), default=None, help="robot rule (default: gathering3d)")
    p.add_argument("--run-id", default=None, help="run id (letters, digits, _ . -; default: run-SEED-RANDOM)")


def load_config(path: Path, *, flag: str = "--config") -> RunConfig:
    """The :class:`RunConfig` in ``path`` (a ``config.json`` or a run directory); one-line ConfigError naming it."""
    if path.is_dir():  # a run directory: the configuration it holds
        path = path / CONFIG_FILE
    try:
        return RunConfig.load(path)
    except OSError as exc:
        raise ConfigError(f"{flag} {path}: cannot read it ({exc.strerror})") from None
    except ConfigError as exc:  # name the file when the message does not (a bad field)
        raise ConfigError(str(exc) if str(path) in str(exc) else f"{flag} {path}: {exc}") from None


DEFAULTS: dict[str, Any] = {
    "scenario": "ball",
    "seed": 0,
    "truncation": "rigid",
    "clock_scale": 1.0,
    "time_limit": 60.0,
    "algorithm": "gathering3d",
    "engine": "zenoh",
    "scheduler": "async",
    "unreachable_s": DEFAULT_UNREACHABLE_S,
}
"""What an option left out means (argparse's defaults are None, so that ``--config`` can tell an
option given from one left out)."""
RUN_OPTIONS = ("robots", "scenario", "seed", "delta", "truncation", "speed", "crash", "clock_scale", "time_limit",
               "algorithm", "chaos", "unreachable_s")  # fmt: skip
"""The options that make a run's configuration: refused beside ``--config`` (which reruns one as it is)."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def given_run_options(args: argparse.Namespace) -> list[str]:
    """The run options given on the command line, as flags (``--robots``, ...)."""
    return [_flag(name) for name in RUN_OPTIONS if getattr(args, name, None) is not None]


def config_from_args(args: argparse.Namespace, *, rerun: bool = True) -> RunConfig:
    """The run the options describe: ``--config`` (a new run id when ``rerun``, unless ``--run-id``;
    ``--engine``/``--scheduler``, where the command has them, may override its own, printed; any other run
    option is refused), or resolved from the options (defaults: :data:`DEFAULTS`)."""
    engine, scheduler = getattr(args, "engine", None), getattr(args, "scheduler", None)
    if args.config is not None:
        given = given_run_options(args)
        if given:
            raise ConfigError(
                f"--config reruns a configuration as it is: {', '.join(given)} cannot change it "
                "(edit the config.json, or leave --config out)"
            )
        config = load_config(args.config)
        if not rerun and args.run_id is None:
            return config
        # A rerun is a new run: same configuration, its own id (runs may share a router).
        run_id = args.run_id or new_run_id(config.seed)
        data = {**config.to_dict(), "run_id": run_id}
        for name, wanted in (("engine", engine), ("scheduler", scheduler)):
            if wanted is not None and wanted != data[name]:
                print(f"gather3d run: {_flag(name)} {wanted} overrides the configuration's {name} {data[name]}",
                      file=sys.stderr)  # fmt: skip
                data[name] = wanted
        if data["engine"] == "zenoh" and data["scheduler"] != "async" and scheduler is None:
            print(f"gather3d run: the zenoh engine is async by nature: scheduler {data['scheduler']} -> async",
                  file=sys.stderr)  # fmt: skip
            data["scheduler"] = "async"
        return RunConfig.from_dict(data)
    for name, value in DEFAULTS.items():
        if getattr(args, name, None) is None:
            setattr(args, name, value)
    if not (args.time_limit > 0.0):
        raise ConfigError(f"--time-limit must be > 0, got {args.time_limit}")
    return resolve(
        RunRequest(
            robots=args.robots,
            scenario=args.scenario,
            seed=args.seed,
            delta=args.delta,
            truncation=args.truncation,
            speed=args.speed,
            crash=args.crash,
            time_limit_s=args.time_limit,
            algorithm=args.algorithm,
            run_id=args.run_id,
            clock_scale=args.clock_scale,
            engine=args.engine,
            scheduler=args.scheduler,
            chaos=getattr(args, "chaos", None),
            unreachable_s=args.unreachable_s,
        )
    )


def prepare_out(out: Path) -> None:
    if has_log(out):
        raise ConfigError(f"--out {out} already holds a run ({EVENTS_FILE}); choose another directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create it ({exc.strerror})") from None


def run(args: argparse.Namespace) -> int:
    if args.config is None and args.engine in (None, "zenoh") and args.scheduler not in (None, "async"):
        raise ConfigError(f"--scheduler {args.scheduler} needs --engine sim (the zenoh engine is async by nature)")
    router: SessionSpec | None = None
    if args.zenoh_config is not None and not args.connect:
        raise ConfigError("--zenoh-config: only with --connect ROUTER")
    if args.connect:
        if args.engine == "sim":
            raise ConfigError("--connect: zenoh engine only (drop --engine sim)")
        router = SessionSpec(mode="client", connect=tuple(args.connect), config_file=args.zenoh_config)
    if router is not None and not args.insecure:
        # The router enforces the access control of one run: this one must be it, id included.
        if args.out is None:
            raise ConfigError(
                "--connect: give --out OUT, where gather3d credentials wrote the run the router serves (or --insecure)"
            )
        if not (args.out / CONFIG_FILE).exists():
            raise ConfigError(
                f"--connect: {args.out} holds no run: gather3d credentials --config FILE --out {args.out} first, "
                f"and the router started with --run-dir {args.out} (or --insecure)"
            )
        config = load_config(args.out / CONFIG_FILE, flag="--connect: the run in --out")
    else:
        config = config_from_args(args)
    engine, scheduler = config.engine, config.scheduler
    out: Path = args.out if args.out is not None else Path("runs") / config.run_id
    sim_run.check_engine(engine, scheduler)
    check_fleet_size(config.n_robots, engine=engine)
    if args.viewer and not has_display():
        raise ConfigError("--viewer: no display (DISPLAY and WAYLAND_DISPLAY unset); gather3d view RUN_DIR later")
    web = web_address_of(args)
    if web is not None and args.no_observer:
        raise ConfigError("--web-viewer: the observer serves it, and --no-observer has none")
    if engine == "sim":
        zenoh_only = [("--until time-limit", args.until == "time-limit"), ("--robot-stats", args.robot_stats)]
        zenoh_only += [("--viewer", args.viewer), ("--web-viewer", web is not None)]
        zenoh_only.append(("--world-restarts", args.world_restarts is not None))
        wanted = [flag for flag, given in zenoh_only if given]
        if wanted:
            raise ConfigError(f"{', '.join(wanted)}: zenoh engine only (drop --engine sim)")
    if engine == "sim" and args.insecure:
        raise ConfigError("--insecure: zenoh engine only (the sim engine has no network)")
    world_restarts = DEFAULT_WORLD_RESTARTS if args.world_restarts is None else args.world_restarts
    if not 0 <= world_restarts <= MAX_WORLD_RESTARTS:
        raise ConfigError(f"--world-restarts must be in 0..{MAX_WORLD_RESTARTS}, got {world_restarts}")
    if web is not None:
        check_ports_free(web)  # before anything starts (the observer checks again when it serves)
    prepare_out(out)
    config.save(out / CONFIG_FILE)
    if engine == "sim":
        return sim_run.execute(config, out, scheduler=scheduler, quiet=args.quiet)
    if args.insecure:
        print(INSECURE_WARNING, file=sys.stderr)
    progress = Progress(sys.stderr, enabled=not args.quiet)
    driver = RunDriver(
        config,
        out,
        progress=progress,
        until_time_limit=args.until == "time-limit",
        robot_stats=args.robot_stats,
        observer=not args.no_observer,
        viewer=args.viewer,
        web=web,
        insecure=args.insecure,
        router=router,
        world_restarts=world_restarts,
    )
    return driver.execute()
