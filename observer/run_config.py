"""A run's configuration, wherever the run directory keeps it: ``config.json``, else the copy in the
event log's first ``run_start`` (a run copied without its config, or rebuilt from its log alone).

One reader for ``gather3d record`` (:mod:`observer.rebuild`) and ``gather3d report``
(:mod:`observer.report`); light to import (no Rerun, no plotting).
"""

from __future__ import annotations

import logging
from pathlib import Path

from gather3d.config import CONFIG_FILE, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import Unreadable, scan_events
from gather3d.events import Event

log = logging.getLogger(__name__)


def load_run_config(run_dir: Path, events: list[Event] | None = None) -> RunConfig:
    """The run's configuration: ``config.json``, else the first ``run_start`` event's copy that is one."""
    path = run_dir / CONFIG_FILE
    if path.exists():
        return RunConfig.load(path)
    for event in events or []:
        if event.get("kind") == "run_start" and isinstance(event.get("config"), dict):
            try:
                return RunConfig.from_dict(event["config"])
            except ConfigError as exc:
                log.warning("%s: a run_start event's config is not one: %s", run_dir, exc)
    raise ConfigError(f"{run_dir}: no {CONFIG_FILE} and no run_start event with a config")


def config_of_run(run_dir: Path, path: Path) -> RunConfig:
    """:func:`load_run_config` of ``run_dir``, the log at ``path`` read (streaming, tolerant of damage)
    up to its first ``run_start`` only when ``config.json`` is missing; ConfigError when neither is one."""
    if (run_dir / CONFIG_FILE).exists():
        return load_run_config(run_dir)
    starts: list[Event] = []
    for item in scan_events(path):
        if not isinstance(item, Unreadable) and item.get("kind") == "run_start":
            starts.append(item)
            break
    return load_run_config(run_dir, starts)
