"""The pages of a large output array made present by a second thread, ahead of the loop that fills it.

A long run's loop writes its (rows, n) output once, a column at a time: each 4 kB page of each row is
faulted in (trapped, zeroed, mapped) when the loop first reaches it, about 0.3 ms per MB here, a third of
what the 4 kHz loop itself costs.  :class:`Prefault` asks the kernel for those pages beforehand
(``madvise(MADV_POPULATE_WRITE)``, Linux 5.14 and later, through ctypes so the GIL is released) in a
thread of its own, a slice of every row at a time in the order the loop reaches them, so that the loop
finds them present.  Nothing the loop computes changes; where the call is not available (another system,
an older kernel) or the process may use a single CPU (:func:`helper_cpus`), nothing is done.
"""

from __future__ import annotations

import os
import sys
import threading
from typing import Any

import numpy as np

#: arrays smaller than this are left to fault in as they are written [bytes]
MIN_BYTES = 8 << 20
#: bytes of each row made present per step of the thread (in the order the loop writes them)
SLICE_BYTES = 256 << 10
#: madvise(2)'s MADV_POPULATE_WRITE (Linux)
MADV_POPULATE_WRITE = 23
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096

_madvise: Any = None


def _libc_madvise() -> Any:
    """libc's madvise through ctypes (None where there is none)."""
    global _madvise
    if _madvise is None:
        _madvise = False
        if sys.platform.startswith("linux"):
            try:
                import ctypes

                fn = ctypes.CDLL(None, use_errno=True).madvise
                fn.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
                fn.restype = ctypes.c_int
                _madvise = fn
            except (OSError, AttributeError):  # pragma: no cover - a libc without madvise
                _madvise = False
    return _madvise or None


def helper_cpus() -> int:
    """The CPUs the simulation's helper threads may count on (this one included): the ones this process may
    run on, but 1 in a worker of a process pool (a campaign's: the pool already runs a process a CPU), or
    the number in the environment variable ``FINPLAN_SIM_THREADS`` (1: no helper thread)."""
    env = os.environ.get("FINPLAN_SIM_THREADS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.parent_process() is not None:
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - platforms without affinity
        return os.cpu_count() or 1


_cpus = helper_cpus


class Prefault:
    """Context manager: the pages of ``out`` (rows, n) made present by a thread while the block runs
    (joined when the block ends, whatever happens in it).

    ``started`` says whether the thread runs; ``done`` whether it went through every row to the end.
    ``row_len`` (rows,) : how much of each row the loop writes (default: all of it); the rest of a row
    is left untouched (never faulted in).
    """

    def __init__(self, out: np.ndarray, row_len: "list[int] | None" = None) -> None:
        self.out = out
        self.row_len = None if row_len is None else [int(x) for x in row_len]
        self.started = False
        self.done = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> "Prefault":
        out = self.out
        fn = _libc_madvise()
        if (fn is None or out.ndim != 2 or not out.flags.c_contiguous or out.nbytes < MIN_BYTES
                or _cpus() < 2):
            return self
        self._thread = threading.Thread(target=self._run, args=(fn,), name="finplan-prefault", daemon=True)
        self._thread.start()
        self.started = True
        return self

    def _run(self, fn: Any) -> None:
        out = self.out
        base = int(out.ctypes.data)
        row_bytes = out.shape[1] * out.itemsize
        used = [row_bytes] * out.shape[0] if self.row_len is None else [n * out.itemsize for n in self.row_len]
        for lo in range(0, row_bytes, SLICE_BYTES):
            for r in range(out.shape[0]):
                if self._stop.is_set():
                    return
                hi = min(used[r], lo + SLICE_BYTES)
                if hi <= lo:
                    continue
                a = base + r * row_bytes + lo
                start = -(-a // _PAGE) * _PAGE          # whole pages inside [a, a + hi - lo)
                end = (a + hi - lo) // _PAGE * _PAGE
                if end > start and fn(start, end - start, MADV_POPULATE_WRITE) != 0:
                    return  # not supported here (or no memory): the loop faults the pages in itself
        self.done = True

    def __exit__(self, *exc: Any) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None


_blas: Any = None


def _openblas() -> Any:
    """(get, set) of the thread count of numpy's own OpenBLAS (the ``numpy.libs`` copy of a wheel), through
    ctypes; None where numpy has another BLAS or none found."""
    global _blas
    if _blas is None:
        _blas = False
        try:
            import ctypes
            import glob

            libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
            for path in sorted(glob.glob(os.path.join(libs, "libscipy_openblas64_*.so*"))):
                lib = ctypes.CDLL(path)  # already loaded by numpy: the same library
                get, put = lib.scipy_openblas_get_num_threads64_, lib.scipy_openblas_set_num_threads64_
                get.restype = ctypes.c_int
                get.argtypes = ()
                put.restype = None
                put.argtypes = (ctypes.c_int,)
                _blas = (get, put)
                break
        except (OSError, AttributeError):  # pragma: no cover - another numpy build
            _blas = False
    return _blas or None


class OneBlasThread:
    """Context manager: numpy's OpenBLAS held to one thread inside the block (its count back after it).

    The simulation's BLAS products are small (the roughness patch's plane fits); with more threads, OpenBLAS
    wakes its pool for them, which then spins on the other CPUs for a while after each (measured: about
    0.2 s of CPU a ``finplan run``, taken from the run's own helper threads or another job).  One thread
    gives the same bits (tests/test_perf_sim4.py).  Where numpy's OpenBLAS is not found, nothing is done.
    """

    def __enter__(self) -> "OneBlasThread":
        self._before = None
        blas = _openblas()
        if blas is not None:
            before = int(blas[0]())
            if before > 1:
                blas[1](1)
                self._before = before
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._before is not None:
            _openblas()[1](self._before)
