"""gather3d.metrics on hand-written event logs whose answers are worked out by hand."""

from __future__ import annotations

import math
from typing import Any

import pytest

from gather3d import metrics


class Log:
    """Builds an event list the way a world writes it (seq in order)."""

    def __init__(self, positions: list[list[float]]) -> None:
        self.events: list[dict[str, Any]] = []
        self.pos = [list(p) for p in positions]
        self.add("run_start", 0.0, run_id="r", config={}, positions=[list(p) for p in positions])

    def add(self, kind: str, t_s: float, **fields: Any) -> None:
        self.events.append({"seq": len(self.events), "t_s": t_s, "kind": kind, **fields})

    def look(self, t_s: float, r: int, msg_id: int) -> None:
        self.add("look", t_s, robot_id=r, msg_id=msg_id, pos=self.pos[r], snapshot=[list(p) for p in self.pos])

    def cycle(
        self, r: int, *, look_t: float, end_t: float, to: list[float], msg_id: int, truncated: bool = False
    ) -> None:
        self.look(look_t, r, msg_id)
        null = to == self.pos[r]
        self.add("decision", look_t, robot_id=r, msg_id=msg_id + 1, look_msg_id=msg_id, case="x", destination=to,
                 null_move=null)  # fmt: skip
        d = math.dist(self.pos[r], to)
        self.add("move_start", look_t, robot_id=r, msg_id=msg_id + 1, **{"from": self.pos[r]}, to=to, stop_at=to,
                 requested_distance=d, actual_distance=d, truncated=truncated)  # fmt: skip
        self.pos[r] = list(to)
        self.add("move_end", end_t, robot_id=r, msg_id=msg_id + 1, pos=list(to), distance=d)


START = [[0.0, 0.0, 1.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]]


def gathered_log() -> Log:
    log = Log(START)
    log.cycle(1, look_t=0.1, end_t=0.5, to=[0.0, 0.0, 1.0], msg_id=1, truncated=True)
    log.cycle(0, look_t=0.2, end_t=0.2, to=[0.0, 0.0, 1.0], msg_id=1)
    log.cycle(2, look_t=0.3, end_t=0.9, to=[0.0, 0.0, 1.0], msg_id=1)
    log.cycle(1, look_t=1.0, end_t=1.0, to=[0.0, 0.0, 1.0], msg_id=3)
    log.cycle(0, look_t=1.1, end_t=1.1, to=[0.0, 0.0, 1.0], msg_id=3)
    log.cycle(2, look_t=1.2, end_t=1.2, to=[0.0, 0.0, 1.0], msg_id=3)
    log.add("gathered", 1.2, point=[0.0, 0.0, 1.0])
    log.cycle(0, look_t=1.3, end_t=1.3, to=[0.0, 0.0, 1.0], msg_id=5)
    log.add("run_end", 1.4, reason="gathered")
    return log


def test_summary_of_a_gathered_run() -> None:
    s = metrics.summarize(gathered_log().events, wall_s=2.5)
    assert s["gathered"] is True
    assert s["gathering_point"] == [0.0, 0.0, 1.0]
    assert s["end_reason"] == "gathered"
    assert s["wall_s"] == 2.5
    assert s["cycles_per_robot"] == [3, 2, 2]
    assert [r["alive"] for r in s["robots"]] == [True, True, True]
    assert s["truncated_moves"] == 1
    assert (s["moves"], s["null_moves"]) == (2, 5)
    # Robot 1 travels hypot(3, 1), robot 2 hypot(4, 1); the initial diameter is 5.
    assert s["initial_diameter"] == pytest.approx(5.0)
    assert s["distance_over_initial_diameter"] == pytest.approx((math.hypot(3, 1) + math.hypot(4, 1)) / 5.0)
    assert s["invariant_violations"] == 0
    assert s["final_diameter_alive"] == 0.0


def test_epochs_wait_for_every_live_robot_to_finish_a_cycle_inside() -> None:
    # Epoch 1: [0, 0.9] (robot 2's first cycle ends last); epoch 2 needs cycles
    # looking at >= 0.9: they end at 1.0, 1.1, 1.2; robot 0's third cycle is alone.
    assert metrics.epochs(gathered_log().events) == [(0.0, 0.9), (0.9, 1.2)]
    s = metrics.summarize(gathered_log().events)
    assert s["epochs"] == 2  # both began before the gathering at 1.2
    assert s["epochs_complete"] == 2


def test_a_cycle_that_began_before_the_epoch_does_not_count_for_it() -> None:
    log = Log(START)
    log.cycle(0, look_t=0.0, end_t=0.1, to=START[0], msg_id=1)
    log.cycle(1, look_t=0.0, end_t=0.1, to=START[1], msg_id=1)
    log.cycle(2, look_t=0.05, end_t=2.0, to=START[2], msg_id=1)  # slow
    log.cycle(0, look_t=0.2, end_t=0.3, to=START[0], msg_id=3)
    log.cycle(1, look_t=0.2, end_t=0.3, to=START[1], msg_id=3)
    log.cycle(2, look_t=1.0, end_t=1.5, to=START[2], msg_id=3)  # looked inside epoch 1: not epoch 2's
    assert metrics.epochs(log.events) == [(0.0, 2.0)]


def test_a_robot_that_crashes_is_not_waited_for() -> None:
    log = Log(START)
    log.cycle(0, look_t=0.0, end_t=0.1, to=START[0], msg_id=1)
    log.cycle(1, look_t=0.0, end_t=0.2, to=START[1], msg_id=1)
    log.add("crash", 0.3, robot_id=2, pos=START[2], cause="plan", mid_move=False)
    log.cycle(0, look_t=0.4, end_t=0.5, to=START[0], msg_id=3)
    log.cycle(1, look_t=0.4, end_t=0.6, to=START[1], msg_id=3)
    assert metrics.epochs(log.events) == [(0.0, 0.3), (0.3, 0.6)]
    s = metrics.summarize(log.events)
    assert [r["crashed"] for r in s["robots"]] == [False, False, True]
    assert s["crashes"] == [{"robot_id": 2, "t_s": 0.3, "cause": "plan", "mid_move": False}]
    assert s["gathered"] is False
    assert s["gathering_point"] is None


def test_not_gathered_when_a_live_robot_is_elsewhere_at_the_end() -> None:
    log = gathered_log()
    log.events.pop()  # run_end
    log.cycle(1, look_t=1.5, end_t=1.6, to=[0.0, 0.0, 2.0], msg_id=7)
    s = metrics.summarize(log.events)
    assert s["gathered"] is False
    assert s["end_reason"] is None


def test_the_monitor_reports_a_robot_going_down_and_the_top_going_down() -> None:
    log = Log(START)
    log.cycle(0, look_t=0.1, end_t=0.2, to=[0.0, 0.0, 0.5], msg_id=1)  # the top robot goes down
    found = metrics.invariant_violations(log.events)
    kinds = sorted({v["kind"] for v in found})
    assert kinds == ["move_requested_downwards", "robot_height_decreased", "top_height_decreased"]
    assert all(v.get("robot_id", 0) == 0 for v in found)
    assert metrics.summarize(log.events)["invariant_violations"] == len(found)


def test_the_monitor_reads_the_top_from_served_snapshots() -> None:
    log = Log(START)
    log.add("look", 0.1, robot_id=1, msg_id=1, pos=START[1], snapshot=START)
    log.add("look", 0.2, robot_id=2, msg_id=1, pos=START[2], snapshot=[START[1], START[2], [0.0, 0.0, 0.9]])
    (v,) = metrics.invariant_violations(log.events)
    assert (v["kind"], v["at"], v["from_z"], v["to_z"]) == ("top_height_decreased", "snapshot", 1.0, 0.9)


def test_rounding_sized_height_changes_are_not_breaches() -> None:
    log = Log(START)
    log.cycle(1, look_t=0.1, end_t=0.2, to=[3.0, 0.0, -1e-12], msg_id=1)
    assert metrics.invariant_violations(log.events) == []


def test_looks_seeing_motion_counts_looks_inside_another_robots_move() -> None:
    log = Log(START)
    log.add("move_start", 0.1, robot_id=1, msg_id=2, **{"from": START[1]}, to=START[0], stop_at=START[0],
            requested_distance=3.2, actual_distance=3.2, truncated=False)  # fmt: skip
    log.look(0.2, 2, 1)  # robot 1 is mid-move
    log.look(0.3, 1, 9)  # its own move does not count
    log.add("move_end", 0.4, robot_id=1, msg_id=2, pos=START[0], distance=3.2)
    log.look(0.5, 2, 3)  # nobody moving
    assert metrics.looks_seeing_motion(log.events) == 1


def test_a_log_without_run_start_is_refused() -> None:
    with pytest.raises(ValueError, match="run_start"):
        metrics.summarize([{"seq": 0, "t_s": 0.0, "kind": "join", "robot_id": 0}])


@pytest.mark.parametrize("n", [2, 3, 10, 600, 1300])
@pytest.mark.parametrize("shape", ["ball", "far", "gathered", "line"])
def test_the_one_diameter_equals_brute_force_exactly(n: int, shape: str) -> None:
    import numpy as np

    from gather3d.geometry import diameter

    rng = np.random.default_rng(n)
    pts = rng.normal(size=(n, 3))
    if shape == "far":  # far from the origin: the Gram form loses digits, the result must not
        pts = pts * 1e-3 + 1e6
    elif shape == "gathered":
        pts[: n // 2] = pts[0]
    elif shape == "line":
        pts = np.outer(rng.uniform(size=n), [1.0, 2.0, 3.0])
    brute = float(np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2).max())
    assert diameter(pts) == brute
    assert diameter(pts[:1]) == 0.0
    assert diameter(np.repeat(pts[:1], 5, axis=0)) == 0.0


def test_looks_seeing_motion_matches_a_brute_force_count() -> None:
    import numpy as np

    rng = np.random.default_rng(4)
    log = Log([[float(k), 0.0, 0.0] for k in range(5)])
    moves = []
    for m in range(60):
        r = int(rng.integers(0, 5))
        a = float(rng.uniform(0.0, 10.0))
        b = a + float(rng.uniform(0.01, 1.0))
        moves.append((a, b, r, m))
    timeline = []
    for a, b, r, m in moves:
        timeline.append((a, "move_start", r, m))
        timeline.append((b, "move_end", r, m))
    looks = [(float(rng.uniform(0.0, 11.0)), int(rng.integers(0, 5))) for _ in range(200)]
    timeline += [(t, "look", r, 1000 + i) for i, (t, r) in enumerate(looks)]
    for t, kind, r, m in sorted(timeline):
        if kind == "look":
            log.look(t, r, m)
        elif kind == "move_start":
            log.add(kind, t, robot_id=r, msg_id=m, requested_distance=1.0, actual_distance=1.0, truncated=False,
                    **{"from": [0.0, 0.0, 0.0]}, to=[0.0, 0.0, 1.0], stop_at=[0.0, 0.0, 1.0])  # fmt: skip
        else:
            log.add(kind, t, robot_id=r, msg_id=m, pos=[0.0, 0.0, 1.0], distance=1.0)
    brute = sum(any(a < t < b and rr != r for a, b, rr, _ in moves) for t, r in looks)
    assert metrics.looks_seeing_motion(log.events) == brute
    assert 0 < brute < len(looks)


def test_the_gathering_time_is_given_only_when_the_run_ended_gathered() -> None:
    log = gathered_log()
    log.cycle(1, look_t=1.5, end_t=1.9, to=[0.0, 0.0, 2.0], msg_id=7)  # robot 1 leaves the point afterwards
    s = metrics.summarize(log.events)
    assert s["gathered"] is False
    assert s["gathered_t_s"] is None
    assert metrics.summarize(gathered_log().events)["gathered_t_s"] == 1.2


def _long_log(cycles: int) -> Any:
    """A run of 3 robots making ``cycles`` whole cycles, generated lazily (never held in memory)."""
    yield {"seq": 0, "t_s": 0.0, "kind": "run_start", "run_id": "r", "config": {}, "positions": START}
    seq = 1
    for c in range(cycles):
        r, t = c % 3, 0.01 * c
        pos = START[r]
        for kind, fields in (
            ("look", {"msg_id": 2 * c, "pos": pos, "snapshot": START}),
            (
                "decision",
                {"msg_id": 2 * c + 1, "look_msg_id": 2 * c, "case": "x", "destination": pos, "null_move": True},
            ),
            (
                "move_start",
                {
                    "msg_id": 2 * c + 1,
                    "from": pos,
                    "to": pos,
                    "stop_at": pos,
                    "requested_distance": 0.0,
                    "actual_distance": 0.0,
                    "truncated": False,
                },
            ),
            ("move_end", {"msg_id": 2 * c + 1, "pos": pos, "distance": 0.0}),
        ):
            yield {"seq": seq, "t_s": t, "kind": kind, "robot_id": r, **fields}
            seq += 1


def test_the_summary_is_one_streaming_pass_in_memory_independent_of_the_logs_length() -> None:
    import tracemalloc

    def peak(cycles: int) -> int:
        tracemalloc.start()
        s = metrics.summarize(_long_log(cycles))
        got = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert sum(s["cycles_per_robot"]) == cycles
        assert s["looks"] == cycles
        return got

    small, large = peak(2_000), peak(40_000)
    assert large < 1.5 * small + 100_000, (small, large)
