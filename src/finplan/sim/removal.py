"""Preston removal over the path: rate = Kp * pressure * relative speed, under the tool footprint.

The force loop gives the force at every control step; here the steps are
grouped into *removal samples* (the tool moves at most ``step_mm`` per sample),
and each sample adds Kp * F * w(r) * v_rel * dt under the footprint ``w``
(Gaussian of sigma, or a flat disc), into a map over the path's xy box.
``v_rel`` is the relative speed between tool and part: the path speed, or the
spindle's surface speed pi d n / 60 when the tool rotates.
"""

from __future__ import annotations

import contextlib
import math
import threading
from dataclasses import dataclass
from typing import Any

from typing import TYPE_CHECKING

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import ToolSpec


@dataclass(frozen=True)
class RemovalSamples:
    """The run grouped into removal samples.

    xy_mm : (m, 2) float - footprint centre [mm].
    force_n : (m,) float - mean contact force over the sample [N].
    v_rel_mm_s : (m,) float - relative tool-part speed [mm/s].
    dt_s : (m,) float - duration of the sample [s].
    dir_xy : (m, 2) float - travel direction [-].
    speed_mm_s : (m,) float - path speed [mm/s].
    """

    xy_mm: FloatArray
    force_n: FloatArray
    v_rel_mm_s: FloatArray
    dt_s: FloatArray
    dir_xy: FloatArray
    speed_mm_s: FloatArray


@dataclass(frozen=True)
class Footprint:
    """Normalised pressure distribution of the tool (integral 1) [1/mm^2]."""

    kind: str          # "gaussian" or "flat"
    sigma_mm: float    # Gaussian sigma (flat: unused)
    radius_mm: float   # support radius: 3 sigma or d/2
    diameter_mm: float

    @property
    def area_mm2(self) -> float:
        return math.pi * (0.5 * self.diameter_mm) ** 2

    @property
    def code(self) -> int:
        return 0 if self.kind == "gaussian" else 1


def footprint_of(tool: "ToolSpec") -> Footprint:
    """The footprint of a ``ToolSpec`` (sigma: :func:`finplan.metrics.removal.footprint_sigma_mm`)."""
    from ..metrics.removal import footprint_sigma_mm, footprint_size_mm

    d = float(tool.diameter_mm)
    sigma = footprint_sigma_mm(tool)
    if tool.footprint == "flat":
        return Footprint("flat", sigma, footprint_size_mm(tool, "flat"), d)
    return Footprint("gaussian", sigma, 3.0 * sigma, d)


#: the longest a removal sample lasts [s] (unless the caller allows longer: the roughness patch's samples,
#: see :func:`finplan.sim.roughness.patch_sample_s`)
SAMPLE_MAX_S = 0.05


def removal_samples(t_s: FloatArray, force_n: FloatArray, xy_mm: "FloatArray | None", speed_mm_s: FloatArray,
                    dir_xy: "FloatArray | None", diameter_mm: float, spindle_rpm: float, step_mm: float,
                    max_dt_s: float = SAMPLE_MAX_S, path_at: Any = None) -> RemovalSamples:
    """Group control steps so the tool moves at most ``step_mm`` per sample (and lasts at most ``max_dt_s``).

    ``path_at(idx) -> (xy (m, 2), dir (m, 2))``: the planned point and travel direction of chosen steps,
    instead of the full-rate ``xy_mm`` and ``dir_xy`` (:meth:`finplan.sim.cell.CellRun.path_at`)."""
    plan = sample_plan(t_s, xy_mm, speed_mm_s, dir_xy, diameter_mm, spindle_rpm, step_mm, max_dt_s, path_at)
    return plan.samples(force_n)


@dataclass(frozen=True)
class SamplePlan:
    """What :func:`removal_samples` takes from the path alone (the planned points, speeds and directions):
    everything but the samples' mean force, which :meth:`samples` adds (so that this part may be made
    before the force loop has ended).

    m : control steps per sample; nb : samples; the other fields as :class:`RemovalSamples`'.
    """

    m: int
    nb: int
    xy_mm: FloatArray
    v_rel_mm_s: FloatArray
    dt_s: FloatArray
    dir_xy: FloatArray
    speed_mm_s: FloatArray

    def samples(self, force_n: FloatArray) -> RemovalSamples:
        """The removal samples of the run whose contact force at every control step is ``force_n`` (n,)."""
        f = _block_means(force_n, self.nb, self.m)
        return RemovalSamples(self.xy_mm, f, self.v_rel_mm_s, self.dt_s, self.dir_xy, self.speed_mm_s)


def sample_grouping(n: int, dt: float, vmax_mm_s: float, step_mm: float,
                    max_dt_s: float = SAMPLE_MAX_S) -> tuple[int, int]:
    """(m, nb): the control steps per removal sample and the samples of a run of n steps of dt [s] whose
    path speed peaks at ``vmax_mm_s`` (:func:`removal_samples`' grouping; its samples' middle steps are
    ``arange(nb) * m + m // 2``)."""
    vmax = vmax_mm_s
    m = int(max(1, min(math.floor(step_mm / max(vmax * dt, TOL.null_vector)), round(max_dt_s / dt))))
    nb = n // m
    if nb == 0:
        nb, m = 1, n
    return m, nb


def sample_plan(t_s: FloatArray, xy_mm: "FloatArray | None", speed_mm_s: FloatArray, dir_xy: "FloatArray | None",
                diameter_mm: float, spindle_rpm: float, step_mm: float, max_dt_s: float = SAMPLE_MAX_S,
                path_at: Any = None, vmax_mm_s: "float | None" = None, block_speeds: Any = None) -> SamplePlan:
    """:func:`removal_samples` but the mean force (:meth:`SamplePlan.samples`); ``vmax_mm_s`` : the
    largest of ``speed_mm_s`` if already known (the same value); ``block_speeds(m, nb)``: the blocks' mean
    speeds if already known (None: from ``speed_mm_s``, which may then be None)."""
    n = len(t_s)
    dt = float(t_s[1] - t_s[0]) if n > 1 else 1.0
    if vmax_mm_s is None:
        vmax_mm_s = float(np.max(speed_mm_s)) if n else 0.0
    m, nb = sample_grouping(n, dt, vmax_mm_s, step_mm, max_dt_s)
    v = block_speeds(m, nb) if block_speeds is not None else None
    if v is None:
        v = _block_means(speed_mm_s, nb, m)
    mid = np.arange(nb) * m + m // 2
    if path_at is not None:
        xy, d = path_at(mid)
    else:
        xy = xy_mm[mid, :2]
        d = dir_xy[mid]
    v_spin = math.pi * diameter_mm * spindle_rpm / 60.0
    v_rel = np.maximum(v, v_spin)
    return SamplePlan(m, nb, xy, v_rel, np.full(nb, m * dt), d, v)


def _block_means(a: FloatArray, nb: int, m: int) -> FloatArray:
    """``a[:nb * m].reshape(nb, m).mean(axis=1)``: by one compiled pass over a long contiguous row
    (:func:`finplan.sim.reduce.block_means`, the same bits), else by numpy."""
    from . import reduce as R

    if R.HAVE_NUMBA and isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1 \
            and a.flags.c_contiguous and a.shape[0] >= 20_000:
        out = np.empty(nb)
        R.block_means(a, m, nb, out)
        return out
    return a[:nb * m].reshape(nb, m).mean(axis=1)


def _splat(xs, ys, fs, vs, dts, kp, code, sigma, radius, x0, y0, cell, out):
    """Add Preston removal [mm] of every sample into ``out`` (ny, nx)."""
    ny, nx = out.shape
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    g_norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    f_norm = 1.0 / (math.pi * radius * radius)
    r2max = radius * radius
    for s in range(xs.shape[0]):
        if fs[s] <= 0.0:
            continue
        amp = kp * fs[s] * vs[s] * dts[s]
        i0 = max(int(math.floor((ys[s] - radius - y0) / cell)), 0)
        i1 = min(int(math.ceil((ys[s] + radius - y0) / cell)), ny - 1)
        j0 = max(int(math.floor((xs[s] - radius - x0) / cell)), 0)
        j1 = min(int(math.ceil((xs[s] + radius - x0) / cell)), nx - 1)
        for i in range(i0, i1 + 1):
            dy = y0 + (i + 0.5) * cell - ys[s]
            for j in range(j0, j1 + 1):
                dx = x0 + (j + 0.5) * cell - xs[s]
                r2 = dx * dx + dy * dy
                if r2 > r2max:
                    continue
                if code == 0:
                    out[i, j] += amp * g_norm * math.exp(-r2 * inv2s2)
                else:
                    out[i, j] += amp * f_norm
    return out


_splat_py = _splat
_splat_jit: list = []


def _splat_fn():
    """The step-by-step splat, compiled by numba on first use (or the plain one without numba).

    Compiled lazily: importing numba takes 0.3-0.4 s, which ``path stats`` (it only needs
    :func:`convolve_same` from this module) must not pay."""
    if not _splat_jit:
        try:
            from numba import njit

            from ..jitload import lean_cache_loads

            lean_cache_loads()
            _splat_jit.append(njit(cache=True, nogil=True, error_model="numpy")(_splat_py))
        except ImportError:  # pragma: no cover
            _splat_jit.append(_splat_py)
    return _splat_jit[0]


@dataclass(frozen=True)
class RemovalMap:
    """Removal depth over the path's xy box, from the force loop (Preston, absolute).

    (``path stats``' relative, force-free measure is :class:`finplan.metrics.removal.DwellMap`.)

    depth_um : (ny, nx) float - removal depth [um].
    origin_mm : (x0, y0) of the map's corner [mm]; cell_mm : cell side [mm].
    """

    depth_um: FloatArray
    origin_mm: tuple[float, float]
    cell_mm: float

    def at(self, xy_mm: FloatArray) -> FloatArray:
        """Depth [um] at points (m, 2) by bilinear interpolation: ``scipy.ndimage.map_coordinates(depth,
        [i, j], order=1, mode="nearest")``'s values bit for bit (its weights 1 - t and t, its four terms
        (value x row weight) x column weight summed in its order from 0.0, the edge cells repeated outside),
        without scipy's import; map_coordinates itself for points that are not finite."""
        j = (xy_mm[:, 0] - self.origin_mm[0]) / self.cell_mm - 0.5
        i = (xy_mm[:, 1] - self.origin_mm[1]) / self.cell_mm - 0.5
        if not (np.isfinite(i).all() and np.isfinite(j).all()):
            from scipy.ndimage import map_coordinates

            return map_coordinates(self.depth_um, [i, j], order=1, mode="nearest")
        d = np.asarray(self.depth_um, dtype=np.float64)
        ny, nx = d.shape
        fi, fj = np.floor(i), np.floor(j)
        ti, tj = i - fi, j - fj
        i0 = np.clip(fi, -1, ny).astype(np.int64)
        j0 = np.clip(fj, -1, nx).astype(np.int64)
        r0, r1 = np.clip(i0, 0, ny - 1), np.clip(i0 + 1, 0, ny - 1)
        c0, c1 = np.clip(j0, 0, nx - 1), np.clip(j0 + 1, 0, nx - 1)
        wi0, wj0 = 1.0 - ti, 1.0 - tj
        t = 0.0 + (d[r0, c0] * wi0) * wj0
        t += (d[r0, c1] * wi0) * tj
        t += (d[r1, c0] * ti) * wj0
        t += (d[r1, c1] * ti) * tj
        return t


def _map_grid(samples: RemovalSamples, fp: Footprint, cell_mm: float,
              max_cells: int) -> tuple[np.ndarray, float, int, int]:
    """Corner (x0, y0) [mm], cell [mm] and size (nx, ny) of the map over the samples' xy box + footprint."""
    xy = samples.xy_mm
    lo = xy.min(axis=0) - fp.radius_mm - cell_mm
    hi = xy.max(axis=0) + fp.radius_mm + cell_mm
    span = hi - lo
    cell = max(cell_mm, math.sqrt(span[0] * span[1] / max_cells))
    return lo, cell, int(math.ceil(span[0] / cell)), int(math.ceil(span[1] / cell))


def footprint_kernel(fp: Footprint, cell_mm: float, deposit: bool = True) -> FloatArray:
    """The footprint w [1/mm^2] sampled at whole-cell offsets, (2K+1, 2K+1) with K = ceil(radius / cell).

    The same support (r <= radius) as the step-by-step splat uses at cell centres.  With ``deposit``
    the Gaussian's variance is reduced by the variance the bilinear deposit of :func:`dwell_load` adds
    on average (cell^2 / 6 per axis: a sample's weight spreads over its two neighbours along each
    axis as a tent), so that deposit and convolution together blur like the footprint itself.  The
    flat pad's disc carries the sample's load exactly (its value is 1 / (cells inside x cell^2)).
    """
    k = int(math.ceil(fp.radius_mm / cell_mm))
    d = np.arange(-k, k + 1) * cell_mm
    r2 = d[None, :] ** 2 + d[:, None] ** 2
    inside = r2 <= fp.radius_mm * fp.radius_mm
    if fp.code == 0:
        s2 = fp.sigma_mm * fp.sigma_mm
        if deposit and s2 > cell_mm * cell_mm / 3.0:
            s2 -= cell_mm * cell_mm / 6.0
        w = np.exp(-r2 / (2.0 * s2)) / (2.0 * math.pi * s2)
        return np.where(inside, w, 0.0)
    # the flat pad: the splat's cells inside the rim number pi R^2 / cell^2 on average over the sample's
    # offset; on the whole-cell grid their count is fixed, so the disc is scaled to carry the load exactly
    return np.where(inside, 1.0 / (max(int(inside.sum()), 1) * cell_mm * cell_mm), 0.0)


def dwell_load(samples: RemovalSamples, preston_mm2_n: float, origin_mm: FloatArray, cell_mm: float,
               shape: tuple[int, int]) -> FloatArray:
    """The Preston load Kp F v_rel dt [mm^3] of the samples on the map's cells (a depth once divided by area).

    Each sample's load is shared among the four cell centres around it by bilinear weights (which keep
    its total and its centroid); samples without contact (F <= 0) carry none.  Returns (ny, nx).
    """
    ny, nx = shape
    on = samples.force_n > 0.0
    load = preston_mm2_n * samples.force_n[on] * samples.v_rel_mm_s[on] * samples.dt_s[on]
    u = (samples.xy_mm[on, 0] - origin_mm[0]) / cell_mm - 0.5
    v = (samples.xy_mm[on, 1] - origin_mm[1]) / cell_mm - 0.5
    j0 = np.floor(u).astype(np.int64)
    i0 = np.floor(v).astype(np.int64)
    fx = u - j0
    fy = v - i0
    idx = np.concatenate([i0 * nx + j0, i0 * nx + j0 + 1, (i0 + 1) * nx + j0, (i0 + 1) * nx + j0 + 1])
    wts = np.concatenate([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]) * np.tile(load, 4)
    return np.bincount(idx, weights=wts, minlength=ny * nx)[: ny * nx].reshape(ny, nx)


#: cells of a padded map from which its FFTs use two threads (where the process may use two CPUs)
FFT_THREAD_CELLS = 1_000_000


def _fft_workers(cells: int) -> int:
    """Threads for the FFTs of a map of ``cells`` padded cells: 2 for a large map on two CPUs, else 1
    (scipy.fft shares whole 1-D transforms among them: the same values with any number)."""
    if cells < FFT_THREAD_CELLS:
        return 1
    from .pages import helper_cpus

    return 2 if helper_cpus() >= 2 else 1


def convolve_same(a: FloatArray, k: FloatArray) -> FloatArray:
    """2-D linear convolution of ``a`` (ny, nx) with ``k`` by real FFTs, cut to ``a``'s shape centred as
    ``scipy.signal.fftconvolve(a, k, mode="same")`` (the same sums; scipy.fft alone, without the 0.3 s
    import of scipy.signal)."""
    return convolve_spectrum(a, kernel_spectrum(a.shape, k))


@dataclass(frozen=True)
class KernelSpectrum:
    """A kernel's spectrum on the padded grid :func:`convolve_same` uses for maps of ``shape`` (made from the
    kernel alone: it may be made before the map's values are known)."""

    shape: tuple[int, int]
    kshape: tuple[int, int]
    fy: int
    fx: int
    spec: np.ndarray


#: the last kernel spectrum made (runs of a campaign or a benchmark on one path and tool share it)
_LAST_SPECTRUM: list = []


def next_fast_len_real(n: int) -> int:
    """The smallest 5-smooth number (2^a 3^b 5^c) at or above ``n``: ``scipy.fft.next_fast_len(n, True)``
    (pocketfft's good size for a real transform), without scipy's import."""
    n = max(int(n), 1)
    best = 1
    while best < n:
        best *= 2
    p5 = 1
    while p5 < 2 * n:
        p35 = p5
        while p35 < 2 * n:
            p = p35
            while p < n:
                p *= 2
            best = min(best, p)
            p35 *= 3
        p5 *= 5
    return best


def _fft_module(workers: int) -> Any:
    """numpy.fft (pocketfft, as scipy.fft: the same values bit for bit, without scipy's 0.3-0.5 s import,
    tests/test_perf_cmd7.py), shared among threads by :func:`_split_fft` where its ``out=`` is known (numpy
    2); scipy.fft where threads are wanted and numpy cannot write into slices (numpy 1.26)."""
    if workers > 1 and not _NUMPY_FFT_OUT:
        from scipy import fft as sfft

        return sfft
    return np.fft


def _split_fft(fn: Any, x: np.ndarray, n: "int | None", axis: int, out: np.ndarray, norm: "str | None" = None,
               workers: int = 1) -> np.ndarray:
    """``fn(x, n, axis=axis, norm=norm, out=out)`` (a numpy.fft function) with its 1-D transforms shared among
    ``workers`` threads: pieces of the other axis (rows for axis 1, columns for axis 0), each transform whole
    on one thread (numpy's FFTs run without the GIL), so the same values as one call (and as scipy.fft's
    ``workers``)."""
    from ..threads import THREAD_PIECES, on_threads

    m = x.shape[1 - axis]
    if workers <= 1 or m < 2:
        fn(x, n, axis=axis, norm=norm, out=out)
        return out
    cuts = [m * i // THREAD_PIECES for i in range(THREAD_PIECES + 1)]

    def piece(part: tuple[int, int]) -> None:
        sl = (slice(None), slice(*part)) if axis == 0 else (slice(*part), slice(None))
        fn(x[sl], n, axis=axis, norm=norm, out=out[sl])

    on_threads(piece, [(cuts[i], cuts[i + 1]) for i in range(THREAD_PIECES) if cuts[i] < cuts[i + 1]])
    return out


def _fft_args(mod: Any, workers: int, overwrite: bool = False) -> dict:
    if mod is np.fft:
        return {}
    return {"workers": workers, **({"overwrite_x": True} if overwrite else {})}


def kernel_spectrum(shape: tuple[int, int], k: FloatArray) -> KernelSpectrum:
    """The spectrum of ``k`` for :func:`convolve_spectrum` of maps of ``shape`` (ny, nx).

    The last one made is kept (read-only) and given again for the same shape and the same kernel bits."""
    key = (int(shape[0]), int(shape[1]), k.shape, k.dtype.str, k.tobytes())
    last = _LAST_SPECTRUM[0] if _LAST_SPECTRUM else None
    if last is not None and last[0] == key:
        return last[1]
    sy, sx = shape[0] + k.shape[0] - 1, shape[1] + k.shape[1] - 1
    fy, fx = next_fast_len_real(sy), next_fast_len_real(sx)
    w = _fft_workers(fy * fx)
    f = _fft_module(w)
    if f is np.fft and _NUMPY_FFT_OUT and k.dtype == np.float64:  # numpy's, on threads for a large map
        rows = _split_fft(np.fft.rfft, k, fx, 1, np.empty((k.shape[0], fx // 2 + 1), complex), workers=w)
        spec = _split_fft(np.fft.fft, rows, fy, 0, np.empty((fy, fx // 2 + 1), complex), workers=w)
    else:
        spec = f.fft(f.rfft(k, fx, axis=1, **_fft_args(f, w)), fy, axis=0, **_fft_args(f, w, True))
    spec.flags.writeable = False
    ks = KernelSpectrum((int(shape[0]), int(shape[1])), (int(k.shape[0]), int(k.shape[1])), fy, fx, spec)
    _LAST_SPECTRUM[:] = [(key, ks)]
    return ks


def convolve_spectrum(a: FloatArray, ks: KernelSpectrum) -> FloatArray:
    """:func:`convolve_same` of ``a`` with the kernel whose spectrum is ``ks`` (made for a's shape)."""
    with _convolved(a, ks) as full:
        return np.ascontiguousarray(full)


#: the largest FFT workspace (bytes) kept between two convolutions: a run's, a campaign worker's or a
#: benchmark's next map of the same shape then reuses pages already made present (on this machine a fresh
#: page's first touch costs 2-9 us: 3,000-6,000 of them for the 300 s pass's map, 10-20 ms)
FFT_KEEP_BYTES = 64 * 1024 * 1024

_FFT_SPARE: list = []  # [(shape key, (rows, spec, full))]: one spare workspace, taken under the lock
_FFT_LOCK = threading.Lock()


def _workspace(key: tuple[int, int, int, int], sizes: tuple[tuple, tuple, tuple]) -> tuple[np.ndarray, ...]:
    with _FFT_LOCK:
        if _FFT_SPARE and _FFT_SPARE[0][0] == key:
            return _FFT_SPARE.pop()[1]
    return (np.empty(sizes[0], complex), np.empty(sizes[1], complex), np.empty(sizes[2]))


def _give_back(key: tuple[int, int, int, int], bufs: tuple[np.ndarray, ...]) -> None:
    if sum(b.nbytes for b in bufs) <= FFT_KEEP_BYTES:
        with _FFT_LOCK:
            _FFT_SPARE[:] = [(key, bufs)]


@contextlib.contextmanager
def _convolved(a: FloatArray, ks: KernelSpectrum) -> Any:
    """The convolution of ``a`` with the kernel of ``ks``, cut to a's shape: a view into a workspace that
    is valid inside the block only (:func:`convolve_spectrum` copies it out)."""
    if tuple(a.shape) != ks.shape:
        raise ValueError(f"convolve_spectrum: a map of shape {a.shape}, the spectrum is for {ks.shape}")
    fy, fx = ks.fy, ks.fx
    w = _fft_workers(fy * fx)  # the 1-D transforms shared among threads: the same values
    f = _fft_module(w)
    oy, ox = (ks.kshape[0] - 1) // 2, (ks.kshape[1] - 1) // 2
    ny, nx = a.shape
    # rfft2 / irfft2 axis by axis, the way pocketfft does them (rows, then columns; back: columns, then rows,
    # the scale 1 / (fy fx) applied once at the end), without the rows that are zeros on the way in (the
    # padding) or not kept on the way out: the same values as irfft2(rfft2(a) * rfft2(k)) bit for bit
    # (tests/test_perf_sim4.py), about 20 % less work on a narrow map
    if f is not np.fft or not _NUMPY_FFT_OUT or a.dtype != np.float64 or ks.spec.dtype != np.complex128:
        spec = f.fft(f.rfft(a, fx, axis=1, **_fft_args(f, w)), fy, axis=0, **_fft_args(f, w, True))
        spec *= ks.spec
        rows = f.ifft(spec, axis=0, norm="forward", **_fft_args(f, w, True))[oy:oy + ny]
        full = f.irfft(rows, fx, axis=1, norm="forward", **_fft_args(f, w))
        full *= 1.0 / (fy * fx)
        yield full[:, ox:ox + nx]
        return
    # numpy.fft into a workspace (its out=: the same values), kept for the next map of this shape
    key = (ny, nx, fy, fx)
    fxh = fx // 2 + 1
    bufs = _workspace(key, ((ny, fxh), (fy, fxh), (ny, fx)))
    b_rows, b_spec, b_full = bufs
    _split_fft(np.fft.rfft, a, fx, 1, b_rows, workers=w)
    _split_fft(np.fft.fft, b_rows, fy, 0, b_spec, workers=w)
    b_spec *= ks.spec
    _split_fft(np.fft.ifft, b_spec, None, 0, b_spec, norm="forward", workers=w)
    _split_fft(np.fft.irfft, b_spec[oy:oy + ny], fx, 1, b_full, norm="forward", workers=w)
    b_full *= 1.0 / (fy * fx)
    try:
        yield b_full[:, ox:ox + nx]
    finally:
        _give_back(key, bufs)


def _numpy_fft_out() -> bool:
    """Whether numpy.fft's functions take ``out=`` (numpy 2.0 and later)."""
    import inspect

    try:
        return "out" in inspect.signature(np.fft.irfft).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False


_NUMPY_FFT_OUT = _numpy_fft_out()


def convolve_same_2d(a: FloatArray, k: FloatArray) -> FloatArray:
    """:func:`convolve_same` by ``scipy.fft.rfft2`` / ``irfft2`` on the whole padded grid (the reference)."""
    from scipy import fft as sfft

    sy, sx = a.shape[0] + k.shape[0] - 1, a.shape[1] + k.shape[1] - 1
    fy, fx = sfft.next_fast_len(sy, True), sfft.next_fast_len(sx, True)
    full = sfft.irfft2(sfft.rfft2(a, (fy, fx)) * sfft.rfft2(k, (fy, fx)), (fy, fx))[:sy, :sx]
    oy, ox = (k.shape[0] - 1) // 2, (k.shape[1] - 1) // 2
    return np.ascontiguousarray(full[oy:oy + a.shape[0], ox:ox + a.shape[1]])


def removal_map(samples: RemovalSamples, fp: Footprint, preston_mm2_n: float, cell_mm: float,
                max_cells: int = 4_000_000) -> RemovalMap:
    """Preston removal of all samples on a grid over their xy box grown by the footprint radius, by dwell.

    The samples' Preston load (Kp F v_rel dt) is accumulated on the map's cells (:func:`dwell_load`) and
    convolved with the footprint sampled on the same grid (:func:`footprint_kernel`, by FFT), so the cost
    grows with the map's cells and the number of samples, not with the footprint's cells per sample or the
    control rate.  It equals the step-by-step splat (:func:`removal_map_steps`, the reference) up to the
    bilinear sharing of each sample among its four cells: second order in cell / sigma for the Gaussian
    footprint, and a blur of one cell at the flat pad's rim (``tests/test_sim_removal.py`` states the
    tolerances).
    """
    return removal_map_on(map_plan(samples, fp, cell_mm, max_cells), samples, preston_mm2_n)


@dataclass(frozen=True)
class MapPlan:
    """What :func:`removal_map` takes from the samples' points alone: the grid's corner [mm], cell [mm] and
    shape (ny, nx), and the footprint's spectrum on it (:func:`kernel_spectrum`)."""

    origin_mm: np.ndarray
    cell_mm: float
    shape: tuple[int, int]
    kernel: KernelSpectrum


def map_plan(samples: "RemovalSamples | SamplePlan", fp: Footprint, cell_mm: float,
             max_cells: int = 4_000_000) -> MapPlan:
    """:func:`removal_map`'s grid and footprint spectrum for samples at ``samples.xy_mm``."""
    lo, cell, nx, ny = _map_grid(samples, fp, cell_mm, max_cells)
    return MapPlan(lo, cell, (ny, nx), kernel_spectrum((ny, nx), footprint_kernel(fp, cell)))


def removal_map_on(plan: MapPlan, samples: RemovalSamples, preston_mm2_n: float) -> RemovalMap:
    """:func:`removal_map` on a grid made beforehand (:func:`map_plan` of the same samples' points)."""
    lo, cell = plan.origin_mm, plan.cell_mm
    load = dwell_load(samples, preston_mm2_n, lo, cell, plan.shape)
    with _convolved(load, plan.kernel) as depth:
        um = np.maximum(depth, 0.0)  # the FFT's round-off around zero; removal is never negative
    um *= 1000.0
    return RemovalMap(um, (float(lo[0]), float(lo[1])), cell)


def removal_map_steps(samples: RemovalSamples, fp: Footprint, preston_mm2_n: float, cell_mm: float,
                      max_cells: int = 4_000_000) -> RemovalMap:
    """The reference: every sample's footprint splatted cell by cell (cost: samples x footprint cells)."""
    xy = samples.xy_mm
    lo, cell, nx, ny = _map_grid(samples, fp, cell_mm, max_cells)
    out = np.zeros((ny, nx))
    _splat_fn()(xy[:, 0].copy(), xy[:, 1].copy(), samples.force_n, samples.v_rel_mm_s, samples.dt_s, preston_mm2_n,
           fp.code, fp.sigma_mm, fp.radius_mm, float(lo[0]), float(lo[1]), cell, out)
    return RemovalMap(out * 1000.0, (float(lo[0]), float(lo[1])), cell)


def removal_along_path(rmap: RemovalMap, xy_mm: FloatArray, s_mm: FloatArray, margin_mm: float) -> FloatArray:
    """Removal depth [um] at the path points, leaving out ``margin_mm`` of run-in and run-out."""
    if len(s_mm) == 0:
        return np.zeros(0)
    keep = (s_mm >= s_mm[0] + margin_mm) & (s_mm <= s_mm[-1] - margin_mm)
    if keep.sum() < 2:
        keep = np.ones_like(s_mm, dtype=bool)
    return rmap.at(xy_mm[keep, :2])
