"""``gather3d run --engine sim``: the same run directory as the zenoh engine, from the sim engine.

``OUT/config.json`` (written by the caller), ``OUT/events.msgpack`` and
``OUT/summary.json`` (with ``engine`` = ``"sim"`` and the ``scheduler``), so
``record``, ``report``, ``replay`` and sweeps read both engines' runs alike.
Times in the log are simulated seconds; ``wall_s`` is what the run cost.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path

from gather3d.config import ENGINES, SCHEDULERS, SUMMARY_FILE, RunConfig
from gather3d.errors import ConfigError, LogError
from gather3d.geometry import diameter
from observer.legibility import point_text
from sim.compiled_async import warm
from sim.engine import SimEngine
from sim.run import run_sim

NO_RECORDING = " (no recording: gather3d record {out} makes one)"
"""The sim engine runs no observer; its outcome line says so, and how to get the recording."""


def check_engine(engine: str, scheduler: str) -> None:
    """The zenoh engine's robots run on their own clocks: only ``async`` describes it."""
    if engine not in ENGINES:
        raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if scheduler not in SCHEDULERS:
        raise ConfigError(f"--scheduler must be one of {', '.join(SCHEDULERS)}, got {scheduler!r}")
    if engine == "zenoh" and scheduler != "async":
        raise ConfigError(f"--scheduler {scheduler} needs --engine sim (the zenoh engine is async by nature)")


class _Progress:
    """One stderr line at most every ``period_s`` of wall time: simulated time, cycles (and their rate),
    who is alive and moving, and the live robots' diameter against the initial one (the way to gathering).

    The diameter costs O(n^2 / block) arithmetic (0.1 s at n = 5,000): the period grows to keep it
    under a tenth of the run's time.
    """

    def __init__(self, *, period_s: float = 1.0) -> None:
        self._t0 = self._last = time.monotonic()
        self._period_s = period_s
        self._d0: float | None = None

    def __call__(self, engine: SimEngine) -> None:
        now = time.monotonic()
        if now - self._last < self._period_s:
            return
        m = engine.model
        alive = m.alive
        t = time.monotonic()
        if self._d0 is None:
            self._d0 = diameter(m.initial_positions)
        d = diameter(m.positions_at(m.now_s)[alive]) if alive.any() else 0.0
        self._period_s = max(self._period_s, 10.0 * (time.monotonic() - t))
        cycles = int(m.cycles.sum())
        rate = cycles / max(now - self._t0, 1e-9)
        print(
            f"sim t {engine.now_s:.3f} s: {cycles} cycles ({rate:.0f}/s), {int(alive.sum())}/{m.n_robots} alive, "
            f"{int(m.moving.sum())} moving, diameter {d:.4g} of {self._d0:.4g}",
            file=sys.stderr,
            flush=True,
        )
        self._last = time.monotonic()


def execute(config: RunConfig, out: Path, *, scheduler: str, quiet: bool = False) -> int:
    """Run ``config`` on the sim engine into ``out``; exit status 0 when gathered, 1 otherwise, 130 on Ctrl-C.

    ``quiet`` silences the progress lines, not the outcome line on stdout.
    """
    warm(lambda text: None if quiet else print(text, file=sys.stderr, flush=True))
    try:
        result = run_sim(config, out_dir=out, scheduler=scheduler, progress=None if quiet else _Progress())
    except LogError as exc:  # the record has a hole: no result may be read from it
        summary = {"gathered": False, "error": f"the event log could not be written: {exc}", "engine": "sim"}
        with contextlib.suppress(OSError):  # the disk that refused the log may refuse this too
            (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
        print(f"gather3d run: error: the event log could not be written: {exc}; results in {out} are incomplete",
              file=sys.stderr)  # fmt: skip
        return 1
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
            f"{point_text(p, scale=s['initial_diameter'] or 1.0)} at t {s['gathered_t_s']:.3f} s, "
            f"{s['epochs']} epoch(s), {cycles} cycles in {result.wall_s:.2f} s wall ({rate}); results in {out}"
            f"{NO_RECORDING.format(out=out)}"
        )
        return 0
    print(
        f"not gathered ({scheduler}, simulated: {result.reason} at t {s['run_t_s']:.3f} s, {cycles} cycles); "
        f"results in {out}{NO_RECORDING.format(out=out)}",
        file=sys.stdout,
    )
    return 1
