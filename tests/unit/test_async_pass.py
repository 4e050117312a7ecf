"""The async scheduler's compiled pass (sim/async_pass.py) against its interpreted loop: the same run.

The pass writes the order of the world's and the robots' steps a second time
(its arithmetic is the shared one), so every run here is made twice, by the
compiled pass and by the interpreted loop (the robot loop's generator, the
world core, the event writer), and the two event logs must be the same
bytes; the engine's counters, clock and the model's final state too.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gather3d.config import CrashSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events
from sim.compiled_async import compiled_async_pass
from sim.engine import SimEngine
from sim.run import run_sim
from sim.schedulers import AsyncScheduler
from tests.sim_fixtures import make_config

pytestmark = pytest.mark.skipif(compiled_async_pass() is None, reason="numba is not installed: no compiled pass")


def _run(config: RunConfig, out: Path, *, compiled: bool, **engine_kw: Any) -> tuple[SimEngine, str, list[int]]:
    out.mkdir()
    engine = SimEngine(config, out_dir=out, **engine_kw)
    seen: list[int] = []
    engine.on_progress = lambda e: seen.append(e.stats.looks)
    engine.start()
    reason = AsyncScheduler(config, compiled=compiled).drive(engine)
    engine.stop(reason)
    return engine, reason, seen


CASES = {
    "cocircular top, rigid": (dict(n=8), {}, {}),
    "ball of 10, min, long": (
        dict(scenario="ball", n=10, truncation="min", delta=0.001), {}, dict(max_cycles_per_robot=400),
    ),
    "ball of 60, random": (dict(scenario="ball", n=60, truncation="random"), {}, dict(max_cycles_per_robot=60)),
    "crashes at times and after gathering": (
        dict(scenario="ball", n=20, truncation="random",
             crashes=(CrashSpec(robot_id=0, at_s=0.01), CrashSpec(robot_id=1, at_s=0.05),
                      CrashSpec(robot_id=2, at_s=0.0, after_gathering=True))),
        {}, {},
    ),
    "a time limit mid-run": (dict(n=12, truncation="min"), dict(time_limit_s=0.5), {}),
    "past gathering to the time limit": (dict(n=9), dict(time_limit_s=3.0), dict(until_gathered=False)),
    "every robot crashes": (
        dict(n=5, crashes=tuple(CrashSpec(robot_id=k, at_s=0.02 * (k + 1)) for k in range(5))), {}, {},
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", list(CASES))
def test_the_compiled_pass_writes_the_interpreted_runs_log_byte_for_byte(name: str, tmp_path: Path) -> None:
    config_kw, replace_kw, engine_kw = CASES[name]
    config = dataclasses.replace(make_config(**config_kw), **replace_kw)
    fast, fast_reason, fast_progress = _run(config, tmp_path / "compiled", compiled=True, **engine_kw)
    slow, slow_reason, slow_progress = _run(config, tmp_path / "interpreted", compiled=False, **engine_kw)
    assert fast.stats.extra["async_driver"] == "compiled"
    assert slow.stats.extra["async_driver"] == "interpreted"
    fast_log = (tmp_path / "compiled" / EVENTS_FILE).read_bytes()
    slow_log = (tmp_path / "interpreted" / EVENTS_FILE).read_bytes()
    assert fast_log == slow_log, name
    assert fast_reason == slow_reason
    assert (fast.stats.looks, fast.stats.moves, fast.stats.refusals) == (
        slow.stats.looks, slow.stats.moves, slow.stats.refusals)  # fmt: skip
    assert fast_progress == slow_progress  # the progress callback, every PROGRESS_EVERY Looks
    assert fast.clock.t_s == slow.clock.t_s
    assert fast.core.rejected == slow.core.rejected
    assert fast.live_robots() == slow.live_robots()
    for attr in ("alive", "cycles", "moving"):
        assert np.array_equal(getattr(fast.model, attr), getattr(slow.model, attr)), attr
    assert np.array_equal(fast.model.positions_at(fast.clock.t_s), slow.model.positions_at(slow.clock.t_s))
    assert fast.model.gathered_points == slow.model.gathered_points
    assert fast.model.pending_crashes == slow.model.pending_crashes


def test_a_long_run_exercises_every_return_to_python(tmp_path: Path) -> None:
    """More records than the buffer holds, more waits than a clock's first batch, and progress."""
    config = make_config(scenario="ball", n=10, truncation="min", delta=0.001)
    engine, _, progress = _run(config, tmp_path / "run", compiled=True, max_cycles_per_robot=400)
    events = sum(1 for _ in read_events(tmp_path / "run" / EVENTS_FILE))
    assert events > 8192  # the record buffer's rows: the pass returned to have them written
    assert engine.stats.moves / config.n_robots > 256 // 3  # each robot drew past its clock's first batch
    assert len(progress) == engine.stats.looks // 500


def test_telemetry_and_other_rules_run_interpreted(tmp_path: Path) -> None:
    config = make_config(n=6)
    result = run_sim(config, out_dir=tmp_path, record_telemetry=True)
    assert result.stats.extra["async_driver"] == "interpreted"  # the pass keeps no decisions
    assert result.telemetry


def test_a_run_interrupted_from_its_progress_call_ends_a_whole_log(tmp_path: Path) -> None:
    """Ctrl-C reaches the compiled run when the pass returns to Python (here: raised by the progress
    call): the records it made are written, ``run_end`` closes the log, and it is the log that the
    interpreted loop, interrupted at the same progress call, writes."""
    config = make_config(scenario="ball", n=10, truncation="min", delta=0.001)
    logs = []
    for compiled in (True, False):
        out = tmp_path / ("compiled" if compiled else "interpreted")
        out.mkdir()
        engine = SimEngine(config, out_dir=out, max_cycles_per_robot=400)
        calls = []

        def interrupt(e: SimEngine, calls: list[int] = calls) -> None:
            calls.append(e.stats.looks)
            if len(calls) == 2:
                raise KeyboardInterrupt

        engine.on_progress = interrupt
        engine.start()
        with pytest.raises(KeyboardInterrupt):
            AsyncScheduler(config, compiled=compiled).drive(engine)
        engine.stop("stopped")
        events = list(read_events(out / EVENTS_FILE))
        assert events[-1]["kind"] == "run_end"
        assert sum(e["kind"] == "look" for e in events) == 1000
        logs.append((out / EVENTS_FILE).read_bytes())
    assert logs[0] == logs[1]


def _random_case(seed: int) -> tuple[RunConfig, dict[str, Any]]:
    """A seeded mix: scenario, size, truncation, delta, crashes at times or after gathering, time limit."""
    rng = np.random.default_rng([seed, 0xA5])
    scenario = str(rng.choice(["ball", "cocircular-top", "unique-top", "two-top", "cube"]))
    n = 8 if scenario == "cube" else int(rng.integers(5, 25))  # the cube has 8; the others take 5 or more
    crashes = tuple(
        CrashSpec(robot_id=int(rng.integers(n)), at_s=float(rng.uniform(0.0, 0.3)),
                  after_gathering=bool(rng.random() < 0.3))
        for _ in range(int(rng.integers(0, 4)))
    )  # fmt: skip
    config = make_config(
        scenario=scenario,
        n=n,
        seed=seed,
        truncation=str(rng.choice(["rigid", "min", "random"])),
        delta=float(rng.choice([0.01, 0.05, 0.3])),
        crashes=crashes,
    )
    config = dataclasses.replace(config, time_limit_s=float(rng.choice([0.2, 2.0, 30.0])))
    return config, dict(max_cycles_per_robot=int(rng.integers(5, 80)), until_gathered=bool(rng.random() < 0.8))


@pytest.mark.parametrize("seed", range(24))
def test_seeded_runs_of_every_kind_give_the_same_log_both_ways(seed: int, tmp_path: Path) -> None:
    config, engine_kw = _random_case(seed)
    fast, fast_reason, _ = _run(config, tmp_path / "compiled", compiled=True, **engine_kw)
    _, slow_reason, _ = _run(config, tmp_path / "interpreted", compiled=False, **engine_kw)
    assert fast.stats.extra["async_driver"] == "compiled"
    assert (tmp_path / "compiled" / EVENTS_FILE).read_bytes() == (tmp_path / "interpreted" / EVENTS_FILE).read_bytes()
    assert fast_reason == slow_reason
