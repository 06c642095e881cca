"""The trace writer: rows of ``%.<p>g`` values, the bytes of ``numpy.savetxt``, in one compiled pass.

:func:`format_rows` writes each value straight into the output buffer (no
per-value scratch and no second pass to join them), making the ``p``
significant digits two at a time from a table of the hundred digit pairs.
How the digits are made exact is :mod:`finplan.csvfmt`'s: a value is scaled
to [10^(p-1), 10^p) by one correctly rounded multiplication or division by an
exact power of ten (|k| <= 22) and rounded to an integer; a value whose scaled
fraction lies within :data:`finplan.csvfmt.TIE_BAND` of one half (a possible
rounding tie), or that needs |k| > 22, is left out by the compiled pass, which
records where it belongs, and formatted by Python's ``%`` (the reference).
Every byte equals ``numpy.savetxt(fmt="%.<p>g")``'s (tested against it).
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np

from ..csvfmt import TIE_BAND
from ..csvfmt import format_g_rows as _reference_rows

__all__ = ["format_rows", "format_columns", "format_column_chunks", "HAVE_NUMBA", "MAX_BYTES"]

#: the most bytes one value takes: sign, up to 9 digits, '.', leading zeros of 1e-4, 'e-308' fit in 24
MAX_BYTES = 24


def _pairs() -> np.ndarray:
    """The 100 two-digit pairs '00'..'99' as (100, 2) ASCII codes."""
    p = np.empty((100, 2), dtype=np.uint8)
    for i in range(100):
        p[i, 0] = 48 + i // 10
        p[i, 1] = 48 + i % 10
    return p


_PAIRS = _pairs()


def _digits(m, nd, pairs, digs):
    """The ``nd`` decimal digits of ``m`` (0 <= m < 10^nd, leading zeros kept) into digs[0:nd]."""
    if nd == 9:  # the trace's precision: a fixed split, unsigned divisions by constants, no loop
        u = np.uint64(m)
        hi = u // np.uint64(10000)          # the first five digits
        lo = u - hi * np.uint64(10000)
        h1 = hi // np.uint64(10000)         # the first digit
        h2 = hi - h1 * np.uint64(10000)
        a = h2 // np.uint64(100)
        b = h2 - a * np.uint64(100)
        c = lo // np.uint64(100)
        d = lo - c * np.uint64(100)
        digs[0] = np.uint8(48) + np.uint8(h1)
        digs[1] = pairs[a, 0]
        digs[2] = pairs[a, 1]
        digs[3] = pairs[b, 0]
        digs[4] = pairs[b, 1]
        digs[5] = pairs[c, 0]
        digs[6] = pairs[c, 1]
        digs[7] = pairs[d, 0]
        digs[8] = pairs[d, 1]
        return
    pos = nd
    if nd > 4:  # the last four digits apart: two short chains of divisions instead of one long one
        hi = m // 10000
        lo = m - hi * 10000
        a = lo // 100
        b = lo - a * 100
        digs[pos - 2] = pairs[b, 0]
        digs[pos - 1] = pairs[b, 1]
        digs[pos - 4] = pairs[a, 0]
        digs[pos - 3] = pairs[a, 1]
        pos -= 4
        m = hi
    while pos >= 2:
        q = m // 100
        r = m - q * 100
        digs[pos - 2] = pairs[r, 0]
        digs[pos - 1] = pairs[r, 1]
        pos -= 2
        m = q
    if pos == 1:
        digs[0] = 48 + m


def _format_rows(data, bits, precision, delim, newline, pairs, out, tie_idx, tie_pos):
    """Format ``data`` (n, m) into ``out``; returns (bytes used, number of values left to Python).

    ``bits`` is ``data`` viewed as uint64 (the binary exponent read from it, not by frexp).

    A value left out (a possible rounding tie, or a scale beyond 10^22) takes no bytes; its flat index and
    the output position where its text belongs are recorded in tie_idx, tie_pos.  A value with the bits of
    the one above it in its column (formatted here) takes that one's text, copied.
    """
    p10 = np.empty(23)
    p10[0] = 1.0
    for q in range(1, 23):
        p10[q] = p10[q - 1] * 10.0
    lo = p10[precision - 1]
    hi = p10[precision]
    digs = np.zeros(24, dtype=np.uint8)
    n, ncol = data.shape
    pos = 0
    nt = 0
    # each column's last value formatted here (its bits, where its text starts and its length): a value
    # with the same bits as the one above it takes the same text, copied (a command, a notch frequency, a
    # coordinate of a straight stretch repeat from row to row)
    last_bits = np.zeros(ncol, dtype=np.uint64)
    last_pos = np.full(ncol, -1, dtype=np.int64)
    last_len = np.zeros(ncol, dtype=np.int64)
    for i in range(n):
        for jc in range(ncol):
            x = data[i, jc]
            xb = bits[i, jc]
            if last_pos[jc] >= 0 and xb == last_bits[jc]:
                src = last_pos[jc]
                ln = last_len[jc]
                for q in range(ln):
                    out[pos + q] = out[src + q]
                last_pos[jc] = pos
                pos += ln
                out[pos] = newline if jc == ncol - 1 else delim
                pos += 1
                continue
            start = pos
            nt0 = nt
            if x != x:
                out[pos] = 110
                out[pos + 1] = 97
                out[pos + 2] = 110          # nan
                pos += 3
            else:
                neg = math.copysign(1.0, x) < 0.0
                a = -x if neg else x
                if neg:
                    out[pos] = 45
                    pos += 1
                if a == math.inf:
                    out[pos] = 105
                    out[pos + 1] = 110
                    out[pos + 2] = 102      # inf
                    pos += 3
                elif a == 0.0:
                    out[pos] = 48
                    pos += 1
                else:
                    # decimal exponent from the binary one (within one; corrected below)
                    e = int(math.floor((np.int64((bits[i, jc] >> np.uint64(52)) & np.uint64(2047)) - 1023) * 0.30102999566398120))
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
                        fl = np.floor(sc)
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
                        if neg:
                            pos -= 1        # Python writes the sign too
                        tie_idx[nt] = i * ncol + jc
                        tie_pos[nt] = pos
                        nt += 1
                    else:
                        _digits(m, precision, pairs, digs)
                        nd = precision
                        while nd > 1 and digs[nd - 1] == 48:
                            nd -= 1
                        if -4 <= e < precision:  # fixed notation; whole blocks of 9 digits stored
                            # unconditionally (the buffer has room), the position moved by what is kept
                            if e < 0:
                                out[pos] = 48
                                out[pos + 1] = 46
                                out[pos + 2] = 48
                                out[pos + 3] = 48
                                out[pos + 4] = 48
                                pos += 1 - e
                                for q in range(9):
                                    out[pos + q] = digs[q]
                                pos += nd
                            else:
                                for q in range(9):
                                    out[pos + q] = digs[q]
                                pos += e + 1
                                out[pos] = 46
                                for q in range(9):
                                    out[pos + 1 + q] = digs[e + 1 + q]
                                if nd > e + 1:
                                    pos += nd - e
                        else:  # exponent notation: d.ddd e+XX
                            out[pos] = digs[0]
                            pos += 1
                            if nd > 1:
                                out[pos] = 46
                                pos += 1
                                for q in range(1, nd):
                                    out[pos] = digs[q]
                                    pos += 1
                            out[pos] = 101
                            out[pos + 1] = 45 if e < 0 else 43
                            pos += 2
                            ae = -e if e < 0 else e
                            if ae >= 100:
                                out[pos] = 48 + ae // 100
                                pos += 1
                            out[pos] = 48 + (ae // 10) % 10
                            out[pos + 1] = 48 + ae % 10
                            pos += 2
            if nt == nt0:  # formatted here (not left to Python): the next equal value copies it
                last_bits[jc] = xb
                last_pos[jc] = start
                last_len[jc] = pos - start
            else:
                last_pos[jc] = -1
            out[pos] = newline if jc == ncol - 1 else delim
            pos += 1
    return pos, nt


HAVE_NUMBA = False
try:
    from numba import njit as _njit

    from ..jitload import lean_cache_loads

    lean_cache_loads()
    _digits = _njit(cache=True, nogil=True, inline="always")(_digits)
    _format_rows = _njit(cache=True, nogil=True)(_format_rows)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    pass


def format_rows(data: np.ndarray, precision: int = 9, delimiter: str = ",", newline: str = "\n") -> str:
    """Rows of ``data`` as text, each value as ``%.<precision>g``: the bytes of ``numpy.savetxt``.

    Parameters
    ----------
    data : (n, m) float - the table (one row per line).
    precision : significant digits (1..17; above 9, or without numba, :func:`finplan.csvfmt.format_g_rows`).
    delimiter, newline : one ASCII character each for the compiled pass (else the same fallback).

    Returns
    -------
    str - ``n`` lines of ``m`` values, each line ended by ``newline`` (empty for n = 0).
    """
    a = np.ascontiguousarray(np.asarray(data, dtype=np.float64))
    if a.ndim != 2:
        raise ValueError(f"format_rows: needs a 2-D array, got shape {a.shape}")
    n, m = a.shape
    simple = len(delimiter) == 1 and len(newline) == 1 and delimiter.isascii() and newline.isascii()
    if n == 0 or m == 0 or not (HAVE_NUMBA and simple and 1 <= precision <= 9):
        return _reference_rows(a, precision, delimiter, newline)
    out = np.empty(a.size * (MAX_BYTES + 1) + 32, dtype=np.uint8)  # touched only as far as written; the
    # last 32 bytes take the whole-block stores past the last value
    tie_idx = np.empty(a.size, dtype=np.int64)
    tie_pos = np.empty(a.size, dtype=np.int64)
    used, nt = _format_rows(a, a.view(np.uint64), precision, ord(delimiter), ord(newline), _PAIRS, out, tie_idx, tie_pos)
    body = memoryview(out)[:used]
    if nt == 0:
        return str(body, "ascii")
    # the values left out, formatted by Python's % where they belong
    flat = a.ravel()
    parts = []
    start = 0
    for q in range(nt):
        p = int(tie_pos[q])
        parts.append(body[start:p])
        parts.append((f"%.{precision}g" % float(flat[tie_idx[q]])).encode("ascii"))
        start = p
    parts.append(body[start:])
    return b"".join(parts).decode("ascii")


#: values of a trace from which :func:`format_columns` formats its second half of the rows in a second thread
#: (when this process may use two CPUs): about 10 ms of formatting
THREAD_VALUES = 400_000


def _threads_for(values: int) -> int:
    """Threads :func:`format_columns` formats ``values`` values with (1 or 2)."""
    if values < THREAD_VALUES:
        return 1
    from .pages import helper_cpus

    return 2 if helper_cpus() >= 2 else 1


def _format_range(cols: "list[np.ndarray]", r0: int, r1: int, fmt: tuple[int, int, int], out: np.ndarray,
                  pos: int) -> tuple[int, list[tuple[int, float]]]:
    """Rows r0..r1-1 of the columns formatted into ``out`` from byte ``pos``, a block of :data:`BLOCK_ROWS`
    rows at a time: (the byte after the last, [(byte position, value) of the values left to Python])."""
    precision, delim, nl = fmt
    m = len(cols)
    blk = max(1, min(r1 - r0, BLOCK_ROWS))
    block = np.empty((blk, m))
    tie_idx = np.empty(blk * m, dtype=np.int64)
    tie_pos = np.empty(blk * m, dtype=np.int64)
    ties: list[tuple[int, float]] = []
    for a in range(r0, r1, blk):
        b_ = min(r1, a + blk)
        b = block[:b_ - a]
        for j, c in enumerate(cols):
            b[:, j] = c[a:b_]
        used, nt = _format_rows(b, b.view(np.uint64), precision, delim, nl, _PAIRS, out[pos:], tie_idx, tie_pos)
        flat = b.ravel()
        ties.extend((pos + int(tie_pos[q]), float(flat[tie_idx[q]])) for q in range(nt))
        pos += used
    return pos, ties


#: rows formatted per call of the compiled pass by :func:`format_columns` (a reused (rows, m) block of the
#: columns: no table of the whole trace is made)
BLOCK_ROWS = 4096


def format_columns(columns: "list[np.ndarray]", precision: int = 9, header: str = "", delimiter: str = ",",
                   newline: str = "\n") -> "bytes | memoryview":
    """``header`` then one line per row of the columns, each value as ``%.<precision>g``: the bytes of
    :func:`format_rows` on ``numpy.column_stack(columns)``, without that table (the columns are copied a
    block of :data:`BLOCK_ROWS` rows at a time into one reused block).  A trace of :data:`THREAD_VALUES` values
    or more has its second half of the rows formatted by a second thread where this process may use two
    CPUs (the compiled pass releases the GIL): the same bytes.

    Parameters
    ----------
    columns : m arrays of shape (n,), float (strided views are fine).
    precision, delimiter, newline : as :func:`format_rows`.
    header : ASCII text put first (e.g. the CSV header line with its newline).

    Returns
    -------
    bytes-like (``bytes`` or a ``memoryview`` of ASCII bytes): ``str(result, "ascii")`` is the text.
    """
    cols = [np.asarray(c, dtype=np.float64) for c in columns]
    hb = header.encode("ascii")
    m = len(cols)
    n = cols[0].shape[0] if m else 0
    if any(c.ndim != 1 or c.shape[0] != n for c in cols):
        raise ValueError("format_columns: needs 1-D columns of one length")
    simple = len(delimiter) == 1 and len(newline) == 1 and delimiter.isascii() and newline.isascii()
    if n == 0 or m == 0 or not (HAVE_NUMBA and simple and 1 <= precision <= 9):
        table = np.column_stack(cols) if m else np.zeros((0, 0))
        return hb + format_rows(table, precision, delimiter, newline).encode("ascii")
    out = np.empty(len(hb) + n * m * (MAX_BYTES + 1) + 32, dtype=np.uint8)  # touched as far as written
    out[:len(hb)] = np.frombuffer(hb, dtype=np.uint8)
    fmt = (precision, ord(delimiter), ord(newline))
    half = n // 2 if _threads_for(n * m) > 1 else n
    if half < n:  # the second half of the rows by a second thread, into a buffer of its own
        from concurrent.futures import ThreadPoolExecutor

        out2 = np.empty((n - half) * m * (MAX_BYTES + 1) + 32, dtype=np.uint8)
        with ThreadPoolExecutor(1, thread_name_prefix="finplan-trace") as pool:
            second = pool.submit(_format_range, cols, half, n, fmt, out2, 0)
            pos, ties = _format_range(cols, 0, half, fmt, out, len(hb))
            used2, ties2 = second.result()
        out[pos:pos + used2] = out2[:used2]
        ties.extend((pos + p, v) for p, v in ties2)
        pos += used2
    else:
        pos, ties = _format_range(cols, 0, n, fmt, out, len(hb))
    return _with_ties(memoryview(out)[:pos], ties, precision)


def _with_ties(body: memoryview, ties: list, precision: int) -> "memoryview | bytes":
    """``body`` with the values the compiled formatter left out (``(position, value)`` pairs, in order)
    formatted by Python's ``%`` where they belong."""
    if not ties:
        return body
    parts = []
    start = 0
    for p, v in ties:
        parts.append(body[start:p])
        parts.append((f"%.{precision}g" % v).encode("ascii"))
        start = p
    parts.append(body[start:])
    return b"".join(parts)


#: rows per chunk of :func:`format_column_chunks` (about 0.4 MB of a 12-column trace)
CHUNK_ROWS = 16384


def format_column_chunks(columns: "list[np.ndarray]", precision: int = 9, header: str = "", delimiter: str = ",",
                         newline: str = "\n", chunk_rows: int | None = None) -> "Iterator[bytes | memoryview]":
    """:func:`format_columns`' bytes as consecutive chunks of ``chunk_rows`` rows (default :data:`CHUNK_ROWS`;
    the header with the first):
    joined, the same bytes.  Each chunk is formatted when the next one is asked for, into a buffer of its own
    (a consumer may keep it), so that writing one overlaps the formatting of the next
    (:func:`finplan.fileio.write_chunks`); a trace of :data:`THREAD_VALUES` values or more has every second
    chunk formatted by a second thread where this process may use two CPUs (the same bytes)."""
    cols = [np.asarray(c, dtype=np.float64) for c in columns]
    m = len(cols)
    n = cols[0].shape[0] if m else 0
    if any(c.ndim != 1 or c.shape[0] != n for c in cols):
        raise ValueError("format_column_chunks: needs 1-D columns of one length")
    step = max(1, int(CHUNK_ROWS if chunk_rows is None else chunk_rows))
    if n <= step:
        yield format_columns(cols, precision, header, delimiter, newline)
        return
    starts = list(range(0, n, step))

    def chunk(a: int) -> "bytes | memoryview":
        return _format_chunk([c[a:a + step] for c in cols], precision, header if a == 0 else "", delimiter,
                             newline)

    if _threads_for(n * m) < 2:
        for a in starts:
            yield chunk(a)
        return
    # a trace worth it, two CPUs: every second chunk formatted by a helper thread while this one formats the
    # chunk before it (the compiled pass releases the GIL); the chunks come out in order, the same bytes
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1, thread_name_prefix="finplan-trace") as pool:
        for i in range(0, len(starts), 2):
            ahead = pool.submit(chunk, starts[i + 1]) if i + 1 < len(starts) else None
            yield chunk(starts[i])
            if ahead is not None:
                yield ahead.result()


def _format_chunk(cols: "list[np.ndarray]", precision: int, header: str, delimiter: str,
                  newline: str) -> "bytes | memoryview":
    """One chunk of :func:`format_column_chunks`: :func:`format_columns` in this thread (no second half)."""
    simple = len(delimiter) == 1 and len(newline) == 1 and delimiter.isascii() and newline.isascii()
    if not (HAVE_NUMBA and simple and 1 <= precision <= 9):
        return format_columns(cols, precision, header, delimiter, newline)
    hb = header.encode("ascii")
    n, m = cols[0].shape[0], len(cols)
    out = np.empty(len(hb) + n * m * (MAX_BYTES + 1) + 32, dtype=np.uint8)
    out[:len(hb)] = np.frombuffer(hb, dtype=np.uint8)
    pos, ties = _format_range(cols, 0, n, (precision, ord(delimiter), ord(newline)), out, len(hb))
    return _with_ties(memoryview(out)[:pos], ties, precision)
