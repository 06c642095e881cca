"""The fast paths of trajectory building give the results of the plain formulas they replace.

The time law integrated a segment column at a time is bit-identical to the
row-wise cumulative sums over an (m, k) table it replaced; the in-place,
branch-free bisection of ``time_at`` to the ``np.where`` loop; evaluation with
segment hints to the binary search; the moves read off the breaks to the
searchsorted formulas.  Tool frames and quaternions built on columns (one
Shepperd branch on whole columns, no (n, 3, 3) matrices) agree with the (n, 3)
formulas and with scipy's rotations to rounding (1e-15).
"""

from __future__ import annotations

import numpy as np
import pytest

from finplan.recipe import recipe_from_dict
from finplan.toolpaths import generate_toolpath
from finplan.geometry import load_surface
from finplan.trajectory.build import _moves_of_samples, build_trajectory, time_toolpath
from finplan.trajectory.orientation import (frames_to_quats, make_continuous, matrix_to_quat, tool_frames,
                                            tool_quats, travel_directions)
from finplan.trajectory.timing import (PathTiming, _bisect_cubic, _jerk_segments, _stop_phases_jerk,
                                       jerk_limited, time_moves, trapezoid)

from conftest import SURFACES

RNG = np.random.default_rng(20261213)


# --- the formulas the fast paths replaced -------------------------------------------------


def _ref_integrate(dur, jerk, acc, v0):
    m, k = dur.shape
    if acc is None:
        acc = np.zeros((m, k))
        acc[:, 1:] = np.cumsum(jerk * dur, axis=1)[:, :-1]
    ds = acc * dur + 0.5 * jerk * dur ** 2
    v_start = np.empty((m, k))
    v_start[:, 0] = v0
    v_start[:, 1:] = v0[:, None] + np.cumsum(ds, axis=1)[:, :-1]
    ss = v_start * dur + 0.5 * acc * dur ** 2 + jerk * dur ** 3 / 6.0
    s_start = np.zeros((m, k))
    s_start[:, 1:] = np.cumsum(ss, axis=1)[:, :-1]
    return s_start, v_start, acc, s_start[:, -1] + ss[:, -1]


def _ref_assemble(dur, jerk, acc, v0):
    """The row-wise (m, k) assembly: (t0, s0, v0, a0, j, dur, move_t, move_s)."""
    dur = np.maximum(dur, 0.0)
    s_start, v_start, a_start, s_end = _ref_integrate(dur, jerk, acc, v0)
    move_t = np.r_[0.0, np.cumsum(dur.sum(axis=1))]
    move_s = np.r_[0.0, np.cumsum(s_end)]
    t0 = move_t[:-1, None] + np.c_[np.zeros(len(dur)), np.cumsum(dur, axis=1)[:, :-1]]
    s0 = move_s[:-1, None] + s_start
    keep = dur.ravel() > 0
    if not keep.any():
        keep[0] = True
    return (t0.ravel()[keep], s0.ravel()[keep], v_start.ravel()[keep], a_start.ravel()[keep],
            jerk.ravel()[keep], dur.ravel()[keep], move_t, move_s)


def _fields(tm: PathTiming):
    return (tm.t0_s, tm.s0_mm, tm.v0_mm_s, tm.a0_mm_s2, tm.j_mm_s3, tm.dur_s, tm.move_t_s, tm.move_s_mm)


def _assert_same_bits(got, want):
    for g, w in zip(got, want):
        assert g.shape == w.shape
        assert np.array_equal(g, w)


def _jerk_table(phases, jmax):
    cols, jerk = _jerk_segments(phases, jmax)
    dur = np.stack([np.broadcast_to(c, cols[0].shape) for c in cols], axis=1)
    return dur, np.broadcast_to(jerk, dur.shape).copy()


# --- time law ----------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [1e-3, 0.3, 5.0, 200.0])
def test_stop_moves_integrate_to_the_rowwise_bits(scale):
    h = RNG.random(3000) * scale + 1e-6
    vmax, amax, jmax = 12.5, 500.0, 5000.0
    dur, jerk = _jerk_table(_stop_phases_jerk(h, vmax, amax, jmax), jmax)
    _assert_same_bits(_fields(time_moves(h, vmax, amax, jmax, "jerk")), _ref_assemble(dur, jerk, None, np.zeros(len(h))))
    vv = np.minimum(vmax, np.sqrt(h * amax))
    ta = vv / amax
    tv = np.maximum(h / vv - ta, 0.0)
    dur = np.stack([ta, tv, ta], axis=1)
    acc = np.broadcast_to(np.array([amax, 0.0, -amax]), dur.shape).copy()
    _assert_same_bits(_fields(time_moves(h, vmax, amax, jmax, "trapezoid")),
                      _ref_assemble(dur, np.zeros_like(dur), acc, np.zeros(len(h))))


@pytest.mark.parametrize("profile", ["jerk", "trapezoid"])
def test_blended_moves_integrate_to_the_rowwise_bits(profile):
    h = RNG.random(200) * 20 + 0.05
    vj = RNG.random(199) * 25
    tm = time_moves(h, 25.0, 500.0, 5000.0, profile, vj)
    v0 = tm.v0_mm_s[np.searchsorted(tm.t0_s, tm.move_t_s[:-1])]  # speeds at the move starts
    if profile == "jerk":
        dur, jerk = _jerk_table(tm.phases, 5000.0)
        ref = _ref_assemble(dur, jerk, None, v0)
    else:
        dur = np.stack([tm.phases["Ta"], tm.phases["Tv"], tm.phases["Td"]], axis=1)
        acc = np.broadcast_to(np.array([500.0, 0.0, -500.0]), dur.shape).copy()
        ref = _ref_assemble(dur, np.zeros_like(dur), acc, v0)
    assert np.any(v0 > 0)
    _assert_same_bits(_fields(tm), ref)


def test_single_moves_integrate_to_the_rowwise_bits():
    for v0, v1 in [(0, 0), (50, 100), (150, 0), (120, 120)]:
        tm = jerk_limited(250, 200, 500, 2000, v0, v1)
        dur, jerk = _jerk_table(tm.phases, 2000.0)
        _assert_same_bits(_fields(tm), _ref_assemble(dur, jerk, None, np.array([float(v0)])))
        tt = trapezoid(250, 200, 500, v0, v1)
        dur = np.array([[tt.phases["Ta"][0], tt.phases["Tv"][0], tt.phases["Td"][0]]])
        _assert_same_bits(_fields(tt), _ref_assemble(dur, np.zeros_like(dur), np.array([[500.0, 0.0, -500.0]]),
                                                     np.array([float(v0)])))


def _ref_bisect(vg, ag, jg, tg, d):
    lo = np.zeros(len(tg))
    hi = d.copy()
    for _ in range(55):
        mid = 0.5 * (lo + hi)
        below = vg * mid + 0.5 * ag * mid ** 2 + jg * mid ** 3 / 6.0 < tg
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def test_bisection_is_the_where_loop_bit_for_bit():
    n = 5000
    d = RNG.random(n) * 0.05 + 1e-9
    j = RNG.choice([5000.0, -5000.0], n)
    v0 = RNG.random(n) * 10
    a0 = np.where(j > 0, -1, 1) * RNG.random(n) * 100
    s_end = v0 * d + 0.5 * a0 * d ** 2 + j * d ** 3 / 6.0
    frac = np.r_[RNG.random(n - 4), 0.0, 1.0, 1e-14, 1 - 1e-14]  # ends too (ill-conditioned at rest)
    tg = np.maximum(frac * s_end, 1e-300)
    assert np.array_equal(_bisect_cubic(v0, a0, j, tg, d), _ref_bisect(v0, a0, j, tg, d))


def test_evaluate_with_hints_is_the_binary_search():
    h = RNG.random(500) * 3 + 0.01
    tm = time_moves(h, 12.5, 500.0, 5000.0, "jerk")
    s = np.sort(np.r_[RNG.random(3000) * tm.length_mm, tm.s0_mm, tm.move_s_mm])
    t, seg = tm.segment_times(s)
    assert np.array_equal(t, tm.time_at(s))
    t[0], t[-1] = 0.0, tm.duration_s  # as build_trajectory pins them
    wrong = RNG.integers(0, len(tm.t0_s), len(t))  # any hint at all gives the same
    for hint in (seg, wrong):
        a, b = tm.evaluate(t), tm.evaluate(t, hint=hint)
        for x, y in zip((a.s_mm, a.v_mm_s, a.a_mm_s2, a.j_mm_s3), (b.s_mm, b.v_mm_s, b.a_mm_s2, b.j_mm_s3)):
            assert np.array_equal(x, y)
        v, acc = tm.speed_accel(t, hint=hint)
        assert np.array_equal(v, a.v_mm_s) and np.array_equal(acc, a.a_mm_s2)


# --- build: moves of the samples, whole plans ---------------------------------------------


def _recipe(**motion):
    return recipe_from_dict({"surface": str(SURFACES / "die.json"), "tool": {"contact_angle_deg": 10,
                                                                               "tilt_angle_deg": 5},
                             "path": {"pattern": "hilbert", "order": 4}, "motion": motion})


@pytest.mark.parametrize("motion", [{"profile": "jerk"}, {"profile": "trapezoid", "corner": "blend"},
                                    {"profile": "jerk", "sample_mm": 0.7}])
def test_moves_of_samples_are_the_searchsorted_ones(motion):
    # the time law alone: no in-place corner turns shifting the clock (tests/test_trajectory_spin.py)
    rec = _recipe(**motion, max_ang_speed_deg_s=None, max_ang_accel_deg_s2=None)
    tp = generate_toolpath(load_surface(rec.surface), rec.path, rec.tool)
    tr = build_trajectory(tp, rec.tool, rec.motion)
    corner_s = tp.s_mm[tp.breaks]
    for s in (tp.s_mm, tr.s_mm):
        move, brk = _moves_of_samples(tp, s, corner_s)
        assert np.array_equal(move, np.clip(np.searchsorted(corner_s, s, side="right") - 1, 0, tp.n_moves - 1))
        assert np.array_equal(brk, np.searchsorted(s, corner_s))
    assert np.array_equal(tr.segment, np.clip(np.searchsorted(corner_s, tr.s_mm, side="right") - 1, 0,
                                              tp.n_moves - 1))
    # the trajectory's time law is the toolpath's, evaluated where the samples are: the arc length
    # into each move on the time law's scale, and every corner at its move's start time exactly
    tm = time_toolpath(tp, rec.motion)
    move = np.clip(np.searchsorted(corner_s, tr.s_mm, side="right") - 1, 0, tp.n_moves - 1)
    into = np.maximum(tr.s_mm - corner_s[move], 0.0)
    t = tm.time_at(np.minimum(tm.move_s_mm[move] + into, tm.move_s_mm[move + 1]))
    brk = np.searchsorted(tr.s_mm, corner_s)
    brk[-1] = tr.n - 1
    t[brk] = tm.move_t_s
    st = tm.evaluate(t)
    v_ref = st.v_mm_s.copy()
    v_ref[-1] = 0.0  # the path ends at rest, exactly
    assert abs(st.v_mm_s[-1]) < 1e-9
    assert np.array_equal(tr.t_s, t)
    assert np.array_equal(tr.feed_mm_s, v_ref) and np.array_equal(tr.accel_mm_s2, st.a_mm_s2)
    if rec.motion.corner == "stop":  # a planned stop is a zero, not a rounding of one
        assert np.all(tr.feed_mm_s[brk] == 0.0)


# --- orientation ----------------------------------------------------------------------------


def _ref_travel(p, breaks):
    n = len(p)
    d = np.zeros_like(p)
    fwd = np.diff(p, axis=0)
    d[:-1] += fwd
    d[1:] += fwd
    b = np.asarray(breaks)[1:-1]
    d[b] = fwd[b]
    d[0], d[-1] = fwd[0], fwd[-1]
    ln = np.linalg.norm(d, axis=1)
    ok = ln > 1e-9
    if not ok.all():
        idx = np.where(ok, np.arange(n), 0)
        np.maximum.accumulate(idx, out=idx)
        d, ln = d[idx], ln[idx]
    return d / np.maximum(ln, 1e-300)[:, None]


def _ref_frames(nrm, x, th, ph):
    z = -nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    x = x - np.einsum("ij,ij->i", x, z)[:, None] * z
    x = x / np.linalg.norm(x, axis=1)[:, None]
    r = np.stack([x, np.cross(z, x), z], axis=2)
    ry = np.array([[np.cos(th), 0.0, np.sin(th)], [0.0, 1.0, 0.0], [-np.sin(th), 0.0, np.cos(th)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(ph), -np.sin(ph)], [0.0, np.sin(ph), np.cos(ph)]])
    return r @ (ry @ rx)


def test_travel_directions_are_the_row_formula_bit_for_bit():
    p = np.cumsum(RNG.normal(size=(400, 3)), axis=0)
    p[50] = p[49]  # a repeated point: the direction is carried forward
    breaks = np.r_[0, np.sort(RNG.choice(np.arange(1, 399), 40, replace=False)), 399]
    assert np.array_equal(travel_directions(p, breaks), _ref_travel(p, breaks))


@pytest.mark.parametrize("th,ph", [(0.0, 0.0), (np.radians(10), 0.0), (np.radians(-20), np.radians(7))])
def test_frames_and_quaternions_agree_with_the_matrix_formulas(th, ph):
    scipy_rot = pytest.importorskip("scipy.spatial.transform").Rotation
    n = 4000
    rng = np.random.default_rng(20261215)  # its own draws: the same inputs whichever tests ran before
    nrm = rng.normal(size=(n, 3))
    nrm[: n // 2, 2] = np.abs(nrm[: n // 2, 2]) + 3  # mostly upward normals, and all others
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3))
    # a travel direction within a degree of the normal leaves x = d - (d.z) z short and the formulas apart
    # by more than the rounding: drawn again (row 7 tests that case: the fallback tangent)
    near = np.abs(np.einsum("ij,ij->i", d, nrm)) > np.cos(np.radians(1.0)) * np.linalg.norm(d, axis=1)
    d[near] = np.cross(nrm[near], [0.0, 0.0, 1.0]) + nrm[near] * 0.5
    d[7] = nrm[7]  # travel along the normal: the deterministic fallback tangent
    ref = _ref_frames(nrm[8:], d[8:], th, ph)
    fr = tool_frames(nrm, d, th, ph)
    assert np.abs(fr[8:] - ref).max() < 1e-15
    assert np.allclose(np.einsum("nij,nik->njk", fr, fr), np.eye(3), atol=1e-14)
    q = tool_quats(nrm, d, th, ph)
    assert np.abs(q - frames_to_quats(fr)).max() < 1e-15
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) >= 0)  # hemisphere-continuous
    # scipy's quaternion (x, y, z, w) of the same matrices, up to the sign
    sq = scipy_rot.from_matrix(fr).as_quat()[:, [3, 0, 1, 2]]
    sign = np.where(np.einsum("ij,ij->i", sq, q) < 0, -1.0, 1.0)
    assert np.abs(sq * sign[:, None] - q).max() < 1e-14


def test_matrix_to_quat_takes_every_shepperd_branch():
    rot = pytest.importorskip("scipy.spatial.transform").Rotation
    # rotations by pi about x, y and z (trace -1: the diagonal branches) and near the identity
    mats = np.stack([np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
                     np.eye(3)])
    mats = np.concatenate([mats, rot.random(2000, random_state=7).as_matrix()])
    q = matrix_to_quat(mats)
    assert np.all(q[:, 0] >= 0)
    sq = rot.from_matrix(mats).as_quat()[:, [3, 0, 1, 2]]
    sq *= np.where(sq[:, :1] < 0, -1.0, 1.0)
    # the w = 0 rows: q and -q, both with w = 0
    same = np.minimum(np.abs(q - sq).max(axis=1), np.abs(q + sq).max(axis=1))
    assert same.max() < 1e-14
    assert np.array_equal(make_continuous(q), frames_to_quats(mats))


@pytest.mark.parametrize("block", [1, 7, 256])
def test_blocks_of_moves_integrate_to_the_same_bits(block, monkeypatch):
    import finplan.trajectory.timing as timing

    h = RNG.random(1000) * 4 + 1e-4
    whole = {p: _fields(time_moves(h, 12.5, 500.0, 5000.0, p)) for p in ("jerk", "trapezoid")}
    vj = RNG.random(999) * 10
    whole["blend"] = _fields(time_moves(h, 12.5, 500.0, 5000.0, "jerk", vj))
    monkeypatch.setattr(timing, "BLOCK_MOVES", block)
    _assert_same_bits(_fields(time_moves(h, 12.5, 500.0, 5000.0, "jerk")), whole["jerk"])
    _assert_same_bits(_fields(time_moves(h, 12.5, 500.0, 5000.0, "trapezoid")), whole["trapezoid"])
    _assert_same_bits(_fields(time_moves(h, 12.5, 500.0, 5000.0, "jerk", vj)), whole["blend"])
