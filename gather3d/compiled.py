"""The rule's kernel compiled by numba, from the very source that runs interpreted.

Only a process that asks (:func:`gather3d.rule.rule_for` with ``compiled=True``,
or ``decide(..., compiled=True)``) imports numba: robot processes never do, so
they start without a JIT and without its memory. Every function named in
:data:`gather3d.kernel.KERNEL_FUNCTIONS` is compiled from its own code object,
with the kernel's module globals in which the other kernel functions are the
compiled ones; the interpreted functions stay untouched. Machine code is
cached on disk (``cache=True``) under :func:`cache_dir`, so only the first
process on a machine pays the compile.

numba is an optional dependency (``pip install 'gather3d[fast]'``); without it
:func:`compiled_decide` returns None and logs a one-line notice, once, and the
caller runs the interpreted kernel.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gather3d import kernel

log = logging.getLogger(__name__)

CACHE_DIR_ENV = "NUMBA_CACHE_DIR"

_compiled: dict[str, Callable[..., Any] | None] = {}


def cache_dir() -> Path:
    """Where numba caches the kernel: ``$NUMBA_CACHE_DIR`` if set, else inside the
    virtual environment (``<venv>/var/cache/gather3d-numba``), else the user's cache."""
    env = os.environ.get(CACHE_DIR_ENV)
    if env:
        return Path(env)
    if sys.prefix != sys.base_prefix:
        return Path(sys.prefix) / "var" / "cache" / "gather3d-numba"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gather3d" / "numba"


def will_compile() -> bool:
    """True when asking for the compiled rule would compile it now (numba is there, its cache is not).

    For a progress notice: the first compile on a machine takes tens of seconds.
    """
    if "decide" in _compiled or importlib.util.find_spec("numba") is None:
        return False
    return not any(cache_dir().rglob("kernel.decide-*.nbi"))


def warm(notice: Callable[[str], None]) -> None:
    """Compile the rule now if that is needed (or load it), telling ``notice`` first when it will take a while."""
    if will_compile():
        notice(f"compiling the rule for the sim engine (once per machine, about 20 s; cached in {cache_dir()})")
    compiled_decide()


def compiled_decide() -> Callable[..., kernel.KernelDecision] | None:
    """:func:`gather3d.kernel.decide` compiled (taking a flat float64 array), or None without numba.

    The first call compiles, or loads from the cache, and runs it once on a
    two-point snapshot so that later calls only dispatch.
    """
    if "decide" in _compiled:
        return _compiled["decide"]
    try:
        directory = cache_dir()
        os.environ.setdefault(CACHE_DIR_ENV, str(directory))
        import numba
        from numba.core import config as numba_config
    except ImportError:
        log.warning("numba is not installed (pip install 'gather3d[fast]'): the rule runs interpreted")
        _compiled["decide"] = None
        return None
    # In case numba was imported before the variable was set (its config module is untyped).
    setattr(numba_config, "CACHE_DIR", str(directory))  # noqa: B010
    scope = jit_functions(numba, kernel, kernel.KERNEL_FUNCTIONS, {})
    import numpy as np

    decide: Callable[..., kernel.KernelDecision] = scope["decide"]
    decide(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), 0, True, 1e-9)
    _compiled["decide"] = decide
    _kernel_scope.update(scope)
    return decide


_kernel_scope: dict[str, Any] = {}


def compiled_kernel_function(name: str) -> Callable[..., Any] | None:
    """The kernel's function ``name`` compiled (:data:`gather3d.kernel.KERNEL_FUNCTIONS`), for compiled code
    elsewhere that calls it; None without numba."""
    if compiled_decide() is None:
        return None
    function: Callable[..., Any] = _kernel_scope[name]
    return function


def jit_functions(
    numba: Any, module: types.ModuleType, names: tuple[str, ...], overrides: dict[str, Any]
) -> dict[str, Any]:
    """``module``'s functions ``names`` compiled, each from its own code object, in a copy of the module's
    globals where they (and ``overrides``: compiled functions of other modules) are the compiled ones."""
    scope = dict(vars(module))
    scope.update(overrides)
    for name in names:
        fn = getattr(module, name)
        clone = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
        clone.__qualname__ = fn.__qualname__
        clone.__module__ = fn.__module__
        scope[name] = numba.njit(cache=True)(clone)
    return scope
