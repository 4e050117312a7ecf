"""``gather3d script export|replay``: a run's schedule written down from its log, and a schedule replayed.

``gather3d script export RUN_DIR [--out FILE]`` writes the schedule the run
followed (every Look, every Move and where it stopped, every crash that was
not planned: :func:`sim.script.export_script`) to ``FILE`` (default
``RUN_DIR/schedule.json``), from a run of either engine.

``gather3d script replay FILE --config CONFIG|RUN_DIR --out DIR`` runs the
configuration on the sim engine under that schedule (the ``script``
scheduler, :mod:`sim.script`) into ``DIR``. Given a run directory, it also
compares every robot's final position with that run's: equal within the
tolerance model (``1e-9`` of the initial scale, the world's contact
tolerance) or not.

Exit status: 0 done (and, given a run directory, the positions agree), 1 they
do not, 2 bad input (a schedule the run cannot follow included).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.compiled import warm
from gather3d.config import CONFIG_FILE, SUMMARY_FILE, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import events_path, has_log, read_events
from gather3d.metrics import final_state
from sim.run import run_sim
from sim.script import ScriptScheduler, export_script, load_script, save_script
from world.model import contact_tolerance

SCHEDULE_FILE = "schedule.json"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "script",
        help="export a run's schedule from its log, or replay a schedule on the sim engine",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    verbs = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    e = verbs.add_parser("export", help="write the schedule a run followed (RUN_DIR/schedule.json)")
    e.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    e.add_argument("--out", type=Path, default=None, metavar="FILE", help="the schedule file (.json)")
    e.set_defaults(func=run_export)
    r = verbs.add_parser("replay", help="run a configuration on the sim engine under a schedule")
    r.add_argument("schedule", type=Path, metavar="FILE", help="a schedule (.toml or .json)")
    r.add_argument("--config", type=Path, required=True, metavar="CONFIG|RUN_DIR", help="a config.json or a run")
    r.add_argument("--out", type=Path, required=True, metavar="DIR", help="the new run's directory")
    r.set_defaults(func=run_replay)


def export_run(run_dir: Path, out: Path | None = None) -> Path:
    """Write ``run_dir``'s schedule (default ``run_dir/schedule.json``); returns where."""
    if not has_log(run_dir):
        raise ConfigError(f"{run_dir}: no event log there")
    path = out if out is not None else run_dir / SCHEDULE_FILE
    save_script(export_script(read_events(events_path(run_dir))), path)
    return path


def run_export(args: argparse.Namespace) -> int:
    path = export_run(args.run_dir, args.out)
    print(f"gather3d script: wrote {path}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    source: Path = args.config
    run_dir = source if source.is_dir() else None
    config = RunConfig.load(source / CONFIG_FILE if run_dir is not None else source)
    steps = load_script(args.schedule, n_robots=config.n_robots)
    out: Path = args.out
    if has_log(out):
        raise ConfigError(f"--out {out} already holds a run")
    out.mkdir(parents=True, exist_ok=True)
    config.save(out / CONFIG_FILE)
    warm(lambda text: None)
    result = run_sim(config, out_dir=out, scheduler=ScriptScheduler(config, steps))
    print(f"replayed {len(steps)} steps ({result.reason}); results in {out}")
    if run_dir is None:
        return 0
    theirs, _ = final_state(read_events(events_path(run_dir)))
    ours, _ = final_state(read_events(events_path(out)))
    gap = float(np.max(np.linalg.norm(theirs - ours, axis=1)))
    tol = contact_tolerance(np.array(config.positions, dtype=np.float64))
    same = gap <= tol
    print(f"final positions {'agree' if same else 'differ'} with {run_dir}: largest distance {gap:.3g} "
          f"(tolerance {tol:.3g})")  # fmt: skip
    summary = out / SUMMARY_FILE
    data = json.loads(summary.read_text(encoding="utf-8"))
    data["script"] = {"schedule": str(args.schedule), "replayed_from": str(run_dir), "largest_distance": gap}
    summary.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return 0 if same else 1
