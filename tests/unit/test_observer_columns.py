"""Rows sent as columns (observer.columns) read back as rr.log would have written them, in few chunks."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import rerun as rr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_fixtures import make_config, rrd_rows, simulate

from observer.columns import ColumnBuffer
from observer.rebuild import rebuild_recording


def _chunks(path: Path, entity: str) -> int:
    from rerun.chunk import RrdReader

    return sum(1 for c in RrdReader(path).stream().to_chunks() if c.entity_path == entity)


def _write(path: Path, rows: list[dict[str, object]], *, columns: bool, max_rows: int = 4096) -> int:
    """``rows`` logged to ``/a`` (Points3D) either with rr.log or through a ColumnBuffer; the chunks sent."""
    rec = rr.RecordingStream("test", recording_id="columns")
    rec.save(path)
    buffer = ColumnBuffer(rec, max_rows=max_rows)
    for k, fields in enumerate(rows):
        if columns:
            buffer.add("a", rr.Points3D, seq=k, t_s=k * 0.5, **fields)
        else:
            rec.set_time("seq", sequence=k)
            rec.set_time("time", duration=k * 0.5)
            rec.log("a", rr.Points3D.from_fields(**fields))  # type: ignore[arg-type]
    buffer.send_all()
    rec.flush()
    rec.disconnect()
    return buffer.chunks_sent


def test_columns_hold_what_rr_log_writes_row_by_row(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rows: list[dict[str, object]] = []
    for k in range(50):
        n = 1 + k % 4
        row: dict[str, object] = {"positions": rng.random((n, 3)).astype(np.float32)}
        if k % 7 == 3:  # a row with other fields in the middle: the order of the rows is kept
            row = {"labels": [f"p{k}"] * n}
        elif k % 2:
            row["labels"] = [f"r{k}.{i}" for i in range(n)]
        rows.append(row)
    by_log, by_columns = tmp_path / "log.rrd", tmp_path / "columns.rrd"
    _write(by_log, rows, columns=False)
    _write(by_columns, rows, columns=True)
    for component in ("Points3D:positions", "Points3D:labels"):
        for timeline in ("seq", "time"):
            expected = rrd_rows(by_log, "/a", component, timeline=timeline)
            assert expected, component
            assert rrd_rows(by_columns, "/a", component, timeline=timeline) == expected


def test_an_entitys_rows_go_in_chunks_of_max_rows(tmp_path: Path) -> None:
    rows: list[dict[str, object]] = [{"positions": np.full((3, 3), k, dtype=np.float32)} for k in range(1000)]
    sent = _write(tmp_path / "a.rrd", rows, columns=True, max_rows=300)
    assert sent == 4  # 300, 300, 300, 100
    assert _chunks(tmp_path / "a.rrd", "/a") == 4
    assert [seq for seq, _ in rrd_rows(tmp_path / "a.rrd", "/a", "Points3D:positions")] == list(range(1000))


def test_rows_older_than_max_age_are_sent(tmp_path: Path) -> None:
    now = [0.0]
    rec = rr.RecordingStream("test", recording_id="age")
    rec.save(tmp_path / "age.rrd")
    buffer = ColumnBuffer(rec, max_age_s=1.0, clock=lambda: now[0])
    buffer.add("a", rr.Scalars, seq=None, t_s=0.0, scalars=np.array([1.0]))
    now[0] = 0.9
    buffer.send_due()
    assert buffer.chunks_sent == 0
    now[0] = 1.0
    buffer.send_due()
    assert buffer.chunks_sent == 1
    now[0] = 5.0
    buffer.send_due()  # nothing left to send
    assert buffer.chunks_sent == 1
    rec.disconnect()


def test_a_long_runs_recording_has_few_chunks(tmp_path: Path) -> None:
    """The open file sink keeps metadata per chunk: a rebuilt recording's frames and decisions are
    written a few thousand rows a chunk, not one chunk per entity per batcher tick."""
    sim = simulate(tmp_path, make_config(scenario="ball", n=30, seed=5, truncation="min", delta=1e-6))
    rebuild_recording(sim.run_dir)
    path = sim.run_dir / "recording.rrd"
    frames = len(rrd_rows(path, "/world/robots", "Points3D:positions"))
    decisions = len(rrd_rows(path, "/world/decision/points", "Points3D:positions"))
    assert frames > 2000, frames
    assert decisions > 1000, decisions
    # At least a thousand rows a chunk (rr.log at its 0.2 s tick: one or two hundred in this rebuild).
    assert _chunks(path, "/world/robots") <= frames // 1000
    assert _chunks(path, "/world/decision/points") <= decisions // 1000


def test_a_full_buffer_sends_its_largest_entity_alone(tmp_path: Path) -> None:
    rec = rr.RecordingStream("test", recording_id="full")
    rec.save(tmp_path / "full.rrd")
    by_rows = ColumnBuffer(rec, max_buffered_rows=10)
    for k in range(9):
        by_rows.add("big" if k % 3 else "small", rr.Scalars, seq=k, t_s=k, scalars=np.array([1.0]))
    assert by_rows.chunks_sent == 0
    by_rows.add("small", rr.Scalars, seq=9, t_s=9.0, scalars=np.array([1.0]))  # 6 "big", 4 "small": "big" goes
    assert by_rows.chunks_sent == 1
    by_rows.send("big")
    assert by_rows.chunks_sent == 1  # nothing left of "big"
    by_bytes = ColumnBuffer(rec, max_buffered_bytes=1000)
    by_bytes.add("small", rr.Points3D, seq=0, t_s=0.0, positions=np.zeros((10, 3), dtype=np.float32))  # 120 B
    by_bytes.add("big", rr.Points3D, seq=0, t_s=0.0, positions=np.zeros((70, 3), dtype=np.float32))  # 840 B
    assert by_bytes.chunks_sent == 0
    by_bytes.add("small", rr.Points3D, seq=1, t_s=1.0, labels=["x" * 36])  # 100 B: 1,060 in all
    assert by_bytes.chunks_sent == 1
    by_bytes.send_all()
    assert by_bytes.chunks_sent == 3  # "small" holds two runs of different fields: two chunks
    rec.disconnect()
