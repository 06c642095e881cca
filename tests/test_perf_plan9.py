"""The ninth pass on the plan: a NURBS surface's division and normals by ``finplan._fastgeom``
(``nurbs_rational``, ``unit_normals``): the same bits as the numpy arithmetic of
:meth:`NurbsSurface.derivatives` and :meth:`~NurbsSurface.evaluate`, which stays the reference
(``nurbs._fg = None``), on the shipped surfaces, random rational nets, the degenerate rows the nudge handles,
and the errors; the knot domain's end; and ``spin: minimal``'s compiled frames on paths with repeated
points (numpy's travel directions given)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from finplan.errors import SurfaceError
from finplan.geometry import nurbs as N

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(N._fg is None, reason="finplan._fastgeom not built")


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _both(monkeypatch, fn):
    """fn() with the compiled path, then with numpy's (the reference)."""
    fast = fn()
    with monkeypatch.context() as m:
        m.setattr(N, "_fg", None)
        ref = fn()
    return fast, ref


def _same_sample(a, b) -> None:
    assert a.points_mm.shape == b.points_mm.shape and a.normals.shape == b.normals.shape
    assert np.array_equal(_bits(a.points_mm), _bits(b.points_mm))
    assert np.array_equal(_bits(a.normals), _bits(b.normals))
    assert np.array_equal(a.hit, b.hit) and a.hit.shape == a.points_mm.shape[:-1] and a.face is None


def _params(rng, shape):
    u, v = rng.uniform(0.0, 1.0, shape), rng.uniform(0.0, 1.0, shape)
    flat_u, flat_v = u.reshape(-1), v.reshape(-1)
    flat_u[:4], flat_v[4:8] = [0.0, 1.0, 0.0, 1.0], [0.0, 1.0, 1.0, 0.0]  # the edges and corners
    return u, v


@pytest.mark.parametrize("name", ["die.json", "violin-top.yaml", "sphere-cap.yaml", "saddle.yaml",
                                  "curved-plate-r1000.yaml"])
def test_shipped_surfaces_same_bits(monkeypatch, name):
    from finplan.geometry import load_surface

    s = load_surface(ROOT / "surfaces" / name)
    assert isinstance(s, N.NurbsSurface)
    rng = np.random.default_rng(len(name))
    u, v = _params(rng, (70, 90))
    fast, ref = _both(monkeypatch, lambda: s.evaluate(u, v))
    _same_sample(fast, ref)
    df, dr = _both(monkeypatch, lambda: s.derivatives(u, v))
    for a, b in zip(df, dr):
        assert a.shape == (70, 90, 3) and np.array_equal(_bits(a), _bits(b))


def _random_surface(rng, rational: bool) -> N.NurbsSurface:
    pu, pv = int(rng.integers(1, 6)), int(rng.integers(1, 6))
    nu, nv = pu + int(rng.integers(1, 6)), pv + int(rng.integers(1, 6))

    def knots(p, n):
        inner = np.sort(rng.uniform(0.1, 0.9, n - p - 1))
        if len(inner) >= 2 and p >= 2:
            inner[1] = inner[0]  # a repeated knot
        lo, hi = rng.uniform(-3, 0), rng.uniform(1, 4)
        return np.concatenate([[lo] * (p + 1), lo + (hi - lo) * inner, [hi] * (p + 1)])

    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    net = np.stack([10.0 * i + rng.normal(0, 1, i.shape), 10.0 * j + rng.normal(0, 1, i.shape),
                    rng.normal(0, 5, i.shape)], axis=2)
    w = rng.uniform(0.2, 5.0, (nu, nv)) if rational else None
    return N.NurbsSurface(pu, pv, knots(pu, nu), knots(pv, nv), net, w)


@pytest.mark.parametrize("seed", range(12))
def test_random_nets_same_bits(monkeypatch, seed):
    rng = np.random.default_rng(100 + seed)
    s = _random_surface(rng, rational=seed % 3 != 0)
    u, v = _params(rng, (3001,))
    fast, ref = _both(monkeypatch, lambda: s.evaluate(u, v))
    _same_sample(fast, ref)
    # a scalar and a grid keep their shapes
    fs, rs = _both(monkeypatch, lambda: s.evaluate(0.25, 0.75))
    assert fs.points_mm.shape == (3,)
    _same_sample(fs, rs)
    fg_, rg_ = _both(monkeypatch, lambda: s.evaluate(*np.meshgrid(np.linspace(0, 1, 7), np.linspace(0, 1, 5),
                                                                   indexing="ij")))
    _same_sample(fg_, rg_)


def test_a_collapsed_edge_takes_the_nudged_normal_in_both(monkeypatch):
    """A pole (a row of equal control points): its rows are marked bad by the compiled pass and nudged as the
    numpy path nudges them, the other rows normalised in the pass: the same bits throughout."""
    net = np.array([[[10.0 * i * (j - 1.5), 10.0 * i, 5.0 * i] for j in range(4)] for i in range(4)])
    s = N.NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], net)
    u = np.concatenate([np.zeros(50), np.linspace(0, 1, 50)])
    v = np.concatenate([np.linspace(0, 1, 50), np.linspace(0, 1, 50)])
    fast, ref = _both(monkeypatch, lambda: s.evaluate(u, v))
    _same_sample(fast, ref)
    assert np.all(np.isfinite(fast.normals)) and np.allclose(np.linalg.norm(fast.normals, axis=1), 1.0)
    # the pole's rows were the compiled pass's bad ones
    pts, su, sv = (a.reshape(-1, 3) for a in s.derivatives(u, v))
    out, bad = np.full_like(pts, -7.0), np.zeros(len(pts), np.uint8)
    from finplan.tolerances import TOL

    nbad = N._fg.unit_normals(pts, su, sv, TOL.normal_rel, TOL.angle_rad, 1.0, out, bad)
    assert nbad == int(bad.sum()) and np.all(bad[:50] == 1) and np.all(bad[51:] == 0)
    assert np.all(out[bad == 1] == -7.0)  # left for the caller


def test_a_degenerate_point_and_an_overflow_give_the_same_errors(monkeypatch):
    net = np.array([[[10.0 * i, 10.0 * j, 0.0] for j in range(4)] for i in range(4)])
    net[3] = [[30.0 + k, 0.0, 0.0] for k in range(4)]
    net[2] = [[20.0 + k, 0.0, 0.0] for k in range(4)]
    ok = N.NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], net * 0 + np.array(
        [[[10.0 * i, 10.0 * j, float((i * j) % 3)] for j in range(4)] for i in range(4)]))
    with np.errstate(over="ignore"):
        ok._spline._ct[:3] *= 1e308  # the homogeneous sums overflow (no net the constructor accepts does)
    ok._spline._memo = None
    msgs = []
    for fg in (N._fg, None):
        monkeypatch.setattr(N, "_fg", fg)
        with pytest.raises(SurfaceError, match="surface is degenerate") as exc:  # refused on its check grid
            N.NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1], net)
        with pytest.raises(SurfaceError, match="overflow") as exc2:
            ok.evaluate(np.array([0.5, 0.25]), np.array([0.5, 0.75]))
        msgs.append((str(exc.value), str(exc2.value)))
    assert msgs[0] == msgs[1]


def test_nurbs_rational_flags_values_that_are_not_finite():
    h = np.array([[1.0, 2.0, 3.0, 0.0], [1.0, 2.0, 3.0, 2.0]])
    hu = np.ones((2, 4))
    hv = np.ones((2, 4))
    s, su, sv = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 3))
    assert N._fg.nurbs_rational(h, hu, hv, 1.0, 1.0, s, su, sv) == 1  # w = 0: infinite
    h[0, 3] = 4.0
    assert N._fg.nurbs_rational(h, hu, hv, 2.0, 3.0, s, su, sv) == 0
    w = h[:, 3:4]
    ref = h[:, :3] / w
    assert np.array_equal(s, ref)
    assert np.array_equal(su, (hu[:, :3] - hu[:, 3:4] * ref) / w * 2.0)
    assert np.array_equal(sv, (hv[:, :3] - hv[:, 3:4] * ref) / w * 3.0)
    with pytest.raises(ValueError):
        N._fg.nurbs_rational(h[:, :3].copy(), hu, hv, 1.0, 1.0, s, su, sv)


def test_the_plan_on_the_die_is_the_same_either_way(monkeypatch):
    import warnings

    from finplan.planning import plan
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    r = load_recipe(ROOT / "recipes" / "die-hilbert5.yaml", ["path.order=4"])
    fast, ref = _both(monkeypatch, lambda: plan(r).trajectory)
    for name in ("t_s", "points_mm", "quats_wxyz", "normals", "feed_mm_s"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert np.array_equal(_bits(a), _bits(b)), name


def test_a_knot_domain_whose_end_rounds_past_its_last_knot_evaluates_there():
    """t0 + 1 * (t1 - t0) is one ulp above t1 for these knots: the edge u = 1 (or v = 1) was outside the
    spline's domain, NaN, and the surface was refused as overflowing when made. Now the end is clamped:
    the corner is the net's corner (a clamped B-spline interpolates it), as geomdl evaluates it."""
    lo, hi = -1.124713600185999, 3.6916414029087266
    assert lo + 1.0 * (hi - lo) > hi
    net = np.array([[[10.0 * i, 10.0 * j, float((i * j) % 3)] for j in range(4)] for i in range(4)])
    k = [lo] * 4 + [hi] * 4
    s = N.NurbsSurface(3, 3, k, k, net)
    p = s.evaluate(np.array([1.0, 0.0, 1.0]), np.array([1.0, 1.0, 0.0])).points_mm
    assert np.allclose(p, [net[3, 3], net[0, 3], net[3, 0]], rtol=0, atol=1e-9)
    geomdl = pytest.importorskip("geomdl")
    from geomdl import BSpline

    g = BSpline.Surface()
    g.degree_u = g.degree_v = 3
    g.ctrlpts_size_u = g.ctrlpts_size_v = 4
    g.ctrlpts = net.reshape(-1, 3).tolist()
    g.knotvector_u = g.knotvector_v = k
    assert geomdl is not None
    assert np.allclose(p[0], g.evaluate_single((1.0, 1.0)), rtol=0, atol=1e-9)  # (its knots normalised)


# --- spin: minimal on a path with repeated points ------------------------------------------------------

def test_repeated_points_take_the_compiled_pass_with_numpys_directions(monkeypatch):
    """A move starting on a repeated point (a chord of zero, as the die's Hilbert paths have at some of their
    links) makes the compiled pass decline with its own directions; it is then run with numpy's travel
    directions (which carry a direction over the zero chord) instead of leaving every frame to numpy: the
    same bits as numpy's frames, for lead and tilt too."""
    from finplan.trajectory import spin

    sys_path = str(ROOT / "tests")
    monkeypatch.syspath_prepend(sys_path)
    from test_perf_path4 import _assert_frames_equal, _frames_both, _wavy_path

    p, nrm, b = _wavy_path(900, 4)
    p[b[5] + 1] = p[b[5]]  # the 5th inner move starts with a zero chord
    p[b[40]] = p[b[40] - 1]  # and a corner arrives along one
    p[301] = p[300]
    p[302] = p[300]  # three equal points inside a move
    calls = []
    real = spin._minimal_compiled
    monkeypatch.setattr(spin, "_minimal_compiled", lambda *a: calls.append((a[3] is None, real(*a))) or calls[-1][1])
    for th, ph in ((0.0, 0.0), (0.17, 0.05)):
        calls.clear()
        fast = spin.spin_frames(p, nrm, b, "minimal", contact_angle_rad=th, tilt_angle_rad=ph)
        assert [(own, r is None) for own, r in calls] == [(True, True), (False, False)]
        with monkeypatch.context() as m:
            m.setattr(spin, "_fg", None)
            ref = spin.spin_frames(p, nrm, b, "minimal", contact_angle_rad=th, tilt_angle_rad=ph)
        _assert_frames_equal(fast, ref)


def test_the_die_hilbert_plan_takes_the_compiled_frames(monkeypatch):
    """The shipped main recipe's path has repeated points: its frames come from the compiled pass (the second
    call, numpy's directions given), the same quaternions as numpy's."""
    import warnings

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.trajectory import spin

    warnings.simplefilter("ignore")
    calls = []
    real = spin._minimal_compiled
    monkeypatch.setattr(spin, "_minimal_compiled", lambda *a: calls.append(real(*a)) or calls[-1])
    r = load_recipe(ROOT / "recipes" / "die-hilbert5.yaml")
    fast = plan(r).trajectory
    assert len(calls) == 2 and calls[0] is None and calls[1] is not None
    with monkeypatch.context() as m:
        m.setattr(spin, "_fg", None)
        ref = plan(r).trajectory
    assert np.array_equal(_bits(fast.quats_wxyz), _bits(ref.quats_wxyz))
    assert np.array_equal(_bits(fast.points_mm), _bits(ref.points_mm))


def test_the_spline_shared_with_a_helper_thread_gives_the_same_bits(monkeypatch):
    """bspline3 on pieces of the rows, on two threads (the rows are independent): the same bits as one call."""
    from finplan import threads
    from finplan.geometry import bspline as B
    from finplan.geometry import load_surface

    s = load_surface(ROOT / "surfaces" / "die.json")
    xi = np.random.default_rng(3).uniform(0.0, 1.0, (5001, 2))
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    monkeypatch.setattr(B, "THREAD_MIN_POINTS", 10)
    assert len(threads.row_pieces(len(xi), B.THREAD_MIN_POINTS)) == threads.THREAD_PIECES
    two = s._spline.evaluate3(xi)
    monkeypatch.setattr(B, "THREAD_MIN_POINTS", 10**9)
    one = s._spline.evaluate3(xi)
    for a, b in zip(two, one):
        assert np.array_equal(_bits(a), _bits(b))


@pytest.mark.parametrize("density", [0.0, 1e-5, 0.1, 0.25, 0.26, 0.9, 1.0])
def test_the_gcode_readers_forward_fill_by_repeats_is_the_same(density):
    """gcode_read._ffill_float by repeating each value up to the next (few values) against the running
    index of the values (the reference, written out here): the same values, the default before the first,
    signed zeros and dtype kept."""
    from finplan.program.gcode_read import _ffill_float

    rng = np.random.default_rng(int(density * 1000))
    n = 4001
    here = np.full(n, np.nan)
    m = rng.random(n) < density
    here[m] = rng.choice([-0.0, 0.0, 1.5, 20.0, 90.0, -7.25], m.sum())
    idx = np.where(here == here, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    ref = np.where(idx >= 0, here[np.maximum(idx, 0)], -1.0)
    got = _ffill_float(here, -1.0)
    assert got.dtype == np.float64 and np.array_equal(_bits(got), _bits(ref))
    assert np.array_equal(_bits(_ffill_float(np.full(3, np.nan), 21.0)), _bits(np.full(3, 21.0)))
    assert _ffill_float(np.zeros(0), 1.0).shape == (0,)


# --- regions: the even-odd test by bands ------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(40))
def test_point_in_polygon_by_bands_answers_as_every_edge_does(seed):
    """Each edge against the points in its y band only: the same answers as every point against every edge
    (the reference), on star polygons, polygons on a grid (horizontal edges, repeated y's), points on
    vertices and on edges' heights, NaN points, and no points."""
    from finplan.toolpaths.region import _point_in_polygon_all, point_in_polygon

    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 300))
    th = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rng.uniform(0.5, 1.5, k)
    poly = np.column_stack([r * np.cos(th), r * np.sin(th)])
    if seed % 4 == 0:
        poly = np.round(poly, 1)
    n = int(rng.integers(0, 2000)) if seed else 0
    p = rng.uniform(-1.6, 1.6, (n, 2))
    if seed % 3 == 0 and n:
        p[: n // 3] = np.round(p[: n // 3], 1)
        p[n // 3: n // 3 + min(k, n - n // 3)] = poly[: min(k, n - n // 3)]  # on the vertices
    if seed % 5 == 1 and n > 2:
        p[0] = [np.nan, 0.1]
        p[1] = [0.2, np.nan]
    got = point_in_polygon(p, poly)
    assert got.dtype == bool and got.shape == (n,)
    assert np.array_equal(got, _point_in_polygon_all(p, poly))


def test_point_in_polygon_of_a_square_and_a_polygon_with_nan():
    from finplan.toolpaths.region import _point_in_polygon_all, point_in_polygon

    sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    p = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, 0.0], [1.0, 2.0], [0.0, 1.0], [2.0, 1.0], [-1.0, 1.0]])
    assert point_in_polygon(p, sq).tolist() == _point_in_polygon_all(p, sq).tolist()
    assert point_in_polygon(p, sq)[0] and not point_in_polygon(p, sq)[1]
    bad = sq.copy()
    bad[2, 1] = np.nan  # the reference decides
    assert np.array_equal(point_in_polygon(p, bad), _point_in_polygon_all(p, bad))


# --- the removal map's FFTs on two threads without scipy ------------------------------------------------

@pytest.mark.parametrize("shape, kshape", [((70, 900), (21, 21)), ((301, 257), (33, 9)), ((3, 5), (3, 3))])
def test_the_removal_maps_fft_on_two_threads_is_scipys_and_one_threads_bits(shape, kshape, monkeypatch):
    """numpy.fft shared between two threads by pieces of rows and columns (sim.removal._split_fft): the same
    bits as one thread and as scipy.fft with two workers, for the kernel's spectrum and for the map."""
    import os

    from finplan.sim import removal as RM

    if not RM._NUMPY_FFT_OUT:
        pytest.skip("numpy.fft without out=: scipy.fft shares the transforms")
    rng = np.random.default_rng(shape[1])
    a, k = rng.random(shape), rng.random(kshape)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.delenv("FINPLAN_SIM_THREADS", raising=False)
    monkeypatch.setattr(RM, "FFT_THREAD_CELLS", 10 ** 18)
    RM._LAST_SPECTRUM.clear()
    ks1 = RM.kernel_spectrum(a.shape, k)
    one = RM.convolve_spectrum(a, ks1)
    monkeypatch.setattr(RM, "FFT_THREAD_CELLS", 0)
    assert RM._fft_workers(1) == 2 and RM._fft_module(2) is np.fft
    calls = []
    real = RM._split_fft
    monkeypatch.setattr(RM, "_split_fft", lambda *a, **kw: calls.append(kw.get("workers")) or real(*a, **kw))
    RM._LAST_SPECTRUM.clear()
    ks2 = RM.kernel_spectrum(a.shape, k)
    two = RM.convolve_spectrum(a, ks2)
    assert calls == [2] * 6
    assert np.array_equal(ks1.spec, ks2.spec) and np.array_equal(_bits(one), _bits(two))
    sfft = pytest.importorskip("scipy.fft")
    monkeypatch.setattr(RM, "_fft_module", lambda w: sfft)
    monkeypatch.setattr(RM, "_NUMPY_FFT_OUT", False)  # the scipy path, two workers
    RM._LAST_SPECTRUM.clear()
    ks3 = RM.kernel_spectrum(a.shape, k)
    three = RM.convolve_spectrum(a, ks3)
    assert np.array_equal(ks1.spec, ks3.spec) and np.array_equal(_bits(one), _bits(three))
    RM._LAST_SPECTRUM.clear()


def test_a_large_maps_run_imports_no_scipy_fft():
    """seed 001's run makes a map of more than FFT_THREAD_CELLS padded cells: its FFTs share two threads
    through numpy, without importing scipy.fft (0.3 s of the command)."""
    import subprocess
    import sys

    code = ("import sys, os\nfrom finplan.recipe import load_recipe\nfrom finplan.planning import plan\n"
            "from finplan.backends.sim import SimBackend\nfrom finplan.sim import removal as RM\n"
            f"r = load_recipe({str(ROOT / 'recipes' / 'sim-seed001-hybrid.yaml')!r})\n"
            "seen = []\nreal = RM._split_fft\n"
            "RM._split_fft = lambda *a, **k: seen.append(k.get('workers')) or real(*a, **k)\n"
            "SimBackend().run(plan(r))\n"
            "print(max(seen) if seen else 0, any(m.startswith('scipy.fft') for m in sys.modules))")
    import os

    env = {k: v for k, v in os.environ.items() if k != "FINPLAN_SIM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    workers, scipy_fft = out.stdout.split()
    from finplan.sim.pages import helper_cpus

    assert scipy_fft == "False"
    assert int(workers) == (2 if helper_cpus() >= 2 else 1)


# --- the G-code written beside its gate ---------------------------------------------------------------------

def _gcode_case(max_feed: float):
    import warnings

    from finplan.planning import plan
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    r = load_recipe(ROOT / "recipes" / "die-hilbert5.yaml", ["path.order=3", f"machine.max_feed_mm_s={max_feed}"])
    return r, plan(r).trajectory


def test_gcode_written_beside_its_gate_is_the_program_and_a_failed_gate_keeps_the_old_file(tmp_path):
    from finplan.errors import LimitError
    from finplan.program.gcode import gcode_program, write_gcode

    r, tr = _gcode_case(50.0)
    out = tmp_path / "p.ngc"
    write_gcode(tr, r, out)
    assert out.read_text() == gcode_program(tr, r)
    before = out.read_bytes()
    slow, tr2 = _gcode_case(1.0)  # the recipe's feed is over this limit: the gate refuses
    with pytest.raises(LimitError):
        write_gcode(tr2, slow, out)
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["p.ngc"]


@pytest.mark.parametrize("fmt", ["ngc", "parquet"])
def test_a_pipe_gets_nothing_before_the_gate_passed(tmp_path, fmt):
    """To a FIFO (written directly, no temporary file) the gate runs first: a refused program is never
    opened for writing, let alone written (its reader sees an empty pipe); a passed one arrives whole."""
    import os
    import threading

    from finplan.errors import LimitError
    from finplan.program.gcode import gcode_program, write_gcode
    from finplan.program.poses import write_parquet

    fifo = tmp_path / f"out.{fmt}"
    os.mkfifo(fifo)
    rfd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)  # a reader, so that a writer's open would not block
    try:
        bad, tr_bad = _gcode_case(1.0)
        from finplan.limits import enforce_trajectory

        with pytest.raises(LimitError):
            if fmt == "ngc":
                write_gcode(tr_bad, bad, fifo)
            else:
                write_parquet(tr_bad, fifo, gate=lambda: enforce_trajectory(tr_bad, bad, what="the trajectory"))
        try:
            got = os.read(rfd, 1 << 16)
        except BlockingIOError:
            got = b""
        assert got == b""
        ok, tr = _gcode_case(50.0)
        chunks: list[bytes] = []
        written = threading.Event()

        def drain() -> None:  # until the end of the file, once the writer has come and gone
            import select

            while True:
                select.select([rfd], [], [], 0.5)
                try:
                    b = os.read(rfd, 1 << 16)
                except BlockingIOError:
                    continue
                if b:
                    chunks.append(b)
                elif written.is_set():
                    return

        th = threading.Thread(target=drain, daemon=True)
        if fmt == "ngc":
            th.start()
            write_gcode(tr, ok, fifo)
        else:
            th.start()
            write_parquet(tr, fifo, gate=lambda: enforce_trajectory(tr, ok, what="the trajectory"))
        written.set()
        th.join(30)
        data = b"".join(chunks)
        if fmt == "ngc":
            assert data.decode() == gcode_program(tr, ok)
        else:
            assert data[:4] == b"PAR1" and data[-4:] == b"PAR1"
    finally:
        os.close(rfd)


# --- the part's clearance: the exact nearest distance by a compiled k-d tree ----------------------------------

@pytest.mark.parametrize("seed", range(16))
def test_the_compiled_kd_tree_answers_as_ckdtrees_exact_query(seed):
    """kinematics.reach._KdTree against scipy's cKDTree (eps = 0): the same distances bit for bit, inf where
    none is within the bound; clouds with ties, flat ones, one point, queries on the points and far off."""
    spatial = pytest.importorskip("scipy.spatial")
    from finplan.kinematics import reach as R

    if R._fg is None:
        pytest.skip("finplan._fastgeom not built")
    rng = np.random.default_rng(seed)
    m = [1, 2, 9, 40, 1600, 2500][seed % 6]
    pts = rng.normal(size=(m, 3)) * rng.uniform(1, 100, 3)
    if seed % 4 == 0:
        pts = np.round(pts)
    if seed % 3 == 0:
        pts[:, 2] = 0.0  # a flat cloud (the part's grid of a plate)
    q = rng.normal(size=(1500, 3)) * 150
    q[: min(m, 10)] = pts[: min(m, 10)]
    q[10] = [1e6, -1e6, 3e5]
    bound = float(rng.uniform(1, 400))
    got = R._KdTree(pts).nearest(q, bound)
    ref, _ = spatial.cKDTree(pts, balanced_tree=False, compact_nodes=False).query(q, distance_upper_bound=bound)
    assert np.array_equal(_bits(got), _bits(ref))
    assert np.isinf(got[10]) and np.all(got[: min(m, 10)] == 0.0)


def test_a_robot_commands_clearance_imports_no_kd_tree_of_scipy():
    import subprocess
    import sys

    code = ("import sys, warnings\nwarnings.simplefilter('ignore')\nimport numpy as np\n"
            "from finplan.kinematics import reach as R\n"
            "pts = np.random.default_rng(0).normal(size=(1600, 3)) * 50\n"
            "t = R._tree(pts)\nd = R._nearest_mm(t, pts[:5] + 1.0, 500.0)\n"
            "print(type(t).__name__, bool(np.all(d < 2.0)), 'scipy.spatial._ckdtree' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["_KdTree", "True", "False"]


# --- path stats: the dwell map's and the windows' sums by bincount ----------------------------------------

def test_path_stats_sums_by_bincount_are_add_at_s(monkeypatch):
    """dwell_map and direction_uniformity sum their shares by np.bincount in the order np.add.at added them
    (corner by corner, chord by chord): the same map and figures, bit for bit, as with np.add.at (put back
    here as the reference)."""
    import warnings

    from finplan.metrics import path as MP
    from finplan.metrics import removal as MR
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    warnings.simplefilter("ignore")
    tr = plan(load_recipe(ROOT / "recipes" / "die-zigzag.yaml")).trajectory
    fast_map = MR.dwell_map(tr, "gaussian", 1.0).depth
    fast_dir = MP.direction_uniformity(tr.points_mm, tr.normals, 6.0)
    fast_turns = MP.turn_angles_rad(tr.points_mm)
    real_bincount = np.bincount

    def add_at_bincount(x, weights=None, minlength=0):  # the reference: np.add.at into zeros
        out = np.zeros(max(minlength, int(x.max()) + 1 if len(x) else 0))
        np.add.at(out, x, weights)
        return out

    monkeypatch.setattr(np, "bincount", add_at_bincount)
    ref_map = MR.dwell_map(tr, "gaussian", 1.0).depth
    ref_dir = MP.direction_uniformity(tr.points_mm, tr.normals, 6.0)
    monkeypatch.setattr(np, "bincount", real_bincount)
    assert np.array_equal(_bits(fast_map), _bits(ref_map)) and fast_dir == ref_dir
    d = np.diff(tr.points_mm, axis=0)
    keep = np.linalg.norm(d, axis=1) > MP.TOL.turn_chord_mm
    u = d[keep] / np.linalg.norm(d, axis=1)[keep][:, None]
    ref_turns = np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0))
    assert np.array_equal(_bits(fast_turns), _bits(ref_turns))


# --- the program writers' rotations without scipy -----------------------------------------------------------

def test_rotations_are_scipys_bit_for_bit():
    """program.rotations against scipy's Rotation (the reference): quaternion -> matrix, matrix -> quaternion,
    matrix -> rotation vector, on random rotations, the identity and the half turns, tiny angles (the
    series) and angles near a half turn (tool-down poses)."""
    transform = pytest.importorskip("scipy.spatial.transform")
    from finplan.program import rotations as RT

    if RT._fg is None:
        pytest.skip("finplan._fastgeom not built")
    Rotation = transform.Rotation
    rng = np.random.default_rng(9)
    R = Rotation.random(20000, random_state=7).as_matrix()
    R[:4] = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    small = Rotation.from_rotvec(rng.normal(size=(3000, 3)) * 1e-5).as_matrix()
    half = Rotation.from_rotvec(np.array([np.pi - 1e-9, 0.0, 0.0]) + rng.normal(size=(3000, 3)) * 1e-7).as_matrix()
    down = Rotation.from_euler("xyz", np.column_stack([np.full(3000, np.pi), rng.normal(0, 0.2, (3000, 2))])).as_matrix()
    for m in (R, small, half, down):
        assert np.array_equal(_bits(RT.rotvecs_of_matrices(m)), _bits(Rotation.from_matrix(m).as_rotvec()))
        assert np.array_equal(_bits(RT.quats_of_matrices(m)), _bits(Rotation.from_matrix(m).as_quat()))
    q = rng.normal(size=(20000, 4))
    q[0] = [0.0, 0.0, 0.0, -1.0]
    q[1] = [0.0, -1.0, 0.0, 0.0]  # w = 0: the canonical sign from x
    assert np.array_equal(_bits(RT.matrix_of_quats(q)), _bits(Rotation.from_quat(q).as_matrix()))
    qn = Rotation.from_quat(q).as_quat()  # scipy's normalised quaternions, as it keeps them
    out = np.empty((len(qn), 3))
    RT._fg.quat_rotvec(np.ascontiguousarray(qn), out)
    assert np.array_equal(_bits(out), _bits(Rotation.from_quat(q).as_rotvec()))  # (qn: q normalised once)


def test_rotations_leave_what_scipy_would_mend_or_refuse_to_scipy():
    """A matrix scipy orthogonalises first (off by 1e-9) goes to scipy and gets its answer; a reflection gets
    scipy's error; a zero quaternion too."""
    transform = pytest.importorskip("scipy.spatial.transform")
    from finplan.program import rotations as RT

    Rotation = transform.Rotation
    m = Rotation.random(50, random_state=1).as_matrix()
    m[7] += 1e-9
    assert np.array_equal(_bits(RT.rotvecs_of_matrices(m)), _bits(Rotation.from_matrix(m).as_rotvec()))
    assert np.array_equal(_bits(RT.quats_of_matrices(m)), _bits(Rotation.from_matrix(m).as_quat()))
    with pytest.raises(ValueError):
        RT.quats_of_matrices(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError):
        RT.matrix_of_quats(np.zeros((1, 4)))


def test_a_urscript_command_imports_no_scipy(tmp_path):
    import subprocess
    import sys

    code = ("import sys, warnings\nwarnings.simplefilter('ignore')\n"
            "from finplan.cli import main\n"
            f"sys.argv = ['finplan', 'path', 'generate', {str(ROOT / 'recipes' / 'die-hilbert4.yaml')!r}, '--set', "
            f"'robot.model=ur10', '--set', 'robot.base.xyz_mm=[-660,0,-110]', '-o', {str(tmp_path / 'p.script')!r}]\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(sorted({m.split('.')[0] for m in sys.modules if m.startswith('scipy')}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]" and (tmp_path / "p.script").stat().st_size > 1000


# --- the inputs' maker thread for light inputs only on long runs ---------------------------------------------

def test_light_inputs_take_the_maker_thread_only_on_long_runs(monkeypatch):
    """Seed 000's inputs only follow the path (no noise, vibration, tracking or payload): its loop makes them
    itself below AHEAD_LIGHT_STEPS; seed 001's (noise, vibration, tracking) are made beside the loop from
    AHEAD_THREAD_STEPS on.  (The same values either way: tests/test_perf_sim5.py.)"""
    import warnings

    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.sim import cell

    warnings.simplefilter("ignore")
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    status = np.zeros(cell.K.N_STATUS_AHEAD, dtype=np.int64)
    seen = {}
    for name in ("sim-seed000-pidff", "sim-seed001-hybrid"):
        r = load_recipe(ROOT / "recipes" / f"{name}.yaml")
        li = cell.loop_inputs(plan(r).trajectory, r.process, 0)
        light = cell._light_inputs(li.gi, float(r.process.sensor.noise_n))
        seen[name] = (light, cell._ahead_wanted(False, 1_000_000, status, light),
                      cell._ahead_wanted(False, cell.AHEAD_LIGHT_STEPS, status, light))
    assert seen == {"sim-seed000-pidff": (True, False, True), "sim-seed001-hybrid": (False, True, True)}


def test_distance_to_polygon_in_blocks_is_the_same_and_bounded(monkeypatch):
    """distance_to_polygon in blocks of points: the same distances as all at once (each point's own), and
    never more than DISTANCE_BLOCK_PAIRS point-edge pairs at a time."""
    from finplan.toolpaths import region as RG

    rng = np.random.default_rng(4)
    th = np.sort(rng.uniform(0, 2 * np.pi, 700))
    poly = np.column_stack([np.cos(th), np.sin(th)]) * rng.uniform(0.8, 1.2, (700, 1))
    p = rng.uniform(-1.5, 1.5, (5003, 2))
    whole = RG._distance_to_polygon(p, poly)
    sizes = []
    real = RG._distance_to_polygon
    monkeypatch.setattr(RG, "_distance_to_polygon", lambda q, g: sizes.append(len(q) * len(g)) or real(q, g))
    monkeypatch.setattr(RG, "DISTANCE_BLOCK_PAIRS", 100_000)
    got = RG.distance_to_polygon(p, poly)
    assert np.array_equal(_bits(got), _bits(whole))
    assert len(sizes) > 1 and max(sizes) <= 100_000
