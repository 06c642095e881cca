"""Material removal under Preston's law with a tool footprint.

Preston: removal rate = Kp * pressure * relative speed.  For a rotating tool
the relative speed comes from the tool's rotation, so the depth removed at a
point is the footprint convolved with the *dwell time* of the tool centre
(NOTES.md).  The map is computed in the plane perpendicular to the path's
mean normal on a regular grid: dwell deposited along the path (bilinear), then
convolved with

* ``gaussian``: exp(-r^2 / (2 sigma^2)) (unit peak);
* ``flat``: a rotating flat pad of radius R, rate proportional to r inside the
  disc (Lin et al. 2014, eq. 5: a single pass removes
  z(y) = C [R sqrt(R^2 - y^2) + y^2 (ln(R + sqrt(R^2 - y^2)) - ln|y|)]).

A raster of spacing h under the Gaussian ripples by
PV/mean = 4 exp(-2 pi^2 sigma^2 / h^2) (checked in the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import ToolSpec
    from ..trajectory.model import Trajectory

#: most grid cells of a removal map (the spacing grows beyond it)
MAX_CELLS = 4_000_000


def footprint_sigma_mm(tool: "ToolSpec") -> float:
    """The Gaussian footprint's sigma of a tool [mm]: ``tool.footprint_sigma_mm``, by default diameter / 4.

    The one place the default is derived (the path statistics and the virtual cell both use it).
    """
    return float(tool.footprint_sigma_mm or tool.diameter_mm / 4.0)


def footprint_size_mm(tool: "ToolSpec", kind: str | None = None) -> float:
    """The size parameter of a tool's footprint [mm]: the Gaussian sigma, or the flat pad's radius d / 2.

    ``kind`` : "gaussian" or "flat" (default: the tool's own ``footprint``).
    """
    kind = kind or tool.footprint
    if kind == "gaussian":
        return footprint_sigma_mm(tool)
    if kind == "flat":
        return float(tool.diameter_mm) / 2.0
    raise ValueError(f"footprint must be gaussian or flat, got {kind!r}")


@dataclass(frozen=True)
class DwellMap:
    """Footprint-weighted dwell on a grid in the path's plane: the relative removal depth
    of a constant pressure and relative speed (Preston), which ``path stats`` measures.

    (The virtual cell's absolute removal in um, from its force loop, is
    :class:`finplan.sim.removal.RemovalMap`.)

    depth : (nx, ny) float - removal (dwell convolved with the footprint) [s, relative].
    origin_mm : (2,) float - plane coordinates of cell (0, 0) [mm].
    spacing_mm : grid spacing [mm].
    interior : (nx, ny) bool - cells at least 4 sigma (or R) inside the path's extent.
    axes : (3, 3) float - plane axes e1, e2 and the mean normal e3 (rows).
    """

    depth: FloatArray
    origin_mm: FloatArray
    spacing_mm: float
    interior: FloatArray
    axes: FloatArray


def plane_axes(normals: FloatArray) -> FloatArray:
    """Rows e1, e2, e3: e3 the mean normal, e1 the x axis (or y) projected onto the plane."""
    e3 = np.asarray(normals, float).mean(axis=0)
    nrm = np.linalg.norm(e3)
    e3 = e3 / nrm if nrm > TOL.null_vector else np.array([0.0, 0.0, 1.0])
    ref = np.array([1.0, 0.0, 0.0]) if abs(e3[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ e3) * e3
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(e3, e1), e3])


def footprint_kernel(kind: str, size_mm: float, spacing_mm: float) -> FloatArray:
    """The footprint sampled on the grid: ``size_mm`` is sigma (gaussian) or the pad radius (flat)."""
    if kind == "gaussian":
        half = int(math.ceil(4.0 * size_mm / spacing_mm))
        x = np.arange(-half, half + 1) * spacing_mm
        g = np.exp(-x ** 2 / (2 * size_mm ** 2))
        return np.outer(g, g)
    if kind == "flat":
        half = int(math.ceil(size_mm / spacing_mm))
        x = np.arange(-half, half + 1) * spacing_mm
        r = np.hypot(x[:, None], x[None, :])
        return np.where(r <= size_mm, r, 0.0)
    raise ValueError(f"footprint must be gaussian or flat, got {kind!r}")


def dwell_map(tr: "Trajectory", footprint: str = "gaussian", size_mm: float = 1.0,
              spacing_mm: float | None = None) -> DwellMap:
    """Relative removal over the path's extent (dwell time convolved with the footprint).

    Parameters
    ----------
    tr : the trajectory (its times carry the dwell).
    footprint : "gaussian" (``size_mm`` = sigma) or "flat" (``size_mm`` = pad radius).
    spacing_mm : grid spacing (default sigma / 8, or R / 16).
    """
    axes = plane_axes(tr.normals)
    uv = tr.points_mm @ axes[:2].T
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    reach = (4.0 if footprint == "gaussian" else 1.0) * size_mm
    g = spacing_mm or (size_mm / 8.0 if footprint == "gaussian" else size_mm / 16.0)
    span = hi - lo + 2 * reach
    while (span[0] / g + 1) * (span[1] / g + 1) > MAX_CELLS:
        g *= 1.25
    origin = lo - reach
    shape = (int(math.ceil(span[0] / g)) + 1, int(math.ceil(span[1] / g)) + 1)
    # resample along the path at half a cell; each piece carries the time spent on it
    s = tr.s_mm
    n = max(2, int(math.ceil((s[-1] - s[0]) / (0.5 * g))) + 1)
    sq = np.linspace(s[0], s[-1], n)
    tq = np.interp(sq, s, tr.t_s)
    mid = 0.5 * (sq[1:] + sq[:-1])
    w = np.diff(tq)
    pu = np.interp(mid, s, uv[:, 0])
    pv = np.interp(mid, s, uv[:, 1])
    fx, fy = (pu - origin[0]) / g, (pv - origin[1]) / g
    ix, iy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = fx - ix, fy - iy
    # the four corners' shares, one corner after the other, summed into the cells in that order by one bincount
    # (it adds its weights in order, as np.add.at did corner by corner: the same sums)
    idx, wts = [], []
    for dx, dy, ww in ((0, 0, (1 - ax) * (1 - ay)), (1, 0, ax * (1 - ay)), (0, 1, (1 - ax) * ay), (1, 1, ax * ay)):
        idx.append(np.clip(ix + dx, 0, shape[0] - 1) * shape[1] + np.clip(iy + dy, 0, shape[1] - 1))
        wts.append(w * ww)
    dwell = np.bincount(np.concatenate(idx), weights=np.concatenate(wts),
                        minlength=shape[0] * shape[1]).reshape(shape)
    k = footprint_kernel(footprint, size_mm, g)
    if min(dwell.shape + k.shape) > 1:  # scipy.fft alone: fftconvolve's sums, without scipy.signal's 0.5 s import
        from ..sim.removal import convolve_same

        depth = convolve_same(dwell, k)
    else:  # pragma: no cover - a map or kernel one cell wide (fftconvolve then skips that axis)
        from scipy.signal import fftconvolve

        depth = fftconvolve(dwell, k, mode="same")
    edge = 4.0 * size_mm if footprint == "gaussian" else size_mm
    xs = origin[0] + np.arange(shape[0]) * g
    ys = origin[1] + np.arange(shape[1]) * g
    interior = ((xs[:, None] >= lo[0] + edge) & (xs[:, None] <= hi[0] - edge)
                & (ys[None, :] >= lo[1] + edge) & (ys[None, :] <= hi[1] - edge))
    return DwellMap(np.maximum(depth, 0.0), origin, g, interior, axes)
