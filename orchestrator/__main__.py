"""``python -m orchestrator`` is the ``gather3d`` command (see :mod:`orchestrator.entry`)."""

from __future__ import annotations

import sys

from orchestrator.entry import main

if __name__ == "__main__":
    sys.exit(main())
