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


#: madvise(2)'s MADV_POPULATE_WRITE (Linux 5.14 and later)
_MADV_POPULATE_WRITE = 23
#: the least worth a helper thread [bytes], and the most made present at once (below the trim threshold)
POPULATE_MIN_BYTES = 16 << 20
POPULATE_MAX_BYTES = HEAP_THRESHOLD_BYTES // 2
#: bytes made present per call of the helper thread (it checks for a stop between calls)
POPULATE_SLICE_BYTES = 1 << 20


class HeapPopulate:
    """The pages of the heap's free top made present by a helper thread, ahead of the arrays that will
    use them (see :func:`populate_ahead`).  ``stop()`` ends the thread (joins it); ``done`` says whether
    it went through the whole range."""

    def __init__(self, madvise: Any, start: int, end: int) -> None:
        import threading

        self.done = False
        self.bytes = end - start
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(madvise, start, end), name="finplan-heap",
                                        daemon=True)
        self._thread.start()

    def _run(self, madvise: Any, start: int, end: int) -> None:
        a = start
        while a < end:
            if self._stop.is_set():
                return
            b = min(end, a + POPULATE_SLICE_BYTES)
            if madvise(a, b - a, _MADV_POPULATE_WRITE) != 0:
                return  # not supported (an older kernel), or no memory: the arrays fault their pages in
            a = b
        self.done = True

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def populate_ahead(nbytes: float) -> HeapPopulate | None:
    """Make about ``nbytes`` of fresh heap present on a helper thread, for the arrays about to be made.

    The first plan of a one-shot command pays a page fault (2-3 us here: trap, zeroed page, mapping)
    for every 4 KiB page its arrays first touch: 84,000 faults, 0.18 s, in the order-8 die's
    trajectory.  The plan runs on one CPU for most of that time.  With :func:`keep_freed_memory` in
    force (the heap keeps what is freed), this grows the heap's free top by ``nbytes`` (a ``malloc``
    and its ``free``: no page is touched) and asks the kernel, on a helper thread and in slices from
    the low end up (the order in which new arrays are carved from it), to make those pages present
    (``madvise(MADV_POPULATE_WRITE)``, which never changes a page that is already there).  The plan's
    arrays then find their pages mapped.  Nothing any array holds changes: only who takes the fault.

    Returns the running :class:`HeapPopulate` (stop it when the arrays are made), or None: without
    :func:`keep_freed_memory`, off Linux/glibc, on one CPU (:func:`finplan.threads.helper_allowed`), or for
    less than :data:`POPULATE_MIN_BYTES`, or with ``FINPLAN_HEAP_POPULATE=0`` in the environment.  At
    most :data:`POPULATE_MAX_BYTES`.
    """
    if not _done or not (nbytes >= POPULATE_MIN_BYTES) or os.environ.get("FINPLAN_HEAP_POPULATE") == "0":
        return None
    from ..threads import helper_allowed

    if not helper_allowed():
        return None
    fns = _libc_heap()
    if fns is None:
        return None
    malloc, free, madvise = fns
    n = int(min(nbytes, POPULATE_MAX_BYTES))
    p = malloc(n)
    if not p:
        return None
    free(p)  # back into the heap's top (the trim threshold keeps it mapped), its pages still untouched
    page = os.sysconf("SC_PAGE_SIZE")
    start = -(-p // page) * page
    end = (p + n) // page * page
    return HeapPopulate(madvise, start, end) if end > start else None


_heap_fns: Any = None


def _libc_heap() -> Any:
    """(malloc, free, madvise) of libc through ctypes (the GIL released in each call), or None."""
    global _heap_fns
    if _heap_fns is None:
        _heap_fns = False
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            malloc, free, madvise = libc.malloc, libc.free, libc.madvise
            malloc.argtypes, malloc.restype = (ctypes.c_size_t,), ctypes.c_void_p
            free.argtypes, free.restype = (ctypes.c_void_p,), None
            madvise.argtypes, madvise.restype = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int), ctypes.c_int
            _heap_fns = (malloc, free, madvise)
        except (OSError, AttributeError):  # pragma: no cover - no such libc
            _heap_fns = False
    return _heap_fns or None
