"""Loading finplan's compiled kernels from numba's on-disk cache without numba's registry refresh.

Before numba loads a cached function it calls its CPU target's ``refresh()``, which imports and
installs every lowering and typing registry numba has (array math, linear algebra, the random
generators, typed containers, ...): 0.24-0.37 s on this 2-core machine, the largest fixed cost of
every process that simulates (``finplan run``, each worker of a campaign).  Loading cached machine
code needs none of them: only numba's runtime (NRT, whose C helpers the code calls by name) must be
initialised.  A compilation still refreshes the registries itself (numba's ``compile_extra`` does),
so a kernel that is not in the cache, or any other numba code of the process, is compiled exactly as
before.

:func:`lean_cache_loads` installs that shorter load for the functions of finplan's own modules only
(those whose module name starts with ``finplan.``); numba's own load is kept for every other function.
The loaded code is the same bytes either way (``tests/test_perf_cmd8.py`` checks the results of both).
``FINPLAN_JIT_LEAN_LOAD=0`` in the environment keeps numba's full load for finplan's functions too.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["lean_cache_loads", "lean_loads_active", "ENV"]

#: the environment variable that, set to 0, keeps numba's own cache load (with its registry refresh)
ENV = "FINPLAN_JIT_LEAN_LOAD"

_STATE: dict[str, Any] = {"installed": False, "original": None}


def lean_loads_active() -> bool:
    """True where finplan's cached kernels are loaded without numba's registry refresh in this process."""
    return bool(_STATE["installed"]) and os.environ.get(ENV, "1") != "0"


def _ours(cache: Any) -> bool:
    fn = getattr(cache, "_py_func", None)
    mod = getattr(fn, "__module__", None) or ""
    return mod == "finplan" or mod.startswith("finplan.")


def lean_cache_loads() -> bool:
    """Install the shorter cache load for finplan's functions (once per process; numba imported by the
    caller).  Returns True where it is installed, False where this numba lacks the parts it relies on
    (numba's own load is then used throughout, which is correct, only slower to start)."""
    if _STATE["installed"]:
        return True
    try:
        from numba.core import caching
        from numba.core.runtime import rtsys
    except ImportError:  # pragma: no cover - numba missing or reorganised
        return False
    cache_cls = getattr(caching, "Cache", None)
    needed = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if cache_cls is None or not all(hasattr(cache_cls, name) for name in needed) or \
            not hasattr(rtsys, "initialize"):
        return False  # pragma: no cover - another numba layout: keep its own load
    original = cache_cls.load_overload

    def load_overload(self: Any, sig: Any, target_context: Any) -> Any:
        if not (_ours(self) and os.environ.get(ENV, "1") != "0"):
            return original(self, sig, target_context)
        # numba's load without target_context.refresh(): the runtime its code calls is all it needs
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
        return None  # pragma: no cover - the guard swallowed an I/O error: numba compiles instead

    load_overload.__doc__ = original.__doc__
    load_overload.__wrapped__ = original  # type: ignore[attr-defined]
    cache_cls.load_overload = load_overload
    _STATE.update(installed=True, original=original)
    return True
