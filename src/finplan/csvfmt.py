"""Whole-array CSV formatting with the bytes of ``numpy.savetxt(fmt="%.<p>g")``.

:func:`format_g_rows` formats a (n, m) float array as ``m`` comma-separated
columns per line, each value as C's ``%.<p>g`` (what ``numpy.savetxt`` and
Python's ``%`` operator write), in one compiled pass instead of one Python
format call per row.

How the digits are made exact: a value a = |x| is scaled by one correctly
rounded multiplication (or division) by an exact power of ten, 10^k with
|k| <= 22, to the range [10^(p-1), 10^p); the scaled value then errs by at most
half an ulp of about 10^9, i.e. about 1e-7, so rounding it to an integer gives
the correctly rounded p significant digits unless its fraction lies within
:data:`TIE_BAND` of one half.  Those few values (and |k| > 22, far outside a
trace's range) are formatted by Python's own ``%`` (the reference), so every
byte equals ``numpy.savetxt``'s.  Without numba the whole array goes through
one Python ``%`` call (same bytes, about 2x faster than ``savetxt``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["format_g_rows", "TIE_BAND", "HAVE_NUMBA"]

#: values whose scaled fraction is this close to 0.5 are formatted by Python (a possible rounding tie)
TIE_BAND = 1.0 / 1048576.0   # 2^-20, about 1e-6: ten times the scaling's worst error at p = 9
_WIDTH = 32                  # scratch bytes per value: sign, 17 digits, '.', 'e-308' fit


def _format_values(flat, precision, scratch, length):
    """Format every value of ``flat`` into ``scratch[i, :length[i]]``; length -1 marks a value for Python."""
    p10 = np.empty(23)
    p10[0] = 1.0
    for q in range(1, 23):
        p10[q] = p10[q - 1] * 10.0
    lo = p10[precision - 1]
    hi = p10[precision]
    digs = np.empty(24, dtype=np.uint8)
    for i in range(flat.shape[0]):
        x = flat[i]
        row = scratch[i]
        pos = 0
        if x != x:
            row[0], row[1], row[2] = 110, 97, 110          # nan
            length[i] = 3
            continue
        neg = math.copysign(1.0, x) < 0.0
        a = -x if neg else x
        if neg:
            row[0] = 45
            pos = 1
        if a == math.inf:
            row[pos], row[pos + 1], row[pos + 2] = 105, 110, 102   # inf
            length[i] = pos + 3
            continue
        if a == 0.0:
            row[pos] = 48
            length[i] = pos + 1
            continue
        # decimal exponent from the binary one (within one; the loop below corrects it)
        e = int(math.floor((math.frexp(a)[1] - 1) * 0.30102999566398120))
        m = 0
        ok = False
        for _ in range(5):
            k = precision - 1 - e
            if 0 <= k <= 22:
                sc = a * p10[k]
            elif -22 <= k < 0:
                sc = a / p10[-k]
            else:
                break
            fl = math.floor(sc)
            fr = sc - fl
            if abs(fr - 0.5) < TIE_BAND:
                break
            mm = fl + 1.0 if fr > 0.5 else fl
            if mm >= hi:
                e += 1
            elif mm < lo:
                e -= 1
            else:
                m = int(mm)
                ok = True
                break
        if not ok:
            length[i] = -1
            continue
        # the p digits of m, most significant first, and the trailing zeros
        for q in range(precision - 1, -1, -1):
            digs[q] = 48 + m % 10
            m //= 10
        nd = precision
        while nd > 1 and digs[nd - 1] == 48:
            nd -= 1
        if -4 <= e < precision:  # fixed notation
            if e < 0:
                row[pos] = 48
                row[pos + 1] = 46
                pos += 2
                for _ in range(-e - 1):
                    row[pos] = 48
                    pos += 1
                for q in range(nd):
                    row[pos] = digs[q]
                    pos += 1
            else:
                for q in range(e + 1):
                    row[pos] = digs[q]
                    pos += 1
                if nd > e + 1:
                    row[pos] = 46
                    pos += 1
                    for q in range(e + 1, nd):
                        row[pos] = digs[q]
                        pos += 1
        else:  # exponent notation: d.ddd e+XX
            row[pos] = digs[0]
            pos += 1
            if nd > 1:
                row[pos] = 46
                pos += 1
                for q in range(1, nd):
                    row[pos] = digs[q]
                    pos += 1
            row[pos] = 101
            row[pos + 1] = 45 if e < 0 else 43
            pos += 2
            ae = -e if e < 0 else e
            if ae >= 100:
                row[pos] = 48 + ae // 100
                pos += 1
            row[pos] = 48 + (ae // 10) % 10
            row[pos + 1] = 48 + ae % 10
            pos += 2
        length[i] = pos


def _join(scratch, length, ncol, delim, newline, out):
    """Concatenate the formatted values, ``delim`` between columns and ``newline`` after each row."""
    pos = 0
    for i in range(length.shape[0]):
        for q in range(length[i]):
            out[pos] = scratch[i, q]
            pos += 1
        out[pos] = newline if (i + 1) % ncol == 0 else delim
        pos += 1
    return pos


HAVE_NUMBA = False
try:
    from numba import njit as _njit

    from .jitload import lean_cache_loads

    lean_cache_loads()
    _format_values = _njit(cache=True, nogil=True)(_format_values)
    _join = _njit(cache=True, nogil=True)(_join)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    pass


def _python_rows(data: np.ndarray, precision: int, delimiter: str, newline: str) -> str:
    n, m = data.shape
    row = delimiter.join([f"%.{precision}g"] * m) + newline
    return (row * n) % tuple(data.ravel().tolist())


def format_g_rows(data: np.ndarray, precision: int = 9, delimiter: str = ",", newline: str = "\n") -> str:
    """Rows of ``data`` as text, each value as ``%.<precision>g``: the bytes of ``numpy.savetxt``.

    Parameters
    ----------
    data : (n, m) float - the table (one row per line).
    precision : significant digits (1..17).
    delimiter, newline : one ASCII character each for the compiled path (anything else, or a precision
        above 9, goes through Python's ``%``: same bytes, slower).

    Returns
    -------
    str - ``n`` lines of ``m`` values, each line ended by ``newline`` (empty for n = 0).
    """
    a = np.ascontiguousarray(np.asarray(data, dtype=np.float64))
    if a.ndim != 2:
        raise ValueError(f"format_g_rows: needs a 2-D array, got shape {a.shape}")
    n, m = a.shape
    if n == 0 or m == 0:
        return newline * n if m == 0 else ""
    if not (1 <= precision <= 17):
        raise ValueError(f"format_g_rows: precision must be 1..17, got {precision}")
    simple = len(delimiter) == 1 and len(newline) == 1 and delimiter.isascii() and newline.isascii()
    if not (HAVE_NUMBA and simple and precision <= 9):  # p <= 9: the scaling's error stays below TIE_BAND
        return _python_rows(a, precision, delimiter, newline)
    flat = a.ravel()
    scratch = np.empty((flat.size, _WIDTH), dtype=np.uint8)
    length = np.empty(flat.size, dtype=np.int64)
    _format_values(flat, precision, scratch, length)
    for i in np.nonzero(length < 0)[0]:  # possible rounding ties: Python's % is the reference
        text = (f"%.{precision}g" % float(flat[i])).encode("ascii")
        scratch[i, : len(text)] = np.frombuffer(text, dtype=np.uint8)
        length[i] = len(text)
    out = np.empty(int(length.sum()) + flat.size, dtype=np.uint8)
    used = _join(scratch, length, m, ord(delimiter), ord(newline), out)
    return out[:used].tobytes().decode("ascii")
