"""``gather3d report``: a run told for people who will not open a viewer.

Writes, in the run directory, ``report.md`` (the summary as a table, and the
pictures) and two PNG files drawn with matplotlib (Agg, no display needed):

- ``trajectories.png``: every robot's path in 3D, in a view from above and in
  a view from the side, alive robots in blue and crashed ones in red, starts
  as hollow circles, ends as dots (crosses for crashed robots), and the
  gathering point as a gold star;
- ``metrics.png``: the configuration's diameter, the number of positions on
  the top plane and the top height over time, with crashes and the gathering
  marked.

Everything comes from the event log (``summary.json`` is used when present,
else the summary is computed from the log); all points are in the world frame.
"""

from __future__ import annotations

import base64
import html
import json
import math
import textwrap
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.config import SUMMARY_FILE, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import Progress as LogProgress
from gather3d.eventlog import events_path, read_events
from gather3d.events import Event
from gather3d.geometry import Array
from gather3d.metrics import summarize
from observer.run_config import config_of_run, run_parameters
from observer.state import SwarmState

REPORT_FILE = "report.md"
HTML_FILE = "report.html"
TRAJECTORIES_PNG = "trajectories.png"
METRICS_PNG = "metrics.png"

ALIVE_COLOUR = "#2f6fd6"
CRASHED_COLOUR = "#d62f2f"
GATHER_COLOUR = "#f2b600"
MAX_SAMPLES = 4000
"""About this many points per time series at most (long runs are sampled evenly in time)."""
MAX_PATH_TOTAL = 200_000
"""Path points kept over the whole swarm (see :func:`max_path_points`)."""


@dataclass
class Replay:
    """Paths and time series of one run, replayed from its events."""

    paths: list[list[Array]]
    alive: np.ndarray
    gathering_point: Array | None
    t_s: list[float] = field(default_factory=list)
    diameter: list[float] = field(default_factory=list)
    diameter_live: list[float] = field(default_factory=list)
    top_plane: list[int] = field(default_factory=list)
    top_height: list[float] = field(default_factory=list)
    cycles_done: list[int] = field(default_factory=list)
    crash_t_s: list[float] = field(default_factory=list)
    gathered_t_s: float | None = None


def max_path_points(n_robots: int) -> int:
    """The most points kept of one robot's path: 200,000 points over the swarm, at least 20 each."""
    return max(20, MAX_PATH_TOTAL // max(n_robots, 1))


def _thin(path: list[Array]) -> None:
    """Drop every other interior point (the start and the latest kept): the path keeps its shape."""
    path[1:-1] = path[2:-1:2]


def replay(events: Iterable[Event], *, span_s: float | None = None) -> Replay:
    """Every robot's successive positions (start, each move's end, its crash) and the figures over time.

    One pass, streaming, in memory bounded by the number of robots: each path keeps at most
    :func:`max_path_points` points (thinned evenly as it grows), and the time series at most
    about :data:`MAX_SAMPLES` samples, one per ``span_s / MAX_SAMPLES`` seconds of the log
    (``span_s``: the run's length, e.g. the summary's ``run_t_s``; None: every change).
    """
    state: SwarmState | None = None
    paths: list[list[Array]] = []
    out = Replay(paths=paths, alive=np.zeros(0, dtype=bool), gathering_point=None)
    step_s = span_s / MAX_SAMPLES if span_s is not None and span_s > 0.0 else 0.0
    next_sample_t = -math.inf
    cap = 0
    pending: float | None = None  # a change not yet sampled (the last one is always drawn)

    def sample(t_s: float) -> None:
        assert state is not None
        m = state.metrics()
        out.t_s.append(t_s)
        out.diameter.append(m.diameter)
        out.diameter_live.append(m.diameter_live)
        out.top_plane.append(m.top_plane_positions)
        out.top_height.append(m.top_height)
        out.cycles_done.append(state.counts()[0])

    for e in events:
        kind = e["kind"]
        if state is None:
            if kind != "run_start":
                continue
            state = SwarmState.initial(e["positions"])
            paths.extend([p.copy()] for p in state.positions)
            cap = max_path_points(state.n_robots)
        change = state.apply(e)
        if change.segment is not None:
            robot_id, _, end = change.segment
            path = paths[robot_id]
            path.append(end)
            if len(path) > cap:
                _thin(path)
        if kind == "crash":
            out.crash_t_s.append(float(e["t_s"]))
        if kind == "gathered" and out.gathered_t_s is None:
            out.gathered_t_s = float(e["t_s"])
        if kind in ("run_start", "move_end", "crash"):
            t = float(e["t_s"])
            if t >= next_sample_t:
                sample(t)
                next_sample_t = t + step_s
                pending = None
            else:
                pending = t
    if state is None:
        raise ConfigError("the event log has no run_start event")
    if pending is not None:
        sample(pending)
    out.alive = state.alive.copy()
    out.gathering_point = state.gathering_point
    return out


def _draw_paths(ax: Any, r: Replay, dims: tuple[int, ...]) -> None:
    for k, path in enumerate(r.paths):
        pts = np.array(path)
        colour = ALIVE_COLOUR if r.alive[k] else CRASHED_COLOUR
        coords = [pts[:, d] for d in dims]
        ax.plot(*coords, color=colour, linewidth=1.0, alpha=0.7)
        ax.scatter(*[c[:1] for c in coords], facecolors="none", edgecolors=colour, s=28, linewidths=1.0)
        marker = "o" if r.alive[k] else "X"
        ax.scatter(*[c[-1:] for c in coords], color=colour, s=30 if r.alive[k] else 60, marker=marker, zorder=6)
    if r.gathering_point is not None:
        # Hollow, under the end markers: the robots that ended there stay visible inside it.
        g = r.gathering_point
        ax.scatter(*[g[d : d + 1] for d in dims], facecolors="none", edgecolors=GATHER_COLOUR, s=420, marker="*",
                   linewidths=2.0, zorder=5)  # fmt: skip


def draw_trajectories(r: Replay, path: Path, *, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig = plt.figure(figsize=(19, 5.6), dpi=110)
    ax3 = fig.add_subplot(1, 4, 1, projection="3d")
    _draw_paths(ax3, r, (0, 1, 2))
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z (up)")
    ax3.set_title("3D paths")
    views = [
        ((0, 1), "seen from above (x-y)", ("x", "y")),
        ((0, 2), "seen from the side (x-z)", ("x", "z (up)")),
        ((1, 2), "seen from the front (y-z)", ("y", "z (up)")),
    ]
    for i, (dims, name, labels) in enumerate(views, start=2):
        ax = fig.add_subplot(1, 4, i)
        _draw_paths(ax, r, dims)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color=ALIVE_COLOUR, label="alive robot's path"),
        Line2D([], [], marker="o", color="grey", markerfacecolor="none", linestyle="", label="start"),
        Line2D([], [], marker="o", color="grey", linestyle="", label="end (alive)"),
    ]
    if not r.alive.all():
        handles[1:1] = [Line2D([], [], color=CRASHED_COLOUR, label="crashed robot's path")]
        handles.append(Line2D([], [], marker="X", color=CRASHED_COLOUR, linestyle="", label="crashed here"))
    if r.gathering_point is not None:
        handles.append(
            Line2D([], [], marker="*", color=GATHER_COLOUR, markerfacecolor="none", markersize=16, linestyle="")
        )
        handles[-1].set_label("gathering point")
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path)
    plt.close(fig)


def draw_metrics(
    r: Replay, path: Path, *, title: str, simulated: bool = False, epochs: Sequence[tuple[float, float]] = ()
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 10), dpi=110, sharex=True)
    t = np.array(r.t_s)
    axes[0].plot(t, r.diameter, color="black", label="all robots", drawstyle="steps-post")
    if r.crash_t_s:
        axes[0].plot(t, r.diameter_live, color=ALIVE_COLOUR, label="live robots", drawstyle="steps-post")
    axes[0].set_ylabel("diameter")
    axes[0].set_ylim(bottom=0)
    axes[1].plot(t, r.top_plane, color="#7a3fb8", drawstyle="steps-post")
    axes[1].set_ylabel("positions on\nthe top plane")
    axes[1].yaxis.get_major_locator().set_params(integer=True)
    axes[1].set_ylim(bottom=0)
    axes[2].plot(t, r.top_height, color="#1f8a5b", drawstyle="steps-post")
    axes[2].set_ylabel("top height (z)")
    axes[3].plot(t, r.cycles_done, color="#555555", drawstyle="steps-post")
    axes[3].set_ylabel("cycles done\n(all robots)")
    axes[3].set_ylim(bottom=0)
    for k, (_, end) in enumerate(epochs):  # the epochs' ends (the first starts at 0)
        axes[3].axvline(end, color="#7a3fb8", linestyle=":", linewidth=1, label="epoch end" if k == 0 else None)
    axes[3].set_xlabel(
        "simulated time since the start (s, the sim engine's clock)" if simulated else "wall time since the start (s)"
    )
    for ax in axes:
        ax.grid(alpha=0.3)
        for k, tc in enumerate(r.crash_t_s):
            ax.axvline(tc, color=CRASHED_COLOUR, linestyle="--", linewidth=1, label="crash" if k == 0 else None)
        if r.gathered_t_s is not None:
            ax.axvline(r.gathered_t_s, color=GATHER_COLOUR, linewidth=2, label="gathered")
    # Above the panels, not over the curves (the "all robots" line ran under it).
    handles, labels = axes[0].get_legend_handles_labels()
    more = axes[3].get_legend_handles_labels()
    handles, labels = handles + more[0][:1], labels + more[1][:1]  # the epoch line once
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.91), ncol=max(1, len(labels)),
               frameon=False)  # fmt: skip
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.88))
    fig.savefig(path)
    plt.close(fig)


def _fmt_point(p: Any) -> str:
    return "—" if p is None else "(" + ", ".join(f"{float(v):.4g}" for v in p) + ")"


def _run_config(run_dir: Path, path: Path) -> RunConfig | None:
    """The run's configuration (:func:`observer.run_config.config_of_run`), or None when there is none."""
    try:
        return config_of_run(run_dir, path)
    except ConfigError:
        return None


def summary_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    cycles = summary.get("cycles_per_robot") or [0]
    rows = [
        ("run", str(summary.get("run_id"))),
        ("robots", str(summary.get("n_robots"))),
        ("gathered", "yes" if summary.get("gathered") else "no"),
        ("gathering point", _fmt_point(summary.get("gathering_point"))),
        ("end", str(summary.get("end_reason"))),
        ("run time (s, the log's clock)", f"{float(summary.get('run_t_s') or 0.0):.3g}"),
        ("wall time (s)", f"{float(summary.get('wall_s') or 0.0):.3g}"),
        ("epochs", str(summary.get("epochs"))),
        ("cycles per robot (min / median / max)", f"{min(cycles)} / {float(np.median(cycles)):g} / {max(cycles)}"),
        ("moves (truncated)", f"{summary.get('moves')} ({summary.get('truncated_moves')})"),
        ("null moves", str(summary.get("null_moves"))),
        ("total distance / initial diameter", f"{float(summary.get('distance_over_initial_diameter') or 0.0):.3g}"),
        ("crashed robots", str(summary.get("crashed"))),
        ("rejected messages", str(summary.get("rejected_total"))),
        ("invariant violations", str(summary.get("invariant_violations"))),
    ]
    return rows


@dataclass(frozen=True)
class ReportFiles:
    report: Path
    trajectories: Path
    metrics: Path
    html: Path


def write_report(run_dir: Path, *, progress: LogProgress | None = None) -> ReportFiles:
    """Write ``report.md``, ``trajectories.png`` and ``metrics.png`` into ``run_dir``.

    The log is read streaming (twice without ``summary.json``: the summary, then the paths), in
    memory bounded by the number of robots; ``progress(bytes_read, bytes_total)`` follows each read.
    """
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a run directory")
    path = events_path(run_dir)
    if not any(True for _ in read_events(path)):  # read_events: "no event log at ..." when there is none
        raise ConfigError(f"{path} holds no events")
    summary_path = run_dir / SUMMARY_FILE
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{summary_path}: not JSON ({exc.msg})") from None
    else:
        try:
            summary = summarize(read_events(path, progress=progress))
        except ValueError as exc:
            raise ConfigError(f"{run_dir}: {exc}") from None
    span = summary.get("run_t_s")
    r = replay(read_events(path, progress=progress), span_s=float(span) if isinstance(span, int | float) else None)
    verdict = "gathered" if summary.get("gathered") else "did not gather"
    config = _run_config(run_dir, path)
    params = run_parameters(config)
    title = f"run {summary.get('run_id')}: {summary.get('n_robots')} robots, {verdict}"
    files = ReportFiles(run_dir / REPORT_FILE, run_dir / TRAJECTORIES_PNG, run_dir / METRICS_PNG, run_dir / HTML_FILE)
    simulated = (config is not None and config.engine == "sim") or summary.get("engine") == "sim"
    draw_trajectories(r, files.trajectories, title="\n".join([title, *textwrap.wrap(params, 190)]))
    intervals = [(float(a), float(b)) for a, b in summary.get("epoch_intervals_s") or []]
    draw_metrics(r, files.metrics, title="\n".join([title, *textwrap.wrap(params, 95)]), simulated=simulated,
                 epochs=intervals)  # fmt: skip
    lines = [f"# {title}", "", f"*{params}*", "", "| | |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in summary_rows(summary)]
    lines += [
        "",
        "## Paths",
        "",
        "Blue: robots alive at the end; red: crashed robots (a cross where each stopped). "
        "Hollow circles are the starts; the gold star is the gathering point.",
        "",
        f"![trajectories]({TRAJECTORIES_PNG})",
        "",
        "## Over time",
        "",
        "The diameter of the configuration, how many distinct positions share the top plane, "
        "and the top height (which never decreases); dashed red lines are crashes, the gold line the gathering.",
        "",
        f"![metrics]({METRICS_PNG})",
        "",
    ]
    if summary.get("invariant_violations"):
        lines += ["## Invariant violations", ""]
        lines += [f"- `{json.dumps(v)}`" for v in summary.get("invariant_violation_list", [])]
        lines.append("")
    files.report.write_text("\n".join(lines), encoding="utf-8")
    violations = list(summary.get("invariant_violation_list", [])) if summary.get("invariant_violations") else []
    write_html(files, title=title, params=params, rows=summary_rows(summary), violations=violations)
    return files


def write_html(
    files: ReportFiles, *, title: str, params: str, rows: list[tuple[str, str]], violations: list[Any]
) -> None:
    """``report.html``: the report in one self-contained file (the pictures embedded), to send or open anywhere."""

    def picture(path: Path, alt: str) -> str:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}" style="max-width:100%">'

    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    broken = "".join(f"<li><code>{html.escape(json.dumps(v))}</code></li>" for v in violations)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em}}
th{{text-align:left;padding-right:2em;font-weight:normal;color:#555}}td{{font-family:monospace}}</style></head>
<body><h1>{html.escape(title)}</h1><p><em>{html.escape(params)}</em></p>
<table>{table}</table>
<h2>Paths</h2><p>Blue: robots alive at the end; red: crashed robots (a cross where each stopped). Hollow circles
are the starts; the gold star is the gathering point.</p>{picture(files.trajectories, "paths")}
<h2>Over time</h2><p>The diameter, the positions on the top plane, the top height (which never decreases) and
the cycles done; dashed red lines are crashes, the gold line the gathering, dotted lines the epochs' ends.</p>
{picture(files.metrics, "figures over time")}
{"<h2>Invariant violations</h2><ul>" + broken + "</ul>" if violations else ""}
</body></html>
"""
    files.html.write_text(page, encoding="utf-8")
