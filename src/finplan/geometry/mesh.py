"""Triangle-mesh surfaces (STL, PLY, OBJ, OFF via trimesh) with projection by ray casting.

Points are put on a mesh by casting rays along a known direction (default
-z) and taking the first hit; this is exact (the hit lies on a triangle) and,
with ``embreex`` installed, about 50x faster than trimesh's own ray engine
(NOTES.md).  ``closest_point`` is avoided: it is slow and sometimes wrong.

Large casts along an axis (a plan's rays) go through a compiled grid of the
triangles' projections first (:class:`_AxisCaster`), which answers only the
rays whose first hit embree's float32 arithmetic cannot decide otherwise and
hands the rest (about 2 % on the die) to embree: the same triangle ids, so
the same points, at about a third of embree's cost a ray.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._types import FloatArray, IntArray
from ..errors import FileInputError, ProjectionError, SurfaceError
from .base import MAX_COORD_MM, Surface, SurfaceSample

MESH_SUFFIXES = (".stl", ".ply", ".obj", ".off")

# columns of MeshSurface._face_rows(): v0 (3), e0 (3), e1 (3), d00 d01 d11 1/det, corner normals (9),
# face normal (3), face normal . ray direction
_V0, _E0, _E1, _D00, _N0, _FN, _ND = 0, 3, 6, 9, 13, 22, 25
#: rays per block in MeshSurface._hits: 4,096 x 26 gathered terms (850 kB) stay in the L2 cache
_BLOCK = 4096

try:  # the optional compiled hits and rays (setup.py builds them where a C compiler is found): the same bits
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None
#: the column offsets of :meth:`MeshSurface._face_rows` as the compiled hits read them
_OFFSETS = np.array([_V0, _E0, _E1, _D00, _N0, _FN, _ND], dtype=np.int64)
# MAX_COORD_MM (geometry.base) bounds mesh vertices too: trimesh merges vertices by rounding them to
# int64 at 1e8 steps per unit, which overflows from about 9e10, so beyond the bound a mesh is refused
# before any processing rather than silently merged into the wrong shape


class MeshSurface(Surface):
    """A triangle mesh.

    ``evaluate(u, v)`` maps (u, v) in [0, 1]^2 linearly onto the xy box of the
    mesh's bounds and projects along -z; :meth:`project` takes any points and
    direction.  Normals are oriented against the ray (towards the side the
    tool comes from), which for a closed mesh is its outward side.
    """

    kind = "mesh"

    def __init__(self, mesh: Any, *, source: str = "") -> None:
        self.source = source
        self._mesh = mesh
        v = np.asarray(mesh.vertices, dtype=float)
        f = np.asarray(mesh.faces)
        if f.size == 0 or v.size == 0:
            raise SurfaceError(f"{source or 'mesh'}: holds no triangles (empty or corrupt file)")
        check_vertices(v, source or "mesh")
        self._area = float(mesh.area)
        if self._area <= 0.0:
            raise SurfaceError(f"{source or 'mesh'}: all triangles are degenerate (zero area)")
        self._vertices = v
        self._tri = np.asarray(mesh.triangles, dtype=float)
        self._face_n = np.asarray(mesh.face_normals, dtype=float)
        self._vert_n = np.asarray(mesh.vertex_normals, dtype=float)
        self._faces = f
        self._bounds = np.asarray(mesh.bounds, dtype=float)
        self._scale = float(mesh.scale)  # trimesh's "scale" (the bounds' diagonal), which sets embree's
        self._watertight: bool | None = None  # asked of trimesh when first needed
        self._embree: Any = None  # our own embree scene (a surface read from the cache, which has no trimesh)
        self._rows: FloatArray | None = None  # per-face terms of the hit and normal, built on first use
        self._rows_dir: bytes | None = None  # the ray direction of their n . d column

    @property
    def mesh(self) -> Any:
        """The ``trimesh.Trimesh`` (of a surface read from the cache: built on first use, which imports
        trimesh, about 0.5 s; projection does not need it where embreex is installed)."""
        if self._mesh is None:
            import trimesh

            self._mesh = trimesh.Trimesh(self._vertices, self._faces, face_normals=self._face_n,
                                         vertex_normals=self._vert_n, process=False, validate=False)
        return self._mesh

    @classmethod
    def load(cls, path: str | Path, *, cache: bool = True) -> "MeshSurface":
        """Read an STL, PLY, OBJ or OFF file.

        The processed mesh (merged vertices, faces, face and vertex normals, the
        per-face table) is kept in the user's cache directory (:func:`mesh_cache_dir`),
        keyed by the file's content hash, size and modification time; a later load
        of the same file reads it back instead of processing the file again, with
        the same arrays bit for bit.  A cache entry that cannot be read is ignored
        and rebuilt; ``cache=False`` (or ``FINPLAN_NO_CACHE=1``) bypasses it.
        """
        p = Path(path)
        if not p.is_file():
            raise FileInputError(f"{p}: surface file not found")
        if p.stat().st_size == 0:
            raise SurfaceError(f"{p}: empty file, expected a {p.suffix[1:].upper()} mesh")
        entry = _cache_entry(p) if cache and not os.environ.get("FINPLAN_NO_CACHE") else None
        if entry is not None:
            cached = _read_cache(entry)
            if cached is not None:
                return cls._from_arrays(cached, source=str(p))
        mesh = cls._read_mesh(p)
        surface = cls(mesh, source=str(p))
        if entry is not None:
            _write_cache(entry, surface)
        return surface

    @staticmethod
    def _read_mesh(p: Path) -> Any:
        """The processed trimesh of a file, its vertices checked as read, before trimesh's processing.

        trimesh's processing drops faces with non-finite vertices and merges
        vertices by rounding them to int64, so the file's own vertices are
        checked first (:func:`check_vertices`: finite, within :data:`MAX_COORD_MM`),
        then processed exactly as ``trimesh.load(..., process=True)`` would.
        Reading an unprocessed mesh may compute with its bad values, which is
        why numpy's floating-point warnings are silenced there.
        """
        import trimesh

        try:
            with np.errstate(all="ignore"):
                mesh = trimesh.load(str(p), force="mesh", process=False)
        except Exception as exc:  # trimesh raises many kinds on corrupt files
            raise SurfaceError(f"{p}: not a readable {p.suffix[1:].upper()} mesh ({type(exc).__name__}: "
                               f"{str(exc).splitlines()[0] if str(exc) else 'corrupt'})") from None
        if not hasattr(mesh, "faces") or len(getattr(mesh, "faces", [])) == 0:
            raise SurfaceError(f"{p}: holds no triangles (empty or corrupt {p.suffix[1:].upper()} file)")
        check_vertices(np.asarray(mesh.vertices, dtype=float), str(p))
        mesh.process()
        return mesh

    @classmethod
    def _from_arrays(cls, arrays: dict[str, np.ndarray], *, source: str) -> "MeshSurface":
        """A surface from the arrays of a cache entry (:data:`_CACHE_ARRAYS`), nothing recomputed and
        trimesh not imported (until :attr:`mesh` is asked for)."""
        surface = cls.__new__(cls)
        surface.source = source
        surface._mesh = None
        v = np.asarray(arrays["vertices"], dtype=float)
        check_vertices(v, source or "mesh")
        surface._area = float(arrays["area"])
        if not surface._area > 0.0:
            raise SurfaceError(f"{source or 'mesh'}: all triangles are degenerate (zero area)")
        surface._vertices = v
        surface._faces = np.asarray(arrays["faces"])
        surface._tri = v.view(np.ndarray)[surface._faces]  # trimesh's Trimesh.triangles
        surface._face_n = np.asarray(arrays["face_normals"], dtype=float)
        surface._vert_n = np.asarray(arrays["vertex_normals"], dtype=float)
        surface._bounds = np.asarray(arrays["bounds"], dtype=float)
        surface._scale = float(arrays["scale"])
        surface._watertight = bool(arrays["watertight"])
        surface._embree = None
        surface._rows = np.array(arrays["rows"], dtype=float, order="C")
        surface._rows_dir = None
        return surface

    def _own_embree(self) -> Any:
        """The embree scene of a surface read from the cache (no trimesh), or None without embreex."""
        if self._embree is None:
            try:
                self._embree = _EmbreeScene(self._vertices, self._faces, self._scale)
            except ImportError:  # no embreex: trimesh's own ray engine, through self.mesh
                self._embree = False
        return self._embree or None

    # -- projection ------------------------------------------------------------------

    def project(self, points_mm: Any, direction: Any = (0.0, 0.0, -1.0), *, normal: str = "vertex",
                strict: bool = True) -> SurfaceSample:
        """Project points onto the mesh along ``direction``.

        Parameters
        ----------
        points_mm : (n, 2) or (n, 3) float - points [mm]; (n, 2) are xy positions
            (for a direction along z) or are given z at the top of the bounds.
        direction : (3,) float - ray direction (normalised here).
        normal : "vertex" (barycentric interpolation of vertex normals) or "face".
        strict : raise :class:`ProjectionError` naming the first point whose ray misses.

        Returns
        -------
        SurfaceSample with points/normals of shape (n, 3) and the hit mask (n,).
        """
        pts = np.asarray(points_mm, dtype=float)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3):
            raise ProjectionError(f"points to project must have shape (n, 2) or (n, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ProjectionError("points to project must be finite")
        d = np.asarray(direction, dtype=float)
        dn = np.linalg.norm(d)
        if d.shape != (3,) or not np.isfinite(dn) or dn == 0:
            raise ProjectionError(f"projection direction must be a non-zero 3-vector, got {direction}")
        d = d / dn
        if normal not in ("vertex", "face"):
            raise ProjectionError(f"normal must be 'vertex' or 'face', got {normal!r}")
        lo, hi = self.bounds_mm
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.full(len(pts), hi[2])])
        centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)) + 1.0
        # start every ray outside the box, behind the point along -d
        back = np.abs((pts - centre) @ d) + diag
        origins = pts - back[:, None] * d
        n = len(pts)
        tri = self._first_hits(origins, d)
        hit = tri >= 0
        if hit.all():  # the usual case: the hits are the output, no scatter
            out_p, out_n = self._hits(tri, origins, d, normal)
        else:
            rays = np.flatnonzero(hit)
            out_p = np.full((n, 3), np.nan)
            out_n = np.full((n, 3), np.nan)
            out_p[rays], out_n[rays] = self._hits(tri[rays], origins[rays], d, normal)
            if strict:
                i = int(np.argmin(hit))
                raise ProjectionError(f"{self.source or 'mesh'}: point {i} at {np.round(pts[i], 4).tolist()} mm: "
                                      f"the ray along {np.round(d, 4).tolist()} misses the mesh")
        return SurfaceSample(out_p, out_n, hit, tri)

    #: chart points from which :meth:`project_plane` takes its compiled path
    PLANE_MIN_POINTS = 10_000
    #: (rays, rays handed to embree) of the last cast through the compiled caster (:class:`_AxisCaster`)
    _cast_stats: tuple[int, int] | None = None

    def project_plane(self, chart_mm: FloatArray, e1: FloatArray, e2: FloatArray, direction: Any, normal: str,
                      strict: bool) -> SurfaceSample | None:
        """``project(a e1 + b e2 for the (n, 2) chart points (a, b), direction, normal, strict)``, the points
        and rays made by one compiled pass, where the direction lies along an axis and every ray hits: the
        same bits (tests/test_perf_path4.py).  None where :meth:`project` must answer (no compiled pass, few
        points, another direction, a bad argument, a miss)."""
        c = np.asarray(chart_mm)
        if _fg is None or c.dtype != np.float64 or c.ndim != 2 or c.shape[1] != 2 or len(c) < self.PLANE_MIN_POINTS:
            return None
        d = np.asarray(direction, dtype=float)
        if d.shape != (3,) or normal not in ("vertex", "face"):
            return None
        dn = np.linalg.norm(d)
        if not np.isfinite(dn) or dn == 0:
            return None
        d = d / dn
        nz = np.flatnonzero(d)
        if len(nz) != 1 or abs(float(d[nz[0]])) != 1.0:
            return None
        lo, hi = self.bounds_mm
        centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)) + 1.0
        origins = np.empty((len(c), 3))
        cc, ctr = np.ascontiguousarray(c), np.ascontiguousarray(centre, dtype=float)
        e1c, e2c = np.ascontiguousarray(e1, dtype=float), np.ascontiguousarray(e2, dtype=float)
        ok: list[int] = []  # by pieces of rows, on two threads where allowed (rows are independent)
        _split_rows(lambda a, b: ok.append(_fg.plane_rays(cc[a:b], e1c, e2c, ctr, int(nz[0]), diag, d, origins[a:b])),
                    len(c))
        if not all(ok):
            return None
        tri = self._first_hits(origins, d)
        hit = tri >= 0
        if not hit.all():
            return None
        out_p, out_n = self._hits(tri, origins, d, normal)
        return SurfaceSample(out_p, out_n, hit, tri)

    def _first_hits(self, origins: FloatArray, d: FloatArray) -> IntArray:
        """(n,) int64 - the first triangle hit by each ray ``origins + t d`` (t > 0), -1 for a miss.

        With embreex the scene trimesh builds is queried directly: one call,
        without the per-call copies and normalisations of ``intersects_id``
        (about a sixth of the cast's time), and with the same float32 rays, so the
        same triangles.  Other engines go through ``intersects_id``.
        """
        n = len(origins)
        tri = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return tri
        scene = self._own_embree() if self._mesh is None else None
        ray = None
        if scene is None:
            ray = self.mesh.ray
            scene = getattr(ray, "_scene", None) if type(ray).__module__.endswith("ray_pyembree") else None
        if scene is not None and hasattr(scene, "run"):
            # trimesh unitizes each (n, 3) row this way; one row gives the same bits
            du = unitize_rows(d[None, :])
            caster = self._caster(scene, d, build=n >= CAST_BUILD_RAYS) if n >= CAST_MIN_RAYS else None
            if caster is None:
                return np.asarray(scene.run(origins, np.broadcast_to(du, (n, 3))), dtype=np.int64)
            tri, unsure = caster.cast(origins)
            self._cast_stats = (n, unsure)
            if unsure:  # embree itself where the compiled answer is not certain
                rays = np.flatnonzero(tri < 0)
                tri[rays] = scene.run(origins[rays], np.broadcast_to(du, (len(rays), 3)))
            return tri
        idx_tri, idx_ray = ray.intersects_id(origins, np.broadcast_to(d, (n, 3)), multiple_hits=False,
                                             return_locations=False)
        idx_tri, idx_ray = np.asarray(idx_tri, np.int64), np.asarray(idx_ray, np.int64)
        if len(idx_ray) > 1 and not np.all(np.diff(idx_ray) > 0):
            # keep the first hit along each ray (engines may return more than one)
            t = self._ray_t(idx_tri, origins[idx_ray], d)
            order = np.lexsort((t, idx_ray))
            first = order[np.r_[True, np.diff(idx_ray[order]) != 0]]
            idx_ray, idx_tri = idx_ray[first], idx_tri[first]
        tri[idx_ray] = idx_tri
        return tri

    def _caster(self, scene: Any, d: FloatArray, build: bool = True) -> "_AxisCaster | None":
        """The compiled caster of rays along ``d`` (an axis, +-1) for embree's ``scene`` (its scaled frame), built
        once per direction (where ``build``) and kept; None where ``d`` is not along an axis, without the
        compiled module, where the mesh does not suit it, or not built yet (embree then casts every ray)."""
        nz = np.flatnonzero(d)
        origin, scale = getattr(scene, "origin", None), getattr(scene, "scale", None)
        if _fg is None or not hasattr(_fg, "axis_grid") or len(nz) != 1 or abs(float(d[nz[0]])) != 1.0 \
                or origin is None or scale is None:
            return None
        key = (int(nz[0]), float(d[nz[0]]), np.asarray(origin, dtype=np.float64).tobytes(), float(scale))
        cache = getattr(self, "_casters", None)
        if cache is None:
            cache = self._casters = {}
        pending = getattr(self, "_cast_pending", {}).get(key)
        if pending is not None and (build or not pending.is_alive()):  # built on a helper thread: wait for it
            pending.join()
            self._cast_pending.pop(key, None)
        if key not in cache:
            if not build:
                return None
            cache[key] = self._build_caster(key)
        return cache[key]

    def _build_caster(self, key: tuple[int, float, bytes, float]) -> "_AxisCaster | None":
        try:
            return _AxisCaster(self._vertices, self._faces, np.frombuffer(key[2], dtype=np.float64).copy(), key[3],
                               key[0], key[1])
        except ValueError:  # a mesh the caster does not suit: embree casts every ray
            return None

    def prepare_cast(self, direction: Any, rays: int) -> None:
        """Start building the compiled caster of rays along ``direction`` (an axis) on a helper thread, where
        one is allowed and a plan is about to cast ``rays`` rays in one go, as many as repay it
        (:data:`CAST_BUILD_RAYS`): it is then ready, or nearly, when that cast needs it, instead of being built
        then.  Casts before it is ready go to embree; the ids are the same either way.  A no-op otherwise."""
        d = np.asarray(direction, dtype=float)
        if _fg is None or not hasattr(_fg, "axis_grid") or d.shape != (3,) or rays < CAST_BUILD_RAYS:
            return
        nz = np.flatnonzero(d)
        if len(nz) != 1 or abs(float(d[nz[0]])) == 0.0:
            return
        from ..threads import helper_allowed

        if not helper_allowed():
            return
        # the frame embree's scene uses (_EmbreeScene and trimesh's ray_pyembree alike): the key _caster will ask
        origin = np.array(self._vertices, dtype=np.float64).min(axis=0)
        scale = float(100.0 / self._scale if self._scale >= _TRIMESH_TOL_ZERO else 100.0)
        key = (int(nz[0]), 1.0 if d[nz[0]] > 0 else -1.0, origin.tobytes(), scale)
        cache = getattr(self, "_casters", None)
        if cache is None:
            cache = self._casters = {}
        pending = getattr(self, "_cast_pending", None)
        if pending is None:
            pending = self._cast_pending = {}
        if key in cache or key in pending:
            return
        import threading

        def run() -> None:
            built = self._build_caster(key)
            cache.setdefault(key, built)

        t = threading.Thread(target=run, name="finplan-caster", daemon=True)
        pending[key] = t
        t.start()

    def _ray_t(self, tri: IntArray, o: FloatArray, d: FloatArray) -> FloatArray:
        """(m,) ray parameter of the hit on the plane of triangle ``tri`` from ``o`` (m, 3) along ``d`` [mm]."""
        g = self._face_rows(d).take(tri, axis=0)
        return self._plane_t(g, o)

    @staticmethod
    def _plane_t(g: FloatArray, o: FloatArray) -> FloatArray:
        # (o + t d - v0) . n = 0, the dot product summed (x + z) + y as einsum("ij,ij->i")
        # sums it, so that the hits keep the bits of the plain (n, 3) formulas
        num = ((g[:, _V0] - o[:, 0]) * g[:, _FN] + (g[:, _V0 + 2] - o[:, 2]) * g[:, _FN + 2]) \
            + (g[:, _V0 + 1] - o[:, 1]) * g[:, _FN + 1]
        return num / g[:, _ND]

    def _hits(self, tri: IntArray, o: FloatArray, d: FloatArray, normal: str) -> tuple[FloatArray, FloatArray]:
        """Hit points and oriented normals of rays ``o`` (m, 3) + t ``d`` on triangles ``tri`` (m,).

        Returns
        -------
        points_mm : (m, 3) float - the hits on the triangles' planes [mm].
        normals : (m, 3) float - unit normals [-], interpolated from the corners
            (``normal="vertex"``) or the face's, turned against ``d``.

        The per-face terms are gathered row by row (one cache line or three per
        hit, not the whole table) in blocks that stay in the L2 cache, where
        the column arithmetic is cheap; on all 65,536 rows at once every column
        pass would stream the gather from memory again.  Every sum keeps the
        order of the numpy reductions it replaces (``sum(1)`` and ``norm`` left
        to right, ``einsum("ij,ij->i")`` as (x + z) + y), so results are
        bit-identical to the plain (n, 3) formulas.
        """
        table = self._face_rows(d)
        m = len(tri)
        pts = np.empty((m, 3))
        nrm = np.empty((m, 3))
        if _fg is not None and table.flags.c_contiguous and table.dtype == np.float64:
            # the same arithmetic row by row, compiled (tests/test_perf_path4.py compares the bits), in two
            # halves on two threads where the process may use two CPUs
            args = (table, table.shape[1], np.ascontiguousarray(tri, dtype=np.int64),
                    np.ascontiguousarray(o, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64),
                    normal != "face", _OFFSETS)
            _split_rows(lambda a, b: _fg.mesh_hits(*args, a, b, pts, nrm), m)
            return pts, nrm
        for a in range(0, m, _BLOCK):
            b = min(a + _BLOCK, m)
            g = table.take(tri[a:b], axis=0)
            ob = o[a:b]
            t = self._plane_t(g, ob)
            px, py, pz = ob[:, 0] + t * d[0], ob[:, 1] + t * d[1], ob[:, 2] + t * d[2]
            if normal == "face":
                nx, ny, nz = g[:, _FN], g[:, _FN + 1], g[:, _FN + 2]
            else:
                # barycentric coordinates of the hit (Ericson, Real-Time Collision Detection 3.4)
                ex, ey, ez = px - g[:, _V0], py - g[:, _V0 + 1], pz - g[:, _V0 + 2]
                d20 = (ex * g[:, _E0] + ey * g[:, _E0 + 1]) + ez * g[:, _E0 + 2]
                d21 = (ex * g[:, _E1] + ey * g[:, _E1 + 1]) + ez * g[:, _E1 + 2]
                d00, d01, d11, inv = g[:, _D00], g[:, _D00 + 1], g[:, _D00 + 2], g[:, _D00 + 3]
                b1 = (d11 * d20 - d01 * d21) * inv
                b2 = (d00 * d21 - d01 * d20) * inv
                b0 = (1.0 - b1) - b2
                nx = (b0 * g[:, _N0] + b1 * g[:, _N0 + 3]) + b2 * g[:, _N0 + 6]
                ny = (b0 * g[:, _N0 + 1] + b1 * g[:, _N0 + 4]) + b2 * g[:, _N0 + 7]
                nz = (b0 * g[:, _N0 + 2] + b1 * g[:, _N0 + 5]) + b2 * g[:, _N0 + 8]
                ln = np.sqrt((nx * nx + ny * ny) + nz * nz)
                nx, ny, nz = nx / ln, ny / ln, nz / ln
            # against the ray: times -1 where the normal goes along it (exact)
            sign = np.where(((nx * d[0] + nz * d[2]) + ny * d[1]) > 0, -1.0, 1.0)
            pts[a:b, 0], pts[a:b, 1], pts[a:b, 2] = px, py, pz
            nrm[a:b, 0], nrm[a:b, 1], nrm[a:b, 2] = nx * sign, ny * sign, nz * sign
        return pts, nrm

    def _face_rows(self, d: FloatArray) -> FloatArray:
        """(F, 26) per-face terms: v0, e0, e1, d00, d01, d11, 1/det, the corner normals, the face normal, n . d.

        Column offsets are ``_V0``, ``_E0``, ``_E1``, ``_D00``, ``_N0``, ``_FN``
        and ``_ND``; the last column is refreshed when the ray direction changes.
        """
        if self._rows is None:
            tri = self._tri
            rows = np.empty((len(tri), _ND + 1))
            v0, e0, e1 = rows[:, _V0:_V0 + 3], rows[:, _E0:_E0 + 3], rows[:, _E1:_E1 + 3]
            v0[:] = tri[:, 0]
            np.subtract(tri[:, 1], v0, out=e0)
            np.subtract(tri[:, 2], v0, out=e1)
            # the same expressions as the (F, 3) formulas, written into the table's columns
            rows[:, _D00] = (e0 * e0).sum(1)
            rows[:, _D00 + 1] = (e0 * e1).sum(1)
            rows[:, _D00 + 2] = (e1 * e1).sum(1)
            with np.errstate(divide="ignore"):
                np.divide(1.0, rows[:, _D00] * rows[:, _D00 + 2] - rows[:, _D00 + 1] * rows[:, _D00 + 1],
                          out=rows[:, _D00 + 3])
            rows[:, _N0:_N0 + 9] = self._vert_n[self._faces].reshape(-1, 9)
            rows[:, _FN:_FN + 3] = self._face_n
            rows[:, _ND] = 0.0
            self._rows = rows
        key = d.tobytes()
        if self._rows_dir != key:
            self._rows[:, _ND] = self._face_n @ d
            self._rows_dir = key
        return self._rows

    def barycentric(self, tri: Any, points: FloatArray) -> FloatArray:
        """(m, 3) barycentric coordinates of ``points`` (m, 3) in the triangles ``tri`` (m,)."""
        tri = np.asarray(tri, dtype=np.int64)
        g = (self._rows if self._rows is not None else self._face_rows(np.array([0.0, 0.0, -1.0]))).take(tri, axis=0)
        v0, e0, e1 = g[:, _V0:_V0 + 3], g[:, _E0:_E0 + 3], g[:, _E1:_E1 + 3]
        d00, d01, d11, inv = g[:, _D00], g[:, _D00 + 1], g[:, _D00 + 2], g[:, _D00 + 3]
        ep = np.asarray(points, dtype=float) - v0
        d20, d21 = (ep * e0).sum(1), (ep * e1).sum(1)
        b1 = (d11 * d20 - d01 * d21) * inv
        b2 = (d00 * d21 - d01 * d20) * inv
        return np.column_stack([1.0 - b1 - b2, b1, b2])

    def evaluate(self, u: Any, v: Any) -> SurfaceSample:
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        u, v = np.broadcast_arrays(u, v)
        lo, hi = self.bounds_mm
        xy = np.column_stack([lo[0] + u.ravel() * (hi[0] - lo[0]), lo[1] + v.ravel() * (hi[1] - lo[1])])
        s = self.project(xy, strict=False)
        shape = u.shape
        return SurfaceSample(s.points_mm.reshape(shape + (3,)), s.normals.reshape(shape + (3,)),
                             s.hit.reshape(shape), s.face.reshape(shape))

    # -- properties ------------------------------------------------------------------

    @property
    def bounds_mm(self) -> FloatArray:
        return self._bounds.copy()

    @property
    def area_mm2(self) -> float:
        return self._area

    @property
    def watertight(self) -> bool:
        if self._watertight is None:
            self._watertight = bool(self.mesh.is_watertight)
        return self._watertight

    def info(self) -> dict[str, Any]:
        engine = "ray_pyembree" if self._mesh is None and self._own_embree() is not None else \
            type(self.mesh.ray).__module__.rsplit(".", 1)[-1]
        return {
            "kind": self.kind,
            "source": self.source,
            "bounds_mm": (self.bounds_mm.round(6) + 0.0).tolist(),
            "area_mm2": round(self.area_mm2, 6),
            "faces": int(len(self._faces)),
            "vertices": int(len(self._vertices)),
            "watertight": self.watertight,
            "ray_engine": engine,
        }


#: rows from which the compiled hits run on two threads
THREAD_MIN_ROWS = 50_000
def _split_rows(fn: Any, m: int) -> None:
    """``fn(0, m)``, or ``fn(a, b)`` over pieces of the rows on this thread and a helper thread where there are
    :data:`THREAD_MIN_ROWS` or more and one is allowed (:mod:`finplan.threads`; ``fn`` releases the GIL, the
    pieces share no output)."""
    from ..threads import on_threads, row_pieces

    on_threads(lambda piece: fn(*piece), row_pieces(m, THREAD_MIN_ROWS))


#: rays from which MeshSurface._first_hits casts rays along an axis through the compiled grid (:class:`_AxisCaster`),
#: once it is built, and rays of one cast from which it is built (its build, about 5 ms for the 28,800-face die,
#: costs what it saves on some 60,000 rays: a smaller plan leaves every ray to embree, as before)
CAST_MIN_RAYS = 1_024
CAST_BUILD_RAYS = 60_000
#: the compiled caster's error factors (see :class:`_AxisCaster`): edge tests (rounding, arithmetic), embree's t
_K_DELTA, _K_EPS, _K_T = 32.0, 8.0, 64.0
#: at most this many triangles outside the grid (tested by every ray); more, and embree answers alone
_BAD_MAX = 64


class _AxisCaster:
    """The first hits of rays along one axis direction, where they are certain to be embree's.

    Rays along an axis from outside the box hit the triangle whose projection covers the ray, the nearest
    along it.  The triangles' projections (in embree's scaled coordinates: ``(x - origin) * scale``, which
    embree gets rounded to float32) are binned in a 2-D grid; per ray the compiled pass
    (``_fastgeom.axis_cast``) tests its cell's triangles in float64 and answers only where embree's float32
    arithmetic cannot answer otherwise: the ray lies inside one triangle's projection, and outside every
    other's, by more than a bound on how far embree's edge tests can differ (the float32 rounding of the
    corners and the ray, at most ``delta`` each, and the arithmetic, ``eps32`` times the squared distances;
    factors :data:`_K_DELTA`, :data:`_K_EPS`), and that triangle's depth interval lies strictly before
    every other candidate's (rounding, hits outside the corners, and embree's t, factor :data:`_K_T`).  A
    triangle too thin for those bounds (a wall seen edge-on) makes its rays uncertain; one whose three
    float32 corners share a lateral coordinate is never hit (embree's denominator is exactly zero).  Every
    uncertain ray (near an edge or a corner, near-equal depths, a miss, outside the grid) is cast by embree
    itself, so the ids are embree's (tests/test_perf_path6.py).

    A triangle is binned into the cells its lateral box, grown by its margin, meets (less those beyond one of
    its edge lines by more than the margin), after a check that farther away its edge functions are robustly
    mixed everywhere in the grid (the bound grows with the distance, so this is checked at both ends of the
    range of distances: the margin of the edge functions is concave in it); a triangle failing the check for
    every margin tried is tested by every ray (at most :data:`_BAD_MAX`, or the caster is not built: a mesh
    seen edge-on, such as a height field along x or y).  Built once per surface and direction (about 5 ms for
    the 28,800-face die) and kept on the surface.
    """

    #: grid cells per (live) triangle
    CELLS_PER_TRIANGLE = 4.0

    def __init__(self, vertices: FloatArray, faces: IntArray, origin: FloatArray, scale: float, axis: int,
                 sign: float) -> None:
        la, lb = [k for k in range(3) if k != axis]
        vs = np.ascontiguousarray((np.asarray(vertices, dtype=np.float64) - origin) * scale)  # embree's, in float64
        f = np.ascontiguousarray(faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError("no triangle to bin")
        lo, hi = vs.min(axis=0)[[la, lb]], vs.max(axis=0)[[la, lb]]  # the corners' box (or a larger one)
        ext = float(np.max(hi - lo))
        if not ext > 0.0:
            raise ValueError("no extent to bin")
        # cells: about CELLS_PER_TRIANGLE per triangle; a triangle's box grows by its margin, the smallest of
        # a sixteenth of a cell to 16 cells that passes the bin check (axis_grid); the bounds below hold in a
        # grid grown by the largest margin tried, so in the one axis_grid makes
        cell = float(np.sqrt(np.prod(np.maximum(hi - lo, ext / 64.0)) / (self.CELLS_PER_TRIANGLE * len(f))))
        m0, nsteps = cell / 16.0, 9
        pad = 2.0 * m0 * 2.0 ** (nsteps - 1) + cell
        span = (hi - lo) + 2.0 * pad + cell
        vmax = float(np.max(np.abs(np.concatenate([lo - pad, lo - pad + span]))))  # every ray answered is there
        delta = 2.0 ** -23 * vmax  # float32 rounding of a lateral coordinate (a corner or a ray), at most
        vmax3 = float(np.max(np.abs(vs)))
        p = np.array([axis, la, lb, sign, delta, _K_DELTA, _K_EPS, cell, float(np.hypot(*span)), vmax, m0, nsteps,
                      lo[0], lo[1], hi[0], hi[1]], dtype=np.float64)
        tab, starts, tris, bad, g0a, g0b, na, nb = _fg.axis_grid(vs, f, p)
        self.bad = np.frombuffer(bad, dtype=np.float64).reshape(-1, 8)  # id, corners, own error
        if len(self.bad) > _BAD_MAX:
            raise ValueError("too many triangles outside the grid")
        self.tab = np.frombuffer(tab, dtype=np.float64).reshape(len(f), 16)
        self.cell_start = np.frombuffer(starts, dtype=np.int32)
        self.cell_tri = np.frombuffer(tris, dtype=np.int32)
        if len(self.cell_tri) == 0:
            raise ValueError("no triangle to bin")
        # |corner - ray origin| <= the sum of their coordinates' magnitudes: |s of the ray| + this
        cfix = 3.0 * vmax3 + 2.0 * vmax
        self.grid = np.array([g0a, g0b, 1.0 / cell, float(na), float(nb), 2.0 ** -23 * vmax3, cfix, _K_T, delta,
                              _K_DELTA, _K_EPS])
        self.axes = np.array([axis, la, lb, int(sign)], dtype=np.int64)
        self.origin = np.ascontiguousarray(origin, dtype=np.float64)
        self.scale = float(scale)

    def cast(self, origins: FloatArray) -> tuple[IntArray, int]:
        """(n,) int64 first hits where certain, -1 elsewhere, and how many are uncertain."""
        o = np.ascontiguousarray(origins, dtype=np.float64)
        out = np.empty(len(o), dtype=np.int64)
        unsure = [0]

        def piece(a: int, b: int) -> None:
            unsure.append(_fg.axis_cast(self.tab, self.cell_start, self.cell_tri, self.bad, self.grid, o,
                                        self.origin, self.scale, self.axes, a, b, out))

        _split_rows(piece, len(o))
        return out, int(sum(unsure))


def unitize_rows(vectors: FloatArray) -> FloatArray:
    """(n, m) rows divided by their lengths exactly as ``trimesh.util.unitize`` does (the same bits):
    the norm as ``sqrt(dot(v * v, ones))``, its reciprocal, then a product (rows of zero length kept)."""
    norm = np.sqrt(np.dot(vectors * vectors, [1.0] * vectors.shape[1]))
    valid = norm > _TRIMESH_TOL_ZERO
    norm[valid] **= -1
    return vectors * norm.reshape((-1, 1))


#: trimesh.constants.tol.zero, below which trimesh treats a length as zero
_TRIMESH_TOL_ZERO = np.finfo(np.float64).resolution * 100


class _EmbreeScene:
    """An embree scene of a mesh's triangles as trimesh's ``ray_pyembree`` builds it: the vertices moved
    to the box's corner and scaled by 100 / (the bounds' diagonal) in float64, then cast to float32;
    rays moved and scaled the same way.  The same scene, so the same first hits, without importing
    trimesh (about 0.5 s of every command on a mesh read from the cache)."""

    def __init__(self, vertices: FloatArray, faces: IntArray, scale: float) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        scaled = np.array(vertices, dtype=np.float64)
        self.origin = scaled.min(axis=0)
        self.scale = float(100.0 / scale if scale >= _TRIMESH_TOL_ZERO else 100.0)
        scaled = (scaled - self.origin) * self.scale
        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=self.scene, vertices=scaled.astype(np.float32), indices=np.asarray(faces).astype(np.int32))

    def run(self, origins: FloatArray, directions: FloatArray) -> Any:
        if _fg is not None:  # ((o - origin) * scale) rounded to float32, compiled: the same bits
            o = np.ascontiguousarray(origins, dtype=np.float64)
            scaled = np.empty(o.shape, dtype=np.float32)
            _fg.embree_rays(o, np.ascontiguousarray(self.origin, dtype=np.float64), self.scale, 0, len(o), scaled)
            return self.scene.run(scaled, directions.astype(np.float32))
        scaled = (np.array(origins, dtype=np.float64) - self.origin) * self.scale
        return self.scene.run(scaled.astype(np.float32), directions.astype(np.float32))


def check_vertices(v: FloatArray, source: str) -> None:
    """Refuse vertices (n, 3) [mm] that are not finite or lie beyond :data:`MAX_COORD_MM`.

    Raises
    ------
    SurfaceError
        naming the first bad vertex (its index in ``v``, for an STL as read:
        three per face, in the file's order) and its coordinates.
    """
    finite = np.isfinite(v)
    if not finite.all():
        i = int(np.argwhere(~finite)[0, 0])
        raise SurfaceError(f"{source}: vertex {i}: coordinates must be finite, got {v[i].tolist()}")
    big = np.abs(v) > MAX_COORD_MM
    if big.any():
        i = int(np.argwhere(big)[0, 0])
        raise SurfaceError(f"{source}: vertex {i}: coordinates beyond +-{MAX_COORD_MM:.0e} mm, got {v[i].tolist()} "
                           f"(is the mesh in millimetres?)")


# -- the processed-mesh cache ------------------------------------------------------------

#: arrays of a cache entry (an uncompressed ``.npz``)
_CACHE_ARRAYS = ("vertices", "faces", "face_normals", "vertex_normals", "rows", "bounds", "area", "scale",
                 "watertight")
#: bumped when what is cached, or how it is computed, changes (2: vertices checked before processing,
#: so no entry of a mesh with non-finite or huge vertices written by version 1 is read back; 3: trimesh's
#: bounds, area, scale and watertightness kept too, so that a surface read back needs no trimesh)
_CACHE_VERSION = 3


def mesh_cache_dir() -> Path:
    """Where processed meshes are cached: ``$XDG_CACHE_HOME/finplan/mesh``, by default ``~/.cache/finplan/mesh``."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "finplan" / "mesh"


def _cache_entry(path: Path) -> Path | None:
    """The cache file of a mesh file: named by its content hash, size, mtime, trimesh's and the format's version."""
    try:
        st = path.stat()
        digest = hashlib.sha256()
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
        digest.update(f"{st.st_size}:{st.st_mtime_ns}:{_trimesh_version()}:{_CACHE_VERSION}".encode())
    except OSError:
        return None
    return mesh_cache_dir() / f"{digest.hexdigest()[:40]}.npz"


def _trimesh_version() -> str:
    """trimesh's version (it processed the cached arrays), from its installed metadata: no import."""
    from importlib import metadata

    try:
        return metadata.version("trimesh")
    except metadata.PackageNotFoundError:  # pragma: no cover - trimesh is a dependency
        return "unknown"


def _read_cache(entry: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a cache entry, or None when it is missing or unreadable (then it is rebuilt)."""
    if not entry.is_file():
        return None
    try:
        with np.load(entry, allow_pickle=False) as z:
            arrays = {k: z[k] for k in _CACHE_ARRAYS}
        v, f, rows = arrays["vertices"], arrays["faces"], arrays["rows"]
        ok = (v.ndim == 2 and v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3 and len(f) > 0
              and arrays["face_normals"].shape == f.shape and arrays["vertex_normals"].shape == v.shape
              and rows.shape == (len(f), _ND + 1) and np.issubdtype(f.dtype, np.integer)
              and int(f.min()) >= 0 and int(f.max()) < len(v)
              and arrays["bounds"].shape == (2, 3) and arrays["area"].shape == () and arrays["scale"].shape == ()
              and arrays["watertight"].shape == ())
        return arrays if ok else None
    except Exception:  # noqa: BLE001 - a corrupt entry of any kind is rebuilt
        return None


def _write_cache(entry: Path, surface: "MeshSurface") -> None:
    """Store a surface's processed arrays; a cache that cannot be written is skipped."""
    from ..fileio import atomic_write

    mesh = surface.mesh
    arrays = {"vertices": np.asarray(mesh.vertices, float), "faces": np.asarray(mesh.faces, np.int64),
              "face_normals": surface._face_n, "vertex_normals": surface._vert_n,
              "rows": surface._face_rows(np.array([0.0, 0.0, -1.0])), "bounds": surface._bounds,
              "area": np.float64(surface._area), "scale": np.float64(surface._scale),
              "watertight": np.bool_(surface.watertight)}
    try:
        with atomic_write(entry, "wb") as fh:
            np.savez(fh, **arrays)
    except OSError:
        pass
