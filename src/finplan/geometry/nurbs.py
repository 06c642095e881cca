"""B-spline and NURBS surfaces, evaluated vectorised as scipy's ``NdBSpline`` (:mod:`.bspline`).

The surface (seed 000: ``Q(u, v) = sum_i sum_j B_ij N_i,k(u) M_j,l(v)``; with
weights it is the rational form) is evaluated on homogeneous control points
``(w x, w y, w z, w)`` and divided through, so a NURBS costs one tensor
B-spline evaluation plus a division.  geomdl remains the reader of its JSON
exchange format and the reference in the tests (agreement to 1e-9 mm).

Parameters seen by callers are normalised to [0, 1] over the knot domain
``[t_p, t_{n}]``; derivatives are with respect to these normalised parameters.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._types import FloatArray
from ..errors import SurfaceError
from ..tolerances import TOL
from .base import MAX_COORD_MM, Surface, SurfaceSample

try:  # the compiled division and normals (optional; the numpy code below is the reference, the same bits)
    from .. import _fastgeom as _fg

    if not hasattr(_fg, "unit_normals"):  # pragma: no cover - an extension built before these were added
        _fg = None
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None

#: largest ratio of a net's largest weight to its smallest [-]: a rational surface is unchanged by scaling
#: all its weights, and CAD weights lie within a few decades of each other; beyond this the homogeneous
#: sums under- and overflow
MAX_WEIGHT_RATIO = 1e12
#: largest knot value accepted [-]: any parametrisation in use lies far inside, and differences of knots
#: (spans, the parameter domain) stay finite
MAX_KNOT = 1e100
#: parameters (per direction) of the grid a new surface is checked on for a degenerate normal
CHECK_GRID = 9


def validate_net(degree_u: int, degree_v: int, knots_u: Any, knots_v: Any, ctrl: Any, weights: Any,
                 where: str) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Check a tensor-product net and return it as arrays; raise :class:`SurfaceError` naming the rule."""
    for name, deg in (("degree_u", degree_u), ("degree_v", degree_v)):
        if isinstance(deg, bool) or not isinstance(deg, (int, np.integer)) or deg < 1:
            raise SurfaceError(f"{where}: {name}: must be an integer >= 1, got {deg!r}")
    try:
        net = np.asarray(ctrl, dtype=float)
    except (ValueError, TypeError):
        raise SurfaceError(f"{where}: control net: must be a rectangular grid of [x, y, z] points "
                           "(rows of different lengths or non-numbers)") from None
    if net.ndim != 3 or net.shape[2] != 3:
        raise SurfaceError(f"{where}: control net: must be a rectangular grid of [x, y, z] points, "
                           f"got an array of shape {net.shape}")
    nu, nv = net.shape[:2]
    if not np.all(np.isfinite(net)):
        i, j, _ = np.argwhere(~np.isfinite(net))[0]
        raise SurfaceError(f"{where}: control point [{i}][{j}]: coordinates must be finite, got {net[i, j].tolist()}")
    if np.any(np.abs(net) > MAX_COORD_MM):
        i, j, _ = np.argwhere(np.abs(net) > MAX_COORD_MM)[0]
        raise SurfaceError(f"{where}: control point [{i}][{j}]: coordinates beyond +-{MAX_COORD_MM:,.0f} mm "
                           f"(the largest a surface may have), got {net[i, j].tolist()}")
    if weights is None:
        w = np.ones((nu, nv))
    else:
        try:
            w = np.asarray(weights, dtype=float)
        except (ValueError, TypeError):
            raise SurfaceError(f"{where}: weights: must be numbers in the shape of the control net") from None
        if w.size != nu * nv:
            raise SurfaceError(f"{where}: weights: need {nu} x {nv} = {nu * nv} values, got {w.size}")
        w = w.reshape(nu, nv)
        bad = ~np.isfinite(w) | (w <= 0)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise SurfaceError(f"{where}: weights[{i}][{j}]: must be > 0 and finite, got {w[i, j]}")
        decades = float(np.log10(w.max()) - np.log10(w.min()))  # in logs: the ratio itself may overflow
        if decades > np.log10(MAX_WEIGHT_RATIO):
            raise SurfaceError(f"{where}: weights: the largest ({w.max():g}) is 1e{decades:.0f} times the smallest "
                               f"({w.min():g}), more than the 1e{np.log10(MAX_WEIGHT_RATIO):.0f} a net may span")
    kv = []
    for name, knots, n, p in (("knots_u", knots_u, nu, degree_u), ("knots_v", knots_v, nv, degree_v)):
        try:
            k = np.asarray(knots, dtype=float).ravel()
        except (ValueError, TypeError):
            raise SurfaceError(f"{where}: {name}: must be a list of numbers") from None
        if n < p + 1:
            raise SurfaceError(f"{where}: control net: degree {p} needs at least {p + 1} control points "
                               f"in {name[-1]}, got {n}")
        if k.size != n + p + 1:
            raise SurfaceError(f"{where}: {name}: needs {n} + {p} + 1 = {n + p + 1} knots for {n} control "
                               f"points of degree {p}, got {k.size}")
        if not np.all(np.isfinite(k)):
            raise SurfaceError(f"{where}: {name}: knots must be finite")
        if np.any(np.abs(k) > MAX_KNOT):
            raise SurfaceError(f"{where}: {name}: knots must lie within +-{MAX_KNOT:.0e}, got {k[np.abs(k) > MAX_KNOT][0]:g}")
        d = np.diff(k)
        if np.any(d < 0):
            i = int(np.argmax(d < 0))
            raise SurfaceError(f"{where}: {name}: must be non-decreasing, got {k[i]:g} before {k[i + 1]:g} "
                               f"at position {i + 1}")
        if not k[n] > k[p]:
            raise SurfaceError(f"{where}: {name}: empty parameter domain [{k[p]:g}, {k[n]:g}]")
        span = np.diff(k[p:n + 1])
        short = (span > 0) & (span < TOL.param * (k[n] - k[p]))
        if short.any():  # the derivatives across such a span are out of range
            i = p + int(np.argmax(short))
            raise SurfaceError(f"{where}: {name}: the knot span [{k[i]:g}, {k[i + 1]:g}] is shorter than {TOL.param:g} "
                               "of the parameter domain: knots this close are one knot (repeat it instead)")
        inner = k[p + 1:n]
        if inner.size:
            _, counts = np.unique(inner, return_counts=True)
            if counts.max() > p + 1:
                raise SurfaceError(f"{where}: {name}: an interior knot repeats {counts.max()} times, "
                                   f"more than degree + 1 = {p + 1}")
        kv.append(k)
    return kv[0], kv[1], net, w


def _parallel(su: FloatArray, sv: FloatArray, norm: FloatArray) -> Any:
    """(...) bool: where ``S_u`` and ``S_v`` (..., 3) give no normal: ``|S_u x S_v|`` (``norm``) zero, or
    at most ``TOL.angle_rad`` (the sine of their angle) times ``|S_u| |S_v|`` (parallel)."""
    # squared lengths by columns: a reduction over the short last axis is several times slower
    su2 = su[..., 0] * su[..., 0] + su[..., 1] * su[..., 1] + su[..., 2] * su[..., 2]
    sv2 = sv[..., 0] * sv[..., 0] + sv[..., 1] * sv[..., 1] + sv[..., 2] * sv[..., 2]
    return ~(norm > TOL.angle_rad * np.sqrt(su2 * sv2)) | ~(norm > 0)


class NurbsSurface(Surface):
    """A tensor-product B-spline or NURBS surface.

    Parameters
    ----------
    degree_u, degree_v : polynomial degrees.
    knots_u : (nu + degree_u + 1,) float - knot vector in u.
    knots_v : (nv + degree_v + 1,) float - knot vector in v.
    control_points_mm : (nu, nv, 3) float - control net [mm] (Cartesian, not weighted).
    weights : (nu, nv) float or None - positive weights (None: a non-rational B-spline).
    flip_normals : None to orient normals towards +z at the middle of the surface,
        or True/False to flip (or keep) the ``S_u x S_v`` direction explicitly.
    """

    def __init__(self, degree_u: int, degree_v: int, knots_u: Any, knots_v: Any, control_points_mm: Any,
                 weights: Any = None, *, source: str = "", flip_normals: bool | None = None) -> None:
        from .bspline import TensorBSpline  # scipy's NdBSpline bit for bit, without importing scipy.interpolate

        self.source = source
        ku, kv, net, w = validate_net(degree_u, degree_v, knots_u, knots_v, control_points_mm, weights,
                                      source or "surface")
        self.degree_u, self.degree_v = int(degree_u), int(degree_v)
        self.knots_u, self.knots_v = ku, kv
        self.control_points_mm = net
        self.weights = w
        self.rational = bool(np.ptp(w) > 0)
        self.kind = "nurbs" if self.rational else "bspline"
        nu, nv = net.shape[:2]
        self._dom_u = (ku[self.degree_u], ku[nu])
        self._dom_v = (kv[self.degree_v], kv[nv])
        if np.ptp(net, axis=(0, 1)).max() < TOL.length_mm:
            raise SurfaceError(f"{source or 'surface'}: surface is degenerate (zero area: all control points "
                               f"lie within {TOL.length_mm:g} mm of one point) at u=0, v=0")
        # the surface is unchanged by scaling every weight; a power of two keeps each value's bits
        ws = w if 2.0 ** -64 <= w.max() <= 2.0 ** 64 else np.ldexp(w, -int(np.frexp(w.max())[1]))
        homog = np.concatenate([net * ws[..., None], ws[..., None]], axis=2)
        self._spline = TensorBSpline((ku, kv), homog, (self.degree_u, self.degree_v))
        self._sign = 1.0
        if flip_normals is None:
            mid = self._raw_normal(np.array([0.5]), np.array([0.5]))[0]
            self._sign = -1.0 if mid[2] < 0 else 1.0
        elif flip_normals:
            self._sign = -1.0
        self._bounds: FloatArray | None = None
        self._area: float | None = None
        g = np.linspace(0.0, 1.0, CHECK_GRID)
        self.evaluate(*np.meshgrid(g, g, indexing="ij"))  # a degenerate net (collinear points) is refused here

    # -- evaluation ------------------------------------------------------------------

    def _params(self, u: Any, v: Any) -> tuple[FloatArray, tuple[int, ...]]:
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        u, v = np.broadcast_arrays(u, v)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
            raise SurfaceError(f"{self.source or 'surface'}: parameters must be finite")
        lo, hi = -TOL.param, 1.0 + TOL.param
        if u.size and (u.min() < lo or u.max() > hi or v.min() < lo or v.max() > hi):
            raise SurfaceError(f"{self.source or 'surface'}: parameters (u, v) must lie in [0, 1], got u in "
                               f"[{u.min():g}, {u.max():g}], v in [{v.min():g}, {v.max():g}]")
        # t0 + 1 * (t1 - t0) may round one ulp past t1 (for about one knot domain in six not starting at 0),
        # which is outside the spline's domain (NaN): the end is clamped to t1
        uu = np.minimum(self._dom_u[0] + np.clip(u, 0.0, 1.0) * (self._dom_u[1] - self._dom_u[0]), self._dom_u[1])
        vv = np.minimum(self._dom_v[0] + np.clip(v, 0.0, 1.0) * (self._dom_v[1] - self._dom_v[0]), self._dom_v[1])
        return np.stack([uu.ravel(), vv.ravel()], axis=1), u.shape

    def derivatives(self, u: Any, v: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Points and first partial derivatives w.r.t. the normalised parameters.

        Returns
        -------
        points_mm, du_mm, dv_mm : (..., 3) float - S, dS/du, dS/dv [mm].
        """
        xi, shape = self._params(u, v)
        s, su, sv = self._derivatives_flat(xi)
        return s.reshape(shape + (3,)), su.reshape(shape + (3,)), sv.reshape(shape + (3,))

    def _derivatives_flat(self, xi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(S, S_u, S_v), each (n, 3), at the knot-domain parameters ``xi`` (n, 2): the homogeneous spline
        divided through (``_fastgeom.nurbs_rational`` where built: the numpy arithmetic below, the same bits)."""
        h = self._spline(xi)
        hu = self._spline(xi, nu=(1, 0))
        hv = self._spline(xi, nu=(0, 1))
        du = self._dom_u[1] - self._dom_u[0]
        dv = self._dom_v[1] - self._dom_v[0]
        if _fg is not None and all(a.dtype == np.float64 and a.flags.c_contiguous and a.shape == (len(xi), 4)
                                   for a in (h, hu, hv)):
            s, su, sv = np.empty((len(xi), 3)), np.empty((len(xi), 3)), np.empty((len(xi), 3))
            if not _fg.nurbs_rational(h, hu, hv, float(du), float(dv), s, su, sv):
                return s, su, sv
        w = h[:, 3:4]
        with np.errstate(all="ignore"):  # a value out of range is caught below, not warned about
            s = h[:, :3] / w
            # quotient rule on the homogeneous form: S_u = (A_u - w_u S) / w
            su = (hu[:, :3] - hu[:, 3:4] * s) / w * du
            sv = (hv[:, :3] - hv[:, 3:4] * s) / w * dv
        if not (np.isfinite(s).all() and np.isfinite(su).all() and np.isfinite(sv).all()):
            ok = np.isfinite(s).all(axis=1) & np.isfinite(su).all(axis=1) & np.isfinite(sv).all(axis=1)
            k = int(np.argmin(ok))
            uk, vk = self._unit_params(xi[k])
            raise SurfaceError(f"{self.source or 'surface'}: the surface or its derivatives overflow at "
                               f"u={uk:.6g}, v={vk:.6g} (knots or weights out of range)")
        return s, su, sv

    def _unit_params(self, xi: FloatArray) -> tuple[float, float]:
        """Knot-domain parameters (2,) back to the normalised (u, v) in [0, 1]."""
        return (float((xi[0] - self._dom_u[0]) / (self._dom_u[1] - self._dom_u[0])),
                float((xi[1] - self._dom_v[0]) / (self._dom_v[1] - self._dom_v[0])))

    def _raw_normal(self, u: FloatArray, v: FloatArray) -> FloatArray:
        _, su, sv = self.derivatives(u, v)
        return np.cross(su, sv)

    def evaluate(self, u: Any, v: Any) -> SurfaceSample:
        """Points and outward unit normals; raise :class:`SurfaceError` where the normal is undefined.

        Where ``S_u x S_v`` vanishes (a collapsed edge, a pole) the normal is taken a hair
        (``TOL.normal_nudge_param``) towards the middle of the surface; where it vanishes
        there too (``S_u`` and ``S_v`` parallel or zero: collinear or coincident control
        points) the surface is degenerate and no normal exists.
        """
        if _fg is not None:
            return self._evaluate_compiled(u, v)
        pts, su, sv = self.derivatives(u, v)
        n = np.cross(su, sv)
        norm = np.linalg.norm(n, axis=-1)
        bad = (norm < TOL.normal_rel * (1.0 + np.linalg.norm(pts, axis=-1)) ** 2) | _parallel(su, sv, norm)
        if np.any(bad):
            ub, vb = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
            n[bad], norm[bad] = self._nudged(ub[bad], vb[bad])
        n = self._sign * n / norm[..., None]
        return SurfaceSample(pts, n, np.ones(pts.shape[:-1], dtype=bool))

    def _nudged(self, u0: FloatArray, v0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``S_u x S_v`` and its length at degenerate points (a collapsed edge) taken a hair towards the middle;
        SurfaceError where the normal is undefined there too."""
        _, su_b, sv_b = self.derivatives(u0 + TOL.normal_nudge_param * np.sign(0.5 - u0),
                                         v0 + TOL.normal_nudge_param * np.sign(0.5 - v0))
        nb = np.cross(su_b, sv_b)
        norm_b = np.linalg.norm(nb, axis=-1)
        undefined = _parallel(su_b, sv_b, norm_b)
        if np.any(undefined):
            k = int(np.argmax(undefined))
            raise SurfaceError(f"{self.source or 'surface'}: surface is degenerate (zero area, normal undefined: "
                               f"dS/du and dS/dv are parallel or zero) at u={float(u0[k]):.6g}, "
                               f"v={float(v0[k]):.6g}")
        return nb, norm_b

    def _evaluate_compiled(self, u: Any, v: Any) -> SurfaceSample:
        """:meth:`evaluate` by ``_fastgeom.unit_normals`` (the same bits): the normals of the rows that are not
        degenerate in one compiled pass; the degenerate ones nudged as :meth:`evaluate` does."""
        xi, shape = self._params(u, v)
        pts, su, sv = self._derivatives_flat(xi)
        n = np.empty_like(pts)
        bad = np.empty(len(pts), dtype=np.uint8)
        if _fg.unit_normals(pts, su, sv, float(TOL.normal_rel), float(TOL.angle_rad), float(self._sign), n, bad):
            sel = bad.view(bool)
            ub, vb = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
            nb, norm_b = self._nudged(ub.reshape(-1)[sel], vb.reshape(-1)[sel])
            n[sel] = self._sign * nb / norm_b[..., None]
        return SurfaceSample(pts.reshape(shape + (3,)), n.reshape(shape + (3,)), np.ones(shape, dtype=bool))

    # -- properties ------------------------------------------------------------------

    @property
    def bounds_mm(self) -> FloatArray:
        if self._bounds is None:
            g = self.grid(201, 201).points_mm.reshape(-1, 3)
            self._bounds = np.stack([g.min(axis=0), g.max(axis=0)])
        return self._bounds

    @property
    def area_mm2(self) -> float:
        if self._area is None:
            self._area = self._integrate_area()
        return self._area

    def _integrate_area(self, n_gauss: int = 8) -> float:
        """Area by Gauss-Legendre quadrature of |S_u x S_v| per knot span."""
        xg, wg = np.polynomial.legendre.leggauss(n_gauss)

        def nodes(knots: FloatArray, dom: tuple[float, float]) -> tuple[FloatArray, FloatArray]:
            brk = np.unique(knots[(knots >= dom[0]) & (knots <= dom[1])])
            a, b = brk[:-1, None], brk[1:, None]
            x = (0.5 * (b - a) * xg + 0.5 * (a + b)).ravel()
            w = (0.5 * (b - a) * wg).ravel()
            span = dom[1] - dom[0]
            return (x - dom[0]) / span, w / span

        xu, wu = nodes(self.knots_u, self._dom_u)
        xv, wv = nodes(self.knots_v, self._dom_v)
        uu, vv = np.meshgrid(xu, xv, indexing="ij")
        dA = np.linalg.norm(self._raw_normal(uu, vv), axis=-1)
        return float(np.einsum("i,j,ij->", wu, wv, dA))

    def info(self) -> dict[str, Any]:
        nu, nv = self.control_points_mm.shape[:2]
        b = self.bounds_mm
        return {
            "kind": self.kind,
            "source": self.source,
            "bounds_mm": (b.round(6) + 0.0).tolist(),
            "area_mm2": round(self.area_mm2, 6),
            "degree_u": self.degree_u,
            "degree_v": self.degree_v,
            "control_net": [int(nu), int(nv)],
            "knot_spans": [int(np.unique(self.knots_u).size - 1), int(np.unique(self.knots_v).size - 1)],
            "rational": self.rational,
            "watertight": False,
        }

    # -- geomdl ----------------------------------------------------------------------

    def to_geomdl(self):
        """The same surface as a geomdl ``NURBS.Surface`` (the reference implementation)."""
        from geomdl import NURBS

        s = NURBS.Surface()
        s.degree_u, s.degree_v = self.degree_u, self.degree_v
        nu, nv = self.control_points_mm.shape[:2]
        s.ctrlpts_size_u, s.ctrlpts_size_v = nu, nv
        s.ctrlpts = self.control_points_mm.reshape(-1, 3).tolist()  # unweighted, u-major
        s.weights = self.weights.ravel().tolist()
        s.knotvector_u = self.knots_u.tolist()
        s.knotvector_v = self.knots_v.tolist()
        return s

    def to_geomdl_params(self, u: Any, v: Any) -> tuple[FloatArray, FloatArray]:
        """Normalised parameters mapped to geomdl's (knot-domain) parameters."""
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        return (self._dom_u[0] + u * (self._dom_u[1] - self._dom_u[0]),
                self._dom_v[0] + v * (self._dom_v[1] - self._dom_v[0]))
