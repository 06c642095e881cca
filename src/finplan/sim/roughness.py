"""The roughness patch: a small height map of the workpiece that the tool passes over.

Model (see ``docs/sim-model.md``):

* the initial surface is a seeded Gaussian random field with a Gaussian
  autocorrelation of length ``corr_len_um``, scaled to the given Sa;
* under the footprint the nominal pressure is p_nom = F w(r); the load is
  carried by the highest asperities: a pad of stiffness k_pad per unit area
  touches down to the contact level h_c where the bearing-area curve gives
  k_pad * mean(max(0, h - h_c)) = p_nom;
* Preston's law removes Kp * k_pad (h - h_c) * v_rel * dt from each asperity
  above h_c (never below it): the peaks are truncated first;
* the samples over the patch are replayed in short passes (``PASS_FRACTION`` of
  the footprint's scratch radius of travel each), the bearing-area curve
  refreshed before each; every pass ploughs abrasive scratches (parabolic
  grooves of a given width), ``scratch_per_mm`` per mm of width for each
  traversal of the scratching zone, each along the travel direction of a
  sample of the pass and d_ref (p / p_ref)^n deep into the contacting material
  (or below the pad level over a valley), p being that sample's nominal
  pressure at the cell;
* Sa, Sq (ISO 25178) after removing the least-squares quadric (the form); Ra
  (ISO 4287) on every row and column profile after removing its least-squares parabola,
  reported across the lay (the larger of the two directions' means).

Only the part of the trajectory whose footprint reaches the patch is replayed
on it, so the cost is set by the patch size and the passes that cross it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .._types import FloatArray
from ..tolerances import TINY, TOL


def initial_field(n: int, resolution_um: float, sa_um: float, corr_len_um: float,
                  rng: np.random.Generator) -> FloatArray:
    """A periodic Gaussian random field (n, n) [um] with Sa = ``sa_um`` and correlation length ``corr_len_um``."""
    white = rng.standard_normal((n, n))
    k = 2 * np.pi * np.fft.fftfreq(n, d=resolution_um)
    kx, ky = np.meshgrid(k, k, indexing="xy")
    # autocorrelation exp(-r^2 / l^2) <-> spectrum exp(-k^2 l^2 / 4); amplitude is its square root
    filt = np.exp(-(kx ** 2 + ky ** 2) * corr_len_um ** 2 / 8.0)
    h = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
    h -= h.mean()
    sa = np.mean(np.abs(h))
    return h * (sa_um / sa) if sa > 0 else h


def _pinv_tall(A: FloatArray) -> FloatArray:
    """The pseudo-inverse (k, m) of a tall, well-conditioned design matrix A (m, k) of full column rank:
    (A^T A)^-1 A^T, with the products by numpy's einsum loops.  numpy.linalg.pinv's SVD goes through the
    threaded BLAS, which on a loaded 2-core machine takes 12-30 ms for a 10,000 x 6 matrix (0.5 ms on one
    thread); these columns (1, x, y, x^2, xy, y^2 on a centred unit grid) keep A^T A's condition number
    small, so the fit equals lstsq's to round-off (tests/test_sim_roughness_kernel.py)."""
    gram = np.einsum("ij,ik->jk", A, A)
    return np.einsum("jk,ik->ji", np.linalg.inv(gram), A)


@functools.lru_cache(maxsize=16)
def _quadric_basis(ny: int, nx: int) -> tuple[FloatArray, FloatArray]:
    """The quadric's design matrix A (ny nx, 6) on the patch's cells and its pseudo-inverse (6, ny nx)."""
    yy, xx = np.mgrid[0:ny, 0:nx]
    x = (xx.ravel() - 0.5 * (nx - 1)) / max(nx, 1)
    y = (yy.ravel() - 0.5 * (ny - 1)) / max(ny, 1)
    A = np.stack([np.ones(ny * nx), x, y, x * x, x * y, y * y], axis=1)
    return A, _pinv_tall(A)


@functools.lru_cache(maxsize=16)
def _parabola_basis(n: int) -> tuple[FloatArray, FloatArray]:
    """A profile's parabola design matrix V (n, 3) and its pseudo-inverse (3, n)."""
    x = (np.arange(n) - (n - 1) / 2.0) / max(n, 1)
    V = np.stack([np.ones(n), x, x * x], axis=1)
    return V, _pinv_tall(V)


def _form_residual(h: FloatArray) -> FloatArray:
    """Residual after removing the least-squares second-order polynomial surface (the form).

    The least-squares fit through the basis' pseudo-inverse, computed once per patch shape (the fit of
    ``numpy.linalg.lstsq`` to round-off: A has full column rank and is well conditioned)."""
    A, pinv = _quadric_basis(*h.shape)
    coef = pinv @ h.ravel()
    return h - (A @ coef).reshape(h.shape)


def sa_sq_um(h_um: FloatArray) -> tuple[float, float]:
    """Sa and Sq [um] after removing the form (least-squares quadric; ISO 25178 S-F surface)."""
    r = _form_residual(np.asarray(h_um, float))
    return float(np.mean(np.abs(r))), float(np.sqrt(np.mean(r * r)))


def ra_profiles_um(h_um: FloatArray) -> tuple[float, float]:
    """Mean Ra [um] of the profiles along x (rows) and along y (columns), each with its LS parabola removed (ISO 4287)."""
    h = np.asarray(h_um, float)

    def ra_rows(a: FloatArray) -> float:
        V, pinv = _parabola_basis(a.shape[1])
        coef = pinv @ a.T
        return float(np.mean(np.abs(a - (V @ coef).T)))

    return ra_rows(h), ra_rows(h.T)


def ra_um(h_um: FloatArray) -> float:
    """Ra across the lay: the larger of the mean row and column profile Ra [um]."""
    rx, ry = ra_profiles_um(h_um)
    return max(rx, ry)


def _bearing_table(h_um: FloatArray, k_pad: float, m: int = 160) -> tuple[FloatArray, FloatArray]:
    """Contact levels h_c [um] (descending) and the nominal pressure they carry [N/mm^2] (ascending)."""
    hs = np.sort(h_um.ravel())[::-1]
    top, bot = hs[0], hs[-1]
    levels = np.linspace(top, bot, m)
    csum = np.concatenate([[0.0], np.cumsum(hs)])
    # number of cells above each level (hs descending)
    cnt = np.searchsorted(-hs, -levels, side="right")
    p = k_pad * (csum[cnt] - cnt * levels) / hs.size / 1000.0
    return levels, p


def level_slopes(hc_tab: FloatArray, p_tab: FloatArray) -> FloatArray:
    """Slope of the contact level against pressure on each interval of the bearing table [um mm^2/N]
    (m,), the last 0: the contact level is interpolated as hc[lo] + (p - p[lo]) slope[lo] (one multiply a
    cell instead of a division)."""
    slope = np.zeros(p_tab.shape[0])
    slope[:-1] = (hc_tab[1:] - hc_tab[:-1]) / np.maximum(p_tab[1:] - p_tab[:-1], TINY)
    return slope


def _contact_level(pn, hc_tab, p_tab, slope, mean_h, k_pad):
    """Contact level h_c [um] that carries the nominal pressure ``pn`` [N/mm^2] (bearing-area curve;
    ``slope`` from :func:`level_slopes`)."""
    m = p_tab.shape[0]
    if pn >= p_tab[m - 1]:
        return mean_h - pn * 1000.0 / k_pad
    lo = 0
    hi = m - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if p_tab[mid] < pn:
            lo = mid
        else:
            hi = mid
    return hc_tab[lo] + (pn - p_tab[lo]) * slope[lo]


#: bins of the contact-level lookup table (:func:`level_lut`) per level of the bearing table
LUT_PER_LEVEL = 64


def level_lut(p_tab: FloatArray) -> tuple[np.ndarray, float]:
    """Lookup table of the bearing table's pressures: ``lut[b]`` is the first level whose pressure reaches
    ``b * dp`` (dp = p_tab[-1] / bins); returns (lut, 1 / dp).  :func:`_contact_level_lut` starts its
    search one bin lower and steps up, so it finds the same bracket as the binary search."""
    m = p_tab.shape[0]
    bins = LUT_PER_LEVEL * m
    top = float(p_tab[m - 1])
    if not top > 0.0:
        return np.ones(1, dtype=np.int64), 0.0
    dp = top / bins
    lut = np.empty(bins + 1, dtype=np.int64)
    _lut_merge(p_tab, dp, lut)
    return lut, 1.0 / dp


def _lut_merge(p_tab, dp, lut):
    """lut[b] = numpy.searchsorted(p_tab, b * dp, side="left") clipped to [1, m - 1], by one merge of the
    ascending bins with the ascending pressures (instead of a binary search per bin)."""
    m = p_tab.shape[0]
    i = 0
    for b in range(lut.shape[0]):
        q = b * dp
        while i < m and p_tab[i] < q:
            i += 1
        lut[b] = 1 if i < 1 else (m - 1 if i > m - 1 else i)


def _contact_level_lut(pn, hc_tab, p_tab, slope, lut, inv_dp, mean_h, k_pad):
    """:func:`_contact_level` with the bracket found from the lookup table (the same bracket, the same value)."""
    m = p_tab.shape[0]
    if pn >= p_tab[m - 1]:
        return mean_h - pn * 1000.0 / k_pad
    b = int(pn * inv_dp) - 1
    if b < 0:
        b = 0
    elif b >= lut.shape[0]:
        b = lut.shape[0] - 1
    hi = lut[b]  # at or below the bracket: b is one bin below pn's
    while p_tab[hi] < pn:
        hi += 1
    lo = hi - 1
    return hc_tab[lo] + (pn - p_tab[lo]) * slope[lo]


try:
    from numba import njit as _njit0

    from ..jitload import lean_cache_loads

    lean_cache_loads()
    _contact_level = _njit0(cache=True, nogil=True, error_model="numpy", inline="always")(_contact_level)
    _contact_level_lut = _njit0(cache=True, nogil=True, error_model="numpy", inline="always")(_contact_level_lut)
    _lut_merge = _njit0(cache=True, nogil=True, error_model="numpy")(_lut_merge)
except ImportError:  # pragma: no cover
    pass


def _pass_kernel_ref(h, xs, ys, fs, vs, dts, kp, k_pad, code, sigma, radius, cx0, cy0, res_mm,
                     hc_tab, p_tab, mean_h, slope):
    """The reference pass: every cell of the patch for every sample, the contact level by binary search."""
    ny, nx = h.shape
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    g_norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    f_norm = 1.0 / (math.pi * radius * radius)
    r2max = radius * radius
    for s in range(xs.shape[0]):
        if fs[s] <= 0.0:
            continue
        # Preston's depth [um] per um over the contact level for this sample: Kp k_pad v dt
        rate = kp * k_pad / 1000.0 * vs[s] * dts[s] * 1000.0
        for i in range(ny):
            dy = cy0 + i * res_mm - ys[s]
            for j in range(nx):
                dx = cx0 + j * res_mm - xs[s]
                r2 = dx * dx + dy * dy
                if r2 > r2max:
                    continue
                if code == 0:
                    pn = fs[s] * g_norm * math.exp(-r2 * inv2s2)
                else:
                    pn = fs[s] * f_norm
                hc = _contact_level(pn, hc_tab, p_tab, slope, mean_h, k_pad)
                over = h[i, j] - hc
                if over > 0.0:
                    # Preston on the asperity: local pressure k_pad * over [N/mm^2]; depth in um
                    dh = rate * over
                    h[i, j] -= dh if dh < over else over
    return h


def _pass_kernel(h, xs, ys, fs, vs, dts, kp, k_pad, code, sigma, radius, cx0, cy0, res_mm,
                 hc_tab, p_tab, mean_h, lut, inv_dp, gx, gy, slope, floor_rel, row_lo, row_hi, fast_rows):
    """Replay samples on rows row_lo..row_hi-1 of the patch: truncate asperities above the local contact
    level (Preston).  The cells do not interact within a pass, so bands of rows may be replayed apart (by
    threads, each with its own ``gx``, ``gy``): the same heights.

    The same arithmetic as :func:`_pass_kernel_ref` over the cells of each sample's footprint box only,
    the Gaussian split into its row and column factors (``gx`` (nx,), ``gy`` (ny,) scratch) and the
    contact level's bracket from the lookup table (:func:`level_lut`).  The contact level falls as the
    pressure rises, so no cell of a row has a level below the one at the row's peak pressure (its row
    factor times the largest column factor): a cell at or below that floor (lowered by ``floor_rel`` of
    1 + its magnitude, far more than the rounding) is not over its level and is skipped before its level
    is computed; the others take the same arithmetic as before (the same heights).  With ``fast_rows``, a
    row whose two ends lie inside the footprint has every cell inside, with a pressure between the row's
    lowest (row factor times the smallest column factor) and its peak; it is replayed without the lookup
    table's per-cell search and branch-free when every cell is beyond the bearing table (the lowest
    pressure reaches its top: seed 004), when the lowest pressure has the peak's bracket (every cell has
    it: a wide footprint over a small patch, seed 001's 76 mm pad over 0.5 mm, 2.7x faster), or when the
    row spans few brackets and half its cells are above its lowest level (each cell's bracket walked from
    its neighbour's: seed 000): the same arithmetic, the same heights.
    """
    ny, nx = h.shape
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    g_norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    f_norm = 1.0 / (math.pi * radius * radius)
    r2max = radius * radius
    p_top = p_tab[p_tab.shape[0] - 1]
    b_last = lut.shape[0] - 1
    for s in range(xs.shape[0]):
        if fs[s] <= 0.0:
            continue
        # Preston's depth [um] per um over the contact level for this sample: Kp k_pad v dt
        rate = kp * k_pad / 1000.0 * vs[s] * dts[s] * 1000.0
        # the footprint's box on the patch (one cell of margin: the exact test below decides)
        i0 = max(int(math.floor((ys[s] - radius - cy0) / res_mm)) - 1, row_lo)
        i1 = min(int(math.ceil((ys[s] + radius - cy0) / res_mm)) + 1, row_hi - 1)
        j0 = max(int(math.floor((xs[s] - radius - cx0) / res_mm)) - 1, 0)
        j1 = min(int(math.ceil((xs[s] + radius - cx0) / res_mm)) + 1, nx - 1)
        if i0 > i1 or j0 > j1:
            continue
        fg = fs[s] * g_norm
        if code == 0:
            gmx = 0.0
            gmn = math.inf
            for j in range(j0, j1 + 1):
                dx = cx0 + j * res_mm - xs[s]
                gx[j] = math.exp(-dx * dx * inv2s2)
                if gx[j] > gmx:
                    gmx = gx[j]
                if gx[j] < gmn:
                    gmn = gx[j]
            for i in range(i0, i1 + 1):
                dy = cy0 + i * res_mm - ys[s]
                gy[i] = fg * math.exp(-dy * dy * inv2s2)
        else:
            gmx = 0.0
            gmn = 0.0
        dx0 = cx0 + j0 * res_mm - xs[s]  # the row's cells farthest from the sample along x: its two ends
        dx1 = cx0 + j1 * res_mm - xs[s]
        for i in range(i0, i1 + 1):
            dy = cy0 + i * res_mm - ys[s]
            # the lowest contact level of this row's cells: the level at the row's peak pressure
            p_peak = gy[i] * gmx if code == 0 else fs[s] * f_norm
            hi = 0
            if p_peak >= p_top:
                floor = mean_h - p_peak * 1000.0 / k_pad
            else:
                b = int(p_peak * inv_dp) - 1
                if b < 0:
                    b = 0
                elif b > b_last:
                    b = b_last
                hi = lut[b]
                while p_tab[hi] < p_peak:
                    hi += 1
                floor = hc_tab[hi - 1] + (p_peak - p_tab[hi - 1]) * slope[hi - 1]
            floor -= floor_rel * (1.0 + abs(floor))
            if fast_rows and code == 0 and dx0 * dx0 + dy * dy <= r2max and dx1 * dx1 + dy * dy <= r2max:
                # every cell of the row inside the footprint (its ends are), its pressure gy[i] gx[j] between
                # the row's lowest (gy[i] times the smallest column factor) and its peak: rows whose cells all
                # take one branch of the contact level, or whose brackets change slowly along the row, are
                # replayed without the lookup table's per-cell search and branch-free (a cell at or below its
                # level keeps its height): the same arithmetic
                gyi = gy[i]
                p_low = gyi * gmn
                if p_low >= p_top:  # every cell beyond the bearing table: the level below the lowest point
                    for j in range(j0, j1 + 1):
                        pn = gyi * gx[j]
                        hc = mean_h - pn * 1000.0 / k_pad
                        hv = h[i, j]
                        over = hv - hc
                        dh = rate * over
                        cut = dh if dh < over else over
                        h[i, j] = hv - cut if over > 0.0 else hv
                    continue
                if p_peak < p_top:
                    b = int(p_low * inv_dp) - 1
                    if b < 0:
                        b = 0
                    elif b > b_last:
                        b = b_last
                    hl = lut[b]
                    while p_tab[hl] < p_low:
                        hl += 1
                    if hl == hi:  # one bracket for the whole row (the bracket rises with the pressure)
                        hc0 = hc_tab[hi - 1]
                        p0 = p_tab[hi - 1]
                        sl = slope[hi - 1]
                        for j in range(j0, j1 + 1):
                            hc = hc0 + (gyi * gx[j] - p0) * sl
                            hv = h[i, j]
                            over = hv - hc
                            dh = rate * over
                            cut = dh if dh < over else over
                            h[i, j] = hv - cut if over > 0.0 else hv
                        continue
                    busy = 0  # the cells above the row's lowest level (the others the search skips)
                    for j in range(j0, j1 + 1):
                        busy += 1 if h[i, j] > floor else 0
                    if 4 * (hi - hl) <= j1 - j0 + 1 and 2 * busy >= j1 - j0 + 1:
                        # a few brackets: each cell's walked from its neighbour's (the first level from 1 on
                        # whose pressure reaches pn: the one the lookup table and the binary search find)
                        hw = hi
                        for j in range(j0, j1 + 1):
                            pn = gyi * gx[j]
                            while p_tab[hw] < pn:
                                hw += 1
                            while hw > 1 and p_tab[hw - 1] >= pn:
                                hw -= 1
                            hc = hc_tab[hw - 1] + (pn - p_tab[hw - 1]) * slope[hw - 1]
                            hv = h[i, j]
                            over = hv - hc
                            dh = rate * over
                            cut = dh if dh < over else over
                            h[i, j] = hv - cut if over > 0.0 else hv
                        continue
            for j in range(j0, j1 + 1):
                if h[i, j] <= floor:
                    continue
                dx = cx0 + j * res_mm - xs[s]
                r2 = dx * dx + dy * dy
                if r2 > r2max:
                    continue
                if code == 0:
                    pn = gy[i] * gx[j]
                else:
                    pn = fs[s] * f_norm
                # _contact_level_lut, written out (numba's inlining of it left a call per cell)
                if pn >= p_top:
                    hc = mean_h - pn * 1000.0 / k_pad
                else:
                    b = int(pn * inv_dp) - 1
                    if b < 0:
                        b = 0
                    elif b > b_last:
                        b = b_last
                    hi = lut[b]
                    while p_tab[hi] < pn:
                        hi += 1
                    hc = hc_tab[hi - 1] + (pn - p_tab[hi - 1]) * slope[hi - 1]
                over = h[i, j] - hc
                if over > 0.0:
                    # Preston on the asperity: local pressure k_pad * over [N/mm^2]; depth in um
                    dh = rate * over
                    h[i, j] -= dh if dh < over else over
    return h


#: cells beyond each end of a groove's band on a row that :func:`_scratch_kernel` still tests (the rounding of
#: the band's ends is below 1e-4 cell)
SCRATCH_MARGIN_CELLS = 2.0
#: TOL.groove_row_um as the compiled scratch kernel reads it (a constant)
GROOVE_ROW_UM = TOL.groove_row_um


def _scratch_kernel(h, gx, gy, gf, ux, uy, offsets, depth_ref, p_ref, expo, width_um, res_um, code, sigma, radius,
                    hc_tab, p_tab, mean_h, k_pad, pcut_frac, slope):
    """Plough parabolic grooves into the patch (centred on (0, 0) of the groove coordinates).

    Groove q is cut by a grit of the footprint at (gx[q], gy[q]) [um, from the patch centre] under force gf[q]
    [N], along (ux[q], uy[q]) at perpendicular offset ``offsets[q]`` [um]; at each cell it reaches it is
    d_ref (p / p_ref)^n deep, p being the footprint's nominal pressure there, and is cut only where p
    exceeds ``pcut_frac`` of the footprint's peak.
    """
    ny, nx = h.shape
    half = 0.5 * width_um
    cxc = 0.5 * (nx - 1)
    cyc = 0.5 * (ny - 1)
    inv2s2 = 1.0 / (2.0 * sigma * sigma) / 1e6
    g_norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    f_norm = 1.0 / (math.pi * radius * radius)
    r2max = radius * radius * 1e6
    peak = g_norm if code == 0 else f_norm
    for q in range(offsets.shape[0]):
        pcut = pcut_frac * gf[q] * peak
        # du falls along a row by uy res_um a cell: the cells with |du| < half lie between the two j where it
        # is -half and half; the others are not looked at (SCRATCH_MARGIN_CELLS more on each side, the exact
        # test below deciding each cell: the same cells cut as when every cell is tested)
        su = uy[q] * res_um
        band = GROOVE_ROW_UM < abs(su) < math.inf  # a groove (nearly) along the rows: every cell tested
        for i in range(ny):
            py = (i - cyc) * res_um
            j_lo = 0
            j_hi = nx - 1
            if band:
                c0 = (py * ux[q] - offsets[q]) / su + cxc   # j where du = 0
                w = half / abs(su)
                a = c0 - w - SCRATCH_MARGIN_CELLS
                b = c0 + w + SCRATCH_MARGIN_CELLS
                if not (a <= nx and b >= -1.0):  # the band misses the row (NaN: every cell tested)
                    if a == a and b == b:
                        continue
                else:
                    if a > 0.0:
                        j_lo = int(a)
                    if b < nx - 1:
                        j_hi = int(b) + 1
            for j in range(j_lo, j_hi + 1):
                px = (j - cxc) * res_um
                du = -px * uy[q] + py * ux[q] - offsets[q]
                if not (-half < du < half):
                    continue
                dx = px - gx[q]
                dy = py - gy[q]
                r2 = dx * dx + dy * dy
                if r2 > r2max:
                    continue
                pn = gf[q] * (g_norm * math.exp(-r2 * inv2s2) if code == 0 else f_norm)
                if pn <= pcut:
                    continue
                hc = _contact_level(pn, hc_tab, p_tab, slope, mean_h, k_pad)
                d = depth_ref * (pn / p_ref) ** expo
                # the grit rides on the contacting material (or on the pad level over a valley)
                top = h[i, j] if h[i, j] > hc else hc
                bottom = top - d * (1.0 - (du / half) ** 2)
                if h[i, j] > bottom:
                    h[i, j] = bottom
    return h


try:
    from numba import njit as _njit

    _pass_kernel = _njit(cache=True, nogil=True, error_model="numpy")(_pass_kernel)
    _pass_kernel_ref = _njit(cache=True, nogil=True, error_model="numpy")(_pass_kernel_ref)
    _scratch_kernel = _njit(cache=True, nogil=True, error_model="numpy")(_scratch_kernel)
except ImportError:  # pragma: no cover
    pass


def _bearing_into(hs, k_pad, levels, csum, hc_tab, p_tab, slope, tiny):
    """:func:`_bearing_table` and :func:`level_slopes` from the heights ``hs`` (n,) sorted ascending, into the
    (m,) rows ``hc_tab``, ``p_tab`` and ``slope`` (``csum`` (n + 1,) scratch; ``levels`` (m,)): numpy's
    operations one by one, in their order (the heights descending, numpy.linspace's arithmetic, the
    sequential cumulative sum, searchsorted's count of heights at or above each level): the same values."""
    n = hs.shape[0]
    m = levels.shape[0]
    top = hs[n - 1]  # hs[n - 1 - q] is the q-th largest
    bot = hs[0]
    # numpy.linspace(top, bot, m): i * step + top, the last value bot (its special case for a zero step)
    delta = bot - top
    div = m - 1
    step = delta / div
    for i in range(m):
        if step == 0.0:
            levels[i] = (i / div) * delta + top
        else:
            levels[i] = i * step + top
    levels[m - 1] = bot
    csum[0] = 0.0
    for q in range(n):
        csum[q + 1] = csum[q] + hs[n - 1 - q]
    for i in range(m):
        # cells at or above levels[i] (numpy.searchsorted(-hs_descending, -levels, side="right"))
        lo = 0
        hi = n
        lev = levels[i]
        while lo < hi:
            mid = (lo + hi) // 2
            if -hs[n - 1 - mid] <= -lev:
                lo = mid + 1
            else:
                hi = mid
        c = lo
        p_tab[i] = k_pad * (csum[c] - c * lev) / n / 1000.0
        hc_tab[i] = lev
    for i in range(m - 1):
        d = p_tab[i + 1] - p_tab[i]
        if not (d >= tiny or d != d):  # numpy.maximum(d, TINY), NaN kept
            d = tiny
        slope[i] = (hc_tab[i + 1] - hc_tab[i]) / d
    slope[m - 1] = 0.0


def _replay_pass(k, h, hs, xs, ys, fs, vs, dts, plo, sgx, sgy, sgf, sux, suy, soff, slo, kp, k_pad, code, sigma,
                 radius, cx0, cy0, res_mm, floor_rel, fast_rows, depth_ref, p_ref, expo, width_um, res_um, tiny,
                 gx, gy, levels, csum, hc_tab, p_tab, slope, lut):
    """Pass k of :func:`_replay` in one compiled call (one band of rows), given the heights sorted ascending
    in ``hs`` (numpy's sort, the caller's): the bearing table, the mean height and the lookup table of the
    heights as the pass begins, the samples plo[k]..plo[k+1]-1 of ``xs`` ... ``dts`` replayed
    (:func:`_pass_kernel`), then the scratches slo[k]..slo[k+1]-1 of ``sgx`` ... ``soff`` cut
    (:func:`_scratch_kernel`).  The random draws were made before, in the order the Python loop makes them
    (none depends on the heights); everything else is that loop's arithmetic: the same heights."""
    ny, nx = h.shape
    _bearing_into(hs, k_pad, levels, csum, hc_tab, p_tab, slope, tiny)
    mean_h = pw_mean(h.reshape(-1), ny * nx)
    m = p_tab.shape[0]
    top = p_tab[m - 1]
    if top > 0.0:  # level_lut
        dp = top / (lut.shape[0] - 1)
        _lut_merge(p_tab, dp, lut)
        use = lut
        inv_dp = 1.0 / dp
    else:
        use = np.ones(1, dtype=np.int64)
        inv_dp = 0.0
    a = plo[k]
    b = plo[k + 1]
    _pass_kernel(h, xs[a:b], ys[a:b], fs[a:b], vs[a:b], dts[a:b], kp, k_pad, code, sigma, radius,
                 cx0, cy0, res_mm, hc_tab, p_tab, mean_h, use, inv_dp, gx, gy, slope, floor_rel, 0, ny, fast_rows)
    c = slo[k]
    d = slo[k + 1]
    if d > c:
        _scratch_kernel(h, sgx[c:d], sgy[c:d], sgf[c:d], sux[c:d], suy[c:d], soff[c:d], depth_ref, p_ref, expo,
                        width_um, res_um, code, sigma, radius, hc_tab, p_tab, mean_h, k_pad, 0.1, slope)


_replay_pass_c = None
try:
    from .kernel import HAVE_NUMBA as _HAVE_NUMBA, pw_mean

    if _HAVE_NUMBA:
        _bearing_into = _njit(cache=True, nogil=True, error_model="numpy")(_bearing_into)
        _replay_pass_c = _njit(cache=True, nogil=True, error_model="numpy")(_replay_pass)
except ImportError:  # pragma: no cover
    pass


@dataclass(frozen=True)
class PatchResult:
    """The roughness patch before and after.

    before_um, after_um : (n, n) float - height maps [um] (after: form not removed).
    center_mm : patch centre [mm]; resolution_um : grid spacing [um].
    passes : number of passes that crossed the patch.
    sa_before_um, sa_after_um, sq_after_um, ra_um, ra_x_um, ra_y_um : roughness figures [um].
    """

    before_um: FloatArray
    after_um: FloatArray
    center_mm: tuple[float, float]
    resolution_um: float
    passes: int
    sa_before_um: float
    sa_after_um: float
    sq_after_um: float
    ra_um: float
    ra_x_um: float
    ra_y_um: float


#: the Preston rate a sample of the patch may carry before its length is held to removal.SAMPLE_MAX_S: the
#: fraction Kp k_pad v_rel dt of an asperity's excess over its contact level that one sample removes
PATCH_SAMPLE_RATE = 0.001
#: the longest a sample of the patch lasts [s], however small its rate (the force's time resolution)
PATCH_SAMPLE_MAX_S = 0.25


def patch_sample_s(removal, diameter_mm: float, v_max_mm_s: float) -> float:
    """The longest a removal sample replayed on the roughness patch may last [s].

    A sample removes the fraction ``rate = Kp k_pad v_rel dt`` of every asperity's excess over its contact
    level (:func:`_pass_kernel`); a long sample is an explicit Euler step of that decay.  Where even a
    sample of :data:`~finplan.sim.removal.SAMPLE_MAX_S` removes at most :data:`PATCH_SAMPLE_RATE` (a slow,
    light process: seed 004's 0.5 mm/s with a 1000 rpm, 10 mm pad removes 1.3e-4 per 0.05 s), the sample
    may last until it reaches that rate, at most :data:`PATCH_SAMPLE_MAX_S`: two samples of rate r merged
    into one of 2 r leave the excess changed by r^2, below 1e-6 of it, and the samples' number (the patch's
    cost) falls with their length (seed 004: Sa and Ra move by 2-4e-5, within 1e-4 of the replay with one
    sample per control step, tests/test_perf_sim3.py).  Everywhere else it is SAMPLE_MAX_S, as for the
    removal map.

    removal : the RemovalSpec; diameter_mm : the tool's; v_max_mm_s : the highest path speed of the run.
    """
    from .removal import SAMPLE_MAX_S

    v_spin = math.pi * diameter_mm * float(removal.spindle_rpm) / 60.0
    per_s = float(removal.preston_mm2_n) * float(removal.pad_stiffness_n_mm3) * max(v_max_mm_s, v_spin)
    if not per_s > 0.0:
        return PATCH_SAMPLE_MAX_S
    return min(max(SAMPLE_MAX_S, PATCH_SAMPLE_RATE / per_s), PATCH_SAMPLE_MAX_S)


#: tool travel per replayed pass, as a fraction of the scratch radius (scratch_radius_mm): short enough that the
#: contact level is refreshed before the truncation stalls at a stale level (results change by < 5 % below it)
PASS_FRACTION = 0.125


def split_passes(idx: FloatArray, gap: int = 2) -> list[FloatArray]:
    """Split sorted sample indices into runs of consecutive samples (stretches of the path over the patch)."""
    if len(idx) == 0:
        return []
    cuts = np.nonzero(np.diff(idx) > gap)[0] + 1
    return np.split(idx, cuts)


def split_travel(sel: FloatArray, travel_mm: FloatArray, max_mm: float) -> list[FloatArray]:
    """Cut one run of samples into pieces of at most about ``max_mm`` of tool travel each."""
    if len(sel) == 0:
        return []
    s = np.cumsum(travel_mm[sel]) - travel_mm[sel]
    piece = np.floor(s / max(max_mm, TOL.length_mm)).astype(np.int64)
    cuts = np.nonzero(np.diff(piece) > 0)[0] + 1
    return np.split(sel, cuts)


def scratch_radius_mm(fp) -> float:
    """Radius inside which the footprint's nominal pressure exceeds 10 % of its peak (where grits scratch)."""
    if fp.code == 0:
        return fp.sigma_mm * math.sqrt(2.0 * math.log(10.0))
    return fp.radius_mm


def process_patch(samples, fp, removal, center_mm: tuple[float, float], rng: np.random.Generator,
                  reference: bool = False) -> PatchResult:
    """Replay the samples that reach the patch and return its roughness before and after.

    samples : :class:`~finplan.sim.removal.RemovalSamples`; fp : footprint; removal : RemovalSpec.

    The samples over the patch are replayed in *passes* of at most ``PASS_FRACTION`` of
    the scratch radius of tool travel (a long stretch over the patch is cut into several): the
    bearing-area curve is refreshed before each, and each lays its scratches, as many
    per mm of travel as make ``scratch_per_mm`` per mm of width for one traversal of the
    footprint's scratching zone (2 x scratch radius), each along the travel direction
    of a sample of the pass drawn at random.

    ``reference=True`` replays with :func:`_pass_kernel_ref` (every cell, binary search), the kernel the
    fast one is tested against.
    """
    res_um = float(removal.resolution_um)  # floats throughout: one compiled signature of the kernels,
    n = max(int(round(removal.patch_mm * 1000.0 / res_um)), 8)  # whether the recipe wrote 5 or 5.0
    h0 = initial_field(n, res_um, removal.sa_um, removal.corr_len_um, rng)
    h = h0.copy()
    res_mm = res_um / 1000.0
    half_mm = 0.5 * (n - 1) * res_mm
    cx0, cy0 = center_mm[0] - half_mm, center_mm[1] - half_mm
    reach = fp.radius_mm + half_mm * math.sqrt(2.0)
    d = np.hypot(samples.xy_mm[:, 0] - center_mm[0], samples.xy_mm[:, 1] - center_mm[1])
    idx = np.nonzero((d <= reach) & (samples.force_n > 0))[0]
    travel = samples.speed_mm_s * samples.dt_s
    r_sc = scratch_radius_mm(fp)
    passes = [piece for run in split_passes(idx) for piece in split_travel(run, travel, PASS_FRACTION * r_sc)]
    k_pad = float(removal.pad_stiffness_n_mm3)
    p_ref = float(removal.scratch_ref_mpa)
    preston = float(removal.preston_mm2_n)
    span_um = removal.patch_mm * 1000.0 * math.sqrt(2.0)
    bands = _row_bands(n, len(passes) and int(sum(len(sel) for sel in passes)) * n * n)
    scratch = [(np.zeros(n), np.zeros(n)) for _ in bands]  # the Gaussian's factors, one pair a band
    pool = None
    if len(bands) > 1 and not reference:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(len(bands) - 1, thread_name_prefix="finplan-patch")
    try:
        _replay(passes, h, samples, fp, removal, center_mm, rng, reference, bands, scratch, pool,
                (cx0, cy0, res_mm, res_um, k_pad, p_ref, preston, span_um, travel, r_sc))
    finally:
        if pool is not None:
            pool.shutdown()
    sa0, _ = sa_sq_um(h0)
    sa1, sq1 = sa_sq_um(h)
    rx, ry = ra_profiles_um(h)
    return PatchResult(h0, h, (float(center_mm[0]), float(center_mm[1])), res_um, len(passes), sa0, sa1, sq1,
                       max(rx, ry), rx, ry)


#: :func:`_pass_kernel` replays the rows it can without the lookup table's per-cell search (the same
#: heights; False: every cell searched, as the tests compare)
FAST_ROWS = True


#: cell visits of a patch's replay (samples x cells) from which it is shared among the CPUs this process may
#: use (two bands of rows at most: the replay is a few milliseconds below this, not worth a thread)
PATCH_THREAD_WORK = 5_000_000


def _row_bands(n: int, work: int) -> list[tuple[int, int]]:
    """The bands of rows [lo, hi) the patch's n rows are replayed in (one, or two when ``work`` cell visits
    are worth a second thread and this process may run on two CPUs)."""
    from .pages import helper_cpus

    if work < PATCH_THREAD_WORK or n < 16 or helper_cpus() < 2:
        return [(0, n)]
    return [(0, n // 2), (n // 2, n)]


def _scratch_draws(sel, travel, removal, span_um, r_sc, rng):
    """The abrasive scratches of one pass: scratch_per_mm per mm of width per traversal of the scratching
    zone, each cut by a grit at a sample of the pass drawn at random (along that sample's travel
    direction, at a random offset across the patch).  Returns (samples, offsets [um]) or None (no scratch);
    the draws, in this order, are the only use of ``rng`` in a pass."""
    ell = float(travel[sel].sum())
    count = rng.poisson(removal.scratch_per_mm * span_um / 1000.0 * ell / (2.0 * r_sc)) if ell > 0 else 0
    if not (count and removal.scratch_depth_um > 0):
        return None
    pick = rng.choice(sel, size=count, p=travel[sel] / ell)
    return pick, rng.uniform(-0.5 * span_um, 0.5 * span_um, count)


#: :func:`_replay` makes the passes of one band of rows in one compiled call (False: the Python loop, as the
#: tests compare)
COMPILED_REPLAY = True


def _replay_one_call(passes, h, samples, fp, removal, center_mm, rng, scratch, consts) -> None:
    """:func:`_replay` of one band, a pass a compiled call (:func:`_replay_pass`) after numpy's sort of the
    heights: every pass's random draws first, in the order the loop makes them (a pass's scratch count from
    its travel, then the samples the grits cut at and their offsets: none depends on the heights), the
    samples and grits of all passes gathered into one array each."""
    cx0, cy0, res_mm, res_um, k_pad, p_ref, preston, span_um, travel, r_sc = consts
    plo = np.zeros(len(passes) + 1, dtype=np.int64)
    slo = np.zeros(len(passes) + 1, dtype=np.int64)
    picks, offs = [], []
    depth = float(removal.scratch_depth_um)
    for k, sel in enumerate(passes):
        plo[k + 1] = plo[k] + len(sel)
        drawn = _scratch_draws(sel, travel, removal, span_um, r_sc, rng)
        slo[k + 1] = slo[k]
        if drawn is not None:
            picks.append(drawn[0])
            offs.append(drawn[1])
            slo[k + 1] += len(drawn[0])
    sel_all = np.concatenate(passes)
    xy = samples.xy_mm[sel_all]
    pick = np.concatenate(picks) if picks else np.zeros(0, dtype=np.int64)
    c = np.ascontiguousarray
    args = (c(xy[:, 0]), c(xy[:, 1]), c(samples.force_n[sel_all]), c(samples.v_rel_mm_s[sel_all]),
            c(samples.dt_s[sel_all]), plo, c((samples.xy_mm[pick, 0] - center_mm[0]) * 1000.0),
            c((samples.xy_mm[pick, 1] - center_mm[1]) * 1000.0), c(samples.force_n[pick]),
            c(samples.dir_xy[pick, 0]), c(samples.dir_xy[pick, 1]),
            c(np.concatenate(offs) if offs else np.zeros(0), dtype=float), slo,
            preston, k_pad, fp.code, fp.sigma_mm, fp.radius_mm, cx0, cy0, res_mm, TOL.level_floor_rel, FAST_ROWS,
            depth, p_ref, float(removal.scratch_exponent), float(removal.scratch_width_um), res_um, TINY,
            scratch[0], scratch[1])
    m = 160  # _bearing_table's levels
    tables = (np.empty(m), np.empty(h.size + 1), np.empty(m), np.empty(m), np.empty(m),
              np.empty(LUT_PER_LEVEL * m + 1, dtype=np.int64))
    flat = h.reshape(-1)
    hs = np.empty(h.size)
    for k in range(len(passes)):
        np.copyto(hs, flat)
        hs.sort()  # numpy's (vectorised) sort; the rest of the pass compiled
        _replay_pass_c(k, h, hs, *args, *tables)


def _replay(passes, h, samples, fp, removal, center_mm, rng, reference, bands, scratch, pool, consts) -> None:
    """:func:`process_patch`'s passes: each pass's bearing table, its samples replayed (in ``bands`` of rows,
    the first in this thread and the others in ``pool``), then its scratches.  With one band and the
    compiled kernels, the passes run in one compiled call (:func:`_replay_one_call`): the same heights."""
    if COMPILED_REPLAY and _replay_pass_c is not None and not reference and len(bands) == 1 and passes:
        _replay_one_call(passes, h, samples, fp, removal, center_mm, rng, scratch[0], consts)
        return
    cx0, cy0, res_mm, res_um, k_pad, p_ref, preston, span_um, travel, r_sc = consts
    for sel in passes:
        hc_tab, p_tab = _bearing_table(h, k_pad)
        slope = level_slopes(hc_tab, p_tab)
        mean_h = float(h.mean())
        xy = samples.xy_mm[sel]
        args = (h, xy[:, 0].copy(), xy[:, 1].copy(), samples.force_n[sel], samples.v_rel_mm_s[sel],
                samples.dt_s[sel], preston, k_pad, fp.code, fp.sigma_mm, fp.radius_mm,
                cx0, cy0, res_mm, hc_tab, p_tab, mean_h)
        if reference:
            _pass_kernel_ref(*args, slope)
        else:
            lut, inv_dp = level_lut(p_tab)
            futures = [pool.submit(_pass_kernel, *args, lut, inv_dp, gx, gy, slope, TOL.level_floor_rel, lo, hi,
                                   FAST_ROWS) for (lo, hi), (gx, gy) in zip(bands[1:], scratch[1:])]
            (lo, hi), (gx, gy) = bands[0], scratch[0]
            _pass_kernel(*args, lut, inv_dp, gx, gy, slope, TOL.level_floor_rel, lo, hi, FAST_ROWS)
            for fut in futures:
                fut.result()
        drawn = _scratch_draws(sel, travel, removal, span_um, r_sc, rng)
        if drawn is not None:
            pick, offsets = drawn
            gx = (samples.xy_mm[pick, 0] - center_mm[0]) * 1000.0
            gy = (samples.xy_mm[pick, 1] - center_mm[1]) * 1000.0
            _scratch_kernel(h, gx, gy, samples.force_n[pick].copy(), samples.dir_xy[pick, 0].copy(),
                            samples.dir_xy[pick, 1].copy(), offsets, float(removal.scratch_depth_um), p_ref,
                            float(removal.scratch_exponent), float(removal.scratch_width_um), res_um, fp.code,
                            fp.sigma_mm,
                            fp.radius_mm, hc_tab, p_tab, mean_h, k_pad, 0.1, slope)
