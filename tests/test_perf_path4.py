"""The compiled plan stages (finplan._fastgeom) against their numpy references, bit for bit.

Every compiled stage keeps the numpy code as its reference and fallback; these tests run both on the
same inputs and compare the bytes of the results (and that the fallback cases still reach numpy).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finplan.trajectory import spin

ROOT = Path(__file__).resolve().parents[1]
STL_RECIPE = ROOT / "recipes" / "die-stl-hilbert.yaml"

pytestmark = pytest.mark.skipif(not spin.HAVE_COMPILED, reason="finplan._fastgeom not built")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _frames_both(monkeypatch, *args, **kw):
    fast = spin.spin_frames(*args, **kw)
    with monkeypatch.context() as m:
        m.setattr(spin, "_fg", None)
        ref = spin.spin_frames(*args, **kw)
    return fast, ref


def _assert_frames_equal(fast, ref) -> None:
    for f in ("quats_wxyz", "corner_idx", "in_wxyz", "turn_rad"):
        assert _same(getattr(fast, f), getattr(ref, f)), f


def _wavy_path(n: int, seed: int, corners_every: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on a wavy sheet with jittered normals, split into moves every few samples."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.3, n))
    x, y = 10 * np.cos(t / 7) + t * 0.3, 8 * np.sin(t / 5)
    z = 0.5 * np.sin(x / 3) * np.cos(y / 4)
    p = np.column_stack([x, y, z])
    nrm = np.column_stack([-0.5 / 3 * np.cos(x / 3) * np.cos(y / 4), 0.5 / 4 * np.sin(x / 3) * np.sin(y / 4),
                           np.ones(n)]) + rng.normal(0, 0.05, (n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    b = np.r_[0, np.arange(corners_every, n - 1, corners_every), n - 1]
    return p, nrm, b


@pytest.mark.parametrize("angles", [(0.0, 0.0), (0.3, 0.0), (0.0, -0.2), (math.radians(12), math.radians(5))])
@pytest.mark.parametrize("threads", [False, True])
@pytest.mark.parametrize("keep", [True, False])
def test_minimal_frames_bit_for_bit(monkeypatch, angles, threads, keep) -> None:
    monkeypatch.setattr(spin, "KEEP_FRAMES", keep)  # the frames kept between the passes, or made again
    if threads:  # two halves (on a helper thread where allowed, else one after the other: the same bits)
        monkeypatch.setattr(spin, "THREAD_MIN_SAMPLES", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    p, nrm, b = _wavy_path(3001, 1)
    fast, ref = _frames_both(monkeypatch, p, nrm, b, "minimal", None, *angles)
    _assert_frames_equal(fast, ref)


@pytest.mark.parametrize("keep", [True, False])
def test_minimal_frames_split_at_a_corner(monkeypatch, keep) -> None:
    """The halves meet at a corner sample (its arrival in the first half's count, its frame in the second)."""
    monkeypatch.setattr(spin, "THREAD_MIN_SAMPLES", 10)
    monkeypatch.setattr(spin, "KEEP_FRAMES", keep)
    monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    for n in (400, 401, 402, 403):
        p, nrm, _ = _wavy_path(n, n)
        b = np.r_[0, np.arange(2, n - 1, 2), n - 1]  # a corner every other sample: n // 2 is one of them
        fast, ref = _frames_both(monkeypatch, p, nrm, b, "minimal")
        _assert_frames_equal(fast, ref)


def test_minimal_frames_repeated_points_and_no_corners(monkeypatch) -> None:
    p, nrm, b = _wavy_path(500, 2)
    p[100] = p[99]  # a zero chord: carried travel direction, incoming direction of a corner from d_out
    p[141] = p[140]
    b = np.unique(np.r_[b, 101, 141])
    _assert_frames_equal(*_frames_both(monkeypatch, p, nrm, b, "minimal", None, 0.2, 0.1))
    _assert_frames_equal(*_frames_both(monkeypatch, p, nrm, np.array([0, 499]), "minimal"))
    _assert_frames_equal(*_frames_both(monkeypatch, p[:2], nrm[:2], np.array([0, 1]), "minimal"))


def test_minimal_frames_hemisphere_flips(monkeypatch) -> None:
    """A frame turning about the axis by more than a half turn: the quaternions change hemisphere (flips)."""
    n = 2000
    a = np.linspace(0, 6 * np.pi, n)
    p = np.column_stack([np.cos(a) * 20, np.sin(a) * 20, np.zeros(n)])
    nrm = np.column_stack([0.3 * np.cos(3 * a), 0.3 * np.sin(5 * a), np.ones(n)])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    b = np.r_[0, np.arange(50, n - 1, 50), n - 1]
    for cap in (10, 10 ** 9):
        monkeypatch.setattr(spin, "THREAD_MIN_SAMPLES", cap)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
        fast, ref = _frames_both(monkeypatch, p, nrm, b, "minimal")
        _assert_frames_equal(fast, ref)
        assert np.any(np.sign(fast.quats_wxyz[:, 0]) < 0)  # the continuous quaternions did leave w >= 0


def test_minimal_frames_fallback_cases(monkeypatch) -> None:
    """Travel along the normal (numpy's alternative tangent) and a reversing axis (numpy names the point)."""
    p, nrm, b = _wavy_path(300, 3)
    nrm2 = nrm.copy()
    d = p[151] - p[149]
    nrm2[150] = d / np.linalg.norm(d)  # x undefined at sample 150
    calls = []
    real = spin._minimal_compiled
    monkeypatch.setattr(spin, "_minimal_compiled", lambda *a: calls.append(r := real(*a)) or r)
    fast, ref = _frames_both(monkeypatch, p, nrm2, b, "minimal")
    _assert_frames_equal(fast, ref)
    assert calls[0] is None  # the compiled pass declined: numpy decided
    nrm3 = nrm.copy()
    nrm3[200:] *= -1.0  # the tool axis reverses between samples 199 and 200
    with pytest.raises(spin.PathError) as e_fast:
        spin.spin_frames(p, nrm3, b, "minimal")
    with monkeypatch.context() as m:
        m.setattr(spin, "_fg", None)
        with pytest.raises(spin.PathError) as e_ref:
            spin.spin_frames(p, nrm3, b, "minimal")
    assert str(e_fast.value) == str(e_ref.value)


def test_minimal_frames_of_the_stl_recipe(monkeypatch) -> None:
    from finplan.planning import plan
    from finplan.recipe import load_recipe

    tp = plan(load_recipe(STL_RECIPE, ["path.order=6"])).toolpath
    _assert_frames_equal(*_frames_both(monkeypatch, tp.points_mm, tp.normals, tp.breaks, "minimal"))


# --- mesh hits and embree rays --------------------------------------------------------------------


def _stl_surface():
    from finplan.geometry import load_surface

    return load_surface(ROOT / "surfaces" / "die.stl")


@pytest.mark.parametrize("normal", ["vertex", "face"])
@pytest.mark.parametrize("direction", [(0.0, 0.0, -1.0), (0.2, -0.1, -1.0)])
@pytest.mark.parametrize("threads", [False, True])
def test_mesh_projection_bit_for_bit(monkeypatch, normal, direction, threads) -> None:
    from finplan.geometry import mesh

    if threads:
        monkeypatch.setattr(mesh, "THREAD_MIN_ROWS", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    surf = _stl_surface()
    rng = np.random.default_rng(7)
    lo, hi = surf.bounds_mm
    xy = np.column_stack([rng.uniform(lo[0] - 5, hi[0] + 5, 20000), rng.uniform(lo[1] - 5, hi[1] + 5, 20000)])
    fast = surf.project(xy, direction, normal=normal, strict=False)
    assert 0 < np.count_nonzero(fast.hit) < len(xy)  # misses too: the hits of a subset
    with monkeypatch.context() as m:
        m.setattr(mesh, "_fg", None)
        ref = surf.project(xy, direction, normal=normal, strict=False)
    for a, b in ((fast.points_mm, ref.points_mm), (fast.normals, ref.normals), (fast.hit, ref.hit),
                 (fast.face, ref.face)):
        assert _same(a, b)


def test_embree_rays_bit_for_bit() -> None:
    from finplan import _fastgeom

    rng = np.random.default_rng(3)
    o = np.r_[rng.normal(0, 80, (5000, 3)), [[1e39, -1e39, 3.0], [np.nan, 0.0, -0.0]]]
    origin = np.array([-56.25, -46.5, -3.125])
    scale = 100.0 / 137.77
    out = np.empty(o.shape, dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        _fastgeom.embree_rays(o, origin, scale, 0, len(o), out)
        ref = ((np.array(o, dtype=np.float64) - origin) * scale).astype(np.float32)
    assert _same(out, ref)


# --- the trapezoid's blended time law -------------------------------------------------------------


def _timings_equal(a, b) -> None:
    for f in ("t0_s", "s0_mm", "v0_mm_s", "a0_mm_s2", "j_mm_s3", "dur_s", "move_t_s", "move_s_mm"):
        assert _same(getattr(a, f), getattr(b, f)), f
    assert a.phases.keys() == b.phases.keys()
    for k in a.phases:
        assert _same(a.phases[k], b.phases[k]), k


def _blend_both(monkeypatch, h, v_max, a_max, v):
    from finplan.trajectory import timing

    fast = timing._blend(h, v_max, a_max, None, False, v)
    with monkeypatch.context() as m:
        m.setattr(timing, "_fg", None)
        ref = timing._blend(h, v_max, a_max, None, False, v)
    return fast, ref


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("per_move", [False, True])
def test_trapezoid_blend_bit_for_bit(monkeypatch, seed, per_move) -> None:
    from finplan.trajectory import timing
    from finplan.trajectory.timing import junction_speeds

    if seed == 2:  # the phases in two halves (threads where allowed)
        monkeypatch.setattr(timing, "THREAD_MIN_MOVES", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")

    rng = np.random.default_rng(seed)
    m = 3000
    h = rng.choice([0.01, 0.3, 1.0, 5.0, 40.0], m) * rng.uniform(0.5, 1.5, m)
    corner = rng.uniform(0.0, np.pi, m - 1)
    v_max = rng.uniform(5.0, 50.0, m) if per_move else 30.0
    vj = junction_speeds(corner, 30.0, 500.0, 0.01)
    vb = np.minimum(np.minimum(vj, v_max[:-1]), v_max[1:]) if per_move else np.minimum(vj, v_max)
    v = np.r_[0.0, vb, 0.0]
    _timings_equal(*_blend_both(monkeypatch, h, v_max, 500.0, v))


def test_trapezoid_time_law_of_recipes(monkeypatch) -> None:
    """time_toolpath of the STL and the NURBS die recipes (blended corners), compiled and numpy."""
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.trajectory import timing
    from finplan.trajectory.build import motion_for, time_toolpath

    for name, sets in (("die-stl-hilbert.yaml", ["path.order=6"]), ("die-hilbert4.yaml", []),
                       ("die-zigzag.yaml", [])):
        r = load_recipe(ROOT / "recipes" / name, sets)
        tp = plan(r).toolpath
        motion = motion_for(r)
        fast = time_toolpath(tp, motion)
        with monkeypatch.context() as m:
            m.setattr(timing, "_fg", None)
            ref = time_toolpath(tp, motion)
        _timings_equal(fast, ref)


def test_trapezoid_phases_refusals_reach_numpy() -> None:
    """The compiled phases hand the moves numpy refuses back (numpy then raises, naming the move)."""
    from finplan import _fastgeom
    from finplan.tolerances import TOL

    h = np.array([1.0, 1.0, 0.001])
    out = [np.empty(3) for _ in range(3)]
    for v, bad in (([0.0, 60.0, 10.0, 0.0], 0), ([0.0, 10.0, 0.5, 0.0], -1), ([0.0, 10.0, 29.0, 0.0], 2)):
        got = _fastgeom.trapezoid_phases(h, np.array([30.0]), np.array([900.0]), 500.0, TOL.speed_change_rel,
                                         np.array(v), *out)
        assert got[0] == bad


# --- sampling: segment times and speeds ------------------------------------------------------------


def _path_timings():
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.trajectory.build import motion_for, time_toolpath

    out = []
    for name, sets in (("die-stl-hilbert.yaml", ["path.order=5"]), ("die-zigzag.yaml", []),
                       ("die-stl-hilbert.yaml", ["path.order=4", "motion.profile=jerk"]),
                       ("die-stl-hilbert.yaml", ["path.order=4", "motion.corner=stop"])):
        r = load_recipe(ROOT / "recipes" / name, sets)
        tp = plan(r).toolpath
        out.append((tp, time_toolpath(tp, motion_for(r))))
    return out


@pytest.mark.parametrize("threads", [False, True])
def test_segment_times_and_speeds_bit_for_bit(monkeypatch, threads) -> None:
    from finplan.trajectory import timing

    if threads:  # in pieces (on two threads where allowed)
        monkeypatch.setattr(timing, "THREAD_MIN_MOVES", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")

    rng = np.random.default_rng(5)
    for tp, tm in _path_timings():
        L, T = tm.length_mm, tm.duration_s
        queries = [tp.s_mm, np.sort(rng.uniform(-1.0, L + 1.0, 5000)), rng.uniform(0.0, L, 3000),
                   np.r_[tm.s0_mm, tm.s0_mm[::-1], [0.0, L, L * 2, -0.0]]]
        for s in queries:
            fast = tm.segment_times(s)
            with monkeypatch.context() as m:
                m.setattr(timing, "_fg", None)
                ref = tm.segment_times(s)
            assert _same(fast[0], ref[0]) and _same(fast[1], ref[1])
            t = fast[0]
            for tq, hint in ((t, fast[1]), (t, None), (np.r_[t[::-1], [-1.0, T + 1.0]], None),
                             (t + 1e-3, fast[1])):
                fv = tm.speed_accel(tq, hint=hint)
                with monkeypatch.context() as m:
                    m.setattr(timing, "_fg", None)
                    rv = tm.speed_accel(tq, hint=hint)
                assert _same(fv[0], rv[0]) and _same(fv[1], rv[1])


def test_minimal_frames_given_or_own_directions(monkeypatch) -> None:
    """The compiled pass with the travel directions given (numpy's columns) or computed: the same bits; a
    sample whose chords vanish (three equal points) goes to numpy."""
    p, nrm, b = _wavy_path(800, 9)
    c = b[1:-1].astype(np.int64)
    a = spin._minimal_compiled(p, nrm, c, spin._travel_columns(p, b), 0.1, 0.05)
    o = spin._minimal_compiled(p, nrm, c, None, 0.1, 0.05)
    assert _same(a[0], o[0]) and _same(a[1], o[1])
    p[301] = p[300]
    p[302] = p[300]
    assert spin._minimal_compiled(p, nrm, c, None, 0.0, 0.0) is None
    _assert_frames_equal(*_frames_both(monkeypatch, p, nrm, b, "minimal"))


# --- toolpaths --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,sets", [("die-stl-hilbert.yaml", ["path.order=6"]), ("die-zigzag.yaml", []),
                                       ("die-hilbert4.yaml", []), ("step-die-holed-hilbert.yaml", []),
                                       ("die-stl-hilbert.yaml", ["path.order=3", "path.normal=face",
                                                                 "path.region.direction=[0.1, 0.05, -1]"])])
@pytest.mark.parametrize("threads", [False, True])
def test_toolpath_bit_for_bit(monkeypatch, name, sets, threads) -> None:
    """generate_toolpath with the compiled passes (mesh hits and rays, arc length and corners) and without."""
    from finplan.geometry import load_surface, mesh
    from finplan.recipe import load_recipe
    from finplan.toolpaths import generate_toolpath, model

    if threads:
        monkeypatch.setattr(mesh, "THREAD_MIN_ROWS", 10)
        monkeypatch.setattr(model, "THREAD_MIN_POINTS", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    r = load_recipe(ROOT / "recipes" / name, sets)
    monkeypatch.setattr(mesh.MeshSurface, "PLANE_MIN_POINTS", 1)  # the compiled rays on every projection
    fast = generate_toolpath(load_surface(r.surface), r.path, r.tool)
    with monkeypatch.context() as m:
        m.setattr(model, "_fg", None)
        m.setattr(mesh, "_fg", None)
        ref = generate_toolpath(load_surface(r.surface), r.path, r.tool)
    for f in ("points_mm", "normals", "s_mm", "breaks", "corner_rad"):
        assert _same(getattr(fast, f), getattr(ref, f)), f
    assert fast.meta == ref.meta
    q = np.linspace(0.0, fast.length_mm, 777)
    for a, b in zip(fast.locate(q), ref.locate(q)):
        assert _same(a, b)


def test_project_plane_bit_for_bit_or_declines() -> None:
    from finplan.toolpaths.region import PlaneChart

    surf = _stl_surface()
    rng = np.random.default_rng(11)
    for direction, ok in (((0.0, 0.0, -1.0), True), ((0.0, 0.0, 1.0), True), ((1.0, 0.0, 0.0), True),
                          ((0.0, 0.3, -1.0), False)):
        chart = PlaneChart(surf, direction)
        (a0, b0), (a1, b1) = chart.box
        c = np.column_stack([rng.uniform(a0, a1, 20000), rng.uniform(b0, b1, 20000)])
        ref = surf.project(chart.to_3d(c), chart.direction, normal="vertex", strict=False)
        got = surf.project_plane(c, chart.e1, chart.e2, chart.direction, "vertex", False)
        if not ok or not ref.hit.all():
            assert got is None
            continue
        for a, b in ((got.points_mm, ref.points_mm), (got.normals, ref.normals), (got.hit, ref.hit),
                     (got.face, ref.face)):
            assert _same(a, b)
    chart = PlaneChart(surf, (0.0, 0.0, -1.0))
    (a0, b0), (a1, b1) = chart.box
    inside = np.column_stack([rng.uniform(a0, a1, 20000), rng.uniform(b0, b1, 20000)])
    got = surf.project_plane(inside, chart.e1, chart.e2, chart.direction, "face", True)
    ref = surf.project(chart.to_3d(inside), chart.direction, normal="face")
    assert got is not None and _same(got.points_mm, ref.points_mm) and _same(got.normals, ref.normals)
    off = inside.copy()
    off[5] = (1e4, 1e4)  # a miss: project answers (and names the point)
    assert surf.project_plane(off, chart.e1, chart.e2, chart.direction, "vertex", True) is None
    off[5] = (np.inf, 0.0)
    assert surf.project_plane(off, chart.e1, chart.e2, chart.direction, "vertex", True) is None


@pytest.mark.parametrize("name,sets", [("die-stl-hilbert.yaml", ["path.order=5"]), ("die-zigzag.yaml", []),
                                       ("die-hilbert5.yaml", ["path.order=4"]),
                                       ("die-stl-hilbert.yaml", ["path.order=4", "motion.sample_mm=0.7"])])
@pytest.mark.parametrize("threads", [False, True])
def test_plan_bit_for_bit(monkeypatch, name, sets, threads) -> None:
    """The whole plan (toolpath, time law, samples, frames) with every compiled stage and with none (and the
    compiled stages in pieces on two threads)."""
    from finplan.geometry import mesh
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.toolpaths import model
    from finplan.trajectory import timing

    r = load_recipe(ROOT / "recipes" / name, sets)
    monkeypatch.setattr(mesh.MeshSurface, "PLANE_MIN_POINTS", 1)
    if threads:
        monkeypatch.setattr(mesh, "THREAD_MIN_ROWS", 10)
        monkeypatch.setattr(spin, "THREAD_MIN_SAMPLES", 10)
        monkeypatch.setattr(timing, "THREAD_MIN_MOVES", 10)
        monkeypatch.setattr(model, "THREAD_MIN_POINTS", 10)
        monkeypatch.setenv("FINPLAN_SIM_THREADS", "2")
    fast = plan(r).trajectory
    with monkeypatch.context() as m:
        for mod in (mesh, model, timing, spin):
            m.setattr(mod, "_fg", None)
        ref = plan(r).trajectory
    for f in ("t_s", "points_mm", "quats_wxyz", "feed_mm_s", "normals", "s_mm", "accel_mm_s2", "segment"):
        assert _same(getattr(fast, f), getattr(ref, f)), f
    assert fast.meta == ref.meta


def test_chart_turns_bit_for_bit() -> None:
    """The compiled chart look against model._turns_over, with turns at the corner angle to the last bits."""
    from finplan import _fastgeom
    from finplan.tolerances import TINY, TOL
    from finplan.toolpaths import model

    rng = np.random.default_rng(4)
    k = 20000
    lim = float(model.CORNER_RAD)
    turn = rng.choice([0.0, lim, np.pi / 2, -np.pi / 2, -lim], k - 1) + rng.normal(0, 1e-13, k - 1) \
        * rng.choice([0.0, 1.0], k - 1)
    heading = np.cumsum(turn)
    step = rng.uniform(0.1, 2.0, k - 1)
    c = np.zeros((k, 2))
    c[1:, 0] = np.cumsum(step * np.cos(heading))
    c[1:, 1] = np.cumsum(step * np.sin(heading))
    seg = np.diff(c, axis=0)
    ref = model._turns_over(seg, model.row_norm(seg), model.CORNER_RAD)
    cos = np.empty(k - 2)
    code = np.empty(k - 2, dtype=np.uint8)
    repeated, all_one = _fastgeom.chart_turns(c, math.cos(model.CORNER_RAD), TOL.turn_cos, TINY, TOL.length_mm,
                                              3.0, TOL.round_slack, cos, code)
    assert (repeated, all_one) == (0, 1)
    near = np.flatnonzero(code == 2)
    assert len(near) > 0  # the band was exercised
    code[near] = np.arccos(cos[near]) > lim
    assert np.array_equal(code.astype(bool), ref)
    assert _fastgeom.chart_turns(c, math.cos(lim), TOL.turn_cos, TINY, TOL.length_mm, 1.0, TOL.round_slack,
                                 cos, code)[1] == 0  # segments longer than the step: numpy subdivides
    c[7] = c[6]
    assert _fastgeom.chart_turns(c, math.cos(lim), TOL.turn_cos, TINY, TOL.length_mm, 3.0, TOL.round_slack,
                                 cos, code)[0] == 1  # a repeated vertex: numpy drops it


@pytest.mark.parametrize("sets", [["motion.max_ang_speed_deg_s=60", "motion.max_ang_accel_deg_s2=200"],
                                  ["motion.max_ang_speed_deg_s=60", "tool.contact_angle_deg=10"]])
def test_angular_limits_reuse_the_first_frames(monkeypatch, sets) -> None:
    """With angular limits the frames of the path's own points are made once (for the caps) and reused for
    its samples: the same trajectory as making them again."""
    from finplan.planning import plan
    from finplan.recipe import load_recipe
    from finplan.trajectory import build

    r = load_recipe(STL_RECIPE, ["path.order=5", *sets])
    fast = plan(r).trajectory
    with monkeypatch.context() as m:
        m.setattr(build, "_own_frames", lambda *a: None)
        ref = plan(r).trajectory
    for f in ("t_s", "points_mm", "quats_wxyz", "feed_mm_s", "normals", "s_mm", "accel_mm_s2", "segment"):
        assert _same(getattr(fast, f), getattr(ref, f)), f
    assert fast.meta == ref.meta
    assert "corner_turns" in fast.meta
