"""gather3d core: the Gathering3D rule, its geometry, tolerances and robot frames.

Pure: numpy and msgpack only, no transport, no visualisation, no clock. The
world, robot, observer and orchestrator processes all build on this package.
"""

from gather3d.frames import LocalFrame
from gather3d.rule import RULES, Case, CircleKind, Decision, Rule, gathering3d, gathering3d_mec
from gather3d.tolerance import REL_TOL, Tolerance

__version__ = "0.1.0"

__all__ = [
    "REL_TOL",
    "RULES",
    "Case",
    "CircleKind",
    "Decision",
    "LocalFrame",
    "Rule",
    "Tolerance",
    "__version__",
    "gathering3d",
    "gathering3d_mec",
]
