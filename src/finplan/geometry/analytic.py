"""Analytic workpiece generators that produce exact NURBS surfaces.

Each generator returns a :class:`NurbsSurface` whose ``S_u x S_v`` points
outward (away from a cylinder's axis or a sphere's centre, up for a plane and a
saddle), with the surface's middle at the origin and its outward normal there
along +z.  Circular arcs are exact rational quadratics (NURBS Book, sec. 7.3):
an arc of half-angle ``a`` has control points (-sin a, cos a), (0, 1/cos a),
(sin a, cos a) times the radius, with weights 1, cos a, 1.
"""

from __future__ import annotations

import math

import numpy as np

from .._types import FloatArray
from ..errors import SurfaceError
from ..tolerances import TOL
from .base import MAX_COORD_MM
from .nurbs import NurbsSurface

_CLAMPED_1 = [0.0, 0.0, 1.0, 1.0]
_CLAMPED_2 = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]


def _arc(half_angle_rad: float) -> tuple[FloatArray, FloatArray]:
    """Unit-radius arc about +t from -a to +a: (3, 2) control points (s, t) and (3,) weights."""
    a = half_angle_rad
    pts = np.array([[-math.sin(a), math.cos(a)], [0.0, 1.0 / math.cos(a)], [math.sin(a), math.cos(a)]])
    return pts, np.array([1.0, math.cos(a), 1.0])


def plane(size_mm: tuple[float, float] = (100.0, 100.0), *, source: str = "plane") -> NurbsSurface:
    """A flat plate ``size_mm[0]`` x ``size_mm[1]`` in the xy plane, centred at the origin, normal +z."""
    sx, sy = _positive(size_mm, f"{source}: size_mm")
    xs, ys = np.array([-sx / 2, sx / 2]), np.array([-sy / 2, sy / 2])
    net = np.array([[[x, y, 0.0] for y in ys] for x in xs])
    return NurbsSurface(1, 1, _CLAMPED_1, _CLAMPED_1, net, None, source=source, flip_normals=False)


def cylinder(radius_mm: float, length_mm: float, width_mm: float, *, source: str = "cylinder") -> NurbsSurface:
    """A convex cylindrical plate: axis along x at z = -radius, ``length_mm`` along x, arc ``width_mm`` across y.

    The top line (y = 0) lies at z = 0; the outward normal points away from the axis.
    """
    (r,) = _positive((radius_mm,), f"{source}: radius_mm")
    (length,) = _positive((length_mm,), f"{source}: length_mm")
    (width,) = _positive((width_mm,), f"{source}: width_mm")
    a = width / (2.0 * r)
    if a >= math.radians(89.0):
        raise SurfaceError(f"{source}: width_mm: the arc {width:g} mm spans {math.degrees(2 * a):.1f} deg "
                           f"of the radius {r:g} mm; must be under 178 deg")
    q, wq = _arc(a)
    xs = np.array([-length / 2, length / 2])
    net = np.array([[[x, r * qj[0], r * qj[1] - r] for qj in q] for x in xs])
    w = np.array([[wj for wj in wq] for _ in xs])
    return NurbsSurface(1, 2, _CLAMPED_1, _CLAMPED_2, net, w, source=source, flip_normals=False)


def sphere_cap(radius_mm: float, half_angle_deg: float, *, source: str = "sphere_cap") -> NurbsSurface:
    """A convex spherical patch spanning +-``half_angle_deg`` in both directions about its apex.

    Built as a surface of revolution (NURBS Book, sec. 8.5): the meridian arc in the
    xz plane revolved about the x axis; control points ``P_ij`` at distance
    ``r_i`` from the axis take the arc's control points scaled by ``r_i`` and
    weights ``w_i w_j``.  The apex is at the origin, the centre at (0, 0, -radius).
    """
    (r,) = _positive((radius_mm,), f"{source}: radius_mm")
    if not 0.0 < half_angle_deg < 60.0:
        raise SurfaceError(f"{source}: half_angle_deg: must be in (0, 60), got {half_angle_deg:g}")
    q, wq = _arc(math.radians(half_angle_deg))
    net = np.empty((3, 3, 3))
    w = np.empty((3, 3))
    for i in range(3):
        x, dist = r * q[i, 0], r * q[i, 1]  # meridian control point and its distance from the x axis
        for j in range(3):
            net[i, j] = (x, dist * q[j, 0], dist * q[j, 1] - r)
            w[i, j] = wq[i] * wq[j]
    return NurbsSurface(2, 2, _CLAMPED_2, _CLAMPED_2, net, w, source=source, flip_normals=False)


def saddle(size_mm: tuple[float, float] = (120.0, 120.0), height_mm: float = 10.0, *,
           source: str = "saddle") -> NurbsSurface:
    """The hyperbolic paraboloid z = h ((2x/sx)^2 - (2y/sy)^2) over a centred sx x sy box, as a biquadratic Bezier patch."""
    sx, sy = _positive(size_mm, f"{source}: size_mm")
    if not math.isfinite(height_mm):
        raise SurfaceError(f"{source}: height_mm: must be finite, got {height_mm}")
    if abs(height_mm) > MAX_COORD_MM / 2:  # the net's corners lie at +-2 h
        raise SurfaceError(f"{source}: height_mm: {height_mm:g} mm puts the surface beyond +-{MAX_COORD_MM:,.0f} mm "
                           "(the largest a surface may have)")
    xs, ys = sx * np.array([-0.5, 0.0, 0.5]), sy * np.array([-0.5, 0.0, 0.5])
    b = np.array([1.0, -1.0, 1.0])  # Bernstein coefficients of (2t - 1)^2
    net = np.array([[[xs[i], ys[j], height_mm * (b[i] - b[j])] for j in range(3)] for i in range(3)])
    return NurbsSurface(2, 2, _CLAMPED_2, _CLAMPED_2, net, None, source=source, flip_normals=False)


def _positive(values, name: str) -> tuple[float, ...]:
    """Lengths [mm] checked: finite, at least ``TOL.length_mm`` and at most :data:`MAX_COORD_MM`."""
    out = tuple(float(v) for v in values)
    for v in out:
        if not (math.isfinite(v) and v > 0):
            raise SurfaceError(f"{name}: must be > 0, got {v:g}")
        if v < TOL.length_mm:
            raise SurfaceError(f"{name}: {v:g} mm is below the length tolerance {TOL.length_mm:g} mm "
                               "(a surface of no size)")
        if v > MAX_COORD_MM:
            raise SurfaceError(f"{name}: {v:g} mm is beyond the {MAX_COORD_MM:,.0f} mm a surface may span")
    return out


GENERATORS = {"plane": plane, "cylinder": cylinder, "sphere_cap": sphere_cap, "saddle": saddle}
