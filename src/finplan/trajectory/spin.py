"""The tool's spin about its own axis (``path.spin``) and the angular limits of the tool frame.

Convention (SPEC.md "Units and frames").  The *travel frame* at a sample is
today's: z0 = -n (into the work), x0 = the travel direction projected on the
tangent plane, y0 = z0 x x0, then tilted by the contact (lead) angle about y0
and the tilt angle about x0: ``R_travel = [x0 y0 z0] Ry(theta) Rx(phi)``.  Its
third column is the *tool axis* a: the lead and tilt keep their physical
meaning (they lean the tool towards / across the travel direction).  The spin
choice then only turns the frame about that final axis a:

* ``travel``: R = R_travel (x along the travel direction, leaned with the tool);
  the frame turns by the corner angle about a at every corner.
* ``minimal``: a rotation-minimising frame carried along the tool axis: from one
  sample to the next the frame turns by the smallest rotation taking a_{i-1} to
  a_i (about a_{i-1} x a_i; the rotation method of Klok 1986, which is the exact
  parallel transport along the great-circle steps of the sampled axis), so the
  frame's angular velocity has no component about the tool axis (w . a = 0) and
  there is no step at corners.  It starts as ``travel`` at the first sample.
  (Wang et al. 2008's double reflection approximates the RMF of a curve's
  *tangent* from its points; the axis transported here is the tool axis, known at
  every sample, so the rotation method's twist is zero to rounding.)
* ``fixed``: x along ``path.spin_ref`` projected onto the plane normal to a.

Where the tool axis itself steps (a corner with a lead angle: the lean turns with
the travel direction; a kink of a mesh normal at a corner) or the frame turns
at a corner (``travel``), the frame turns *in place* at the corner, a stop; the
corner then has two frames, the one it is reached with (``in``) and the one it
leaves with (the corner sample's own).  :mod:`finplan.trajectory.build` times
that rotation with the angular limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._types import FloatArray
from ..errors import PathError
from ..threads import on_threads, row_pieces
from ..tolerances import TOL
from .orientation import _frame_columns, _shepperd, _travel_columns, qconj, qmul, quat_to_matrix, tool_quats

try:  # the optional compiled passes (setup.py builds them where a C compiler is found): the same bits
    from .. import _fastgeom as _fg
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None
#: True when ``spin: minimal`` runs on the compiled passes (finplan._fastgeom was built)
HAVE_COMPILED = _fg is not None

SPINS = ("minimal", "fixed", "travel")

#: path.spin: fixed - a spin_ref closer than this to the tool axis leaves x undefined [deg]
SPIN_REF_MIN_DEG = 1.0
#: a corner whose frames differ by more than this turns in place (below it the step is a rounding) [rad]
CORNER_TURN_MIN_RAD = math.radians(0.01)
#: the cruise-speed caps and the lowered acceleration keep this share of the angular limits in
#: reserve: the trajectory's samples (100 Hz, or resampled points) see the frame turn slightly
#: differently from the toolpath points the caps are computed on
ANG_MARGIN = 0.05


@dataclass(frozen=True)
class SpinFrames:
    """Tool frames along a sampled path, and the frames its corners are reached with.

    quats_wxyz : (n, 4) float - tool frame at each sample (a corner's: the one it leaves with).
    corner_idx : (k,) int - the samples of the inner corners (breaks[1:-1]).
    in_wxyz : (k, 4) float - the frame each inner corner is reached with (end of the incoming move).
    turn_rad : (k,) float - the rotation from ``in_wxyz`` to the corner's own frame [rad].
    """

    quats_wxyz: FloatArray
    corner_idx: Any
    in_wxyz: FloatArray
    turn_rad: FloatArray


def rotation_angles(q0: FloatArray, q1: FloatArray) -> FloatArray:
    """(k,) angles of the rotations between (k, 4) unit quaternions q0 and q1 [rad] (sign-insensitive)."""
    d = np.abs(np.einsum("ij,ij->i", np.asarray(q0, float), np.asarray(q1, float)))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def _cols(v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    return v[:, 0], v[:, 1], v[:, 2]


def _incoming_directions(points_mm: FloatArray, d_out: FloatArray, corners: Any) -> FloatArray:
    """(k, 3) travel directions arriving at the inner corners: the incoming chord (the carried one if zero)."""
    p = np.asarray(points_mm, float)
    c = np.asarray(corners, dtype=np.intp)
    chord = p[c] - p[c - 1]
    ln = np.linalg.norm(chord, axis=1)
    ok = ln > TOL.length_mm
    out = d_out[c - 1].copy()
    out[ok] = chord[ok] / ln[ok, None]
    return out


def _frames_matrix(m: list[list[FloatArray]]) -> FloatArray:
    """:func:`_frame_columns`' nested columns -> (n, 3, 3) rotation matrices (columns x, y, z)."""
    return np.stack([np.stack([m[i][j] for j in range(3)], axis=-1) for i in range(3)], axis=-2)


def _fixed_frames(axis: FloatArray, ref: FloatArray, points_mm: FloatArray, idx: Any) -> FloatArray:
    """(n, 3, 3) frames with z = ``axis`` and x along ``ref`` projected normal to it; raises where parallel."""
    r = np.asarray(ref, float)
    r = r / np.linalg.norm(r)
    x = r[None, :] - (axis @ r)[:, None] * axis
    lx = np.linalg.norm(x, axis=1)
    bad = lx < math.sin(math.radians(SPIN_REF_MIN_DEG))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        p = np.asarray(points_mm, float)[idx[i]]
        ang = math.degrees(math.asin(min(1.0, float(lx[i]))))
        raise PathError(f"path.spin_ref: {r.round(6).tolist()} is parallel to the tool axis "
                        f"{axis[i].round(6).tolist()} ({ang:.3g} deg apart, under {SPIN_REF_MIN_DEG:g}) at path "
                        f"point {int(idx[i])} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) mm; path.spin: fixed needs a "
                        f"direction that is never along the tool")
    x = x / lx[:, None]
    y = np.cross(axis, x)
    return np.stack([x, y, axis], axis=-1)


def _transport_angles(axes: FloatArray, xr: FloatArray, yr: FloatArray, where: Any, points_mm: FloatArray) -> FloatArray:
    """Angles delta_j (N,) of the reference x_{j-1}, parallel-transported to axis j, in reference frame j.

    The transport is the smallest rotation taking a_{j-1} to a_j:
    ``T u = c u + v x u + (v . u) v / (1 + c)`` with c = a_{j-1} . a_j, v = a_{j-1} x a_j
    (Rodrigues' formula about v / |v| by the angle whose cosine is c).  delta_0 = 0.
    """
    a0, a1 = axes[:-1], axes[1:]
    c = np.einsum("ij,ij->i", a0, a1)
    if np.any(c <= -1.0 + math.sin(math.radians(SPIN_REF_MIN_DEG))):
        j = int(np.flatnonzero(c <= -1.0 + math.sin(math.radians(SPIN_REF_MIN_DEG)))[0]) + 1
        p = np.asarray(points_mm, float)[where[j]]
        raise PathError(f"path.spin: minimal: the tool axis reverses between two samples at path point "
                        f"{int(where[j])} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) mm; no rotation carries the frame")
    v = np.cross(a0, a1)
    u = xr[:-1]
    t = c[:, None] * u + np.cross(v, u) + (np.einsum("ij,ij->i", v, u) / (1.0 + c))[:, None] * v
    d = np.arctan2(np.einsum("ij,ij->i", t, yr[1:]), np.einsum("ij,ij->i", t, xr[1:]))
    return np.r_[0.0, d]


def _dot_cols(a: list[FloatArray], b: list[FloatArray]) -> FloatArray:
    """Row dot products of two vectors given as 3 columns, as ``np.einsum("ij,ij->i", a, b)`` sums them
    when an operand is strided: from 0.0, component 0, 1 then 2 (the same bits, the sign of a zero too)."""
    return ((0.0 + a[0] * b[0]) + a[1] * b[1]) + a[2] * b[2]


def _cross_cols(a: list[FloatArray], b: list[FloatArray]) -> list[FloatArray]:
    """``np.cross`` of two vectors given as 3 columns (its products and differences: the same bits)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _transport_angles_cols(axes: list[FloatArray], xr: list[FloatArray], yr: list[FloatArray], where: Any,
                           points_mm: FloatArray) -> FloatArray:
    """:func:`_transport_angles` on the frames' columns (each a list of 3 (N,) components): the same bits."""
    a0, a1 = [c[:-1] for c in axes], [c[1:] for c in axes]
    c = _dot_cols(a0, a1)
    lim = -1.0 + math.sin(math.radians(SPIN_REF_MIN_DEG))
    if np.any(c <= lim):
        j = int(np.flatnonzero(c <= lim)[0]) + 1
        p = np.asarray(points_mm, float)[where[j]]
        raise PathError(f"path.spin: minimal: the tool axis reverses between two samples at path point "
                        f"{int(where[j])} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) mm; no rotation carries the frame")
    v = _cross_cols(a0, a1)
    u = [k[:-1] for k in xr]
    vxu = _cross_cols(v, u)
    f = _dot_cols(v, u) / (1.0 + c)
    t = [(c * u[k] + vxu[k]) + f * v[k] for k in range(3)]
    d = np.arctan2(_dot_cols(t, [k[1:] for k in yr]), _dot_cols(t, [k[1:] for k in xr]))
    return np.r_[0.0, d]


def spin_frames(points_mm: FloatArray, normals: FloatArray, breaks: Any, spin: str = "minimal",
                spin_ref: Any = None, contact_angle_rad: float = 0.0, tilt_angle_rad: float = 0.0) -> SpinFrames:
    """Tool frames along a sampled path for a spin choice (see the module docstring for the convention).

    Parameters
    ----------
    points_mm : (n, 3) float - contact points [mm].
    normals : (n, 3) float - outward unit surface normals [-].
    breaks : (m + 1,) int - sample index of each move start, then the last sample.
    spin : ``minimal`` | ``fixed`` | ``travel``.
    spin_ref : (3,) float - ``fixed``: the direction x is kept along (workpiece frame) [-].
    contact_angle_rad, tilt_angle_rad : lead about y and tilt about the travel direction [rad].

    Returns
    -------
    :class:`SpinFrames`; with ``travel`` its ``quats_wxyz`` are :func:`tool_quats` bit for bit.
    """
    if spin not in SPINS:
        raise PathError(f"path.spin: must be one of {', '.join(SPINS)}, got {spin!r}")
    p = np.asarray(points_mm, float)
    nrm = np.asarray(normals, float)
    n = len(p)
    b = np.asarray(breaks, dtype=np.intp)
    corners = b[1:-1] if len(b) > 2 else np.zeros(0, dtype=np.intp)
    th, ph = contact_angle_rad, tilt_angle_rad
    fast = _minimal_compiled(p, nrm, corners, None, th, ph) if spin == "minimal" else None
    dcols = None
    if fast is None and spin == "minimal" and _fg is not None and n >= 2:
        # declined: a repeated point (a move starting with a chord of zero, as Hilbert paths on the die have)
        # is numpy's to carry a direction over; with numpy's travel directions given, the compiled pass does
        # the rest (it declines again only for an undefined frame or a reversing axis: numpy's cases)
        dcols = _travel_columns(p, b)
        fast = _minimal_compiled(p, nrm, corners, dcols, th, ph)
    if fast is not None:
        q, q_in = fast
        return _corner_tail(q, q_in, corners, compiled=True)
    if dcols is None:
        dcols = _travel_columns(p, b)
    d_out = np.column_stack(dcols) if n else np.zeros((0, 3))
    d_in = _incoming_directions(p, d_out, corners) if len(corners) else np.zeros((0, 3))
    if spin == "travel":
        q = tool_quats(nrm, dcols, th, ph)
        q_in = tool_quats(nrm[corners], _cols(d_in), th, ph) if len(corners) else np.zeros((0, 4))
    else:
        m_out = _frame_columns(nrm, dcols, th, ph)
        m_in = _frame_columns(nrm[corners], _cols(d_in), th, ph) if len(corners) else None
        # the augmented sequence: every inner corner's incoming frame just before the corner sample
        pos = np.arange(n) + np.searchsorted(corners, np.arange(n), side="right")
        pos_in = corners + np.arange(len(corners))
        N = n + len(corners)
        where = np.empty(N, dtype=np.intp)
        where[pos], where[pos_in] = np.arange(n), corners
        if spin == "fixed":
            if spin_ref is None:
                raise PathError("path.spin_ref: path.spin: fixed needs the direction x is kept along, none given")
            fr = np.empty((N, 3, 3))
            fr[pos] = _frames_matrix(m_out)
            if m_in is not None:
                fr[pos_in] = _frames_matrix(m_in)
            out = _fixed_frames(fr[:, :, 2], np.asarray(spin_ref, float), p, where)
            qa = _shepperd(*(out[:, i, j] for i in range(3) for j in range(3)), continuous=True)
        else:
            # column by column (m[i][j]: entry (i, j) of every frame; column j is frame axis j): the same
            # arithmetic as on (N, 3, 3) matrices, without building, striding through and stacking them
            def merged(i: int, j: int) -> FloatArray:
                col = np.empty(N)
                col[pos] = m_out[i][j]
                if m_in is not None:
                    col[pos_in] = m_in[i][j]
                return col

            cols = [[merged(i, j) for j in range(3)] for i in range(3)]
            m_out = m_in = None  # merged: 9 columns fewer alive at the peak (page faults of a first plan)
            xr, yr, axes = ([cols[i][j] for i in range(3)] for j in range(3))
            cols = None
            psi = np.cumsum(_transport_angles_cols(axes, xr, yr, where, p))
            cs, sn = np.cos(psi), np.sin(psi)
            psi = None
            x = [cs * xr[i] + sn * yr[i] for i in range(3)]
            y = [cs * yr[i] - sn * xr[i] for i in range(3)]  # = a x x: the reference frames are right-handed
            xr = yr = cs = sn = None
            qa = _shepperd(x[0], y[0], axes[0], x[1], y[1], axes[1], x[2], y[2], axes[2], continuous=True)
        q, q_in = qa[pos], qa[pos_in]
    return _corner_tail(q, q_in, corners)


def _corner_tail(q: FloatArray, q_in: FloatArray, corners: Any, compiled: bool = False) -> SpinFrames:
    """:class:`SpinFrames` of the samples' frames q (n, 4) and the corners' arrivals q_in (k, 4): each arrival
    put in the hemisphere of the sample before it, and the corners' in-place turns.  ``compiled``: q and
    q_in are the compiled pass's own contiguous arrays, q_in may be turned in place (the same bits)."""
    if compiled and _fg is not None and len(corners):
        d = np.empty(len(corners))
        _fg.corner_tail(q, q_in, np.ascontiguousarray(corners, dtype=np.int64), d)
        return SpinFrames(q, corners, q_in, 2.0 * np.arccos(d))  # rotation_angles' arccos, numpy's
    if len(corners):
        # the incoming frame in the hemisphere of the sample before it (q itself is continuous)
        s = np.sign(np.einsum("ij,ij->i", q_in, q[corners - 1]))
        q_in = q_in * np.where(s < 0, -1.0, 1.0)[:, None]
    turn = rotation_angles(q_in, q[corners]) if len(corners) else np.zeros(0)
    return SpinFrames(q, corners, q_in, turn)


#: the compiled frames keep the travel frames between their two passes ((n + k, 6) without lead or tilt, else
#: (n + k, 9)); False: the second pass makes them again (less memory, more arithmetic: slower here)
KEEP_FRAMES = True
#: samples from which the compiled frames run on two threads (where the process may use two CPUs)
THREAD_MIN_SAMPLES = 50_000


def _two_parts(n: int, corners: Any) -> list[tuple[int, int, int, int]]:
    """Sample ranges (i0, i1) with their first corners j0, j1 of the compiled passes: one, or
    :data:`finplan.threads.THREAD_PIECES` pieces where :func:`finplan.sim.pages.helper_cpus` allows a helper thread and the
    path is long."""
    pieces = row_pieces(n, THREAD_MIN_SAMPLES)
    js = [0, *(int(j) for j in np.searchsorted(corners, [lo for lo, _ in pieces[1:]])), len(corners)]
    return [(lo, hi, js[i], js[i + 1]) for i, (lo, hi) in enumerate(pieces)]


def _minimal_compiled(p: FloatArray, nrm: FloatArray, corners: Any, dcols: tuple[FloatArray, ...] | None, th: float,
                      ph: float) -> tuple[FloatArray, FloatArray] | None:
    """``spin: minimal``'s (q, q_in) by the compiled passes of :mod:`finplan._fastgeom`, the same bits as the
    numpy code of :func:`spin_frames`; None where it is not built, or where numpy must decide (a repeated
    point, an undefined travel frame, a reversing tool axis: the numpy code then handles it or names the
    point).  ``dcols``: the travel directions' columns (:func:`_travel_columns`), or None to compute them
    in the compiled pass."""
    if _fg is None or len(p) < 2:
        return None
    n, k = len(p), len(corners)
    N = n + k
    c64 = np.ascontiguousarray(corners, dtype=np.int64)
    nrm = np.ascontiguousarray(nrm, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    d0, d1, d2 = (b"", b"", b"") if dcols is None else (np.ascontiguousarray(c, dtype=float) for c in dcols)
    if th or ph:  # as _frame_columns builds it
        ct, st = np.cos(th), np.sin(th)
        cp, sp = np.cos(ph), np.sin(ph)
        ry = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
        rot = np.ascontiguousarray(ry @ rx, dtype=float).tobytes()
    else:
        rot = b""
    lim = -1.0 + math.sin(math.radians(SPIN_REF_MIN_DEG))
    # one array through the transport's sine terms, their angles and the running angle psi; one through the
    # cosine terms and cos(psi); sin(psi): three (n + k,) arrays
    num, den, sn = np.empty(N), np.empty(N), np.empty(N)
    num[0], den[0] = 0.0, 1.0
    parts = _two_parts(n, c64)
    # the frames kept between the passes: x and z (y = z x x made again, the same bits) without lead or tilt
    frames = np.empty((N, 6 if not rot else 9)) if KEEP_FRAMES else bytearray()

    def transport(part: tuple[int, int, int, int]) -> int:
        i0, i1, j0, j1 = part
        st = _fg.frames_transport(nrm, d0, d1, d2, p, c64, rot, TOL.angle_rad, TOL.length_mm, lim, i0, i1, j0,
                                  frames, num[1:], den[1:])
        if st < 0:
            a0, a1 = i0 + j0, i1 + j1
            np.arctan2(num[a0:a1], den[a0:a1], out=num[a0:a1])
        return st

    try:
        if any(st >= 0 for st in on_threads(transport, parts)):
            return None
    except ValueError:  # corners not strictly inside and increasing: the numpy code's case
        return None
    num[0] = 0.0  # the reference's np.r_[0.0, angles]
    psi = np.cumsum(num, out=num)

    def trig(part: tuple[int, int, int, int]) -> None:
        a0, a1 = part[0] + part[2], part[1] + part[3]
        np.sin(psi[a0:a1], out=sn[a0:a1])
        np.cos(psi[a0:a1], out=den[a0:a1])

    on_threads(trig, parts)
    cs = den
    q = np.empty((n, 4))
    q_in = np.empty((k, 4))
    if KEEP_FRAMES:
        flips = on_threads(lambda pt: _fg.frames_quats(frames, cs, sn, c64, n, pt[0], pt[1], pt[2], q, q_in), parts)
    else:
        flips = on_threads(lambda pt: _fg.frames_quats_of(nrm, d0, d1, d2, p, c64, rot, TOL.angle_rad,
                                                           TOL.length_mm, cs, sn, pt[0], pt[1], pt[2], q, q_in),
                            parts)
    parity = 0
    for (i0, i1, j0, j1), f in zip(parts, flips):
        if parity:  # an odd number of flips before this part: its rows turn over too
            np.negative(q[i0:i1], out=q[i0:i1])
            np.negative(q_in[j0:j1], out=q_in[j0:j1])
        parity ^= f
    return q, q_in


# --- angular rates ------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameRates:
    """How fast a sampled tool frame turns.

    step_rad : (n - 1,) float - rotation between consecutive samples [rad].
    rate_rad_s : (n - 1,) float - step / time step [rad/s].
    twist_rad : (n - 1,) float - component of the step's rotation vector about the tool axis [rad].
    accel_rad_s2 : (n - 2,) float - change of the angular velocity vector between consecutive steps
        over the time between their midpoints [rad/s^2].
    """

    step_rad: FloatArray
    rate_rad_s: FloatArray
    twist_rad: FloatArray
    accel_rad_s2: FloatArray


def frame_rates(t_s: FloatArray, quats_wxyz: FloatArray) -> FrameRates:
    """Finite-difference rotation steps, angular rates, twist about the tool axis and angular accelerations.

    The step from q_i to q_{i+1} is the body-frame rotation r = log(q_i* q_{i+1}) (rotation vector,
    tool-frame coordinates); its z component is the twist about the tool axis.

    Parameters
    ----------
    t_s : (n,) float - sample times, strictly increasing [s].
    quats_wxyz : (n, 4) float - tool frames (w, x, y, z).
    """
    q = np.asarray(quats_wxyz, float)
    t = np.asarray(t_s, float)
    if len(q) < 2:
        z = np.zeros(0)
        return FrameRates(z, z, z, z)
    rel = qmul(qconj(q[:-1]), q[1:])
    rel = rel * np.where(rel[:, :1] < 0, -1.0, 1.0)
    nv = np.linalg.norm(rel[:, 1:], axis=1)
    ang = 2.0 * np.arctan2(nv, rel[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        rv = np.where(nv[:, None] > 0, rel[:, 1:] * (ang / np.where(nv > 0, nv, 1.0))[:, None], 0.0)
    dt = np.diff(t)
    rate = ang / dt
    # angular velocities in the workpiece frame (body rotation vector turned by the frame it starts from)
    w_world = np.einsum("nij,nj->ni", quat_to_matrix(q[:-1]), rv) / dt[:, None]
    tm = 0.5 * (t[1:] + t[:-1])
    acc = np.linalg.norm(np.diff(w_world, axis=0), axis=1) / np.diff(tm) if len(q) > 2 else np.zeros(0)
    return FrameRates(ang, rate, rv[:, 2], acc)


def interval_steps(frames: SpinFrames) -> FloatArray:
    """(n - 1,) rotation between consecutive samples inside the moves [rad]: the corners' in-place turns left out.

    The step into a corner sample ends at the frame the corner is reached with (``in_wxyz``).
    """
    q = frames.quats_wxyz
    end = q[1:].copy()
    if len(frames.corner_idx):
        end[np.asarray(frames.corner_idx) - 1] = frames.in_wxyz
    return rotation_angles(q[:-1], end)


def move_speed_caps(s_mm: FloatArray, step_rad: FloatArray, breaks: Any, feed_mm_s: float,
                    max_ang_speed_rad_s: float | None, max_ang_accel_rad_s2: float | None) -> FloatArray | None:
    """(m,) cruise speed caps per move so the tool frame turns within the angular limits, or None if none binds.

    Inside move k the frame turns by dtheta_i over ds_i between samples; at speed v its rate
    is v dtheta/ds, so v <= w_max / max(dtheta/ds) (kept :data:`ANG_MARGIN` under).  At cruise the
    angular acceleration is v^2 d(dtheta/ds)/ds between consecutive steps, so also
    v <= sqrt(alpha_max / max|d(dtheta/ds)/ds|).  (The tangential part a dtheta/ds is bounded by
    :func:`path_accel_cap`.)

    s_mm : (n,) float - arc length of the samples [mm]; step_rad : (n - 1,) float - frame rotation
    between consecutive samples, corners' in-place turns left out (:func:`interval_steps`) [rad];
    breaks : (m + 1,) int.
    """
    b = np.asarray(breaks, dtype=np.intp)
    m = len(b) - 1
    s = np.asarray(s_mm, float)
    if m < 1 or len(s) < 2 or (max_ang_speed_rad_s is None and max_ang_accel_rad_s2 is None):
        return None
    ds = np.diff(s)
    ok = ds > TOL.length_mm
    k = np.where(ok, step_rad / np.where(ok, ds, 1.0), 0.0)  # (n - 1,) turn per arc length [rad/mm]
    move = np.clip(np.searchsorted(b, np.arange(len(ds)), side="right") - 1, 0, m - 1)
    caps = np.full(m, float(feed_mm_s))
    with np.errstate(divide="ignore"):
        if max_ang_speed_rad_s is not None:
            kmax = np.zeros(m)
            np.maximum.at(kmax, move, k)
            caps = np.minimum(caps, np.where(kmax > 0, max_ang_speed_rad_s * (1 - ANG_MARGIN) / kmax, np.inf))
        if max_ang_accel_rad_s2 is not None and len(ds) > 1:
            mid = 0.5 * (ds[1:] + ds[:-1])
            same = (move[1:] == move[:-1]) & ok[1:] & ok[:-1]
            dk = np.where(same, np.abs(np.diff(k)) / np.where(mid > 0, mid, 1.0), 0.0)
            dkmax = np.zeros(m)
            np.maximum.at(dkmax, move[1:], dk)
            caps = np.minimum(caps, np.where(dkmax > 0, np.sqrt(max_ang_accel_rad_s2 * (1 - ANG_MARGIN) / dkmax),
                                             np.inf))
    return caps if np.any(caps < feed_mm_s) else None


def path_accel_cap(s_mm: FloatArray, step_rad: FloatArray, accel_mm_s2: float,
                   max_ang_accel_rad_s2: float | None) -> float:
    """The path acceleration [mm/s^2] lowered so a * dtheta/ds stays under the angular acceleration limit.

    Speeding up or slowing down at a where the frame turns by dtheta/ds per mm changes its rate
    by a dtheta/ds; the time law has one acceleration for the whole path, so the steepest turn
    of the frame along the path sets it (kept :data:`ANG_MARGIN` under the limit).
    s_mm : (n,) [mm]; step_rad : (n - 1,) as :func:`move_speed_caps` [rad].
    """
    if max_ang_accel_rad_s2 is None or len(s_mm) < 2:
        return float(accel_mm_s2)
    ds = np.diff(np.asarray(s_mm, float))
    ok = ds > TOL.length_mm
    kmax = float(np.max(np.where(ok, step_rad / np.where(ok, ds, 1.0), 0.0)))
    if kmax <= 0:
        return float(accel_mm_s2)
    return float(min(accel_mm_s2, max_ang_accel_rad_s2 * (1 - ANG_MARGIN) / kmax))


def rotation_time_s(angle_rad: Any, max_ang_speed_rad_s: float | None,
                    max_ang_accel_rad_s2: float | None) -> FloatArray:
    """(k,) durations of in-place rotations by ``angle_rad`` from rest to rest [s] (trapezoidal rate profile).

    theta >= w^2 / alpha: T = theta / w + w / alpha; else T = 2 sqrt(theta / alpha); with one limit
    only, the other is unbounded.  Both None: zero (an instant turn, today's behaviour).
    """
    th = np.asarray(angle_rad, float)
    w, a = max_ang_speed_rad_s, max_ang_accel_rad_s2
    if w is None and a is None:
        return np.zeros_like(th)
    if a is None:
        return th / w
    if w is None:
        return 2.0 * np.sqrt(th / a)
    return np.where(th >= w * w / a, th / w + w / a, 2.0 * np.sqrt(th / a))


def rotation_fraction(t_s: Any, angle_rad: float, max_ang_speed_rad_s: float | None,
                      max_ang_accel_rad_s2: float | None) -> FloatArray:
    """Share of an in-place rotation done at times ``t_s`` into it (0..1), on the profile of :func:`rotation_time_s`."""
    t = np.asarray(t_s, float)
    th = float(angle_rad)
    T = float(rotation_time_s(th, max_ang_speed_rad_s, max_ang_accel_rad_s2))
    if th <= 0 or T <= 0:
        return np.ones_like(t)
    t = np.clip(t, 0.0, T)
    w, a = max_ang_speed_rad_s, max_ang_accel_rad_s2
    if a is None:
        return t / T
    ta = T / 2.0 if (w is None or th < w * w / a) else w / a
    peak = a * ta
    up = 0.5 * a * t * t
    cruise = 0.5 * a * ta * ta + peak * (t - ta)
    r = T - t
    down = th - 0.5 * a * r * r
    ang = np.where(t <= ta, up, np.where(t >= T - ta, down, cruise))
    return np.clip(ang / th, 0.0, 1.0)


def rotation_times_at(fraction: Any, angle_rad: float, max_ang_speed_rad_s: float | None,
                      max_ang_accel_rad_s2: float | None) -> FloatArray:
    """Inverse of :func:`rotation_fraction`: times [s] at which shares ``fraction`` of the rotation are done."""
    f = np.clip(np.asarray(fraction, float), 0.0, 1.0)
    th = float(angle_rad)
    T = float(rotation_time_s(th, max_ang_speed_rad_s, max_ang_accel_rad_s2))
    w, a = max_ang_speed_rad_s, max_ang_accel_rad_s2
    if a is None or th <= 0:
        return f * T
    ta = T / 2.0 if (w is None or th < w * w / a) else w / a
    ang = f * th
    acc_ang = 0.5 * a * ta * ta
    peak = a * ta
    t_up = np.sqrt(2.0 * np.maximum(ang, 0.0) / a)
    t_cr = ta + (ang - acc_ang) / peak
    t_dn = T - np.sqrt(2.0 * np.maximum(th - ang, 0.0) / a)
    return np.where(ang <= acc_ang, t_up, np.where(ang >= th - acc_ang, t_dn, t_cr))
