"""The C heap of a command that plans one large trajectory: keep freed memory for the next arrays.

glibc's ``malloc`` serves every block above its mmap threshold (128 KiB at start, raised
dynamically up to 32 MiB only after such a block is freed) with a fresh ``mmap`` and returns it
to the kernel on ``free``.  A plan allocates and frees hundreds of temporary arrays of the
trajectory's length (6.7 MB per float column of the order-8 die, 20 MB per point column), so
the first plan of a process pays a page fault for every 4 KiB page of every temporary, again
and again: on this machine the first ``plan()`` of the order-8 die took 2.4-2.5 s of CPU time
against 1.5 s for a second one in the same process (which reuses the raised threshold).

:func:`keep_freed_memory` raises the thresholds once at the start of a command, so freed
arrays go back to the process's own heap and the next array reuses pages already mapped.  The
peak resident size is unchanged (the same arrays live at the same time; measured 664-674 MB for
the order-8 die either way); only the return of freed memory to the kernel waits until the
process exits, which a one-shot command does a moment later.  Numbers and bytes are unchanged:
only where the memory comes from differs.  Nothing happens outside glibc (other C libraries,
other systems), where the call is a no-op.

It also switches off numpy's ``madvise(MADV_HUGEPAGE)`` on large arrays for the rest of the
process (unless the user chose a setting with ``NUMPY_MADVISE_HUGEPAGE``): with Linux's usual
``defrag = madvise``, each 2 MB page of a new array is compacted for at its first touch, which
measured here as 0.3-0.7 s of system time in the order-8 die's first plan (1.5-1.9 s of wall
time against 1.2 s without; 4x more, but cheaper, 4 KiB page faults).
"""

from __future__ import annotations

import os
import sys
from typing import Any

#: mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: the thresholds set [bytes]: above any temporary of a plan the order guard lets through
HEAP_THRESHOLD_BYTES = 1 << 30

_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds to :data:`HEAP_THRESHOLD_BYTES` (once per process).

    Returns
    -------
    bool
        True when glibc accepted both settings (now or at an earlier call); False elsewhere.
    """
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    _small_pages()
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt), or no symbol table
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    _done = bool(mallopt(_M_MMAP_THRESHOLD, HEAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, HEAP_THRESHOLD_BYTES))
    return _done


def hugepage_switch() -> Any:
    """numpy's switch of ``madvise(MADV_HUGEPAGE)`` on its large arrays (``switch(flag) -> previous``;
    None where this numpy has none)."""
    for name in ("numpy._core.multiarray", "numpy.core.multiarray"):
        try:
            mod = __import__(name, fromlist=["_set_madvise_hugepage"])
        except ImportError:  # pragma: no cover - the other numpy layout
            continue
        fn = getattr(mod, "_set_madvise_hugepage", None)
        if fn is not None:
            return fn
    return None  # pragma: no cover


def _small_pages() -> None:
    """numpy's huge-page advice off for this process, unless ``NUMPY_MADVISE_HUGEPAGE`` chose it."""
    switch = None if "NUMPY_MADVISE_HUGEPAGE" in os.environ else hugepage_switch()
    if switch is not None:
        switch(False)
