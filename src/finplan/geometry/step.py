"""STEP (and IGES) parts: faces as exact NURBS surfaces with their trims, or a tessellated mesh.

Read through OCCT's Python bindings (``cadquery-ocp-novtk``, the optional
extra ``cad``).  A file reference may carry a suffix that picks what to read::

    part.step            the part's only face (an error lists the faces when there are several)
    part.step#face=3     face 3 (0-based, in the order ``finplan surface info part.step`` lists them)
    part.step#mesh       every face tessellated into one triangle mesh (chordal tolerance TOL.chord_mm)
    part.step#mesh=0.05  the same with a 0.05 mm chordal tolerance

A B-spline face keeps the poles, weights and knots (with their
multiplicities) the file holds; a periodic one is made non-periodic
(knot insertion, exact).  Analytic faces (plane, cylinder, cone, sphere,
torus, extrusions, revolutions) are converted to NURBS by OCCT
(``BRepBuilderAPI_NurbsConvert``: exact, rational where needed), which
re-parametrises the face's pcurves with it, so the trim stays consistent.
The trim (outer wire and holes) is read from the pcurves, discretised
within a chordal tolerance on the part, and carried by the surface as
polygons in its normalised (u, v) (:attr:`StepFace.trim_uv`), which
:func:`finplan.toolpaths.region.make_chart` turns into the region.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._types import FloatArray
from ..errors import FileInputError, SurfaceError
from ..tolerances import TOL
from .nurbs import NurbsSurface

#: file suffixes read as CAD parts
STEP_SUFFIXES = (".step", ".stp")
IGES_SUFFIXES = (".iges", ".igs")
CAD_SUFFIXES = STEP_SUFFIXES + IGES_SUFFIXES

INSTALL_HINT = "pip install 'finplan[cad]'"

#: OCCT surface type names (GeomAbs_SurfaceType) as finplan reports them
_TYPE_NAMES = {"GeomAbs_Plane": "plane", "GeomAbs_Cylinder": "cylinder", "GeomAbs_Cone": "cone",
               "GeomAbs_Sphere": "sphere", "GeomAbs_Torus": "torus", "GeomAbs_BezierSurface": "bezier",
               "GeomAbs_BSplineSurface": "bspline", "GeomAbs_SurfaceOfRevolution": "revolution",
               "GeomAbs_SurfaceOfExtrusion": "extrusion", "GeomAbs_OffsetSurface": "offset",
               "GeomAbs_OtherSurface": "other"}


_QUIET = False


def _require_ocp() -> None:
    """Import OCCT's bindings (or say which extra to install) and keep OCCT from printing."""
    global _QUIET
    try:
        import OCP  # noqa: F401
    except ImportError:
        raise FileInputError(f"reading STEP/IGES parts needs OCCT's bindings: {INSTALL_HINT}") from None
    if not _QUIET:  # OCCT reports to stdout through its default messenger; finplan raises errors instead
        from OCP.Message import Message

        messenger = Message.DefaultMessenger_s()
        while messenger.Printers().Size():
            messenger.RemovePrinter(messenger.Printers().First())
        _QUIET = True


@dataclass(frozen=True)
class CadRef:
    """A CAD file reference: the file and what to read from it."""

    path: Path
    face: int | None = None
    mesh: bool = False
    mesh_tol_mm: float | None = None


_SUFFIX_RE = re.compile(r"^(?:face=(?P<face>-?\d+)|mesh(?:=(?P<tol>[0-9.eE+-]+))?)$")


def split_ref(ref: str | Path) -> tuple[str, str | None]:
    """``'part.step#face=3'`` -> ``('part.step', 'face=3')``; no suffix -> ``(ref, None)``.

    A ``#`` is a suffix after a STEP/IGES name, or when what follows it reads as one
    (``face=N``, ``mesh``): a ``#`` elsewhere in a path (``runs#3/part.stl``) is part of the name.
    """
    s = str(ref)
    if "#" not in s:
        return s, None
    base, _, frag = s.rpartition("#")
    if Path(base).suffix.lower() in CAD_SUFFIXES or _SUFFIX_RE.match(frag.strip()):
        return base, frag
    return s, None


def parse_ref(ref: str | Path) -> CadRef:
    """Parse a CAD file reference with its optional ``#face=N`` / ``#mesh[=TOL]`` suffix."""
    base, frag = split_ref(ref)
    if frag is None:
        return CadRef(Path(base))
    m = _SUFFIX_RE.match(frag.strip())
    if m is None:
        raise FileInputError(f"{ref}: unknown suffix '#{frag}'; use '#face=N' (0-based) or '#mesh' / "
                             "'#mesh=TOL_MM'")
    if m.group("face") is not None:
        return CadRef(Path(base), face=int(m.group("face")))
    tol = m.group("tol")
    if tol is not None:
        try:
            t = float(tol)
        except ValueError:
            t = float("nan")
        if not (math.isfinite(t) and t > 0):
            raise FileInputError(f"{ref}: '#mesh={tol}': the chordal tolerance must be a number > 0 [mm]")
        return CadRef(Path(base), mesh=True, mesh_tol_mm=t)
    return CadRef(Path(base), mesh=True)


# -- reading -------------------------------------------------------------------------


def read_shape(path: str | Path) -> Any:
    """The whole shape of a STEP or IGES file (an OCCT ``TopoDS_Shape``)."""
    _require_ocp()
    from OCP.IFSelect import IFSelect_RetDone

    p = Path(path)
    if not p.exists():
        raise FileInputError(f"{p}: CAD file not found")
    if p.suffix.lower() in IGES_SUFFIXES:
        from OCP.IGESControl import IGESControl_Reader

        reader = IGESControl_Reader()
    else:
        from OCP.STEPControl import STEPControl_Reader

        reader = STEPControl_Reader()
    status = reader.ReadFile(str(p))
    if status != IFSelect_RetDone:
        fmt = "IGES" if p.suffix.lower() in IGES_SUFFIXES else "STEP"
        raise SurfaceError(f"{p}: OCCT cannot read the file as {fmt} "
                           f"(status {status.name if hasattr(status, 'name') else status})")
    reader.TransferRoots()
    shape = reader.OneShape()
    if shape.IsNull():
        raise SurfaceError(f"{p}: the file holds no shape")
    return shape


def faces_of(shape: Any) -> list[Any]:
    """The faces of a shape, each once, in the explorer's (deterministic) order."""
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    out: list[Any] = []
    exp = TopExp_Explorer(shape, TopAbs_FACE)
    while exp.More():
        f = TopoDS.Face(exp.Current())
        if not any(f.IsSame(g) for g in out):
            out.append(f)
        exp.Next()
    return out


def read_faces(path: str | Path) -> list[Any]:
    """The faces of a STEP/IGES file; raise :class:`SurfaceError` if it has none."""
    faces = faces_of(read_shape(path))
    if not faces:
        raise SurfaceError(f"{path}: the file holds no faces")
    return faces


def face_type(face: Any) -> str:
    """The face's surface type: plane, cylinder, cone, sphere, torus, bspline, ..."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface

    t = BRepAdaptor_Surface(face).GetType()
    return _TYPE_NAMES.get(t.name if hasattr(t, "name") else str(t), str(t))


def face_area_mm2(face: Any) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, TOL.size_rel)  # adaptive, relative error bound
    return float(props.Mass())


def shape_bounds_mm(shape: Any) -> FloatArray:
    """(2, 3) tight bounding box of a shape [mm] (OCCT's optimal box, no tolerance gap)."""
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    lo, hi = box.CornerMin(), box.CornerMax()
    return np.array([[lo.X(), lo.Y(), lo.Z()], [hi.X(), hi.Y(), hi.Z()]])


def step_info(path: str | Path) -> dict[str, Any]:
    """What ``finplan surface info part.step`` reports: the faces with index, type, area and bounds."""
    shape = read_shape(path)
    faces = faces_of(shape)
    if not faces:
        raise SurfaceError(f"{path}: the file holds no faces")
    rows = []
    for i, f in enumerate(faces):
        b = shape_bounds_mm(f)
        rows.append({"index": i, "type": face_type(f), "area_mm2": round(face_area_mm2(f), 6),
                     "bounds_mm": (b.round(6) + 0.0).tolist(), "holes": len(_wires(f)) - 1})
    b = shape_bounds_mm(shape)
    return {"kind": "step", "source": str(path), "bounds_mm": (b.round(6) + 0.0).tolist(),
            "area_mm2": round(sum(r["area_mm2"] for r in rows), 6), "faces": rows,
            "watertight": _is_closed(shape)}


def _is_closed(shape: Any) -> bool:
    """True when every edge of the shape bounds two faces (a closed shell)."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp
    from OCP.TopoDS import TopoDS
    from OCP.collections import IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher as EdgeFaceMap

    m = EdgeFaceMap()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, m)
    if m.Extent() == 0:
        return False
    for i in range(1, m.Extent() + 1):
        edge = TopoDS.Edge(m.FindKey(i))
        if BRep_Tool.Degenerated_s(edge):
            continue
        if m.FindFromIndex(i).Size() < 2:
            return False
    return True


# -- faces as NURBS ------------------------------------------------------------------


class StepFace(NurbsSurface):
    """A face of a CAD part: its exact NURBS surface and its trim in normalised (u, v).

    Attributes
    ----------
    trim_uv : list of (k, 2) float - the outer boundary first, then the holes, each a
        closed polygon (first vertex not repeated) in the normalised parameters [0, 1].
    face_index : the face's index in the file.
    face_type : the face's surface type in the file (plane, cylinder, ..., bspline).
    """

    trim_uv: list[FloatArray]
    face_index: int
    face_type: str

    def info(self) -> dict[str, Any]:
        d = super().info()
        d.update({"face": self.face_index, "face_type": self.face_type,
                  "area_mm2": round(self.trimmed_area_mm2, 6), "untrimmed_area_mm2": d["area_mm2"],
                  "holes": len(self.trim_uv) - 1})
        d["bounds_mm"] = (self.trimmed_bounds_mm.round(6) + 0.0).tolist()
        return d


def bspline_surface_of(face: Any) -> tuple[Any, Any]:
    """The face's B-spline surface (``Geom_BSplineSurface``, located) and the face whose pcurves match it.

    A B-spline face is returned as the file holds it; any other face goes through
    ``BRepBuilderAPI_NurbsConvert`` (exact).  A periodic surface is made non-periodic.
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
    from OCP.Geom import Geom_BSplineSurface
    from OCP.GeomConvert import GeomConvert
    from OCP.TopoDS import TopoDS

    work = face
    surf = BRep_Tool.Surface_s(work)
    if not isinstance(surf, Geom_BSplineSurface):
        conv = BRepBuilderAPI_NurbsConvert(face, True)
        work = TopoDS.Face(conv.Shape())
        surf = BRep_Tool.Surface_s(work)
        if not isinstance(surf, Geom_BSplineSurface):  # pragma: no cover - OCCT converts all kinds
            surf = GeomConvert.SurfaceToBSplineSurface_s(surf)
    if surf.IsUPeriodic() or surf.IsVPeriodic():
        surf = surf.Copy()
        if surf.IsUPeriodic():
            surf.SetUNotPeriodic()
        if surf.IsVPeriodic():
            surf.SetVNotPeriodic()
    return surf, work


def net_of(bs: Any) -> tuple[int, int, FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """Degrees, flat knots (with multiplicities), poles (nu, nv, 3) and weights (or None) of a B-spline."""
    nu, nv = bs.NbUPoles(), bs.NbVPoles()
    ku = bs.UKnotSequence()
    kv = bs.VKnotSequence()
    knots_u = np.array([ku.Value(i) for i in range(ku.Lower(), ku.Upper() + 1)])
    knots_v = np.array([kv.Value(i) for i in range(kv.Lower(), kv.Upper() + 1)])
    poles = np.empty((nu, nv, 3))
    w = np.ones((nu, nv))
    rational = bs.IsURational() or bs.IsVRational()
    for i in range(nu):
        for j in range(nv):
            p = bs.Pole(i + 1, j + 1)
            poles[i, j] = (p.X(), p.Y(), p.Z())
            if rational:
                w[i, j] = bs.Weight(i + 1, j + 1)
    return bs.UDegree(), bs.VDegree(), knots_u, knots_v, poles, (w if rational else None)


def _wires(face: Any) -> list[Any]:
    """The face's wires, the outer one first."""
    from OCP.BRepTools import BRepTools
    from OCP.TopAbs import TopAbs_WIRE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    outer = BRepTools.OuterWire_s(face)
    out = [outer] if not outer.IsNull() else []
    exp = TopExp_Explorer(face, TopAbs_WIRE)
    while exp.More():
        w = TopoDS.Wire(exp.Current())
        if not any(w.IsSame(o) for o in out):
            out.append(w)
        exp.Next()
    return out


#: rounds of halving the trim polygon's edges whose mid-point strays beyond the chordal tolerance
REFINE_ROUNDS = 12


def _refine_chords(pc: Any, surf: Any, ts: FloatArray, chord_tol_mm: float) -> FloatArray:
    """Edge parameters ``ts`` with points added until every polygon edge, straight in (u, v) and
    mapped onto the face, passes within ``chord_tol_mm`` of the edge at its middle.

    OCCT's deflection is measured against the 3-D chord; the region is a (u, v) polygon, so
    its edges are checked where the chart uses them.
    """
    def on_part(u: float, v: float) -> FloatArray:
        p = surf.Value(u, v)
        return np.array([p.X(), p.Y(), p.Z()])

    ts = np.asarray(ts, float)
    for _ in range(REFINE_ROUNDS):
        uv = np.array([[pc.Value(t).X(), pc.Value(t).Y()] for t in ts])
        tm = 0.5 * (ts[:-1] + ts[1:])
        bad = []
        for k, t in enumerate(tm):
            m = pc.Value(t)
            exact = on_part(m.X(), m.Y())
            chord = on_part(*(0.5 * (uv[k] + uv[k + 1])))
            bad.append(np.linalg.norm(exact - chord) > chord_tol_mm)
        if not any(bad):
            break
        ts = np.sort(np.r_[ts, tm[np.asarray(bad)]])
    return ts


def trim_polygons(face: Any, chord_tol_mm: float) -> list[FloatArray]:
    """The face's wires as (k, 2) polygons in its own (u, v), outer first, each edge discretised so
    the chord on the part deviates from the edge by at most ``chord_tol_mm``."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d, BRepAdaptor_Surface
    from OCP.BRepTools import BRepTools_WireExplorer
    from OCP.GCPnts import GCPnts_QuasiUniformDeflection
    from OCP.TopAbs import TopAbs_REVERSED

    rings = []
    for wire in _wires(face):
        pts: list[FloatArray] = []
        wexp = BRepTools_WireExplorer(wire, face)
        while wexp.More():
            edge = wexp.Current()
            pc = BRepAdaptor_Curve2d(edge, face)
            t0, t1 = pc.FirstParameter(), pc.LastParameter()
            if BRep_Tool.Degenerated_s(edge):
                ts = np.linspace(t0, t1, 2)
            else:
                curve = BRepAdaptor_Curve(edge, face)
                disc = GCPnts_QuasiUniformDeflection(curve, chord_tol_mm, t0, t1)
                if not disc.IsDone() or disc.NbPoints() < 2:
                    ts = np.linspace(t0, t1, 33)
                else:
                    ts = np.array([disc.Parameter(k) for k in range(1, disc.NbPoints() + 1)])
                ts = _refine_chords(pc, BRepAdaptor_Surface(face), ts, chord_tol_mm)
            uv = np.array([[pc.Value(t).X(), pc.Value(t).Y()] for t in ts])
            if edge.Orientation() == TopAbs_REVERSED:
                uv = uv[::-1]
            pts.append(uv[:-1])  # the next edge starts where this one ends
            wexp.Next()
        if pts:
            ring = np.concatenate(pts)
            if len(ring) >= 3:
                rings.append(ring)
    return rings


def face_surface(face: Any, *, index: int = 0, source: str = "",
                 chord_tol_mm: float = TOL.chord_mm) -> StepFace:
    """One CAD face as a :class:`StepFace` (exact NURBS, normals along the face's outward side)."""
    from OCP.TopAbs import TopAbs_REVERSED

    kind = face_type(face)
    bs, work = bspline_surface_of(face)
    du, dv, ku, kv, poles, w = net_of(bs)
    reversed_ = face.Orientation() == TopAbs_REVERSED
    surf = StepFace(du, dv, ku, kv, poles, w, source=source, flip_normals=reversed_)
    surf._made_from = (du, dv, ku, kv, poles, w, reversed_)  # what the face cache keeps (_write_face_cache)
    surf.face_index = index
    surf.face_type = kind
    (u0, u1), (v0, v1) = surf._dom_u, surf._dom_v
    rings = trim_polygons(work, chord_tol_mm)
    if not rings:
        raise SurfaceError(f"{source}: face {index} has no boundary")
    surf.trim_uv = [np.column_stack([(r[:, 0] - u0) / (u1 - u0), (r[:, 1] - v0) / (v1 - v0)])
                    for r in rings]
    surf.trimmed_area_mm2 = face_area_mm2(face)
    surf.trimmed_bounds_mm = shape_bounds_mm(face)
    return surf


def surface_params(surface: StepFace, u: Any, v: Any) -> tuple[FloatArray, FloatArray]:
    """Normalised (u, v) -> the face surface's own parameters (OCCT's, for a B-spline face)."""
    (u0, u1), (v0, v1) = surface._dom_u, surface._dom_v
    return u0 + np.asarray(u, float) * (u1 - u0), v0 + np.asarray(v, float) * (v1 - v0)


# -- meshes --------------------------------------------------------------------------


def shape_mesh(shape: Any, chord_tol_mm: float, *, source: str = ""):
    """The shape tessellated by ``BRepMesh`` within ``chord_tol_mm`` as a :class:`MeshSurface`."""
    import trimesh
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_REVERSED
    from OCP.TopLoc import TopLoc_Location

    from .mesh import MeshSurface

    BRepMesh_IncrementalMesh(shape, chord_tol_mm, False, 0.5, False)
    verts: list[FloatArray] = []
    tris: list[np.ndarray] = []
    n0 = 0
    for face in faces_of(shape):
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(face, loc)
        if tri is None:
            continue
        trsf = loc.Transformation()
        nodes = np.array([[p.X(), p.Y(), p.Z()] for p in
                          (tri.Node(k).Transformed(trsf) for k in range(1, tri.NbNodes() + 1))])
        t = np.array([tri.Triangle(k).Get() for k in range(1, tri.NbTriangles() + 1)], dtype=np.int64) - 1
        if face.Orientation() == TopAbs_REVERSED:
            t = t[:, ::-1]
        verts.append(nodes)
        tris.append(t + n0)
        n0 += len(nodes)
    if not tris:
        raise SurfaceError(f"{source}: OCCT's mesher gave no triangles")
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(tris), process=True)
    return MeshSurface(mesh, source=source)


# -- entry point ---------------------------------------------------------------------


def load_cad(ref: str | Path, *, cache: bool = True):
    """Load ``part.step[#face=N|#mesh[=TOL]]`` as a surface (see the module docstring).

    A face read once is kept in the user's cache directory (:func:`face_cache_dir`), named by the
    file's content hash, size and modification time, the face asked for, OCCT's bindings' version and the
    chordal tolerance of the trim: read back, it is the same surface (the same net, knots, weights, trim
    and figures, so the same bits), without importing OCCT (about 1 s of every command on a part).  An
    entry that cannot be read is ignored and rebuilt; ``cache=False`` (or ``FINPLAN_NO_CACHE=1``) bypasses
    it.  Meshes (``#mesh``) are not cached.
    """
    r = parse_ref(ref)
    entry = None
    if cache and not r.mesh and not os.environ.get("FINPLAN_NO_CACHE"):
        entry = _face_cache_entry(r)
        cached = _read_face_cache(entry, str(ref)) if entry is not None else None
        if cached is not None:
            return cached
    surf = _load_cad(r, ref)
    if entry is not None and isinstance(surf, StepFace):
        _write_face_cache(entry, surf)
    return surf


def _load_cad(r: CadRef, ref: str | Path):
    """:func:`load_cad` from the file (OCCT)."""
    shape = read_shape(r.path)
    faces = faces_of(shape)
    if not faces:
        raise SurfaceError(f"{r.path}: the file holds no faces")
    if r.mesh:
        return shape_mesh(shape, r.mesh_tol_mm or TOL.chord_mm, source=str(ref))
    if r.face is None:
        if len(faces) > 1:
            raise SurfaceError(f"{r.path}: holds {len(faces)} faces; pick one with '{r.path}#face=N' "
                               f"(0-{len(faces) - 1}, listed by 'finplan surface info {r.path}') or "
                               f"tessellate them all with '{r.path}#mesh'")
        idx = 0
    else:
        idx = r.face
        if not 0 <= idx < len(faces):
            raise SurfaceError(f"{ref}: face {idx} does not exist; the file holds faces 0-{len(faces) - 1}")
    return face_surface(faces[idx], index=idx, source=str(ref))


# -- the face cache ------------------------------------------------------------------

#: bumped when what is cached, or how it is computed, changes
_FACE_CACHE_VERSION = 1


def face_cache_dir() -> Path:
    """Where faces read from CAD parts are cached: ``$XDG_CACHE_HOME/finplan/step``, by default
    ``~/.cache/finplan/step``."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "finplan" / "step"


def _ocp_version() -> str:
    """The installed version of OCCT's bindings (from its metadata: no import), or 'none'."""
    from importlib import metadata

    for dist in ("cadquery-ocp-novtk", "cadquery-ocp"):
        try:
            return f"{dist}={metadata.version(dist)}"
        except metadata.PackageNotFoundError:
            continue
    return "none"


def _face_cache_entry(r: CadRef) -> Path | None:
    """The cache file of face ``r.face`` (None: the only face) of ``r.path``, or None where the file cannot
    be read (the load then says why)."""
    import hashlib

    try:
        st = r.path.stat()
        digest = hashlib.sha256()
        with r.path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    digest.update(f"{st.st_size}:{st.st_mtime_ns}:face={r.face}:{_ocp_version()}:{TOL.chord_mm!r}:"
                  f"{_FACE_CACHE_VERSION}".encode())
    return face_cache_dir() / f"{digest.hexdigest()[:40]}.npz"


def _write_face_cache(entry: Path, surf: StepFace) -> None:
    """Store what a face was made from; a cache that cannot be written is skipped."""
    from ..fileio import atomic_write

    made = getattr(surf, "_made_from", None)
    if made is None:
        return
    du, dv, ku, kv, poles, w, reversed_ = made
    rings = [np.asarray(t, float) for t in surf.trim_uv]
    arrays = {"degrees": np.array([du, dv], np.int64), "knots_u": np.asarray(ku, float),
              "knots_v": np.asarray(kv, float), "poles": np.asarray(poles, float),
              "weights": np.zeros((0, 0)) if w is None else np.asarray(w, float),
              "reversed": np.bool_(reversed_), "face_index": np.int64(surf.face_index),
              "face_type": np.array(surf.face_type), "ring_sizes": np.array([len(t) for t in rings], np.int64),
              "rings": np.concatenate(rings) if rings else np.zeros((0, 2)),
              "area": np.float64(surf.trimmed_area_mm2), "bounds": np.asarray(surf.trimmed_bounds_mm, float)}
    try:
        with atomic_write(entry, "wb") as fh:
            np.savez(fh, **arrays)
    except OSError:
        pass


def _read_face_cache(entry: Path, source: str) -> StepFace | None:
    """The face of a cache entry, or None when it is missing or unreadable (then it is read again)."""
    if not entry.is_file():
        return None
    try:
        with np.load(entry, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        du, dv = (int(x) for x in a["degrees"])
        w = a["weights"] if a["weights"].size else None
        sizes = a["ring_sizes"]
        rings, at = [], 0
        for k in sizes:
            rings.append(a["rings"][at:at + int(k)])
            at += int(k)
        if at != len(a["rings"]) or not rings or a["bounds"].shape != (2, 3):
            return None
        surf = StepFace(du, dv, a["knots_u"], a["knots_v"], a["poles"], w, source=source,
                        flip_normals=bool(a["reversed"]))
        surf._made_from = (du, dv, a["knots_u"], a["knots_v"], a["poles"], w, bool(a["reversed"]))
        surf.face_index = int(a["face_index"])
        surf.face_type = str(a["face_type"])
        surf.trim_uv = rings
        surf.trimmed_area_mm2 = float(a["area"])
        surf.trimmed_bounds_mm = a["bounds"]
        return surf
    except Exception:  # noqa: BLE001 - a corrupt entry of any kind is read again from the part
        return None
