"""The one Rerun logging module, shared by the live observer and ``gather3d record``.

:class:`SwarmRecorder` turns events (and decision geometry) into Rerun data on
two timelines: ``time`` (the event's ``t_s``, seconds since the run started)
and ``seq`` (the event's ``seq`` in the event log); the figures under ``metrics/``
are on ``time`` alone, so their plots are against seconds whatever the active timeline. Entities, all in the world
frame with Z up:

    world/robots             every robot, one batched Points3D (alive, moving, crashed); instance k is
                             robot k, labelled "robot k" (written beside it up to MAX_SHOWN_IDS robots,
                             one label per point where several share it; on hover only beyond)
    world/trails             one segment per finished or cut-short move; the blueprint accumulates them
    world/gathering_point    where the swarm gathered
    world/decision/top_plane the latest decision's top plane
    world/decision/plane_label the top plane's label, at a corner of its square (not on the swarm)
    world/decision/points    its robot, top positions, V, T, tied candidates and target (labelled)
    world/decision/lines     its circle S (co-circle or minimum enclosing, by colour and label),
                             the 45-degree cone, the equilateral triangle, the move
    metrics/...              diameter, distinct positions, positions on the top plane,
                             top height, cycles done, live robots
    events                   a text log of starts, crashes, rejections, gatherings and ends
    event_list               the same events up to now, newest first, as one text document: a
                             text log view lists every row whatever the time cursor, future ones too
    parameters               what was run (static Markdown: :func:`observer.run_config.parameters_markdown`)

The rows logged many times a run (the robots' frames, trails, decisions, figures) are held
in a :class:`~observer.columns.ColumnBuffer` and sent as columns, so that a long run's
recording is written in few chunks and in bounded memory; call :meth:`SwarmRecorder.flush`
before flushing or closing the stream. The rest (starts, gatherings, texts) is logged at once.

Every call must come from one thread: Rerun's time is per thread.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gather3d.config import RunConfig
from gather3d.events import Event
from gather3d.geometry import Array
from observer.columns import ColumnBuffer
from observer.decisions import DecisionGeometry, circle_polyline, cone_lines, triangle_polyline
from observer.legibility import MAX_SHOWN_IDS, id_labels, point_text
from observer.run_config import parameters_markdown
from observer.state import Change, SwarmState

APP_ID = "gather3d"
METRICS_PERIOD_S = 0.05
"""The configuration's figures are computed at most this often (seconds of run time)."""
TIMELINES = ("time", "seq")
MAX_TEXT_CHARS = 300
"""A line of the ``events`` text log is cut to this many characters."""
MAX_LISTED_EVENTS = 40
"""The ``event_list`` document lists this many of the latest events (and counts the earlier ones)."""

IDLE, MOVING, CRASHED = 0, 1, 2
ROBOT_CLASSES = [
    (IDLE, "alive", (60, 130, 230)),
    (MOVING, "moving", (40, 200, 120)),
    (CRASHED, "crashed", (220, 40, 40)),
]
TRAIL_COLOURS = {True: (150, 150, 150), False: (200, 110, 110)}
CIRCLE_COLOURS = {"co_circle": (0, 200, 200), "min_enclosing": (200, 0, 200)}
CIRCLE_NAMES = {"co_circle": "S: circle of co-circularity", "min_enclosing": "S: minimum enclosing circle"}

METRICS = {
    "metrics/diameter/all": "diameter (all robots)",
    "metrics/diameter/live": "diameter (live robots)",
    "metrics/distinct_positions": "distinct positions",
    "metrics/top_plane_positions": "positions on the top plane",
    "metrics/top_height": "top height",
    "metrics/cycles_done": "cycles done",
    "metrics/live_robots": "live robots",
}

PART_COLOURS = {
    "robot": (255, 255, 255),
    "top": (250, 220, 120),
    "cone": (0, 160, 160),
    "V": (0, 255, 255),
    "T": (255, 140, 0),
    "tied": (255, 0, 255),
    "target": (255, 255, 0),
}


def eye_for(initial_positions: np.ndarray) -> rrb.EyeControls3D:
    """An orbit camera framing the run: the initial swarm and the room above it where
    the robots climb (a cone's vertex is at most a horizontal radius above the top)."""
    pts = np.asarray(initial_positions, dtype=np.float64).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float((hi - lo).max()), 1e-6)
    hi = hi + np.array([0.0, 0.0, 0.5 * float((hi - lo)[:2].max())])
    target = (lo + hi) / 2.0
    direction = np.array([1.0, -1.3, 0.8])
    position = target + 1.5 * max(span, float((hi - lo).max())) * direction / np.linalg.norm(direction)
    return rrb.EyeControls3D(position=position.tolist(), look_target=target.tolist(), eye_up=[0.0, 0.0, 1.0])


ID_VIEW = "swarm, every robot's id"
"""The 3D view's second tab: the same swarm with every robot labelled (ids on demand at any n)."""


def blueprint(initial_positions: np.ndarray | None = None) -> rrb.Blueprint:
    """The default layout: the 3D view (Z up, trails accumulated, framed on the swarm
    when ``initial_positions`` are given; a second tab labels every robot) beside the plots."""
    trail_ranges = rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
            for t in TIMELINES
        ]
    )
    eye = None if initial_positions is None else eye_for(initial_positions)
    plots = [
        rrb.TimeSeriesView(origin="/metrics/diameter", name="configuration diameter"),
        rrb.TimeSeriesView(origin="/metrics/distinct_positions", name="distinct positions"),
        rrb.TimeSeriesView(origin="/metrics/top_plane_positions", name="positions on the top plane"),
        rrb.TimeSeriesView(origin="/metrics/top_height", name="top height"),
        rrb.TimeSeriesView(origin="/metrics/cycles_done", name="cycles done"),
        rrb.TimeSeriesView(origin="/metrics/live_robots", name="live robots"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Tabs(
                    rrb.Spatial3DView(
                        origin="/world",
                        name="swarm",
                        overrides={"/world/trails": trail_ranges},
                        eye_controls=eye,
                    ),
                    # Robot ids on demand: every robot's label shown, whatever the swarm's size (above
                    # MAX_SHOWN_IDS the main view leaves them to hover, where they would pile up).
                    rrb.Spatial3DView(
                        origin="/world",
                        name=ID_VIEW,
                        overrides={
                            "/world/trails": trail_ranges,
                            "/world/robots": rr.Points3D.from_fields(show_labels=True),
                        },
                        eye_controls=eye,
                    ),
                ),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin="/event_list", name="events up to the cursor"),
                    rrb.Tabs(
                        rrb.TextDocumentView(origin="/parameters", name="parameters"),
                        rrb.TextLogView(origin="/events", name="event log (the whole run)"),
                    ),
                    column_shares=[3, 2],
                ),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        # Seconds since the start; the streams' tree folded away (the views need the room).
        rrb.TimePanel(timeline="time", state="collapsed"),
        # The 3D view and the plots get the room; the panels are a click away.
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def open_recording(path: Path, *, run_id: str, initial_positions: np.ndarray | None = None) -> rr.RecordingStream:
    """A recording stream saving to ``path`` (with the default blueprint)."""
    rec = rr.RecordingStream(APP_ID, recording_id=run_id)
    rec.save(path, default_blueprint=blueprint(initial_positions))
    return rec


class SwarmRecorder:
    """Logs one run into ``rec`` as its events are replayed (see module docstring).

    ``state`` is replayed here: pass every event to :meth:`log_event` in
    ``seq`` order (gaps allowed) and each decision to :meth:`log_decision`.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        initial_positions: np.ndarray,
        robot_radius: float,
        config: RunConfig | None = None,
        max_buffer_age_s: float | None = None,
    ) -> None:
        """``config``: the run's, written into the recording as its ``parameters`` document when given;
        ``max_buffer_age_s``: rows are held at most about this long (seconds of wall time) before they are
        sent (for a viewer watching live; ``None``: sent by size alone, see :mod:`observer.columns`)."""
        self.rec = rec
        self.columns = ColumnBuffer(rec, max_age_s=max_buffer_age_s)
        self.state = SwarmState.initial(initial_positions)
        self.robot_radius = robot_radius
        self.frames = 0
        self.decisions = 0
        n = self.state.n_robots
        self._labels = [f"robot {k}" for k in range(n)]
        self._shows_ids = n <= MAX_SHOWN_IDS
        self._scale = float(np.ptp(self.state.positions, axis=0).max()) or 1.0  # what rounding noise is relative to
        self._decision_points: list[Array] = []  # where the shown decision writes its labels
        self._listed: deque[str] = deque(maxlen=MAX_LISTED_EVENTS)  # the event_list's lines, oldest first
        self._listed_total = 0
        self._last_metrics: dict[str, float] = {}
        self._figures_stale = False
        self._figures_t_s = -math.inf
        self._seq = 0
        self._t_s = 0.0
        self._log_static()
        if config is not None:
            rec.log("parameters", rr.TextDocument(parameters_markdown(config), media_type=rr.MediaType.MARKDOWN),
                    static=True)  # fmt: skip

    def _log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/robots",
            rr.AnnotationContext([rr.AnnotationInfo(id=i, label=name, color=c) for i, name, c in ROBOT_CLASSES]),
            static=True,
        )
        for path, name in METRICS.items():
            rec.log(path, rr.SeriesLines(names=name, widths=2.0, interpolation_mode="StepAfter"), static=True)

    def flush(self) -> None:
        """Send every buffered row to the stream (before ``rec.flush()`` or closing it)."""
        self.columns.send_all()

    def send_due(self) -> None:
        """Send the buffered rows if the oldest is older than ``max_buffer_age_s`` (for an idle live run)."""
        self.columns.send_due()

    def _set_time(self, *, seq: int, t_s: float) -> None:
        self._seq = seq
        self._t_s = t_s
        self.rec.set_time("seq", sequence=seq)
        self.rec.set_time("time", duration=t_s)

    def log_event(self, event: Event) -> Change:
        """Replay ``event`` and log what it changed; returns the change."""
        change = self.state.apply(event)
        seq, t_s = int(event.get("seq", 0)), float(event.get("t_s", 0.0))
        self._set_time(seq=seq, t_s=t_s)
        if change.positions:
            self._log_robots()
        if change.segment is not None:
            robot_id, start, end = change.segment
            colour = TRAIL_COLOURS[bool(self.state.alive[robot_id])]
            self.columns.add(
                "world/trails",
                rr.LineStrips3D,
                seq=seq,
                t_s=t_s,
                strips=[np.vstack([start, end]).astype(np.float32)],
                colors=np.array([colour], dtype=np.uint8),
                radii=np.array([self.robot_radius * 0.2], dtype=np.float32),
            )
        kind = event.get("kind")
        self._log_metrics(change, t_s=t_s, now=kind in ("run_start", "crash", "gathered", "run_end"))
        if kind == "gathered" and self.state.gathering_point is not None:
            point = self.state.gathering_point
            there = int(np.all(self.state.positions == point, axis=1).sum())
            self.rec.log(
                "world/gathering_point",
                rr.Points3D(
                    [point],
                    radii=[self.robot_radius * 2.5],
                    colors=[(255, 190, 0)],
                    labels=[f"gathering point ({there} robots)"],
                ),
            )
            # The last decision's parts (robot, top plane, target) sit on the gathering point too:
            # cleared, so that one label is left there, not several written over each other (after
            # the decisions still buffered: a clear hides what was logged before it at its time).
            self.columns.send("world/decision", with_children=True)
            self.rec.log("world/decision", rr.Clear(recursive=True))
            self._decision_points = []
            if self._shows_ids:
                self._log_id_labels()
        if kind in ("run_start", "crash", "rejected", "rejoin", "gathered", "run_end"):
            text = _describe(event, scale=self._scale)
            if len(text) > MAX_TEXT_CHARS:  # a rejection's reason quotes what was refused
                text = f"{text[: MAX_TEXT_CHARS - 3]}..."
            level = "WARN" if kind in ("crash", "rejected", "rejoin") else "INFO"
            self.rec.log("events", rr.TextLog(text, level=level))
            self._list_event(f"{t_s:.3f} s: {text}")
        return change

    def _list_event(self, line: str) -> None:
        """Log the ``event_list`` document again with ``line`` added: found by latest-at, it holds
        exactly the events up to the time cursor (newest first, the latest :data:`MAX_LISTED_EVENTS`)."""
        self._listed.append(line)
        self._listed_total += 1
        shown = list(reversed(self._listed))
        earlier = self._listed_total - len(shown)
        # Markdown: a reason quoting "*" or "_" must not turn the rest of the list into emphasis.
        text = "\n".join("- " + item.replace("\\", "\\\\").replace("*", "\\*").replace("_", "\\_") for item in shown)
        if earlier:
            text += f"\n\n*and {earlier} earlier event(s): the event log tab lists them all*"
        self.rec.log("event_list", rr.TextDocument(text + "\n", media_type=rr.MediaType.MARKDOWN))

    def _id_labels(self) -> list[str]:
        """The robots' labels now: one per point, none where the gathering point or the shown
        decision already writes one (its robot, its target)."""
        taken = list(self._decision_points)
        if self.state.gathering_point is not None:
            taken.append(self.state.gathering_point)
        return id_labels(self.state.positions, taken=taken, near=self.robot_radius)

    def _log_id_labels(self) -> None:
        self.columns.add("world/robots", rr.Points3D, seq=self._seq, t_s=self._t_s, labels=self._id_labels())

    def _log_robots(self) -> None:
        s = self.state
        classes = np.where(~s.alive, CRASHED, np.where(s.moving, MOVING, IDLE)).astype(np.uint16)
        if self.frames == 0:
            # Radii never change, nor (in a large swarm) the labels: logged once, found by latest-at afterwards.
            self.columns.send("world/robots")
            points = rr.Points3D(
                s.positions,
                class_ids=classes,
                labels=self._id_labels() if self._shows_ids else self._labels,
                show_labels=self._shows_ids,  # ids on screen while they stay readable, on hover beyond
                radii=self.robot_radius,
            )
            self.rec.log("world/robots", points)
        else:
            positions = s.positions.astype(np.float32)  # a copy: the state moves on before the rows are sent
            # Robots meet: in a small swarm their labels are rewritten so that one point carries one label.
            labels = {"labels": self._id_labels()} if self._shows_ids else {}
            self.columns.add(
                "world/robots", rr.Points3D, seq=self._seq, t_s=self._t_s, positions=positions, class_ids=classes,
                **labels,
            )  # fmt: skip
        self.frames += 1

    def _log_metrics(self, change: Change, *, t_s: float, now: bool) -> None:
        """Log the figures that changed (plots draw steps between points).

        The configuration's figures (O(n^2) for the diameter) are computed at most
        once per ``METRICS_PERIOD_S`` of run time, and at once at the start, a
        crash, the gathering and the end; at the end every figure is logged again
        so that every line reaches it. This depends on the events only, so the
        live recording and a rebuilt one agree.
        """
        values: dict[str, float] = {}
        self._figures_stale |= change.moved
        if self._figures_stale and (now or t_s - self._figures_t_s >= METRICS_PERIOD_S):
            self._figures_stale = False
            self._figures_t_s = t_s
            m = self.state.metrics()
            values |= {
                "metrics/diameter/all": m.diameter,
                "metrics/diameter/live": m.diameter_live,
                "metrics/distinct_positions": m.distinct_positions,
                "metrics/top_plane_positions": m.top_plane_positions,
                "metrics/top_height": m.top_height,
            }
        if change.counts:
            cycles, live = self.state.counts()
            values |= {"metrics/cycles_done": cycles, "metrics/live_robots": live}
        if not values and not (now and self.state.ended is not None):
            return
        # The figures are plotted against seconds only (seq=None): on the ``seq`` timeline too, a plot
        # shown while ``seq`` is the active timeline ran against event numbers.
        for path, value in values.items():
            if self._last_metrics.get(path) != value:
                self._last_metrics[path] = value
                self.columns.add(path, rr.Scalars, seq=None, t_s=t_s, scalars=np.array([float(value)]))
        if now and self.state.ended is not None:
            for path, value in self._last_metrics.items():
                self.columns.add(path, rr.Scalars, seq=None, t_s=t_s, scalars=np.array([float(value)]))

    def log_decision(self, geometry: DecisionGeometry, *, seq: int, t_s: float) -> None:
        """Log one decision's geometry at the time of its ``decision`` event.

        Four entities, each logged whole every time (so a part that this decision
        lacks disappears, even when decisions arrive out of time order):
        ``top_plane`` (a square at the top height), ``plane_label`` (its height, at
        a corner of the square), ``points`` (the robot, the top
        positions, V, T, the tied candidates and the target, each labelled) and
        ``lines`` (the circle S, the cone's generators, the triangle, the move).
        """
        self._set_time(seq=seq, t_s=t_s)
        g, r = geometry, self.robot_radius
        base = "world/decision"
        add = self.columns.add
        cx, cy, half = self._plane_extent()
        add(
            f"{base}/top_plane",
            rr.Boxes3D,
            seq=seq,
            t_s=t_s,
            centers=np.array([[cx, cy, g.top_height]], dtype=np.float32),
            half_sizes=np.array([[half, half, 0.0]], dtype=np.float32),
            colors=np.array([(250, 220, 120, 60)], dtype=np.uint8),
            fill_mode=["TransparentFillMajorWireframe"],
        )
        # The plane's label at a corner of the square (at its centre it was written over the top robots);
        # an entity of its own, like the square it names (both follow the swarm the observer sees).
        add(
            f"{base}/plane_label",
            rr.Points3D,
            seq=seq,
            t_s=t_s,
            positions=np.array([[cx - half, cy - half, g.top_height]], dtype=np.float32),
            colors=np.array([PART_COLOURS["top"]], dtype=np.uint8),
            radii=np.array([r * 0.5], dtype=np.float32),
            labels=[f"top plane z = {g.top_height:.4g}"],
        )
        points: list[np.ndarray] = [g.pos[None, :], g.top_positions]
        colours = [PART_COLOURS["robot"]] + [PART_COLOURS["top"]] * len(g.top_positions)
        radii = [r * 1.6] + [r * 1.2] * len(g.top_positions)
        # Only the robot, V, T, the tied and the target are named: the top positions
        # are told by their colour (names on every one of them hide the view).
        labels = [f"robot {g.robot_id}: {g.case}"] + [""] * len(g.top_positions)
        strips: list[np.ndarray] = []
        strip_colours: list[tuple[int, int, int]] = []
        strip_labels: list[str] = []
        if g.circle_centre is not None and g.circle_radius is not None and g.circle_kind is not None:
            strips.append(circle_polyline(g.circle_centre, g.circle_radius))
            strip_colours.append(CIRCLE_COLOURS.get(g.circle_kind, (200, 200, 200)))
            strip_labels.append(CIRCLE_NAMES.get(g.circle_kind, g.circle_kind))
            if g.cone_vertex is not None:
                cone = cone_lines(g.circle_centre, g.circle_radius, g.cone_vertex)
                strips += cone
                strip_colours += [PART_COLOURS["cone"]] * len(cone)
                strip_labels += ["45-degree cone"] + [""] * (len(cone) - 1)
                points.append(g.cone_vertex[None, :])
                colours.append(PART_COLOURS["V"])
                radii.append(r * 1.4)
                labels.append("V")
        if g.triangle_peak is not None and len(g.top_positions) >= 2:
            strips.append(triangle_polyline(g.top_positions, g.triangle_peak))
            strip_colours.append(PART_COLOURS["T"])
            strip_labels.append("equilateral triangle")
            points.append(g.triangle_peak[None, :])
            colours.append(PART_COLOURS["T"])
            radii.append(r * 1.4)
            labels.append("T")
        if len(g.candidates) > 1:
            points.append(g.candidates)
            colours += [PART_COLOURS["tied"]] * len(g.candidates)
            radii += [r * 1.3] * len(g.candidates)
            labels += ["tied"] * len(g.candidates)
        points.append(g.destination[None, :])
        colours.append(PART_COLOURS["target"])
        radii.append(r * 1.4)
        labels.append("target")
        if not np.array_equal(g.destination, g.pos):
            strips.append(np.vstack([g.pos, g.destination]))
            strip_colours.append(PART_COLOURS["target"])
            strip_labels.append("")  # the yellow line from the robot to "target": a label here sat on the robot's
        add(
            f"{base}/points",
            rr.Points3D,
            seq=seq,
            t_s=t_s,
            positions=np.vstack(points).astype(np.float32),
            colors=np.array(colours, dtype=np.uint8),
            radii=np.array(radii, dtype=np.float32),
            labels=labels,
        )
        add(
            f"{base}/lines",
            rr.LineStrips3D,
            seq=seq,
            t_s=t_s,
            strips=[strip.astype(np.float32) for strip in strips],
            colors=np.array(strip_colours, dtype=np.uint8).reshape(-1, 3),
            labels=strip_labels,
            radii=np.full(len(strips), r * 0.25, dtype=np.float32),
        )
        self.decisions += 1
        if self._shows_ids:
            # The robot's and the target's ids give way to the decision's own labels there.
            self._decision_points = [g.pos.copy(), g.destination.copy()]
            self._log_id_labels()

    def _plane_extent(self) -> tuple[float, float, float]:
        """Centre (x, y) and half side of a square covering the swarm seen from above."""
        pts = self.state.positions
        lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
        half = max(float((hi - lo).max()) / 2.0 * 1.15, self.robot_radius * 4)
        centre = (lo + hi) / 2.0
        return float(centre[0]), float(centre[1]), half


def robot_radius_for(positions: np.ndarray) -> float:
    """A point radius that reads well at the swarm's scale (2.5% of its initial extent)."""
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    span = float(np.ptp(pts, axis=0).max()) if len(pts) > 1 else 1.0
    return max(span, 1e-6) * 0.025


def _describe(event: Event, *, scale: float) -> str:
    kind = event.get("kind")
    if kind == "run_start":
        return f"run {event.get('run_id')} started with {len(event.get('positions') or [])} robots"
    if kind == "crash":
        where = " in mid-move" if event.get("mid_move") else ""
        at = _fmt(event.get("pos"), scale=scale)
        return f"robot {event.get('robot_id')} crashed{where} ({event.get('cause')}) at {at}"
    if kind == "rejected":
        return f"rejected a message from robot {event.get('robot_id')}: {event.get('code')}: {event.get('reason')}"
    if kind == "rejoin":
        how = "stays crashed" if event.get("crashed") else "goes on"
        return f"robot {event.get('robot_id')} is back after {float(event.get('away_s') or 0.0):.3g} s: {how}"
    if kind == "gathered":
        return f"gathered at {_fmt(event.get('point'), scale=scale)}"
    if kind == "run_end":
        return f"run ended: {event.get('reason')}"
    return str(kind)


def _fmt(p: object, *, scale: float) -> str:
    if isinstance(p, list) and len(p) == 3:
        return point_text(p, scale=scale, digits=4)
    return "?"
