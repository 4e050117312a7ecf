"""A process's CPU priority, lowered so that it counts on a Linux kernel with autogroup scheduling.

With ``kernel.sched_autogroup_enabled`` (the default of most distributions,
and on for this machine's kernel) the scheduler first shares the CPU fairly
between *autogroups*, one per session, and only then between the processes of
a group by their nice values. Every child of ``gather3d run`` leads a session
of its own (``start_new_session=True``, so that a Ctrl-C of the terminal
reaches only the orchestrator), so each is its own autogroup and its nice
value alone changes nothing: measured here, a ``nice 19`` busy loop in its own
session got the same 45 % of a core as a ``nice 0`` one beside it. At 100
robots the world was then one group among a hundred, and Looks queued in front
of it while it waited for a core (docs/performance.md, "The zenoh Look at 100
robots"). :func:`lower_priority` also sets the nice value of the process's
autogroup (``/proc/self/autogroup``; raising it needs no privilege), but only
when the process leads its own session: a robot started by hand in a login
shell shares that shell's group, and lowering the group would slow the shell.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

AUTOGROUP = Path("/proc/self/autogroup")


def lower_priority(increment: int, *, autogroup: Path = AUTOGROUP) -> bool:
    """Lower this process's CPU priority by ``increment`` (``os.nice``) and, when it leads its own
    session and the kernel has autogroups, its autogroup's to the same nice value.

    Returns True if the autogroup was lowered too. ``increment`` must be >= 0 (raising a priority
    needs privileges this never asks for).
    """
    if increment < 0:
        raise ValueError(f"increment must be >= 0, got {increment}")
    nice = os.nice(increment)
    if os.getsid(0) != os.getpid() or not autogroup.exists():
        return False
    try:
        autogroup.write_text(f"{nice}\n", encoding="ascii")
    except OSError as exc:  # a kernel without autogroups, or a read-only /proc: the nice value still holds
        log.info("could not lower the autogroup's priority: %s", exc)
        return False
    return True


def starved_note(nice: int) -> str:
    """A clause for an error about processes at ``nice`` that did not come up in time: the load
    average when it is above the number of cores (they then wait for work at normal priority), else ""."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return ""
    cores = len(os.sched_getaffinity(0))
    if load <= cores:
        return ""
    return (f" (the machine's load average is {load:.1f} on {cores} cores: they run at nice {nice} and wait for "
            "work at normal priority)")  # fmt: skip
