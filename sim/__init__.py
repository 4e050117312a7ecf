"""The simulated-time engine: one process, a seeded discrete-event scheduler, the same world and rule.

:mod:`sim.engine` drives the zenoh engine's own world service
(:class:`world.core.WorldCore` around :class:`world.model.WorldModel`) on a
simulated clock, with in-process robots that draw their frames and clocks
exactly as ``robot_agent`` does and decide with ``gather3d.RULES``. So the
event log, ``summary.json`` and everything downstream are those of the zenoh
engine; only who decides *when* robots act differs: :mod:`sim.schedulers`.
"""

from gather3d.config import SCHEDULERS
from sim.engine import SimEngine
from sim.run import SimResult, run_sim

__all__ = ["SCHEDULERS", "SimEngine", "SimResult", "run_sim"]
