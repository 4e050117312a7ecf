"""A run's configuration, wherever the run directory keeps it: ``config.json``, else the copy in the
event log's first ``run_start`` (a run copied without its config, or rebuilt from its log alone).

One reader for ``gather3d record`` (:mod:`observer.rebuild`) and ``gather3d report``
(:mod:`observer.report`), and one way of telling what was run (:func:`parameter_rows`), for the
report's titles and the recording's parameters document; light to import (no Rerun, no plotting).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gather3d.config import CONFIG_FILE, RunConfig
from gather3d.errors import ConfigError
from gather3d.eventlog import Unreadable, scan_events
from gather3d.events import Event
from gather3d.geometry import diameter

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


def _crash_plan(config: RunConfig) -> str:
    if not config.crashes:
        return "none"
    shown = [f"{c.robot_id}@{'g+' if c.after_gathering else ''}{c.at_s:g}s" for c in config.crashes[:8]]
    more = f" and {len(config.crashes) - 8} more" if len(config.crashes) > 8 else ""
    return f"{len(config.crashes)} crash(es): {', '.join(shown)}{more}"


def parameter_rows(config: RunConfig) -> list[tuple[str, str]]:
    """What was run, as (name, value) rows: scenario, robots, seed, delta (and its share of the
    initial diameter d0), truncation, speed, algorithm, engine, scheduler and crash plan."""
    d0 = diameter(np.array(config.positions, dtype=np.float64))
    share = f" = {config.delta / d0:.3g} x d0" if d0 > 0 else ""
    return [
        ("scenario", config.scenario),
        ("robots", str(config.n_robots)),
        ("seed", str(config.seed)),
        ("delta", f"{config.delta:.3g}{share}"),
        ("truncation", config.truncation),
        ("speed", f"{config.speed:.3g}/s"),
        ("algorithm", config.algorithm),
        ("engine", "sim (simulated time)" if config.engine == "sim" else "zenoh (processes)"),
        ("scheduler", config.scheduler),
        ("crash plan", _crash_plan(config)),
    ]


def run_parameters(config: RunConfig | None) -> str:
    """:func:`parameter_rows` in one line, for a figure's title (what a reader needs to judge it)."""
    if config is None:
        return "configuration unknown (no config.json and no readable run_start)"
    rows = dict(parameter_rows(config))
    engine = f"sim engine, {config.scheduler} scheduler" if config.engine == "sim" else "zenoh engine (processes)"
    crashes = f"{len(config.crashes)} crash(es) planned" if config.crashes else "no crash planned"
    return (
        f"scenario {config.scenario}, seed {config.seed}, delta {rows['delta']}, {config.truncation} truncation, "
        f"speed {rows['speed']}, {config.algorithm}, {engine}, {crashes}"
    )


def parameters_markdown(config: RunConfig) -> str:
    """The run's id and :func:`run_parameters` in one line, then :func:`parameter_rows` as a Markdown table
    (the recording's parameters document)."""
    # The one-line summary first: the view is small, the table is a scroll away.
    head = f"**run {config.run_id}**, {config.n_robots} robots: {run_parameters(config)}"
    lines = [head, "", "| parameter | value |", "| --- | --- |"]
    lines += [f"| {name} | {value.replace('|', '/')} |" for name, value in parameter_rows(config)]
    return "\n".join(lines) + "\n"
