"""The geometric tool path: points on the surface, split into moves at corners."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .._types import BoolArray, FloatArray, IntArray
from ..errors import PathError
from ..tolerances import TINY, TOL

try:  # the optional compiled pass (setup.py builds it where a C compiler is found): the same bits
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import PathSpec
    from .region import Chart

#: a direction change above this angle makes a corner (a move boundary) [rad]
CORNER_RAD = np.deg2rad(1.0)
#: most points a toolpath may have: as many as a trajectory may have samples
#: (:data:`finplan.trajectory.build.MAX_SAMPLES`), since by default every point is a sample
#: (about 1.2 kB each with the trajectory: 6 GB)
MAX_POINTS = 5_000_000


@dataclass(frozen=True)
class Toolpath:
    """A path on the surface, before timing.

    Attributes
    ----------
    points_mm : (n, 3) float - contact points on the surface [mm].
    normals : (n, 3) float - outward unit surface normals [-].
    s_mm : (n,) float - arc length of the polyline through the points [mm].
    breaks : (m + 1,) int - indices of the move ends: move k runs from point
        ``breaks[k]`` to ``breaks[k + 1]`` (corners are shared points).
    corner_rad : (m - 1,) float - turning angle at each inner break [rad].
    pattern : name of the pattern that made it.
    locate : callable ``s_mm (k,) -> (points_mm (k, 3), normals (k, 3))`` that
        evaluates the surface exactly at arc lengths along the path (resampling).
    quat_keys : optional taught orientations: ``(s_mm (K,), quats_wxyz (K, 4))``.
    meta : pattern parameters (order, stepover, cell size...).
    """

    points_mm: FloatArray
    normals: FloatArray
    s_mm: FloatArray
    breaks: IntArray
    corner_rad: FloatArray
    pattern: str
    locate: Callable[[FloatArray], tuple[FloatArray, FloatArray]] = field(repr=False, compare=False)
    quat_keys: tuple[FloatArray, FloatArray] | None = field(default=None, repr=False, compare=False)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.points_mm.shape[0])

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def move_lengths_mm(self) -> FloatArray:
        """(m,) float - length of each move [mm]."""
        return np.diff(self.s_mm[self.breaks])

    @property
    def n_moves(self) -> int:
        return int(len(self.breaks) - 1)


def row_norm(x: FloatArray) -> FloatArray:
    """(n,) Euclidean length of each row of ``x`` (n, k), k = 2 or 3 [same unit as x].

    The same bits as ``np.linalg.norm(x, axis=1)`` (which sums the squares left
    to right) in a fifth of the time: a reduction over a short last axis is
    slow in numpy, whole columns are not.
    """
    if x.shape[1] == 2:
        return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1])
    if x.shape[1] == 3:
        return np.sqrt((x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1]) + x[:, 2] * x[:, 2])
    return np.linalg.norm(x, axis=1)


def arc_length(points_mm: FloatArray) -> FloatArray:
    """(n,) cumulative polyline length of (n, 3) points [mm]."""
    s = np.zeros(len(points_mm))
    if len(points_mm) > 1:
        np.cumsum(row_norm(np.diff(points_mm, axis=0)), out=s[1:])
    return s


def turning_angles(points_mm: FloatArray) -> FloatArray:
    """(n - 2,) angle between consecutive chords at the inner points [rad] (0 where a chord is empty)."""
    d = np.diff(points_mm, axis=0)
    return _chord_angles(d, row_norm(d))


def _chord_angles(d: FloatArray, ln: FloatArray) -> FloatArray:
    """(m - 1,) angle between consecutive chords ``d`` (m, k) of lengths ``ln`` (m,) [rad]."""
    u = d / np.maximum(ln, TINY)[:, None]
    if u.shape[1] == 2:  # einsum("ij,ij->i") on (x, y, 0) rows, written out: the same angles
        c = u[:-1, 0] * u[1:, 0] + u[:-1, 1] * u[1:, 1]
    else:
        c = np.einsum("ij,ij->i", u[:-1], u[1:])
    ang = np.arccos(np.clip(c, -1.0, 1.0))
    ang[(ln[:-1] <= 0) | (ln[1:] <= 0)] = 0.0
    return ang


def _turns_over(d: FloatArray, ln: FloatArray, limit_rad: float) -> BoolArray:
    """(m - 1,) where consecutive chords ``d`` (m, 2) of lengths ``ln`` (m,) turn by more than ``limit_rad``.

    The same answer as ``_chord_angles(d, ln) > limit_rad``; the arc cosine is
    taken only where the cosine lies near cos(limit), since elsewhere (a
    straight run or a quarter turn of a Hilbert path) the cosine decides it.
    """
    u = d / np.maximum(ln, TINY)[:, None]
    c = np.clip(u[:-1, 0] * u[1:, 0] + u[:-1, 1] * u[1:, 1], -1.0, 1.0)
    thr = math.cos(limit_rad)
    turn = c < thr
    near = np.flatnonzero(np.abs(c - thr) < TOL.turn_cos)  # arccos' slope here is 1/sin(limit): the band is far above its error
    turn[near] = np.arccos(c[near]) > limit_rad
    turn &= (ln[:-1] > 0) & (ln[1:] > 0)
    return turn


def polyline_toolpath(chart: "Chart", chart_pts: FloatArray, path: "PathSpec", pattern: str,
                      meta: dict[str, Any] | None = None) -> Toolpath:
    """Map a chart polyline onto the surface, spaced by the chord tolerance, split at corners.

    Parameters
    ----------
    chart : the region's chart.
    chart_pts : (k, 2) float - polyline vertices in chart coordinates [mm].
    path : the recipe's path section (``chord_tol_mm``, ``max_spacing_mm``).
    """
    c = np.array(chart_pts, dtype=float)  # a copy: ``locate`` keeps it
    fast = _chart_fast(chart, c, path) if _fg is not None and c.ndim == 2 and c.shape[1] == 2 else None
    if fast is not None:  # a fine grid (every segment one piece), no repeated vertex: the compiled look
        corner_v, probe, spacing = fast
        start = np.arange(len(c), dtype=np.int64)
        dense = c
    else:
        corner_v, probe, spacing, start, dense = _chart_numpy(chart, c, path, pattern)
    sample = chart.sample(dense)
    pts, nrm = sample.points_mm, sample.normals
    breaks = start[corner_v]
    corner = np.zeros(max(len(breaks) - 2, 0))
    if _fg is not None and pts.dtype == np.float64 and pts.flags.c_contiguous and pts.ndim == 2 and pts.shape[1] == 3:
        # the arc length and the corners' cosines in one compiled pass (the same sums and bits)
        s = np.empty(len(pts))
        cos = np.empty(len(corner))
        inner = np.ascontiguousarray(breaks[1:-1], dtype=np.int64)
        _two_ways(lambda what: _fg.polyline_measure(pts, inner, TINY, s, cos, what), len(pts))
        corner = np.arccos(cos)
    else:
        s, corner = _measure_numpy(pts, breaks, corner)

    def locate(s_query: FloatArray) -> tuple[FloatArray, FloatArray]:
        q = np.asarray(s_query, float)
        ca = np.interp(q, s, dense[:, 0])
        cb = np.interp(q, s, dense[:, 1])
        out = chart.sample(np.column_stack([ca, cb]))
        return out.points_mm, out.normals

    info = {"chart": chart.kind, "chart_box_mm": [list(chart.box[0]), list(chart.box[1])],
            "chord_tol_mm": path.chord_tol_mm, "max_spacing_mm": spacing,
            "surface_stretch": probe.stretch, "surface_curvature_per_mm": probe.curvature_per_mm}
    info.update(meta or {})
    return Toolpath(pts, nrm, s, breaks.astype(np.int64), corner, pattern, locate, None, info)


def _chart_numpy(chart: "Chart", c: FloatArray, path: "PathSpec", pattern: str) -> tuple[Any, ...]:
    """The chart polyline's corners (vertex indices), the chart's probe, the spacing [mm], each vertex's index
    in the subdivided list and the subdivided chart points (c: (k, 2) [mm]; repeated vertices dropped)."""
    seg = np.diff(c, axis=0)
    seg_len = row_norm(seg)
    keep = seg_len > TOL.length_mm
    if not keep.all():  # drop repeated vertices
        c = c[np.r_[True, keep]]
        seg = np.diff(c, axis=0)
        seg_len = row_norm(seg)
    if len(c) < 2:
        raise PathError(f"path: the {pattern} pattern gives fewer than two distinct points in the region")
    # corners in the chart: where the direction of the chart polyline changes
    corner_v = np.r_[0, np.flatnonzero(_turns_over(seg, seg_len, CORNER_RAD)) + 1, len(c) - 1]
    # subdivide every chart segment so its surface chord meets the tolerance and spacing
    probe = chart.probe()
    spacing = path.max_spacing_mm if path.max_spacing_mm is not None else default_spacing_mm(path)
    step = probe.max_chart_step_mm(path.chord_tol_mm, spacing)
    with np.errstate(over="ignore", divide="ignore"):  # counted in float, checked before the cast
        pieces_f = np.maximum(1.0, np.ceil(seg_len / step - TOL.round_slack))
        n_points = float(np.sum(pieces_f)) + 1.0
    if not n_points <= MAX_POINTS:
        raise PathError(too_many_points_message(f"the {pattern} path", n_points, path, probe, spacing,
                                                float(np.sum(seg_len)) * probe.stretch))
    pieces = pieces_f.astype(np.int64)
    if np.all(pieces == 1):  # every chart segment is short enough already (a fine Hilbert grid)
        start = np.arange(len(c), dtype=np.int64)
        dense = c
    else:
        start = np.r_[0, np.cumsum(pieces)]  # index of each chart vertex in the subdivided list
        total = int(start[-1]) + 1
        seg_of = np.repeat(np.arange(len(seg)), pieces)
        frac = (np.arange(total - 1) - start[seg_of]) / pieces[seg_of]
        dense = np.empty((total, 2))
        dense[:-1] = c[seg_of] + frac[:, None] * seg[seg_of]
        dense[-1] = c[-1]
    return corner_v, probe, spacing, start, dense


def _chart_fast(chart: "Chart", c: FloatArray, path: "PathSpec") -> tuple[Any, ...] | None:
    """:func:`_chart_numpy`'s corners, probe and spacing by the compiled ``chart_turns`` (the same sums, the
    arc cosine of the cosines near the corner angle numpy's) where no vertex repeats and every segment is one
    piece; None otherwise (then the numpy code runs)."""
    if len(c) < 3:
        return None
    probe = chart.probe()
    spacing = path.max_spacing_mm if path.max_spacing_mm is not None else default_spacing_mm(path)
    step = probe.max_chart_step_mm(path.chord_tol_mm, spacing)
    cos = np.empty(len(c) - 2)
    code = np.empty(len(c) - 2, dtype=np.uint8)
    cc = np.ascontiguousarray(c)
    k = len(c) - 2

    def piece(what: int) -> tuple[int, int]:  # what 1: the first half of the cosines, 2: the rest (3: all)
        lo, hi = (0, k) if what == 3 else ((0, k // 2) if what == 1 else (k // 2, k))
        return _fg.chart_turns(cc[lo:hi + 2], math.cos(CORNER_RAD), TOL.turn_cos, TINY, TOL.length_mm, step,
                               TOL.round_slack, cos[lo:hi], code[lo:hi])

    res = _two_ways(piece, len(c))
    if any(rep for rep, _ in res) or not all(one for _, one in res) or not float(len(c)) <= MAX_POINTS:
        return None
    near = np.flatnonzero(code == 2)
    code[near] = np.arccos(cos[near]) > CORNER_RAD
    corner_v = np.r_[0, np.flatnonzero(code) + 1, len(c) - 1]
    return corner_v, probe, spacing


#: points from which a toolpath's compiled passes run in two parts on two threads
THREAD_MIN_POINTS = 50_000


def _two_ways(fn: Any, n: int) -> list[Any]:
    """``[fn(3)]``, or ``fn(1)`` and ``fn(2)`` on this thread and a helper thread where there are many points and
    a helper thread is allowed (:mod:`finplan.threads`; ``fn`` releases the GIL, the two share no output)."""
    from ..threads import helper_allowed, on_threads

    if n >= THREAD_MIN_POINTS and helper_allowed():
        return on_threads(fn, [1, 2])
    return [fn(3)]


def _measure_numpy(pts: FloatArray, breaks: IntArray, corner: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The arc length (n,) [mm] of the points (n, 3) and the turning angle [rad] at each inner break
    (``corner`` zeros of their count): the reference of the compiled ``polyline_measure``."""
    chord = np.diff(pts, axis=0)
    chord_len = row_norm(chord)
    s = np.zeros(len(pts))
    np.cumsum(chord_len, out=s[1:])
    if len(breaks) > 2:  # turning angle of the surface polyline at each inner break
        b = breaks[1:-1]
        cx, cy, cz = chord[:, 0], chord[:, 1], chord[:, 2]
        # chord[b - 1] . chord[b], summed (x + z) + y like einsum("ij,ij->i"), without (m, 3) gathers
        dot = (cx[b - 1] * cx[b] + cz[b - 1] * cz[b]) + cy[b - 1] * cy[b]
        cos = dot / np.maximum(chord_len[b - 1] * chord_len[b], TINY)
        corner = np.arccos(np.clip(cos, -1.0, 1.0))
    return s, corner


def spacing_reason(path: "PathSpec", probe: Any, spacing_mm: float) -> str:
    """What sets the point spacing on the surface: ``path.chord_tol_mm`` on the curvature, or the spacing."""
    k = float(probe.curvature_per_mm)
    if k > 0 and math.sqrt(8.0 * path.chord_tol_mm / k) < spacing_mm:
        return (f"{math.sqrt(8.0 * path.chord_tol_mm / k):.3g} mm (from path.chord_tol_mm {path.chord_tol_mm:g} mm "
                f"on a curvature of {k:.3g} /mm)")
    given = "" if path.max_spacing_mm is not None else ", the default"
    return f"{spacing_mm:.3g} mm (path.max_spacing_mm{given})"


def count_text(n: float) -> str:
    """A point count for a message: ``6,900,000``, or ``1.2e+11`` when large, ``more than 1e308`` when infinite."""
    if not math.isfinite(n):
        return "more than 1e308"
    return f"{n:,.0f}" if n < 1e12 else f"{n:.3g}"


def too_many_points_message(what: str, n_points: float, path: "PathSpec", probe: Any, spacing_mm: float,
                            length_mm: float) -> str:
    """The refusal of a path needing more than :data:`MAX_POINTS` points, naming what sets its count."""
    return (f"path: {what} at a point spacing of {spacing_reason(path, probe, spacing_mm)} needs about "
            f"{count_text(n_points)} points (about {length_mm:.4g} mm on the surface), more than the "
            f"{MAX_POINTS:,} a path may have; raise path.max_spacing_mm or path.chord_tol_mm, "
            "or plan a smaller region")


def default_spacing_mm(path: "PathSpec") -> float:
    """Largest point spacing when ``path.max_spacing_mm`` is not given [mm]."""
    return 2.0
