"""Surface files: geomdl JSON exchange files, finplan's YAML surface spec, STEP/IGES parts
(:mod:`.step`: ``part.step#face=N``, ``part.step#mesh``).

YAML surface spec (``kind`` picks the form)::

    kind: nurbs            # or bspline (no weights)
    degree_u: 3
    degree_v: 3
    knots_u: [0, 0, 0, 0, 0.5, 1, 1, 1, 1]   # optional: open uniform knots when left out
    knots_v: [...]
    control_points_mm: [[[x, y, z], ...], ...]   # nu rows of nv points
    weights: [[...], ...]                        # optional, > 0

    kind: plane       size_mm: [100, 100]
    kind: cylinder    radius_mm: 1000, length_mm: 300, width_mm: 200
    kind: sphere_cap  radius_mm: 150, half_angle_deg: 20
    kind: saddle      size_mm: [120, 120], height_mm: 10
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import FileInputError, SurfaceError
from ..fileio import MAX_SPEC_BYTES, read_text
from ..specs import BuildContext, build, spec_field
from . import analytic
from .nurbs import NurbsSurface


def open_uniform_knots(n_ctrl: int, degree: int) -> list[float]:
    """Clamped (open) uniform knot vector for ``n_ctrl`` control points of ``degree``."""
    inner = np.linspace(0.0, 1.0, n_ctrl - degree + 1)[1:-1] if n_ctrl > degree else np.array([])
    return [0.0] * (degree + 1) + inner.tolist() + [1.0] * (degree + 1)


@dataclass(frozen=True)
class NurbsFileSpec:
    """A B-spline/NURBS surface given by its net."""

    kind: Literal["nurbs", "bspline"] = spec_field("nurbs")
    degree_u: int = spec_field(3, ge=1, le=9)
    degree_v: int = spec_field(3, ge=1, le=9)
    knots_u: tuple[float, ...] | None = spec_field(None, doc="knot vector in u (default: open uniform)")
    knots_v: tuple[float, ...] | None = spec_field(None, doc="knot vector in v (default: open uniform)")
    control_points_mm: Any = spec_field(None, doc="control net: nu rows of nv [x, y, z] points [mm]")
    weights: Any = spec_field(None, doc="weights, nu rows of nv values > 0 (default: all 1)")
    flip_normals: bool | None = spec_field(None, doc="flip the S_u x S_v normal (default: +z at the middle)")
    description: str = spec_field("")


@dataclass(frozen=True)
class PlaneFileSpec:
    kind: Literal["plane"] = spec_field("plane")
    size_mm: tuple[float, float] = spec_field((100.0, 100.0), gt=0)
    description: str = spec_field("")


@dataclass(frozen=True)
class CylinderFileSpec:
    kind: Literal["cylinder"] = spec_field("cylinder")
    radius_mm: float = spec_field(1000.0, gt=0)
    length_mm: float = spec_field(300.0, gt=0, doc="length along the axis (x) [mm]")
    width_mm: float = spec_field(200.0, gt=0, doc="arc length across the axis [mm]")
    description: str = spec_field("")


@dataclass(frozen=True)
class SphereCapFileSpec:
    kind: Literal["sphere_cap"] = spec_field("sphere_cap")
    radius_mm: float = spec_field(100.0, gt=0)
    half_angle_deg: float = spec_field(20.0, gt=0, lt=60)
    description: str = spec_field("")


@dataclass(frozen=True)
class SaddleFileSpec:
    kind: Literal["saddle"] = spec_field("saddle")
    size_mm: tuple[float, float] = spec_field((120.0, 120.0), gt=0)
    height_mm: float = spec_field(10.0)
    description: str = spec_field("")


SPEC_KINDS = {"nurbs": NurbsFileSpec, "bspline": NurbsFileSpec, "plane": PlaneFileSpec,
              "cylinder": CylinderFileSpec, "sphere_cap": SphereCapFileSpec, "saddle": SaddleFileSpec}


def load_surface_spec(path: str | Path) -> NurbsSurface:
    """Read a YAML surface spec (see the module docstring)."""
    from ..errors import RecipeError
    from ..recipe import load_yaml_mapping

    p = Path(path)
    try:
        data, lines = load_yaml_mapping(p, "surface spec")
    except RecipeError as exc:
        raise SurfaceError(str(exc)) from None
    kind = data.get("kind")
    if kind not in SPEC_KINDS:
        import difflib

        close = difflib.get_close_matches(str(kind), list(SPEC_KINDS), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        line = lines.get(("kind",))
        raise SurfaceError(f"{p}{':' + str(line) if line else ''}: kind: must be one of "
                           f"{', '.join(SPEC_KINDS)}, got {kind!r}{hint}")
    ctx = BuildContext(source=str(p), base_dir=p.parent, lines=lines, error_cls=SurfaceError)
    spec = build(SPEC_KINDS[kind], data, ctx)
    src = str(p)
    if isinstance(spec, NurbsFileSpec):
        if spec.control_points_mm is None:
            raise SurfaceError(f"{p}: control_points_mm: missing required key")
        try:
            net = np.asarray(spec.control_points_mm, dtype=float)
        except (ValueError, TypeError):
            raise SurfaceError(f"{p}: control_points_mm: must be a rectangular grid of [x, y, z] points "
                               "(rows of different lengths or non-numbers)") from None
        if net.ndim != 3:
            raise SurfaceError(f"{p}: control_points_mm: must be a rectangular grid of [x, y, z] points, "
                               f"got an array of shape {net.shape}")
        ku = spec.knots_u if spec.knots_u is not None else open_uniform_knots(net.shape[0], spec.degree_u)
        kv = spec.knots_v if spec.knots_v is not None else open_uniform_knots(net.shape[1], spec.degree_v)
        weights = spec.weights if spec.kind == "nurbs" else None
        if spec.kind == "bspline" and spec.weights is not None:
            raise SurfaceError(f"{p}: weights: a bspline has no weights (use kind: nurbs)")
        return NurbsSurface(spec.degree_u, spec.degree_v, ku, kv, net, weights, source=src,
                            flip_normals=spec.flip_normals)
    if isinstance(spec, PlaneFileSpec):
        return analytic.plane(spec.size_mm, source=src)
    if isinstance(spec, CylinderFileSpec):
        return analytic.cylinder(spec.radius_mm, spec.length_mm, spec.width_mm, source=src)
    if isinstance(spec, SphereCapFileSpec):
        return analytic.sphere_cap(spec.radius_mm, spec.half_angle_deg, source=src)
    return analytic.saddle(spec.size_mm, spec.height_mm, source=src)


def load_geomdl_json(path: str | Path) -> NurbsSurface:
    """Read the first surface of a geomdl JSON exchange file."""
    p = Path(path)
    text = read_text(p, "surface file", max_bytes=MAX_SPEC_BYTES)
    doc = _parse_json(p, text)
    try:
        shape = doc["shape"]
        if shape.get("type") != "surface":
            raise SurfaceError(f"{p}: shape.type: expected 'surface', got {shape.get('type')!r}")
        data = shape["data"][0]
        cp = data["control_points"]
        size_u, size_v = _net_size(p, data, "size_u"), _net_size(p, data, "size_v")
        pts = cp["points"]
        weights = cp.get("weights")
        deg_u, deg_v = data["degree_u"], data["degree_v"]
        ku, kv = data["knotvector_u"], data["knotvector_v"]
    except SurfaceError:
        raise
    except (KeyError, IndexError, TypeError, AttributeError, ValueError) as exc:
        raise SurfaceError(f"{p}: not a geomdl JSON surface (missing or malformed {exc})") from None
    try:
        net = np.asarray(pts, dtype=float)
    except (ValueError, TypeError):
        raise SurfaceError(f"{p}: control_points.points: must be a list of [x, y, z] points") from None
    if net.ndim != 2 or net.shape[1] != 3 or net.shape[0] != size_u * size_v:
        raise SurfaceError(f"{p}: control_points.points: need size_u x size_v = {size_u * size_v} "
                           f"[x, y, z] points, got an array of shape {net.shape}")
    net = net.reshape(size_u, size_v, 3)  # geomdl stores the net u-major
    for name, values in (("control_points.points", pts), ("control_points.weights", weights),
                         ("knotvector_u", ku), ("knotvector_v", kv)):
        if values is not None and not _all_numbers(values):
            raise SurfaceError(f"{p}: {name}: must hold numbers only (not text, true/false or null)")
    if weights is not None and data.get("rational") is False:
        # a non-rational surface's weights are not used, but geomdl (the reader of record) refuses the file
        # unless there is a number for every control point
        count = np.asarray(weights, dtype=float).size
        if count != size_u * size_v:
            raise SurfaceError(f"{p}: control_points.weights: need size_u x size_v = {size_u * size_v} values, "
                               f"got {count}")
        weights = None
    surf = NurbsSurface(deg_u, deg_v, ku, kv, net, weights, source=str(p))
    if os.environ.get("FINPLAN_CHECK_GEOMDL") == "1":
        _check_geomdl_reads(p, doc)
    return surf


def _parse_json(p: Path, text: str) -> Any:
    """``json.loads`` with its failures as one line: bad JSON, nesting beyond the
    recursion limit, an integer beyond Python's digit limit."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SurfaceError(f"{p}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    except RecursionError:  # the C decoder unwinds cleanly; a geomdl net is 3 deep under shape.data
        raise SurfaceError(f"{p}: refused: lists and objects nested too deeply for a geomdl surface") from None
    except ValueError as exc:  # 'Exceeds the limit (4300 digits) for integer string conversion ...'
        raise SurfaceError(f"{p}: not valid JSON for finplan ({str(exc).split(':')[0]})") from None


def _all_numbers(values: Any) -> bool:
    """Whether ``values`` (a list, maybe nested) holds JSON numbers only: no text, booleans or nulls
    (``np.asarray(..., dtype=float)`` would read "1.5" and true as numbers; geomdl does not)."""
    stack = [values]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
    return True


def _net_size(p: Path, data: dict, key: str) -> int:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SurfaceError(f"{p}: shape.data[0].{key}: must be a whole number >= 1, got {value!r}")
    return value


def _check_geomdl_reads(p: Path, doc: dict) -> None:
    """geomdl is the reader of record: make sure it accepts the file too.

    A cross-check, not the default path (importing geomdl is 12 ms of every command on a JSON
    surface): finplan's own checks refuse every file geomdl refuses (tests/test_geomdl_reads.py
    mutates the shipped surfaces to show it); ``FINPLAN_CHECK_GEOMDL=1`` runs it at every load."""
    from geomdl import exchange

    try:
        exchange.import_json(str(p))
    except Exception as exc:  # geomdl raises GeomdlException, ValueError, KeyError...
        raise SurfaceError(f"{p}: geomdl rejects the file ({type(exc).__name__}: {exc})") from None
    except SystemExit:  # pragma: no cover - old geomdl versions call sys.exit on bad input
        raise SurfaceError(f"{p}: geomdl rejects the file") from None


def load(path: str | Path):
    """Load any supported surface file, chosen by its extension."""
    from .mesh import MESH_SUFFIXES, MeshSurface
    from .step import CAD_SUFFIXES, load_cad, split_ref

    base, frag = split_ref(path)
    p = Path(base)
    suffix = p.suffix.lower()
    if frag is not None and suffix not in CAD_SUFFIXES:
        raise FileInputError(f"{path}: a '#{frag}' suffix picks a face or mesh of a STEP/IGES part "
                             f"({', '.join(CAD_SUFFIXES)}), not of a '{suffix or '(none)'}' file")
    if not p.exists():
        raise FileInputError(f"{p}: surface file not found")
    if p.is_dir():
        raise FileInputError(f"{p}: is a directory, expected a surface file")
    if suffix == ".json":
        return load_geomdl_json(p)
    if suffix in (".yaml", ".yml"):
        return load_surface_spec(p)
    if suffix in MESH_SUFFIXES:
        return MeshSurface.load(p)
    if suffix in CAD_SUFFIXES:
        return load_cad(path)
    raise FileInputError(f"{p}: unknown surface format '{suffix or '(none)'}'; known: .json (geomdl), "
                         f".yaml/.yml (surface spec), {', '.join(MESH_SUFFIXES)}, "
                         f"{', '.join(CAD_SUFFIXES)} (STEP/IGES parts, '#face=N' or '#mesh')")
