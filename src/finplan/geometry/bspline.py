"""A bivariate tensor-product B-spline with the bits of scipy's ``NdBSpline``, without importing scipy.interpolate.

:class:`TensorBSpline` is called as ``NdBSpline`` is (``spline(xi, nu=(du, dv))``, ``xi`` of shape (n, 2))
and returns the same floats bit for bit: numpy repeats scipy's arithmetic in scipy's order for a block
of points at a time (``_find_interval``; ``_deBoor_D`` with its standard and derivative recursions,
including its quirk of zeroing ``h[m]`` at a repeated knot; the products of the basis values summed
over the (k+1)^2 coefficients in C order), all elementwise IEEE double operations.  Importing
``scipy.interpolate`` costs 0.3 s of CPU (0.6 s and more on a loaded machine) of a command's start-up,
most of ``finplan path generate``'s imports on a NURBS surface.

``NurbsSurface.derivatives`` asks for the value, then ``nu=(1, 0)``, then ``nu=(0, 1)`` at the same
parameters: the first call computes all three, sharing the basis values, and the next two return them
(only for the very same, unchanged ``xi`` array).

Where ``finplan._fastgeom`` is built, its ``bspline3`` runs the same operations in the same order per point
in C (no FMA contraction): the same bits, without numpy's per-call cost on the small batches a plan's
Newton projections and length maps evaluate (a campaign plans many such paths); the numpy code stays the
reference and the fallback (tests/test_perf_cmd6.py compares the two bit for bit).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:  # the optional compiled evaluation (setup.py builds it where a C compiler is found): the same bits
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None

__all__ = ["TensorBSpline"]


#: points per block of the numpy evaluation (its temporaries, about 40 (n,) and (n, C) arrays, stay in the cache)
BLOCK = 8192


def _standard_step(t: np.ndarray, x: np.ndarray, ell: np.ndarray, j: int, hh: list) -> list:
    """One standard de Boor iteration ``j`` (of scipy's ``_deBoor_D``) from the j previous values ``hh``."""
    h = [np.zeros_like(x)] + [np.zeros_like(x)] * j
    for n in range(1, j + 1):
        xb, xa = t.take(ell + n), t.take(ell + n - j)
        eq = xb == xa
        with np.errstate(divide="ignore", invalid="ignore"):
            w = hh[n - 1] / (xb - xa)
        h[n - 1] = np.where(eq, h[n - 1], h[n - 1] + w * (xb - x))
        h[n] = np.where(eq, 0.0, w * (x - xa))
    return h


def _basis_pair(t: np.ndarray, x: np.ndarray, k: int, ell: np.ndarray) -> tuple[list, list]:
    """:func:`_de_boor_pair` for every point at once: the k + 1 basis values and first derivatives, (n,) each.

    The same operations in the same order per point (numpy's elementwise arithmetic is IEEE double, as
    scipy's C loop is); ``np.where`` takes the branch scipy takes where two knots coincide.
    """
    h = [np.ones_like(x)]
    for j in range(1, k):
        h = _standard_step(t, x, ell, j, h)
    if k == 0:
        return h, [np.zeros_like(x)]
    val = _standard_step(t, x, ell, k, h)
    der = [np.zeros_like(x)] + list(h[1:k]) + [np.zeros_like(x)]
    for n in range(1, k + 1):
        xb, xa = t.take(ell + n), t.take(ell + n - k)
        eq = xb == xa
        with np.errstate(divide="ignore", invalid="ignore"):
            w1 = k * h[n - 1] / (xb - xa)
        der[n - 1] = np.where(eq, der[n - 1], der[n - 1] - w1)
        der[n] = np.where(eq, der[n], w1)
        der[1] = np.where(eq, 0.0, der[1])  # sic: scipy's derivative recursion zeroes h[m], m = 1
    return val, der


def _interval(t: np.ndarray, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's ``_find_interval`` for every point: (ell, inside); ``ell`` is k where ``x`` is outside or NaN."""
    n = len(t) - k - 1
    inside = (x >= t[k]) & (x <= t[n])
    ell = np.clip(np.searchsorted(t, x, side="right") - 1, k, n - 1)
    return np.where(inside, ell, k), inside


def _evaluate3_numpy(xi, tu, tv, ku, kv, nv, ct, out, out_u, out_v):
    """The value and both partials of the points ``xi`` (n, 2) into out, out_u, out_v (n, C).

    ``ct`` is the (C, nu nv) transposed coefficient table: the sums run over contiguous (n,) rows,
    one per trailing value, term by term in scipy's order (``0 + c f_00``, then ``+ c f_01``, ...).
    """
    x, y = xi[:, 0], xi[:, 1]
    iu, in_u = _interval(tu, ku, x)
    iv, in_v = _interval(tv, kv, y)
    xs, ys = np.where(in_u, x, tu[ku]), np.where(in_v, y, tv[kv])
    bu, bu1 = _basis_pair(tu, xs, ku, iu)
    bv, bv1 = _basis_pair(tv, ys, kv, iv)
    n = len(x)
    acc = np.zeros((3, ct.shape[0], n))
    tmp = np.empty((ct.shape[0], n))
    for a in range(ku + 1):
        base = (iu - ku + a) * nv + iv - kv
        for b in range(kv + 1):
            g = ct.take(base + b, axis=1)
            for s, f in enumerate((bu[a] * bv[b], bu1[a] * bv[b], bu[a] * bv1[b])):
                np.multiply(g, f, out=tmp)
                np.add(acc[s], tmp, out=acc[s])
    out[:] = acc[0].T
    out_u[:] = acc[1].T
    out_v[:] = acc[2].T
    bad = ~(in_u & in_v)
    if bad.any():
        out[bad] = out_u[bad] = out_v[bad] = np.nan


#: points from which the compiled evaluation is shared with a helper thread (where one may be used)
THREAD_MIN_POINTS = 20_000


class TensorBSpline:
    """``NdBSpline((tu, tv), c, (ku, kv), extrapolate=False)`` for 2 parameters, the same values bit for bit.

    Parameters
    ----------
    knots : (tu, tv) float arrays - knot vectors.
    c : (nu, nv, C) float - coefficients (C trailing values per coefficient, e.g. homogeneous x, y, z, w).
    degrees : (ku, kv) - the degrees.
    """

    def __init__(self, knots: tuple[Any, Any], c: Any, degrees: tuple[int, int]) -> None:
        self.tu = np.ascontiguousarray(knots[0], dtype=np.float64)
        self.tv = np.ascontiguousarray(knots[1], dtype=np.float64)
        c = np.asarray(c, dtype=np.float64)
        if c.ndim != 3:
            raise ValueError(f"TensorBSpline needs (nu, nv, C) coefficients, got shape {c.shape}")
        self.shape = c.shape
        self.c = np.ascontiguousarray(c.reshape(c.shape[0] * c.shape[1], c.shape[2]))
        self._ct = np.ascontiguousarray(self.c.T)  # (C, nu nv): the sums run along contiguous rows
        self.ku, self.kv = int(degrees[0]), int(degrees[1])
        self._memo: tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]] | None = None

    def evaluate3(self, xi: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(S, S_u, S_v)``, each (n, C): the value and the first partials at the parameters ``xi`` (n, 2).

        NaN where a parameter is NaN or outside the knot domain (scipy's ``extrapolate=False``).
        """
        xi = np.ascontiguousarray(xi, dtype=np.float64)
        if xi.ndim != 2 or xi.shape[1] != 2:
            raise ValueError(f"parameters must have shape (n, 2), got {xi.shape}")
        n, nc = len(xi), self.shape[2]
        out, out_u, out_v = np.empty((n, nc)), np.empty((n, nc)), np.empty((n, nc))
        if _fg is not None and max(self.ku, self.kv) <= 30 and nc <= 16:  # the compiled loop: the same bits
            from ..threads import on_threads, row_pieces

            def rows(part: tuple[int, int]) -> None:  # each row its own: pieces on two threads, the same bits
                a, b = part
                _fg.bspline3(xi[a:b], self.tu, self.tv, self.ku, self.kv, self.shape[1], self._ct, out[a:b],
                             out_u[a:b], out_v[a:b])

            on_threads(rows, row_pieces(n, THREAD_MIN_POINTS))
            return out, out_u, out_v
        for a in range(0, n, BLOCK):
            b = min(a + BLOCK, n)
            _evaluate3_numpy(xi[a:b], self.tu, self.tv, self.ku, self.kv, self.shape[1], self._ct,
                             out[a:b], out_u[a:b], out_v[a:b])
        return out, out_u, out_v

    def __call__(self, xi: Any, nu: Any = None) -> np.ndarray:
        """The spline (``nu`` None or (0, 0)) or a first partial (``nu`` (1, 0) or (0, 1)) at ``xi`` (n, 2)."""
        which = (0, 0) if nu is None else tuple(int(v) for v in nu)
        if which not in ((0, 0), (1, 0), (0, 1)):
            raise ValueError(f"nu must be (0, 0), (1, 0) or (0, 1), got {nu}")
        k = {(0, 0): 0, (1, 0): 1, (0, 1): 2}[which]
        memo = self._memo
        if memo is not None and memo[0] is xi and np.array_equal(memo[1], xi):
            if k == 2:
                self._memo = None  # the last of the three
            return memo[2][k]
        res = self.evaluate3(xi)
        self._memo = (xi, np.array(xi, copy=True), res) if isinstance(xi, np.ndarray) and k == 0 else None
        return res[k]
