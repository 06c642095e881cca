"""Cubic NURBS paths through taught tool-centre points (seed 002 eq. 1-5).

The curve interpolates every taught point (global interpolation, NURBS Book
9.2.1): ``path.knots: uniform`` takes the paper's open uniform knot vector
(eq. 3) with the taught points at its Greville abscissae; ``chord`` and
``centripetal`` take those parameters and knots by averaging (as geomdl's
``interpolate_curve``).  All weights are 1: an
interpolating NURBS through points is the non-rational B-spline of eq. 1.

Arc length: Simpson's rule as in the paper (eq. 5, composite over panels) and
Gauss-Legendre with 8 nodes per knot span, which is exact to ~1e-14 and is
what the path uses.  Points are spaced by the chord tolerance from the
curvature (e ~ k L^2 / 8) and include every taught point.

With ``path.project`` (default) the curve is projected onto the surface along
``path.region.direction`` (mesh: ray hit; parametric: Newton inversion), so
every point lies on the surface; otherwise the taught points are the contact
points themselves and the normals come from the taught orientations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import FloatArray
from ..errors import PathError
from ..tolerances import TINY, TOL

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.base import Surface
    from ..recipe import PathSpec, ToolSpec
    from .model import Toolpath

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class InterpolatedCurve:
    """A B-spline curve through taught points.

    spline : scipy ``BSpline`` over [0, 1] with (n, 3) coefficients [mm].
    params : (N,) float - parameters of the taught points (0 ... 1).
    knots : (n + p + 1,) float - the knot vector.
    """

    spline: Any
    params: FloatArray
    knots: FloatArray

    @property
    def degree(self) -> int:
        return int(self.spline.k)

    def __call__(self, u: Any, nu: int = 0) -> FloatArray:
        return self.spline(np.asarray(u, float), nu)

    def spans(self) -> FloatArray:
        """(k + 1,) distinct knots inside [0, 1]."""
        return np.unique(self.knots[(self.knots >= 0) & (self.knots <= 1)])

    def speed(self, u: Any) -> FloatArray:
        return np.linalg.norm(self.spline(np.asarray(u, float), 1), axis=-1)

    def arc_length_gauss(self, u0: float = 0.0, u1: float = 1.0, sub: int = 16) -> float:
        """Arc length by Gauss-Legendre, 8 nodes on each of ``sub`` pieces of every knot span [mm].

        The speed |c'| is smooth inside a span but can dip sharply at a tight
        turn, so each span is cut into ``sub`` pieces (1 is enough for gentle curves).
        """
        brk = self.spans()
        brk = np.unique(np.clip(np.r_[u0, brk[(brk > u0) & (brk < u1)], u1], u0, u1))
        e = (brk[:-1, None] + (brk[1:, None] - brk[:-1, None]) * np.linspace(0.0, 1.0, sub + 1)[None, :])
        a, b = e[:, :-1].reshape(-1, 1), e[:, 1:].reshape(-1, 1)
        x = 0.5 * (b - a) * _GL_X + 0.5 * (a + b)
        return float(np.sum(0.5 * (b - a) * _GL_W * self.speed(x)))

    def arc_length_simpson(self, u0: float = 0.0, u1: float = 1.0, panels: int = 1) -> float:
        """Arc length by Simpson's rule, seed 002 eq. 5 on each of ``panels`` equal panels [mm].

        eq. 5: s = h/12 (f0 + 4 f1 + 2 f2 + 4 f3 + f4) on [a, b], h = b - a, nodes a + k h / 4.
        """
        edges = np.linspace(u0, u1, panels + 1)
        a, b = edges[:-1, None], edges[1:, None]
        h = b - a
        x = a + h * np.arange(5) / 4.0
        f = self.speed(x)
        return float(np.sum(h[:, 0] / 12.0 * (f[:, 0] + 4 * f[:, 1] + 2 * f[:, 2] + 4 * f[:, 3] + f[:, 4])))

    def arc_length_table(self, per_span: int = 32) -> tuple[FloatArray, FloatArray]:
        """(u, s_mm) on a fine grid (``per_span`` intervals per knot span), s by Gauss-Legendre."""
        brk = self.spans()
        u = np.unique(np.concatenate([np.linspace(brk[i], brk[i + 1], per_span + 1) for i in range(len(brk) - 1)]
                                     + [self.params]))
        a, b = u[:-1, None], u[1:, None]
        x = 0.5 * (b - a) * _GL_X + 0.5 * (a + b)
        ds = np.sum(0.5 * (b - a) * _GL_W * self.speed(x), axis=1)
        return u, np.r_[0.0, np.cumsum(ds)]

    def curvature(self, u: Any) -> FloatArray:
        """(k,) curvature |c' x c''| / |c'|^3 [1/mm]."""
        d1 = self.spline(np.asarray(u, float), 1)
        d2 = self.spline(np.asarray(u, float), 2) if self.degree >= 2 else np.zeros_like(d1)
        sp = np.linalg.norm(d1, axis=-1)
        return np.linalg.norm(np.cross(d1, d2), axis=-1) / np.maximum(sp, TINY) ** 3


def check_points(points_mm: Any, degree: int) -> FloatArray:
    """Validate taught points: finite, enough for the degree, no consecutive duplicates."""
    if points_mm is None:
        raise PathError("path.points_mm: the nurbs pattern needs taught points, none given")
    p = np.asarray(points_mm, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise PathError(f"path.points_mm: must be a list of [x, y, z] points, got shape {p.shape}")
    if len(p) < degree + 1:
        raise PathError(f"path.points_mm: a degree-{degree} curve needs at least {degree + 1} taught points, "
                        f"got {len(p)}")
    if not np.all(np.isfinite(p)):
        i = int(np.argmax(~np.isfinite(p).all(axis=1)))
        raise PathError(f"path.points_mm[{i}]: coordinates must be finite, got {p[i].tolist()}")
    gap = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if np.any(gap <= TOL.length_mm):
        i = int(np.argmax(gap <= TOL.length_mm))
        raise PathError(f"path.points_mm: points {i} and {i + 1} are the same point {p[i].tolist()} "
                        f"(consecutive taught points must differ)")
    return p


def interpolate(points_mm: Any, degree: int = 3, knots: str = "uniform") -> InterpolatedCurve:
    """Global interpolation of taught points by a B-spline of ``degree``.

    Parameters
    ----------
    points_mm : (N, 3) float - taught points [mm].
    degree : curve degree (3: cubic, as in seed 002).
    knots : "uniform" (seed 002 eq. 3, open uniform), "chord" or "centripetal" parameters.
    """
    from scipy.interpolate import make_interp_spline

    p = check_points(points_mm, degree)
    n = len(p) - 1
    if knots == "uniform":
        # seed 002 eq. 3: open uniform knots (u_i = i - k inside, scaled to [0, 1]); the taught
        # points sit at the Greville abscissae, which satisfy Schoenberg-Whitney
        inner = np.arange(1, n - degree + 1) / (n - degree + 1)
        kv = np.r_[np.zeros(degree + 1), inner, np.ones(degree + 1)]
        t = np.array([kv[i + 1:i + degree + 1].mean() for i in range(n + 1)])
    elif knots in ("chord", "centripetal"):
        d = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if knots == "centripetal":
            d = np.sqrt(d)
        t = np.r_[0.0, np.cumsum(d)] / d.sum()
        # knots by averaging (NURBS Book eq. 9.8)
        inner = np.array([t[j:j + degree].mean() for j in range(1, n - degree + 1)])
        kv = np.r_[np.zeros(degree + 1), inner, np.ones(degree + 1)]
    else:
        raise PathError(f"path.knots: must be uniform, chord or centripetal, got {knots!r}")
    spline = make_interp_spline(t, p, k=degree, t=kv)
    return InterpolatedCurve(spline, t, kv)


def sample_params(curve: InterpolatedCurve, chord_tol_mm: float, max_spacing_mm: float) -> FloatArray:
    """Curve parameters spaced so each chord's error stays within the tolerance, with every taught point.

    Refuses (:class:`PathError`) a spacing that would need more than ``model.MAX_POINTS`` points,
    counted before any is made.
    """
    from .model import MAX_POINTS, count_text

    u_tab, s_tab = curve.arc_length_table()
    k = curve.curvature(u_tab)
    step = np.minimum(max_spacing_mm, np.sqrt(8.0 * chord_tol_mm / np.maximum(k, TINY)))
    # number of points as the integral of ds / step(s); points at its integer values, per taught interval
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # checked against the cap below
        cnt = np.r_[0.0, np.cumsum(np.diff(s_tab) * 0.5 * (1.0 / step[1:] + 1.0 / step[:-1]))]
    n_points = float(cnt[-1]) + len(curve.params)
    if not n_points <= MAX_POINTS:
        finest = float(np.min(step))
        what = (f"path.max_spacing_mm {max_spacing_mm:g} mm" if finest >= max_spacing_mm
                else f"path.chord_tol_mm {chord_tol_mm:g} mm on a curvature up to {float(np.max(k)):.3g} /mm")
        raise PathError(f"path: the nurbs curve of {float(s_tab[-1]):.4g} mm at a point spacing down to {finest:.3g} mm "
                        f"({what}) needs about {count_text(n_points)} points, more than the {MAX_POINTS:,} a path "
                        "may have; raise path.max_spacing_mm or path.chord_tol_mm")
    out = [curve.params]
    for a, b in zip(curve.params[:-1], curve.params[1:]):
        ca, cb = np.interp([a, b], u_tab, cnt)
        m = max(1, int(np.ceil(cb - ca - TOL.round_slack)))
        c = np.linspace(ca, cb, m + 1)[1:-1]
        out.append(np.interp(c, cnt, u_tab))
    return np.unique(np.concatenate(out))


def generate(surface: "Surface", path: "PathSpec", tool: "ToolSpec") -> "Toolpath":
    """The cubic NURBS path through ``path.points_mm`` (and squad orientations from ``path.quats_wxyz``)."""
    from ..trajectory.orientation import normalize_quats, quat_to_matrix, squad
    from .model import Toolpath, arc_length, default_spacing_mm
    from .region import PlaneChart

    curve = interpolate(path.points_mm, path.degree, path.knots)
    quat_keys = None
    if path.quats_wxyz is not None:
        if len(path.quats_wxyz) != len(path.points_mm):
            raise PathError(f"path.quats_wxyz: needs one orientation per taught point "
                            f"({len(path.points_mm)}), got {len(path.quats_wxyz)}")
        quat_keys = normalize_quats(path.quats_wxyz, "path.quats_wxyz")
    elif not path.project:
        raise PathError("path.quats_wxyz: a nurbs path with project: false needs taught orientations "
                        "(its normals come from them)")
    spacing = path.max_spacing_mm if path.max_spacing_mm is not None else default_spacing_mm(path)
    u = sample_params(curve, path.chord_tol_mm, spacing)
    u_tab, s_tab = curve.arc_length_table()
    s_keys_curve = np.interp(curve.params, u_tab, s_tab)

    chart = None
    if path.project:
        chart = PlaneChart(surface, path.region.direction, box=((-1.0, -1.0), (1.0, 1.0)), normal=path.normal)

    def on_surface(u_q: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        c = curve(u_q)
        if chart is None:
            return c, None
        s = chart.sample(np.column_stack([c @ chart.e1, c @ chart.e2]))
        return s.points_mm, s.normals

    def normals_from_quats(s_q: FloatArray) -> FloatArray:
        q = squad(quat_keys, s_keys_curve, s_q)
        return -quat_to_matrix(q)[:, :, 2]

    pts, nrm = on_surface(u)
    s_curve = np.interp(u, u_tab, s_tab)
    if nrm is None:
        nrm = normals_from_quats(s_curve)
    s = arc_length(pts) if chart is not None else s_curve
    # taught orientations keyed by arc length along the path
    key_idx = np.searchsorted(u, curve.params)
    keys = (s[key_idx], quat_keys) if quat_keys is not None else None

    def locate(s_query: FloatArray) -> tuple[FloatArray, FloatArray]:
        sq = np.asarray(s_query, float)
        if chart is None:  # arc length of the curve itself: invert its fine table
            uq = np.interp(sq, s_tab, u_tab)
            return curve(uq), normals_from_quats(sq)
        return on_surface(np.interp(sq, s, u))

    kmax = float(np.max(curve.curvature(u_tab)))
    meta = {"taught_points": int(len(curve.params)), "degree": curve.degree, "knots": path.knots,
            "knot_vector": curve.knots.tolist(), "projected": bool(path.project),
            "arc_length_gauss_mm": curve.arc_length_gauss(),
            "arc_length_simpson_mm": curve.arc_length_simpson(panels=len(curve.spans()) - 1),
            "min_radius_mm": (1.0 / kmax) if kmax > 0 else None,
            "chord_tol_mm": path.chord_tol_mm, "max_spacing_mm": spacing,
            "taught_index": key_idx.tolist()}
    breaks = np.array([0, len(pts) - 1], dtype=np.int64)
    return Toolpath(pts, nrm, s, breaks, np.zeros(0), "nurbs", locate, keys, meta)
