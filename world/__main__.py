"""``python -m world``: see :mod:`world.service`."""

from world.service import main

raise SystemExit(main())
