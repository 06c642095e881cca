"""Regions and charts: where on the surface a pattern is laid out.

A pattern is drawn in a flat *chart* (2-D coordinates in mm) and mapped onto
the surface point by point:

* :class:`ParamChart` - a (u, v) window of a parametric surface, scaled to
  mm by the mean lengths of its iso-parameter curves (a zigzag in the
  parameter plane); points are exact surface evaluations.
* A trimmed face (a STEP/IGES face, :class:`~finplan.geometry.step.StepFace`)
  carries its trim as (u, v) polygons, outer boundary and holes: its
  :class:`ParamChart` takes them as the region's polygon and holes, and a
  :class:`PlaneChart` on it treats a projection that lands outside the trim as
  a miss.
* :class:`PlaneChart` - an xy box or polygon (in the plane perpendicular to
  the projection direction, default -z) projected onto the surface: meshes
  by ray casting (the hit), parametric surfaces by Newton inversion of
  ``Q(u, v)`` (then exact evaluation).

Both answer :meth:`Chart.sample` (chart points -> surface points and normals,
raising :class:`~finplan.errors.ProjectionError` naming the first point off
the surface) and :meth:`Chart.probe` (stretch and curvature, used to space
points by the chord-error tolerance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import BoolArray, FloatArray
from ..errors import PathError, ProjectionError
from ..tolerances import TINY, TOL

try:  # the compiled nearest seed point (optional; scipy's cKDTree is the reference and the fallback)
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - built without a C compiler
    _fg = None

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.base import Surface, SurfaceSample
    from ..recipe import PathSpec


@dataclass(frozen=True)
class ChartProbe:
    """What a chart's mapping does to lengths, measured on a grid.

    stretch : largest |dP/dc| over the region [mm on the surface per chart mm].
    curvature_per_mm : largest curvature of chart lines mapped onto the surface [1/mm].
    """

    stretch: float
    curvature_per_mm: float

    def max_chart_step_mm(self, chord_tol_mm: float, max_spacing_mm: float) -> float:
        """Largest chart step whose surface chord stays within the tolerance and spacing."""
        # chord error of an arc of length L and curvature k: e ~ k L^2 / 8
        step = max_spacing_mm if self.curvature_per_mm <= 0 else min(
            max_spacing_mm, math.sqrt(8.0 * chord_tol_mm / self.curvature_per_mm))
        return step / max(self.stretch, TINY)


class Chart:
    """Base class: a flat 2-D layout space mapped onto a surface."""

    kind: str = "chart"
    #: ((a0, b0), (a1, b1)) - region box in chart coordinates after the margin [mm]
    box: tuple[tuple[float, float], tuple[float, float]]
    #: (k, 2) polygon in chart coordinates, or None
    polygon: FloatArray | None = None
    #: (k, 2) polygons cut out of ``polygon`` (the holes of a trimmed face), chart coordinates
    holes: tuple[FloatArray, ...] = ()
    #: True for a trimmed face's region: patterns route their links round holes and notches
    trimmed: bool = False
    margin_mm: float = 0.0
    surface: "Surface"

    def sample(self, chart_mm: Any) -> "SurfaceSample":  # pragma: no cover - abstract
        raise NotImplementedError

    def inside(self, chart_mm: FloatArray) -> BoolArray:
        """Points inside the region (the polygon, at least ``margin_mm`` from its edges)."""
        p = np.asarray(chart_mm, float)
        (a0, b0), (a1, b1) = self.box
        eps = TOL.size_rel * max(1.0, a1 - a0, b1 - b0)
        ok = (p[:, 0] >= a0 - eps) & (p[:, 0] <= a1 + eps) & (p[:, 1] >= b0 - eps) & (p[:, 1] <= b1 + eps)
        if self.polygon is not None:
            ok &= point_in_polygon(p, self.polygon)
            for hole in self.holes:
                ok &= ~point_in_polygon(p, hole)
            if self.margin_mm > 0:
                ok &= distance_to_polygon(p, self.polygon) >= self.margin_mm - eps
                for hole in self.holes:
                    ok &= distance_to_polygon(p, hole) >= self.margin_mm - eps
        return ok

    def rings(self) -> list[FloatArray]:
        """The region's boundary polygons: the outer one (the box when there is none), then the holes."""
        if self.polygon is None:
            (a0, b0), (a1, b1) = self.box
            return [np.array([[a0, b0], [a1, b0], [a1, b1], [a0, b1]])]
        return [self.polygon, *self.holes]

    def probe(self, n: int = 33) -> ChartProbe:
        """Stretch and curvature of the mapping on an ``n`` x ``n`` grid over the region box (measured once)."""
        probes = self.__dict__.setdefault("_probes", {})
        if n not in probes:
            probes[n] = self._measure_probe(n)
        return probes[n]

    def _measure_probe(self, n: int) -> ChartProbe:
        (a0, b0), (a1, b1) = self.box
        a, b = np.meshgrid(np.linspace(a0, a1, n), np.linspace(b0, b1, n), indexing="ij")
        s = self.sample_loose(np.column_stack([a.ravel(), b.ravel()]))
        p = s.reshape(n, n, 3)
        da, db = (a1 - a0) / (n - 1), (b1 - b0) / (n - 1)
        stretch = 1.0
        curv = 0.0
        with np.errstate(invalid="ignore"):
            for axis, d in ((0, da), (1, db)):
                if d <= TOL.length_mm:  # a region of no width along this axis: no chord to measure
                    continue
                dp = np.diff(p, axis=axis)
                seg = np.linalg.norm(dp, axis=-1)
                stretch = max(stretch, float(np.nanmax(seg)) / d if np.isfinite(seg).any() else 1.0)
                d2 = np.diff(p, n=2, axis=axis)
                l2 = np.take(seg, range(seg.shape[axis] - 1), axis=axis) ** 2
                k = np.linalg.norm(d2, axis=-1) / np.maximum(l2, TINY)
                if np.isfinite(k).any():
                    curv = max(curv, float(np.nanmax(k)))
        return ChartProbe(stretch, curv)

    def sample_loose(self, chart_mm: FloatArray) -> FloatArray:
        """(n, 3) points with NaN where the chart point is off the surface (no error)."""
        return self.sample(chart_mm).points_mm  # parametric charts never miss


def point_in_polygon(p: FloatArray, poly: FloatArray) -> BoolArray:
    """Even-odd rule, vectorised: (n, 2) points in a (k, 2) polygon.

    Each edge is tested only against the points whose y lies in its band [min(ya, yb), max(ya, yb)) (the
    points sorted by y), the only ones the crossing test ``(ya > y) != (yb > y)`` can pass: the same
    arithmetic for those pairs as :func:`_point_in_polygon_all` (every point against every edge, the
    reference, still used for a polygon with a coordinate that is not finite), so the same answers, in
    work that grows with the crossings rather than with points times edges."""
    p = np.asarray(p, float)
    poly = np.asarray(poly, float)
    n = len(p)
    if n == 0 or len(poly) == 0 or not np.isfinite(poly).all():
        return _point_in_polygon_all(p, poly)
    xa, ya = poly[:, 0], poly[:, 1]
    xb, yb = np.roll(xa, -1), np.roll(ya, -1)
    y = p[:, 1]
    order = np.argsort(y, kind="stable")
    ys = y[order]  # NaNs last: no band reaches them (the reference counts no crossing for a NaN y either)
    lo = np.searchsorted(ys, np.minimum(ya, yb), side="left")
    hi = np.searchsorted(ys, np.maximum(ya, yb), side="left")
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        return np.zeros(n, dtype=bool)
    edge = np.repeat(np.arange(len(poly)), counts)
    # the sorted positions lo[e], lo[e] + 1, ..., hi[e] - 1 of each edge's band, one after the other
    start = np.repeat(lo - np.cumsum(counts) + counts, counts)
    pts = order[start + np.arange(total)]
    ye, xe = y[pts], p[pts, 0]
    e_xa, e_ya = xa[edge], ya[edge]
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = e_xa + (ye - e_ya) * (xb[edge] - e_xa) / (yb[edge] - e_ya)
    hits = np.bincount(pts[xe < xi], minlength=n)
    return (hits % 2) == 1


def _point_in_polygon_all(p: FloatArray, poly: FloatArray) -> BoolArray:
    """:func:`point_in_polygon` by testing every point against every edge (the reference)."""
    x, y = p[:, 0:1], p[:, 1:2]
    xa, ya = poly[:, 0], poly[:, 1]
    xb, yb = np.roll(xa, -1), np.roll(ya, -1)
    cross = (ya > y) != (yb > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = xa + (y - ya) * (xb - xa) / (yb - ya)
    return (np.count_nonzero(cross & (x < xi), axis=1) % 2) == 1


def trim_of(surface: "Surface") -> list[FloatArray] | None:
    """A trimmed face's (u, v) polygons (outer first, then holes), or None for an untrimmed surface."""
    trim = getattr(surface, "trim_uv", None)
    return list(trim) if trim else None


def inside_trim(trim: list[FloatArray], u: FloatArray, v: FloatArray) -> BoolArray:
    """(n,) True where (u, v) lies inside the outer trim polygon and outside every hole."""
    p = np.column_stack([np.ravel(u), np.ravel(v)])
    ok = point_in_polygon(p, trim[0])
    for hole in trim[1:]:
        ok &= ~point_in_polygon(p, hole)
    return ok


#: point-edge pairs of one block of :func:`distance_to_polygon` (its temporaries stay near 100 MB)
DISTANCE_BLOCK_PAIRS = 2_000_000


def distance_to_polygon(p: FloatArray, poly: FloatArray) -> FloatArray:
    """(n,) distance from each point to the polygon's boundary [mm].

    In blocks of points of at most :data:`DISTANCE_BLOCK_PAIRS` point-edge pairs (each point's distance is
    its own: the same values as all at once, in bounded memory: 100,000 points against a 3,000-edge trim
    took 5 GB at once)."""
    p = np.asarray(p, float)
    poly = np.asarray(poly, float)
    step = max(1, DISTANCE_BLOCK_PAIRS // max(len(poly), 1))
    if len(p) <= step:
        return _distance_to_polygon(p, poly)
    return np.concatenate([_distance_to_polygon(p[a:a + step], poly) for a in range(0, len(p), step)])


def _distance_to_polygon(p: FloatArray, poly: FloatArray) -> FloatArray:
    """:func:`distance_to_polygon` of one block of points."""
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    ab = b - a
    t = np.clip(np.einsum("nki,nki->nk", p[:, None, :] - a, np.broadcast_to(ab, (len(p),) + ab.shape[1:]))
                / np.maximum(np.einsum("nki,nki->nk", ab, ab), TINY), 0.0, 1.0)
    q = a + t[..., None] * ab
    return np.min(np.linalg.norm(p[:, None, :] - q, axis=-1), axis=1)


def _ring_position(ring: FloatArray, p: FloatArray) -> tuple[float, float]:
    """(distance from ``p`` to the closed ring, arc-length position of its nearest point) [mm]."""
    a = ring
    b = np.roll(ring, -1, axis=0)
    ab = b - a
    L = np.sqrt(np.einsum("ki,ki->k", ab, ab))
    t = np.clip(np.einsum("ki,ki->k", p - a, ab) / np.maximum(L * L, TINY), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
    k = int(np.argmin(d))
    return float(d[k]), float(np.r_[0.0, np.cumsum(L)][k] + t[k] * L[k])


def boundary_walk(chart: Chart, p: Any, q: Any) -> FloatArray:
    """(m, 2) chart points from ``p`` to ``q`` along the region boundary nearest to both, the shorter way.

    Links a pattern's pieces around a hole (or a notch) instead of straight across it:
    ``p`` and ``q`` are where a line leaves and re-enters the region, so both lie on
    the same ring (within the margin).
    """
    p, q = np.asarray(p, float), np.asarray(q, float)
    best = None
    for ring in chart.rings():
        dp, sp = _ring_position(ring, p)
        dq, sq = _ring_position(ring, q)
        if best is None or dp + dq < best[0]:
            best = (dp + dq, ring, sp, sq)
    _, ring, sp, sq = best
    seg = np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)
    pos = np.r_[0.0, np.cumsum(seg)[:-1]]  # arc position of each vertex
    total = float(seg.sum())
    fwd = (sq - sp) % total
    if fwd <= total - fwd:  # walk forwards through the vertices strictly between sp and sq
        rel = (pos - sp) % total
        mid = np.argsort(rel[(rel > 0) & (rel < fwd)])
        idx = np.flatnonzero((rel > 0) & (rel < fwd))[mid]
    else:
        rel = (sp - pos) % total
        mid = np.argsort(rel[(rel > 0) & (rel < total - fwd)])
        idx = np.flatnonzero((rel > 0) & (rel < total - fwd))[mid]
    way = ring[idx]
    if chart.margin_mm > 0 and len(way):  # keep the walk the margin inside the boundary
        way = _inset(chart, ring, idx, chart.margin_mm)
    return np.vstack([p, way, q])


def _inset(chart: Chart, ring: FloatArray, idx: Any, margin_mm: float) -> FloatArray:
    """Ring vertices ``idx`` moved ``margin_mm`` into the region along their corner bisectors."""
    prev, nxt = np.roll(ring, 1, axis=0)[idx], np.roll(ring, -1, axis=0)[idx]
    v = ring[idx]
    t = (nxt - v) / np.maximum(np.linalg.norm(nxt - v, axis=1, keepdims=True), TINY) \
        + (v - prev) / np.maximum(np.linalg.norm(v - prev, axis=1, keepdims=True), TINY)
    n = np.column_stack([-t[:, 1], t[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), TINY)
    a, b = v + margin_mm * n, v - margin_mm * n
    return np.where(chart.inside(a)[:, None] | ~chart.inside(b)[:, None], a, b)


def segments_inside(chart: Chart, p: FloatArray, q: FloatArray, samples: int) -> BoolArray:
    """(k,) True where the straight chart segment p[i] -> q[i] stays in the region (``samples`` points)."""
    f = np.linspace(0.0, 1.0, samples + 1)[1:-1]
    ok = np.ones(len(p), dtype=bool)
    chunk = max(1, 16384 // max(len(f), 1))
    for s0 in range(0, len(p), chunk):
        a, b = p[s0:s0 + chunk], q[s0:s0 + chunk]
        pts = (a[:, None, :] + f[None, :, None] * (b - a)[:, None, :]).reshape(-1, 2)
        ok[s0:s0 + chunk] = chart.inside(pts).reshape(len(a), len(f)).all(axis=1)
    return ok


class ParamChart(Chart):
    """A (u, v) window of a parametric surface, scaled to mm."""

    kind = "uv"

    def __init__(self, surface: "Surface", uv: tuple[tuple[float, float], tuple[float, float]],
                 margin_mm: float = 0.0, trim_uv: list[FloatArray] | None = None) -> None:
        (u0, v0), (u1, v1) = uv
        for name, val in (("u0", u0), ("v0", v0), ("u1", u1), ("v1", v1)):
            if not (-TOL.param <= val <= 1 + TOL.param):
                raise ProjectionError(f"path.region.uv: {name} = {val:g} lies outside the surface's "
                                      f"parameter range [0, 1] ({surface.source or surface.kind})")
        self.surface = surface
        self.uv0 = (float(u0), float(v0))
        self.uv1 = (float(u1), float(v1))
        # mean iso-curve lengths over the window give the chart its mm scale
        t = np.linspace(0.0, 1.0, 65)
        g = np.linspace(0.0, 1.0, 9)
        uu, vv = np.meshgrid(u0 + t * (u1 - u0), v0 + g * (v1 - v0), indexing="ij")
        pu = surface.evaluate(uu, vv).points_mm
        la = float(np.mean(np.linalg.norm(np.diff(pu, axis=0), axis=-1).sum(axis=0)))
        uu, vv = np.meshgrid(u0 + g * (u1 - u0), v0 + t * (v1 - v0), indexing="ij")
        pv = surface.evaluate(uu, vv).points_mm
        lb = float(np.mean(np.linalg.norm(np.diff(pv, axis=1), axis=-1).sum(axis=1)))
        if la <= 0 or lb <= 0:
            raise PathError(f"path.region.uv: the window {list(uv)} has zero size on the surface")
        self.size_mm = (la, lb)
        self.margin_mm = float(margin_mm)
        m = self.margin_mm
        if 2 * m >= min(la, lb):
            raise PathError(f"path.margin_mm: {m:g} leaves no region (the window is {la:.4g} x {lb:.4g} mm)")
        self.box = ((m, m), (la - m, lb - m))
        if trim_uv:  # a trimmed face: the trim is the region's polygon and holes, the box shrinks to it
            rings = [self.from_uv(r[:, 0], r[:, 1]) for r in trim_uv]
            self.polygon, self.holes = rings[0], tuple(rings[1:])
            self.trimmed = True
            lo, hi = self.polygon.min(axis=0) + m, self.polygon.max(axis=0) - m
            (a0, b0), (a1, b1) = self.box
            a0, b0, a1, b1 = max(a0, lo[0]), max(b0, lo[1]), min(a1, hi[0]), min(b1, hi[1])
            if a1 <= a0 or b1 <= b0:
                raise PathError(f"path.region.uv: the window {list(uv)} does not overlap the face's trim "
                                f"({surface.source or surface.kind})")
            self.box = ((float(a0), float(b0)), (float(a1), float(b1)))

    def from_uv(self, u: Any, v: Any) -> FloatArray:
        """(n, 2) chart coordinates [mm] of normalised parameters (the inverse of :meth:`to_uv`)."""
        a = (np.asarray(u, float) - self.uv0[0]) / (self.uv1[0] - self.uv0[0]) * self.size_mm[0]
        b = (np.asarray(v, float) - self.uv0[1]) / (self.uv1[1] - self.uv0[1]) * self.size_mm[1]
        return np.column_stack([a, b])

    def to_uv(self, chart_mm: Any) -> tuple[FloatArray, FloatArray]:
        c = np.asarray(chart_mm, float)
        u = self.uv0[0] + c[..., 0] / self.size_mm[0] * (self.uv1[0] - self.uv0[0])
        v = self.uv0[1] + c[..., 1] / self.size_mm[1] * (self.uv1[1] - self.uv0[1])
        return np.clip(u, 0.0, 1.0), np.clip(v, 0.0, 1.0)

    def sample(self, chart_mm: Any) -> "SurfaceSample":
        u, v = self.to_uv(chart_mm)
        return self.surface.evaluate(u, v)


class PlaneChart(Chart):
    """An xy box or polygon (in the plane perpendicular to ``direction``) projected onto the surface."""

    kind = "plane"

    def __init__(self, surface: "Surface", direction: Any, box: Any = None, polygon: Any = None,
                 margin_mm: float = 0.0, normal: str = "vertex") -> None:
        d = np.asarray(direction, float)
        self.direction = d / np.linalg.norm(d)
        ref = np.array([1.0, 0.0, 0.0]) if abs(self.direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = ref - (ref @ self.direction) * self.direction
        self.e1 = e1 / np.linalg.norm(e1)
        self.e2 = np.cross(self.e1, self.direction)  # -z gives e1 = x, e2 = y
        self.surface = surface
        self.normal = normal
        self.margin_mm = float(margin_mm)
        if polygon is not None:
            self.polygon = np.asarray(polygon, float)
            lo, hi = self.polygon.min(axis=0), self.polygon.max(axis=0)
        elif box is not None:
            self.polygon = None
            lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        else:  # the whole surface: its bounds seen along the direction, a hair inside
            self.polygon = None
            corners = np.array(np.meshgrid(*surface.bounds_mm.T, indexing="ij")).reshape(3, -1).T
            c = np.column_stack([corners @ self.e1, corners @ self.e2])
            lo, hi = c.min(axis=0), c.max(axis=0)
            inset = TOL.edge_rel * float(np.max(hi - lo))
            lo, hi = lo + inset, hi - inset
        m = self.margin_mm
        if np.any(hi - lo <= 2 * m):
            raise PathError(f"path.margin_mm: {m:g} leaves no region (the region is "
                            f"{hi[0] - lo[0]:.4g} x {hi[1] - lo[1]:.4g} mm)")
        self.box = ((float(lo[0] + m), float(lo[1] + m)), (float(hi[0] - m), float(hi[1] - m)))
        self._seeds: "_SeedGrid | None" = None  # the Newton seeds on a parametric surface (made at first use)

    def to_3d(self, chart_mm: Any) -> FloatArray:
        """(n, 3) points a e1 + b e2 in the plane through the origin of chart points (n, 2) [mm]."""
        c = np.asarray(chart_mm, float)
        a, b = c[:, 0], c[:, 1]
        out = np.empty((len(c), 3))
        for k in range(3):  # by columns: (n,) products instead of (n, 3) broadcasts, the same bits
            out[:, k] = a * self.e1[k] + b * self.e2[k]
        return out

    def prepare(self, points: int) -> None:
        """A hint: about ``points`` chart points will be sampled in one go (a mesh may get its caster ready)."""
        prepare = getattr(self.surface, "prepare_cast", None) if not self.surface.is_parametric else None
        if prepare is not None:
            prepare(self.direction, points)

    def sample(self, chart_mm: Any, strict: bool = True) -> "SurfaceSample":
        c = np.asarray(chart_mm, float).reshape(-1, 2)
        if not self.surface.is_parametric:
            plane = getattr(self.surface, "project_plane", None)  # a mesh's compiled path (the same bits)
            s = plane(c, self.e1, self.e2, self.direction, self.normal, strict) if plane is not None else None
            if s is None:
                s = self.surface.project(self.to_3d(c), self.direction, normal=self.normal, strict=strict)
            return s
        return self._project_parametric(c, strict)

    def sample_loose(self, chart_mm: FloatArray) -> FloatArray:
        c = np.asarray(chart_mm, float).reshape(-1, 2)
        if not self.surface.is_parametric:  # points only: the face normal is free, the same hits
            return self.surface.project(self.to_3d(c), self.direction, normal="face", strict=False).points_mm
        return self.sample(c, strict=False).points_mm

    # -- parametric surfaces: Newton inversion of the projected Q(u, v) ------------------

    def _project_parametric(self, c: FloatArray, strict: bool) -> "SurfaceSample":
        from ..geometry.base import SurfaceSample

        surf = self.surface
        if self._seeds is None:
            self._seeds = _seed_grid(surf, self.e1, self.e2)
        uv = self._seeds.guv[self._seeds.nearest(c)]
        e = np.stack([self.e1, self.e2])
        for _ in range(30):
            p, su, sv = surf.derivatives(uv[:, 0], uv[:, 1])
            r = p @ e.T - c
            j = np.stack([su @ e.T, sv @ e.T], axis=2)  # (n, 2 rows, 2 cols)
            det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
            det = np.where(np.abs(det) < TINY, TINY, det)
            du = (j[:, 1, 1] * r[:, 0] - j[:, 0, 1] * r[:, 1]) / det
            dv = (-j[:, 1, 0] * r[:, 0] + j[:, 0, 0] * r[:, 1]) / det
            uv[:, 0] = np.clip(uv[:, 0] - du, 0.0, 1.0)
            uv[:, 1] = np.clip(uv[:, 1] - dv, 0.0, 1.0)
            if (np.max(np.abs(du), initial=0) < TOL.newton_param
                    and np.max(np.abs(dv), initial=0) < TOL.newton_param):
                break
        s = surf.evaluate(uv[:, 0], uv[:, 1])
        res = np.linalg.norm(s.points_mm @ e.T - c, axis=1)
        hit = res < TOL.on_surface_mm
        trim = trim_of(surf)
        if trim is not None:  # a hit outside a trimmed face's boundary (or in a hole) misses the part
            out = ~inside_trim(trim, uv[:, 0], uv[:, 1])
            res = np.where(out & hit, np.inf, res)
            hit &= ~out
        if strict and not hit.all():
            i = int(np.argmin(hit))
            xyz = self.to_3d(c[i:i + 1])[0]
            if trim is not None and out[i]:
                raise ProjectionError(f"{surf.source or 'surface'}: point {i} at {np.round(xyz, 4).tolist()} mm: "
                                      "projected along the region's direction it lands outside the face's trim "
                                      "(off its boundary or in a hole)")
            raise ProjectionError(f"{surf.source or 'surface'}: point {i} at {np.round(xyz[:2] if abs(self.direction[2]) > 0.99 else xyz, 4).tolist()} mm: "
                                  f"projected along {np.round(self.direction, 4).tolist()} it misses the surface "
                                  f"(nearest by {res[i]:.3g} mm)")
        pts = np.where(hit[:, None], s.points_mm, np.nan)
        nrm = np.where(hit[:, None], s.normals, np.nan)
        return SurfaceSample(pts, nrm, hit)


#: parameters per side of the grid that seeds the Newton inversion of a plane chart on a parametric surface
SEED_GRID_N = 129
#: chart points whose nearest seed the compiled search left undecided, up to which :meth:`_SeedGrid.nearest`
#: measures every seed's distance instead of building scipy's cKDTree (a few hundred in a shipped recipe)
SEED_BRUTE_MAX = 4096


class _SeedGrid:
    """A surface's :data:`SEED_GRID_N` ^2 parameter grid seen in a plane: its points (m, 2) there and (u, v)."""

    def __init__(self, pts: FloatArray, guv: FloatArray) -> None:
        self.pts, self.guv = pts, guv
        self._tree: Any = None

    def nearest(self, c: FloatArray) -> np.ndarray:
        """The index of the nearest grid point to each chart point of ``c`` (n, 2): scipy's
        ``cKDTree(pts).query(c)`` answer, from the compiled search where it is certain (a unique nearest);
        the few points it leaves (a nearest not unique by more than ``TOL.seed_tie_rel``: on a regular grid,
        points halfway between two) by every grid point's distance, the first of the nearest taken
        (:meth:`_closest`); cKDTree for every point without the compiled module, for more than
        :data:`SEED_BRUTE_MAX` left, and for a point that is not finite (its ValueError)."""
        c = np.ascontiguousarray(c, dtype=np.float64)
        idx = np.empty(len(c), dtype=np.int64)
        undecided = len(c)
        if _fg is not None and hasattr(_fg, "nearest_2d") and len(c):
            undecided = _fg.nearest_2d(self.pts, c, idx, TOL.seed_tie_rel)
        if undecided:
            rows = np.flatnonzero(idx < 0) if undecided < len(c) else np.arange(len(c))
            q = c[rows]
            if len(rows) <= SEED_BRUTE_MAX and np.isfinite(q).all():
                idx[rows] = self._closest(q)
            else:  # scipy.spatial's import (0.3-0.5 s in a fresh process) only where it is needed
                idx[rows] = self.tree().query(q)[1]
        return idx

    def _closest(self, q: FloatArray) -> np.ndarray:
        """The first of the grid points nearest to each point of ``q`` (k, 2), by the squared distance to
        every one, (x - px)^2 + (y - py)^2 as cKDTree sums it: its answer wherever the nearest is unique, and
        a fixed one (the lowest index) where it is not."""
        px, py = self.pts[:, 0], self.pts[:, 1]
        out = np.empty(len(q), dtype=np.int64)
        step = max(1, (1 << 20) // max(len(px), 1))  # rows of distances per block: about 8 MB
        for a in range(0, len(q), step):
            b = min(a + step, len(q))
            d = (px[None, :] - q[a:b, 0:1]) ** 2 + (py[None, :] - q[a:b, 1:2]) ** 2
            out[a:b] = np.argmin(d, axis=1)
        return out

    def tree(self) -> Any:
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.pts)
        return self._tree


def _seed_grid(surf: "Surface", e1: FloatArray, e2: FloatArray) -> _SeedGrid:
    """The seed grid of ``surf`` in the plane (e1, e2), made once per surface and plane and kept on the surface
    (a campaign's runs plan many paths over one surface, each with a chart of its own: 25-35 ms a chart on
    the die)."""
    key = (np.asarray(e1, float).tobytes(), np.asarray(e2, float).tobytes())
    cache = getattr(surf, "_plane_seeds", None)
    if cache is not None and key in cache:
        return cache[key]
    n = SEED_GRID_N
    g = surf.grid(n, n).points_mm.reshape(-1, 3)
    gu, gv = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    seed = _SeedGrid(np.column_stack([g @ e1, g @ e2]), np.column_stack([gu.ravel(), gv.ravel()]))
    seed.pts.setflags(write=False)
    seed.guv.setflags(write=False)  # shared: the callers take copies of its rows
    if cache is None:
        try:
            cache = surf._plane_seeds = {}
        except AttributeError:  # a surface that takes no attributes: made again per chart
            return seed
    if len(cache) >= 8:  # a few planes per surface at most in practice
        cache.pop(next(iter(cache)))
    cache[key] = seed
    return seed


def make_chart(surface: "Surface", path: "PathSpec") -> Chart:
    """The chart of ``path.region`` on ``surface`` (default: the whole surface)."""
    reg = path.region
    if reg.box_mm is not None or reg.polygon_mm is not None:
        return PlaneChart(surface, reg.direction, box=reg.box_mm, polygon=reg.polygon_mm,
                          margin_mm=path.margin_mm, normal=path.normal)
    if surface.is_parametric:
        return ParamChart(surface, reg.uv or ((0.0, 0.0), (1.0, 1.0)), path.margin_mm, trim_uv=trim_of(surface))
    if reg.uv is not None:  # a mesh's (u, v) spans the xy box of its bounds
        lo, hi = surface.bounds_mm
        (u0, v0), (u1, v1) = reg.uv
        box = ((lo[0] + u0 * (hi[0] - lo[0]), lo[1] + v0 * (hi[1] - lo[1])),
               (lo[0] + u1 * (hi[0] - lo[0]), lo[1] + v1 * (hi[1] - lo[1])))
        return PlaneChart(surface, (0.0, 0.0, -1.0), box=box, margin_mm=path.margin_mm, normal=path.normal)
    return PlaneChart(surface, reg.direction, margin_mm=path.margin_mm, normal=path.normal)
