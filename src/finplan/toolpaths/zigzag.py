"""Zigzag (boustrophedon raster) paths: parallel passes joined by short turns (seed 000, Figure 3).

Passes run at ``path.angle_deg`` from the chart's first axis (u, or x).  Their
number is the fewest that keeps them at most ``stepover`` apart on the surface
on every measured line across the region (the widest sets it); the first and
last passes lie on the region's edges (after the margin).  ``path.spacing:
surface`` (default) places them at equal fractions of the region's mean surface
length across the passes, so they are one spacing apart on the part however
the surface is parametrised; ``uv`` at equal steps of the chart (u, v, or plane
x, y).  The gaps measured on the surface between neighbouring passes go into
the meta (``spacing_mm``, ``spacing_spread``, see :mod:`.spacing`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .._types import FloatArray
from ..errors import PathError
from ..tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.base import Surface
    from ..recipe import PathSpec, ToolSpec
    from .model import Toolpath
    from .region import Chart

#: most passes planned (a guard against a stepover far too small for the region)
MAX_PASSES = 200_000


def stepover_mm(path: "PathSpec", tool: "ToolSpec") -> float:
    """The pass spacing: ``path.stepover_mm``, or from the scallop height for the tool radius, or half the tool.

    A round tool of radius R leaves cusps of height e between passes spaced
    h = 2 sqrt(e (2R - e)).
    """
    r = 0.5 * tool.diameter_mm
    if path.stepover_mm is not None:
        h = float(path.stepover_mm)
        if h <= 0:
            raise PathError(f"path.stepover_mm: must be > 0, got {h:g}")
        if h > tool.diameter_mm:
            raise PathError(f"path.stepover_mm: must not exceed tool.diameter_mm {tool.diameter_mm:g}, got {h:g}")
        return h
    if path.scallop_mm is not None:
        e = float(path.scallop_mm)
        if e <= 0 or e >= r:
            raise PathError(f"path.scallop_mm: must be > 0 and below the tool radius {r:g} mm, got {e:g}")
        return 2.0 * math.sqrt(e * (2.0 * r - e))
    return r


def _region_polygon(chart: "Chart") -> FloatArray:
    if chart.polygon is not None:
        return chart.polygon
    (a0, b0), (a1, b1) = chart.box
    return np.array([[a0, b0], [a1, b0], [a1, b1], [a0, b1]])


def _clip_line(poly: FloatArray, t_dir: FloatArray, n_dir: FloatArray, c: float,
               holes: tuple[FloatArray, ...] = ()) -> list[tuple[float, float]]:
    """Intervals (in the t coordinate) of the line {p . n = c} inside the polygon and outside its holes (even-odd)."""
    a = np.concatenate([poly, *holes]) if holes else poly
    b = np.concatenate([np.roll(r, -1, axis=0) for r in (poly, *holes)]) if holes else np.roll(poly, -1, axis=0)
    da, db = a @ n_dir - c, b @ n_dir - c
    cross = (da > 0) != (db > 0)
    if not cross.any():
        return []
    f = da[cross] / (da[cross] - db[cross])
    p = a[cross] + f[:, None] * (b[cross] - a[cross])
    ts = np.sort(p @ t_dir)
    size = float(np.ptp(poly @ t_dir))
    return [(float(ts[i]), float(ts[i + 1])) for i in range(0, len(ts) - 1, 2)
            if ts[i + 1] - ts[i] > TOL.edge_rel * max(size, 1.0)]


#: rounds of adding passes until every measured gap is within the stepover
PASS_ROUNDS = 4


def _pass_offsets(chart: "Chart", poly: FloatArray, t_dir: FloatArray, n_dir: FloatArray,
                  h: float, mode: str) -> tuple[FloatArray, float, FloatArray]:
    """Offsets of the passes across ``n_dir``: the fewest whose measured surface gaps are all <= ``h``.

    Starts from the mean surface width over ``h`` gaps and adds passes in proportion
    to the largest gap measured (:func:`.spacing.pass_gaps_mm`) until it fits.
    Returns the chart offsets, their mean spacing on the surface [mm] (<= ``h``)
    and the measured gaps [mm].
    """
    from .spacing import MEASURE_REL, length_map, pass_gaps_mm

    cn = poly @ n_dir
    c_lo, c_hi = float(cn.min()), float(cn.max())
    width = c_hi - c_lo
    tn = poly @ t_dir
    t_range = (float(tn.min()), float(tn.max()))
    lm = length_map(chart, n_dir, t_dir, (c_lo, c_hi), t_range)
    if max(width, lm.widest_mm) / h > MAX_PASSES:
        raise PathError(f"path.stepover_mm: {h:g} mm gives more than {MAX_PASSES:,} passes over the "
                        f"{max(width, lm.widest_mm):.4g} mm region")
    n_gaps = max(1, math.ceil(lm.total_mm / h - TOL.round_slack))
    for _ in range(PASS_ROUNDS):
        f = np.linspace(0.0, 1.0, n_gaps + 1)
        offsets = lm.at_fraction(f) if mode == "surface" else c_lo + f * width
        offsets[0], offsets[-1] = c_lo, c_hi  # on the edges exactly
        gaps = pass_gaps_mm(chart, offsets, t_dir, n_dir, t_range)
        worst = float(np.nanmax(gaps)) if np.isfinite(gaps).any() else 0.0
        if worst <= h * (1.0 + MEASURE_REL) or n_gaps >= MAX_PASSES:
            break
        n_gaps = min(MAX_PASSES, max(n_gaps + 1, math.ceil(n_gaps * worst / h - TOL.round_slack)))
    return offsets, lm.total_mm / n_gaps, gaps


def _polygon_area(poly: FloatArray) -> float:
    """Area of a (k, 2) polygon (shoelace) [mm^2]."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _check_points(chart: "Chart", poly: FloatArray, n_dir: FloatArray, n_passes: int, path: "PathSpec",
                  h: float) -> None:
    """Refuse, before the passes are laid out, a raster that would need more than ``MAX_POINTS`` points.

    Estimated from the region: the passes' chart length is their number times the region's
    mean chord across them (area / width), each divided into chart steps of the point spacing
    (:meth:`.region.ChartProbe.max_chart_step_mm`), plus the two ends of every pass.
    """
    from .model import MAX_POINTS, count_text, default_spacing_mm, spacing_reason

    cn = poly @ n_dir
    width = float(np.ptp(cn))
    area = _polygon_area(poly) - sum(_polygon_area(hole) for hole in chart.holes)
    probe = chart.probe()
    spacing = path.max_spacing_mm if path.max_spacing_mm is not None else default_spacing_mm(path)
    step = probe.max_chart_step_mm(path.chord_tol_mm, spacing)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        chart_len = n_passes * max(area, 0.0) / width if width > 0 else 0.0
        n_points = chart_len / step + 2.0 * n_passes
    if not n_points <= MAX_POINTS:
        raise PathError(f"path: {n_passes:,} zigzag passes (path.stepover_mm {h:g} mm) at a point spacing of "
                        f"{spacing_reason(path, probe, spacing)} need about {count_text(n_points)} points (about "
                        f"{chart_len * probe.stretch:.4g} mm on the surface), more than the {MAX_POINTS:,} a path "
                        "may have; raise path.stepover_mm, path.max_spacing_mm or path.chord_tol_mm, "
                        "or plan a smaller region")


def generate(surface: "Surface", path: "PathSpec", tool: "ToolSpec") -> "Toolpath":
    """Zigzag passes over the region at ``path.angle_deg``, ``stepover`` apart, boustrophedon turns."""
    from .model import polyline_toolpath
    from .region import make_chart
    from .spacing import check_mode, spread

    h = stepover_mm(path, tool)
    mode = check_mode(path)
    chart = make_chart(surface, path)
    th = math.radians(path.angle_deg)
    t_dir = np.array([math.cos(th), math.sin(th)])
    n_dir = np.array([-math.sin(th), math.cos(th)])
    poly = _region_polygon(chart)
    offsets, spacing, measured = _pass_offsets(chart, poly, t_dir, n_dir, h, mode)
    _check_points(chart, poly, n_dir, len(offsets), path, h)
    verts: list[FloatArray] = []
    n_pass = 0
    cn = poly @ n_dir
    eps = TOL.size_rel * max(float(np.ptp(cn)), 1.0)
    for c in offsets:
        # a line along an edge or through a vertex alone clips to nothing: clip a hair inside
        c_clip = min(max(float(c), float(cn.min()) + eps), float(cn.max()) - eps)
        intervals = _clip_line(poly, t_dir, n_dir, c_clip, chart.holes)
        if chart.polygon is not None and chart.margin_mm > 0:
            intervals = [(t0 + chart.margin_mm, t1 - chart.margin_mm) for t0, t1 in intervals
                         if t1 - t0 > 2 * chart.margin_mm]
        if not intervals:
            continue
        forward = n_pass % 2 == 0
        for t0, t1 in (intervals if forward else intervals[::-1]):
            a, b = (t0, t1) if forward else (t1, t0)
            verts.append(c * n_dir + a * t_dir)
            verts.append(c * n_dir + b * t_dir)
        n_pass += 1
    if n_pass == 0:
        raise PathError("path.region: no zigzag pass fits inside the region")
    chart_pts = np.array(verts)
    if chart.holes or chart.trimmed:  # links between pieces go round a hole or notch of the trim, not across
        from .region import boundary_walk, segments_inside

        links = np.arange(1, len(chart_pts) - 1, 2)  # verts come in (start, end) pairs: odd -> even are links
        cross = links[~segments_inside(chart, chart_pts[links], chart_pts[links + 1], 64)]
        if cross.size:
            parts, last = [], 0
            for k in cross:
                parts += [chart_pts[last:k], boundary_walk(chart, chart_pts[k], chart_pts[k + 1])[:-1]]
                last = k + 1
            chart_pts = np.concatenate(parts + [chart_pts[last:]])
    gaps, gap_spread = spread(measured)
    return polyline_toolpath(chart, chart_pts, path, pattern="zigzag",
                             meta={"stepover_mm": h, "pass_spacing_mm": spacing, "passes": n_pass,
                                   "angle_deg": float(path.angle_deg), "spacing": mode,
                                   "spacing_mm": gaps, "spacing_spread": gap_spread})
