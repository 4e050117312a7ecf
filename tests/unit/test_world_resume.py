"""A world's state rebuilt from its event log (world/resume.py) equals the state of the world that wrote it.

Real logs: the sim engine drives the world's own core, and every few Looks
the test copies the log as it is on disk and the model's whole state (a
world killed there); the model rebuilt from each copy must be that state,
field for field, random generators included. The readers' replay
(gather3d/replay.py) agrees on positions and motions. A resumed core
(``resume_core``) processes what fell due while it was down before it logs
``world_restarted``, and goes on serving.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from sim_fixtures import make_config

import sim.engine
from gather3d.config import CrashSpec, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, EventLogWriter, check_log, cut_torn_tail, read_events
from gather3d.replay import SnapshotReplay
from sim.run import run_sim
from world.core import WorldCore
from world.model import Look, MoveStart, WorldModel
from world.resume import rebuild, resume_core


def model_state(m: WorldModel) -> dict[str, Any]:
    """Everything a world's model holds, as comparable values."""
    arrays = ("_pos", "_stop", "_t0", "_t1", "_moving", "_move_msg", "_move_null", "_move_look_epoch", "_alive",
              "_joined", "_cycles", "_null_epoch")  # fmt: skip
    state: dict[str, Any] = {name: getattr(m, name).tolist() for name in arrays}
    state.update(
        epoch=m._epoch,
        open_looks={k: (v.msg_id, v.epoch, v.pos_in_world) for k, v in m._open_look.items()},
        plan=sorted((c.robot_id, c.at_s, c.after_gathering) for c in m._plan),
        armed=list(m._armed),
        gathered=m.gathered_points,
        first_gathered=m._first_gathered_t,
        truncated=m.truncated_moves,
        live=m.live_count,
        started=m.started,
        trunc_rng=m._trunc_rng.bit_generator.state,
        shuffle_rng=m._shuffle_rng.bit_generator.state,
    )
    return state


def crash_config() -> RunConfig:
    crashes = (CrashSpec(robot_id=2, at_s=0.3), CrashSpec(robot_id=5, at_s=0.05, after_gathering=True))
    return make_config(scenario="cocircular-top", n=8, truncation="random", crashes=crashes, delta=0.05)


def test_the_model_rebuilt_from_a_log_cut_anywhere_is_the_world_that_wrote_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sim.engine, "PROGRESS_EVERY", 23)
    cuts: list[tuple[Path, dict[str, Any], float]] = []

    def cut(engine: sim.engine.SimEngine) -> None:
        engine.core.flush_log()
        copy = tmp_path / f"cut-{len(cuts)}.msgpack"
        shutil.copyfile(engine.out_dir / EVENTS_FILE, copy)
        cuts.append((copy, model_state(engine.model), engine.model.now_s))

    out = tmp_path / "run"
    out.mkdir()
    config = crash_config()
    run_sim(config, out_dir=out, write_summary=False, progress=cut)
    assert len(cuts) >= 5
    kinds = {e["kind"] for e in read_events(out / EVENTS_FILE)}
    assert {"crash", "gathered"} <= kinds
    for path, expected, now_s in cuts:
        state = rebuild(config, read_events(path))
        assert model_state(state.model) == expected, path.name
        assert state.last_m == now_s
    truncated_moves = [e for e in read_events(out / EVENTS_FILE) if e["kind"] == "move_start" and e["truncated"]]
    assert truncated_moves  # random truncation drew: the generator's position was really checked


def test_the_rebuilt_positions_and_motions_are_the_readers_replay(tmp_path: Path) -> None:
    config = make_config(scenario="ball", n=7, truncation="min", seed=9)
    run_sim(config, out_dir=tmp_path, write_summary=False)
    events = [e for e in read_events(tmp_path / EVENTS_FILE) if e["kind"] != "run_end"]
    # Cut in the middle of the moves: some robots are moving there.
    middle = next(i for i, e in enumerate(events) if e["kind"] == "move_start" and i > len(events) // 2) + 1
    state = rebuild(config, events[:middle])
    replay = SnapshotReplay(config.positions)
    for e in events[:middle]:
        replay.apply(e)
    assert state.model.moving.any()
    assert np.array_equal(state.model.moving, replay.moving)
    assert np.array_equal(state.model.positions_at(state.last_m), replay.positions_at(state.last_m))


def test_a_log_that_is_not_this_models_is_refused_naming_the_event(tmp_path: Path) -> None:
    config = make_config(n=6, truncation="random")
    run_sim(config, out_dir=tmp_path, write_summary=False)
    events = list(read_events(tmp_path / EVENTS_FILE))
    with pytest.raises(ConfigError, match="run_end"):
        rebuild(config, events)
    body = events[:-1]
    other = RunConfig.from_dict({**config.to_dict(), "seed": config.seed + 1})
    with pytest.raises(ConfigError, match="another configuration"):
        rebuild(other, body)
    moved = next(i for i, e in enumerate(body) if e["kind"] == "move_end")
    with pytest.raises(ConfigError, match="lacks the model's MoveEnd"):
        rebuild(config, body[:moved] + body[moved + 1 :])
    forged = [dict(e) for e in body]
    forged[moved]["pos"] = [9.0, 9.0, 9.0]
    with pytest.raises(ConfigError, match=f"seq {moved}: the log's move_end"):
        rebuild(config, forged)


class Recorder:
    """A :class:`world.core.Sink` that keeps the move ends published."""

    live = False

    def __init__(self) -> None:
        self.move_ends: list[tuple[int, int, bool]] = []

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        self.move_ends.append((robot_id, msg_id, crashed))

    def control(self, command: str) -> None:
        pass

    def event(self, event: dict[str, Any]) -> None:
        pass


class FakeClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_a_resumed_world_ends_the_moves_due_while_it_was_down_then_serves(tmp_path: Path) -> None:
    config = RunConfig.from_dict(
        {**make_config(n=3, scenario="ball", seed=4).to_dict(), "speed": 1.0, "truncation": "rigid"}
    )
    mono, wall = FakeClock(100.0), FakeClock(1.7e9)
    first = WorldCore(config, out_dir=tmp_path, sink=Recorder(), clock=mono, log_in_thread=False, wall_clock=wall)
    for k in range(3):
        first.on_robot_token(k, present=True)
    first.control("start")
    mono.t += 0.5
    wall.t += 0.5
    seen = first.look(0, 1)
    assert isinstance(seen, Look)
    start = first.move(0, msg_id=2, look_msg_id=1, displacement=(0.3, 0.0, 0.0), case="test")
    assert isinstance(start, MoveStart)
    assert start.t_end_s - start.t_s == pytest.approx(0.3)
    assert isinstance(first.look(1, 1), Look)  # robot 1's Look is open when the world dies
    first.flush_log()  # the world dies here (no run_end); its model is what the new one must rebuild
    first._log.close()  # what the kernel does for a killed process: the file closed, nothing more written
    before = model_state(first.model)
    path = tmp_path / EVENTS_FILE
    whole = path.read_bytes()
    path.write_bytes(whole + msgpack.packb([6, 0.9, 1, 3, [0.0, 0.0, 0.0]])[:7])  # killed mid-record

    wall.t += 2.0  # two seconds without a world: robot 0's move ended in between
    sink = Recorder()
    second = resume_core(config, out_dir=tmp_path, sink=sink, clock=FakeClock(5.0), wall_clock=wall)
    second.flush_log()
    events = list(read_events(tmp_path / EVENTS_FILE))
    assert [e["seq"] for e in events] == list(range(len(events)))
    end, restarted = events[-2], events[-1]
    assert end["kind"] == "move_end"
    assert end["robot_id"] == 0
    assert end["t_s"] == pytest.approx(0.5 + 0.3)  # at its own time, inside the down time
    assert restarted["kind"] == "world_restarted"
    assert (restarted["restart"], restarted["torn_bytes"]) == (1, 7)
    assert restarted["t_s"] == pytest.approx(2.5)
    assert restarted["down_s"] == pytest.approx(2.0)
    assert sink.move_ends == [(0, 2, False)]
    after = model_state(second.model)
    moved = {"_pos", "_stop", "_moving", "_move_msg", "_cycles", "_null_epoch", "epoch"}
    assert {k: v for k, v in after.items() if k not in moved} == {k: v for k, v in before.items() if k not in moved}
    # Robot 1 answers the Look it made before the world died: the new world knows it.
    again = second.move(1, msg_id=2, look_msg_id=1, displacement=(0.0, 0.0, 0.0), case="stay")
    assert isinstance(again, MoveStart)
    assert again.null_move
    second.shutdown()
    events = list(read_events(tmp_path / EVENTS_FILE))
    assert events[-1]["kind"] == "run_end"
    assert events[-1]["cycles"] == [1, 1, 0]


def sim_log(tmp_path: Path) -> tuple[RunConfig, Path]:
    config = make_config(n=5, truncation="random", seed=7)
    run_sim(config, out_dir=tmp_path, write_summary=False)
    return config, tmp_path / EVENTS_FILE


def test_a_torn_last_record_is_found_reported_and_cut_away(tmp_path: Path) -> None:
    _, path = sim_log(tmp_path)
    whole = path.read_bytes()
    count = sum(1 for _ in read_events(path))
    path.write_bytes(whole[:-9])  # killed in the middle of writing run_end
    tail = check_log(path)
    assert tail.events == count - 1
    assert tail.whole_bytes + tail.torn_bytes == len(whole) - 9
    assert tail.torn_bytes > 0
    assert cut_torn_tail(path) == tail
    assert path.read_bytes() == whole[: tail.whole_bytes]
    with EventLogWriter(path) as w:  # appending now gives a whole log again
        w.write("gathered", t_s=9.0, point=[0.0, 0.0, 0.0])
    events = list(read_events(path))
    assert [e["seq"] for e in events] == list(range(count))
    assert events[-1]["kind"] == "gathered"
    assert check_log(path).torn_bytes == 0


def test_damage_in_the_middle_is_refused_and_nothing_is_cut(tmp_path: Path) -> None:
    _, path = sim_log(tmp_path)
    data = bytearray(path.read_bytes())
    with path.open("rb") as f:  # where each record starts
        unpacker = msgpack.Unpacker(f)
        starts = []
        while True:
            starts.append(unpacker.tell())
            try:
                unpacker.unpack()
            except msgpack.OutOfData:
                break
    data[starts[len(starts) // 2]] = 0xC1  # a byte msgpack never uses, at a record's start
    path.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match=r"record \d+ \(byte \d+\).*damaged before its end"):
        cut_torn_tail(path)
    assert path.read_bytes() == bytes(data)


def test_an_unreadable_tail_longer_than_a_record_is_refused(tmp_path: Path) -> None:
    _, path = sim_log(tmp_path)
    whole = path.read_bytes()
    # A str32 header announcing 3 MB, then 2 MB: no writer tears this much off one record.
    path.write_bytes(whole + b"\xdb\x00\x30\x00\x00" + b"x" * (2 * 1024 * 1024))
    with pytest.raises(ConfigError, match="too long for one torn record"):
        cut_torn_tail(path)
    assert len(path.read_bytes()) > len(whole)
