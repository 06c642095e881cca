"""The G-code move reader of finplan.limits before the two readers were merged (``program_move_arrays``
of finplan/program/gcode.py as of commit 7b25775, with its block-by-block fallback), kept verbatim as
the reference the one reader (finplan.program.gcode_read.move_arrays) is compared with, in tests and in
bench/bench_gcode_read.py and bench/bench_commands.py's [4] section.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

import numpy as np

from finplan.units import S_PER_MIN

_WORDS = re.compile(r"([A-Z])([+-]?(?:\d+\.?\d*|\.\d+))")


class ProgramMoves(NamedTuple):
    """The moves of a G-code text as whole arrays (one row per G0/G1/G2/G3 block with an axis word).

    line : (n,) int64, the block's program line (1-based).
    motion : (n,) int64, the modal motion mode (0, 1, 2, 3).
    xyz_mm : (n, 3) float, the commanded position after the block [mm] (NaN for an axis never set).
    feed_mm_s : (n,) float, the feed [mm/s] (NaN for rapids and before any F).
    relative : (n,) bool, the block was under G91.
    fed : (n,) bool, the block has a feed (``feed_mm_s`` is not None in :func:`program_moves`; under
        G93 a block from an axis never set has the feed NaN).
    """

    line: np.ndarray
    motion: np.ndarray
    xyz_mm: np.ndarray
    feed_mm_s: np.ndarray
    relative: np.ndarray
    fed: np.ndarray


_COMMENT = re.compile(r"\([^()\n]*\)")
_SEMICOLON = re.compile(r";[^\n]*")
#: a number read by the exact fast path, m / 10**k with at most 15 digits (m < 2**53, k <= 15): one
#: correctly rounded division of exact floats, the float Python's float() reads from the same text
_FAST_DIGITS = 15
#: bytes after a letter looked at by the fast path (sign, 15 digits, the dot, the byte that ends it)
_WINDOW = _FAST_DIGITS + 3
_NUMBER = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)")


def _word_values(b: np.ndarray, letters: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The words of ``letters`` in the uint8 ASCII text ``b``: letter, 0-based line, value.

    The words :data:`_WORDS` finds (a letter, then ``[+-]?(\\d+\\.?\\d*|\\.\\d+)``, longest), found
    by array operations on the bytes after each letter: a letter is never inside another
    word, so every letter followed by a number starts one.  A number of more than
    :data:`_FAST_DIGITS` digits is read by Python's ``float``.
    """
    lut = np.zeros(256, bool)
    lut[np.frombuffer(letters, np.uint8)] = True
    pos = np.flatnonzero(lut[b])
    pad = np.concatenate([b, np.zeros(_WINDOW + 1, np.uint8)])
    sign = (pad[pos + 1] == 43) | (pad[pos + 1] == 45)
    start = pos + 1 + sign
    cols = np.arange(_WINDOW)
    # (n, WINDOW) the bytes from the number's first digit or dot (rows of a strided view: no index matrix)
    w = np.lib.stride_tricks.sliding_window_view(pad, _WINDOW)[start]
    digit = (w >= 48) & (w <= 57)
    d1 = np.argmin(np.append(digit, np.zeros((len(w), 1), bool), axis=1), axis=1)  # integer digits
    rows = np.arange(len(w))
    has_dot = w[rows, np.minimum(d1, _WINDOW - 1)] == 46
    after = ~digit & (cols > d1[:, None])
    first = np.where(after.any(axis=1), np.argmax(after, axis=1), _WINDOW)
    d2 = np.where(has_dot, first - d1 - 1, 0)  # fraction digits
    ok = (d1 > 0) | (d2 > 0)
    total = d1 + d2
    fast = ok & (total <= _FAST_DIGITS) & (d1 < _WINDOW) & (first < _WINDOW)
    end = d1 + has_dot + d2  # bytes of the number after its sign
    m = np.zeros(len(w), np.int64)
    top = int(end[fast].max()) if fast.any() else 0
    for k in range(top):
        c = w[:, k]
        take = fast & (k < end) & (c != 46)
        m = np.where(take, m * 10 + (c.astype(np.int64) - 48), m)
    value = m.astype(np.float64) / 10.0 ** np.where(fast, d2, 0)
    value = np.where(pad[pos + 1] == 45, -value, value)
    slow = np.flatnonzero(ok & ~fast | ~ok & (d1 >= _WINDOW))
    if len(slow):
        raw = b.tobytes()
        for i in slow.tolist():
            hit = _NUMBER.match(raw, int(pos[i]) + 1)
            ok[i] = hit is not None
            value[i] = float(hit.group()) if hit else math.nan
    newlines = np.flatnonzero(b == 10)
    keep = np.flatnonzero(ok)
    return b[pos[keep]], np.searchsorted(newlines, pos[keep]), value[keep]


#: bytes of program text parsed per chunk (whole lines; the temporaries stay in the cache)
_CHUNK_BYTES = 1 << 18


def _words_by_chunks(b: np.ndarray, letters: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_word_values` of ``b`` in chunks of whole lines (no word spans a line end)."""
    newlines = np.flatnonzero(b == 10)
    # chunk ends just after a line end at or beyond every _CHUNK_BYTES (the text's end last)
    ends = newlines[np.unique(np.searchsorted(newlines, np.arange(_CHUNK_BYTES, len(b), _CHUNK_BYTES)))
                    .clip(max=len(newlines) - 1)] + 1 if len(newlines) else np.zeros(0, np.int64)
    bounds = np.unique(np.concatenate([[0], ends, [len(b)]]))
    parts = []
    for at, stop in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        letter, line, value = _word_values(b[at:stop], letters)
        parts.append((letter, line + int(np.searchsorted(newlines, at)), value))
    if not parts:
        return np.zeros(0, np.uint8), np.zeros(0, np.int64), np.zeros(0)
    return tuple(np.concatenate(x) for x in zip(*parts))  # type: ignore[return-value]


def _last_per_line(line_of: np.ndarray, values: np.ndarray, n_lines: int, fill: float) -> np.ndarray:
    """(n_lines,) the last of ``values`` given on each line (``line_of`` non-decreasing), ``fill`` elsewhere."""
    out = np.full(n_lines, fill, dtype=values.dtype if values.dtype.kind == "f" else float)
    if len(line_of):
        last = np.append(line_of[1:] != line_of[:-1], True)
        out[line_of[last]] = values[last]
    return out


def _forward_fill(given: np.ndarray, fill: float) -> np.ndarray:
    """``given`` (NaN where unset) with each NaN replaced by the last set value before it (``fill`` first)."""
    idx = np.where(given == given, np.arange(len(given)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, given[np.maximum(idx, 0)], fill)


def program_move_arrays(text: str) -> ProgramMoves:
    """:func:`program_moves` as whole arrays, the text parsed in one pass (a regex over the whole text, numpy).

    Comments (``( ... )`` and ``;`` to the line end) are removed and the words of every
    line read in one ``findall``; the modal state is carried down the lines by forward
    fills.  Programs under G91 (relative) or G93 (inverse time), or with non-ASCII text,
    are read block by block (:func:`_program_moves_blocks`): the same results.
    """
    lines = text.splitlines()
    s = "\n".join(lines)
    if "(" in s:
        s = _COMMENT.sub("", s)
    if ";" in s:
        s = _SEMICOLON.sub("", s)
    s = s.upper().replace(" ", "")
    if not s.isascii():
        return _program_moves_blocks(lines)
    n_lines = len(lines)
    letter, line_of, value = _words_by_chunks(np.frombuffer(s.encode("ascii"), np.uint8), b"GXYZF")

    def of(ch: str) -> tuple[np.ndarray, np.ndarray]:
        pick = letter == ord(ch)
        return line_of[pick], value[pick]

    g_line, g_val = of("G")
    uniq, inv = np.unique(g_val, return_inverse=True)
    g = np.array([round(v, 1) for v in uniq.tolist()], dtype=float)[inv.reshape(-1)] if len(uniq) else g_val
    if np.any((g == 91) | (g == 93)):
        return _program_moves_blocks(lines)
    motion_pick = (g == 0) | (g == 1) | (g == 2) | (g == 3)
    inch_pick = (g == 20) | (g == 21)
    motion = _forward_fill(_last_per_line(g_line[motion_pick], g[motion_pick], n_lines, np.nan), -1.0)
    inch = _forward_fill(_last_per_line(g_line[inch_pick], g[inch_pick], n_lines, np.nan), 21.0) == 20
    f_line, f_val = of("F")
    feed = _forward_fill(_last_per_line(f_line, f_val, n_lines, np.nan), np.nan)
    axes = [_last_per_line(*of(ch), n_lines, np.nan) for ch in "XYZ"]
    has_axis = np.zeros(n_lines, bool)
    for a in axes:
        has_axis |= a == a
    move = np.flatnonzero(has_axis & (motion >= 0))
    scale = np.where(inch[move], 25.4, 1.0)
    xyz = np.column_stack([_forward_fill(a[move] * scale, np.nan) for a in axes]) if len(move) \
        else np.zeros((0, 3))
    mot = motion[move].astype(np.int64)
    feed_mm_s = np.where(mot != 0, feed[move] * scale / S_PER_MIN, np.nan)
    return ProgramMoves(move.astype(np.int64) + 1, mot, xyz.reshape(-1, 3), feed_mm_s, np.zeros(len(move), bool),
                        feed_mm_s == feed_mm_s)


def _moves_from_rows(rows: list[tuple[int, int, list[float], float | None, bool]]) -> ProgramMoves:
    if not rows:
        return ProgramMoves(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0),
                            np.zeros(0, bool), np.zeros(0, bool))
    line, motion, xyz, feed, rel = zip(*rows)
    return ProgramMoves(np.array(line, np.int64), np.array(motion, np.int64), np.array(xyz, float),
                        np.array([math.nan if f is None else f for f in feed], float), np.array(rel, bool),
                        np.array([f is not None for f in feed], bool))


def _program_moves_blocks(lines: list[str]) -> ProgramMoves:
    """The moves block by block, the modal state carried as a controller does (every mode, G91 and G93)."""
    return _moves_from_rows(block_rows(lines))


def block_rows(lines: list[str]) -> list[tuple[int, int, list[float], float | None, bool]]:
    """(line, motion, xyz_mm, feed_mm_s or None, relative) of every move, read block by block."""
    pos = [math.nan, math.nan, math.nan]
    motion, absolute, inch, inverse, feed = None, True, False, False, None
    out = []
    for number, raw in enumerate(lines, start=1):
        line = re.sub(r"\([^()]*\)", "", raw).split(";", 1)[0].upper().replace(" ", "")
        axes = {}
        f_here = None
        for letter, value in _WORDS.findall(line):
            v = float(value)
            if letter == "G":
                g = round(v, 1)
                if g in (0, 1, 2, 3):
                    motion = int(g)
                elif g in (90, 91):
                    absolute = g == 90
                elif g in (20, 21):
                    inch = g == 20
                elif g in (93, 94):
                    inverse = g == 93
            elif letter in "XYZ":
                axes["XYZ".index(letter)] = v
            elif letter == "F":
                f_here = v
        if f_here is not None:
            feed = f_here
        if not axes or motion is None:
            continue
        scale = 25.4 if inch else 1.0
        start = list(pos)
        for i, v in axes.items():
            pos[i] = v * scale if absolute or math.isnan(pos[i]) else pos[i] + v * scale
        feed_mm_s = None
        if motion != 0 and feed is not None:
            if inverse:  # G93: F is moves per minute for this block
                dist = math.dist([0 if math.isnan(a) else a for a in start], pos)
                feed_mm_s = dist * (f_here if f_here is not None else feed) / S_PER_MIN
            else:
                feed_mm_s = feed * scale / S_PER_MIN
        out.append((number, motion, list(pos), feed_mm_s, not absolute))
    return out
