"""``gather3d record RUN_DIR``: rebuild ``RUN_DIR/recording.rrd`` from the event log.

The event log is the record of the run; the recording is a view of it. This
works for runs made with ``--no-observer`` and after an observer was killed.
Decision geometry is recomputed from each Look with the run's rule.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError
from orchestrator.progress import Progress, log_progress


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "record",
        help="rebuild a run's Rerun recording from its event log",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (holds an event log)")
    p.add_argument(
        "--out", type=Path, default=None, metavar="FILE", help="write this .rrd file instead of RUN_DIR/recording.rrd"
    )
    p.set_defaults(func=run)


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that is not a place for a recording (it would be replaced by one)."""
    if out.suffix != ".rrd":
        raise ConfigError(f"--out {out}: expected a .rrd file name (an existing file there is replaced)")
    if out.is_dir():
        raise ConfigError(f"--out {out} is a directory; give a .rrd file name")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {out}: no directory {out.parent}")


def run(args: argparse.Namespace) -> int:
    # Imported here: rerun takes about a second to import, other commands need not pay it.
    from observer.rebuild import rebuild_recording

    if args.out is not None:
        check_out(args.out)
    t0 = time.perf_counter()
    bar = Progress(sys.stderr, period_s=2.0)
    try:
        stats = rebuild_recording(args.run_dir, out=args.out, progress=log_progress(bar, "rebuilding the recording"))
    finally:
        bar.done()
    print(
        f"gather3d record: wrote {stats.path} from {stats.events} events "
        f"({stats.frames} frames, {stats.decisions} decisions) in {time.perf_counter() - t0:.2f} s"
    )
    if stats.unmatched_decisions:
        print(f"gather3d record: {stats.unmatched_decisions} decision(s) had no look event to recompute them from")
    return 0
