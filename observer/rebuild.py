"""Rebuild a run's Rerun recording from its event log alone (``gather3d record``).

The event log is the record of the run; the recording is a view of it. The
decision geometry is recomputed from each ``look`` event's snapshot with the
run's rule (see :mod:`observer.decisions`). The new file is written beside the
old one and moved over it only when complete.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import EVENTS_FILE, Event, read_events
from gather3d.rule import RULES
from observer.matching import DecisionMatcher
from observer.recording import SwarmRecorder, open_recording, robot_radius_for

RECORDING_FILE = "recording.rrd"
CONFIG_FILE = "config.json"


@dataclass(frozen=True)
class RebuildStats:
    path: Path
    events: int
    frames: int
    decisions: int
    unmatched_decisions: int


def load_run_config(run_dir: Path, events: list[Event] | None = None) -> RunConfig:
    """The run's configuration: ``config.json``, else the ``run_start`` event's copy."""
    path = run_dir / CONFIG_FILE
    if path.exists():
        return RunConfig.load(path)
    for event in events or []:
        if event.get("kind") == "run_start" and isinstance(event.get("config"), dict):
            return RunConfig.from_dict(event["config"])
    raise ConfigError(f"{run_dir}: no {CONFIG_FILE} and no run_start event with a config")


def recomputing_matcher(config: RunConfig) -> DecisionMatcher:
    """A matcher that recomputes every decision with the run's rule."""
    if config.algorithm not in RULES:
        raise ConfigError(f"unknown algorithm {config.algorithm!r} (known: {', '.join(sorted(RULES))})")
    return DecisionMatcher(RULES[config.algorithm], use_telemetry=False)


PROGRESS_EVERY = 500
"""Events between two calls of a rebuild's ``progress`` callback."""


def rebuild_recording(
    run_dir: Path, *, out: Path | None = None, progress: Callable[[int, int], None] | None = None
) -> RebuildStats:
    """Write ``out`` (default ``RUN_DIR/recording.rrd``) from ``RUN_DIR/events.jsonl``.

    ``progress(done, total)`` is called every :data:`PROGRESS_EVERY` events (for a person waiting).
    """
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a run directory")
    events = list(read_events(run_dir / EVENTS_FILE))
    config = load_run_config(run_dir, events)
    matcher = recomputing_matcher(config)
    target = out if out is not None else run_dir / RECORDING_FILE
    partial = target.with_name(target.name + ".partial")
    initial = np.array(config.positions, dtype=np.float64)
    rec = open_recording(partial, run_id=config.run_id, initial_positions=initial)
    try:
        recorder = SwarmRecorder(rec, initial_positions=initial, robot_radius=robot_radius_for(initial))
        for i, event in enumerate(events):
            if progress is not None and i % PROGRESS_EVERY == 0:
                progress(i, len(events))
            recorder.log_event(event)
            for ready in matcher.on_event(event):
                recorder.log_decision(ready.geometry, seq=ready.seq, t_s=ready.t_s)
        rec.flush()
    finally:
        rec.disconnect()
    os.replace(partial, target)
    return RebuildStats(
        path=target,
        events=len(events),
        frames=recorder.frames,
        decisions=recorder.decisions,
        unmatched_decisions=matcher.unmatched,
    )
