"""``gather3d decide``: the robot rule on snapshots read as JSON Lines from stdin.

Input, one object per line: ``{"points": [[x, y, z], ...], "self": i}``, points
in any frame whose Z axis points up, ``self`` the deciding robot's index.
Output, one JSON object per input line, in the input's frame: the destination
and every reason (see :func:`gather3d.decision_io.decision_to_dict`), or with
``--explain`` a few lines of prose for a person.

A bad line (malformed or too deeply nested JSON, text that is not UTF-8,
wrong shapes, NaN, infinite or float-overflowing coordinates, ``self`` out of
range, no points) prints ``gather3d decide: line N: reason`` on stderr and
``{"line": N, "error": reason}`` on stdout (so outputs stay aligned with
inputs); the other lines are still decided and the exit status is 1. Blank
lines are skipped (and counted). If the reader of stdout goes away the
command stops quietly with status 141, as a filter killed by SIGPIPE would.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Iterable
from typing import IO, Any

import numpy as np

from gather3d.decision_io import decision_to_dict
from gather3d.geometry import Array
from gather3d.rule import RULES, Case, Decision, Rule

_FLOAT_MAX = sys.float_info.max


class BadLine(ValueError):
    """An input line that is not a valid snapshot; the message says why."""


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "decide",
        help="apply the rule to snapshots read as JSON Lines on stdin",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--explain", action="store_true", help="print the reasons for a person instead of JSON")
    p.add_argument(
        "--algorithm", choices=sorted(RULES), default="gathering3d", help="robot rule (default: %(default)s)"
    )
    p.set_defaults(func=run)


def parse_snapshot(line: str) -> tuple[Array, int]:
    """Points (shape ``(n, 3)``) and the self index of one input line; raises BadLine."""
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as exc:
        raise BadLine(f"malformed JSON ({exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise BadLine("malformed JSON (nested too deeply)") from None
    if not isinstance(obj, dict):
        raise BadLine('expected an object {"points": [...], "self": i}')
    if "points" not in obj or "self" not in obj:
        missing = [k for k in ("points", "self") if k not in obj]
        raise BadLine(f"missing field {', '.join(repr(k) for k in missing)}")
    points = obj["points"]
    if not isinstance(points, list) or not points:
        raise BadLine("'points' must be a non-empty list of [x, y, z]")
    for i, p in enumerate(points):
        if not isinstance(p, list) or len(p) != 3:
            raise BadLine(f"points[{i}] must be [x, y, z], got {json.dumps(p)[:40]}")
        for v in p:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise BadLine(f"points[{i}] must hold numbers, got {json.dumps(v)[:40]}")
            if isinstance(v, int) and abs(v) > _FLOAT_MAX:
                raise BadLine(f"points[{i}] holds a coordinate too large for a float")
            if not math.isfinite(v):
                raise BadLine(f"points[{i}] holds a non-finite coordinate ({v})")
    self_index = obj["self"]
    if isinstance(self_index, bool) or not isinstance(self_index, int):
        raise BadLine(f"'self' must be an integer index, got {json.dumps(self_index)[:40]}")
    if not 0 <= self_index < len(points):
        raise BadLine(f"'self' is {self_index} but there are {len(points)} points")
    return np.array(points, dtype=np.float64), self_index


def _fmt(p: Any) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in p) + ")"


def explain(decision: Decision) -> str:
    """A few lines saying what the robot decided and why, for a person."""
    d = decision
    me = d.positions[d.self_index]
    lines = [
        f"robot at {_fmt(me)} sees {len(d.positions)} distinct position(s); tolerance {d.tolerance.eps:.3g}",
        f"top plane z = {d.top_height:.6g} holds {d.top_count} position(s); "
        f"the robot is {'on' if d.on_top_plane else 'below'} it",
    ]
    if d.circle is not None:
        kind = "circle of co-circularity" if d.circle.kind.value == "co_circle" else "minimum enclosing circle"
        lines.append(
            f"S is the {kind}: centre {_fmt(d.circle.centre)}, radius {d.circle.radius:.6g}; "
            f"{len(d.on_circle)} position(s) on it (CS)"
        )
    if d.cone_vertex is not None:
        lines.append(f"the robot is on S: it climbs the 45-degree cone to its vertex V = {_fmt(d.cone_vertex)}")
    if d.triangle_peak is not None:
        lines.append(f"two positions on top: it climbs to the equilateral triangle's peak T = {_fmt(d.triangle_peak)}")
    if d.case is Case.TO_CIRCLE_FROM_INSIDE:
        lines.append("the robot is inside S: it goes to the nearest position of CS (3D distance)")
    elif d.case is Case.TO_CIRCLE_FROM_BELOW:
        lines.append("the robot is below the top plane: it goes to the nearest position of CS (3D distance)")
    elif d.case is Case.TO_CLOSEST_OF_TWO:
        lines.append("the robot is below the top plane: it goes to the nearer of the two top positions")
    elif d.case is Case.TO_UNIQUE_TOP:
        lines.append("the robot is below the top plane: it goes to the one top position")
    if len(d.candidates) > 1:
        lines.append(
            f"{len(d.candidates)} candidates tied for ClosestPoint (the smallest X, Y, Z in this frame wins): "
            + ", ".join(map(_fmt, d.candidates))
        )
    verb = "stays where it is (null move)" if d.is_null_move else f"moves to {_fmt(d.destination)}"
    lines.append(f"case {d.case.value}: the robot {verb}")
    return "\n".join(lines)


def decide_stream(
    stdin: Iterable[str | bytes], stdout: IO[str], stderr: IO[str], *, rule: Rule, explain_mode: bool
) -> int:
    """Decide every line of ``stdin`` (text, or bytes read as UTF-8); returns the exit
    status (0, or 1 if any line was bad)."""
    bad = 0
    for lineno, raw in enumerate(stdin, start=1):
        try:
            line = raw.decode("utf-8") if isinstance(raw, bytes) else raw
            if not line.strip():
                continue
            points, self_index = parse_snapshot(line)
            with np.errstate(all="ignore"):  # an overflow is reported as the line's error, not a warning
                decision = rule(points, self_index=self_index)
        except UnicodeDecodeError as exc:
            bad += 1
            _report(stdout, stderr, lineno, f"not UTF-8 text (byte {exc.start})", explain_mode=explain_mode)
            continue
        except (BadLine, ValueError) as exc:  # ValueError: the rule refused the points (e.g. overflow)
            bad += 1
            _report(stdout, stderr, lineno, str(exc), explain_mode=explain_mode)
            continue
        if explain_mode:
            stdout.write(f"line {lineno}:\n{explain(decision)}\n\n")
        else:
            stdout.write(json.dumps(decision_to_dict(decision), separators=(",", ":")) + "\n")
    stdout.flush()
    return 1 if bad else 0


def _report(stdout: IO[str], stderr: IO[str], lineno: int, reason: str, *, explain_mode: bool) -> None:
    print(f"gather3d decide: line {lineno}: {reason}", file=stderr)
    if not explain_mode:
        stdout.write(json.dumps({"line": lineno, "error": reason}) + "\n")


def run(args: argparse.Namespace) -> int:
    try:
        return decide_stream(
            sys.stdin.buffer, sys.stdout, sys.stderr, rule=RULES[args.algorithm], explain_mode=args.explain
        )
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): stop quietly, as a filter does.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
