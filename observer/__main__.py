"""``python -m observer``: see :mod:`observer.main`."""

import sys

from observer.main import main

if __name__ == "__main__":
    sys.exit(main())
