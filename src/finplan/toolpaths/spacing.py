"""Equal distances on the surface: the arc-length reparametrisation of a region (``path.spacing``).

A pattern is drawn in its region's chart (:mod:`finplan.toolpaths.region`);
how far apart its lines land on the part depends on how the chart maps onto
the surface.  With ``path.spacing: surface`` (the default) the zigzag passes
and the Hilbert cells are placed at equal *surface* distances instead of equal
chart distances:

* along one chart direction, the surface length of the region is measured on
  :data:`LINES` chart lines spread across it (polyline lengths of
  :data:`SAMPLES` surface points each, points off the surface or outside the
  region left out), averaged segment by segment into one cumulative length
  ``s(c)``; being a sum of positive lengths it is monotone, and equal
  fractions of ``s`` are mapped back to chart coordinates by a monotone
  cubic interpolation of that table (PCHIP);
* the zigzag takes this map across its passes, the Hilbert grid one map per
  chart axis (a tensor grid: a doubly curved surface cannot make every cell
  exactly square, so what is left over is measured and reported).

With ``path.spacing: uv`` the lines are equal steps of the chart itself: of
(u, v) for a parametric window, of x, y in the projection plane for a box or
polygon region and for meshes.  A mesh's chart is already in plane mm, so on
a gently sloped part ``uv`` lies within the slope's few per cent of
``surface``; ``surface`` measures the mesh by ray casting like a parametric
surface and corrects that too.

What each pattern reports in its ``meta`` (then in the trajectory's meta and
in ``path stats``): ``spacing`` (the mode), ``spacing_mm`` (min, mean, max of
the measured pass gaps or cell sides [mm]) and ``spacing_spread``, the largest
``(max - min) / mean`` of those, per direction for a Hilbert grid [-].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from .region import Chart

#: chart lines whose surface lengths are averaged for one direction's map
LINES = 17
#: surface samples along each of those lines
SAMPLES = 257
#: most pass pairs (zigzag) or grid lines (Hilbert) measured for the reported spread
MEASURED = 96
#: points measured along each pass pair
ALONG = 17
#: samples of the next pass around each measured point (its nearest point lies among them)
WINDOW = 17

#: relative accuracy of a measured gap or side (polyline lengths of exact surface points) [-]
MEASURE_REL = TOL.measure_rel

MODES = ("uv", "surface")


@dataclass(frozen=True)
class LengthMap:
    """The surface length of a region along one chart direction, averaged across it.

    c : (k,) chart coordinates along the direction, ``c_range`` end to end [mm].
    s_mm : (k,) mean cumulative surface length at ``c`` (0 ... ``total_mm``) [mm].
    widths_mm : (LINES,) surface length of the region on each measured line [mm].
    """

    c: FloatArray
    s_mm: FloatArray
    widths_mm: FloatArray

    @property
    def total_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def widest_mm(self) -> float:
        """The longest measured line, or the mean length where that is longer [mm]."""
        return max(float(np.max(self.widths_mm, initial=0.0)), self.total_mm)

    def at_fraction(self, f: Any) -> FloatArray:
        """Chart coordinates where the mean surface length reaches fractions ``f`` (0 ... 1) of the total.

        The table ``c(s)`` is interpolated by monotone cubic pieces (PCHIP): it stays
        monotone like linear interpolation and follows a stretch that varies across the
        region (a speed vanishing at an edge) to ~1e-6 where linear pieces miss by ~1e-3.
        """
        from ..pchip import PchipInterpolator  # scipy's bit for bit, without importing scipy.interpolate

        q = np.clip(np.asarray(f, float), 0.0, 1.0) * self.total_mm
        if np.all(np.diff(self.s_mm) > 0):
            return PchipInterpolator(self.s_mm, self.c)(q)
        return np.interp(q, self.s_mm, self.c)  # a stretch of zero somewhere: linear pieces


def length_map(chart: "Chart", along: Any, across: Any, c_range: tuple[float, float],
               t_range: tuple[float, float], lines: int = LINES, samples: int = SAMPLES) -> LengthMap:
    """Measure the region's surface length along the chart direction ``along``.

    Parameters
    ----------
    chart : the region's chart.
    along, across : (2,) unit chart directions: lengths are measured along ``along`` on
        lines at ``lines`` positions across (the middles of equal parts of ``t_range``).
    c_range : (lo, hi) chart coordinate along ``along`` covered by the region [mm].
    t_range : (lo, hi) chart coordinate along ``across`` covered by the region [mm].
    """
    a, b = np.asarray(along, float), np.asarray(across, float)
    c = np.linspace(float(c_range[0]), float(c_range[1]), samples)
    t = t_range[0] + (np.arange(lines) + 0.5) / lines * (t_range[1] - t_range[0])
    pts = (c[None, :, None] * a + t[:, None, None] * b).reshape(-1, 2)
    ok = chart.inside(pts)
    p = np.full((len(pts), 3), np.nan)
    if ok.any():
        p[ok] = chart.sample_loose(pts[ok])
    p = p.reshape(lines, samples, 3)
    seg = np.linalg.norm(np.diff(p, axis=1), axis=-1)  # (lines, samples - 1), NaN off the region
    dc = np.diff(c)
    valid = np.isfinite(seg)
    n_valid = valid.sum(axis=0)
    total = np.where(valid, seg, 0.0).sum(axis=0)
    # where no line crosses a piece (a concave polygon's notch), the mean stretch elsewhere
    stretch = float(total.sum() / np.sum(dc * n_valid)) if n_valid.any() else 1.0
    mean_seg = np.where(n_valid > 0, total / np.maximum(n_valid, 1), stretch * dc)
    s = np.r_[0.0, np.cumsum(mean_seg)]
    widths = np.where(valid, seg, 0.0).sum(axis=1)
    return LengthMap(c, s, widths)


def check_mode(path: Any) -> str:
    """``path.spacing`` checked: ``uv`` or ``surface``."""
    from ..errors import unknown_name

    mode = getattr(path, "spacing", "surface")
    if mode not in MODES:
        raise unknown_name("path.spacing", mode, list(MODES))
    return str(mode)


def spread(values_mm: FloatArray) -> tuple[list[float] | None, float | None]:
    """([min, mean, max], (max - min) / mean) of the finite lengths; (None, None) for none [mm], [-]."""
    v = np.asarray(values_mm, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None, None
    lo, mean, hi = float(v.min()), float(v.mean()), float(v.max())
    return [lo, mean, hi], ((hi - lo) / mean if mean > 0 else None)


def point_to_polylines_mm(p: FloatArray, lines: FloatArray) -> FloatArray:
    """(k,) distance from each point ``p`` (k, 3) to its polyline ``lines`` (k, w, 3) (NaN vertices skipped) [mm]."""
    a, b = lines[:, :-1], lines[:, 1:]
    ab = b - a
    ap = p[:, None, :] - a
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.clip(np.einsum("kwi,kwi->kw", ap, ab) / np.einsum("kwi,kwi->kw", ab, ab), 0.0, 1.0)
        d = np.linalg.norm(ap - f[..., None] * ab, axis=-1)
    d = np.where(np.isfinite(d), d, np.inf)
    out = d.min(axis=1)
    return np.where(np.isfinite(out), out, np.nan)


def _every(n: int, most: int) -> np.ndarray:
    """Up to ``most`` indices spread evenly over range(n)."""
    i = np.round(np.linspace(0, n - 1, min(n, most))).astype(np.int64)  # non-decreasing
    # np.unique's answer, without its import of numpy.ma (5 ms of every command)
    return i[np.r_[True, i[1:] != i[:-1]]] if len(i) else i


def pass_gaps_mm(chart: "Chart", offsets: FloatArray, t_dir: FloatArray, n_dir: FloatArray,
                 t_range: tuple[float, float]) -> FloatArray:
    """Surface distances between neighbouring zigzag passes (lines ``c n + t t_dir`` at the offsets) [mm].

    From :data:`ALONG` points on a pass (up to :data:`MEASURED` pass pairs) to the
    nearest point of the next pass, found on a polyline of :data:`WINDOW` samples
    around the point straight across; points outside the region are left out.
    """
    if len(offsets) < 2:
        return np.zeros(0)
    k = _every(len(offsets) - 1, MEASURED)
    c0, c1 = offsets[k], offsets[k + 1]
    t = t_range[0] + (np.arange(ALONG) + 0.5) / ALONG * (t_range[1] - t_range[0])
    base = (c0[:, None, None] * n_dir + t[None, :, None] * t_dir).reshape(-1, 2)
    gap = np.repeat(c1 - c0, ALONG)
    ok = chart.inside(base) & chart.inside(base + gap[:, None] * n_dir)
    if not ok.any():
        return np.zeros(0)
    base, gap = base[ok], gap[ok]
    w = np.linspace(-2.0, 2.0, WINDOW)  # the foot lies within a couple of gaps along the next pass
    win = (base[:, None, :] + gap[:, None, None] * n_dir + (gap[:, None] * w)[..., None] * t_dir)
    p = chart.sample_loose(base)
    q = chart.sample_loose(win.reshape(-1, 2)).reshape(len(base), WINDOW, 3)
    return point_to_polylines_mm(p, q)


def cell_sides_mm(chart: "Chart", a_centres: FloatArray, b_centres: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Surface distances between neighbouring Hilbert cell centres along a and along b [mm].

    Measured on up to :data:`MEASURED` grid lines each way (every pair of neighbours
    on them); pairs with a centre outside the region are left out.
    """
    out = []
    for axis, (first, second) in enumerate(((a_centres, b_centres), (b_centres, a_centres))):
        if len(first) < 2:
            out.append(np.zeros(0))
            continue
        i = _every(len(first) - 1, MEASURED)
        j = _every(len(second), MEASURED)
        x0, y = np.meshgrid(first[i], second[j], indexing="ij")
        x1, _ = np.meshgrid(first[i + 1], second[j], indexing="ij")
        if axis == 0:
            p0, p1 = np.column_stack([x0.ravel(), y.ravel()]), np.column_stack([x1.ravel(), y.ravel()])
        else:
            p0, p1 = np.column_stack([y.ravel(), x0.ravel()]), np.column_stack([y.ravel(), x1.ravel()])
        ok = chart.inside(p0) & chart.inside(p1)
        if not ok.any():
            out.append(np.zeros(0))
            continue
        d = np.linalg.norm(chart.sample_loose(p1[ok]) - chart.sample_loose(p0[ok]), axis=1)
        out.append(d)
    return out[0], out[1]
