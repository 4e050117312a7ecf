"""The claim monitors (gather3d.claims) on hand-made trajectories: each must hold on one and fail on another.

Every trajectory is an event log as the world writes it (model times ``tm``,
``t_end_m``, moves at constant speed), read by the one streaming pass of
:func:`gather3d.metrics.summarize`; the expected verdicts are worked out by hand.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from gather3d.claims import MAX_ROBOTS, on_cone, on_sides, view_of
from gather3d.metrics import summarize
from gather3d.rule import decide

S3 = math.sqrt(3.0)


class Trajectory:
    """An event log built move by move; robot k starts at ``positions[k]``."""

    def __init__(self, positions: list[list[float]], *, algorithm: str = "gathering3d") -> None:
        self.events: list[dict[str, Any]] = []
        self.pos = [list(map(float, p)) for p in positions]
        self.msg = [0] * len(positions)
        self.moving: dict[int, tuple[int, list[float], float]] = {}
        self.add("run_start", 0.0, run_id="t", config={"algorithm": algorithm},
                 positions=[list(p) for p in self.pos], contact_tol=0.0)  # fmt: skip

    def add(self, kind: str, t_s: float, **fields: Any) -> None:
        self.events.append({"seq": len(self.events), "t_s": t_s, "kind": kind, **fields})

    def _msg(self, r: int) -> int:
        self.msg[r] += 1
        return self.msg[r]

    def look(self, r: int, t: float) -> int:
        msg_id = self._msg(r)
        self.add("look", t, robot_id=r, msg_id=msg_id, pos=list(self.pos[r]), tm=t)
        return msg_id

    def move(self, r: int, t: float, to: list[float], *, stop_at: list[float] | None = None,
             case: str = "to_unique_top", speed: float = 1.0) -> None:  # fmt: skip
        """Robot r Looks at t and starts moving towards ``to`` (stopped at ``stop_at``); :meth:`end` ends it."""
        look = self.look(r, t)
        stop = list(to if stop_at is None else stop_at)
        msg_id = self._msg(r)
        d = math.dist(self.pos[r], stop)
        self.add("decision", t, robot_id=r, msg_id=msg_id, look_msg_id=look, case=case, destination=list(to),
                 null_move=d == 0.0)  # fmt: skip
        self.add("move_start", t, robot_id=r, msg_id=msg_id, **{"from": list(self.pos[r])}, to=list(to),
                 stop_at=stop, requested_distance=math.dist(self.pos[r], to), actual_distance=d,
                 truncated=stop != list(to), duration_s=d / speed, tm=t, t_end_m=t + d / speed)  # fmt: skip
        self.moving[r] = (msg_id, stop, t + d / speed)

    def end(self, r: int) -> None:
        msg_id, stop, t1 = self.moving.pop(r)
        d = math.dist(self.pos[r], stop)
        self.pos[r] = stop
        self.add("move_end", t1, robot_id=r, msg_id=msg_id, pos=list(stop), distance=d, snapped=False,
                 null_move=d == 0.0)  # fmt: skip

    def stay(self, r: int, t: float) -> None:
        self.move(r, t, list(self.pos[r]), case="stay_unique_top")
        self.end(r)

    def gathered(self, t: float) -> None:
        self.add("gathered", t, point=list(self.pos[0]))
        self.add("run_end", t, reason="gathered", positions=[list(p) for p in self.pos], alive=[True] * len(self.pos),
                 cycles=[0] * len(self.pos), rejected=0, internal_errors=0)  # fmt: skip

    def claims(self) -> dict[str, Any]:
        out: dict[str, Any] = summarize(self.events)["claims"]
        return out


def _mid(a: list[float], b: list[float], share: float = 0.5) -> list[float]:
    return [x + share * (y - x) for x, y in zip(a, b, strict=True)]


# ----------------------------------------------------------------- the predicates


def test_the_cone_and_side_predicates() -> None:
    v = np.array([0.0, 0.0, 1.0])
    assert on_cone(np.array([[1.0, 0.0, 0.0], [0.0, -0.5, 0.5], [0.0, 0.0, 1.0]]), v, 1e-12)
    assert not on_cone(np.array([[0.5, 0.0, 0.0]]), v, 1e-12)  # inside the base circle
    assert not on_cone(np.array([[1.0, 0.0, 2.0]]), v, 1e-12)  # the upper nappe is not the cone
    tri = (np.array([[-1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, S3]]), np.array([[1.0, 0.0, 0.0]]))
    assert on_sides(np.array([[-0.5, 0.0, S3 / 2], [1.0, 0.0, 0.0]]), *tri, 1e-12).tolist() == [True]
    assert on_sides(np.array([[0.0, 0.0, 0.0]]), *tri, 1e-12).tolist() == [False]  # the horizontal side


# ----------------------------------------------------------------- Lemma 1

TWO_TOP = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.5, -2.0]]
PEAK = [0.0, 0.0, S3]


def test_lemma1_holds_when_the_top_robots_stay_on_the_triangle() -> None:
    run = Trajectory(TWO_TOP)
    mid_0, mid_1 = _mid(TWO_TOP[0], PEAK), _mid(TWO_TOP[1], PEAK)
    run.move(0, 0.0, PEAK, stop_at=mid_0, case="to_triangle_peak")  # both climb half-way, seeing one snapshot
    run.move(1, 0.0, PEAK, stop_at=mid_1, case="to_triangle_peak")
    run.move(2, 0.1, TWO_TOP[1])  # from below, to the nearer top position
    run.end(0)
    run.end(1)
    run.move(0, 1.5, PEAK, case="to_triangle_peak")  # the top plane is {mid_0, mid_1}: the same peak
    run.end(2)
    run.end(0)
    lemma1 = run.claims()["lemma1"]
    assert lemma1["status"] == "held"
    assert lemma1["premise"] == 2  # the triangle on r_i, r_j and the one on the two half-way points
    assert lemma1["held"] >= 4
    assert lemma1["failed"] == 0


def test_lemma1_fails_when_a_top_robot_leaves_the_triangle() -> None:
    run = Trajectory(TWO_TOP)
    run.move(0, 0.0, PEAK, stop_at=_mid(TWO_TOP[0], PEAK), case="to_triangle_peak")
    run.end(0)  # robot 0 half-way up its side, height sqrt(3)/2
    off = [1.0, 0.5, 1.5]  # robot 1 climbs elsewhere (a stale decision, say), above robot 0
    run.move(1, 1.5, off, case="to_cone_vertex")
    run.end(1)
    lemma1 = run.claims()["lemma1"]
    assert lemma1["status"] == "failed"
    assert lemma1["failed"] == 1
    first = lemma1["first_failure"]
    assert first["at"] == "move_end"
    assert first["t_s"] == pytest.approx(1.5 + math.dist(TWO_TOP[1], off))
    assert first["top"] == [off]
    assert first["positions"][1] == off
    assert first["triangle"][1] == pytest.approx(PEAK)


def test_lemma1_has_no_premise_without_a_climb_to_a_peak() -> None:
    run = Trajectory(TWO_TOP)
    run.move(2, 0.0, TWO_TOP[0])
    run.end(2)
    lemma1 = run.claims()["lemma1"]
    assert (lemma1["status"], lemma1["premise_occurred"]) == ("no_premise", False)


# ----------------------------------------------------------------- Lemma 2

# Not co-circular: S is the MEC on the two ends (centre 0, radius 2), V = (0, 0, 2); two robots inside.
MEC_TOP = [[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, -2.0]]
VERTEX = [0.0, 0.0, 2.0]


def test_lemma2_holds_once_a_climber_stops_on_the_cone() -> None:
    run = Trajectory(MEC_TOP)
    run.move(0, 0.0, VERTEX, stop_at=_mid(MEC_TOP[0], VERTEX, 0.25), case="to_cone_vertex")
    run.end(0)  # the unique top now, on the cone
    lemma2 = run.claims()["lemma2"]
    assert lemma2["status"] == "held"
    assert (lemma2["premise"], lemma2["held"], lemma2["failed"], lemma2["open"]) == (1, 1, 0, 0)


def test_lemma2_is_open_while_the_run_goes_on_and_fails_once_gathered_off_the_cone() -> None:
    run = Trajectory(MEC_TOP)
    off = [0.0, 1.0, 0.5]  # a robot inside S rises straight up: the unique top, off the cone
    run.move(2, 0.0, off, case="to_circle_from_inside")
    run.end(2)
    lemma2 = run.claims()["lemma2"]
    assert (lemma2["status"], lemma2["open"], lemma2["failed"]) == ("open", 1, 0)
    for r in (0, 1, 3, 4):
        run.move(r, 1.0 + r, off)
        run.end(r)
    run.stay(2, 20.0)
    run.gathered(20.0)
    lemma2 = run.claims()["lemma2"]
    assert (lemma2["status"], lemma2["open"], lemma2["failed"]) == ("failed", 0, 1)
    assert lemma2["first_failure"]["t_s"] == 0.0
    assert lemma2["first_failure"]["vertex"] == pytest.approx(VERTEX)
    assert lemma2["first_failure"]["positions"] == MEC_TOP


def test_lemma2_holds_at_once_on_a_co_circle() -> None:
    ring = [[math.cos(a), math.sin(a), 0.0] for a in (0.0, 2.0, 4.0)]
    run = Trajectory([*ring, [0.0, 0.0, -1.0]])
    run.move(3, 0.0, ring[0], case="to_circle_from_below")
    run.end(3)
    lemma2 = run.claims()["lemma2"]
    assert (lemma2["status"], lemma2["premise"], lemma2["held"]) == ("held", 1, 1)


# ----------------------------------------------------------------- Observation 1


def _climb_together(angles: list[float], share: float, nudge: float = 0.0) -> Trajectory:
    """Robots on the unit circle at ``angles`` (z = 0) climb together to V = (0, 0, 1), stopping at ``share``
    of the way; the middle one ends ``nudge`` further from the axis."""
    ring = [[math.cos(a), math.sin(a), 0.0] for a in angles]
    run = Trajectory(ring)
    v = [0.0, 0.0, 1.0]
    for r, p in enumerate(ring):
        stop = _mid(p, v, share)
        if r == 1:
            stop = [stop[0] * (1 + nudge / math.hypot(stop[0], stop[1])), stop[1] * (1 + nudge / math.hypot(stop[0],
                    stop[1])), stop[2]]  # fmt: skip
        run.move(r, 0.0, v, stop_at=stop, case="to_cone_vertex")
    for r in range(len(ring)):
        run.end(r)
    return run


def test_observation1_holds_when_co_circular_climbers_stop_at_one_height() -> None:
    obs = _climb_together([0.0, 2.0, 4.0], 0.5).claims()["observation1"]
    assert obs["status"] == "held"
    assert obs["premise"] >= 1
    assert obs["failed"] == 0


def test_observation1_fails_within_the_tolerance_on_a_short_arc() -> None:
    # Three climbers on an arc of 2e-4 rad; the middle one ends 0.4 eps off the cone's section (eps is the
    # core's: 1e-9 x the configuration's scale, here its chord, 1e-4). Within tolerance all three lie on the
    # cone and are co-circular, yet the circle through them has its cone vertex far from V (the sagitta,
    # 2.5e-9, is only 25,000 eps: a 0.4 eps error moves the centre by 1.6e-5 of the radius).
    chord = 2.0 * 0.5 * math.sin(1e-4)
    obs = _climb_together([0.0, 1e-4, 2e-4], 0.5, nudge=0.4e-9 * chord).claims()["observation1"]
    assert obs["status"] == "failed"
    first = obs["first_failure"]
    assert first["gap"] > 1e3 * first["eps"]
    assert first["vertex"] == pytest.approx([0.0, 0.0, 1.0])


# ----------------------------------------------------------------- collisions

LINE = [[0.0, 0.0, 1.0], [2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]


def test_no_collision_when_robots_meet_only_at_the_final_gathering_point() -> None:
    run = Trajectory(LINE)
    run.move(1, 0.0, LINE[0])
    run.move(2, 0.5, LINE[0])
    run.end(1)
    run.end(2)
    for r in range(3):
        run.stay(r, 5.0 + r)
    run.gathered(8.0)
    col = run.claims()["collisions"]
    assert (col["status"], col["meetings"], col["final_meetings"], col["collisions"], col["splits"]) == (
        "held", 3, 3, 0, 0,
    )  # fmt: skip


def test_a_meeting_then_a_split_is_a_collision() -> None:
    run = Trajectory(LINE)
    run.move(1, 0.0, LINE[0])
    run.end(1)  # robot 1 reaches robot 0 at t = sqrt(5)
    run.move(0, 3.0, [0.0, 0.0, 2.0], case="x")  # robot 0 leaves: a split
    run.end(0)
    col = run.claims()["collisions"]
    assert (col["status"], col["meetings"], col["splits"], col["collisions"]) == ("failed", 1, 1, 1)
    assert col["first_failure"]["t_s"] == pytest.approx(math.sqrt(5.0))
    assert col["first_failure"]["robots"] == [0, 1]
    assert col["first_split"]["t_s"] == pytest.approx(4.0)


def test_robots_passing_through_each_other_mid_move_collide() -> None:
    run = Trajectory(LINE)
    run.move(1, 0.0, LINE[2])  # robots 1 and 2 swap places along the X axis, crossing at x = 0 at t = 2
    run.move(2, 0.0, LINE[1])
    run.end(1)
    run.end(2)
    col = run.claims()["collisions"]
    assert (col["status"], col["meetings"], col["meetings_both_moving"], col["splits"]) == ("failed", 1, 1, 1)
    assert col["first_failure"]["passing"] is True
    assert col["first_failure"]["robots"] == [1, 2]


def test_a_swarm_arriving_together_within_rounding_is_one_point() -> None:
    # Six robots arriving at one point together, a few ulps apart (met in a sim run: arc-top, gathering3d-mec,
    # fsync, rigid): the world's one point. The rule cannot decide on this snapshot: its tolerance is
    # rounding-sized and no position lies on S within it (an empty ClosestPoint).
    x, x2 = float.fromhex("0x1.0000000000004p-1"), float.fromhex("0x1.0000000000002p-1")
    ys = [float.fromhex(f"0x1.bb67ae8584ca{d}p-1") for d in "aacabb"]
    z = float.fromhex("0x1.5db3d742c2654p+1")
    points = np.array([[x2 if k == 4 else x, ys[k], z] for k in range(6)])
    with pytest.raises((ValueError, StopIteration)):
        decide(points, self_index=0, use_cocircle=False)
    view = view_of(points, use_cocircle=False, floor_eps=1e-9)
    assert len(view.top) == 1
    assert view.vertex is None


def test_runs_of_more_robots_than_watched_say_so() -> None:
    positions = [[float(k), 0.0, 0.0] for k in range(MAX_ROBOTS + 1)]
    run = Trajectory(positions)
    run.move(1, 0.0, positions[0])
    run.end(1)
    assert run.claims() == {"watched": False, "reason": f"{MAX_ROBOTS + 1} robots: claims are watched up to 100"}
    assert Trajectory(positions[:MAX_ROBOTS]).claims()["watched"] is True


def _climbing_log(cycles: int) -> Any:
    """Three robots taking turns to climb 0.01 (each move watched: no sample repeats), generated lazily."""
    pos = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    yield {"seq": 0, "t_s": 0.0, "kind": "run_start", "run_id": "r", "config": {}, "positions": [list(p) for p in pos],
           "contact_tol": 0.0}  # fmt: skip
    seq = 1
    for c in range(cycles):
        r, t = c % 3, 0.1 * c
        start = list(pos[r])
        pos[r] = [start[0], start[1], start[2] + 0.01]
        for kind, fields in (
            ("look", {"msg_id": 2 * c, "pos": start, "tm": t}),
            ("decision", {"msg_id": 2 * c + 1, "look_msg_id": 2 * c, "case": "to_cone_vertex", "destination": pos[r],
                          "null_move": False}),
            ("move_start", {"msg_id": 2 * c + 1, "from": start, "to": pos[r], "stop_at": pos[r],
                            "requested_distance": 0.01, "actual_distance": 0.01, "truncated": False,
                            "duration_s": 0.05, "tm": t, "t_end_m": t + 0.05}),
            ("move_end", {"msg_id": 2 * c + 1, "pos": pos[r], "distance": 0.01}),
        ):  # fmt: skip
            yield {"seq": seq, "t_s": t + (0.05 if kind == "move_end" else 0.0), "kind": kind, "robot_id": r, **fields}
            seq += 1


def test_the_monitors_memory_does_not_grow_with_the_log() -> None:
    import tracemalloc

    def peak(cycles: int) -> int:
        tracemalloc.start()
        s = summarize(_climbing_log(cycles))
        got = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert s["looks"] == cycles
        assert s["claims"]["lemma2"]["premise"] >= 1  # the monitors really ran
        return got

    small, large = peak(200), peak(2_000)
    assert large < 1.5 * small + 100_000, (small, large)
