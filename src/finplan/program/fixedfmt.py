"""Fixed-point text of whole numpy columns, byte for byte what Python's ``'%.<d>f' % x`` writes.

The writers of large files (trajectory CSV, G-code) format every value of
a column at once instead of calling the formatter once per value:

* each value is scaled to an integer of ``10**d`` units, ``q = rint(|x| 10**d)``;
  the few values whose scaled fraction lies within one float spacing of a
  half (where the rounded product could round the other way from the exact
  binary value) are formatted by Python itself, so every digit is the one
  Python's correctly rounded, round-half-even ``%`` formatting writes;
* the digits come from a 4-digit lookup table, four at a time, into an
  ``(n, width)`` byte block whose unused leading positions hold NUL bytes;
* blocks are laid side by side with separators and the NULs are squeezed
  out of the whole buffer in one pass (:func:`join_rows`).

Values this cannot scale exactly (not finite, or ``|x| 10**d >= 2**52``)
put their whole column through Python's formatter (NaN as an empty field,
as pandas' ``to_csv`` writes it).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["fixed_block", "fixed_column", "int_block", "const_block", "join_rows", "text_block", "repr_column",
           "compiled_rows", "compiled_words", "repr_ready", "HAVE_COMPILED"]

try:  # the optional C formatter (setup.py builds it where a compiler is found): the same bytes, ~4x faster
    from .._fastfmt import format_rows as _format_rows
    from .._fastfmt import format_words as _format_words
except ImportError:  # pragma: no cover - installed without a C compiler
    _format_rows = _format_words = None
#: True when :func:`compiled_rows` can run (finplan._fastfmt was built)
HAVE_COMPILED = _format_rows is not None
#: bytes of text :func:`compiled_rows` formats per call (and per chunk it yields)
COMPILED_CHUNK_BYTES = 1 << 22

#: the largest |x| 10**d formatted from its scaled integer (an exact float integer range, margin kept)
_EXACT_LIMIT = 2.0 ** 52
def _table(blank_zero: bool, zero_fill: bool) -> np.ndarray:
    """(10000,) uint32 whose 4 bytes are the ASCII digits of k: zero-filled, or NUL-padded on the left.

    Built by arithmetic on all 10,000 groups at once (10,000 string formats cost about 5 ms of
    each command's start-up per table); ``blank_zero``: 0 is four NULs, else three and ``0``.
    """
    k = np.arange(10000)
    place = np.array([1000, 100, 10, 1])
    out = ((k[:, None] // place) % 10 + ord("0")).astype(np.uint8)
    if not zero_fill:  # the positions before the first significant digit are NUL
        out[place[None, :] > np.maximum(k, 0 if blank_zero else 1)[:, None]] = 0
    return np.ascontiguousarray(out).view(np.uint32).ravel()


#: 4-digit groups as uint32 of 4 bytes: zero-filled (``0042``), without leading zeros (``\0\042``, 0 blank),
#: and the same with 0 written (the last group of an integer part)
_ZF = _table(False, True)
_NL = _table(True, False)
_NL0 = _table(False, False)
_MINUS, _DOT = ord("-"), ord(".")


def _put(out: np.ndarray, at: int, group: np.ndarray, take: int = 4) -> None:
    """Write the last ``take`` bytes of the (n,) uint32 ``group`` into ``out[:, at:at + take]``."""
    out[:, at:at + take] = group.view(np.uint8).reshape(-1, 4)[:, 4 - take:]


def _zero_filled(out: np.ndarray, at: int, a: np.ndarray, width: int) -> None:
    """The ``width`` ASCII digits of the non-negative int64 ``a``, zero-filled, into ``out[:, at:at + width]``."""
    end = at + width
    while end > at:
        take = min(4, end - at)
        _put(out, end - take, _ZF[a % 10000], take)
        a = a // 10000
        end -= take


def _int_groups(ip: np.ndarray) -> int:
    """How many 4-digit groups the integer parts ``ip`` >= 0 need (at least 1)."""
    top = int(ip.max()) if len(ip) else 0
    return max(1, (len(str(top)) + 3) // 4)


def _int_part(out: np.ndarray, ip: np.ndarray, negative: np.ndarray, groups: int) -> None:
    """An optional ``-`` then the digits of ``ip`` >= 0 without leading zeros into ``out[:, :1 + 4 groups]``."""
    out[:, 0] = np.where(negative, _MINUS, 0)
    higher = np.zeros(len(ip), bool)
    for g in range(groups - 1, -1, -1):
        v = (ip // 10 ** (4 * g)) % 10000 if g else ip % 10000
        blank = _NL0 if g == 0 else _NL
        _put(out, 1 + 4 * (groups - 1 - g), np.where(higher, _ZF[v], blank[v]) if g < groups - 1 else blank[v])
        if g:
            higher |= v != 0


def text_block(texts: Sequence[str]) -> np.ndarray:
    """(n, w) uint8 block of ASCII strings, NUL-padded on the right."""
    arr = np.array([t.encode("ascii") for t in texts], dtype="S")
    if arr.itemsize == 0:
        return np.zeros((len(arr), 0), np.uint8)
    return arr.view(np.uint8).reshape(len(arr), arr.itemsize)


def _python_fixed(x: np.ndarray, decimals: int, nan: str, signed_zero: bool) -> np.ndarray:
    fmt = f"%.{decimals}f"
    zero = fmt % 0.0
    texts = [nan if v != v else fmt % v for v in x.tolist()]
    if not signed_zero:
        texts = [zero if s.startswith("-") and not s.strip("-0.") else s for s in texts]
    return text_block(texts)


class _Fixed:
    """A fixed-point column ready to be written: its width, then its bytes straight into a row buffer."""

    def __init__(self, q: np.ndarray, negative: np.ndarray, decimals: int) -> None:
        self.decimals = decimals
        self.ip, self.fp = np.divmod(q, 10 ** decimals)
        self.negative = negative
        self.groups = _int_groups(self.ip)
        self.shape = (len(q), 1 + 4 * self.groups + (1 + decimals if decimals else 0))

    def write(self, out: np.ndarray) -> None:
        """Fill ``out`` ((n, width) uint8, a view into the row buffer is fine) with the column's text."""
        _int_part(out, self.ip, self.negative, self.groups)
        if self.decimals:
            out[:, 1 + 4 * self.groups] = _DOT
            _zero_filled(out, 2 + 4 * self.groups, self.fp, self.decimals)


def fixed_column(x: np.ndarray, decimals: int, nan: str = "", signed_zero: bool = True) -> "np.ndarray | _Fixed":
    """:func:`fixed_block`'s column for :func:`join_rows`, written into the row buffer itself (no block of its own)."""
    x = np.asarray(x, dtype=np.float64)
    d = int(decimals)
    if not 0 <= d <= 22:
        raise ValueError(f"decimals must be in 0..22, got {decimals}")
    if not len(x):
        return np.zeros((0, 0), np.uint8)
    ax = np.abs(x)
    with np.errstate(over="ignore", invalid="ignore"):
        p = ax * (10.0 ** d)
    pmax = float(p.max())
    if not pmax < _EXACT_LIMIT:  # False for a NaN or an infinity too (p >= 0)
        return _python_fixed(x, d, nan, signed_zero)
    q = np.rint(p)
    r = np.abs(p - q)  # exact: q is within a half of p
    q = q.astype(np.int64)
    # a fraction within a float spacing of a half: spacing(p) <= spacing(pmax), so only r >= 0.5 - that
    near = np.flatnonzero(r >= 0.5 - float(np.spacing(pmax)))
    if len(near):
        near = near[np.abs(r[near] - 0.5) <= np.spacing(p[near])]
        if len(near):
            fmt = f"%.{d}f"
            q[near] = [int((fmt % v).replace(".", "")) for v in ax[near].tolist()]
    negative = np.signbit(x) if signed_zero else np.signbit(x) & (q != 0)
    return _Fixed(q, negative, d)


def fixed_block(x: np.ndarray, decimals: int, nan: str = "", signed_zero: bool = True) -> np.ndarray:
    """(n, w) uint8: ``'%.<decimals>f' % v`` of every value of ``x`` (float, (n,)), NUL-padded.

    Byte for byte Python's (and so pandas' ``float_format``) text, ``-`` kept on a
    value that rounds to zero (``-0.000000``) unless ``signed_zero`` is False (then
    ``0.000000``, as the G-code writer wants); NaN is written as ``nan`` (default:
    the empty field).
    """
    col = fixed_column(x, decimals, nan, signed_zero)
    if isinstance(col, np.ndarray):
        return col
    out = np.empty(col.shape, np.uint8)
    col.write(out)
    return out


def int_block(a: np.ndarray) -> np.ndarray:
    """(n, w) uint8: ``str(v)`` of every value of the integer array ``a``, NUL-padded."""
    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"int_block needs integers, got {a.dtype}")
    if not len(a):
        return np.zeros((0, 0), np.uint8)
    a = a.astype(np.int64)
    if a.min() == np.iinfo(np.int64).min:
        return text_block([str(v) for v in a.tolist()])
    ip = np.abs(a)
    groups = _int_groups(ip)
    out = np.empty((len(a), 1 + 4 * groups), np.uint8)
    _int_part(out, ip, a < 0, groups)
    return out


def const_block(text: str, n: int) -> np.ndarray:
    """(n, len(text)) uint8: the same ASCII text on every row."""
    row = np.frombuffer(text.encode("ascii"), np.uint8)
    return np.broadcast_to(row, (n, len(row)))


def _words(texts: list[str]) -> np.ndarray:
    """(len(texts),) uint32 whose 4 bytes in memory are the 4 ASCII characters of each text."""
    return np.frombuffer("".join(texts).encode("ascii"), np.uint32).copy()


#: the fraction of a 6-decimal value as two words: ``.ddd`` and ``ddd`` + the field's separator
_DOT3 = _words([f".{k:03d}" for k in range(1000)])
_D3_AFTER: dict[bytes, np.ndarray] = {}
#: the word with ``-`` in its first byte (ORed into a field's first word, whose first byte is NUL)
_MINUS_WORD = np.frombuffer(b"-\0\0\0", np.uint32)[0]


def _d3_after(sep: bytes) -> np.ndarray:
    if sep not in _D3_AFTER:
        _D3_AFTER[sep] = _words([f"{k:03d}" + sep.decode("ascii") for k in range(1000)])
    return _D3_AFTER[sep]


def _word_groups(f: _Fixed) -> int:
    """Words for the sign and integer digits of a 6-decimal column: the first holds at most 3 digits."""
    top = int(f.ip.max()) if len(f.ip) else 0
    return max(1, (len(str(top)) + 1 + 3) // 4)


def _write_words(out32: np.ndarray, f: _Fixed, groups: int, after: bytes) -> None:
    """A 6-decimal column as whole words into ``out32`` ((n, groups + 2) uint32): sign and integer part
    right-aligned in ``groups`` words (NUL-padded), then ``.ddd`` and ``ddd<after>``."""
    ip = f.ip
    higher = np.zeros(len(ip), bool)
    for g in range(groups - 1, -1, -1):
        v = (ip // 10 ** (4 * g)) % 10000 if g else ip % 10000
        blank = _NL0 if g == 0 else _NL
        w = np.where(higher, _ZF[v], blank[v]) if g < groups - 1 else blank[v]
        if g == groups - 1:
            w = np.where(f.negative, w | _MINUS_WORD, w)
        out32[:, groups - 1 - g] = w
        if g:
            higher |= v != 0
    hi, lo = np.divmod(f.fp, 1000)
    out32[:, groups] = _DOT3[hi]
    out32[:, groups + 1] = _d3_after(after)[lo]


def join_rows(blocks: Sequence["np.ndarray | _Fixed | _Repr"], sep: str = ",", end: str = "\n") -> bytes:
    """The rows of ``blocks`` (each (n, w_i) uint8, NUL-padded, or a :func:`fixed_column`) joined by ``sep``,
    each row ended by ``end``.

    NUL bytes are padding and are dropped; no block may hold text with a NUL.  Each field and the
    separator after it take a slot of whole 4-byte words in a NUL-filled row buffer; a 6-decimal
    :func:`fixed_column` with a one-character separator after it is written a word at a time (its
    4-digit groups, ``.ddd`` and ``ddd,`` straight from tables), any other field byte by byte.
    """
    if not blocks:
        return b""
    n = blocks[0].shape[0]
    s, e = sep.encode("ascii"), end.encode("ascii")
    plan = []
    at = 0
    for i, b in enumerate(blocks):
        if b.shape[0] != n:
            raise ValueError(f"join_rows: block {i} has {b.shape[0]} rows, expected {n}")
        after = e if i == len(blocks) - 1 else s
        if isinstance(b, _Fixed) and b.decimals == 6 and len(after) == 1:
            groups = _word_groups(b)
            plan.append((b, at, groups, after))
            at += 4 * (groups + 2)
        else:
            plan.append((b, at, None, after))
            at += -(-(b.shape[1] + len(after)) // 4) * 4
    buf = np.zeros((n, at), np.uint8)
    buf32 = buf.view(np.uint32)
    for b, a, groups, after in plan:
        if groups is not None:
            _write_words(buf32[:, a // 4:a // 4 + groups + 2], b, groups, after)
            continue
        w = b.shape[1]
        if isinstance(b, (_Fixed, _Repr)):
            b.write(buf[:, a:a + w])
        else:
            buf[:, a:a + w] = b
        if after:
            buf[:, a + w:a + w + len(after)] = np.frombuffer(after, np.uint8)
    return buf.tobytes().translate(None, b"\0")  # bytes.translate deletes in one C pass, ~1.7x a boolean mask


class _Repr:
    """A column of rounded floats as ``repr`` writes them, ready to be written into a row buffer."""

    def __init__(self, fixed: _Fixed, keep: np.ndarray, patch: dict[int, bytes]) -> None:
        self.fixed, self.keep, self.patch = fixed, keep, patch
        self.shape = fixed.shape

    def write(self, out: np.ndarray) -> None:
        f = self.fixed
        f.write(out)
        frac = out[:, 2 + 4 * f.groups:]
        frac *= np.arange(f.decimals, dtype=np.int64)[None, :] < self.keep[:, None]  # trailing zeros to NUL
        for i, text in self.patch.items():
            out[i, :] = 0
            out[i, :len(text)] = np.frombuffer(text, np.uint8)


def repr_column(x: np.ndarray, decimals: int, nan: str = "null") -> "np.ndarray | _Repr":
    """The column :func:`join_rows` writes as ``repr(v)`` of ``v = np.round(x, decimals) + 0.0``, per value.

    Byte for byte what :func:`json.dumps` writes for ``np.round(x, decimals).tolist()`` (non-finite
    values as ``nan``: JSON's ``null``).  numpy rounds ``x`` as ``rint(x 10**d) / 10**d``; while
    ``|x| 10**d < 2**52`` that quotient's shortest round-trip text (``repr``) is the scaled
    integer's digits with the point ``d`` places from the right and trailing zeros dropped (one
    kept: ``3.0``), since no other number of at most ``d`` decimals lies within half a float spacing
    of it.  Values below ``1e-4`` (``repr`` writes ``1.2e-05``) are formatted by Python; a column
    holding values that cannot be scaled exactly goes through Python whole.
    """
    x = np.asarray(x, dtype=np.float64)
    d = int(decimals)
    if not 1 <= d <= 22:
        raise ValueError(f"decimals must be in 1..22, got {decimals}")
    if not len(x):
        return np.zeros((0, 0), np.uint8)
    f = 10.0 ** d
    with np.errstate(over="ignore", invalid="ignore"):
        q = np.rint(x * f)
    aq = np.abs(q)
    if not (np.all(np.isfinite(aq)) and float(aq.max()) < _EXACT_LIMIT):
        v = q / f + 0.0
        return text_block([repr(t) if t == t and abs(t) != float("inf") else nan for t in v.tolist()])
    qi = aq.astype(np.int64)
    fixed = _Fixed(qi, q < 0, d)
    fp = fixed.fp
    keep = np.full(len(qi), d, np.int64)
    for k in range(1, d):  # keep = d minus the trailing zeros of the fraction, at least 1
        keep -= (fp % (10 ** k) == 0)
    small = np.flatnonzero((qi != 0) & (qi < 10 ** (d - 4))) if d > 4 else np.zeros(0, np.int64)
    patch = {}
    if len(small):
        v = q[small] / f + 0.0
        patch = {int(i): repr(t).encode("ascii") for i, t in zip(small.tolist(), v.tolist())}
        if max(len(t) for t in patch.values()) > fixed.shape[1]:  # wider than the fixed-point text
            return text_block([repr(t) for t in (q / f + 0.0).tolist()])
    return _Repr(fixed, keep, patch)


def compiled_rows(columns: Sequence[tuple[np.ndarray, "int | None"]], tail: str = "", sep: str = ",",
                  end: str = "\n", chunk_bytes: int = COMPILED_CHUNK_BYTES, threads: "int | None" = None, *,
                  lead: str = "", style: str = "fixed"):
    """The rows of ``columns`` as text, formatted by the compiled formatter, in order, as bytearray chunks.

    ``columns``: ``(values, decimals)`` per field, ``decimals`` None for an integer column (``str(v)``).
    ``style="fixed"``: each float as ``'%.<decimals>f' % v`` with NaN as the empty field, exactly as
    :func:`fixed_column` and :func:`int_block` write them through :func:`join_rows`; ``style="repr"``:
    as ``repr(np.round(v, decimals) + 0.0)``, exactly as :func:`repr_column` (JSON's rows; a ValueError
    for a value that is not finite or has ``|v| 10**decimals >= 2**52``: check with :func:`repr_ready`).
    Each row is ``lead``, the fields joined by ``sep``, then ``tail`` (constant text, after one more
    ``sep``) and ``end``.  With ``threads`` > 1 the blocks of rows are formatted by that many threads
    at once (the formatter runs without the GIL), the chunks still yielded in order; by default two
    where the process may use two CPUs, by the simulation's rule (:func:`finplan.sim.pages.helper_cpus`:
    one in a campaign's worker, or with ``FINPLAN_SIM_THREADS=1``).  Raises
    RuntimeError where the formatter was not built (check :data:`HAVE_COMPILED`).
    """
    if _format_rows is None:
        raise RuntimeError("finplan._fastfmt was not built: use join_rows")
    if style not in ("fixed", "repr"):
        raise ValueError(f"compiled_rows: style must be fixed or repr, got {style!r}")
    n = len(columns[0][0]) if columns else 0
    cols = tuple(np.asarray(v, np.float64) if d is not None else np.asarray(v).astype(np.int64, copy=False)
                 for v, d in columns)
    decs = tuple(-1 if d is None else int(d) for _, d in columns)
    tail_b, end_b, lead_b = tail.encode("ascii"), end.encode("ascii"), lead.encode("ascii")
    size = max(int(chunk_bytes), 64 * 1024)
    kind = 1 if style == "repr" else 0

    def block(a: int, b: int) -> list[bytearray]:
        out = []
        while a < b:
            buf = bytearray(size)
            a, used = _format_rows(buf, cols, decs, tail_b, a, b, sep, end_b, lead_b, False, kind)
            del buf[used:]
            out.append(buf)
        return out

    # rows per block: about one chunk of text (a row's text is at most 32 bytes a value, plus the rest)
    rows = max(1, size // (32 * len(cols) + len(tail_b) + len(lead_b) + len(end_b) + 1))
    bounds = [(a, min(a + rows, n)) for a in range(0, n, rows)]
    if threads is None:
        from ..sim.pages import helper_cpus

        threads = min(2, helper_cpus())
    if threads <= 1 or len(bounds) < 4:
        for a, b in bounds:
            yield from block(a, b)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        ahead = [pool.submit(block, a, b) for a, b in bounds[:threads]]
        for k in range(len(bounds)):
            done = ahead.pop(0)
            if k + threads < len(bounds):
                ahead.append(pool.submit(block, *bounds[k + threads]))
            yield from done.result()


def repr_ready(x: np.ndarray, decimals: int) -> bool:
    """True when :func:`compiled_rows`' ``repr`` style can write every value of ``x``: all finite, with
    ``|rint(x 10**decimals)| < 2**52`` (else :func:`repr_column`, which hands those to Python)."""
    x = np.asarray(x, dtype=np.float64)
    if not len(x):
        return True
    with np.errstate(over="ignore", invalid="ignore"):
        top = float(np.max(np.abs(x))) * 10.0 ** int(decimals)
    return bool(np.isfinite(top) and top < _EXACT_LIMIT - 1)


def compiled_words(columns: Sequence[np.ndarray], decimals: Sequence[int], words: Sequence[str],
                   lead_index: np.ndarray, leads: Sequence[str], tail_index: np.ndarray, tails: Sequence[str],
                   chunk_bytes: int = COMPILED_CHUNK_BYTES) -> bytes:
    """G-code lines by the compiled formatter, each ended by a newline: per row ``leads[lead_index[r]]``,
    then per column ``words[c]`` and its value as :func:`fixed_block` ``(v, decimals[c], nan="nan",
    signed_zero=False)`` writes it, then ``tails[tail_index[r]]``.  Raises RuntimeError where the
    formatter was not built (check :data:`HAVE_COMPILED`)."""
    if _format_words is None:
        raise RuntimeError("finplan._fastfmt was not built: use join_rows")
    cols = tuple(np.asarray(v, np.float64) for v in columns)
    n = len(cols[0]) if cols else 0
    li = np.ascontiguousarray(lead_index, np.uint8)
    ti = np.ascontiguousarray(tail_index, np.uint8)
    args = (tuple(int(d) for d in decimals), tuple(w.encode("ascii") for w in words))
    tables = (tuple(t.encode("ascii") for t in leads), tuple(t.encode("ascii") for t in tails))
    parts, row = [], 0
    size = max(int(chunk_bytes), 64 * 1024)
    while row < n:
        buf = bytearray(size)
        row, used = _format_words(buf, cols, args[0], args[1], row, n, li, tables[0], ti, tables[1])
        del buf[used:]
        parts.append(buf)
    return b"".join(parts)
