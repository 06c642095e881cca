"""STEP parts: faces written by OCCT, read back as exact NURBS with their trims, checked against OCCT."""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest

pytest.importorskip("OCP", reason="the 'cad' extra (cadquery-ocp-novtk) is not installed")

from OCP.BRep import BRep_Tool  # noqa: E402
from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut  # noqa: E402
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_NurbsConvert  # noqa: E402
from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder  # noqa: E402
from OCP.collections import Array1_double, Array1_int, Array2_double, Array2_gp_Pnt  # noqa: E402
from OCP.Geom import Geom_BSplineSurface, Geom_CylindricalSurface, Geom_RectangularTrimmedSurface  # noqa: E402
from OCP.GeomConvert import GeomConvert  # noqa: E402
from OCP.GeomLProp import GeomLProp_SLProps  # noqa: E402
from OCP.gp import gp_Ax2, gp_Ax3, gp_Dir, gp_Pnt  # noqa: E402
from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer  # noqa: E402
from OCP.TopAbs import TopAbs_REVERSED  # noqa: E402
from OCP.TopoDS import TopoDS  # noqa: E402

from finplan.errors import FileInputError, SurfaceError  # noqa: E402
from finplan.geometry import load_surface, surface_info  # noqa: E402
from finplan.geometry.step import faces_of, parse_ref, read_shape, surface_params  # noqa: E402

EXACT_MM = 1e-9
HOLE_C = (50.0, 40.0)
HOLE_R = 15.0
NOTCH_C = (10.0, 40.0)
NOTCH_R = 20.0


# -- parts written by OCCT -----------------------------------------------------------


def write_step(shape, path):
    w = STEPControl_Writer()
    w.Transfer(shape, STEPControl_AsIs)
    w.Write(str(path))
    return path


def bicubic_surface():
    """A bicubic B-spline: 6 x 5 poles, a double interior knot in u, non-uniform knots."""
    nu, nv = 6, 5
    poles = Array2_gp_Pnt(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            poles.SetValue(i + 1, j + 1, gp_Pnt(20.0 * i, 20.0 * j, 6.0 * math.sin(0.9 * i) + 4.0 * math.cos(1.3 * j)))
    ku, mu = Array1_double(1, 3), Array1_int(1, 3)
    for k, (t, m) in enumerate([(0.0, 4), (0.35, 2), (1.0, 4)]):
        ku.SetValue(k + 1, t)
        mu.SetValue(k + 1, m)
    kv, mv = Array1_double(1, 3), Array1_int(1, 3)
    for k, (t, m) in enumerate([(-2.0, 4), (1.5, 1), (3.0, 4)]):
        kv.SetValue(k + 1, t)
        mv.SetValue(k + 1, m)
    return Geom_BSplineSurface(poles, ku, kv, mu, mv, 3, 3)


def rational_cylinder_surface(radius=40.0, height=60.0, span_rad=2.0):
    """A cylinder patch converted to a rational B-spline by OCCT (weights != 1)."""
    cyl = Geom_CylindricalSurface(gp_Ax3(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), radius)
    trimmed = Geom_RectangularTrimmedSurface(cyl, 0.0, span_rad, 0.0, height)
    return GeomConvert.SurfaceToBSplineSurface_s(trimmed)


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    d = tmp_path_factory.mktemp("step")
    bic = BRepBuilderAPI_MakeFace(bicubic_surface(), 1e-7).Face()
    rcyl = BRepBuilderAPI_MakeFace(rational_cylinder_surface(), 1e-7).Face()
    # an analytic cylinder face (CYLINDRICAL_SURFACE in the file)
    acyl = BRepBuilderAPI_MakeFace(Geom_CylindricalSurface(gp_Ax3(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), 25.0),
                                   0.0, 1.5, -10.0, 30.0, 1e-7).Face()
    # the bicubic face with a round hole through it (a boolean cut: OCCT builds the pcurves)
    tool = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(HOLE_C[0], HOLE_C[1], -50.0), gp_Dir(0, 0, 1)),
                                    HOLE_R, 100.0).Shape()
    holed = BRepAlgoAPI_Cut(bic, tool).Shape()
    # a bite out of the edge at x = 0: a notch of the outer boundary, no hole
    bite = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(NOTCH_C[0], NOTCH_C[1], -50.0), gp_Dir(0, 0, 1)),
                                    NOTCH_R, 100.0).Shape()
    notched = BRepAlgoAPI_Cut(bic, bite).Shape()
    return {"notched": write_step(notched, d / "notched.step"),
            "bicubic": write_step(bic, d / "bicubic.step"),
            "rcyl": write_step(rcyl, d / "rational_cylinder.stp"),
            "acyl": write_step(acyl, d / "cylinder.step"),
            "holed": write_step(holed, d / "holed.step")}


def occt_face(path):
    """OCCT's own reading of the file's only face, independent of finplan."""
    (face,) = faces_of(read_shape(path))
    return face


def occt_eval(face, u, v):
    """Points and unit normals by GeomLProp_SLProps on the face's surface, oriented like the face."""
    surf = BRep_Tool.Surface_s(face)
    sign = -1.0 if face.Orientation() == TopAbs_REVERSED else 1.0
    pts, nrm = [], []
    for a, b in zip(u, v):
        props = GeomLProp_SLProps(surf, float(a), float(b), 1, 1e-12)
        p, n = props.Value(), props.Normal()
        pts.append((p.X(), p.Y(), p.Z()))
        nrm.append((sign * n.X(), sign * n.Y(), sign * n.Z()))
    return np.array(pts), np.array(nrm)


def grid_params(surf, n=13):
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    u, v = u.ravel(), v.ravel()
    return (u, v) + surface_params(surf, u, v)  # finplan's [0, 1] parameters and OCCT's own


# -- exact surfaces ------------------------------------------------------------------


def test_bicubic_face_is_the_files_net_and_agrees_with_occt(parts):
    s = load_surface(parts["bicubic"])
    ref = bicubic_surface()
    assert (s.degree_u, s.degree_v) == (3, 3) and s.control_points_mm.shape == (6, 5, 3)
    # knots with their multiplicities, as written
    assert s.knots_u.tolist() == [0.0] * 4 + [0.35] * 2 + [1.0] * 4
    assert s.knots_v.tolist() == [-2.0] * 4 + [1.5] + [3.0] * 4
    assert s.rational is False
    for i in range(6):
        for j in range(5):
            p = ref.Pole(i + 1, j + 1)
            # the file keeps 13 significant digits of each coordinate
            assert s.control_points_mm[i, j].tolist() == pytest.approx([p.X(), p.Y(), p.Z()], abs=EXACT_MM)
    u, v, uo, vo = grid_params(s)
    got = s.evaluate(u, v)
    pts, nrm = occt_eval(occt_face(parts["bicubic"]), uo, vo)
    assert np.max(np.abs(got.points_mm - pts)) < EXACT_MM
    assert np.max(np.abs(got.normals - nrm)) < EXACT_MM


def test_rational_cylinder_agrees_with_occt_and_lies_on_the_cylinder(parts):
    s = load_surface(parts["rcyl"])
    assert s.rational and np.ptp(s.weights) > 0.1
    u, v, uo, vo = grid_params(s, 17)
    got = s.evaluate(u, v)
    pts, nrm = occt_eval(occt_face(parts["rcyl"]), uo, vo)
    assert np.max(np.abs(got.points_mm - pts)) < EXACT_MM
    assert np.max(np.abs(got.normals - nrm)) < EXACT_MM
    r = np.hypot(got.points_mm[:, 0], got.points_mm[:, 1])
    assert np.max(np.abs(r - 40.0)) < EXACT_MM  # exact, not an approximation of the cylinder
    radial = got.points_mm[:, :2] / r[:, None]
    assert np.max(np.abs(np.abs(np.sum(got.normals[:, :2] * radial, axis=1)) - 1.0)) < EXACT_MM


def test_analytic_cylinder_face_is_converted_exactly(parts):
    s = load_surface(parts["acyl"])
    face = occt_face(parts["acyl"])
    assert BRep_Tool.Surface_s(face).__class__.__name__ == "Geom_CylindricalSurface"
    u, v, uo, vo = grid_params(s, 17)
    got = s.evaluate(u, v)
    r = np.hypot(got.points_mm[:, 0], got.points_mm[:, 1])
    assert np.max(np.abs(r - 25.0)) < EXACT_MM
    ang = np.arctan2(got.points_mm[:, 1], got.points_mm[:, 0])
    assert ang.min() > -EXACT_MM and ang.max() < 1.5 + EXACT_MM and np.ptp(ang) > 1.5 - EXACT_MM
    assert got.points_mm[:, 2].min() == pytest.approx(-10.0, abs=EXACT_MM)
    assert got.points_mm[:, 2].max() == pytest.approx(30.0, abs=EXACT_MM)
    # OCCT's evaluation of the same face converted by OCCT
    conv = TopoDS.Face(BRepBuilderAPI_NurbsConvert(face, True).Shape())
    pts, nrm = occt_eval(conv, uo, vo)
    assert np.max(np.abs(got.points_mm - pts)) < EXACT_MM
    assert np.max(np.abs(got.normals - nrm)) < EXACT_MM
    # the outward normal of a cylinder face points away from the axis
    radial = got.points_mm[:, :2] / r[:, None]
    assert np.min(np.sum(got.normals[:, :2] * radial, axis=1)) > 1.0 - EXACT_MM


# -- trims, faces, info --------------------------------------------------------------


def test_trimmed_face_with_a_hole(parts):
    s = load_surface(parts["holed"])
    assert len(s.trim_uv) == 2
    # the hole's polygon mapped onto the part lies on the cut cylinder
    hole = s.trim_uv[1]
    p = s.evaluate(hole[:, 0], hole[:, 1]).points_mm
    d = np.hypot(p[:, 0] - HOLE_C[0], p[:, 1] - HOLE_C[1])
    # the boolean's intersection curves are approximations: at OCCT's edge tolerance mostly, and
    # within 1e-4 mm everywhere (the approximated 3-D curve itself strays by ~1e-5 mm at one sample)
    from OCP.TopAbs import TopAbs_EDGE

    edge_tol = BRep_Tool.MaxTolerance_s(occt_face(parts["holed"]), TopAbs_EDGE)
    assert np.median(np.abs(d - HOLE_R)) <= max(edge_tol, 1e-7) and len(hole) > 16
    assert np.max(np.abs(d - HOLE_R)) < 1e-4
    # discretised within the chordal tolerance (TOL.chord_mm): the uv midpoints between vertices sag
    # inside the round hole by at most that, and the polygon is not needlessly fine
    from finplan.tolerances import TOL

    mid = 0.5 * (hole + np.roll(hole, -1, axis=0))
    pm = s.evaluate(mid[:, 0], mid[:, 1]).points_mm
    sag = HOLE_R - np.hypot(pm[:, 0] - HOLE_C[0], pm[:, 1] - HOLE_C[1])
    assert sag.max() <= TOL.chord_mm * 1.05 and sag.max() > TOL.chord_mm * 0.2
    info = surface_info(parts["holed"])
    assert info["kind"] == "step" and len(info["faces"]) == 1
    f = info["faces"][0]
    assert f["type"] == "bspline" and f["holes"] == 1
    full = load_surface(parts["bicubic"]).area_mm2
    # the hole takes about pi r^2 of the (gently curved) face
    assert full - f["area_mm2"] == pytest.approx(math.pi * HOLE_R ** 2, rel=0.05)
    assert f["bounds_mm"][0][:2] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert f["bounds_mm"][1][:2] == pytest.approx([100.0, 80.0], abs=1e-6)


def test_face_suffix_and_errors(parts, tmp_path):
    assert parse_ref("a/part.step#face=3").face == 3
    assert parse_ref("part.step#mesh=0.05").mesh_tol_mm == 0.05
    s = load_surface(f"{parts['bicubic']}#face=0")
    assert s.face_index == 0
    with pytest.raises(SurfaceError, match="face 1 does not exist; the file holds faces 0-0"):
        load_surface(f"{parts['bicubic']}#face=1")
    with pytest.raises(FileInputError, match="unknown suffix '#edge=2'"):
        load_surface(f"{parts['bicubic']}#edge=2")
    with pytest.raises(FileInputError, match="picks a face or mesh of a STEP/IGES part"):
        load_surface(f"{tmp_path / 'x.stl'}#face=0")
    # a '#' inside a path is part of the name
    odd = tmp_path / "run#3"
    odd.mkdir()
    shutil.copy(parts["bicubic"], odd / "part.step")
    assert load_surface(odd / "part.step").face_index == 0
    assert load_surface(f"{odd / 'part.step'}#face=0").face_index == 0
    # a part with several faces: the index is required
    shell = BRepPrimAPI_MakeCylinder(10.0, 20.0).Shape()
    multi = write_step(shell, tmp_path / "multi.step")
    info = surface_info(multi)
    assert [f["type"] for f in info["faces"]] == ["cylinder", "plane", "plane"] and info["watertight"]
    with pytest.raises(SurfaceError, match=r"holds 3 faces; pick one with .*#face=N"):
        load_surface(multi)
    top = load_surface(f"{multi}#face=1")
    pts = top.evaluate(*np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))).points_mm
    assert np.ptp(pts[..., 2]) < EXACT_MM
    assert top.trimmed_area_mm2 == pytest.approx(math.pi * 100.0, rel=1e-9)
    assert top.info()["holes"] == 0 and top.info()["face_type"] == "plane"


def test_full_cylinder_face_periodic_made_open_and_iges(tmp_path):
    """A closed cylinder face (seam; OCCT's conversion is periodic in u) and the same part through IGES."""
    from OCP.IGESControl import IGESControl_Writer

    shell = BRepPrimAPI_MakeCylinder(10.0, 20.0).Shape()
    step = write_step(shell, tmp_path / "cyl.step")
    s = load_surface(f"{step}#face=0")
    assert s.rational and s.face_type == "cylinder" and len(s.trim_uv) == 1
    p = s.grid(33, 9).points_mm.reshape(-1, 3)
    assert np.max(np.abs(np.hypot(p[:, 0], p[:, 1]) - 10.0)) < EXACT_MM
    assert s.trimmed_area_mm2 == pytest.approx(2 * math.pi * 10.0 * 20.0, rel=1e-9)  # OCCT's
    assert s.area_mm2 == pytest.approx(2 * math.pi * 10.0 * 20.0, rel=1e-8)  # finplan's quadrature
    # the seam closes the trim: it spans the whole (u, v) square
    lo, hi = s.trim_uv[0].min(axis=0), s.trim_uv[0].max(axis=0)
    assert lo.tolist() == pytest.approx([0, 0], abs=1e-12) and hi.tolist() == pytest.approx([1, 1], abs=1e-12)
    w = IGESControl_Writer("MM", 1)
    w.AddShape(shell)
    w.ComputeModel()
    assert w.Write(str(tmp_path / "cyl.igs"))
    info = surface_info(tmp_path / "cyl.igs")
    assert len(info["faces"]) == 3
    top = load_surface(f"{tmp_path / 'cyl.igs'}#face=1")
    assert top.trimmed_area_mm2 == pytest.approx(math.pi * 100.0, rel=1e-9)


def test_unreadable_step_is_one_error(tmp_path, capfd):
    bad = tmp_path / "bad.step"
    bad.write_text("not a STEP file\n")
    with pytest.raises(SurfaceError, match="OCCT cannot read the file as STEP"):
        load_surface(bad)
    with pytest.raises(FileInputError, match="surface file not found"):
        load_surface(tmp_path / "none.step#face=0")
    assert "ERR" not in capfd.readouterr().out  # OCCT's own messages are silenced


def test_mesh_from_step_within_the_chordal_tolerance(parts):
    m = load_surface(f"{parts['rcyl']}#mesh=0.01")
    assert m.kind == "mesh"
    v = np.asarray(m.mesh.vertices)
    assert np.max(np.abs(np.hypot(v[:, 0], v[:, 1]) - 40.0)) < 1e-6  # vertices on the part
    # the facets' centres sag inside the cylinder by at most the chordal tolerance
    c = np.asarray(m.mesh.triangles_center)
    sag = 40.0 - np.hypot(c[:, 0], c[:, 1])
    assert sag.max() <= 0.01 + 1e-9 and sag.min() > -1e-9
    coarse = load_surface(f"{parts['rcyl']}#mesh=0.5")
    assert len(coarse.mesh.faces) < len(m.mesh.faces)


def test_without_ocp_the_error_names_the_extra(monkeypatch, parts, tmp_path):
    import builtins

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # no face of the part cached yet

    real = builtins.__import__

    def no_ocp(name, *a, **k):
        if name == "OCP" or name.startswith("OCP."):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ocp)
    with pytest.raises(FileInputError, match=r"pip install 'finplan\[cad\]'"):
        load_surface(parts["bicubic"])


# -- patterns respect the trim -------------------------------------------------------


def _recipe(tmp_path, surface, path_yaml, extra=""):
    from finplan.recipe import load_recipe

    text = (f"recipe: 1\nname: step-part\nseed: 0\nsurface: {surface}\n"
            "tool: {diameter_mm: 4, contact_angle_deg: 0}\n"
            f"path: {path_yaml}\n"
            "motion: {feed_mm_s: 20, accel_mm_s2: 800, jerk_mm_s3: 8000, profile: trapezoid, corner: stop}\n"
            "machine: {max_feed_mm_s: 50}\n" + extra)
    p = tmp_path / "r.yaml"
    p.write_text(text)
    return load_recipe(p)


def _check_in_trim(points, face):
    """Every point outside the hole and inside the outer boundary, and on the face per OCCT."""
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf

    d = np.hypot(points[:, 0] - HOLE_C[0], points[:, 1] - HOLE_C[1])
    assert d.min() >= HOLE_R - 0.02, f"a point lies {HOLE_R - d.min():.3g} mm inside the hole"
    assert points[:, 0].min() >= -1e-6 and points[:, 0].max() <= 100.0 + 1e-6
    assert points[:, 1].min() >= -1e-6 and points[:, 1].max() <= 80.0 + 1e-6
    surf = BRep_Tool.Surface_s(face)
    for p in points[:: max(1, len(points) // 200)]:
        proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), surf)
        assert proj.LowerDistance() < EXACT_MM  # the path's points are OCCT's face, to 1e-9 mm


@pytest.mark.parametrize("path_yaml", ["{pattern: zigzag, stepover_mm: 4.0, chord_tol_mm: 0.01}",
                                       "{pattern: hilbert, order: 5, chord_tol_mm: 0.01}",
                                       "{pattern: hilbert, order: 4, chord_tol_mm: 0.01, spacing: uv}"])
def test_patterns_stay_inside_the_trim(tmp_path, parts, path_yaml):
    from finplan.toolpaths import generate_toolpath

    r = _recipe(tmp_path, parts["holed"], path_yaml)
    s = load_surface(r.surface)
    tp = generate_toolpath(s, r.path, r.tool)
    pts = np.asarray(tp.points_mm)
    _check_in_trim(pts, occt_face(parts["holed"]))
    # the path covers the face around the hole: points on all four sides of it
    dx, dy = pts[:, 0] - HOLE_C[0], pts[:, 1] - HOLE_C[1]
    for side in (dx > HOLE_R, dx < -HOLE_R, dy > HOLE_R, dy < -HOLE_R):
        assert side.sum() > 10


def test_done_when_trimmed_hilbert_to_gcode_accepted_by_rs274(tmp_path, parts, cli):
    """A STEP part written by OCCT: a trimmed Hilbert path inside its trim, on OCCT's face, to G-code."""
    from finplan.planning import plan
    from finplan.program import write_trajectory

    r = _recipe(tmp_path, f"{parts['holed']}#face=0", "{pattern: hilbert, order: 5, chord_tol_mm: 0.01}",
                "output: {safe_height_mm: 15, five_axis: false, decimals: 4}\n")
    p = plan(r)
    pts = np.asarray(p.trajectory.points_mm)
    _check_in_trim(pts, occt_face(parts["holed"]))
    out = write_trajectory(p.trajectory, r, tmp_path / "part.ngc")
    text = out.read_text()
    assert sum(line.startswith("G1 ") for line in text.splitlines()) > 500
    if shutil.which("rs274"):
        res = subprocess.run(["rs274", "-g", str(out), str(tmp_path / "out.canon")], stdin=subprocess.DEVNULL,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        canon = (tmp_path / "out.canon").read_text()
        feeds = [line for line in canon.splitlines() if "STRAIGHT_FEED" in line]
        assert len(feeds) > 500
    # the command line lists the part's faces
    code, txt, err = cli("surface", "info", parts["holed"])
    assert code == 0, err
    assert "bspline" in txt and "#face=N" in txt


def test_projected_box_region_on_a_trimmed_face(tmp_path, parts):
    """A box region projected onto the face: fine beside the hole, refused where it covers the hole."""
    from finplan.errors import ProjectionError
    from finplan.toolpaths import generate_toolpath

    beside = _recipe(tmp_path, parts["holed"],
                     "{pattern: zigzag, stepover_mm: 3.0, chord_tol_mm: 0.01, region: {box_mm: [[5, 5], [30, 70]]}}")
    tp = generate_toolpath(load_surface(beside.surface), beside.path, beside.tool)
    _check_in_trim(np.asarray(tp.points_mm), occt_face(parts["holed"]))
    over = _recipe(tmp_path, parts["holed"],
                   "{pattern: zigzag, stepover_mm: 3.0, chord_tol_mm: 0.01, region: {box_mm: [[30, 20], [70, 60]]}}")
    with pytest.raises(ProjectionError, match="outside the face's trim"):
        generate_toolpath(load_surface(over.surface), over.path, over.tool)


def test_sample_part_is_the_die_with_a_hole():
    """surfaces/die-holed.step (written by OCCT from die.json): the die's own net, and a hole in its trim."""
    from conftest import RECIPES, SURFACES

    die = load_surface(SURFACES / "die.json")
    part = load_surface(f"{SURFACES / 'die-holed.step'}#face=0")
    # STEP keeps ~15 significant digits: the knots within 1e-12, the poles within 1e-9 mm
    assert np.allclose(part.knots_u, die.knots_u, rtol=0, atol=1e-12)
    assert np.allclose(part.knots_v, die.knots_v, rtol=0, atol=1e-12)
    assert np.max(np.abs(part.control_points_mm - die.control_points_mm)) < EXACT_MM
    assert len(part.trim_uv) == 2
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    tr = plan(load_recipe(RECIPES / "step-die-holed-hilbert.yaml")).trajectory
    assert np.hypot(tr.points_mm[:, 0] - 20.0, tr.points_mm[:, 1] + 10.0).min() >= 15.0 - 0.02


@pytest.mark.parametrize("path_yaml", ["{pattern: zigzag, stepover_mm: 3.0, chord_tol_mm: 0.01}",
                                       "{pattern: zigzag, stepover_mm: 3.0, chord_tol_mm: 0.01, angle_deg: 90}",
                                       "{pattern: hilbert, order: 5, chord_tol_mm: 0.01}",
                                       "{pattern: hilbert, order: 5, chord_tol_mm: 0.01, margin_mm: 2}"])
def test_patterns_stay_out_of_a_notch(tmp_path, parts, path_yaml):
    """The links of a pass (zigzag) or of the Hilbert order go round the notch, not across it."""
    from finplan.toolpaths import generate_toolpath

    r = _recipe(tmp_path, parts["notched"], path_yaml)
    s = load_surface(r.surface)
    assert len(s.trim_uv) == 1
    pts = np.asarray(generate_toolpath(s, r.path, r.tool).points_mm)
    d = np.hypot(pts[:, 0] - NOTCH_C[0], pts[:, 1] - NOTCH_C[1])
    assert d.min() >= NOTCH_R + r.path.margin_mm - 0.02
    assert pts[:, 0].min() >= -1e-6 and (pts[:, 1] > NOTCH_C[1] + NOTCH_R).sum() > 10


def test_box_faces_point_outwards_and_its_mesh_is_closed(tmp_path):
    """A solid's faces keep OCCT's orientation: every normal points out of the box."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox

    box = write_step(BRepPrimAPI_MakeBox(10.0, 20.0, 30.0).Shape(), tmp_path / "box.step")
    info = surface_info(box)
    assert info["watertight"] and [f["type"] for f in info["faces"]] == ["plane"] * 6
    assert info["area_mm2"] == pytest.approx(2 * (200 + 300 + 600), rel=1e-9)
    centre = np.array([5.0, 10.0, 15.0])
    for i in range(6):
        s = load_surface(f"{box}#face={i}")
        smp = s.evaluate([0.5], [0.5])
        out = smp.points_mm[0] - centre
        n = smp.normals[0]
        assert np.count_nonzero(np.abs(n) > 1 - EXACT_MM) == 1 and n @ out > 0
    m = load_surface(f"{box}#mesh")
    assert m.info()["watertight"] and m.area_mm2 == pytest.approx(2200.0, rel=1e-12)


def test_hilbert_through_a_neck(tmp_path):
    """A dumbbell face (two ends joined by a 6 mm neck): coarse cells cannot link inside, fine ones do."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox

    from finplan.errors import PathError
    from finplan.toolpaths import generate_toolpath

    bic = BRepBuilderAPI_MakeFace(bicubic_surface(), 1e-7).Face()
    lower = BRepPrimAPI_MakeBox(gp_Pnt(30, -10, -50), gp_Pnt(70, 37, 50)).Shape()
    upper = BRepPrimAPI_MakeBox(gp_Pnt(30, 43, -50), gp_Pnt(70, 90, 50)).Shape()
    part = write_step(BRepAlgoAPI_Cut(BRepAlgoAPI_Cut(bic, lower).Shape(), upper).Shape(), tmp_path / "neck.step")
    coarse = _recipe(tmp_path, part, "{pattern: hilbert, order: 3, chord_tol_mm: 0.01}")
    with pytest.raises(PathError, match="not connected at order 3.*raise path.order"):
        generate_toolpath(load_surface(coarse.surface), coarse.path, coarse.tool)
    fine = _recipe(tmp_path, part, "{pattern: hilbert, order: 5, chord_tol_mm: 0.01}")
    pts = np.asarray(generate_toolpath(load_surface(fine.surface), fine.path, fine.tool).points_mm)
    mid = (pts[:, 0] > 30.0 + 0.02) & (pts[:, 0] < 70.0 - 0.02)
    assert mid.sum() > 20  # the path crosses through the neck ...
    assert pts[mid, 1].min() >= 37.0 - 0.02 and pts[mid, 1].max() <= 43.0 + 0.02  # ... and only there
    assert (pts[:, 0] < 30).sum() > 100 and (pts[:, 0] > 70).sum() > 100


def test_located_faces_keep_their_placement(tmp_path):
    """A moved shape (a TopLoc_Location, as assemblies place parts): faces and meshes where OCCT puts them."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.gp import gp_Trsf, gp_Vec
    from OCP.TopLoc import TopLoc_Location

    from finplan.geometry.step import face_surface, shape_mesh

    t = gp_Trsf()
    t.SetTranslation(gp_Vec(100.0, 200.0, 300.0))
    moved = BRepPrimAPI_MakeBox(10.0, 20.0, 30.0).Shape().Moved(TopLoc_Location(t))
    top = face_surface(faces_of(moved)[5])
    assert top.evaluate([0.5], [0.5]).points_mm[0].tolist() == pytest.approx([105.0, 210.0, 330.0], abs=EXACT_MM)
    box_mm = np.array([[100, 200, 300], [110, 220, 330]])
    assert np.max(np.abs(shape_mesh(moved, 0.01).bounds_mm - box_mm)) < EXACT_MM
    back = write_step(moved, tmp_path / "moved.step")
    assert np.max(np.abs(np.array(surface_info(back)["bounds_mm"]) - box_mm)) < 1e-6


# -- the face cache ------------------------------------------------------------------


def _same_face(a, b) -> None:
    for name in ("degree_u", "degree_v", "face_index", "face_type", "trimmed_area_mm2", "kind", "rational",
                 "_sign", "_dom_u", "_dom_v"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("knots_u", "knots_v", "control_points_mm", "weights", "trimmed_bounds_mm"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.trim_uv) == len(b.trim_uv) and all(np.array_equal(x, y) for x, y in zip(a.trim_uv, b.trim_uv))
    u, v = np.meshgrid(np.linspace(0, 1, 17), np.linspace(0, 1, 11), indexing="ij")
    sa, sb = a.evaluate(u, v), b.evaluate(u, v)
    assert np.array_equal(sa.points_mm, sb.points_mm) and np.array_equal(sa.normals, sb.normals)
    assert a.info() == b.info()


@pytest.mark.parametrize("name", ["holed", "rcyl", "acyl", "bicubic"])
def test_a_face_read_back_from_the_cache_is_the_same_surface(monkeypatch, tmp_path, parts, name):
    from finplan.geometry import step

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    calls = []
    real = step._load_cad
    monkeypatch.setattr(step, "_load_cad", lambda *a: calls.append(1) or real(*a))
    cold = load_surface(parts[name])
    entries = list(step.face_cache_dir().glob("*.npz"))
    assert len(entries) == 1 and calls == [1]
    warm = load_surface(parts[name])
    assert calls == [1]  # read from the cache, not from the part
    _same_face(cold, warm)
    assert warm.source == cold.source
    ref = step.load_cad(parts[name], cache=False)  # and from the part again, the cache bypassed
    _same_face(ref, warm)
    assert calls == [1, 1]


def test_the_face_cache_is_keyed_by_the_face_and_the_file(monkeypatch, tmp_path, parts):
    import os
    import shutil

    from finplan.geometry import step

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    part = tmp_path / "part.step"
    shutil.copy(parts["holed"], part)
    a = load_surface(f"{part}#face=0")
    load_surface(part)  # the only face, asked for without a suffix: an entry of its own
    assert len(list(step.face_cache_dir().glob("*.npz"))) == 2
    st = part.stat()
    os.utime(part, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the part touched: read again
    b = load_surface(f"{part}#face=0")
    assert len(list(step.face_cache_dir().glob("*.npz"))) == 3
    _same_face(a, b)
    with pytest.raises(SurfaceError, match="face 3 does not exist"):  # an error is not cached
        load_surface(f"{part}#face=3")
    load_surface(f"{part}#mesh")  # nor is a mesh
    assert len(list(step.face_cache_dir().glob("*.npz"))) == 3


def test_a_corrupt_entry_is_read_again_and_no_cache_bypasses_it(monkeypatch, tmp_path, parts):
    from finplan.geometry import step

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    a = load_surface(parts["bicubic"])
    (entry,) = step.face_cache_dir().glob("*.npz")
    entry.write_bytes(b"not an npz")
    b = load_surface(parts["bicubic"])
    _same_face(a, b)
    assert entry.stat().st_size > 100  # written again
    monkeypatch.setenv("FINPLAN_NO_CACHE", "1")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache2"))
    load_surface(parts["bicubic"])
    assert not step.face_cache_dir().exists()


def test_a_cached_face_loads_without_importing_occt(tmp_path, parts):
    """The point of the cache: a second command on the part never imports OCCT's bindings (about 1 s)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    code = ("import sys; from finplan.geometry import load_surface; s = load_surface(sys.argv[1]); "
            "print(len(s.trim_uv), any(m == 'OCP' or m.startswith('OCP.') for m in sys.modules))")
    first = subprocess.run([sys.executable, "-c", code, str(parts["holed"])], env=env, capture_output=True,
                           text=True, check=True).stdout.split()
    second = subprocess.run([sys.executable, "-c", code, str(parts["holed"])], env=env, capture_output=True,
                            text=True, check=True).stdout.split()
    assert first == ["2", "True"] and second == ["2", "False"]
