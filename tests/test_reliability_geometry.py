"""Degenerate and huge surfaces, and paths too fine to plan (issue 16: D4, D10 except meshes, D7's point caps).

* D4: a NURBS net whose points are collinear (zero area) or all equal has no normal; it used to pass
  ``surface info`` and plan NaN orientations (``Anan Bnan`` in five-axis G-code). Now the surface
  itself refuses: ``surface is degenerate (...) at u=..., v=...``; and a trajectory whose orientation
  is not finite never leaves :func:`build_trajectory` (the last line of defence).
* D10: huge or tiny analytic surfaces, 1e300 control points and 1e-300 / 1e300 weights gave numpy
  RuntimeWarnings, ``Infinity`` in JSON, or ``repeats may not contain negative values`` from the
  chord subdivision's int64 cast. Now one ``Error:`` line naming the bound, no warning.
* D7: a stepover of 1e-3 mm, a chord tolerance of 1e-12 mm, a spacing of 1e-6 mm or a 10 km plate
  planned for minutes into many GB. Now the point count is estimated from cheap quantities and
  refused (exit 2, naming it and the 5,000,000 bound) before any point is made; the tests check that
  refusal comes before the work by making the big allocations of the old code fail at once.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from finplan.errors import PathError, SurfaceError

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"

#: an array the planners size from a count larger than this means the work was started
BIG = 2_000_000


def _geomdl(path: Path, points, weights=None) -> Path:
    """A 4 x 4 cubic geomdl JSON surface with open uniform knots."""
    data = {"degree_u": 3, "degree_v": 3, "knotvector_u": [0, 0, 0, 0, 1, 1, 1, 1],
            "knotvector_v": [0, 0, 0, 0, 1, 1, 1, 1], "size_u": 4, "size_v": 4,
            "control_points": {"points": [list(map(float, p)) for p in points]}}
    if weights is not None:
        data["control_points"]["weights"] = list(weights)
    path.write_text(json.dumps({"shape": {"type": "surface", "count": 1, "data": [data]}}))
    return path


GRID = [(10.0 * i, 10.0 * j, 0.0) for i in range(4) for j in range(4)]

JSON_CASES = {
    "collinear": ([(i, 0, 0) for i in range(16)], None, "surface is degenerate (zero area"),
    "collinear-diagonal": ([(i, 2 * i, 3 * i) for i in range(16)], None, "surface is degenerate (zero area"),
    "all-same": ([(1, 2, 3)] * 16, None, "surface is degenerate (zero area"),
    "points-huge": ([(x * 1e299, y * 1e299, 0) for x, y, _ in GRID], None, "coordinates beyond +-1,000,000,000 mm"),
    "weights-huge-ratio": (GRID, [1e-300 if k % 2 else 1e300 for k in range(16)], "weights: the largest"),
}

YAML_CASES = {
    "plane-tiny": ("kind: plane\nsize_mm: [1e-300, 1e-300]\n", "below the length tolerance"),
    "plane-huge": ("kind: plane\nsize_mm: [1e300, 1e300]\n", "beyond the 1,000,000,000 mm"),
    "plane-1e12": ("kind: plane\nsize_mm: [1e12, 1e12]\n", "beyond the 1,000,000,000 mm"),
    "sphere-tiny": ("kind: sphere_cap\nradius_mm: 1e-300\nhalf_angle_deg: 20\n", "below the length tolerance"),
    "saddle-huge-height": ("kind: saddle\nsize_mm: [120, 120]\nheight_mm: 1e308\n", "height_mm: 1e+308 mm"),
}


def _surface(tmp_path: Path, case: str) -> tuple[Path, str]:
    if case in JSON_CASES:
        pts, w, msg = JSON_CASES[case]
        return _geomdl(tmp_path / f"{case}.json", pts, w), msg
    text, msg = YAML_CASES[case]
    p = tmp_path / f"{case}.yaml"
    p.write_text(text)
    return p, msg


def _recipe(tmp_path: Path, surface: Path, path: str = "{pattern: hilbert, order: 3, chord_tol_mm: 0.01}") -> Path:
    r = tmp_path / "r.yaml"
    r.write_text(f"recipe: 1\nname: t\nsurface: {surface.name}\ntool: {{diameter_mm: 4, contact_angle_deg: 10}}\n"
                 f"path: {path}\nmotion: {{feed_mm_s: 12.5, accel_mm_s2: 500, jerk_mm_s3: 5000}}\n"
                 "machine: {max_feed_mm_s: 50, max_accel_mm_s2: 1000}\n")
    return r


def _invoke(cli, *args):
    """(exit code, stdout, stderr, RuntimeWarnings raised) of an in-process CLI call."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = cli(*args)
    return code, out, err, [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


def _one_error(err: str, message: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], err
    assert "\n" not in lines[0] and "Traceback" not in err


# -- D4 / D10: the surface refuses ---------------------------------------------------------------


@pytest.mark.parametrize("case", sorted(JSON_CASES) + sorted(YAML_CASES))
def test_surface_info_refuses_degenerate_and_out_of_range_surfaces(tmp_path, cli, case):
    surf, message = _surface(tmp_path, case)
    code, out, err, runtime = _invoke(cli, "surface", "info", surf, "--format", "json")
    assert code == 2, (out, err)
    _one_error(err, message)
    assert out.strip() == "" and runtime == []


@pytest.mark.parametrize("case", ["collinear", "all-same", "points-huge", "plane-tiny", "sphere-tiny",
                                  "saddle-huge-height"])
def test_path_generate_refuses_them_without_a_warning_or_a_file(tmp_path, cli, case):
    surf, message = _surface(tmp_path, case)
    out_ngc = tmp_path / "p.ngc"
    code, out, err, runtime = _invoke(cli, "path", "generate", _recipe(tmp_path, surf), "-o", out_ngc,
                                      "--set", "output.five_axis=true")
    assert code == 2, (out, err)
    _one_error(err, message)
    assert runtime == [] and not out_ngc.exists()


@pytest.mark.parametrize("knots, message", [
    ([0, 0, 0, 0, 1e-200, 1, 1, 1, 1], "knots_u: the knot span [0, 1e-200] is shorter than 1e-12"),
    ([-1e308] * 4 + [0] + [1e308] * 4, "knots_u: knots must lie within"),
])
def test_knots_that_put_derivatives_out_of_range_are_refused(tmp_path, cli, knots, message):
    """A span of 1e-200 gives derivatives of 1e200 (their squares overflow); knots of 1e308 overflow their spans."""
    data = {"degree_u": 3, "degree_v": 3, "knotvector_u": knots, "knotvector_v": [0, 0, 0, 0, 1, 1, 1, 1],
            "size_u": 5, "size_v": 4,
            "control_points": {"points": [[10.0 * i, 10.0 * j, float((i * j) % 3)] for i in range(5) for j in range(4)]}}
    surf = tmp_path / "knots.json"
    surf.write_text(json.dumps({"shape": {"type": "surface", "count": 1, "data": [data]}}))
    code, out, err, runtime = _invoke(cli, "surface", "info", surf, "--format", "json")
    assert code == 2, (out, err)
    _one_error(err, message)
    assert runtime == []


def test_degenerate_message_names_where(tmp_path):
    from finplan.geometry import load_surface

    surf, _ = _surface(tmp_path, "collinear")
    with pytest.raises(SurfaceError, match=r"surface is degenerate \(.*\) at u=[-0-9.e]+, v=[-0-9.e]+$"):
        load_surface(surf)


def test_a_partly_collinear_net_is_refused_where_it_is_sampled():
    """Two of the four rows of the net lie on one line: the surface has no normal along u = 1 (and near it)."""
    from finplan.geometry.nurbs import NurbsSurface

    net = np.array([[[10.0 * i, 10.0 * j, 0.0] for j in range(4)] for i in range(4)])
    # the last two rows on the x axis: at u = 1, S_v (along the last row) and S_u (last minus
    # next-to-last row) are both along x
    net[3] = [[30.0 + k, 0.0, 0.0] for k in range(4)]
    net[2] = [[20.0 + k, 0.0, 0.0] for k in range(4)]
    with pytest.raises(SurfaceError, match="surface is degenerate"):
        s = NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], net)
        s.evaluate(np.array([1.0]), np.array([0.5]))


def test_a_collapsed_edge_still_has_normals():
    """A pole (a row of equal control points, as on a revolved cap) is not degenerate: the nudge gives it a normal."""
    from finplan.geometry.nurbs import NurbsSurface

    net = np.array([[[10.0 * i * (j - 1.5), 10.0 * i, 5.0 * i] for j in range(4)] for i in range(4)])
    s = NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], net)
    n = s.evaluate(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.5, 0.5])).normals
    assert np.all(np.isfinite(n)) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # and the degenerate-at-a-point refusal is what the old tree lacked
    flat = np.array([[[float(i), 0.0, 0.0] for _ in range(4)] for i in range(4)])
    with pytest.raises(SurfaceError, match="surface is degenerate"):
        NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], flat)


def test_weights_are_rescaled_without_changing_the_surface():
    """Weights scaled by 2^900 (past the float range once multiplied by the net) are scaled back by a power of two:
    the same bits as the original weights give, no warning."""
    from finplan.geometry.nurbs import NurbsSurface

    net = np.array([[[10.0 * i, 10.0 * j, (i - 1.5) * (j - 1.5)] for j in range(4)] for i in range(4)])
    w = np.linspace(0.5, 2.0, 16).reshape(4, 4)
    kv = [0, 0, 0, 0, 1, 1, 1, 1]
    u, v = np.meshgrid(np.linspace(0, 1, 7), np.linspace(0, 1, 7), indexing="ij")
    ref = NurbsSurface(3, 3, kv, kv, net, w).evaluate(u, v)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        big = NurbsSurface(3, 3, kv, kv, net, w * 2.0 ** 900).evaluate(u, v)
    assert np.array_equal(ref.points_mm, big.points_mm) and np.array_equal(ref.normals, big.normals)


def test_a_refusal_in_a_subprocess_is_one_stderr_line(tmp_path):
    """As the user sees it: no RuntimeWarning printed beside the Error: line."""
    surf, message = _surface(tmp_path, "plane-tiny")
    proc = subprocess.run([sys.executable, "-m", "finplan", "path", "generate", str(_recipe(tmp_path, surf)),
                           "-o", str(tmp_path / "p.csv")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("Error: ") and message in proc.stderr


# -- the last line of defence: orientations finite before any writer ---------------------------------


def test_a_nan_normal_never_leaves_build_trajectory():
    from finplan.recipe import MotionSpec, ToolSpec
    from finplan.toolpaths.model import Toolpath, arc_length
    from finplan.trajectory.build import build_trajectory

    pts = np.column_stack([np.linspace(0.0, 10.0, 11), np.zeros(11), np.zeros(11)])
    nrm = np.tile([0.0, 0.0, 1.0], (11, 1))
    nrm[4] = np.nan
    s = arc_length(pts)
    tp = Toolpath(pts, nrm, s, np.array([0, 10]), np.zeros(0), "test",
                  lambda q: (np.interp(q, s, pts[:, 0]), None), meta={})
    with pytest.raises(PathError, match=r"trajectory: sample 4 at \[4\.0, 0\.0, 0\.0\] mm: the tool orientation"):
        build_trajectory(tp, ToolSpec(diameter_mm=4.0), MotionSpec(feed_mm_s=10.0, accel_mm_s2=500.0))


# -- D7 / D10: point caps, checked before the work ---------------------------------------------------


class _GuardedNumpy:
    """numpy for one planning module, except that the arrays sized from point counts refuse to be big.

    The old code built them (``np.repeat`` of the chord subdivision, ``np.linspace`` of a curve's
    parameters) before failing after minutes or GB; a refusal made before the work never calls them
    with a big count.
    """

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def repeat(a, repeats, axis=None):
        r = np.asarray(repeats)
        total = int(r.sum()) if r.ndim else int(r) * np.size(a)
        if np.any(r < 0) or total > BIG:
            raise AssertionError(f"the work started: np.repeat to {total:,} elements")
        return np.repeat(a, repeats, axis=axis)

    @staticmethod
    def linspace(start, stop, num=50, *args, **kwargs):
        if num > BIG:
            raise AssertionError(f"the work started: np.linspace of {num:,} values")
        return np.linspace(start, stop, num, *args, **kwargs)


@pytest.fixture
def guarded(monkeypatch):
    import finplan.program.gcode_read as gcode_read
    import finplan.toolpaths.model as model
    import finplan.toolpaths.nurbs as nurbs
    import finplan.toolpaths.program as program
    import finplan.toolpaths.zigzag as zigzag

    for mod in (model, nurbs, program, gcode_read):
        monkeypatch.setattr(mod, "np", _GuardedNumpy())
    calls = []
    clip = zigzag._clip_line

    def counted(*a, **k):
        calls.append(1)
        if len(calls) > 5_000:
            raise AssertionError("the work started: more than 5,000 zigzag passes clipped")
        return clip(*a, **k)

    monkeypatch.setattr(zigzag, "_clip_line", counted)
    return calls


PLATE_10KM = "kind: plane\nsize_mm: [1e7, 1e7]\n"

CAP_CASES = {
    "zigzag-stepover-1e-3": ("die-zigzag.yaml", ["path.stepover_mm=1e-3"], "zigzag passes (path.stepover_mm 0.001 mm)"),
    "zigzag-stepover-6e-4": ("die-zigzag.yaml", ["path.stepover_mm=6e-4"], "path.stepover_mm 0.0006 mm"),
    "chord-tol-tiny": ("die-hilbert4.yaml", ["path.chord_tol_mm=1e-12"], "from path.chord_tol_mm 1e-12 mm"),
    "max-spacing-tiny": ("die-hilbert4.yaml", ["path.max_spacing_mm=1e-6"], "1e-06 mm (path.max_spacing_mm)"),
    "zigzag-max-spacing-tiny": ("die-zigzag.yaml", ["path.max_spacing_mm=1e-6"], "1e-06 mm (path.max_spacing_mm)"),
    "nurbs-chord-tol-tiny": ("violin-nurbs.yaml", ["path.chord_tol_mm=1e-12"], "the nurbs curve"),
    "nurbs-max-spacing-tiny": ("violin-nurbs.yaml", ["path.max_spacing_mm=1e-7"], "path.max_spacing_mm 1e-07 mm"),
    "program-max-spacing-tiny": ("sim-seed004-program.yaml", ["path.max_spacing_mm=1e-7"],
                                 "at a point spacing of 1e-07 mm"),
}


@pytest.mark.parametrize("case", sorted(CAP_CASES))
def test_too_many_points_refused_before_the_work(tmp_path, cli, guarded, case):
    recipe, sets, message = CAP_CASES[case]
    out_csv = tmp_path / "p.csv"
    args = ["path", "generate", RECIPES / recipe, "-o", out_csv]
    for s in sets:
        args += ["--set", s]
    code, out, err, runtime = _invoke(cli, *args)
    assert code == 2, (out, err)
    errors = [ln for ln in err.splitlines() if ln.startswith("Error: ")]
    assert len(errors) == 1 and message in errors[0] and "more than the 5,000,000 a path may have" in errors[0], err
    assert "Traceback" not in err and runtime == [] and not out_csv.exists()


def test_a_10km_plate_is_refused_by_its_point_count(tmp_path, cli, guarded):
    plate = tmp_path / "plate.yaml"
    plate.write_text(PLATE_10KM)
    out_csv = tmp_path / "p.csv"
    code, out, err, runtime = _invoke(cli, "path", "generate", _recipe(tmp_path, plate), "-o", out_csv)
    assert code == 2, (out, err)
    _one_error(err, "2 mm (path.max_spacing_mm, the default) needs about 39,375,001 points")
    assert runtime == [] and not out_csv.exists()


def test_program_arcs_divided_past_the_cap_are_refused_before_the_work(tmp_path, cli, guarded):
    """Three 5 mm arcs at a chord tolerance of 1e-12 mm: 7.5 million points (1.7 GB, 11 s, before the cap)."""
    (tmp_path / "arc.ngc").write_text("G21 G90 G94 G17\nG0 X0 Y0 Z1\nG1 Z0 F300\nG2 X10 Y0 I5 J0 F300\n"
                                      "G2 X0 Y0 I-5 J0\nG2 X10 Y0 I5 J0\nM2\n")
    (tmp_path / "plate.yaml").write_text("kind: plane\nsize_mm: [100, 100]\n")
    recipe = _recipe(tmp_path, tmp_path / "plate.yaml", "{pattern: program, file: arc.ngc, chord_tol_mm: 1e-12}")
    out_csv = tmp_path / "p.csv"
    code, out, err, runtime = _invoke(cli, "path", "generate", recipe, "-o", out_csv)
    assert code == 2, (out, err)
    _one_error(err, "path.chord_tol_mm 1e-12 mm divides the program's 3 arcs (radius up to 5 mm) into about 7,451,857")
    assert runtime == [] and not out_csv.exists()


def test_subdivision_counts_beyond_int64_are_refused_not_cast():
    """A chart step so small that the piece counts overflow int64 (the old ``repeats may not contain negative values``)."""
    from finplan.recipe import PathSpec
    from finplan.toolpaths.model import polyline_toolpath
    from finplan.toolpaths.region import ChartProbe

    class Chart:
        kind, box = "plane", ((0.0, 0.0), (1.0, 1.0))

        def probe(self):
            return ChartProbe(stretch=1e300, curvature_per_mm=0.0)

        def sample(self, c):  # pragma: no cover - the refusal comes first
            raise AssertionError("sampled")

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(PathError, match="needs about more than 1e308 points"):
            polyline_toolpath(Chart(), np.array([[0.0, 0.0], [1e9, 0.0], [1e9, 1e9]]), PathSpec(), "test")

    from finplan.toolpaths.model import MAX_POINTS
    from finplan.trajectory.build import MAX_SAMPLES

    assert MAX_POINTS == MAX_SAMPLES  # a path of more points than a trajectory may have samples is refused first


def test_a_path_within_the_cap_still_plans(tmp_path, cli):
    """The caps leave ordinary recipes alone (the die raster at a 0.5 mm stepover: 237 passes)."""
    out_csv = tmp_path / "p.csv"
    code, out, err, runtime = _invoke(cli, "path", "generate", RECIPES / "die-zigzag.yaml", "-o", out_csv,
                                      "--set", "path.stepover_mm=0.5")
    assert code == 0, err
    assert out_csv.exists() and runtime == []


def test_hilbert_links_in_a_polygon_are_sampled_by_their_own_length(tmp_path, monkeypatch):
    """A U-shaped region: a few links jump the notch. Every link used to be sampled at the longest jump's rate
    (16 x its cells), 8^order work: order 9 took 116 s, order 10 about 15 min; now order 10 takes seconds."""
    import finplan.toolpaths.region as region
    from finplan.geometry import load_surface
    from finplan.recipe import PathSpec, RegionSpec, ToolSpec
    from finplan.toolpaths import generate_toolpath
    from finplan.toolpaths.hilbert import LINK_SAMPLES_PER_CELL

    (tmp_path / "plate.yaml").write_text("kind: plane\nsize_mm: [100, 100]\n")
    u_shape = [[-45, -45], [45, -45], [45, 45], [30, 45], [30, -30], [-30, -30], [-30, 45], [-45, 45]]
    sampled = []
    original = region.segments_inside

    def counting(chart, p, q, samples):
        sampled.append(len(p) * (samples - 1))
        return original(chart, p, q, samples)

    monkeypatch.setattr(region, "segments_inside", counting)
    tp = generate_toolpath(load_surface(tmp_path / "plate.yaml"),
                           PathSpec(pattern="hilbert", order=6, region=RegionSpec(polygon_mm=u_shape)), ToolSpec())
    cells = 4 ** 6
    # links of one cell each, a few notch jumps, and the neighbour graph's two links per cell
    assert tp.n > 1000 and sum(sampled) <= LINK_SAMPLES_PER_CELL * 4 * cells, sum(sampled)
