"""The robot loop against a scripted in-memory world (no sockets, no clock).

``FakeWorld`` holds ground truth and answers the robot through the same
``WorldLink`` seam the Zenoh link implements: Looks return positions relative
to the robot in world axes, shuffled; accepted moves complete at once (or
never, to exercise the move_end timeout); sleeps only advance a virtual clock.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from gather3d.config import ClockSpec, RobotSpec, RunConfig
from gather3d.frames import LocalFrame
from gather3d.rule import RULES, gathering3d
from robot_agent.agent import AgentTimeouts, RobotAgent
from robot_agent.clock import RobotClock, draw_frame, robot_frame_and_clock, robot_rng
from robot_agent.compute import plan_move
from robot_agent.link import Accepted, NoReply, Refusal, Snapshot


class FakeWorld:
    """Ground truth for a few robots; one FakeLink per robot talks to it."""

    def __init__(self, positions: list[list[float]], *, seed: int = 0) -> None:
        self.positions = np.array(positions, dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self.started = True
        self.crashed: set[int] = set()
        self.moves: list[tuple[int, tuple[float, float, float], str]] = []
        self.telemetry: list[dict[str, Any]] = []
        self.complete_moves = True
        self.scripted_look_replies: list[Any] = []
        self.scripted_move_replies: list[Any] = []
        self.speed = 1.0


class FakeLink:
    def __init__(self, world: FakeWorld, robot_id: int, *, max_looks: int = 20) -> None:
        self.world = world
        self.robot_id = robot_id
        self.max_looks = max_looks
        self.looks = 0
        self.virtual_time_s = 0.0
        self.ended: set[int] = set()
        self.start_waits = 0
        self._stop = False

    @property
    def stop_requested(self) -> bool:
        return self._stop

    def sleep(self, duration_s: float) -> None:
        assert duration_s >= 0.0
        self.virtual_time_s += duration_s
        if duration_s >= 3600.0:  # a crashed robot idles: end the test there
            self._stop = True

    def wait_start(self, timeout_s: float) -> bool:
        self.start_waits += 1
        if not self.world.started:
            self.virtual_time_s += timeout_s
        return self.world.started

    def look(self, *, msg_id: int, timeout_s: float) -> Any:
        self.looks += 1
        if self.looks > self.max_looks:
            self._stop = True
        if self.world.scripted_look_replies:
            return self.world.scripted_look_replies.pop(0)
        if self.robot_id in self.world.crashed:
            return Refusal(code="crashed", reason="robot crashed")
        if not self.world.started:
            self.world.started = self.looks >= 3  # the run starts while the robot keeps trying
            return Refusal(code="not_started", reason="the run has not started yet")
        rel = self.world.positions - self.world.positions[self.robot_id]
        return Snapshot(msg_id=msg_id, points_rel=self.world.rng.permutation(rel))

    def move(self, *, msg_id: int, look_msg_id: int, displacement: Any, case: str, timeout_s: float) -> Any:
        if self.world.scripted_move_replies:
            return self.world.scripted_move_replies.pop(0)
        self.world.moves.append((self.robot_id, displacement, case))
        if self.world.complete_moves:
            self.world.positions[self.robot_id] += np.asarray(displacement)
            self.ended.add(msg_id)
        return Accepted(msg_id=msg_id, duration_s=math.hypot(*displacement) / self.world.speed)

    def wait_move_end(self, *, msg_id: int, timeout_s: float) -> bool:
        if msg_id in self.ended:
            return True
        self.virtual_time_s += timeout_s
        return False

    def publish_decision(self, *, msg_id: int, look_msg_id: int, decision: dict[str, Any]) -> None:
        self.world.telemetry.append({"robot_id": self.robot_id, "msg_id": msg_id, "decision": decision})


def make_agent(world: FakeWorld, robot_id: int, *, seed: int = 7, max_looks: int = 20) -> tuple[RobotAgent, FakeLink]:
    config = RunConfig(run_id="t", seed=seed, positions=tuple(map(tuple, world.positions.tolist())), delta=0.1)
    frame, clock = robot_frame_and_clock(RobotSpec.for_robot(config, robot_id))
    link = FakeLink(world, robot_id, max_looks=max_looks)
    agent = RobotAgent(robot_id, frame=frame, clock=clock, rule=gathering3d, link=link)
    return agent, link


UNIQUE_TOP = [[0.3, -0.2, 1.0], [1.0, 0.0, -1.0], [-1.0, 0.5, -2.0], [0.0, -1.0, -1.5]]


def test_a_robot_below_the_unique_top_goes_exactly_to_it() -> None:
    world = FakeWorld(UNIQUE_TOP)
    agent, _ = make_agent(world, 2)
    assert agent.cycle()
    robot_id, disp, case = world.moves[0]
    assert (robot_id, case) == (2, "to_unique_top")
    np.testing.assert_allclose(world.positions[2], UNIQUE_TOP[0], atol=1e-12)
    assert not np.allclose(disp, 0.0)


def test_the_unique_top_sends_an_exact_null_move_and_does_not_wait() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.complete_moves = False  # a wait for move_end would time out and be counted
    agent, _ = make_agent(world, 0)
    assert agent.cycle()
    assert world.moves == [(0, (0.0, 0.0, 0.0), "stay_unique_top")]
    assert agent.stats.null_moves == 1
    assert agent.stats.move_end_timeouts == 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_the_displacement_in_world_axes_does_not_depend_on_the_robots_frame(seed: int) -> None:
    # Two robots on top: the climber's peak T is a world point, whatever its frame.
    rel = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 0.5, -3.0]])
    frame = LocalFrame.random(np.random.default_rng(seed), unit_range=(0.1, 10.0))
    plan = plan_move(rel, frame=frame, rule=gathering3d)
    in_world = plan_move(rel, frame=LocalFrame(), rule=gathering3d)
    np.testing.assert_allclose(plan.displacement_in_world, in_world.displacement_in_world, atol=1e-9)
    np.testing.assert_allclose(in_world.displacement_in_world, [1.0, 0.0, math.sqrt(3.0)], atol=1e-12)


def test_a_snapshot_without_the_robot_at_the_origin_still_decides_from_the_origin() -> None:
    plan = plan_move(np.array([[1.0, 0.0, 2.0]]), frame=LocalFrame(), rule=gathering3d)
    np.testing.assert_allclose(plan.displacement_in_world, [1.0, 0.0, 2.0])


def test_a_swarm_of_fake_robots_gathers_at_the_unique_top() -> None:
    world = FakeWorld(UNIQUE_TOP, seed=3)
    agents = [make_agent(world, k)[0] for k in range(len(UNIQUE_TOP))]
    for _ in range(3):
        for agent in agents:
            agent.cycle()
    np.testing.assert_allclose(world.positions, np.tile(UNIQUE_TOP[0], (4, 1)), atol=1e-9)
    # Telemetry is in world axes at the robot: robot 1's destination is the top minus its start.
    first = next(t for t in world.telemetry if t["robot_id"] == 1)
    np.testing.assert_allclose(first["decision"]["destination"], np.subtract(UNIQUE_TOP[0], UNIQUE_TOP[1]), atol=1e-9)


def test_crashed_stops_cycling_for_good_and_idles_until_stopped() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.crashed.add(1)
    agent, link = make_agent(world, 1, max_looks=50)
    stats = agent.run()
    assert stats.crashed
    assert link.looks == 1  # it never looked again
    assert world.moves == []


def test_a_refused_move_or_a_silent_world_is_retried_after_a_pause() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.scripted_look_replies = [NoReply("timeout")]
    world.scripted_move_replies = [Refusal(code="moving", reason="already moving")]
    agent, link = make_agent(world, 3)
    assert not agent.cycle()  # no snapshot
    assert not agent.cycle()  # move refused
    assert agent.cycle()
    assert (agent.stats.no_replies, agent.stats.refusals, agent.stats.cycles) == (1, 1, 1)
    np.testing.assert_allclose(world.positions[3], UNIQUE_TOP[0], atol=1e-12)
    assert link.virtual_time_s >= 2 * agent.timeouts.retry_s


def test_a_lost_move_end_times_out_by_the_moves_length_and_the_loop_goes_on() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.complete_moves = False
    agent, link = make_agent(world, 1)
    agent.timeouts = AgentTimeouts(move_end_margin_s=0.5)
    before = link.virtual_time_s
    assert agent.cycle()
    length = float(np.linalg.norm(np.subtract(UNIQUE_TOP[0], UNIQUE_TOP[1])))
    assert agent.stats.move_end_timeouts == 1
    assert link.virtual_time_s - before >= 2.0 * length / world.speed + 0.5


def test_the_move_end_timeout_comes_from_the_worlds_ack_not_from_a_speed_the_robot_knows() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.complete_moves = False
    world.speed = 0.01  # a slow world: the ack says the move takes long, the robot waits accordingly
    agent, link = make_agent(world, 1)
    agent.timeouts = AgentTimeouts(move_end_margin_s=0.5)
    assert agent.cycle()
    length = float(np.linalg.norm(np.subtract(UNIQUE_TOP[0], UNIQUE_TOP[1])))
    assert link.virtual_time_s >= 2.0 * length / 0.01


def test_a_missed_start_is_learned_from_not_started_refusals() -> None:
    world = FakeWorld(UNIQUE_TOP)
    world.started = False
    agent, link = make_agent(world, 0, max_looks=6)
    stats = agent.run()
    assert stats.refusals == 3  # three Looks before the start, each followed by a wait for it
    assert link.start_waits == 4  # once at first, then after each not_started
    assert stats.cycles >= 3


def test_run_waits_for_start_then_cycles_until_stop() -> None:
    world = FakeWorld(UNIQUE_TOP)
    agent, link = make_agent(world, 0, max_looks=5)
    stats = agent.run()
    assert link.stop_requested
    assert stats.cycles == 5  # the fifth look completes its cycle; the sixth asks to stop
    assert stats.null_moves == 5


def test_the_clock_and_frame_come_from_the_robots_own_seed_in_order() -> None:
    config = RunConfig(run_id="t", seed=11, positions=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), delta=0.1, clock=ClockSpec())
    spec = RobotSpec.for_robot(config, 0)
    assert spec.rng_seed == (11, 0)
    draws = []
    for _ in range(2):
        rng = robot_rng(spec)
        frame = draw_frame(rng, spec)
        clock = RobotClock(rng, config.clock)
        draws.append((frame, clock.drift, clock.look_to_compute_s(), clock.idle_s()))
    assert draws[0] == draws[1]
    other = RobotSpec.for_robot(config, 1)
    assert draw_frame(robot_rng(other), other) != draws[0][0]
    lo, hi = config.clock.drift
    assert lo <= draws[0][1] <= hi


def test_every_registered_rule_runs_in_the_loop() -> None:
    for name, rule in RULES.items():
        plan = plan_move(np.array(UNIQUE_TOP) - UNIQUE_TOP[1], frame=LocalFrame(yaw_rad=1.0), rule=rule)
        np.testing.assert_allclose(plan.displacement_in_world, np.subtract(UNIQUE_TOP[0], UNIQUE_TOP[1]), err_msg=name)


def test_the_robot_process_refuses_a_bad_spec_in_one_line(tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    from robot_agent.__main__ import main

    missing = ["--spec", str(tmp_path / "none.json"), "--connect", "tcp/127.0.0.1:9"]
    assert main(missing) == 2
    assert capsys.readouterr().err.strip() == f"robot_agent: error: no robot spec at {tmp_path / 'none.json'}"
    (tmp_path / "spec.json").write_text('{"run_id": "t", "robot_id": 0, "rng_seed": [0, 0], "positions": []}')
    assert main(["--spec", str(tmp_path / "spec.json"), "--connect", "tcp/127.0.0.1:9"]) == 2
    assert "unknown robot spec field(s): positions" in capsys.readouterr().err


def test_a_robot_spec_holds_nothing_but_the_robots_own_share() -> None:
    config = RunConfig(run_id="t", seed=5, positions=((0.0, 0.0, 0.0), (3.0, 1.0, 2.0)), delta=0.1)
    data = RobotSpec.for_robot(config, 1).to_dict()
    assert set(data) == {"run_id", "robot_id", "rng_seed", "algorithm", "unit_range", "clock", "lease_s"}
    assert data["rng_seed"] == [5, 1]
    assert data["lease_s"] == 2.5  # a quarter of the run's unreachable_s (10 s by default)
    assert RobotSpec.from_dict(data) == RobotSpec.for_robot(config, 1)


def test_the_clock_draws_in_batches_exactly_the_waits_it_drew_one_at_a_time() -> None:
    from gather3d.config import ClockSpec
    from robot_agent.clock import DRAW_BATCH, RobotClock

    spec = ClockSpec()
    clock = RobotClock(np.random.default_rng([7, 3]), spec)
    rng = np.random.default_rng([7, 3])
    drift = float(rng.uniform(*spec.drift))
    assert clock.drift == drift
    asks = [clock.look_to_compute_s, clock.compute_to_move_s, clock.idle_s]
    spans = [spec.look_to_compute_s, spec.compute_to_move_s, spec.idle_s]
    for k in range(3 * DRAW_BATCH + 5):  # across refills
        assert asks[k % 3]() == drift * float(rng.uniform(*spans[k % 3])), k
