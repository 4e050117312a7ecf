"""The world's rules (world/model.py), driven with explicit times: no clock, no transport."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gather3d.config import CrashSpec, RunConfig
from gather3d.tolerance import REL_TOL
from world.model import Crash, Gathered, MoveEnd, Refused, WorldModel, contact_tolerance
from world.rules import move_length

LINE = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 5.0]])


def model(truncation: str = "rigid", *, delta: float = 1.0, seed: int = 0, positions=LINE, **kw) -> WorldModel:
    return WorldModel(positions, delta=delta, truncation=truncation, speed=2.0, seed=seed, **kw)


def move(m: WorldModel, robot_id: int, displacement, *, t_s: float, msg_id: int = 1):
    """Look then Move at ``t_s``, as a robot does (same msg ids), after bringing the model to t_s."""
    out = m.complete_due(t_s)
    m.look(robot_id, msg_id=msg_id, t_s=t_s)
    start = m.begin_move(robot_id, tuple(displacement), msg_id=msg_id + 1000, t_s=t_s, look_msg_id=msg_id)
    return start, out + m.complete_due(t_s)


def test_model_needs_no_transport_or_clock() -> None:
    code = (
        "import sys; sys.modules['zenoh'] = None; import world.model as m; "
        "assert 'time' not in vars(m) and 'zenoh' not in vars(m); print('ok')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert done.stdout.strip() == "ok", done.stderr


def test_interpolation_mid_move_and_end() -> None:
    m = model()
    start, _ = move(m, 0, (4.0, 0.0, 0.0), t_s=1.0)
    assert start.t_end_s == pytest.approx(3.0)  # 4 units at 2 units/s
    assert not start.truncated
    m.complete_due(2.0)
    np.testing.assert_allclose(m.positions_at(2.0)[0], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(m.positions_at(2.5)[0], [3.0, 0.0, 0.0])
    assert m.moving[0]
    out = m.complete_due(10.0)
    assert [type(o) for o in out] == [MoveEnd]
    (end,) = out
    assert end.t_s == pytest.approx(3.0)  # at its own due time, not at 10
    assert end.pos == (4.0, 0.0, 0.0)
    assert end.distance == pytest.approx(4.0)
    assert not m.moving[0]
    assert m.cycles.tolist() == [1, 0, 0]


def test_rigid_goes_the_whole_way() -> None:
    m = model("rigid", delta=0.5)
    start, _ = move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    assert start.actual_distance == pytest.approx(4.0)
    assert not start.truncated
    assert m.truncated_moves == 0


def test_min_truncation_stops_at_exactly_delta() -> None:
    m = model("min", delta=0.5)
    start, _ = move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    assert start.truncated
    assert start.requested_distance == pytest.approx(4.0)
    assert start.actual_distance == 0.5
    assert start.stop_at == pytest.approx((0.5, 0.0, 0.0))
    (end,) = m.complete_due(100.0)
    assert end.pos == pytest.approx((0.5, 0.0, 0.0))
    assert end.distance == pytest.approx(0.5)
    assert m.truncated_moves == 1


def test_random_truncation_really_truncates_within_bounds() -> None:
    m = model("random", delta=0.5, positions=np.array([[0.0, 0.0, 1.0]]))
    actual = []
    t = 0.0
    for i in range(200):
        start, _ = move(m, 0, (4.0, 0.0, 0.0), t_s=t, msg_id=2 * i)
        actual.append(start.actual_distance)
        t = start.t_end_s
    actual_arr = np.array(actual)
    assert np.all(actual_arr >= 0.5)
    assert np.all(actual_arr <= 4.0)
    assert np.mean(actual_arr < 4.0 - 1e-9) > 0.95  # truncated, not rigid
    assert np.std(actual_arr) > 0.5  # spread over [delta, full], not one value
    assert m.truncated_moves == sum(a < 4.0 for a in actual)


@pytest.mark.parametrize("truncation", ["random", "min"])
def test_short_moves_always_complete(truncation: str) -> None:
    m = model(truncation, delta=1.0)
    start, _ = move(m, 0, (0.6, 0.8, 0.0), t_s=0.0)  # length exactly 1.0 = delta
    assert not start.truncated
    (end,) = m.complete_due(5.0)
    assert end.pos == pytest.approx((0.6, 0.8, 0.0))


def test_null_move_completes_a_cycle_at_once() -> None:
    m = model()
    start, out = move(m, 2, (0.0, 0.0, 0.0), t_s=1.5)
    assert start.null_move
    assert start.t_end_s == 1.5
    ends = [o for o in out if isinstance(o, MoveEnd)]
    assert len(ends) == 1
    assert ends[0].null_move
    assert ends[0].distance == 0.0
    assert m.cycles.tolist() == [0, 0, 1]
    assert not m.moving.any()


def test_a_move_ending_near_a_static_robot_snaps_onto_it_exactly() -> None:
    m = model()
    tol = m.contact_tol
    target = LINE[1] + np.array([0.3 * tol, -0.2 * tol, 0.1 * tol])
    _, _ = move(m, 0, target - LINE[0], t_s=0.0)
    (end,) = m.complete_due(100.0)
    assert end.snapped
    assert end.pos == tuple(LINE[1])  # bitwise equal
    assert np.array_equal(m.positions_at(100.0)[0], m.positions_at(100.0)[1])


def test_a_move_ending_farther_than_the_tolerance_does_not_snap() -> None:
    m = model()
    target = LINE[1] + np.array([3.0 * m.contact_tol, 0.0, 0.0])
    move(m, 0, target - LINE[0], t_s=0.0)
    (end,) = m.complete_due(100.0)
    assert not end.snapped
    assert end.pos == tuple(target)


def test_snap_is_onto_the_static_robot_that_arrived_first() -> None:
    # Two robots head for "the same" point computed in different frames (1e-15 apart).
    positions = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [2.0, 0.0, 3.0]])
    m = model(positions=positions)
    p = np.array([2.0, 1.0, 1.0])
    q = p + np.array([1e-15, -1e-15, 0.0])
    move(m, 0, p - positions[0], t_s=0.0, msg_id=1)
    move(m, 1, q - positions[1], t_s=0.5, msg_id=3)
    first, second = m.complete_due(100.0)
    assert (first.robot_id, second.robot_id) == (0, 1)
    assert not first.snapped
    assert second.snapped
    assert second.pos == first.pos


def test_contact_tolerance_is_relative_to_the_initial_scale() -> None:
    assert contact_tolerance(LINE) == pytest.approx(REL_TOL * np.hypot(5.0, 10.0))
    assert contact_tolerance(LINE * 1000.0) == pytest.approx(1000.0 * contact_tolerance(LINE))


def test_crash_mid_move_stops_where_it_is_forever() -> None:
    m = model()
    move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    m.complete_due(1.0)
    (crash,) = [o for o in m.crash(0, t_s=1.0) if isinstance(o, Crash)]
    assert crash.mid_move
    assert crash.cause == "killed"
    assert crash.pos == pytest.approx((2.0, 0.0, 0.0))
    assert m.complete_due(50.0) == []  # no move end ever
    np.testing.assert_allclose(m.positions_at(50.0)[0], [2.0, 0.0, 0.0])
    assert not m.alive[0]
    assert m.cycles[0] == 0
    with pytest.raises(Refused) as err:
        m.look(0, msg_id=9, t_s=50.0)
    assert err.value.code == "crashed"
    with pytest.raises(Refused):
        m.begin_move(0, (1.0, 0.0, 0.0), msg_id=10, t_s=50.0, look_msg_id=9)
    assert m.crash(0, t_s=51.0) == []  # already crashed


def test_planned_crash_fires_at_its_time_mid_move() -> None:
    m = model(crashes=(CrashSpec(robot_id=0, at_s=1.5),))
    m.start(t_s=0.0)
    assert m.pending_crashes == 1
    move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    assert m.next_due_s() == 1.5
    out = m.complete_due(10.0)
    assert [type(o) for o in out] == [Crash]
    assert out[0].t_s == 1.5
    assert out[0].cause == "plan"
    assert out[0].pos == pytest.approx((3.0, 0.0, 0.0))
    assert m.pending_crashes == 0


def test_refusals_change_nothing() -> None:
    m = model()
    move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    before = m.positions_at(0.5)
    with pytest.raises(Refused) as err:
        m.begin_move(0, (1.0, 0.0, 0.0), msg_id=77, t_s=0.5, look_msg_id=1)
    assert err.value.code == "moving"
    with pytest.raises(Refused) as err:
        m.look(7, msg_id=1, t_s=0.5)
    assert err.value.code == "unknown_robot"
    np.testing.assert_array_equal(m.positions_at(0.5), before)
    (end,) = m.complete_due(10.0)
    assert end.msg_id == 1001


def test_actions_require_due_events_first_and_time_forward() -> None:
    m = model()
    move(m, 0, (4.0, 0.0, 0.0), t_s=0.0)
    with pytest.raises(RuntimeError):
        m.look(1, msg_id=5, t_s=3.0)  # the move ended at 2.0: complete_due first
    m.complete_due(3.0)
    with pytest.raises(ValueError, match="backwards"):
        m.complete_due(2.0)


def gather_all(m: WorldModel, point, *, t_s: float) -> float:
    """Move every live robot onto ``point`` one after another; returns the time all have arrived."""
    t = t_s
    for k in np.nonzero(m.alive)[0]:
        pos = m.positions_at(t)[k]
        if not np.array_equal(pos, point):
            start, _ = move(m, int(k), np.asarray(point) - pos, t_s=t, msg_id=10 * int(k) + 100)
            t = start.t_end_s
    m.complete_due(t)
    return t


def test_gathering_needs_a_null_cycle_of_every_live_robot_after_the_configuration_arose() -> None:
    m = model()
    top = tuple(LINE[2])
    t = gather_all(m, LINE[2], t_s=0.0)
    assert m.gathering_point() is None  # all at one point, but no robot has stayed yet
    _, out = move(m, 0, (0.0, 0.0, 0.0), t_s=t + 1, msg_id=500)
    _, out2 = move(m, 1, (0.0, 0.0, 0.0), t_s=t + 1, msg_id=502)
    assert not any(isinstance(o, Gathered) for o in out + out2)
    _, out3 = move(m, 2, (0.0, 0.0, 0.0), t_s=t + 2, msg_id=504)
    gathered = [o for o in out3 if isinstance(o, Gathered)]
    assert gathered == [Gathered(t_s=t + 2, point=top)]
    assert m.gathering_point() == top
    assert m.gathered_points == [top]
    _, again = move(m, 2, (0.0, 0.0, 0.0), t_s=t + 3, msg_id=506)
    assert not any(isinstance(o, Gathered) for o in again)  # once per point


def test_a_stay_decided_from_an_older_configuration_does_not_count() -> None:
    m = model()
    m.complete_due(0.0)
    # Robot 2 (the top) looks before the others arrive and stays only afterwards.
    m.look(2, msg_id=900, t_s=0.0)
    t = gather_all(m, LINE[2], t_s=0.0)
    for k in (0, 1):
        move(m, k, (0.0, 0.0, 0.0), t_s=t + 1, msg_id=600 + 2 * k)
    m.begin_move(2, (0.0, 0.0, 0.0), msg_id=901, t_s=t + 1, look_msg_id=900)
    assert not any(isinstance(o, Gathered) for o in m.complete_due(t + 1))
    assert m.gathering_point() is None
    _, out = move(m, 2, (0.0, 0.0, 0.0), t_s=t + 2, msg_id=910)
    assert any(isinstance(o, Gathered) for o in out)


def test_crashed_robots_elsewhere_do_not_block_gathering_and_after_gathering_crashes_arm() -> None:
    m = model(crashes=(CrashSpec(robot_id=2, at_s=0.25, after_gathering=True),))
    m.start(t_s=0.0)
    m.crash(1, t_s=0.0)
    t = gather_all(m, LINE[2], t_s=0.0)
    move(m, 0, (0.0, 0.0, 0.0), t_s=t + 1, msg_id=700)
    _, out = move(m, 2, (0.0, 0.0, 0.0), t_s=t + 1, msg_id=702)
    assert [o.point for o in out if isinstance(o, Gathered)] == [tuple(LINE[2])]
    assert m.next_due_s() == pytest.approx(t + 1.25)
    (crash,) = m.complete_due(t + 5)
    assert isinstance(crash, Crash)
    assert crash.robot_id == 2
    assert not crash.mid_move


def test_all_crashed_is_not_gathered() -> None:
    m = model()
    for k in range(3):
        m.crash(k, t_s=0.0)
    assert m.gathering_point() is None


def run_scripted(seed: int) -> tuple[list[object], list[list[float]]]:
    cfg = RunConfig(
        run_id="det",
        seed=seed,
        positions=tuple(map(tuple, LINE.tolist())),
        delta=0.5,
        truncation="random",
        crashes=(CrashSpec(robot_id=1, at_s=2.0),),
    )
    m = WorldModel.from_config(cfg)
    m.start(t_s=0.0)
    outcomes: list[object] = []
    snapshots: list[list[float]] = []
    t = 0.0
    for i in range(30):
        k = i % 3
        outcomes += m.complete_due(t)
        if m.alive[k] and not m.moving[k]:
            look = m.look(k, msg_id=i, t_s=t)
            snapshots.append(look.snapshot_in_world.ravel().tolist())
            outcomes.append(m.begin_move(k, (1.0, 2.0, 0.5), msg_id=i, t_s=t, look_msg_id=i))
        t += 0.3
    outcomes += m.complete_due(100.0)
    return outcomes, snapshots


def test_same_seed_same_world_and_another_seed_differs() -> None:
    a = run_scripted(7)
    assert a == run_scripted(7)
    assert a != run_scripted(8)


def test_snapshot_holds_every_robot_and_is_shuffled() -> None:
    m = model(positions=np.arange(30.0).reshape(10, 3))
    m.complete_due(0.0)
    orders = set()
    for i in range(10):
        look = m.look(0, msg_id=i, t_s=0.0)
        snap = look.snapshot_in_world
        assert sorted(map(tuple, snap.tolist())) == sorted(map(tuple, m.initial_positions.tolist()))
        orders.add(tuple(snap[:, 0].tolist()))
        assert look.pos_in_world == (0.0, 1.0, 2.0)
    assert len(orders) > 5


finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


@given(
    displacement=st.tuples(finite, finite, finite),
    truncation=st.sampled_from(["rigid", "random", "min"]),
    delta=st.floats(min_value=0.01, max_value=20.0),
    frac=st.floats(min_value=0.0, max_value=1.0),
    seed=st.integers(min_value=0, max_value=2**32),
)
def test_every_move_obeys_its_policy_and_moves_along_its_segment(
    displacement: tuple[float, float, float], truncation: str, delta: float, frac: float, seed: int
) -> None:
    m = model(truncation, delta=delta, seed=seed)
    start, done = move(m, 0, displacement, t_s=0.0)
    full = move_length(*displacement)  # the world's own length, the policy's input
    assert full == pytest.approx(math.hypot(*displacement), rel=1e-15)
    if start.null_move:
        assert [type(o) for o in done] == [MoveEnd]  # ended at once
        assert m.positions_at(1.0)[0].tolist() == LINE[0].tolist()
        return
    assert start.requested_distance == pytest.approx(full)
    if full <= delta or truncation == "rigid":
        assert start.actual_distance == full
        assert not start.truncated
    elif truncation == "min":
        assert start.actual_distance == delta
    else:
        assert delta <= start.actual_distance <= full
    assert start.t_end_s == pytest.approx(start.actual_distance / m.speed)
    t = frac * start.t_end_s
    if t < start.t_end_s:  # mid-move: nothing is due yet
        assert m.complete_due(t) == []
    here = m.positions_at(t)[0]
    travelled = float(np.linalg.norm(here - LINE[0]))
    assert travelled == pytest.approx(m.speed * t, abs=1e-9 * (1.0 + full))
    if full > 0.0:
        # On the ray towards the requested destination.
        np.testing.assert_allclose(here, LINE[0] + np.asarray(displacement) * (travelled / full), atol=1e-9)
    (end,) = [o for o in done + m.complete_due(start.t_end_s + 1.0) if isinstance(o, MoveEnd)]
    assert end.distance == pytest.approx(start.actual_distance, abs=1e-9 * (1.0 + full)) or end.snapped
