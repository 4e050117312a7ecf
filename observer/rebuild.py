"""Rebuild a run's Rerun recording from its event log alone (``gather3d record``).

The event log is the record of the run; the recording is a view of it. The
decision geometry is recomputed from each ``look`` event's snapshot (rebuilt
from the motion events, :mod:`gather3d.replay`) with the run's rule (see
:mod:`observer.decisions`). The new file is written beside the old one and
moved over it only when complete.

A log may have been damaged or tampered with: each line is checked as the live
observer checks an event (:func:`observer.untrusted.check_event`, with the
same size bound). A bad line (not JSON, not UTF-8, not an event, a field
missing or out of bounds) is skipped and counted (``malformed_events``), an
unexpected exception while logging one event is counted (``internal_errors``),
and the rebuild goes on. A torn last line (a killed writer) is skipped
silently, as :func:`gather3d.eventlog.read_events` does.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gather3d.config import RECORDING_FILE, RunConfig
from gather3d.errors import ConfigError, ProtocolError
from gather3d.eventlog import Progress, Unreadable, events_path, scan_events
from gather3d.events import Event
from gather3d.rule import RULES
from observer.matching import DecisionMatcher
from observer.recording import SwarmRecorder, open_recording, robot_radius_for
from observer.run_config import config_of_run
from observer.untrusted import Faults, check_event, message_limit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RebuildStats:
    path: Path
    events: int
    """Events logged (the lines that passed the checks)."""
    frames: int
    decisions: int
    unmatched_decisions: int
    malformed_events: int = 0
    """Lines skipped: not an event the observer accepts."""
    internal_errors: int = 0
    """Events (or decisions) skipped because logging them raised an unexpected exception."""


def recomputing_matcher(config: RunConfig, *, faults: Faults | None = None) -> DecisionMatcher:
    """A matcher that recomputes every decision with the run's rule."""
    if config.algorithm not in RULES:
        raise ConfigError(f"unknown algorithm {config.algorithm!r} (known: {', '.join(sorted(RULES))})")
    return DecisionMatcher(RULES[config.algorithm], use_telemetry=False, faults=faults)


def read_checked_events(
    path: Path, *, n_robots: int, faults: Faults, progress: Progress | None = None
) -> Iterator[Event]:
    """The events of the log at ``path`` that pass :func:`~observer.untrusted.check_event` (clean copies,
    in order, one at a time); everything else is counted in ``faults`` as a malformed event, except a
    torn last record."""
    limit = message_limit(n_robots)
    for item in scan_events(path, progress=progress, max_record_bytes=limit):
        if isinstance(item, Unreadable):
            faults.refuse("events", f"{item.where}: {item.reason}")
            continue
        try:
            yield check_event(item, n_robots=n_robots)
        except ProtocolError as exc:
            faults.refuse("events", f"{path.name} seq {item.get('seq')}: {exc}")


def rebuild_recording(
    run_dir: Path, *, out: Path | None = None, progress: Callable[[int, int], None] | None = None
) -> RebuildStats:
    """Write ``out`` (default ``RUN_DIR/recording.rrd``) from the run's event log, read once, streaming.

    ``progress(bytes_read, bytes_total)`` is called every few thousand events (for a person waiting).
    Bad lines are skipped and counted (see the module docstring); a log that holds none is still
    rebuilt (a recording of the initial configuration). Raises ConfigError when there is no log or
    no configuration.
    """
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is not a run directory")
    path = events_path(run_dir)
    config = config_of_run(run_dir, path)
    faults = Faults()
    events = read_checked_events(path, n_robots=config.n_robots, faults=faults, progress=progress)
    count = 0
    matcher = recomputing_matcher(config, faults=faults)
    target = out if out is not None else run_dir / RECORDING_FILE
    partial = target.with_name(target.name + ".partial")
    initial = np.array(config.positions, dtype=np.float64)
    try:  # before a recording stream exists (one that cannot save warns at exit of the data it drops)
        partial.open("wb").close()
    except OSError as exc:
        raise ConfigError(f"cannot write {partial}: {exc.strerror}") from None
    rec = open_recording(partial, run_id=config.run_id, initial_positions=initial)
    try:
        recorder = SwarmRecorder(rec, initial_positions=initial, robot_radius=robot_radius_for(initial), config=config)
        for event in events:
            count += 1
            try:
                recorder.log_event(event)
                for ready in matcher.on_event(event):
                    recorder.log_decision(ready.geometry, seq=ready.seq, t_s=ready.t_s)
            except Exception as exc:  # checked input that still failed: a bug, counted; the rebuild goes on
                faults.internal_error("logging an event", exc)
        recorder.flush()
        rec.flush()
    finally:
        rec.disconnect()
    os.replace(partial, target)
    counts = faults.counts()
    if counts["malformed"] or counts["internal_errors"]:
        skipped, errors = counts["malformed"], counts["internal_errors"]
        log.warning("%s: skipped %d malformed line(s); %d internal error(s)", path, skipped, errors)
    return RebuildStats(
        path=target,
        events=count,
        frames=recorder.frames,
        decisions=recorder.decisions,
        unmatched_decisions=matcher.unmatched,
        malformed_events=counts["malformed_events"],
        internal_errors=counts["internal_errors"],
    )
