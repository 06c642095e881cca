"""scipy's ``PchipInterpolator`` for 1-D data, the same floats bit for bit, without importing scipy.interpolate.

The toolpath spacing (:mod:`finplan.toolpaths.spacing`) interpolates a small length table by
monotone cubic pieces; importing ``scipy.interpolate`` for it costs 0.3 s of CPU of every
``path generate`` (more on a loaded machine).  :class:`PchipInterpolator` repeats scipy's
arithmetic in scipy's order: the derivatives of ``PchipInterpolator._find_derivatives`` (the
weighted harmonic mean, Moler's one-sided end estimates), the coefficients of
``CubicHermiteSpline``, and ``PPoly``'s evaluation (``_ppoly.evaluate_poly1``: the power sum
``c3 + c2 s + c1 s^2 + c0 s^3`` from the left, ``s`` measured from the piece's start), with
extrapolation by the end pieces.  tests/test_perf_path.py checks it against scipy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["PchipInterpolator"]


def _edge_case(h0: np.ndarray, h1: np.ndarray, m0: np.ndarray, m1: np.ndarray) -> np.ndarray:
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    mask = np.sign(d) != np.sign(m0)
    mask2 = (np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3. * np.abs(m0))
    mmm = (~mask) & mask2
    d[mask] = 0.
    d[mmm] = 3. * m0[mmm]
    return d


class PchipInterpolator:
    """``scipy.interpolate.PchipInterpolator(x, y)`` for 1-D ``x`` (strictly increasing) and ``y``, called on points.

    Parameters
    ----------
    x : (n,) float - strictly increasing, finite, n >= 2.
    y : (n,) float - finite values at ``x``.
    """

    def __init__(self, x: Any, y: Any) -> None:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.ndim != 1 or y.shape != x.shape:
            raise ValueError(f"x and y must be 1-D of the same length, got {x.shape} and {y.shape}")
        if x.shape[0] < 2:
            raise ValueError("`x` must contain at least 2 elements.")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("`x` and `y` must contain only finite values.")
        dx = np.diff(x)
        if np.any(dx <= 0):
            raise ValueError("`x` must be strictly increasing sequence.")
        dk = self._find_derivatives(x, y)
        slope = np.diff(y, axis=0) / dx
        t = (dk[:-1] + dk[1:] - 2 * slope) / dx
        self.x = x
        self.c = np.stack((t / dx, (slope - dk[:-1]) / dx - t, dk[:-1], y[:-1]))

    @staticmethod
    def _find_derivatives(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = x[:, None], y[:, None]
        hk = x[1:] - x[:-1]
        mk = (y[1:] - y[:-1]) / hk
        if y.shape[0] == 2:
            dk = np.zeros_like(y)
            dk[0] = mk
            dk[1] = mk
            return dk.reshape(-1)
        smk = np.sign(mk)
        condition = (smk[1:] != smk[:-1]) | (mk[1:] == 0) | (mk[:-1] == 0)
        w1 = 2 * hk[1:] + hk[:-1]
        w2 = hk[1:] + 2 * hk[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            whmean = (w1 / mk[:-1] + w2 / mk[1:]) / (w1 + w2)
        dk = np.zeros_like(y)
        dk[1:-1][condition] = 0.0
        dk[1:-1][~condition] = 1.0 / whmean[~condition]
        dk[0] = _edge_case(hk[0], hk[1], mk[0], mk[1])
        dk[-1] = _edge_case(hk[-1], hk[-2], mk[-1], mk[-2])
        return dk.reshape(-1)

    def __call__(self, q: Any) -> np.ndarray:
        """Values at ``q`` (any shape); NaN at NaN, the end pieces extended beyond ``x``."""
        q = np.asarray(q, dtype=np.float64)
        flat = q.reshape(-1)
        x, c = self.x, self.c
        i = np.clip(np.searchsorted(x, flat, side="right") - 1, 0, len(x) - 2)
        s = flat - x[i]
        res = 0.0 + c[3, i]
        z = s
        res = res + c[2, i] * z
        z = z * s
        res = res + c[1, i] * z
        z = z * s
        res = res + c[0, i] * z
        res[np.isnan(flat)] = np.nan
        return res.reshape(q.shape)
