"""``python -m orchestrator`` is the ``gather3d`` command."""

from __future__ import annotations

import sys

from orchestrator.cli import main

if __name__ == "__main__":
    sys.exit(main())
