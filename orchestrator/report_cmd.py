"""``gather3d report RUN_DIR``: a short report for people: a summary table and PNG pictures.

Writes ``RUN_DIR/report.md``, ``trajectories.png`` (paths in 3D, from above
and from the side, alive and crashed robots, the gathering point) and
``metrics.png`` (diameter, positions on the top plane and top height over
time), all from the event log.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from orchestrator.progress import Progress, log_progress


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="write a run's report (report.md with PNG pictures)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (holds an event log)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from observer.report import write_report

    bar = Progress(sys.stderr, period_s=2.0)
    try:
        files = write_report(args.run_dir, progress=log_progress(bar, "reading"))
    finally:
        bar.done()
    pictures = f"{files.trajectories.name} and {files.metrics.name}"
    print(f"gather3d report: wrote {files.report}, {files.html.name} (one file, pictures inside), {pictures}")
    return 0
