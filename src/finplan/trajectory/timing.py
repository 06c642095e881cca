"""Time laws along arc length: the seed 002 S-curve (trapezoid) and the jerk-limited seven-phase profile.

A profile is a list of constant-jerk segments (constant acceleration for the
trapezoid); :class:`Profile` holds one move, :class:`PathTiming` all the moves
of a path back to back, both queried by time (:meth:`evaluate`) or by arc
length (:meth:`time_at`).

* ``trapezoid`` (``scurve``): seed 002 eq. 6-12 - acceleration +-a_max,
  peak v_max, or v_lim = sqrt(h a_max + (v0^2 + v1^2) / 2) (eq. 7) when v_max
  cannot be reached.  Eq. 9 of the paper as printed lacks the squares of
  Biagiotti & Melchiorri's T = h/v + v/(2a) (1 - v0/v)^2 + v/(2a) (1 - v1/v)^2;
  the squared form is the one that gives the reference durations (NOTES.md).
* ``jerk``: the time-optimal double-S profile with jerk limit (Biagiotti &
  Melchiorri 2008, sec. 3.4), zero acceleration at both ends; with v0 = v1 = 0
  its duration is h/v + v/a + a/j when both limits are reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._types import FloatArray
from ..errors import InfeasiblePlanError, PathError
from ..tolerances import TINY, TOL

try:  # the optional compiled trapezoid passes (setup.py builds them where a C compiler is found): the same bits
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None


@dataclass(frozen=True)
class MotionState:
    """Arrays of path position, speed, acceleration and jerk at query times.

    s_mm, v_mm_s, a_mm_s2, j_mm_s3 : (k,) float.
    """

    s_mm: FloatArray
    v_mm_s: FloatArray
    a_mm_s2: FloatArray
    j_mm_s3: FloatArray


@dataclass(frozen=True)
class PathTiming:
    """Constant-jerk segments of one or more moves laid end to end in time and arc length.

    Attributes
    ----------
    t0_s, s0_mm, v0_mm_s, a0_mm_s2, j_mm_s3, dur_s : (k,) float - start time, start
        arc length, speed, acceleration, jerk and duration of each segment (zero-length ones dropped).
    move_t_s : (m + 1,) float - start time of each move, then the end time [s].
    move_s_mm : (m + 1,) float - start arc length of each move, then the total [mm].
    phases : per-move phase durations (``Tj1 Ta Tv Tj2 Td`` arrays) [s].
    """

    t0_s: FloatArray
    s0_mm: FloatArray
    v0_mm_s: FloatArray
    a0_mm_s2: FloatArray
    j_mm_s3: FloatArray
    dur_s: FloatArray
    move_t_s: FloatArray
    move_s_mm: FloatArray
    phases: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.move_t_s[-1])

    @property
    def length_mm(self) -> float:
        return float(self.move_s_mm[-1])

    def _columns(self, *names: str) -> list[FloatArray]:
        """The named segment columns as contiguous float64 (for the compiled passes)."""
        return [np.ascontiguousarray(getattr(self, k), dtype=float) for k in names]

    def _seg(self, t: FloatArray, hint: Any = None) -> FloatArray:
        """Index of the segment holding each time: the last one starting at or before it.

        ``hint`` (k,) int: guesses (e.g. from :meth:`segment_times`), kept where they
        satisfy t0[i] <= t < t0[i + 1]; a binary search for the others only.
        """
        n = len(self.t0_s)
        if hint is None:
            return np.clip(np.searchsorted(self.t0_s, t, side="right") - 1, 0, n - 1)
        i = np.asarray(hint, dtype=np.intp)
        nxt = np.minimum(i + 1, n - 1)
        ok = (self.t0_s[i] <= t) & ((i == n - 1) | (t < self.t0_s[nxt]))
        if not ok.all():
            i = i.copy()
            bad = ~ok
            i[bad] = np.clip(np.searchsorted(self.t0_s, t[bad], side="right") - 1, 0, n - 1)
        return i

    def evaluate(self, t_s: Any, hint: Any = None) -> MotionState:
        """Position, speed, acceleration and jerk at times ``t_s`` (clipped to the profile).

        ``hint`` : optional (k,) int segment indices to try first (the second result of
        :meth:`segment_times`); the result is the same with or without it.
        """
        i, dt = self._local(t_s, hint)
        v0, a0, j = self.v0_mm_s[i], self.a0_mm_s2[i], self.j_mm_s3[i]
        s = self.s0_mm[i] + v0 * dt + 0.5 * a0 * dt ** 2 + j * dt ** 3 / 6.0
        v = v0 + a0 * dt + 0.5 * j * dt ** 2
        a = a0 + j * dt
        return MotionState(np.minimum(s, self.length_mm), np.maximum(v, 0.0), a, j)

    def speed_accel(self, t_s: Any, hint: Any = None) -> tuple[FloatArray, FloatArray]:
        """``evaluate(t_s, hint)``'s speed [mm/s] and acceleration [mm/s^2] only, (k,) each."""
        if _fg is not None and np.ndim(t_s) == 1 and len(self.t0_s):
            # the same arithmetic sample by sample, compiled (tests/test_perf_path4.py compares the bits)
            t = np.ascontiguousarray(t_s, dtype=float)
            v, a = np.empty(len(t)), np.empty(len(t))
            hb = None if hint is None else np.ascontiguousarray(hint, dtype=np.int64)
            cols = self._columns("t0_s", "v0_mm_s", "a0_mm_s2", "j_mm_s3", "dur_s")

            def piece(part: tuple[int, int]) -> None:
                lo, hi = part
                _fg.speed_accel(*cols, self.duration_s, t[lo:hi], b"" if hb is None else hb[lo:hi], v[lo:hi],
                                a[lo:hi])

            try:
                _pieces(piece, len(t))
                return v, a
            except ValueError:  # a hint outside the segments: numpy's indexing decides
                pass
        i, dt = self._local(t_s, hint)
        v0, a0, j = self.v0_mm_s[i], self.a0_mm_s2[i], self.j_mm_s3[i]
        return np.maximum(v0 + a0 * dt + 0.5 * j * dt ** 2, 0.0), a0 + j * dt

    def _local(self, t_s: Any, hint: Any = None) -> tuple[FloatArray, FloatArray]:
        """Segment index and time into it [s] of times ``t_s`` (clipped to the profile), (k,) each."""
        t = np.clip(np.asarray(t_s, float), 0.0, self.duration_s)
        i = self._seg(t, hint)
        return i, np.clip(t - self.t0_s[i], 0.0, self.dur_s[i])

    def time_at(self, s_mm: Any) -> FloatArray:
        """Times at which the path reaches arc lengths ``s_mm``.

        Closed forms where a segment has no jerk (a quadratic) or starts at rest
        (s = j t^3 / 6); bisection inside the other segments, where s(t) is monotone.
        """
        return self.segment_times(s_mm)[0]

    def segment_times(self, s_mm: Any) -> tuple[FloatArray, FloatArray]:
        """:meth:`time_at` and the (k,) int index of the segment each arc length fell in."""
        if _fg is not None and np.ndim(s_mm) == 1 and len(self.s0_mm):
            # segments without jerk (the trapezoid's), compiled: the same arithmetic and bits
            sq = np.ascontiguousarray(s_mm, dtype=float)
            t, seg = np.empty(len(sq)), np.empty(len(sq), dtype=np.intp)
            cols = self._columns("s0_mm", "t0_s", "v0_mm_s", "a0_mm_s2", "j_mm_s3", "dur_s")

            def piece(part: tuple[int, int]) -> int:
                lo, hi = part
                return _fg.segment_times_quad(*cols, self.length_mm, TINY, sq[lo:hi], t[lo:hi], seg[lo:hi])

            if all(bad < 0 for bad in _pieces(piece, len(sq))):
                return t, seg
        s = np.clip(np.asarray(s_mm, float), 0.0, self.length_mm)
        i = np.clip(np.searchsorted(self.s0_mm, s, side="right") - 1, 0, len(self.s0_mm) - 1)
        target = np.maximum(s - self.s0_mm[i], 0.0)
        t = self.t0_s[i]
        # arc lengths at a segment start (most samples, at the corners) are reached at its start time
        todo = np.flatnonzero(target > 0)
        if len(todo) == 0:
            return t, i
        it = i[todo]
        tg = target[todo]
        v0, a0, j, d = self.v0_mm_s[it], self.a0_mm_s2[it], self.j_mm_s3[it], self.dur_s[it]
        dt = np.zeros(len(todo))
        quad = j == 0
        if quad.any():  # a0/2 dt^2 + v0 dt = target, the stable root
            vq, aq, tq = v0[quad], a0[quad], tg[quad]
            disc = np.sqrt(np.maximum(vq * vq + 2.0 * aq * tq, 0.0))
            dt[quad] = 2.0 * tq / np.maximum(vq + disc, TINY)
        rest = (j > 0) & (v0 == 0) & (a0 == 0)
        if rest.any():  # from rest: s = j t^3 / 6
            dt[rest] = np.cbrt(6.0 * tg[rest] / j[rest])
        gen = np.flatnonzero(~quad & ~rest)
        if len(gen):
            dt[gen] = _bisect_cubic(v0[gen], a0[gen], j[gen], tg[gen], d[gen])
        t[todo] += np.minimum(dt, d)
        return t, i


def _bisect_cubic(v0: FloatArray, a0: FloatArray, j: FloatArray, target: FloatArray, dur: FloatArray,
                  steps: int = 55) -> FloatArray:
    """Times dt in [0, dur] at which v0 dt + a0 dt^2 / 2 + j dt^3 / 6 reaches ``target``, by bisection.

    All (k,) float [mm/s, mm/s^2, mm/s^3, mm, s]; s(dt) is monotone on a segment (v >= 0).
    ``steps`` halvings of [0, dur] in place: the same midpoints, the same polynomial
    evaluation ((v0 mid + (a0/2) mid^2) + j mid^3 / 6) and so the same bits as the
    obvious loop with ``np.where``, at half its cost: the bracket is updated without
    branches, lo = max(lo, mid * below) and hi = min(hi, mid + 1e300 * below), exact
    because 0 <= lo <= mid <= hi.
    """
    lo = np.zeros(len(target))
    hi = np.array(dur, float)
    half_a = 0.5 * a0
    mid = np.empty_like(lo)
    sq = np.empty_like(lo)
    cube = np.empty_like(lo)
    s = np.empty_like(lo)
    tmp = np.empty_like(lo)
    below = np.empty_like(lo)  # 1.0 / 0.0: float, so the updates below need no casts
    for _ in range(steps):
        np.add(lo, hi, out=mid)
        mid *= 0.5
        np.multiply(mid, mid, out=sq)
        sq *= half_a
        np.power(mid, 3.0, out=cube)
        cube *= j
        cube /= 6.0
        np.multiply(v0, mid, out=s)
        s += sq
        s += cube
        np.less(s, target, out=below)
        np.multiply(mid, below, out=tmp)
        np.maximum(lo, tmp, out=lo)
        below *= 1e300
        below += mid
        np.minimum(hi, below, out=hi)
    return 0.5 * (lo + hi)


#: moves integrated at a time by :func:`_assemble_cols` (its temporaries stay small and cached)
BLOCK_MOVES = 8192


def _assemble_cols(cols: list[FloatArray], jerk: Any, acc: Any, v0: FloatArray,
                   phases: dict[str, FloatArray]) -> PathTiming:
    """All the moves' constant-jerk segments laid end to end, integrated a segment column at a time.

    Parameters
    ----------
    cols : k arrays (m,) float - duration of segment c of every move [s] (negative ones clipped
        to 0); the same array object may appear several times (its powers are computed once).
    jerk : (k,) float - jerk of segment c of every move [mm/s^3].
    acc : (k,) float, or None - acceleration at the start of segment c [mm/s^2]
        (None: integrated from 0 at the move start, a = sum of j dt over the earlier segments).
    v0 : (m,) float - speed at the start of each move [mm/s].

    Every move's state is integrated over its k segments with the polynomials
    s = v0 t + a0 t^2 / 2 + j t^3 / 6, v = v0 + a0 t + j t^2 / 2, a = a0 + j t
    (seed 002 eq. 10-12 for the trapezoid, B&M eq. 3.30 for the double S), in the
    order and with the roundings of a row-wise cumulative sum over an (m, k) table
    (the terms of a zero jerk or acceleration are left out, and -x for a jerk of the
    other sign is the negated +x: both exact); whole columns avoid numpy's slow
    reductions along a short last axis.  The moves go by blocks of
    :data:`BLOCK_MOVES` straight into the kept (non-zero) segments: little memory
    beyond the result.
    """
    k = len(cols)
    m = len(v0)
    jerk = np.asarray(jerk, float)
    v0 = np.asarray(v0, float)
    first: dict[int, int] = {}
    same = [first.setdefault(id(c), i) for i, c in enumerate(cols)]  # the first column that is this one
    dur = [np.maximum(cols[i], 0.0) if same[i] == i else None for i in range(k)]
    dur = [dur[same[i]] for i in range(k)]
    kept = [np.count_nonzero(dur[i] > 0) if same[i] == i else 0 for i in range(k)]
    n_keep = sum(kept[same[i]] for i in range(k))
    force = n_keep == 0  # nothing moves at all: keep the first segment
    n_out = max(n_keep, 1)
    t0, s0, vs, as_, dd = (np.empty(n_out) for _ in range(5))
    jj = np.empty(n_out)
    move_t = np.empty(m + 1)
    move_s = np.empty(m + 1)
    carry_t = carry_s = 0.0
    at_rest = not np.any(v0)  # v0 + x == x: the speeds accumulate in place
    bm = min(BLOCK_MOVES, max(m, 1))
    # row c: state at the start of segment c (since the move start); row k: at the move end
    rows = np.empty((4, k + 1, bm))
    dblock = np.empty((k, bm))
    pos = 0
    for b0 in range(0, m, bm):
        b1 = min(b0 + bm, m)
        nb = b1 - b0
        t_row, s_row, v_row, a_row = rows[0], rows[1], rows[2], rows[3]
        _integrate_block([d[b0:b1] for d in dur], same, jerk, acc, v0[b0:b1], at_rest,
                         t_row[:, :nb], s_row[:, :nb], v_row[:, :nb], a_row[:, :nb])
        # the moves' start times and arc lengths: one running sum over all the moves, block by block
        np.cumsum(np.concatenate([[carry_t], t_row[k, :nb]]), out=move_t[b0:b1 + 1])
        np.cumsum(np.concatenate([[carry_s], s_row[k, :nb]]), out=move_s[b0:b1 + 1])
        carry_t, carry_s = move_t[b1], move_s[b1]
        t_row[:k, :nb] += move_t[b0:b1]
        s_row[:k, :nb] += move_s[b0:b1]
        for c in range(k):
            dblock[c, :nb] = dur[c][b0:b1]
        keep = np.ascontiguousarray((dblock[:, :nb] > 0).T)
        if force and b0 == 0:
            keep[0, 0] = True
        f = np.flatnonzero(keep).astype(np.int32)
        row = f // k
        col = f - row * k
        at = col * bm + row
        end = pos + len(f)
        for src_rows, out in ((t_row, t0), (s_row, s0), (v_row, vs), (a_row, as_), (dblock, dd)):
            np.take(src_rows.ravel(), at, out=out[pos:end])
        np.take(jerk, col, out=jj[pos:end])
        pos = end
    return PathTiming(t0, s0, vs, as_, jj, dd, move_t, move_s, phases)


def _integrate_block(dur: list[FloatArray], same: list[int], jerk: FloatArray, acc: Any, v0: FloatArray,
                     at_rest: bool, t_row: FloatArray, s_row: FloatArray, v_row: FloatArray,
                     a_row: FloatArray) -> None:
    """Integrate a block of moves' k segments into the (k + 1, b) state rows (see :func:`_assemble_cols`).

    dur : k arrays (b,) [s]; same[c] : the first column whose durations are column c's;
    row c of t_row, s_row, v_row, a_row receives the time [s], arc length [mm] (both since the
    move start), speed [mm/s] and acceleration [mm/s^2] at the start of segment c, row k at the end.
    """
    k = len(dur)
    t_row[0] = 0.0
    s_row[0] = 0.0
    v_row[0] = v0
    a_row[0] = 0.0
    terms: dict[tuple[int, float], tuple[FloatArray, FloatArray, FloatArray]] = {}
    squares: dict[int, FloatArray] = {}
    cum_ds: Any = 0.0
    for c in range(k):
        d = dur[c]
        u = same[c]
        j = float(jerk[c])
        if acc is None:
            a: Any = a_row[c] if c else 0.0
        else:
            a = float(acc[c])
            a_row[c] = a
        a_zero = not isinstance(a, np.ndarray) and a == 0.0
        v = v_row[c]
        if u not in squares:
            squares[u] = d * d
        d2 = squares[u]
        if j != 0.0:
            key = (u, abs(j))
            if key not in terms:  # (0.5 |j|) dt^2, |j| dt^3 / 6, |j| dt
                jj = abs(j)
                terms[key] = ((0.5 * jj) * d2, jj * d ** 3 / 6.0, jj * d)
            p2, p3, jd = terms[key]
        # ds = a dt + (j / 2) dt^2 ;  ss = (v dt + (a / 2) dt^2) + j dt^3 / 6
        if a_zero:
            ds: Any = (p2 if j > 0 else -p2) if j != 0.0 else 0.0
            ss = v * d if (c or not at_rest) else 0.0
        else:
            ad = a * d
            ds = ad if j == 0.0 else (ad + p2 if j > 0 else ad - p2)
            ss = v * d + (0.5 * a) * d2
        if j != 0.0:
            ss = ss + p3 if j > 0 else ss - p3
        np.add(t_row[c], d, out=t_row[c + 1])
        np.add(s_row[c], ss, out=s_row[c + 1])
        if at_rest:
            np.add(v_row[c], ds, out=v_row[c + 1])
        else:
            cum_ds = ds if c == 0 else cum_ds + ds
            np.add(v0, cum_ds, out=v_row[c + 1])
        if acc is None:
            if j == 0.0:
                a_row[c + 1] = a_row[c]
            elif j > 0:
                np.add(a_row[c], jd, out=a_row[c + 1])
            else:
                np.subtract(a_row[c], jd, out=a_row[c + 1])


def _check_limits(v_max: float, a_max: float, j_max: float | None = None) -> None:
    for name, val in (("motion.feed_mm_s", v_max), ("motion.accel_mm_s2", a_max), ("motion.jerk_mm_s3", j_max)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise PathError(f"{name}: must be > 0, got {val:g}")


# --- trapezoid / seed 002 S-curve ------------------------------------------------------


def trapezoid_phases(h_mm: float, v_max: float, a_max: float, v0: float = 0.0, v1: float = 0.0) -> dict[str, float]:
    """Phase durations of the seed 002 S-curve (eq. 6-12) for one move of length ``h_mm``.

    Returns ``{"Ta", "Tv", "Td", "T", "v_v"}`` [s, mm/s].
    """
    _check_limits(v_max, a_max)
    h = float(h_mm)
    if v0 > v_max or v1 > v_max:
        raise InfeasiblePlanError(f"start/end speed {max(v0, v1):g} mm/s exceeds the feed {v_max:g} mm/s")
    if h * a_max < abs(v1 ** 2 - v0 ** 2) / 2.0 * (1 - TOL.speed_change_rel):
        raise InfeasiblePlanError(f"a move of {h:g} mm cannot change speed from {v0:g} to {v1:g} mm/s "
                                  f"at {a_max:g} mm/s^2")
    if h * a_max >= v_max ** 2 - (v0 ** 2 + v1 ** 2) / 2.0:  # seed 002 eq. 6: v_max is reached
        vv = v_max
    else:
        vv = math.sqrt(h * a_max + (v0 ** 2 + v1 ** 2) / 2.0)  # seed 002 eq. 7: v_lim
    ta, td = max(vv - v0, 0.0) / a_max, max(vv - v1, 0.0) / a_max
    tv = max(0.0, h / vv - ta / 2.0 * (1 + v0 / vv) - td / 2.0 * (1 + v1 / vv)) if vv > 0 else 0.0
    return {"Ta": ta, "Tv": tv, "Td": td, "T": ta + tv + td, "v_v": vv}


def trapezoid(h_mm: float, v_max: float, a_max: float, v0: float = 0.0, v1: float = 0.0) -> PathTiming:
    """One move with the seed 002 S-curve (trapezoidal speed, eq. 10-12)."""
    p = trapezoid_phases(h_mm, v_max, a_max, v0, v1)
    cols = [np.array([p["Ta"]]), np.array([p["Tv"]]), np.array([p["Td"]])]
    return _assemble_cols(cols, np.zeros(3), np.array([a_max, 0.0, -a_max]), np.array([float(v0)]),
                          {k: np.array([p[k]]) for k in ("Ta", "Tv", "Td")})


# --- jerk-limited seven-phase (double S) -----------------------------------------------


def jerk_phases(h_mm: float, v_max: float, a_max: float, j_max: float, v0: float = 0.0,
                v1: float = 0.0) -> dict[str, float]:
    """Phase durations of the time-optimal jerk-limited profile (zero end accelerations).

    Returns ``{"Tj1", "Ta", "Tv", "Tj2", "Td", "T", "a_lim_a", "a_lim_d", "v_lim"}``.
    """
    _check_limits(v_max, a_max, j_max)
    h, vmax, amax, jmax = float(h_mm), float(v_max), float(a_max), float(j_max)
    if v0 > vmax or v1 > vmax:
        raise InfeasiblePlanError(f"start/end speed {max(v0, v1):g} mm/s exceeds the feed {vmax:g} mm/s")
    tj_ = min(math.sqrt(abs(v1 - v0) / jmax), amax / jmax)
    need = tj_ * (v0 + v1) if tj_ < amax / jmax else 0.5 * (v0 + v1) * (tj_ + abs(v1 - v0) / amax)
    if h < need * (1 - TOL.reach_rel):
        raise InfeasiblePlanError(f"a move of {h:g} mm cannot change speed from {v0:g} to {v1:g} mm/s "
                                  f"within {amax:g} mm/s^2 and {jmax:g} mm/s^3")

    def phase(dv: float) -> tuple[float, float]:
        """Jerk time and duration of a time-optimal speed change by dv with zero end accelerations."""
        if dv * jmax < amax * amax:
            tj = math.sqrt(max(dv, 0.0) / jmax)
            return tj, 2.0 * tj
        tj = amax / jmax
        return tj, tj + dv / amax

    def distance(vp: float) -> float:  # speeding up to vp and back down, no cruise
        _, ta_ = phase(vp - v0)
        _, td_ = phase(vp - v1)
        return 0.5 * (v0 + vp) * ta_ + 0.5 * (vp + v1) * td_

    # case 1: v_max reached (B&M eq. 3.30)
    tj1, ta = phase(vmax - v0)
    tj2, td = phase(vmax - v1)
    tv = h / vmax - ta / 2.0 * (1 + v0 / vmax) - td / 2.0 * (1 + v1 / vmax)
    if tv < 0:
        # case 2: no cruise; the peak speed whose rise and fall cover h exactly (distance grows with it)
        tv = 0.0
        lo, hi = max(v0, v1), vmax
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if distance(mid) <= h else (lo, mid)
            if hi - lo <= TOL.bisect_rel * vmax:
                break
        vp = lo
        tj1, ta = phase(vp - v0)
        tj2, td = phase(vp - v1)
        # the bisection leaves a sliver of distance: absorb it as a cruise at the peak
        tv = max(0.0, (h - distance(vp)) / vp) if vp > 0 else 0.0
    a_lim_a = jmax * tj1
    a_lim_d = -jmax * tj2
    v_lim = v0 + (ta - tj1) * a_lim_a
    return {"Tj1": tj1, "Ta": ta, "Tv": tv, "Tj2": tj2, "Td": td, "T": ta + tv + td,
            "a_lim_a": a_lim_a, "a_lim_d": a_lim_d, "v_lim": v_lim}


def _jerk_segments(p: dict[str, Any], jmax: float) -> tuple[list[FloatArray], FloatArray]:
    """The seven constant-jerk segments of double-S moves (B&M sec. 3.4).

    Returns the k = 7 duration columns (Tj1, Ta - 2 Tj1, Tj1, Tv, Tj2, Td - 2 Tj2, Tj2),
    each (m,) [s], and the (7,) jerk of each segment [mm/s^3]; a phase array that is the
    same object for both ramps (Tj1 is Tj2 for rest-to-rest moves) gives one column object.
    """
    tj1, ta, tv, tj2, td = (np.atleast_1d(np.asarray(p[k], float)) for k in ("Tj1", "Ta", "Tv", "Tj2", "Td"))
    ramp1 = np.maximum(tj1, 0.0)
    ramp2 = ramp1 if tj2 is tj1 else np.maximum(tj2, 0.0)
    const1 = ta - 2 * tj1
    const2 = const1 if (td is ta and tj2 is tj1) else td - 2 * tj2
    cols = [ramp1, const1, ramp1, tv, ramp2, const2, ramp2]
    return cols, np.array([jmax, 0.0, -jmax, 0.0, -jmax, 0.0, jmax])


def jerk_limited(h_mm: float, v_max: float, a_max: float, j_max: float, v0: float = 0.0,
                 v1: float = 0.0) -> PathTiming:
    """One move with the jerk-limited seven-phase profile."""
    p = jerk_phases(h_mm, v_max, a_max, j_max, v0, v1)
    cols, jerk = _jerk_segments(p, j_max)
    return _assemble_cols(cols, jerk, None, np.array([float(v0)]),
                     {k: np.array([p[k]]) for k in ("Tj1", "Ta", "Tv", "Tj2", "Td")})


# --- many moves ----------------------------------------------------------------------------


def _stop_phases_jerk(h: FloatArray, vmax: float, amax: float, jmax: float) -> dict[str, FloatArray]:
    """Vectorised jerk-limited phases for rest-to-rest moves (v0 = v1 = 0); ``vmax`` scalar or (m,)."""
    if np.ndim(vmax):
        vmax = np.asarray(vmax, float)
        full = vmax * jmax >= amax ** 2
        tj_s = np.sqrt(vmax / jmax)
        tj_v = np.where(full, amax / jmax, tj_s)
        ta_v = np.where(full, amax / jmax + vmax / amax, 2 * tj_s)
    elif vmax * jmax >= amax ** 2:
        tj_v, ta_v = amax / jmax, amax / jmax + vmax / amax
    else:
        tj_v = math.sqrt(vmax / jmax)
        ta_v = 2 * tj_v
    tv = h / vmax - ta_v
    reach_v = tv >= 0
    tj_a = amax / jmax
    ta_a = tj_a / 2 + np.sqrt(tj_a ** 2 / 4 + h / amax)
    reach_a = h >= 2 * amax ** 3 / jmax ** 2
    tj_n = np.cbrt(h / (2 * jmax))
    tj = np.where(reach_v, tj_v, np.where(reach_a, tj_a, tj_n))
    ta = np.where(reach_v, ta_v, np.where(reach_a, ta_a, 2 * tj_n))
    tv = np.where(reach_v, tv, 0.0)
    return {"Tj1": tj, "Ta": ta, "Tv": tv, "Tj2": tj, "Td": ta}


def junction_speeds(corner_rad: FloatArray, v_max: float, a_max: float, deviation_mm: float) -> FloatArray:
    """Largest speeds through polyline corners for a blend within ``deviation_mm`` (junction deviation).

    v^2 = a d sin(th/2) / (1 - sin(th/2)), th the angle between the reversed incoming and the outgoing chord.
    """
    half = np.sin(0.5 * (np.pi - np.asarray(corner_rad, float)))
    with np.errstate(divide="ignore"):
        v = np.sqrt(a_max * deviation_mm * half / np.maximum(1 - half, TINY))
    return np.minimum(v, v_max)


def _reach(v_from: float, h: float, amax: float, jmax: float | None, vmax: float) -> float:
    """Largest speed reachable from ``v_from`` over ``h`` (trapezoid closed form, jerk by bisection)."""
    if jmax is None:
        return min(vmax, math.sqrt(v_from ** 2 + 2 * amax * h) * (1 - TOL.reach_rel))

    def need(v1: float) -> float:
        dv = abs(v1 - v_from)
        tj = min(math.sqrt(dv / jmax), amax / jmax)
        return tj * (v_from + v1) if tj < amax / jmax else 0.5 * (v_from + v1) * (tj + dv / amax)

    if need(vmax) <= h:
        return vmax
    lo, hi = v_from, vmax
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if need(mid) <= h * (1 - TOL.reach_rel) else (lo, mid)
    return lo


def time_moves(lengths_mm: Any, v_max: Any, a_max: float, j_max: float, profile: str = "trapezoid",
               v_junction: Any = None) -> PathTiming:
    """Time a sequence of moves along arc length.

    Parameters
    ----------
    lengths_mm : (m,) float - move lengths [mm].
    v_max, a_max, j_max : speed [mm/s], acceleration [mm/s^2] and jerk [mm/s^3] limits;
        ``v_max`` may be an (m,) array, a cruise cap per move (e.g. where the tool frame turns:
        :func:`finplan.trajectory.spin.move_speed_caps`); a corner's speed is then at most both
        its moves' caps.
    profile : "trapezoid" / "scurve" (seed 002 eq. 6-12) or "jerk".
    v_junction : (m - 1,) float or None - speeds allowed through the inner corners
        (None: stop at every corner).  They are lowered where a move is too short
        to reach them (forward and backward passes, on whole arrays: :func:`_blend`).
    """
    h = np.asarray(lengths_mm, float)
    if h.ndim != 1 or len(h) == 0 or np.any(h <= 0):
        raise PathError("motion: every move must have a positive length")
    per_move = np.ndim(v_max) > 0
    if per_move:
        v_max = np.asarray(v_max, float)
        if v_max.shape != h.shape:
            raise PathError(f"motion: {len(v_max)} speed caps for {len(h)} moves")
        _check_limits(float(v_max.min()), a_max, j_max)
    else:
        _check_limits(v_max, a_max, j_max)
    jerk = profile == "jerk"
    if profile not in ("trapezoid", "scurve", "jerk"):
        raise PathError(f"motion.profile: must be trapezoid, scurve or jerk, got {profile!r}")
    if v_junction is None or len(h) == 1:
        if jerk:
            p = _stop_phases_jerk(h, v_max, a_max, j_max)
            cols, jk = _jerk_segments(p, j_max)
            return _assemble_cols(cols, jk, None, np.zeros(len(h)), p)
        vv = np.minimum(v_max, np.sqrt(h * a_max))  # seed 002 eq. 7 with v0 = v1 = 0
        ta = vv / a_max
        tv = np.maximum(h / vv - ta, 0.0)
        return _assemble_cols([ta, tv, ta], np.zeros(3), np.array([a_max, 0.0, -a_max]), np.zeros(len(h)),
                              {"Ta": ta, "Tv": tv, "Td": ta})
    if per_move:
        v = np.r_[0.0, np.minimum(np.minimum(np.asarray(v_junction, float), v_max[:-1]), v_max[1:]), 0.0]
        return _blend(h, v_max, float(a_max), None if j_max is None else float(j_max), jerk, v)
    v = np.r_[0.0, np.minimum(np.asarray(v_junction, float), v_max), 0.0]
    return _blend(h, float(v_max), float(a_max), None if j_max is None else float(j_max), jerk, v)


# --- blended corners, vectorised ----------------------------------------------------------

#: Jacobi rounds of :func:`_sweep` before the rest of the pass is finished move by move
MAX_ROUNDS = 64


def _sq(x: FloatArray) -> FloatArray:
    """x ** 2 elementwise with the bits of the scalar ``x ** 2`` (libm ``pow``), (k,) -> (k,).

    numpy's array ``x ** 2`` is the product x * x, which differs from ``pow`` in the last bit
    on about 0.1 % of values; ``float_power`` calls ``pow`` like the scalar code.
    """
    return np.float_power(x, 2.0)


def _reach_many(v_from: FloatArray, h: FloatArray, amax: float, jmax: float | None, vmax: float) -> FloatArray:
    """:func:`_reach` of every move at once, bit for bit: (k,) start speeds [mm/s] and lengths [mm] -> (k,) [mm/s].

    The trapezoid is the closed form min(v_max, sqrt(v0^2 + 2 a h) (1 - TOL.reach_rel)) (seed 002
    eq. 7's v^2 = v0^2 + 2 a h); the jerk-limited one bisects all the moves that cannot
    reach v_max together, with the same midpoints and the same ``need`` arithmetic as
    the scalar loop (so the same bits).
    """
    if jmax is None:
        return np.minimum(vmax, np.sqrt(_sq(v_from) + 2 * amax * h) * (1 - TOL.reach_rel))
    tj_max = amax / jmax
    vmax_k = np.broadcast_to(np.asarray(vmax, float), np.shape(v_from))

    def need(v1: FloatArray, vf: FloatArray) -> FloatArray:
        # distance to change speed vf -> v1 with zero end accelerations (jerk_phases' feasibility test)
        dv = np.abs(v1 - vf)
        tj = np.minimum(np.sqrt(dv / jmax), tj_max)
        return np.where(tj < tj_max, tj * (vf + v1), 0.5 * (vf + v1) * (tj + dv / amax))

    out = vmax_k.copy()
    todo = np.flatnonzero(~(need(vmax_k.copy(), v_from) <= h))
    if len(todo):
        vf = v_from[todo]
        lim = h[todo] * (1 - TOL.reach_rel)
        lo, hi = vf.copy(), vmax_k[todo].copy()
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            ok = need(mid, vf) <= lim
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        out[todo] = lo
    return out


def _sweep(bound: FloatArray, h: FloatArray, amax: float, jmax: float | None, vmax: Any) -> FloatArray:
    """The pass x[0] = bound[0], x[i + 1] = min(bound[i + 1], reach(x[i], h[i])), i = 0 .. m - 1.

    bound : (m + 1,) float [mm/s]; h : (m,) float [mm].  Returns (m + 1,) float [mm/s].

    The recurrence has a single solution, so any fixed point of the Jacobi map
    x <- min(bound, reach(x shifted)) is it, bit for bit (the same :func:`_reach`
    arithmetic).  Starting from ``bound``, each round recomputes only the successors
    of the speeds that changed in the previous one; a position is final once a
    round leaves it and every earlier one unchanged, so the rounds stop after the
    longest chain of moves too short to reach their next corner speed (a few on
    real paths).  After :data:`MAX_ROUNDS` rounds the rest is finished move by move
    from the first speed still changing (everything before it is final).
    """
    m = len(h)
    x = bound.copy()
    idx = np.arange(m)
    per_move = np.ndim(vmax) > 0  # (m,) cruise caps, one per move
    for _ in range(MAX_ROUNDS):
        if len(idx) == 0:
            return x
        new = np.minimum(bound[idx + 1], _reach_many(x[idx], h[idx], amax, jmax, vmax[idx] if per_move else vmax))
        changed = new != x[idx + 1]
        nxt = idx[changed] + 1
        x[nxt] = new[changed]
        idx = nxt[nxt < m]
    if len(idx):
        for i in range(int(idx.min()), m):
            x[i + 1] = min(bound[i + 1], _reach(x[i], h[i], amax, jmax, float(vmax[i]) if per_move else vmax))
    return x


def _trapezoid_phases_many(h: FloatArray, vmax: Any, amax: float, v0: FloatArray,
                           v1: FloatArray) -> dict[str, FloatArray]:
    """:func:`trapezoid_phases` of every move at once (same arithmetic, same bits), (m,) each [s].

    ``vmax`` : the feed [mm/s], or (m,) float one per move.
    """
    bad = (v0 > vmax) | (v1 > vmax)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InfeasiblePlanError(f"start/end speed {max(v0[i], v1[i]):g} mm/s exceeds the feed "
                                  f"{float(np.broadcast_to(vmax, h.shape)[i]):g} mm/s")
    s0, s1 = _sq(v0), _sq(v1)
    bad = h * amax < np.abs(s1 - s0) / 2.0 * (1 - TOL.speed_change_rel)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InfeasiblePlanError(f"a move of {h[i]:g} mm cannot change speed from {v0[i]:g} to {v1[i]:g} mm/s "
                                  f"at {amax:g} mm/s^2")
    sq = (s0 + s1) / 2.0
    # seed 002 eq. 6: v_max is reached; else eq. 7: v_lim
    vv = np.where(h * amax >= vmax ** 2 - sq, vmax, np.sqrt(h * amax + sq))
    ta, td = np.maximum(vv - v0, 0.0) / amax, np.maximum(vv - v1, 0.0) / amax
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.maximum(0.0, h / vv - ta / 2.0 * (1 + v0 / vv) - td / 2.0 * (1 + v1 / vv))
    tv = np.where(vv > 0, tv, 0.0)
    return {"Ta": ta, "Tv": tv, "Td": td}


def _jerk_phases_many(h: FloatArray, vmax: Any, amax: float, jmax: float, v0: FloatArray,
                      v1: FloatArray) -> dict[str, FloatArray]:
    """:func:`jerk_phases` of every move at once (same arithmetic, same bits), (m,) each [s].

    ``vmax`` : the feed [mm/s], or (m,) float one per move.

    The no-cruise peak speed (B&M sec. 3.4 case 2) is bisected on all such moves
    together; a move leaves the bisection at the step the scalar loop breaks.
    """
    bad = (v0 > vmax) | (v1 > vmax)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InfeasiblePlanError(f"start/end speed {max(v0[i], v1[i]):g} mm/s exceeds the feed "
                                  f"{float(np.broadcast_to(vmax, h.shape)[i]):g} mm/s")
    tj_max = amax / jmax
    dv = np.abs(v1 - v0)
    tj_ = np.minimum(np.sqrt(dv / jmax), tj_max)
    need = np.where(tj_ < tj_max, tj_ * (v0 + v1), 0.5 * (v0 + v1) * (tj_ + dv / amax))
    bad = h < need * (1 - TOL.reach_rel)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InfeasiblePlanError(f"a move of {h[i]:g} mm cannot change speed from {v0[i]:g} to {v1[i]:g} mm/s "
                                  f"within {amax:g} mm/s^2 and {jmax:g} mm/s^3")

    def phase(d: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Jerk time and duration of time-optimal speed changes by d (zero end accelerations)."""
        short = d * jmax < amax * amax
        tj = np.where(short, np.sqrt(np.maximum(d, 0.0) / jmax), tj_max)
        with np.errstate(invalid="ignore"):
            return tj, np.where(short, 2.0 * tj, tj_max + d / amax)

    def distance(vp: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
        _, ta_ = phase(vp - a)
        _, td_ = phase(vp - b)
        return 0.5 * (a + vp) * ta_ + 0.5 * (vp + b) * td_

    # case 1: v_max reached (B&M eq. 3.30)
    tj1, ta = phase(vmax - v0)
    tj2, td = phase(vmax - v1)
    tv = h / vmax - ta / 2.0 * (1 + v0 / vmax) - td / 2.0 * (1 + v1 / vmax)
    c2 = np.flatnonzero(tv < 0)
    if len(c2):
        # case 2: no cruise; the peak speed whose rise and fall cover h (distance grows with it)
        a, b, hh = v0[c2], v1[c2], h[c2]
        vm = np.broadcast_to(np.asarray(vmax, float), h.shape)[c2]
        lo, hi = np.maximum(a, b), vm.copy()
        act = np.arange(len(c2))
        for _ in range(200):
            la, ha = lo[act], hi[act]
            mid = 0.5 * (la + ha)
            up = distance(mid, a[act], b[act]) <= hh[act]
            la = np.where(up, mid, la)
            ha = np.where(up, ha, mid)
            lo[act], hi[act] = la, ha
            act = act[~(ha - la <= TOL.bisect_rel * (vm[act] if np.ndim(vmax) else vmax))]
            if len(act) == 0:
                break
        vp = lo
        t1, a1 = phase(vp - a)
        t2, d2 = phase(vp - b)
        with np.errstate(divide="ignore", invalid="ignore"):
            # the bisection leaves a sliver of distance: absorb it as a cruise at the peak
            cruise = np.where(vp > 0, np.maximum(0.0, (hh - distance(vp, a, b)) / vp), 0.0)
        tj1, ta, tj2, td, tv = tj1.copy(), ta.copy(), tj2.copy(), td.copy(), tv.copy()
        tj1[c2], ta[c2], tj2[c2], td[c2], tv[c2] = t1, a1, t2, d2, cruise
    return {"Tj1": tj1, "Ta": ta, "Tv": tv, "Tj2": tj2, "Td": td}


def _blend(h: FloatArray, v_max: Any, a_max: float, j_max: float | None, jerk: bool,
           v: FloatArray) -> PathTiming:
    """Moves blended through their corners: corner speeds lowered by a forward and a backward pass, then timed.

    h : (m,) float move lengths [mm]; v : (m + 1,) float speed bounds at the move ends
    [mm/s] (0 at both path ends).  The passes (:func:`_sweep`) and the phases
    (:func:`_trapezoid_phases_many`, :func:`_jerk_phases_many`) do on whole arrays
    what :func:`_blend_reference` does move by move, with the same bits.
    """
    if not jerk and _fg is not None:
        fast = _blend_trapezoid_compiled(h, v_max, a_max, v)
        if fast is not None:
            return fast
    jm = j_max if jerk else None
    v = _sweep(v, h, a_max, jm, v_max)  # forward: reachable from the previous corner
    v_rev = v_max[::-1].copy() if np.ndim(v_max) else v_max
    v = _sweep(v[::-1].copy(), h[::-1].copy(), a_max, jm, v_rev)[::-1].copy()  # backward: able to slow down
    if jerk:
        phases = _jerk_phases_many(h, v_max, a_max, j_max, v[:-1], v[1:])
        cols, jk = _jerk_segments(phases, j_max)
        return _assemble_cols(cols, jk, None, v[:-1], phases)
    phases = _trapezoid_phases_many(h, v_max, a_max, v[:-1], v[1:])
    return _assemble_cols([phases["Ta"], phases["Tv"], phases["Td"]], np.zeros(3), np.array([a_max, 0.0, -a_max]),
                          v[:-1], phases)


#: moves (or samples) from which the compiled trapezoid phases (and the samples' times) run on two threads
THREAD_MIN_MOVES = 50_000


def _pieces(fn: Any, m: int) -> list[Any]:
    """``fn((lo, hi))`` over range(m), in pieces on two threads where there are :data:`THREAD_MIN_MOVES` or
    more and a helper thread is allowed (:mod:`finplan.threads`)."""
    from ..threads import on_threads, row_pieces

    return on_threads(fn, row_pieces(m, THREAD_MIN_MOVES))


def _blend_trapezoid_compiled(h: FloatArray, v_max: Any, a_max: float, v_in: FloatArray) -> PathTiming | None:
    """:func:`_blend` for the trapezoid by the compiled passes of :mod:`finplan._fastgeom`: the sweeps as the
    sequential recurrence that :func:`_sweep` is the fixed point of, the phases and the assembly of
    :func:`_trapezoid_phases_many` and :func:`_assemble_cols` row by row, the same bits.  None where numpy
    must decide (a move it refuses, a path that never moves)."""
    h = np.ascontiguousarray(h, dtype=float)
    m = len(h)
    vm = np.ascontiguousarray(v_max, dtype=float) if np.ndim(v_max) else np.array([float(v_max)])
    v = np.empty(m + 1)
    _fg.sweep_trapezoid(np.ascontiguousarray(v_in, dtype=float), h, float(a_max), vm, TOL.reach_rel, v)
    _fg.sweep_trapezoid(v, h, float(a_max), vm, TOL.reach_rel, v, True)  # backward, in place
    vm2 = np.ascontiguousarray(v_max ** 2, dtype=float) if np.ndim(v_max) else np.array([v_max ** 2])
    ta, tv, td = np.empty(m), np.empty(m), np.empty(m)
    def phases(part: tuple[int, int]) -> tuple[int, int]:
        a, b = part
        sl = slice(None) if len(vm) == 1 else slice(a, b)
        sl2 = slice(None) if len(vm2) == 1 else slice(a, b)
        return _fg.trapezoid_phases(h[a:b], vm[sl], vm2[sl2], float(a_max), TOL.speed_change_rel, v[a:b + 1],
                                    ta[a:b], tv[a:b], td[a:b])

    res = _pieces(phases, m)
    if any(bad >= 0 for bad, _ in res) or sum(k for _, k in res) == 0:
        return None  # numpy names the refused move (or keeps the first segment of a path that never moves)
    kept = sum(k for _, k in res)
    v0 = v[:-1]
    t0, s0, vs, as_, dd = (np.empty(kept) for _ in range(5))
    move_t, move_s = np.empty(m + 1), np.empty(m + 1)
    _fg.assemble_trapezoid(ta, tv, td, float(a_max), v0, kept, t0, s0, vs, as_, dd, move_t, move_s)
    return PathTiming(t0, s0, vs, as_, np.zeros(kept), dd, move_t, move_s, {"Ta": ta, "Tv": tv, "Td": td})


def _blend_reference(h: FloatArray, v_max: float, a_max: float, j_max: float, jerk: bool,
                     v: FloatArray) -> PathTiming:
    """:func:`_blend` move by move (the former loop): the reference of tests/test_trajectory_blend.py."""
    v = np.array(v, float)
    jm = j_max if jerk else None
    for i in range(len(h)):  # forward: reachable from the previous corner
        v[i + 1] = min(v[i + 1], _reach(v[i], h[i], a_max, jm, v_max))
    for i in range(len(h) - 1, -1, -1):  # backward: able to slow down for the next
        v[i] = min(v[i], _reach(v[i + 1], h[i], a_max, jm, v_max))
    rows = []
    for i in range(len(h)):
        rows.append(jerk_phases(h[i], v_max, a_max, j_max, v[i], v[i + 1]) if jerk
                    else trapezoid_phases(h[i], v_max, a_max, v[i], v[i + 1]))
    keys = ("Tj1", "Ta", "Tv", "Tj2", "Td") if jerk else ("Ta", "Tv", "Td")
    phases = {k: np.array([r[k] for r in rows]) for k in keys}
    if jerk:
        cols, jk = _jerk_segments(phases, j_max)
        return _assemble_cols(cols, jk, None, v[:-1], phases)
    return _assemble_cols([phases["Ta"], phases["Tv"], phases["Td"]], np.zeros(3), np.array([a_max, 0.0, -a_max]),
                          v[:-1], phases)
