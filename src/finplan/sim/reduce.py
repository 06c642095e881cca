"""numpy's means of a run's full-rate rows, compiled: the same bits in one pass, without numpy's per-row calls.

A sum here is numpy's pairwise sum (``numpy.add.reduce`` of a contiguous float64 row: eight running sums per
block of at most 128 values, blocks halved at multiples of 8, a start of ``0.0``); a mean is that sum divided
by the count, as ``numpy.mean`` (tests/test_perf_sim4.py compares them bit for bit, up to 3 million values).
:func:`block_means` is ``a.reshape(nb, m).mean(axis=1)``: the removal samples' mean force and speed, about
1.5x faster than numpy's reduction of many short rows.  (The force statistics stay numpy's: its SIMD
maxima and minima are as fast as a compiled pass that keeps NaN's propagation exact.)

Without numba the functions are plain Python (correct, slow); the callers then take numpy's route
(:data:`HAVE_NUMBA`).
"""

from __future__ import annotations

__all__ = ["HAVE_NUMBA", "pairwise_sum", "block_means"]

#: numpy's pairwise-sum block (values summed by eight running sums before a block is halved)
PW_BLOCK = 128


def _pw(a, lo, n):
    """numpy's pairwise sum of a[lo:lo+n] (without the start of 0.0)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    if n <= PW_BLOCK:
        r0 = a[lo]
        r1 = a[lo + 1]
        r2 = a[lo + 2]
        r3 = a[lo + 3]
        r4 = a[lo + 4]
        r5 = a[lo + 5]
        r6 = a[lo + 6]
        r7 = a[lo + 7]
        i = 8
        end = n - n % 8
        while i < end:
            r0 += a[lo + i]
            r1 += a[lo + i + 1]
            r2 += a[lo + i + 2]
            r3 += a[lo + i + 3]
            r4 += a[lo + i + 4]
            r5 += a[lo + i + 5]
            r6 += a[lo + i + 6]
            r7 += a[lo + i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pw(a, lo, n2) + _pw(a, lo + n2, n - n2)


def pairwise_sum(a, lo, n):
    """``numpy.add.reduce(a[lo:lo + n])`` of a contiguous float64 row, bit for bit."""
    return 0.0 + _pw(a, lo, n)


def block_means(a, m, nb, out):
    """``a[:nb * m].reshape(nb, m).mean(axis=1)`` into out[:nb], bit for bit (a contiguous float64 row)."""
    for b in range(nb):
        out[b] = (0.0 + _pw(a, b * m, m)) / m


HAVE_NUMBA = False
try:  # pragma: no branch
    import numba as _nb

    _exact = dict(cache=True, nogil=True, error_model="numpy")  # no fastmath: numpy's operations, in order
    _pw = _nb.njit(**_exact)(_pw)
    pairwise_sum = _nb.njit(**_exact)(pairwise_sum)
    block_means = _nb.njit(**_exact)(block_means)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    pass
