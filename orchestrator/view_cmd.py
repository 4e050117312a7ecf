"""``gather3d view RUN_DIR``: open the run's recording in the Rerun viewer shipped with rerun-sdk.

When the run has an event log but no recording yet (a ``--no-observer`` run),
the recording is rebuilt first. ``--print-command`` only prints the viewer
command line (for scripts, and machines without a display).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError
from orchestrator.progress import Progress, log_progress


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="open a run's recording in the Rerun viewer",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (or a .rrd file)")
    p.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    p.set_defaults(func=run)


def viewer_binary() -> Path:
    """The viewer executable inside the rerun-sdk wheel (``venv/bin/rerun`` is only a wrapper of it)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ConfigError("the Rerun viewer is not installed (no rerun_cli package): reinstall rerun-sdk")
    path = Path(spec.origin).parent / "rerun"
    if not path.exists():
        raise ConfigError(f"the Rerun viewer is not installed ({path} is missing): reinstall rerun-sdk")
    return path


def recording_of(target: Path) -> Path:
    """The recording to open for ``target``, rebuilding it from the event log when it is missing."""
    from gather3d.config import RECORDING_FILE
    from observer.rebuild import rebuild_recording

    if target.suffix == ".rrd":
        if not target.exists():
            raise ConfigError(f"no recording at {target}")
        return target
    path = target / RECORDING_FILE
    if not path.exists():
        bar = Progress(sys.stderr, period_s=2.0)
        try:
            stats = rebuild_recording(target, progress=log_progress(bar, "rebuilding the recording"))
        finally:
            bar.done()
        # On stderr: with --print-command, stdout holds only the command.
        print(f"gather3d view: no recording yet, rebuilt {stats.path} from {stats.events} events", file=sys.stderr)
    return path


def has_display() -> bool:
    """Whether a viewer window can open here (on Linux: DISPLAY or WAYLAND_DISPLAY is set)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run(args: argparse.Namespace) -> int:
    viewer = str(viewer_binary())
    if not args.print_command and not has_display():
        # The viewer would fail after a screenful of its own log lines.
        raise ConfigError(
            "no display (DISPLAY and WAYLAND_DISPLAY unset): use --print-command, run it where there is one"
        )
    command = [viewer, str(recording_of(args.run_dir))]
    if args.print_command:
        print(shlex.join(command))
        return 0
    return subprocess.call(command)
