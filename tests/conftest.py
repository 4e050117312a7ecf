"""Shared pytest set-up: hypothesis profiles, and numba's cache warmed once.

``HYPOTHESIS_PROFILE=ci`` (the default) keeps the property suite to a few
seconds on a busy two-core machine and is derandomised, so CI runs are
reproducible; ``HYPOTHESIS_PROFILE=dev`` runs many more examples.

The rule's kernel and the sim's compiled async pass are compiled (or loaded
from numba's cache) before the first test: on a fresh machine that takes
about a minute, which a test that starts ``gather3d`` in a subprocess under a
timeout must not pay.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=100,
    deadline=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev",
    max_examples=1000,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_sessionstart(session: object) -> None:
    from sim.compiled_async import warm

    warm(lambda text: print(f"\n{text}", flush=True))
