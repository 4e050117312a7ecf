"""Progress of a run for a person: one line from the world's ``status`` reply.

On a terminal the line refreshes in place; otherwise (a pipe, a log file, CI)
a full line is printed about once a second.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import IO, Any


def status_line(status: dict[str, Any], *, n_robots: int, elapsed_s: float) -> str:
    """``t 1.2s | alive 9/10 | moving 3 | cycles 57 | diameter 0.41 | top plane 2 | crashed 1``."""
    alive = status.get("alive") or []
    n_alive = sum(1 for a in alive if a) if isinstance(alive, list) else n_robots
    moving = status.get("moving") or []
    n_moving = sum(1 for m in moving if m) if isinstance(moving, list) else 0
    cycles = status.get("cycles") or []
    n_cycles = sum(int(c) for c in cycles) if isinstance(cycles, list) else 0
    diameter = status.get("diameter")
    d_text = f"{diameter:.4g}" if isinstance(diameter, int | float) else "?"
    parts = [
        f"t {elapsed_s:5.1f}s",
        f"alive {n_alive}/{n_robots}",
        f"moving {n_moving}",
        f"cycles {n_cycles}",
        f"diameter {d_text}",
        f"top plane {status.get('top_count', '?')}",
    ]
    crashed = n_robots - n_alive
    if crashed:
        parts.append(f"crashed {crashed}")
    if status.get("gathered"):
        parts.append("GATHERED")
    return " | ".join(parts)


class Progress:
    """Writes status lines to ``out``: refreshed in place on a TTY, else every ``period_s``."""

    def __init__(self, out: IO[str], *, period_s: float = 1.0, enabled: bool = True) -> None:
        self._out = out
        self._tty = enabled and out.isatty()
        self._enabled = enabled
        self._period_s = period_s
        self._last_s = -1e9
        self._width = 0

    def show(self, line: str, *, force: bool = False) -> None:
        if not self._enabled:
            return
        now = time.monotonic()
        if self._tty:
            self._out.write("\r" + line.ljust(self._width))
            self._width = len(line)
            self._out.flush()
        elif force or now - self._last_s >= self._period_s:
            self._out.write(line + "\n")
            self._out.flush()
            self._last_s = now

    def message(self, text: str, *, always: bool = False) -> None:
        """A line of its own (ends a refreshing line first); with ``always``, even when disabled (--quiet)."""
        if not self._enabled and not always:
            return
        if self._tty and self._width:
            self._out.write("\n")
            self._width = 0
        self._out.write(text + "\n")
        self._out.flush()

    def done(self) -> None:
        if self._tty and self._width:
            self._out.write("\n")
            self._out.flush()
            self._width = 0


def log_progress(bar: Progress, doing: str, *, after_s: float = 1.0) -> Callable[[int, int], None]:
    """A reader's progress through an event log (``progress(bytes_read, bytes_total)``) on ``bar``,
    as ``gather3d: DOING: 12.0/96.5 MB of the event log (12 %)``, shown once it has lasted ``after_s``
    (a short read stays silent)."""
    t0 = time.perf_counter()

    def show(done: int, total: int) -> None:
        if time.perf_counter() - t0 >= after_s:
            mb = f"{done / 1e6:.1f}/{total / 1e6:.1f} MB of the event log"
            bar.show(f"gather3d: {doing}: {mb} ({100 * done // max(total, 1)} %)")

    return show
