"""``gather3d sweep-report RESULTS``: PNG plots of a sweep's results table.

RESULTS is a sweep directory (``results.parquet`` in it) or a results table
(``.parquet`` or ``.csv``). For each of n and f on the x axis, one PNG with
three panels: success rate (share of runs that gathered), epochs until
gathering and total distance travelled divided by the initial diameter (both
means over the gathered runs, with their standard deviation), one line per
(algorithm, scheduler, truncation policy) group and per engine when there
are several. The plots go to ``--out`` (default: next to the table), and a
table of the groups is printed.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError

GROUP_KEYS = ("engine", "algorithm", "scheduler", "truncation")
METRICS = (
    ("success", "success rate"),
    ("epochs", "epochs to gather (mean ± sd, gathered runs)"),
    ("distance_over_initial_diameter", "distance / initial diameter (mean ± sd)"),
)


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


def _varying(rows: list[dict[str, Any]]) -> list[str]:
    """The group keys that take more than one value in ``rows`` (the lines of a plot)."""
    return [k for k in GROUP_KEYS if len({r.get(k) for r in rows}) > 1] or ["algorithm"]


def _label(row: dict[str, Any], varying: list[str]) -> str:
    return " / ".join(str(row.get(k)) for k in varying)


def group_series(rows: list[dict[str, Any]], x: str) -> dict[str, dict[str, list[tuple[float, float, float]]]]:
    """label -> metric -> [(x, mean, sd)], x ascending; success is the share of rows gathered."""
    varying = _varying(rows)
    cells: dict[str, dict[float, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r.get("status", "ok") != "ok":
            continue
        cells[_label(r, varying)][float(r[x])].append(r)
    out: dict[str, dict[str, list[tuple[float, float, float]]]] = {}
    for label, by_x in sorted(cells.items()):
        series: dict[str, list[tuple[float, float, float]]] = {m: [] for m, _ in METRICS}
        for xv in sorted(by_x):
            rs = by_x[xv]
            ok = [r for r in rs if r.get("gathered")]
            series["success"].append((xv, len(ok) / len(rs), 0.0))
            for m in ("epochs", "distance_over_initial_diameter"):
                mean, sd = _stats([float(r[m]) for r in ok if r.get(m) is not None])
                series[m].append((xv, mean, sd))
        out[label] = series
    return out


def plot(rows: list[dict[str, Any]], x: str, path: Path, *, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = group_series(rows, x)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(5.2 * len(METRICS), 4.4), constrained_layout=True)
    for ax, (metric, ylabel) in zip(axes, METRICS, strict=True):
        for i, (label, s) in enumerate(series.items()):
            # Lines that coincide (a success rate of 1 everywhere) stay visible by style and marker.
            style = {"linestyle": ("-", "--", ":", "-.")[i % 4], "marker": "osv^D<>p"[i % 8]}
            pts = s[metric]
            xs = [p[0] for p in pts]
            ys = [p[1] for p in pts]
            if metric == "success":
                ax.plot(xs, ys, label=label, **style)
            else:
                ax.errorbar(xs, ys, yerr=[p[2] for p in pts], capsize=3, label=label, **style)
        ax.set_xlabel(x)
        ax.set_ylabel(ylabel)
        if metric == "success":
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, title=" / ".join(_varying(rows)))
    fig.suptitle(title)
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
    written = []
    for x in ("n", "f"):
        path = out / f"sweep_by_{x}.png"
        plot(rows, x, path, title=f"{len(rows)} runs, against {x}")
        written.append(path)
    varying = _varying(rows)
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[_label(r, varying)].append(r)
    print(f"{'group (' + ' / '.join(varying) + ')':<48} {'runs':>5} {'gathered':>9} {'epochs':>8} {'dist/D0':>8}")
    for label, members in sorted(groups.items()):
        ok = [r for r in members if r.get("gathered")]
        ep, _ = _stats([float(r["epochs"]) for r in ok if r.get("epochs") is not None])
        dist, _ = _stats([float(r["distance_over_initial_diameter"]) for r in ok if r.get("epochs") is not None])
        print(f"{label:<48} {len(members):>5} {len(ok):>9} {ep:>8.2f} {dist:>8.2f}")
    print("plots: " + ", ".join(str(p) for p in written))
    return 0
