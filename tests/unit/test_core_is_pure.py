"""The core package needs no transport and no visualisation (STYLE.md: dependencies
point one way): every gather3d module imports with zenoh and rerun unavailable."""

from __future__ import annotations

import subprocess
import sys

PROBE = """
import pkgutil, sys
sys.modules["zenoh"] = None
sys.modules["rerun"] = None
import gather3d
names = sorted(m.name for m in pkgutil.walk_packages(gather3d.__path__, "gather3d."))
for name in names:
    __import__(name)
loaded = [m for m in ("zenoh", "rerun") if sys.modules.get(m) is not None]
print(len(names), *loaded)
"""


def test_every_core_module_imports_without_zenoh_and_rerun() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    fields = out.stdout.split()
    # rule, geometry, tolerance, frames, decision_io, messages, keys, ... : at least those five.
    assert int(fields[0]) >= 5
    assert fields[1:] == []


def test_the_probe_would_notice_an_import_of_zenoh() -> None:
    # sys.modules[name] = None makes "import name" raise ImportError: the probe is real.
    code = 'import sys; sys.modules["zenoh"] = None\ntry:\n    import zenoh\nexcept ImportError:\n    print("blocked")'
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "blocked"
