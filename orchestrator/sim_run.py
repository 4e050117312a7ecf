"""``gather3d run --engine sim``: the same run directory as the zenoh engine, from the sim engine.

``OUT/config.json`` (written by the caller), ``OUT/events.jsonl`` and
``OUT/summary.json`` (with ``engine`` = ``"sim"`` and the ``scheduler``), so
``record``, ``report``, ``replay`` and sweeps read both engines' runs alike.
Times in the log are simulated seconds; ``wall_s`` is what the run cost.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from gather3d.compiled import warm
from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from sim.engine import SimEngine
from sim.run import run_sim
from sim.schedulers import SCHEDULERS

ENGINES = ("zenoh", "sim")


def check_engine(engine: str, scheduler: str) -> None:
    """The zenoh engine's robots run on their own clocks: only ``async`` describes it."""
    if engine not in ENGINES:
        raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if scheduler not in SCHEDULERS:
        raise ConfigError(f"--scheduler must be one of {', '.join(SCHEDULERS)}, got {scheduler!r}")
    if engine == "zenoh" and scheduler != "async":
        raise ConfigError(f"--scheduler {scheduler} needs --engine sim (the zenoh engine is async by nature)")


class _Progress:
    """One stderr line at most every second of wall time: simulated time, cycles, who is alive and moving."""

    def __init__(self) -> None:
        self._last = time.monotonic()

    def __call__(self, engine: SimEngine) -> None:
        now = time.monotonic()
        if now - self._last < 1.0:
            return
        self._last = now
        m = engine.model
        print(
            f"sim t {engine.now_s:.3f} s: {int(m.cycles.sum())} cycles, {int(m.alive.sum())}/{m.n_robots} alive, "
            f"{int(m.moving.sum())} moving",
            file=sys.stderr,
            flush=True,
        )


def execute(config: RunConfig, out: Path, *, scheduler: str, quiet: bool = False) -> int:
    """Run ``config`` on the sim engine into ``out``; exit status 0 when gathered, 1 otherwise, 130 on Ctrl-C.

    ``quiet`` silences the progress lines, not the outcome line on stdout.
    """
    warm(lambda text: None if quiet else print(text, file=sys.stderr, flush=True))
    try:
        result = run_sim(config, out_dir=out, scheduler=scheduler, progress=None if quiet else _Progress())
    except KeyboardInterrupt:  # run_sim has written the summary of the run so far
        print(f"not gathered (interrupted); results in {out}")
        return 130
    s = result.summary
    # Like the zenoh engine's, the outcome line is printed even with --quiet (it says where the results are).
    cycles = sum(s["cycles_per_robot"])
    rate = f"{cycles / result.wall_s:,.0f} cycles/s" if result.wall_s > 0 else ""
    if s["gathered"]:
        p = s["gathering_point"]
        print(
            f"gathered ({scheduler}, simulated): {s['alive']} live robot(s) of {s['n_robots']} at "
            f"({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) at t {s['gathered_t_s']:.3f} s, {s['epochs']} epoch(s), "
            f"{cycles} cycles in {result.wall_s:.2f} s wall ({rate}); results in {out}"
        )
        return 0
    print(
        f"not gathered ({scheduler}, simulated: {result.reason} at t {s['run_t_s']:.3f} s, {cycles} cycles); "
        f"results in {out}",
        file=sys.stdout,
    )
    return 1
