"""The paper's claims as predicates on a run's real trajectory, watched in one streaming pass over its events.

:class:`ClaimMonitor` is fed every event after :class:`gather3d.replay.SnapshotReplay`
has applied it (:class:`gather3d.metrics.RunMetrics` does both), and keeps, per
claim, whether its premise occurred, how often it held and failed, and the
first failure with its configuration. Memory grows with the number of robots,
never with the log's length. Everything is in the world frame; ``t_s`` is the
log's time.

The configuration C(t) is every robot's position at t, crashed robots
included (they stay physically there). It is *sampled* at every Look (the
snapshot served, rebuilt by the replay), every move end and every crash: the
instants where a robot stops, starts deciding or is seen; a sample equal to
the previous one (nothing moved: null moves) changes no claim and is skipped. Its top plane PL1,
RPL1, the circle S and the cone vertex V are what the run's own rule computes
on C(t) (:func:`gather3d.rule.decide`, in the world frame, for a robot on the
top plane): one implementation of each, with the core's tolerance
``eps = REL_TOL x scale(C(t))`` (:mod:`gather3d.tolerance`), never below the
world's contact tolerance (the same REL_TOL of the initial scale: within it the
world snaps robots together; a swarm closing in on a point has a scale near 0),
which every "on the plane / side / cone" and "same point" test below uses.

Claims (``docs/claims.md`` says what each reading means and why):

- ``observation1``: at a sample whose top plane holds >= 3 co-circular
  positions that all lie on the surface of the 45-degree cone of a vertex V
  some robot was sent to (a ``to_cone_vertex`` decision), the cone of the
  circle through them has the vertex V.
- ``lemma1``: once a robot starts a real move to a triangle peak T decided
  from a Look whose top plane held two positions r_i, r_j, every position on
  the top plane at every later sample lies on a non-horizontal side of the
  triangle r_i T r_j (several such triangles may be watched at once).
- ``lemma2``: for every sample t0 whose top plane holds more than two
  positions, some sample t' >= t0 has every top position on the surface of
  the cone W(S(PL1(C(t0))), Z, 45 deg). An existential: it *fails* only when
  the run ended gathered (nothing moves any more) without such a t'; a run cut
  off by a time limit leaves it ``open``.
- ``collisions``: two robots *meet* when the distance between them falls to
  eps or below, at a sample or in between (motion is linear between the
  events that change it, so the closest approach of every pair with a mover is
  computed exactly); they *split* when it rises above eps again. A meeting is
  part of the final gathering when the pair is still together at the end, at
  the run's gathering point; every other meeting is a *collision*.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.events import Event
from gather3d.geometry import Array, cocircle
from gather3d.replay import SnapshotReplay
from gather3d.rule import decide

MAX_WATCHED = 64
"""At most this many Lemma 1 triangles and Lemma 2 cones are watched at once (the oldest is dropped, counted)."""

MAX_LISTED = 100
"""At most this many meetings and splits are listed in full in a summary."""

MAX_ROBOTS = 100
"""Runs of more robots are not watched: a sample costs the rule's pass over n positions, and the collision
check (moving robots) x n distances per motion event; at n = 100 a summary takes about 0.1 ms more an event."""

MAX_CONFIGURATION_ROBOTS = 1000
"""A failure's configuration is listed in full for runs of at most this many robots."""

CLAIMS = ("observation1", "lemma1", "lemma2", "collisions")


@dataclass(frozen=True)
class View:
    """C(t) as the rule sees it from a robot on its top plane: PL1's positions, S, V and the tolerance."""

    top: Array
    """The distinct positions of RPL1 (merged within eps), shape ``(h, 3)``."""
    eps: float
    vertex: Array | None
    """V, the vertex of W(S, Z, 45 deg), when h >= 3."""


def view_of(points: Array, *, use_cocircle: bool, floor_eps: float = 0.0, compiled: bool = False) -> View:
    """What the rule computes on ``points`` for a robot on the top plane (the highest one); the tolerance
    is at least ``floor_eps`` (the world's contact tolerance: a swarm near one point has a scale near 0).
    ``compiled``: the rule's kernel compiled (the same Decision, faster; see :func:`gather3d.rule.decide`)."""
    top = int(np.argmax(points[:, 2]))
    if float(np.ptp(points, axis=0).max()) <= floor_eps:
        # One point for the world (it snaps within floor_eps), though robots arriving together may differ by
        # rounding: on such a configuration (scale ~1e-16) the rule's own tolerance is rounding-sized and its
        # kernel can find no position on S (an empty ClosestPoint: docs/claims.md).
        return View(top=points[top : top + 1].copy(), eps=floor_eps, vertex=None)
    d = decide(points, self_index=top, use_cocircle=use_cocircle, compiled=compiled)
    vertex: Array | None = None
    if d.cone_vertex is not None:
        vertex = d.cone_vertex
    elif d.circle is not None:  # the robot is inside S: V is ComputeConeVertex's, on S's centre
        vertex = d.circle.centre + np.array([0.0, 0.0, d.circle.radius])
    return View(top=d.top_positions, eps=max(d.tolerance.eps, floor_eps), vertex=vertex)


def on_cone(points: Array, vertex: Array, eps: float) -> bool:
    """Every point lies within eps of the surface of the 45-degree cone of apex ``vertex`` (axis Z, opening down)."""
    horizontal = np.hypot(points[:, 0] - vertex[0], points[:, 1] - vertex[1])
    below = vertex[2] - points[:, 2]
    return bool(np.all((np.abs(horizontal - below) <= eps) & (below >= -eps)))


def segment_distances(points: Array, a: Array, b: Array) -> Array:
    """Distance of each point from each segment [a_k, b_k]: shape ``(k, n)`` for ``a``, ``b`` of shape ``(k, 3)``."""
    ab = (b - a)[:, None, :]
    rel = points[None, :, :] - a[:, None, :]
    length2 = np.einsum("kij,kij->ki", ab, ab)
    along = np.einsum("kij,kij->ki", rel, ab) / np.where(length2 > 0.0, length2, 1.0)
    out: Array = np.linalg.norm(rel - np.clip(along, 0.0, 1.0)[:, :, None] * ab, axis=2)
    return out


def on_sides(points: Array, r_i: Array, peak: Array, r_j: Array, eps: float) -> Array:
    """For each triangle k (rows of ``r_i``, ``peak``, ``r_j``, shape ``(k, 3)``): whether every point lies
    within eps of one of its non-horizontal sides, r_i T or r_j T."""
    near = np.minimum(segment_distances(points, r_i, peak), segment_distances(points, r_j, peak))
    out: Array = np.all(near <= eps, axis=1)
    return out


class _Tally:
    """One claim's counts and its first failure."""

    def __init__(self) -> None:
        self.premise = 0
        self.held = 0
        self.failed = 0
        self.first_failure: dict[str, Any] | None = None

    def fail(self, record: dict[str, Any]) -> None:
        self.failed += 1
        if self.first_failure is None:
            self.first_failure = record

    def as_dict(self, *, unit: str, open_count: int = 0) -> dict[str, Any]:
        if self.failed:
            status = "failed"
        elif open_count:
            status = "open"
        elif self.premise:
            status = "held"
        else:
            status = "no_premise"
        return {
            "status": status,
            "premise_occurred": self.premise > 0,
            "unit": unit,
            "premise": self.premise,
            "held": self.held,
            "failed": self.failed,
            "open": open_count,
            "first_failure": self.first_failure,
        }


@dataclass
class _Triangle:
    r_i: Array
    peak: Array
    r_j: Array
    since_t_s: float
    robot_id: int


@dataclass
class _Cone:
    vertex: Array
    since_t_s: float
    seq: Any
    positions: list[list[float]] | None


class ClaimMonitor:
    """Every claim of the module docstring, fed one event at a time (after ``replay`` applied it)."""

    def __init__(
        self,
        replay: SnapshotReplay,
        *,
        algorithm: str = "gathering3d",
        contact_tol: float = 0.0,
        compiled: bool = False,
    ) -> None:
        self._replay = replay
        self._floor = contact_tol
        self._compiled = compiled
        self._cocircle = algorithm != "gathering3d-mec"
        n = replay.n_robots
        self.n_robots = n
        self.watching = 0 < n <= MAX_ROBOTS
        self._offset: float | None = None  # model time minus t_s, from the latest event carrying both
        self._move_end_tm: dict[int, float] = {}  # robot -> model time its move under way ends
        self._decided: dict[int, tuple[str, Array]] = {}  # robot -> (case, destination) of its latest decision
        self._look_top: dict[int, Array] = {}  # robot -> its latest Look's two top positions (|RPL1| = 2)
        self._vertices: dict[int, Array] = {}  # robot -> the cone vertex it was last sent to
        self._triangles: list[_Triangle] = []
        self._cones: list[_Cone] = []
        self._resolved: deque[Array] = deque(maxlen=MAX_WATCHED)  # vertices of cones already reached
        self.dropped = 0
        self.obs1 = _Tally()
        self.lemma1 = _Tally()
        self.lemma2 = _Tally()
        self._eps = 0.0
        self._last_sample: tuple[Array, View] | None = None
        self._pos = replay.positions_at(0.0)
        self.meetings = 0
        self.meetings_mid_move = 0
        self.splits = 0
        self.meeting_list: list[dict[str, Any]] = []
        self.split_list: list[dict[str, Any]] = []
        if self.watching:
            self._eps = view_of(self._pos, use_cocircle=self._cocircle, floor_eps=contact_tol, compiled=compiled).eps

    # ------------------------------------------------------------ feeding

    def add(self, e: Event, snapshot: Array | None) -> None:
        """One event of the log, in order; ``snapshot`` is the replay's answer for a Look."""
        if not self.watching:
            return
        kind = e["kind"]
        if kind == "look":
            self._set_offset(e, "tm")
            r = int(e["robot_id"])
            points = np.asarray(snapshot, dtype=np.float64).reshape(-1, 3) if snapshot is not None else None
            if points is None or len(points) == 0:
                return
            view = self._sample(e, points)
            if len(view.top) == 2:
                self._look_top[r] = view.top.copy()
            else:
                self._look_top.pop(r, None)
        elif kind == "decision":
            self._decided[int(e["robot_id"])] = (str(e["case"]), np.array(e["destination"], dtype=np.float64))
        elif kind == "move_start":
            self._move_start(e)
        elif kind in ("move_end", "crash"):
            r = int(e["robot_id"])
            t_m = self._move_end_tm.pop(r, None) if kind == "move_end" else None
            if t_m is None:
                t_m = self._model_time(e)
            points = self._replay.positions_at(t_m)
            self._motion(e, points)
            self._sample(e, points)

    def _set_offset(self, e: Event, name: str) -> None:
        value = e.get(name)
        if value is not None:
            self._offset = float(value) - float(e["t_s"])

    def _model_time(self, e: Event) -> float:
        """The model time of ``e``: its ``t_s`` plus the start offset (right to rounding; logs without model
        times, such as hand-written ones, use ``t_s``, as the replay does)."""
        return float(e["t_s"]) + (self._offset or 0.0)

    def _move_start(self, e: Event) -> None:
        r = int(e["robot_id"])
        self._set_offset(e, "tm")
        t_m = self._model_time(e) if e.get("tm") is None else float(e["tm"])
        case, destination = self._decided.get(r, ("", np.zeros(3)))
        if case == "to_cone_vertex":
            self._vertices[r] = destination
        else:
            self._vertices.pop(r, None)
        if float(e.get("actual_distance", 0.0)) <= 0.0:
            return  # a null move: nothing moves, no climb begins
        end = e.get("t_end_m")
        self._move_end_tm[r] = float(end) if end is not None else t_m + float(e.get("duration_s", 0.0))
        self._motion(e, self._replay.positions_at(t_m))
        top = self._look_top.get(r)
        if case == "to_triangle_peak" and top is not None:
            self._watch_triangle(_Triangle(top[0], destination, top[1], float(e["t_s"]), r))

    def _watch_triangle(self, tri: _Triangle) -> None:
        eps = self._eps
        for old in self._triangles:
            same_base = (np.linalg.norm(old.r_i - tri.r_i) <= eps and np.linalg.norm(old.r_j - tri.r_j) <= eps) or (
                np.linalg.norm(old.r_i - tri.r_j) <= eps and np.linalg.norm(old.r_j - tri.r_i) <= eps
            )
            if same_base and np.linalg.norm(old.peak - tri.peak) <= eps:
                return
        self.lemma1.premise += 1
        self._triangles.append(tri)
        if len(self._triangles) > MAX_WATCHED:
            self._triangles.pop(0)
            self.dropped += 1

    # ------------------------------------------------------------ the claims at a sample

    def _record(self, e: Event, points: Array, **details: Any) -> dict[str, Any]:
        record: dict[str, Any] = {"t_s": float(e["t_s"]), "seq": e.get("seq"), "at": e["kind"], **details}
        if self.n_robots <= MAX_CONFIGURATION_ROBOTS:
            record["positions"] = points.tolist()
        return record

    def _sample(self, e: Event, points: Array) -> View:
        last = self._last_sample
        if last is not None and np.array_equal(last[0], points):
            return last[1]  # the same configuration: no claim can change (a swarm making null moves)
        view = view_of(points, use_cocircle=self._cocircle, floor_eps=self._floor, compiled=self._compiled)
        self._last_sample = (points.copy(), view)
        self._eps = view.eps
        self._observation1(e, points, view)
        self._lemma1(e, points, view)
        self._lemma2(e, points, view)
        return view

    def _observation1(self, e: Event, points: Array, view: View) -> None:
        if len(view.top) < 3 or not self._vertices:
            return
        circle = cocircle(view.top[:, :2], eps=view.eps)
        if circle is None:
            return
        for vertex in self._vertices.values():
            if on_cone(view.top, vertex, view.eps):
                break
        else:
            return
        top_z = float(view.top[:, 2].max())
        own = np.array([circle.centre_x, circle.centre_y, top_z + circle.radius])
        self.obs1.premise += 1
        gap = float(np.linalg.norm(own - vertex))
        if gap <= view.eps:
            self.obs1.held += 1
        else:
            self.obs1.fail(
                self._record(e, points, vertex=vertex.tolist(), circle_vertex=own.tolist(), gap=gap, eps=view.eps)
            )

    def _lemma1(self, e: Event, points: Array, view: View) -> None:
        if not self._triangles:
            return
        tris = self._triangles
        r_i, peak, r_j = (np.array([getattr(t, name) for t in tris]) for name in ("r_i", "peak", "r_j"))
        ok = on_sides(view.top, r_i, peak, r_j, view.eps)
        if ok.all():
            self.lemma1.held += 1
            return
        t = tris[int(np.argmin(ok))]
        self.lemma1.fail(
            self._record(
                e,
                points,
                triangle=[t.r_i.tolist(), t.peak.tolist(), t.r_j.tolist()],
                since_t_s=t.since_t_s,
                climber=t.robot_id,
                top=view.top.tolist(),
                eps=view.eps,
            )
        )

    def _lemma2(self, e: Event, points: Array, view: View) -> None:
        eps = view.eps
        if view.vertex is not None:
            seen = itertools.chain((c.vertex for c in self._cones), self._resolved)
            known = any(np.linalg.norm(v - view.vertex) <= eps for v in seen)
            if not known:
                self.lemma2.premise += 1
                positions = points.tolist() if self.n_robots <= MAX_CONFIGURATION_ROBOTS else None
                self._cones.append(_Cone(view.vertex.copy(), float(e["t_s"]), e.get("seq"), positions))
                if len(self._cones) > MAX_WATCHED:
                    self._cones.pop(0)
                    self.dropped += 1
        kept = []
        for cone in self._cones:
            if on_cone(view.top, cone.vertex, eps):
                self.lemma2.held += 1
                self._resolved.append(cone.vertex)
            else:
                kept.append(cone)
        self._cones = kept

    # ------------------------------------------------------------ collisions

    def _motion(self, e: Event, points: Array) -> None:
        """Meetings and splits of every pair with a robot that moved since the previous motion event."""
        p0, p1 = self._pos, points
        self._pos = points.copy()
        moved = np.flatnonzero(np.any(p0 != p1, axis=1))
        if len(moved) == 0:
            return
        eps = self._eps
        # Every pair (i, j) with i a mover, counted once: j not a mover, or a mover after i.
        pair = np.ones((len(moved), self.n_robots), dtype=bool)
        pair[:, moved] = moved[None, :] > moved[:, None]
        d0 = p0[moved][:, None, :] - p0[None, :, :]
        d1 = p1[moved][:, None, :] - p1[None, :, :]
        step = d1 - d0
        step2 = np.einsum("mnk,mnk->mn", step, step)
        s = np.clip(-np.einsum("mnk,mnk->mn", d0, step) / np.where(step2 > 0.0, step2, 1.0), 0.0, 1.0)
        near = d0 + s[:, :, None] * step
        eps2 = eps * eps  # squared distances against eps squared: no square roots
        touched = np.einsum("mnk,mnk->mn", near, near) <= eps2
        was = np.einsum("mnk,mnk->mn", d0, d0) <= eps2
        now = np.einsum("mnk,mnk->mn", d1, d1) <= eps2
        moving = np.zeros(self.n_robots, dtype=bool)
        moving[moved] = True
        for a, j in zip(*np.nonzero(pair & ~was & (now | touched)), strict=True):
            i = int(moved[a])
            self._meeting(e, i, int(j), p1[i] if now[a, j] else None, bool(moving[j]))
        for a, j in zip(*np.nonzero(pair & ~now & (was | touched)), strict=True):  # apart again, or passed by
            self._split(e, int(moved[a]), int(j))

    def _meeting(self, e: Event, i: int, j: int, point: Array | None, both_moving: bool) -> None:
        self.meetings += 1
        self.meetings_mid_move += both_moving
        if len(self.meeting_list) < MAX_LISTED:
            self.meeting_list.append(
                {
                    "t_s": float(e["t_s"]),
                    "seq": e.get("seq"),
                    "robots": [min(i, j), max(i, j)],
                    "point": None if point is None else point.tolist(),
                    "passing": point is None,
                    "both_moving": both_moving,
                }
            )

    def _split(self, e: Event, i: int, j: int) -> None:
        self.splits += 1
        if len(self.split_list) < MAX_LISTED:
            self.split_list.append({"t_s": float(e["t_s"]), "seq": e.get("seq"), "robots": [min(i, j), max(i, j)]})

    # ------------------------------------------------------------ results

    def summary(self, *, gathering_point: list[float] | None) -> dict[str, Any]:
        """Every claim's verdict. ``gathering_point``: where every live robot ended, gathered (None: the run
        did not end gathered). A gathered swarm moves no more, so an existential still open then failed.
        A run of more than :data:`MAX_ROBOTS` robots gets ``{"watched": False}``."""
        if not self.watching:
            return {"watched": False, "reason": f"{self.n_robots} robots: claims are watched up to {MAX_ROBOTS}"}
        lemma2 = self.lemma2.as_dict(
            unit="premise, held, failed, open: distinct cones of top planes with h > 2", open_count=len(self._cones)
        )
        if gathering_point is not None and self._cones:  # nothing moves any more: never reached
            first = self._cones[0]
            lemma2.update(status="failed", failed=lemma2["failed"] + len(self._cones), open=0)
            if lemma2["first_failure"] is None:
                lemma2["first_failure"] = {"t_s": first.since_t_s, "seq": first.seq, "at": "premise",
                                           "vertex": first.vertex.tolist(), "positions": first.positions}  # fmt: skip
        return {
            "observation1": self.obs1.as_dict(unit="premise, held, failed: samples"),
            "lemma1": self.lemma1.as_dict(unit="premise: triangles climbed; held, failed: samples after"),
            "lemma2": lemma2,
            "collisions": self._collisions(gathering_point),
            "watched": True,
            "watched_dropped": self.dropped,
        }

    def _collisions(self, gathering_point: list[float] | None) -> dict[str, Any]:
        final_group: set[int] = set()
        if gathering_point is not None:
            point = np.array(gathering_point, dtype=np.float64)
            final_group = {int(k) for k in np.flatnonzero(np.linalg.norm(self._pos - point, axis=1) <= self._eps)}
        k = len(final_group)
        final_pairs = k * (k - 1) // 2
        # A listed meeting is part of the final gathering when its pair ends there and meets no more after it.
        last_meeting: dict[tuple[int, int], int] = {}
        for index, m in enumerate(self.meeting_list):
            last_meeting[(m["robots"][0], m["robots"][1])] = index
        first: dict[str, Any] | None = None
        for index, m in enumerate(self.meeting_list):
            pair = (m["robots"][0], m["robots"][1])
            if not (set(pair) <= final_group and last_meeting[pair] == index and not m["passing"]):
                first = m
                break
        collisions = max(self.meetings - final_pairs, 0)
        if first is None and collisions and self.split_list:  # the listed meetings were all final ones
            first = self.split_list[0]
        return {
            "status": "failed" if collisions else "held",
            "premise_occurred": True,
            "unit": "pairs of robots meeting",
            "premise": self.meetings,
            "held": final_pairs,
            "failed": collisions,
            "open": 0,
            "meetings": self.meetings,
            "final_meetings": final_pairs,
            "collisions": collisions,
            "meetings_both_moving": self.meetings_mid_move,
            "splits": self.splits,
            "first_failure": first,
            "first_split": self.split_list[0] if self.split_list else None,
            "meeting_list": list(self.meeting_list),
        }
