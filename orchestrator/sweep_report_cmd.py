"""``gather3d sweep-report RESULTS``: PNG plots of a sweep's results table.

RESULTS is a sweep directory (``results.parquet`` in it) or a results table
(``.parquet`` or ``.csv``). For each x axis (n; f as a count; f as a share of
n; the f plots only when some run crashed), one PNG with three panels: success
rate (share of runs that gathered, with its Wilson 95 % interval; left out, and
said, when every run gathered), epochs until gathering and total distance
travelled divided by the initial diameter (means over the gathered runs, with
their standard deviation). Nothing that differs is pooled: every combination of
the parameters that vary (engine, algorithm, scheduler, truncation, scenario,
crash mode, delta, and n on the f plots, f on the n plot) is its own line. Each
title names the sweep and the parameters all runs share. The plots go to
``--out`` (default: next to the table), and a table of the groups is printed.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError

GROUP_KEYS = ("engine", "algorithm", "scheduler", "truncation", "scenario", "crash", "delta")
"""Parameters that make two runs different experiments: never pooled into one line when they differ."""
METRICS = (
    ("success", "success rate (Wilson 95 % interval)"),
    ("epochs", "epochs to gather (mean ± sd, gathered runs)"),
    ("distance_over_initial_diameter", "distance / initial diameter (mean ± sd)"),
)
XS = ("n", "f", "f_share")
"""The x axes: the number of robots, the number of crashes, and crashes as a share of n."""
LINE_KEYS = {"n": ("f",), "f": ("n",), "f_share": ("n",)}
"""What varies besides the x axis and is drawn as separate lines, not pooled: against f, every n is its own
line (in a grid with f up to n - 1, f = 4 comes from n = 5 only: pooled, an n effect looks like an f one)."""
Z95 = 1.959963984540054


def wilson(successes: int, runs: int, *, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default): sound at 0/n and n/n, unlike mean +- sd."""
    if runs == 0:
        return math.nan, math.nan
    p = successes / runs
    denom = 1.0 + z * z / runs
    centre = (p + z * z / (2 * runs)) / denom
    half = z * math.sqrt(p * (1.0 - p) / runs + z * z / (4 * runs * runs)) / denom
    if successes == runs:  # the formula's rounding leaves 1 - 1e-16
        return max(0.0, centre - half), 1.0
    if successes == 0:
        return 0.0, min(1.0, centre + half)
    return max(0.0, centre - half), min(1.0, centre + half)


def _coerce(v: str) -> Any:
    if v == "":
        return None
    if v in ("True", "False"):
        return v == "True"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def load_rows(path: Path) -> tuple[list[dict[str, Any]], Path]:
    """The rows of a results table, and the directory the plots go to by default."""
    if path.is_dir():
        for name in ("results.parquet", "results.csv"):
            if (path / name).exists():
                path = path / name
                break
        else:
            raise ConfigError(f"{path} holds no results.parquet or results.csv (run gather3d sweep first)")
    if not path.exists():
        raise ConfigError(f"no results table at {path}")
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = pq.read_table(path).to_pylist()
    elif path.suffix == ".csv":
        with path.open(newline="", encoding="utf-8") as f:
            rows = [{k: _coerce(v) for k, v in r.items()} for r in csv.DictReader(f)]
    else:
        raise ConfigError(f"{path}: expected a .parquet or .csv results table")
    if not rows:
        raise ConfigError(f"{path}: the table has no rows")
    missing = [k for k in ("n", "f", "gathered", *GROUP_KEYS) if k not in rows[0]]
    if missing and all(r.get("status") == "error" for r in rows):  # no run finished: no metric column
        raise ConfigError(f"{path}: every one of the {len(rows)} run(s) failed (see its error column); nothing to plot")
    if missing:
        raise ConfigError(f"{path}: not a sweep results table (no column {', '.join(missing)})")
    return rows, path.parent


def _stats(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    mean = sum(values) / len(values)
    var = sum((v - mean) ** 2 for v in values) / len(values)
    return mean, math.sqrt(var)


def _x(row: dict[str, Any], x: str) -> float:
    if x == "f_share":
        return float(row["f"]) / float(row["n"])
    return float(row[x])


def _varying(rows: list[dict[str, Any]], keys: tuple[str, ...] = GROUP_KEYS) -> list[str]:
    """The keys of ``keys`` that take more than one value in ``rows``."""
    return [k for k in keys if k in rows[0] and len({r.get(k) for r in rows}) > 1]


def fixed_parameters(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The parameters every run shares (what a figure's title must state, since no line shows them)."""
    keys = ("n", "f", "seed", *GROUP_KEYS, "time_limit_s")
    return {k: rows[0][k] for k in keys if k in rows[0] and len({r.get(k) for r in rows}) == 1}


def _label(row: dict[str, Any], keys: list[str]) -> str:
    return ", ".join(f"{k} {row.get(k)}" for k in keys) or "all runs"


def group_series(rows: list[dict[str, Any]], x: str) -> dict[str, dict[str, list[tuple[float, float, float, float]]]]:
    """label -> metric -> [(x, value, low, high)], x ascending. Lines are the groups of the parameters that
    vary (:data:`GROUP_KEYS`, and :data:`LINE_KEYS` for ``x``): nothing that differs is pooled. Success: the
    share gathered with its Wilson interval; the other metrics: mean +- sd over the gathered runs."""
    keys = _varying(rows, (*GROUP_KEYS, *LINE_KEYS[x]))
    cells: dict[str, dict[float, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r.get("status", "ok") != "ok":
            continue
        cells[_label(r, keys)][_x(r, x)].append(r)
    out: dict[str, dict[str, list[tuple[float, float, float, float]]]] = {}
    for label, by_x in sorted(cells.items()):
        series: dict[str, list[tuple[float, float, float, float]]] = {m: [] for m, _ in METRICS}
        for xv in sorted(by_x):
            rs = by_x[xv]
            ok = [r for r in rs if r.get("gathered")]
            low, high = wilson(len(ok), len(rs))
            series["success"].append((xv, len(ok) / len(rs), low, high))
            for m in ("epochs", "distance_over_initial_diameter"):
                mean, sd = _stats([float(r[m]) for r in ok if r.get(m) is not None])
                series[m].append((xv, mean, mean - sd, mean + sd))
        out[label] = series
    return out


XLABELS = {"n": "robots (n)", "f": "crashed robots (f, a count)", "f_share": "crashed robots, as a share of n (f / n)"}


def plot(rows: list[dict[str, Any]], x: str, path: Path, *, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    series = group_series(rows, x)
    all_success = all(p[1] == 1.0 for s in series.values() for p in s["success"])
    metrics = [m for m in METRICS if not (m[0] == "success" and all_success)]
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.4 * len(metrics), 4.8), constrained_layout=True)
    axes = list(axes) if len(metrics) > 1 else [axes]
    for ax, (metric, ylabel) in zip(axes, metrics, strict=True):
        for i, (label, s) in enumerate(series.items()):
            # Lines that coincide stay visible by style, marker and a small sideways offset.
            style = {"linestyle": ("-", "--", ":", "-.")[i % 4], "marker": "osv^D<>p"[i % 8]}
            pts = [p for p in s[metric] if not math.isnan(p[1])]
            if not pts:
                continue
            span = max(p[0] for p in pts) - min(p[0] for p in pts) or 1.0
            shift = (i - (len(series) - 1) / 2) * 0.008 * span
            xs = [p[0] + shift for p in pts]
            ys = [p[1] for p in pts]
            err = [[p[1] - p[2] for p in pts], [p[3] - p[1] for p in pts]]
            ax.errorbar(xs, ys, yerr=err, capsize=3, label=label, **style)
        ax.set_xlabel(XLABELS[x])
        ax.set_ylabel(ylabel)
        if x in ("n", "f"):
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if metric == "success":
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    note = "every run gathered: the success panel is left out" if all_success else ""
    fig.suptitle(title + (f"\n{note}" if note else ""), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sweep-report",
        help="PNG plots of a sweep: success rate, epochs, distance / initial diameter vs n and f",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("results", type=Path, metavar="RESULTS", help="a sweep directory or its results.parquet/.csv")
    p.add_argument("--out", type=Path, default=None, help="directory for the PNGs (default: next to the table)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rows, default_out = load_rows(args.results)
    out: Path = args.out if args.out is not None else default_out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the directory ({exc.strerror})") from None
    name = (args.results if args.results.is_dir() else args.results.parent).resolve().name
    fixed = fixed_parameters(rows)
    fixed_text = ", ".join(f"{k} {v}" for k, v in fixed.items()) or "none"
    written = []
    for x in XS:
        if x != "n" and {r.get("f") for r in rows} == {0}:
            continue  # no crash anywhere: nothing to draw against f
        path = out / f"sweep_by_{x}.png"
        title = f"sweep {name}: {len(rows)} runs against {XLABELS[x]}\nfixed: {fixed_text}"
        plot(rows, x, path, title=title)
        written.append(path)
    varying = _varying(rows) + [k for k in ("n", "f") if len({r.get(k) for r in rows}) > 1]
    print(f"sweep {name}: {len(rows)} runs; fixed parameters: {fixed_text}")
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[_label(r, varying)].append(r)
    print(f"{'group':<60} {'runs':>5} {'gathered':>9} {'95 % interval':>14} {'epochs':>8} {'dist/D0':>8}")
    for label, members in sorted(groups.items()):
        ok = [r for r in members if r.get("gathered")]
        low, high = wilson(len(ok), len(members))
        ep, _ = _stats([float(r["epochs"]) for r in ok if r.get("epochs") is not None])
        dist, _ = _stats([float(r["distance_over_initial_diameter"]) for r in ok if r.get("epochs") is not None])
        interval = f"{low:.2f}-{high:.2f}"
        print(f"{label:<60} {len(members):>5} {len(ok):>9} {interval:>14} {ep:>8.2f} {dist:>8.2f}")
    print("plots: " + ", ".join(str(p) for p in written))
    return 0
