"""Shared pytest set-up: hypothesis profiles.

``HYPOTHESIS_PROFILE=ci`` (the default) keeps the property suite to a few
seconds on a busy two-core machine and is derandomised, so CI runs are
reproducible; ``HYPOTHESIS_PROFILE=dev`` runs many more examples.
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
