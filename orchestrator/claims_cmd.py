"""``gather3d claims [--quick]``: the paper's claims checked on a designed set of runs, one table.

The scenarios are sweeps (:mod:`orchestrator.sweep_grid`), the parts of
``orchestrator/claims/full.toml`` (``--quick``: ``quick.toml``, a few small
sim runs for CI), each run into ``OUT/PART`` (default ``OUT`` =
``claims/full`` or ``claims/quick``; resumable, as sweeps are). Every run's
summary holds every claim's verdict (:mod:`gather3d.claims`); the table counts,
per claim, the runs where its premise occurred, held, failed and stayed open,
and lists every failure with the one command that reproduces it, its run
directory, its schedule as a script (``RUN_DIR/schedule.json``: ``gather3d
script replay`` runs it again exactly, :mod:`sim.script`) and a Rerun
recording of it (``RUN_DIR/recording.rrd``, rebuilt from the log for the first
failing run of each claim; it draws every decision's geometry, the triangle
and peak of Lemma 1, the circle, cone and vertex of Lemma 2) with a picture of
that failure and the claim's geometry (``RUN_DIR/claim-NAME.png``). The table is
printed and written to ``OUT/claims.md``, the counts and failures to
``OUT/claims.json``.

Exit status: 0 every run finished (whatever the claims' verdicts: a failed
claim is a finding), 1 some run could not be run, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from gather3d.claims import CLAIMS
from gather3d.config import SUMMARY_FILE
from gather3d.errors import ConfigError
from orchestrator.script_cmd import export_run
from orchestrator.sweep_cmd import run_sweep
from orchestrator.sweep_grid import SweepSpec, parse_sweep

CLAIM_DIR = Path(__file__).parent / "claims"
PARAMS = ("engine", "algorithm", "n", "f", "crash", "truncation", "scheduler", "scenario", "seed")
ROWS = (*CLAIMS, "theorem")
TITLES = {
    "observation1": "Observation 1 (co-circular points on a cone: same vertex)",
    "lemma1": "Lemma 1 (two on top: the top stays on the triangle's sides)",
    "lemma2": "Lemma 2 (more than two: the top reaches the cone of S)",
    "collisions": "collision free (no meeting but the final gathering)",
    "theorem": "theorem (gathering, with crash faults)",
}


def load_parts(path: Path) -> list[SweepSpec]:
    """The sweeps of a claims file: every ``[[part]]`` table is a sweep file's content."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"claims file {path}: cannot read it ({exc})") from None
    parts = data.get("part")
    if not isinstance(parts, list) or not parts or set(data) != {"part"}:
        raise ConfigError(f"claims file {path}: expected only [[part]] tables, each a sweep")
    specs = []
    for k, part in enumerate(parts):
        if not isinstance(part, dict) or not isinstance(part.get("name"), str):
            raise ConfigError(f"claims file {path}: part {k} needs a name")
        specs.append(parse_sweep(part))
    if len({s.name for s in specs}) != len(specs):
        raise ConfigError(f"claims file {path}: two parts share a name")
    return specs


@dataclass
class Tally:
    """One row of the table: runs by verdict, and every failing run."""

    premise: int = 0
    held: int = 0
    failed: int = 0
    open: int = 0
    failures: list[dict[str, Any]] = field(default_factory=list)


def verdicts(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each claim's verdict in one run's summary, the theorem's from ``gathered`` (a run too large to be
    watched counts as one where no claim's premise occurred)."""
    claims = summary.get("claims") or {}
    unwatched = {"status": "no_premise", "premise_occurred": False, "first_failure": None}
    out = {name: claims.get(name, unwatched) for name in CLAIMS}
    gathered = bool(summary.get("gathered"))
    # Not gathered is a failure only when nothing could happen any more (the sim engine's "stopped" without its
    # Look budget spent); a time limit, a spent budget or an interruption leaves "finite time" open.
    sim = summary.get("sim") or {}
    stuck = summary.get("end_reason") == "stopped" and "sim" in summary and not sim.get("look_budget_exhausted")
    out["theorem"] = {
        "status": "held" if gathered else ("failed" if stuck else "open"),
        "premise_occurred": True,
        "first_failure": None if gathered else {"end_reason": summary.get("end_reason"), "t_s": summary["run_t_s"]},
    }
    return out


def tally(rows: list[dict[str, Any]]) -> dict[str, Tally]:
    """Every claim's row of the table, from the sweep rows (each run's ``summary.json``)."""
    table = {name: Tally() for name in ROWS}
    for row in rows:
        if row.get("status") != "ok":
            continue
        summary = json.loads((Path(row["run_dir"]) / SUMMARY_FILE).read_text(encoding="utf-8"))
        for name, v in verdicts(summary).items():
            t = table[name]
            if not v["premise_occurred"]:
                continue
            t.premise += 1
            if v["status"] == "held":
                t.held += 1
            elif v["status"] == "open":
                t.open += 1
            else:
                t.failed += 1
                first = v.get("first_failure") or {}
                t.failures.append(
                    {
                        "run_dir": row["run_dir"],
                        "command": row["command"],
                        "params": {k: row[k] for k in PARAMS},
                        "t_s": first.get("t_s"),
                        "failed": v.get("failed"),
                    }
                )
    return table


def record_failures(table: dict[str, Tally], *, recordings: bool = True) -> None:
    """Beside every failing run its schedule as a script (``schedule`` in its failure: ``gather3d script replay``
    runs it again exactly); for the first failing run of each claim, a Rerun recording rebuilt from its log
    (``recording``) and a picture of the failure with the claim's geometry (``picture``, RUN_DIR/claim-NAME.png)."""
    schedules: dict[str, str] = {}
    shown: dict[str, str] = {}
    for name, t in table.items():
        for k, failure in enumerate(t.failures):
            run_dir = failure["run_dir"]
            if run_dir not in schedules:
                schedules[run_dir] = str(export_run(Path(run_dir)))
            failure["schedule"] = schedules[run_dir]
            if not recordings or k > 0:
                continue
            from observer.claim_pictures import draw_failure  # matplotlib and rerun: only for a failure
            from observer.rebuild import rebuild_recording

            if run_dir not in shown:
                shown[run_dir] = str(rebuild_recording(Path(run_dir)).path)
            failure["recording"] = shown[run_dir]
            summary = json.loads((Path(run_dir) / SUMMARY_FILE).read_text(encoding="utf-8"))
            first = verdicts(summary)[name].get("first_failure") or {}
            picture = Path(run_dir) / f"claim-{name}.png"
            t_s = first.get("t_s")
            when = f"{t_s:.4f} s" if isinstance(t_s, int | float) else "the end"
            title = f"{TITLES[name]}\nfirst failure at t {when}: {_params(failure['params'])}"
            draw_failure(name, first, run_dir=Path(run_dir), path=picture, title=title)
            failure["picture"] = str(picture)


def _params(p: dict[str, Any]) -> str:
    crash = f" f={p['f']} {p['crash']}" if p["f"] or p["crash"] != "random" else ""
    return f"{p['engine']} {p['algorithm']} {p['scenario']} n={p['n']}{crash} {p['scheduler']} {p['truncation']}"


def markdown(table: dict[str, Tally], *, runs: int, shown: int = 5) -> str:
    """The table, then the failures of each claim (the first ``shown``), as Markdown."""
    lines = [
        f"{runs} runs.",
        "",
        "| claim | premise occurred | held | failed | open |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name in ROWS:
        t = table[name]
        lines.append(f"| {TITLES[name]} | {t.premise} | {t.held} | {t.failed} | {t.open} |")
    for name in ROWS:
        t = table[name]
        if not t.failures:
            continue
        lines += ["", f"{TITLES[name]}: {t.failed} failing run(s)", ""]
        for f in t.failures[:shown]:
            lines.append(
                f"- {_params(f['params'])}, first at t {f['t_s']} s: `{f['command']}` ({f['run_dir']}"
                + f", schedule {f['schedule']}"
                + (f", recording {f['recording']}, picture {f['picture']}" if f.get("recording") else "")
                + ")"
            )
        if len(t.failures) > shown:
            lines.append(f"- ... and {len(t.failures) - shown} more (claims.json)")
    return "\n".join(lines) + "\n"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "claims",
        help="check the paper's claims on a designed set of runs and print the table",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog="exit status: 0 every run finished (whatever the verdicts), 1 some run failed to run, 2 bad input",
    )
    p.add_argument("--quick", action="store_true", help="a few small sim runs (CI) instead of the full set")
    p.add_argument("--file", type=Path, default=None, help="a claims file of [[part]] sweeps (default: built in)")
    p.add_argument("--out", type=Path, default=None, help="results directory (default: claims/full or claims/quick)")
    p.add_argument("--workers", type=int, default=None, help="sim runs in parallel (default: each part's)")
    p.add_argument(
        "--no-recordings", action="store_true", help="no recordings nor pictures of the failures (schedules still)"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    name = "quick" if args.quick else "full"
    path = args.file if args.file is not None else CLAIM_DIR / f"{name}.toml"
    specs = load_parts(path)
    if args.workers is not None:
        if args.workers < 0:
            raise ConfigError(f"--workers must be >= 0, got {args.workers}")
        specs = [replace(s, workers=args.workers) for s in specs]  # every other field (description too) kept
    out: Path = args.out if args.out is not None else Path("claims") / name
    rows: list[dict[str, Any]] = []
    for spec in specs:
        if not args.quiet:
            sys.stderr.write(f"claims: part {spec.name}, {len(spec.runs)} runs, into {out / spec.name}\n")
        rows += run_sweep(spec, out / spec.name, progress=not args.quiet)
    errors = [r for r in rows if r.get("status") != "ok"]
    table = tally(rows)
    record_failures(table, recordings=not args.no_recordings)
    text = markdown(table, runs=len(rows))
    (out / "claims.md").write_text(text, encoding="utf-8")
    data = {
        "runs": len(rows),
        "errors": len(errors),
        "claims": {k: {**vars(t)} for k, t in table.items()},
    }
    (out / "claims.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    print(text, end="")
    for r in errors:
        print(f"  ERROR {r['key']}: {r.get('error')}\n    reproduce: {r['command']}")
    print(f"results in {out / 'claims.md'} and {out / 'claims.json'}")
    return 1 if errors else 0
