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

import math

import numpy as np

__all__ = ["HAVE_NUMBA", "pairwise_sum", "block_means", "step_crossings", "tail_mean", "contact_stats"]

#: numpy's pairwise-sum block (values summed by eight running sums before a block is halved)
PW_BLOCK = 128


def pw_leaf(a, lo, n):
    """numpy's pairwise sum of a[lo:lo+n] for n <= PW_BLOCK (eight running sums), without the start of 0.0:
    the leaf of :func:`_pw`, and of sim.kernel.pw_mean (which walks the halves without recursion)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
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


def _pw(a, lo, n):
    """numpy's pairwise sum of a[lo:lo+n] (without the start of 0.0)."""
    if n <= PW_BLOCK:
        return pw_leaf(a, lo, n)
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


def _pw_sq(a, c, lo, n):
    """numpy's pairwise sum (:func:`_pw`) of (a[lo:lo+n] - c)^2 as numpy makes them (``a - c``, then
    ``np.square``), without the array."""
    if n < 8:
        res = 0.0
        for i in range(n):
            d = a[lo + i] - c
            res += d * d
        return res
    if n <= PW_BLOCK:
        d0 = a[lo] - c
        d1 = a[lo + 1] - c
        d2 = a[lo + 2] - c
        d3 = a[lo + 3] - c
        d4 = a[lo + 4] - c
        d5 = a[lo + 5] - c
        d6 = a[lo + 6] - c
        d7 = a[lo + 7] - c
        r0 = d0 * d0
        r1 = d1 * d1
        r2 = d2 * d2
        r3 = d3 * d3
        r4 = d4 * d4
        r5 = d5 * d5
        r6 = d6 * d6
        r7 = d7 * d7
        i = 8
        end = n - n % 8
        while i < end:
            d0 = a[lo + i] - c
            d1 = a[lo + i + 1] - c
            d2 = a[lo + i + 2] - c
            d3 = a[lo + i + 3] - c
            d4 = a[lo + i + 4] - c
            d5 = a[lo + i + 5] - c
            d6 = a[lo + i + 6] - c
            d7 = a[lo + i + 7] - c
            r0 += d0 * d0
            r1 += d1 * d1
            r2 += d2 * d2
            r3 += d3 * d3
            r4 += d4 * d4
            r5 += d5 * d5
            r6 += d6 * d6
            r7 += d7 * d7
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            d = a[lo + i] - c
            res += d * d
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pw_sq(a, c, lo, n2) + _pw_sq(a, c, lo + n2, n - n2)


def _pw_contact(f, c, e, lo, n, mx):
    """numpy's pairwise sums (:func:`_pw`) of f and of |e - f| over [lo, lo + n), in one pass that also
    takes the largest |f - c| and |e - f| into mx[0], mx[1] and counts the steps whose c is not positive
    in mx[2] (maxima of non-negative values: the order does not matter)."""
    if n < 8:
        s = 0.0
        g = 0.0
        for i in range(lo, lo + n):
            x = f[i]
            a = math.fabs(e[i] - x)
            s += x
            g += a
            mx[0] = max(mx[0], math.fabs(x - c[i]))
            mx[1] = max(mx[1], a)
            mx[2] += not c[i] > 0.0
        return s, g
    if n <= PW_BLOCK:
        d0 = 0.0
        a0 = 0.0
        bad = 0.0
        r0 = f[lo]
        r1 = f[lo + 1]
        r2 = f[lo + 2]
        r3 = f[lo + 3]
        r4 = f[lo + 4]
        r5 = f[lo + 5]
        r6 = f[lo + 6]
        r7 = f[lo + 7]
        q0 = math.fabs(e[lo] - r0)
        q1 = math.fabs(e[lo + 1] - r1)
        q2 = math.fabs(e[lo + 2] - r2)
        q3 = math.fabs(e[lo + 3] - r3)
        q4 = math.fabs(e[lo + 4] - r4)
        q5 = math.fabs(e[lo + 5] - r5)
        q6 = math.fabs(e[lo + 6] - r6)
        q7 = math.fabs(e[lo + 7] - r7)
        for i in range(lo, lo + 8):
            d0 = max(d0, math.fabs(f[i] - c[i]))
            a0 = max(a0, math.fabs(e[i] - f[i]))
            bad += not c[i] > 0.0
        i = 8
        end = n - n % 8
        while i < end:
            k = lo + i
            x0 = f[k]
            x1 = f[k + 1]
            x2 = f[k + 2]
            x3 = f[k + 3]
            x4 = f[k + 4]
            x5 = f[k + 5]
            x6 = f[k + 6]
            x7 = f[k + 7]
            r0 += x0
            r1 += x1
            r2 += x2
            r3 += x3
            r4 += x4
            r5 += x5
            r6 += x6
            r7 += x7
            g0 = math.fabs(e[k] - x0)
            g1 = math.fabs(e[k + 1] - x1)
            g2 = math.fabs(e[k + 2] - x2)
            g3 = math.fabs(e[k + 3] - x3)
            g4 = math.fabs(e[k + 4] - x4)
            g5 = math.fabs(e[k + 5] - x5)
            g6 = math.fabs(e[k + 6] - x6)
            g7 = math.fabs(e[k + 7] - x7)
            q0 += g0
            q1 += g1
            q2 += g2
            q3 += g3
            q4 += g4
            q5 += g5
            q6 += g6
            q7 += g7
            a0 = max(a0, max(max(max(g0, g1), max(g2, g3)), max(max(g4, g5), max(g6, g7))))
            d0 = max(d0, max(max(max(math.fabs(x0 - c[k]), math.fabs(x1 - c[k + 1])),
                                 max(math.fabs(x2 - c[k + 2]), math.fabs(x3 - c[k + 3]))),
                             max(max(math.fabs(x4 - c[k + 4]), math.fabs(x5 - c[k + 5])),
                                 max(math.fabs(x6 - c[k + 6]), math.fabs(x7 - c[k + 7])))))
            bad += ((not c[k] > 0.0) + (not c[k + 1] > 0.0) + (not c[k + 2] > 0.0) + (not c[k + 3] > 0.0)
                    + (not c[k + 4] > 0.0) + (not c[k + 5] > 0.0) + (not c[k + 6] > 0.0) + (not c[k + 7] > 0.0))
            i += 8
        s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        g = ((q0 + q1) + (q2 + q3)) + ((q4 + q5) + (q6 + q7))
        while i < n:
            k = lo + i
            x = f[k]
            a = math.fabs(e[k] - x)
            s += x
            g += a
            d0 = max(d0, math.fabs(x - c[k]))
            a0 = max(a0, a)
            bad += not c[k] > 0.0
            i += 1
        mx[0] = max(mx[0], d0)
        mx[1] = max(mx[1], a0)
        mx[2] += bad
        return s, g
    n2 = n // 2
    n2 -= n2 % 8
    s1, g1 = _pw_contact(f, c, e, lo, n2, mx)
    s2, g2 = _pw_contact(f, c, e, lo + n2, n - n2, mx)
    return s1 + s2, g1 + g2


def step_crossings(t, f, i0, f0, step, out):
    """The times after t[i0] at which y = (f - f0) / step first reaches 0.02, 0.1 and 0.9 (NaN where never:
    :func:`finplan.sim.metrics.step_metrics`' ``first``, the same values) into out[0:3], the step of
    the last of them (or -1) returned; the search stops there."""
    n = f.shape[0]
    nan = np.nan
    out[0] = nan
    out[1] = nan
    out[2] = nan
    k02 = -1
    k10 = -1
    for k in range(i0, n):
        y = (f[k] - f0) / step
        if k02 < 0 and y >= 0.02:
            k02 = k
            out[0] = t[k] - t[i0]
        if k10 < 0 and y >= 0.1:
            k10 = k
            out[1] = t[k] - t[i0]
        if y >= 0.9:
            out[2] = t[k] - t[i0]
            return k
    return -1


def tail_mean(a, lo):
    """numpy.mean(a[lo:]) of a contiguous float64 row (lo < len(a))."""
    n = a.shape[0] - lo
    return (0.0 + _pw(a, lo, n)) / n


def contact_stats(f, cmd, est, i, out):
    """The contact phase's figures from step i on (the command positive from there) but the force's
    extremes, the same bits as :func:`finplan.sim.metrics.force_stats` of the slice and engine's estimate
    error, into out (4,): force mean, standard deviation, largest |force - command|, mean and largest
    |estimate - force| (out[4]).  Returns 0 where the compiled pass does not vouch for numpy's bits (the
    command not positive at every step from i, a NaN in a sum, no step: the caller takes numpy's
    route), else 1."""
    n = f.shape[0]
    m = n - i
    if m <= 0:
        return 0
    mx = np.zeros(3)
    s, g = _pw_contact(f, cmd, est, i, m, mx)
    s = 0.0 + s
    g = 0.0 + g
    if mx[2] != 0.0:
        return 0
    if s != s or g != g:
        return 0  # a NaN (or infinities of both signs): numpy's maxima would be NaN
    mean = s / m
    out[0] = mean
    out[1] = math.sqrt((0.0 + _pw_sq(f, mean, i, m)) / m)
    out[2] = mx[0]
    out[3] = g / m
    out[4] = mx[1]
    return 1


HAVE_NUMBA = False
try:  # pragma: no branch
    import numba as _nb

    from ..jitload import lean_cache_loads

    lean_cache_loads()
    _exact = dict(cache=True, nogil=True, error_model="numpy")  # no fastmath: numpy's operations, in order
    pw_leaf = _nb.njit(**_exact, inline="always")(pw_leaf)  # not recursive: safe to call from another module
    _pw = _nb.njit(**_exact)(_pw)
    pairwise_sum = _nb.njit(**_exact)(pairwise_sum)
    block_means = _nb.njit(**_exact)(block_means)
    _pw_sq = _nb.njit(**_exact)(_pw_sq)
    _pw_contact = _nb.njit(**_exact)(_pw_contact)
    step_crossings = _nb.njit(**_exact)(step_crossings)
    tail_mean = _nb.njit(**_exact)(tail_mean)
    contact_stats = _nb.njit(**_exact)(contact_stats)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    pass
