"""``gather3d report``: a run told for people who will not open a viewer.

Writes, in the run directory, ``report.md`` (the summary as a table, and the
pictures) and two PNG files drawn with matplotlib (Agg, no display needed):

- ``trajectories.png``: every robot's path in 3D and seen from above, from the
  side and from the front, alive robots in blue and crashed ones in red, starts
  as hollow circles (with the robots' ids up to
  :data:`~observer.legibility.MAX_SHOWN_IDS` robots), ends as dots (crosses for
  crashed robots), and the gathering point as a gold star. Above
  :data:`~observer.legibility.MAX_DRAWN_PATHS` robots one line per robot is a
  hairball: the views from above, the side and the front draw the density of the
  paths instead (path length per cell, log scale), the 3D view the starts and ends;
- ``metrics.png``: the configuration's diameter, the spread of the live robots
  (percentiles of their distance to their centroid), the number of positions on
  the top plane, the top height and the cycles done over time, with crashes,
  epochs and the gathering marked; a figure that never changes says so in a
  thin panel, and a count spanning orders of magnitude is drawn on a log scale.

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
from dataclasses import dataclass, field, replace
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
from observer.legibility import MAX_DRAWN_PATHS, MAX_SHOWN_IDS, point_text
from observer.run_config import config_of_run, run_parameters
from observer.state import SwarmState

REPORT_FILE = "report.md"
HTML_FILE = "report.html"
TRAJECTORIES_PNG = "trajectories.png"
METRICS_PNG = "metrics.png"

ALIVE_COLOUR = "#2f6fd6"
CRASHED_COLOUR = "#d62f2f"
GATHER_COLOUR = "#f2b600"
MAX_SAMPLES = 1000
"""About this many points per time series at most (long runs are sampled evenly in time): about one
per pixel column of the metrics figure; each sample costs the diameter, O(n^2)."""
DENSITY_BINS = 120
"""Cells per side of a view's grid when the paths are drawn as a density."""
SPREAD_PERCENTILES = (10.0, 50.0, 90.0)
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
    spread: list[tuple[float, float, float, float]] = field(default_factory=list)
    """Per sample: the live robots' distances to :attr:`spread_to` at :data:`SPREAD_PERCENTILES` and the largest."""
    spread_to: str = "their centroid"
    crash_t_s: list[float] = field(default_factory=list)
    gathered_t_s: float | None = None


def max_path_points(n_robots: int) -> int:
    """The most points kept of one robot's path: 200,000 points over the swarm, at least 20 each."""
    return max(20, MAX_PATH_TOTAL // max(n_robots, 1))


def _thin(path: list[Array]) -> None:
    """Drop every other interior point (the start and the latest kept): the path keeps its shape."""
    path[1:-1] = path[2:-1:2]


def replay(events: Iterable[Event], *, span_s: float | None = None, towards: Any = None) -> Replay:
    """Every robot's successive positions (start, each move's end, its crash) and the figures over time.

    One pass, streaming, in memory bounded by the number of robots: each path keeps at most
    :func:`max_path_points` points (thinned evenly as it grows), and the time series at most
    about :data:`MAX_SAMPLES` samples, one per ``span_s / MAX_SAMPLES`` seconds of the log
    (``span_s``: the run's length, e.g. the summary's ``run_t_s``; None: every change). The spread
    is measured to the point ``towards`` (world frame; e.g. the summary's gathering point) when
    given, else to the live robots' centroid at each sample.
    """
    goal = None if towards is None else np.asarray(towards, dtype=np.float64).reshape(3)
    state: SwarmState | None = None
    paths: list[list[Array]] = []
    out = Replay(paths=paths, alive=np.zeros(0, dtype=bool), gathering_point=None)
    if towards is not None:
        out.spread_to = "the gathering point"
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
        out.spread.append(spread_of(state.positions[state.alive], towards=goal))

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


def spread_of(live_positions: Array, *, towards: Array | None = None) -> tuple[float, float, float, float]:
    """The distances of ``live_positions`` to ``towards`` (default: their centroid) at
    :data:`SPREAD_PERCENTILES` and the largest (NaN for no robot): how far the swarm still is
    from one point, robot by robot, not only its two extremes."""
    if len(live_positions) == 0:
        return (math.nan,) * 4
    centre = live_positions.mean(axis=0) if towards is None else towards
    d = np.linalg.norm(live_positions - centre, axis=1)
    lo, mid, hi = (float(v) for v in np.percentile(d, SPREAD_PERCENTILES))
    return lo, mid, hi, float(d.max())


def uses_density(n_robots: int) -> bool:
    """Whether the report draws the paths' density (more than :data:`MAX_DRAWN_PATHS` robots), not one line each."""
    return n_robots > MAX_DRAWN_PATHS


def path_density(
    paths: Sequence[Sequence[Array]], dims: tuple[int, int], *, bounds: tuple[tuple[float, float], tuple[float, float]]
) -> np.ndarray:
    """Path length (as seen in the plane of ``dims``) in each cell of a :data:`DENSITY_BINS` square grid
    over ``bounds`` (``((lo, hi), (lo, hi))`` of the two axes); rows index the first axis.

    Each path's segments are sampled at least twice per cell, each sample weighing its share of the
    segment's length, one path at a time (memory: one path's samples and the grid)."""
    (la, ha), (lb, hb) = bounds
    step = min(ha - la, hb - lb) / (2 * DENSITY_BINS)
    grid = np.zeros((DENSITY_BINS, DENSITY_BINS))
    for path in paths:
        pts = np.asarray(path, dtype=np.float64)[:, list(dims)]
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        keep = length > 0.0
        if not keep.any():
            continue
        seg, length, starts = seg[keep], length[keep], pts[:-1][keep]
        counts = np.clip(np.ceil(length / step).astype(np.int64), 1, 4 * DENSITY_BINS)
        owner = np.repeat(np.arange(len(length)), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        frac = (np.arange(int(counts.sum())) - first + 0.5) / counts[owner]
        samples = starts[owner] + frac[:, None] * seg[owner]
        h, _, _ = np.histogram2d(samples[:, 0], samples[:, 1], bins=DENSITY_BINS, range=bounds,
                                 weights=(length / counts)[owner])  # fmt: skip
        grid += h
    return grid


def _label_ids(ax: Any, r: Replay, dims: tuple[int, ...]) -> None:
    """Each robot's id beside its start (a small swarm: the reader can follow robot k)."""
    for k, path in enumerate(r.paths):
        colour = ALIVE_COLOUR if r.alive[k] else CRASHED_COLOUR
        start = [float(path[0][d]) for d in dims]
        if len(dims) == 3:
            ax.text(*start, f" {k}", color=colour, fontsize=7)
        else:
            ax.annotate(str(k), start, xytext=(4, 3), textcoords="offset points", color=colour, fontsize=7)


def _draw_star(ax: Any, r: Replay, dims: tuple[int, ...]) -> None:
    if r.gathering_point is not None:
        # Hollow, under the end markers: the robots that ended there stay visible inside it.
        g = r.gathering_point
        ax.scatter(*[g[d : d + 1] for d in dims], facecolors="none", edgecolors=GATHER_COLOUR, s=420, marker="*",
                   linewidths=2.0, zorder=5)  # fmt: skip


def _draw_paths(ax: Any, r: Replay, dims: tuple[int, ...]) -> None:
    for k, path in enumerate(r.paths):
        pts = np.array(path)
        colour = ALIVE_COLOUR if r.alive[k] else CRASHED_COLOUR
        coords = [pts[:, d] for d in dims]
        ax.plot(*coords, color=colour, linewidth=1.0, alpha=0.7)
        ax.scatter(*[c[:1] for c in coords], facecolors="none", edgecolors=colour, s=28, linewidths=1.0)
        marker = "o" if r.alive[k] else "X"
        ax.scatter(*[c[-1:] for c in coords], color=colour, s=30 if r.alive[k] else 60, marker=marker, zorder=6)
    if len(r.paths) <= MAX_SHOWN_IDS:
        _label_ids(ax, r, dims)
    _draw_star(ax, r, dims)


def _draw_ends(ax: Any, r: Replay, dims: tuple[int, ...]) -> None:
    """A large swarm's starts (small grey dots), ends (blue dots, red crosses for crashed robots), gathering point."""
    starts = np.array([p[0] for p in r.paths])
    ends = np.array([p[-1] for p in r.paths])
    ax.scatter(*[starts[:, d] for d in dims], color="#777777", s=4, alpha=0.6, linewidths=0)
    alive = r.alive
    ax.scatter(*[ends[alive][:, d] for d in dims], color=ALIVE_COLOUR, s=6, zorder=6)
    if not alive.all():
        ax.scatter(*[ends[~alive][:, d] for d in dims], color=CRASHED_COLOUR, s=30, marker="X", zorder=7)
    _draw_star(ax, r, dims)


def _square_bounds(r: Replay) -> np.ndarray:
    """Lower and upper corners ``(2, 3)`` of a cube around every path point (a margin of 5%)."""
    lo = np.min([np.min(np.asarray(p), axis=0) for p in r.paths], axis=0)
    hi = np.max([np.max(np.asarray(p), axis=0) for p in r.paths], axis=0)
    half = max(float((hi - lo).max()) / 2.0 * 1.05, 1e-9)
    centre = (lo + hi) / 2.0
    return np.array([centre - half, centre + half])


@dataclass(frozen=True)
class PathsPicture:
    """How ``trajectories.png`` showed the swarm: its paths' ``density`` or one line per robot, and
    how many robots' ids it wrote beside their starts."""

    density: bool
    ids_shown: int


def paths_caption(n_robots: int) -> str:
    """What ``trajectories.png`` shows for a swarm of ``n_robots`` (the caption in report.md and report.html)."""
    if uses_density(n_robots):
        return (
            f"More than {MAX_DRAWN_PATHS} robots: one line per robot would hide every path, so the views from "
            "above, the side and the front show the paths' density (path length per cell, log scale, darker "
            "where more robots travelled); grey dots are the starts, blue dots the ends, red crosses the "
            "crashed robots; the gold star is the gathering point."
        )
    ids = f" with the robot's id (at most {MAX_SHOWN_IDS} robots)" if n_robots <= MAX_SHOWN_IDS else ""
    return (
        "Blue: robots alive at the end; red: crashed robots (a cross where each stopped). "
        f"Hollow circles are the starts{ids}; the gold star is the gathering point."
    )


def metrics_caption(spread_to: str) -> str:
    """What ``metrics.png`` shows (the caption in report.md and report.html)."""
    return (
        f"The diameter of the configuration; the live robots' distance to {spread_to} (median, p10-p90 band "
        "and largest: it falls as each robot arrives, where the diameter waits for the last one); how many "
        "distinct positions share the top plane (a log scale when it spans orders of magnitude); the top "
        "height (which never decreases); the cycles done. A figure that never changed says so in a thin "
        "panel. Dashed red lines are crashes, the gold line the gathering, dotted lines the epochs' ends."
    )


def draw_trajectories(r: Replay, path: Path, *, title: str) -> PathsPicture:
    """Draw ``trajectories.png`` (see the module docstring): the density of the paths above
    :data:`~observer.legibility.MAX_DRAWN_PATHS` robots, else each path, with ids up to
    :data:`~observer.legibility.MAX_SHOWN_IDS` robots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D

    dense = uses_density(len(r.paths))
    fig = plt.figure(figsize=(19, 5.6), dpi=110)
    ax3 = fig.add_subplot(1, 4, 1, projection="3d")
    (_draw_ends if dense else _draw_paths)(ax3, r, (0, 1, 2))
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z (up)")
    ax3.set_title("3D: starts and ends" if dense else "3D paths")
    grids: list[tuple[Any, np.ndarray, tuple[float, float, float, float]]] = []
    if dense:
        box = _square_bounds(r)
    views = [
        ((0, 1), "seen from above (x-y)", ("x", "y")),
        ((0, 2), "seen from the side (x-z)", ("x", "z (up)")),
        ((1, 2), "seen from the front (y-z)", ("y", "z (up)")),
    ]
    for i, (dims, name, labels) in enumerate(views, start=2):
        ax = fig.add_subplot(1, 4, i)
        if dense:
            a, b = dims
            bounds = ((float(box[0, a]), float(box[1, a])), (float(box[0, b]), float(box[1, b])))
            grids.append((ax, path_density(r.paths, (a, b), bounds=bounds), (*bounds[0], *bounds[1])))
            _draw_ends(ax, r, dims)
            name = name.replace("seen", "paths' density")
        else:
            _draw_paths(ax, r, dims)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    if grids:
        # One colour scale for the three views (the same path length is the same colour everywhere).
        top = max(float(g.max()) for _, g, _ in grids)
        norm = LogNorm(vmin=max(top * 1e-4, 1e-12), vmax=max(top, 1e-12), clip=True)
        for ax, grid, extent in grids:
            image = ax.imshow(np.ma.masked_less_equal(grid.T, 0.0), origin="lower", extent=extent, cmap="Blues",
                              norm=norm, interpolation="nearest", zorder=1)  # fmt: skip
        fig.colorbar(image, cax=fig.add_axes((0.945, 0.2, 0.008, 0.6)), label="path length per cell (log)")
        handles = [
            Line2D([], [], marker="s", color="#6a9fd8", linestyle="", label="paths' density"),
            Line2D([], [], marker="o", color="#888888", markersize=3, linestyle="", label="start"),
            Line2D([], [], marker="o", color=ALIVE_COLOUR, markersize=4, linestyle="", label="end (alive)"),
        ]
    else:
        handles = [
            Line2D([], [], color=ALIVE_COLOUR, label="alive robot's path"),
            Line2D([], [], marker="o", color="grey", markerfacecolor="none", linestyle="", label="start"),
            Line2D([], [], marker="o", color="grey", linestyle="", label="end (alive)"),
        ]
        if not r.alive.all():
            handles[1:1] = [Line2D([], [], color=CRASHED_COLOUR, label="crashed robot's path")]
    if not r.alive.all():
        handles.append(Line2D([], [], marker="X", color=CRASHED_COLOUR, linestyle="", label="crashed here"))
    if r.gathering_point is not None:
        handles.append(
            Line2D([], [], marker="*", color=GATHER_COLOUR, markerfacecolor="none", markersize=16, linestyle="")
        )
        handles[-1].set_label("gathering point")
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.suptitle(title)
    if not grids:  # a colorbar's axes do not take part in tight_layout
        fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    else:
        fig.subplots_adjust(left=0.02, right=0.93, bottom=0.17, top=0.82, wspace=0.35)
    fig.savefig(path)
    plt.close(fig)
    return PathsPicture(density=dense, ids_shown=0 if dense or len(r.paths) > MAX_SHOWN_IDS else len(r.paths))


def is_constant(values: Sequence[float]) -> bool:
    """Whether a figure never changed over the run (its panel is then a thin one that says so)."""
    return len(values) > 0 and float(np.nanmax(values)) == float(np.nanmin(values))


def wants_log_scale(values: Sequence[float]) -> bool:
    """Whether a positive count spans enough orders of magnitude (20x or more) that a linear axis
    would flatten its smaller values (e.g. 1,000 positions on the top plane coming down to a few)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return len(v) > 0 and float(v.min()) >= 1.0 and float(v.max()) >= 20.0 * float(v.min())


def draw_metrics(
    r: Replay, path: Path, *, title: str, simulated: bool = False, epochs: Sequence[tuple[float, float]] = ()
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(r.t_s)
    spread = np.array(r.spread, dtype=np.float64).reshape(-1, 4)
    series: list[Sequence[float]] = [r.diameter, spread[:, 3].tolist(), r.top_plane, r.top_height, r.cycles_done]
    flat = [is_constant(v) for v in series]
    ratios = [0.45 if f else 1.0 for f in flat]
    fig, axes = plt.subplots(5, 1, figsize=(9, 3.0 + 1.9 * sum(ratios)), dpi=110, sharex=True,
                             gridspec_kw={"height_ratios": ratios})  # fmt: skip
    axes[0].plot(t, r.diameter, color="black", label="all robots", drawstyle="steps-post")
    if r.crash_t_s:
        axes[0].plot(t, r.diameter_live, color=ALIVE_COLOUR, label="live robots", drawstyle="steps-post")
    axes[0].set_ylabel("diameter")
    axes[0].set_ylim(bottom=0)
    # The spread robot by robot: the diameter stays up until the last robots arrive, these fall as each does.
    axes[1].fill_between(t, spread[:, 0], spread[:, 2], step="post", color=ALIVE_COLOUR, alpha=0.25, linewidth=0,
                         label=f"p10-p90 of the live robots' distance to {r.spread_to}")  # fmt: skip
    axes[1].plot(t, spread[:, 1], color=ALIVE_COLOUR, drawstyle="steps-post", label="median distance")
    axes[1].plot(t, spread[:, 3], color=ALIVE_COLOUR, linestyle="--", linewidth=1, drawstyle="steps-post",
                 label="largest distance")  # fmt: skip
    axes[1].set_ylabel("distance to\n" + r.spread_to.removeprefix("their "))
    axes[1].set_ylim(bottom=0)
    axes[2].plot(t, r.top_plane, color="#7a3fb8", drawstyle="steps-post")
    axes[2].set_ylabel("positions on\nthe top plane")
    if wants_log_scale(r.top_plane):
        axes[2].set_yscale("log")
    else:
        axes[2].yaxis.get_major_locator().set_params(integer=True)
        axes[2].set_ylim(bottom=0)
    axes[3].plot(t, r.top_height, color="#1f8a5b", drawstyle="steps-post")
    axes[3].set_ylabel("top height (z)")
    axes[4].plot(t, r.cycles_done, color="#555555", drawstyle="steps-post")
    axes[4].set_ylabel("cycles done\n(all robots)")
    axes[4].set_ylim(bottom=0)
    for ax, values, constant in zip(axes, series, flat, strict=True):
        if constant:  # said in words: a flat line over a whole panel reads as "nothing was measured"
            ax.text(0.5, 0.5, f"unchanged over the whole run: {float(values[0]):.4g}", transform=ax.transAxes,
                    ha="center", va="center", fontsize=9, bbox={"facecolor": "white", "edgecolor": "none"})  # fmt: skip
    for k, (_, end) in enumerate(epochs):  # the epochs' ends (the first starts at 0)
        axes[4].axvline(end, color="#7a3fb8", linestyle=":", linewidth=1, label="epoch end" if k == 0 else None)
    axes[4].set_xlabel(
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
    spread_parts = axes[1].get_legend_handles_labels()
    more = axes[4].get_legend_handles_labels()
    handles, labels = handles + spread_parts[0][:3] + more[0][:1], labels + spread_parts[1][:3] + more[1][:1]
    height_in = fig.get_size_inches()[1]
    top_in = 0.2 * (title.count("\n") + 1) + 0.25  # the title's lines
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1.0 - top_in / height_in),
               ncol=min(4, max(1, len(labels))), frameon=False, fontsize=8)  # fmt: skip
    fig.suptitle(title)
    fig.tight_layout()
    fig.subplots_adjust(top=1.0 - (top_in + 0.2 + 0.17 * math.ceil(len(labels) / 4)) / height_in)  # under the legend
    fig.savefig(path)
    plt.close(fig)


def _fmt_point(p: Any, *, scale: float) -> str:
    return "—" if p is None else point_text(p, scale=scale, digits=4)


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
        (
            "gathering point",
            _fmt_point(summary.get("gathering_point"), scale=float(summary.get("initial_diameter") or 1.0)),
        ),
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
    paths_picture: PathsPicture | None = None
    """How ``trajectories`` shows the swarm (set once it is drawn)."""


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
    point = summary.get("gathering_point") if summary.get("gathered") else None
    towards = point if isinstance(point, list) and len(point) == 3 else None
    span_s = float(span) if isinstance(span, int | float) else None
    r = replay(read_events(path, progress=progress), span_s=span_s, towards=towards)
    verdict = "gathered" if summary.get("gathered") else "did not gather"
    config = _run_config(run_dir, path)
    params = run_parameters(config)
    title = f"run {summary.get('run_id')}: {summary.get('n_robots')} robots, {verdict}"
    files = ReportFiles(run_dir / REPORT_FILE, run_dir / TRAJECTORIES_PNG, run_dir / METRICS_PNG, run_dir / HTML_FILE)
    simulated = (config is not None and config.engine == "sim") or summary.get("engine") == "sim"
    picture = draw_trajectories(r, files.trajectories, title="\n".join([title, *textwrap.wrap(params, 190)]))
    intervals = [(float(a), float(b)) for a, b in summary.get("epoch_intervals_s") or []]
    draw_metrics(r, files.metrics, title="\n".join([title, *textwrap.wrap(params, 95)]), simulated=simulated,
                 epochs=intervals)  # fmt: skip
    lines = [f"# {title}", "", f"*{params}*", "", "| | |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in summary_rows(summary)]
    lines += [
        "",
        "## Paths",
        "",
        paths_caption(len(r.paths)),
        "",
        f"![trajectories]({TRAJECTORIES_PNG})",
        "",
        "## Over time",
        "",
        metrics_caption(r.spread_to),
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
    captions = (paths_caption(len(r.paths)), metrics_caption(r.spread_to))
    write_html(files, title=title, params=params, rows=summary_rows(summary), violations=violations, captions=captions)
    return replace(files, paths_picture=picture)


def write_html(
    files: ReportFiles,
    *,
    title: str,
    params: str,
    rows: list[tuple[str, str]],
    violations: list[Any],
    captions: tuple[str, str],
) -> None:
    """``report.html``: the report in one self-contained file (the pictures embedded), to send or open anywhere;
    ``captions``: the paths' and the figures' (:func:`paths_caption`, :func:`metrics_caption`)."""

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
<h2>Paths</h2><p>{html.escape(captions[0])}</p>{picture(files.trajectories, "paths")}
<h2>Over time</h2><p>{html.escape(captions[1])}</p>
{picture(files.metrics, "figures over time")}
{"<h2>Invariant violations</h2><ul>" + broken + "</ul>" if violations else ""}
</body></html>
"""
    files.html.write_text(page, encoding="utf-8")
