"""The compiled stepping loop of the virtual cell (numba, ``cache=True``).

One loop serves every controller / estimator / filter / actuator combination:
integer codes select the branches (:mod:`finplan.control` registries), a float
vector carries the constants (indices below).  Everything is along the tool
axis: position ``x`` [mm] (+ into the part, 0 = on the planned surface),
forces [N], masses [kg].

:func:`step_loop` is compiled with numba when it is installed; ``step_loop_py``
is the same loop as plain Python (the benchmark's reference).  Without numba
the plain version is used (correct, about 100x slower).
"""

from __future__ import annotations

import math
import types

import numpy as np

from ..control import controllers as _c
from ..control import estimators as _e
from ..control import filters as _f
from .atomics import call_sleep, load_acquire, store_release
from .reduce import PW_BLOCK, pw_leaf  # numpy's pairwise-sum leaf, shared with the reductions

# --- integer configuration: icfg[...] ---------------------------------------------------
I_CTRL, I_EST, I_ACT, I_IDEAL, I_SUB, I_LOOP_N, I_SENS_N, I_DELAY_N, I_NF = range(9)
I_F0 = 9  # four filter slots: 9..12
I_FFT_N, I_FFT_HOP, I_FFT_DEC, I_MED_N, I_FILT_INPUT = 13, 14, 15, 16, 17
#: the stride of the rows kept only at the trace's rate (LEAN_ROWS): step k's values go to column k // stride
#: when k % stride == 0 (1, the default: every row at every step, in place)
I_OUT_STRIDE = 18
N_ICFG = 19

# --- float constants: P[...] -------------------------------------------------------------
(P_DT, P_K_ENV, P_C_ENV, P_GAP, P_K_HAT, P_M_HAT, P_BIAS, P_DIV_F, P_DIV_MM,
 P_G0, P_G1, P_G2, P_G3, P_G4,
 P_E0, P_E1, P_E2,
 P_A0, P_A1, P_A2, P_A3, P_A4, P_A5, P_A6, P_A7, P_A8, P_A9,
 P_NOTCH_K1, P_NOTCH_K2, P_BAND_LO, P_BAND_HI, P_FFT_FS, P_FC0, P_TD_R0, P_TD_H0, P_LP_ALPHA) = range(36)
N_P = 36

# --- output columns: out[col, k] -----------------------------------------------------------
O_FORCE, O_MEAS, O_EST, O_ZCMD, O_Z, O_DRIVE, O_FC = range(7)
#: the inputs the loop made itself (generating mode): planned point, speed, travel direction, surface error
O_X, O_Y, O_ZP, O_SPEED, O_DIRX, O_DIRY, O_ERR = range(7, 14)
N_OUT = 14
#: the rows written at the output stride icfg[I_OUT_STRIDE] (compacted at the start of their rows: the rest
#: of those rows is never touched); every other row is written at every step
LEAN_ROWS = (O_MEAS, O_ZCMD, O_Z, O_DRIVE, O_FC)
#: with gi[GI_OMASK] = RING_MASK: the surface error at the output stride (compacted); out then has
#: N_OUT_RING rows
O_TERR = 14
N_OUT_RING = 15
#: the made inputs' rows kept in a ring with gi[GI_OMASK] = RING_MASK (what a run needs of them is the error
#: in the trace; the planned z, nothing)
RING_ROWS = (O_ZP, O_ERR)

# --- the inputs made inside the loop (generating mode): G[...] float constants, gi[...] integers ------------
(G_T0, G_TLO, G_THI, G_OFFSET, G_TAN_TILT, G_XC, G_WAVE_HALF, G_TWO_PI, G_LAM, G_PH0, G_PH1, G_TRACK_C,
 G_VIB_AMP, G_VIB_F, G_VIB_DRIFT, G_VIB_PERIOD, G_VIB_PH, G_WEIGHT, G_PAYLOAD_C, G_NULL, G_TINY) = range(21)
N_G = 21
#: gi[GI_NTRACK] sinusoids of tracking error (0: none), gi[GI_VIB] 1 with vibration, gi[GI_PAYLOAD] 0 none /
#: 1 the weight / 2 the identified weight subtracted; gi[GI_FIRST_MOVE] out: first step that moves (-1: none)
GI_NTRACK, GI_VIB, GI_PAYLOAD, GI_FIRST_MOVE = range(4)
#: gi[GI_OMASK]: the index mask of the rows RING_ROWS of ``out`` (-1: column k, the whole run kept;
#: RING_MASK: column k & RING_MASK, a ring the loop reads the error back from, its trace samples copied to
#: row O_TERR at the output stride)
GI_OMASK = 4
#: gi[GI_PMASK]: the same for the planned x and y, the path speed and the travel direction (rows O_X, O_Y,
#: O_SPEED, O_DIRX, O_DIRY):
#: -1 the whole run, RING_MASK a ring (the maker beside the loop then gathers what the run needs of them)
GI_PMASK = 5
N_GI = 6

#: signals checked for divergence, in the order they are reported
DIVERGED_SIGNALS = ("force_n", "z_mm", "force_est_n", "drive")

# filter state slots in fs[]
_NOTCH, _TD, _MED, _LP = 0, 14, 17, 19
N_FS = 24


#: how the filter chain of the step loop tracks the vibration (one call site, inlined by hand: a per-step
#: call with array arguments costs reference counting)
_CHAIN_DOC = """The notch's spectrum search keeps a sliding DFT of the last ``fft_n`` samples (at the FFT rate) on
the bins of the search band and two more on each side: S_j(n) = e^{i 2 pi j / N} (S_j(n-1) + x(n) - x(n-N))
is exactly the DFT of the segment, oldest sample first, and the Hann window is applied in the frequency
domain (0.5 S_j - 0.25 (S_{j-1} + S_{j+1})).  The peak is searched every hop, refined by parabolic
interpolation."""




# --- the inputs, made a block ahead of the force loop (gen_chunk, compiled with the force loop's fastmath flags, as
# numba always compiled it when gen_loop called it first; see the compile section): the operations
# of finplan.sim.cell.cell_inputs, the numpy reference, except the sines of the waves, the drift, the tracking
# error and the vibration, which are anchored or rotated (anchored_sin, gen_track, gen_vib) instead of one
# libm call per step: within a few hundred ulp of the reference (tests/test_sim_loop_inputs.py).  Made in
# their own compiled function, a block of GEN_BLOCK steps at a time, in short loops of their own, and read
# back by the force loop while they are in the cache: the force loop's registers are left to the force loop.


def gen_seek(x, xp, j):
    """Index j with xp[j] <= x < xp[j+1] (len - 1 at the end), searched forward from ``j`` (x never decreases)."""
    last = xp.shape[0] - 1
    while j < last and xp[j + 1] <= x:
        j += 1
    return j


def gen_interp(x, xp, fv, row, j, slope):
    """numpy.interp(x, xp, fv[row]) at a point with ``j`` from :func:`gen_seek` (x inside [xp[0], xp[-1]]);
    ``slope`` is :func:`gen_slope` of the segment (computed once per segment: the same value).  The values
    must be finite (:func:`finplan.sim.cell.loop_inputs` checks): numpy's fallback for a NaN product is
    then never taken (and testing for it costs more than the rest of the interpolation)."""
    if j >= xp.shape[0] - 1 or xp[j] == x:
        return fv[row, j]
    return slope * (x - xp[j]) + fv[row, j]


def gen_slope(xp, fv, row, j):
    """The slope numpy.interp uses on segment j of fv[row] (0 past the end)."""
    if j >= xp.shape[0] - 1:
        return 0.0
    return (fv[row, j + 1] - fv[row, j]) / (xp[j + 1] - xp[j])


#: scratch of the generating mode (gst[...]): the tracking sinusoids' rotation (sin, cos of w dt; sin, cos of
#: the current phase), then three anchored sines (anchor phase, its sin and cos, the anchors moved since the
#: last exact one): the two waves and the drift
GS_TRACK_RS, GS_TRACK_RC, GS_TRACK_S, GS_TRACK_C = 0, 16, 32, 48
GS_WAVE_X, GS_WAVE_Y, GS_DRIFT = 64, 68, 72
#: the trajectory segment whose slopes (x, y, z, speed) are held at GS_SLOPE..GS_SLOPE+3, and the
#: quaternions' segment with its slopes at GS_QSLOPE..GS_QSLOPE+3
GS_SEG, GS_SLOPE = 76, 77
GS_QSEG, GS_QSLOPE = 81, 82
#: the vibration: running sum of the instantaneous frequency [Hz], last phase [rad], its sin and cos
GS_VIB_CS, GS_VIB_PHI, GS_VIB_S, GS_VIB_C = 86, 87, 88, 89
#: the search index into the trajectory's times (a float holding an integer); the direction held through stops
GS_J = 90
GS_DIR_X, GS_DIR_Y = 91, 92
N_GST = 93
#: the tracking sinusoids are evaluated exactly every TRACK_ANCHOR steps and rotated in between
TRACK_ANCHOR = 256
#: the vibration's sine is evaluated exactly every VIB_ANCHOR steps and rotated in between
VIB_ANCHOR = 64
#: an anchored sine is evaluated exactly when its phase has moved further than this from the anchor [rad];
#: a rotation by more than this is replaced by an exact evaluation
ANCHOR_RAD = 0.25
#: within this of its anchor an anchored sine takes the short series (to d^7 and d^8: the next terms below
#: 1e-19); further, the anchor moves to the phase by the long series, at most SOFT_ANCHORS times in a row
#: before an exact evaluation [rad]
SHORT_RAD = 1.0 / 32.0
SOFT_ANCHORS = 8
#: steps made per call of gen_chunk; the vibration, the payload and the error's rate wait in a ring of
#: 2 GEN_BLOCK steps
GEN_BLOCK = 256
RING_MASK = 2 * GEN_BLOCK - 1


def gen_init(gst):
    """Reset the generating mode's scratch (every anchor unset, the sums and the search index at 0)."""
    for i in range(gst.shape[0]):
        gst[i] = math.nan
    gst[GS_VIB_CS] = 0.0
    gst[GS_J] = 0.0
    gst[GS_DIR_X] = 1.0
    gst[GS_DIR_Y] = 0.0


def sincos_small(d):
    """(sin d, cos d) for |d| <= ANCHOR_RAD by their Taylor series to d^11 and d^12 (the next terms below
    3e-18 at |d| = 0.25): within an ulp or two of libm."""
    d2 = d * d
    sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0 - d2 * (1.0 / 362880.0
                                                                                    - d2 * (1.0 / 39916800.0))))))
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 * (1.0 / 40320.0 - d2 * (
        1.0 / 3628800.0 - d2 * (1.0 / 479001600.0))))))
    return sd, cd


def anchored_sin(a, gst, o):
    """sin(a) from the anchor phase A (gst[o], its sin and cos at o+1, o+2) and d = a - A.

    sin(A + d) = sin A cos d + cos A sin d.  Within SHORT_RAD of the anchor, cos d and sin d by their
    series to d^8 and d^7 (the next terms below 1e-19); within ANCHOR_RAD, by the long series
    (:func:`sincos_small`), and the anchor moves to a (its sin and cos from the old one: a soft anchor,
    counted in gst[o+3]); further away, after SOFT_ANCHORS soft anchors in a row, or at the first call,
    a becomes the anchor evaluated exactly (libm).  A few ulp from libm's sin(a), at a fraction of its cost.
    """
    d = a - gst[o]
    ad = abs(d)
    if ad <= SHORT_RAD:
        d2 = d * d
        sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))))
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 * (1.0 / 40320.0))))
        return gst[o + 1] * cd + gst[o + 2] * sd
    if ad <= ANCHOR_RAD and gst[o + 3] < SOFT_ANCHORS:
        sd, cd = sincos_small(d)
        s0 = gst[o + 1]
        c0 = gst[o + 2]
        s = s0 * cd + c0 * sd
        gst[o] = a
        gst[o + 1] = s
        gst[o + 2] = c0 * cd - s0 * sd
        gst[o + 3] += 1.0
        return s
    gst[o] = a
    s = math.sin(a)
    gst[o + 1] = s
    gst[o + 2] = math.cos(a)
    gst[o + 3] = 0.0
    return s


def gen_track(k, dt, sines, ntrack, gst):
    """Sum of the ``ntrack`` tracking sinusoids sin(w_q t + phi_q) at step k (called for k = 0, 1, 2, ...).

    Exact (libm) every TRACK_ANCHOR steps, rotated by (cos w dt, sin w dt) in between: the rotation's
    rounding stays within about 2 TRACK_ANCHOR ulp of the amplitude.
    """
    t = k * dt
    if k % TRACK_ANCHOR == 0:
        if k == 0:
            for q in range(ntrack):
                gst[GS_TRACK_RS + q] = math.sin(sines[0, q] * dt)
                gst[GS_TRACK_RC + q] = math.cos(sines[0, q] * dt)
        for q in range(ntrack):
            a = sines[0, q] * t + sines[1, q]
            gst[GS_TRACK_S + q] = math.sin(a)
            gst[GS_TRACK_C + q] = math.cos(a)
    else:
        for q in range(ntrack):
            s = gst[GS_TRACK_S + q]
            c = gst[GS_TRACK_C + q]
            rs = gst[GS_TRACK_RS + q]
            rc = gst[GS_TRACK_RC + q]
            gst[GS_TRACK_S + q] = s * rc + c * rs
            gst[GS_TRACK_C + q] = c * rc - s * rs
    sig = 0.0
    for q in range(ntrack):
        sig += gst[GS_TRACK_S + q]
    return sig


def gen_track_run(n, dt, sines, ntrack, gst):
    """:func:`gen_track` for steps 0..n-1 as an (n,) array (for checks)."""
    out = np.empty(n)
    for k in range(n):
        out[k] = gen_track(k, dt, sines, ntrack, gst)
    return out


def gen_rate(k, n, prev, cur, nxt, dt):
    """numpy.gradient at step k of a signal sampled every dt (one-sided at the ends)."""
    if k == 0:
        return (nxt - cur) / dt
    if k == n - 1:
        return (cur - prev) / dt
    return (nxt - prev) / (2.0 * dt)


def gen_dir(k, n, px, py, cx, cy, nx, ny, null, tiny):
    """Unit travel direction at step k (numpy.gradient of the points, as cell_inputs); moving: 1 or 0."""
    if k == 0:
        dx = (nx - cx) / 1.0
        dy = (ny - cy) / 1.0
    elif k == n - 1:
        dx = (cx - px) / 1.0
        dy = (cy - py) / 1.0
    else:
        dx = (nx - px) / 2.0
        dy = (ny - py) / 2.0
    nrm = math.sqrt(dx * dx + dy * dy)
    if nrm > null:
        d = nrm if nrm > tiny else tiny
        return dx / d, dy / d, 1
    return 1.0, 0.0, 0


def gen_vib(k0, k1, dt, G, gst, ring):
    """Vibration force [N] of steps k0..k1-1 into ring[0, k & RING_MASK] (called for consecutive chunks
    from k0 = 0): A sin(2 pi dt sum f_inst + phi), f_inst = f + drift sin(2 pi t / period).

    The drift's sine is rotated by (sin, cos of 2 pi dt / period), exact every VIB_ANCHOR steps.  The phase
    is then the reference's sum; its sine is rotated from the previous step's by the phase's change (the
    difference of two floats of the same binade: exact), with libm every VIB_ANCHOR steps and after a
    change larger than ANCHOR_RAD: within about 3 VIB_ANCHOR ulp of the amplitude.  The state (the sum,
    the last phase and the two rotations) is kept in locals over the chunk and in gst between chunks.
    """
    two_pi = G[G_TWO_PI]
    f0 = G[G_VIB_F]
    drift = G[G_VIB_DRIFT]
    period = G[G_VIB_PERIOD]
    ph = G[G_VIB_PH]
    amp = G[G_VIB_AMP]
    cs = gst[GS_VIB_CS]
    prev = gst[GS_VIB_PHI]
    s = gst[GS_VIB_S]
    c = gst[GS_VIB_C]
    ds = gst[GS_DRIFT]
    dc = gst[GS_DRIFT + 1]
    rs = math.sin(two_pi * dt / period)
    rc = math.cos(two_pi * dt / period)
    for k in range(k0, k1):
        if k % VIB_ANCHOR == 0:
            a = two_pi * (k * dt) / period
            ds = math.sin(a)
            dc = math.cos(a)
        else:
            ds, dc = ds * rc + dc * rs, dc * rc - ds * rs
        cs = cs + (f0 + drift * ds)
        phi = two_pi * cs * dt + ph
        d = phi - prev
        prev = phi
        if k % VIB_ANCHOR == 0 or not (abs(d) <= ANCHOR_RAD):
            s = math.sin(phi)
            c = math.cos(phi)
        else:
            sd, cd = sincos_small(d)
            s, c = s * cd + c * sd, c * cd - s * sd
        ring[0, k & RING_MASK] = amp * s
    gst[GS_VIB_CS] = cs
    gst[GS_VIB_PHI] = prev
    gst[GS_VIB_S] = s
    gst[GS_VIB_C] = c
    gst[GS_DRIFT] = ds
    gst[GS_DRIFT + 1] = dc


def gen_payload(tt, G, tr_t, tr_q, mode, j, gst):
    """Payload weight along the tool axis [N] at trajectory time tt (segment j), or what is left of it
    once compensated; the segment's quaternion slopes are kept in gst."""
    if gst[GS_QSEG] != j:
        gst[GS_QSEG] = j
        for r in range(4):
            gst[GS_QSLOPE + r] = gen_slope(tr_t, tr_q, r, j)
    w = gen_interp(tt, tr_t, tr_q, 0, j, gst[GS_QSLOPE])
    a = gen_interp(tt, tr_t, tr_q, 1, j, gst[GS_QSLOPE + 1])
    b = gen_interp(tt, tr_t, tr_q, 2, j, gst[GS_QSLOPE + 2])
    c = gen_interp(tt, tr_t, tr_q, 3, j, gst[GS_QSLOPE + 3])
    nrm = math.sqrt(((w * w + a * a) + b * b) + c * c)
    a = a / nrm
    b = b / nrm
    weight = G[G_WEIGHT] * (-(1.0 - 2.0 * (a * a + b * b)))
    if mode == 2:
        return weight * G[G_PAYLOAD_C]
    return weight


def gen_chunk(k0, k1, n, dt, G, gi, tr_t, tr_v, tr_q, sines, gst, out, ring):
    """Make the inputs of steps k0..k1-1 of n (called for consecutive chunks from k0 = 0).

    Writes the planned point, speed and real-surface error to out[O_X, O_Y, O_ZP, O_SPEED, O_ERR][k], the
    vibration and payload forces [N] to ring[0 and 1, k & RING_MASK]; then, for the steps whose next step
    is now made (k0 - 1 .. k1 - 2, and k1 - 1 at the end), the error's rate [mm/s] (numpy.gradient) to
    ring[2, k & RING_MASK] and the travel direction to out[O_DIRX, O_DIRY][k] (held through stops;
    gi[GI_FIRST_MOVE] the first step that moves).  The state (search index, anchors, rotations, the
    vibration's sum, the held direction) is carried in ``gst`` (:func:`gen_init`).  The
    planned z's and the surface error's are written at column k & gi[GI_OMASK] (k itself with -1, a
    ring with RING_MASK).
    """
    t0 = G[G_T0]
    tlo = G[G_TLO]
    thi = G[G_THI]
    two_pi = G[G_TWO_PI]
    pay_mode = gi[GI_PAYLOAD]
    om = gi[GI_OMASK]  # the planned z and the surface error: -1 column k; RING_MASK a ring
    pm = gi[GI_PMASK]  # the planned x, y and the direction: the same
    j = int(gst[GS_J])
    for k in range(k0, k1):
        tt = k * dt + t0
        if tt < tlo:
            tt = tlo
        elif tt > thi:
            tt = thi
        j = gen_seek(tt, tr_t, j)
        if gst[GS_SEG] != j:
            gst[GS_SEG] = j
            for r in range(4):
                gst[GS_SLOPE + r] = gen_slope(tr_t, tr_v, r, j)
        x = gen_interp(tt, tr_t, tr_v, 0, j, gst[GS_SLOPE])
        y = gen_interp(tt, tr_t, tr_v, 1, j, gst[GS_SLOPE + 1])
        out[O_X, k & pm] = x
        out[O_Y, k & pm] = y
        out[O_ZP, k & om] = gen_interp(tt, tr_t, tr_v, 2, j, gst[GS_SLOPE + 2])
        out[O_SPEED, k & pm] = gen_interp(tt, tr_t, tr_v, 3, j, gst[GS_SLOPE + 3])
        out[O_ERR, k & om] = (G[G_OFFSET] + G[G_TAN_TILT] * (x - G[G_XC])
                         + G[G_WAVE_HALF] * (anchored_sin(two_pi * x / G[G_LAM] + G[G_PH0], gst, GS_WAVE_X)
                                             + anchored_sin(two_pi * y / G[G_LAM] + G[G_PH1], gst, GS_WAVE_Y)))
        if pay_mode > 0:
            ring[1, k & RING_MASK] = gen_payload(tt, G, tr_t, tr_q, pay_mode, j, gst)
        else:
            ring[1, k & RING_MASK] = 0.0
    gst[GS_J] = j
    ntrack = gi[GI_NTRACK]
    if ntrack > 0:
        c = G[G_TRACK_C]
        for k in range(k0, k1):
            out[O_ERR, k & om] = out[O_ERR, k & om] + gen_track(k, dt, sines, ntrack, gst) * c
    if gi[GI_VIB] == 1:
        gen_vib(k0, k1, dt, G, gst, ring)
    else:
        for k in range(k0, k1):
            ring[0, k & RING_MASK] = 0.0
    null = G[G_NULL]
    tiny = G[G_TINY]
    last_dx = gst[GS_DIR_X]
    last_dy = gst[GS_DIR_Y]
    kr0 = k0 - 1 if k0 > 0 else 0
    kr1 = k1 if k1 >= n else k1 - 1
    for k in range(kr0, kr1):
        kp = k - 1 if k > 0 else 0
        kn = k + 1 if k + 1 < n else k
        ring[2, k & RING_MASK] = gen_rate(k, n, out[O_ERR, kp & om], out[O_ERR, k & om], out[O_ERR, kn & om], dt)
        ddx, ddy, moving = gen_dir(k, n, out[O_X, kp & pm], out[O_Y, kp & pm], out[O_X, k & pm], out[O_Y, k & pm],
                                   out[O_X, kn & pm], out[O_Y, kn & pm], null, tiny)
        if moving == 1:
            if gi[GI_FIRST_MOVE] < 0:
                gi[GI_FIRST_MOVE] = k
            last_dx = ddx
            last_dy = ddy
        out[O_DIRX, k & pm] = last_dx
        out[O_DIRY, k & pm] = last_dy
    gst[GS_DIR_X] = last_dx
    gst[GS_DIR_Y] = last_dy


#: the inputs' ring between :func:`gen_ahead` on a thread of its own and the force loop (``gen == 2``):
#: steps it holds at most (a power of two; AHEAD_VALUES a step; 10 MB):
#: long enough that the maker, faster than the loop, ends well before it on a run of a few minutes, its
#: thread then free for the work that needs the path only (``run_cell``'s ``beside``)
AHEAD_STEPS = 1 << 18
#: values a step in that ring: the surface error, its rate, the vibration and payload forces, the sensor noise
AHEAD_VALUES = 5
#: status[...] of a loop with its inputs made on another thread (status then has N_STATUS_AHEAD elements):
#: the steps whose inputs are made (the maker's release store), the steps the loop has read (the loop's,
#: every AHEAD_READ_EVERY steps), 1 once the loop has ended (the maker stops), 1 if the maker failed
SY_MADE, SY_READ, SY_STOP, SY_FAIL = 2, 3, 4, 5
#: status[SY_SLEEP]: the address of libc's usleep (0: none), which the loop calls after AHEAD_SPINS reads of
#: the count in vain (for AHEAD_NAP_US each time), so that it does not hold a CPU the maker may need
SY_SLEEP = 6
N_STATUS_AHEAD = 7
AHEAD_READ_EVERY = 1024
AHEAD_SPINS = 256
AHEAD_NAP_US = 20


def pw_mean(a, n):
    """numpy.mean(a[:n]) of a contiguous float64 row: numpy's pairwise sum (:func:`finplan.sim.reduce._pw`)
    without recursion (its halves walked with a stack; a recursive compiled callee is not linked safely
    into a cached caller), divided by n."""
    if n <= PW_BLOCK:
        return (0.0 + pw_leaf(a, 0, n)) / n
    lo_s = np.empty(192, dtype=np.int64)
    n_s = np.empty(192, dtype=np.int64)
    op_s = np.empty(192, dtype=np.int64)  # 0: sum the part; 1: add the two sums on top of the value stack
    vals = np.empty(192)
    top = 0
    nv = 0
    lo_s[0] = 0
    n_s[0] = n
    op_s[0] = 0
    top = 1
    while top > 0:
        top -= 1
        lo = lo_s[top]
        m = n_s[top]
        if op_s[top] == 1:
            r = vals[nv - 1]
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + r
            continue
        if m <= PW_BLOCK:
            vals[nv] = pw_leaf(a, lo, m)
            nv += 1
            continue
        m2 = m // 2
        m2 -= m2 % 8
        op_s[top] = 1  # after both halves: their sum (the first half's plus the second's)
        top += 1
        lo_s[top] = lo + m2  # the second half, summed after the first
        n_s[top] = m - m2
        op_s[top] = 0
        top += 1
        lo_s[top] = lo
        n_s[top] = m2
        op_s[top] = 0
        top += 1
    return (0.0 + vals[0]) / n


def gen_speed_max(n, dt, G, tr_t, tr_v):
    """The largest path speed [mm/s] :func:`gen_chunk` makes over steps 0..n-1 (the same operations, compiled
    with its flags: the same values; the caller checks it against the made row all the same).

    Within a segment of the trajectory the interpolated speed is monotonic in the step (rounding included),
    so only the first and the last step of each segment are interpolated."""
    t0 = G[G_T0]
    tlo = G[G_TLO]
    thi = G[G_THI]
    j = 0
    seg = -1
    slope = 0.0
    vmax = -np.inf
    prev_tt = 0.0
    for k in range(n):
        tt = k * dt + t0
        if tt < tlo:
            tt = tlo
        elif tt > thi:
            tt = thi
        j = gen_seek(tt, tr_t, j)
        if seg != j:
            if seg >= 0:  # the last step of the segment before
                v = gen_interp(prev_tt, tr_t, tr_v, 3, seg, slope)
                if v > vmax:
                    vmax = v
            seg = j
            slope = gen_slope(tr_t, tr_v, 3, j)
            v = gen_interp(tt, tr_t, tr_v, 3, j, slope)  # its first step
            if v > vmax:
                vmax = v
        prev_tt = tt
    if seg >= 0:
        v = gen_interp(prev_tt, tr_t, tr_v, 3, seg, slope)
        if v > vmax:
            vmax = v
    return vmax


def gen_ahead(st, n, dt, G, gi, tr_t, tr_v, tr_q, sines, gst, out, ring, ib, status, rng, noise_std, noise,
              gp, gath, gv, gbuf, trxy, tstride, fdir):
    """Make the loop's inputs on a thread of its own (:func:`_gen_loop` with ``gen == 2`` reads them), from
    where the last call stopped (st (2,) int: the next block's first step, the steps copied out) until the
    ring ``ib`` (4 AHEAD_STEPS,) is full or every step is made; True once they are.

    The same calls of :func:`gen_chunk`, block for block, as the loop makes itself (``gen == 1``): the same
    values.  A step's five inputs (the surface error, its rate, the vibration and the payload force, and
    the sensor noise ``0.0 + noise_std * rng.standard_normal()``, drawn in the order of the steps: the
    numbers of :func:`finplan.sim.noise.normal`; 0 without noise; ``noise[k]`` where ``noise`` (n,) is
    given whole) go to ib[AHEAD_VALUES (k % cap) ...]
    once its next step is made (its rate needs it); status[SY_MADE] then
    counts them (a release store), status[SY_READ] is how far the loop has read (the maker writes a slot
    only after that), status[SY_STOP] 1 ends the making.  The planned point, speed and direction go to
    ``out`` as in the loop's own making (rows the loop does not write).

    With the planned x, y, speed and direction in a ring (gi[GI_PMASK] = RING_MASK), what a run needs of
    them is kept as they are made: for each plan p of gp (P, 6) int (m, nb, the next sample, its middle
    step, the next block, the speeds held of it), the x, y and direction of the middle steps b m + m // 2
    of its nb samples into gath[p, 0:4, b] and the mean speed of each block of m steps into gv[p, b]
    (numpy's mean of the m values, held in gbuf[p]); x and y of every ``tstride``-th step into
    trxy[0:2, k // tstride] (st[2] the next); the direction of the first step that moves into fdir[1:3]
    (fdir[0] 1 once kept), the largest speed into fdir[3].
    """
    cap = ib.shape[0] // AHEAD_VALUES
    mask = cap - 1
    om = gi[GI_OMASK]
    pm = gi[GI_PMASK]
    npl = gp.shape[0]
    gen_to = st[0]
    made = st[1]
    while gen_to < n:
        if load_acquire(status, SY_STOP) != 0:
            break
        k_end = gen_to + GEN_BLOCK
        if k_end > n:
            k_end = n
        upto = k_end - 1 if k_end < n else n
        if upto - load_acquire(status, SY_READ) > cap:
            break
        gen_chunk(gen_to, k_end, n, dt, G, gi, tr_t, tr_v, tr_q, sines, gst, out, ring)
        for k in range(made, upto):  # (short loops, each with its own few arrays)
            r = k & RING_MASK
            b = AHEAD_VALUES * (k & mask)
            ib[b] = out[O_ERR, k & om]
            ib[b + 1] = ring[2, r]
            ib[b + 2] = ring[0, r]
            ib[b + 3] = ring[1, r]
        if noise.shape[0] == n:
            for k in range(made, upto):
                ib[AHEAD_VALUES * (k & mask) + 4] = noise[k]
        elif noise_std > 0.0:
            for k in range(made, upto):
                ib[AHEAD_VALUES * (k & mask) + 4] = 0.0 + noise_std * rng.standard_normal()
        else:
            for k in range(made, upto):
                ib[AHEAD_VALUES * (k & mask) + 4] = 0.0
        if pm != -1:
            vmx = fdir[3]
            for k in range(made, upto):
                v = out[O_SPEED, k & pm]
                vmx = v if v > vmx else vmx
            fdir[3] = vmx
            for p in range(npl):
                m = gp[p, 0]
                nb = gp[p, 1]
                bq = gp[p, 4]
                f = gp[p, 5]
                k = made
                while k < upto and bq < nb:  # the blocks' speeds, each block's mean once whole
                    gbuf[p, f] = out[O_SPEED, k & pm]
                    f += 1
                    if f == m:
                        gv[p, bq] = pw_mean(gbuf[p], m)
                        bq += 1
                        f = 0
                    k += 1
                gp[p, 4] = bq
                gp[p, 5] = f
                q = gp[p, 2]
                kq = gp[p, 3]
                while q < nb and kq < upto:  # the samples' middle steps made here
                    gath[p, 0, q] = out[O_X, kq & pm]
                    gath[p, 1, q] = out[O_Y, kq & pm]
                    gath[p, 2, q] = out[O_DIRX, kq & pm]
                    gath[p, 3, q] = out[O_DIRY, kq & pm]
                    q += 1
                    kq = q * m + m // 2
                gp[p, 2] = q
                gp[p, 3] = kq
            if tstride > 0:
                q = st[2]
                while q * tstride < upto:
                    trxy[0, q] = out[O_X, (q * tstride) & pm]
                    trxy[1, q] = out[O_Y, (q * tstride) & pm]
                    q += 1
                st[2] = q
            fm = gi[GI_FIRST_MOVE]
            if fdir[0] == 0.0 and made <= fm < upto:
                fdir[0] = 1.0
                fdir[1] = out[O_DIRX, fm & pm]
                fdir[2] = out[O_DIRY, fm & pm]
        made = upto
        gen_to = k_end
        store_release(status, SY_MADE, made)
    st[0] = gen_to
    st[1] = made
    return gen_to >= n


def _loop(icfg, P, f_cmd, err_mm, errdot_mm_s, vib_n, noise_n, payload_n, out, status):
    """Step the cell on inputs given as arrays (n,) per control step; see :func:`_gen_loop`."""
    G = np.zeros(N_G)
    gi = np.zeros(N_GI, dtype=np.int64)
    gi[GI_OMASK] = -1
    gi[GI_PMASK] = -1
    empty = np.zeros((4, 1))
    return gen_loop(icfg, P, 0, G, gi, empty[0], empty, empty, np.zeros((2, 1)), f_cmd, err_mm, errdot_mm_s,
                    vib_n, noise_n, payload_n, out, status)


def _gen_loop(icfg, P, gen, G, gi, tr_t, tr_v, tr_q, sines, f_cmd, err_mm, errdot_mm_s, vib_n, noise_n, payload_n,
              out, status):
    """Step the cell over ``n = len(f_cmd)`` control periods; write ``out`` (N_OUT, n).

    Inputs per control step: force command [N] (array), real-surface error along
    the axis [mm] (+ into the part) and its rate [mm/s], vibration force on the
    measured signals [N], sensor noise [N] (array), residual payload weight on the
    sensor [N].  With ``gen == 0`` they are the arrays ``err_mm``, ``errdot_mm_s``,
    ``vib_n``, ``payload_n``; with ``gen == 1`` the loop makes them itself, step
    by step, from the trajectory (``tr_t`` (m,) [s], ``tr_v`` (4, m): x, y, z
    [mm], speed [mm/s]; ``tr_q`` (4, m) quaternions w, x, y, z), the tracking
    sinusoids ``sines`` (2, gi[GI_NTRACK]: 2 pi f [rad/s], phase [rad]) and the
    constants ``G`` (see the G_ indices), exactly as
    :func:`finplan.sim.cell.cell_inputs` does in numpy, and writes the planned
    point, speed, direction and surface error to out[O_X..O_ERR] (the direction
    of the steps before the first one that moves is left (1, 0); gi[GI_FIRST_MOVE]
    says which step that is).  ``status`` (2,) int: status[0] is the step at which a
    divergence was detected (checked every 32 periods; -1 if none).  The rows of
    :data:`LEAN_ROWS` are written every icfg[I_OUT_STRIDE]-th step only, at column
    k // stride (by default every step, at column k).  With ``gen == 2`` the inputs
    are made at the same time on another thread by :func:`gen_ahead` (the same
    values): ``err_mm`` is its ring (AHEAD_VALUES cap,: the noise too) and ``status``
    (N_STATUS_AHEAD,) carries the two threads' counts (SY_ indices).
    """
    n = f_cmd.shape[0]
    dt = P[P_DT]
    sub = icfg[I_SUB]
    h = dt / sub
    ctrl = icfg[I_CTRL]
    est = icfg[I_EST]
    act = icfg[I_ACT]
    ideal = icfg[I_IDEAL] == 1
    loop_n = icfg[I_LOOP_N]
    sens_n = icfg[I_SENS_N]
    t_loop = loop_n * dt
    k_env = P[P_K_ENV]
    c_env = P[P_C_ENV]
    k_hat = P[P_K_HAT]
    m_hat = P[P_M_HAT]
    div_f = P[P_DIV_F]
    div_mm = P[P_DIV_MM]

    # plant state
    x = -P[P_GAP]
    v = 0.0
    acc = 0.0
    cur = 0.0           # coil / motor current [A]
    ys = x              # position servo output
    yd = 0.0
    nd = icfg[I_DELAY_N]
    delay = np.full(nd + 1, x)
    d_idx = 0
    drive = 0.0         # force the actuator applies [N]
    # estimator state
    xh = x
    vh = 0.0
    eint_obs = 0.0
    z1 = 0.0
    z2 = 0.0
    a_lp = 0.0
    # controller state
    e_int = 0.0
    u_force = 0.0
    zc = x
    dx = x
    dvx = 0.0
    k_est = k_hat
    # adrc joint state
    z1a = 0.0
    z2a = 0.0
    tau_f_prev = 0.0
    taud_prev = 0.0
    # sensing
    hold = 0.0
    fs = np.zeros(N_FS)
    fs[_NOTCH + 9] = P[P_FC0]
    b0, b1, b2, a1, a2 = notch_coeffs(P[P_FC0], P[P_NOTCH_K1], P[P_NOTCH_K2], 1.0 / dt)
    fs[_NOTCH + 4] = b0
    fs[_NOTCH + 5] = b1
    fs[_NOTCH + 6] = b2
    fs[_NOTCH + 7] = a1
    fs[_NOTCH + 8] = a2
    med_buf = np.zeros(2 * max(icfg[I_MED_N], 1))
    med_nan = 0         # NaNs in the median's window
    nfft = icfg[I_FFT_N]
    fft_buf = np.zeros(nfft)
    ist = np.zeros(8, dtype=np.int64)
    # identified transfer function (act 4, finplan.ident): numerator (delay as leading zeros) then a1..a_na
    # stored after the N_P constants of P; input and output histories, stepped every tf_hold periods
    tf_nb = 1
    tf_na = 1
    tf_hold = 1
    if act == 4:
        tf_nb = int(P[P_A4])
        tf_na = int(P[P_A5])
        tf_hold = int(P[P_A6])
    tf_u = np.zeros(max(tf_nb, 1))
    tf_y = np.zeros(max(tf_na, 1))
    tf_c = 0
    # sliding-DFT bins: the band's bins and two more on each side
    jlo = int(math.ceil(P[P_BAND_LO] * nfft / P[P_FFT_FS])) - 2
    jhi = int(math.floor(P[P_BAND_HI] * nfft / P[P_FFT_FS])) + 2
    nbins = max(jhi - jlo + 1, 5)
    ist[4] = jlo
    sdft = np.zeros((2, nbins))
    tw = np.empty((2, nbins))
    for q in range(nbins):
        tw[0, q] = math.cos(2.0 * math.pi * (jlo + q) / nfft)
        tw[1, q] = math.sin(2.0 * math.pi * (jlo + q) / nfft)
    status[0] = -1
    status[1] = -1
    f_hat = 0.0
    sens_c = 0
    loop_c = 1
    div_c = 32
    out_stride = icfg[I_OUT_STRIDE]
    if out_stride < 1:
        out_stride = 1
    out_c = 1
    out_k = 0
    # generating mode: gen_chunk makes the inputs GEN_BLOCK steps at a time, always at least one step ahead
    # (the rate and the direction need the next step), into out's rows and the ring; read back here
    if gen != 2:  # (with gen == 2 the maker's, on its own thread)
        gi[GI_FIRST_MOVE] = -1
    gst = np.empty(N_GST)
    gen_init(gst)
    ring = np.zeros((3, 2 * GEN_BLOCK))
    gen_to = 0
    om = gi[GI_OMASK]
    ring_rows = gen >= 1 and om != -1  # the made inputs in a ring: their trace samples copied out
    ready = 0           # gen == 2: the steps whose inputs the maker has published
    imask = err_mm.shape[0] // AHEAD_VALUES - 1

    for k in range(n):
        if gen == 1:
            if k + 1 >= gen_to and gen_to < n:
                k_end = gen_to + GEN_BLOCK
                if k_end > n:
                    k_end = n
                gen_chunk(gen_to, k_end, n, dt, G, gi, tr_t, tr_v, tr_q, sines, gst, out, ring)
                gen_to = k_end
            err_k = out[O_ERR, k & om]
            r = k & RING_MASK
            errdot_k = ring[2, r]
            vib_k = ring[0, r]
            pay_k = ring[1, r]
            noise_k = noise_n[k]
        elif gen == 2:
            if (k & (AHEAD_READ_EVERY - 1)) == 0:
                store_release(status, SY_READ, k)
            if k >= ready:  # wait for the maker (it is usually well ahead)
                ready = load_acquire(status, SY_MADE)
                if ready <= k:  # every step before k read: the maker may fill the whole ring
                    store_release(status, SY_READ, k)
                spins = 0
                while ready <= k:
                    if load_acquire(status, SY_FAIL) != 0:
                        store_release(status, SY_STOP, 1)
                        return k
                    spins += 1
                    if spins >= AHEAD_SPINS and status[SY_SLEEP] != 0:
                        call_sleep(status[SY_SLEEP], AHEAD_NAP_US)
                    ready = load_acquire(status, SY_MADE)
            b = AHEAD_VALUES * (k & imask)
            err_k = err_mm[b]
            errdot_k = err_mm[b + 1]
            vib_k = err_mm[b + 2]
            pay_k = err_mm[b + 3]
            noise_k = err_mm[b + 4]
        else:
            err_k = err_mm[k]
            errdot_k = errdot_mm_s[k]
            vib_k = vib_n[k]
            pay_k = payload_n[k]
            noise_k = noise_n[k]
        # 1. contact force at the start of the period
        pen = x - err_k
        f_true = 0.0
        if pen > 0.0:
            f_true = k_env * pen + c_env * (v - errdot_k)
            if f_true < 0.0:
                f_true = 0.0
        # 2. sensing: force sensor at its own rate (sample and hold); joint torque for the adrc joint
        sens_c -= 1
        if sens_c <= 0:
            sens_c = sens_n
            hold = f_true + vib_k + noise_k + P[P_BIAS] + pay_k
        if act == 2:
            meas = P[P_A1] * acc / 1000.0 + f_true + vib_k + noise_k
        else:
            meas = hold
        # 3. estimation; the filter chain acts on the estimator's input or on its output (one site)
        if icfg[I_FILT_INPUT] == 1:
            xin = meas
        elif est == 1:  # Luenberger observer, seed 000 eq. 9 (output now, propagation after the drive)
            xin = -(P[P_E0] * (x - xh) / 1000.0 + P[P_E1] * eint_obs + P[P_E2] * (v - vh) / 1000.0)
        else:  # VCM, seed 003 eq. 5
            a_lp += P[P_E0] * (acc - a_lp)
            xin = vcm_force(P[P_A1], cur, P[P_A0], P[P_A8], a_lp)
        y = xin
        # the filter chain (see _CHAIN_DOC), in order
        for jf in range(icfg[I_NF]):
            fcode = icfg[I_F0 + jf]
            if fcode == 1:  # notch, seed 001 eq. 19-21
                nf_ = icfg[I_FFT_N]
                ist[3] -= 1
                if ist[3] <= 0:  # one sample at the FFT rate
                    ist[3] = icfg[I_FFT_DEC]
                    w = ist[0]
                    old = fft_buf[w]
                    fft_buf[w] = y
                    w += 1
                    if w == nf_:
                        w = 0
                    ist[0] = w
                    nb = tw.shape[1]
                    for q in range(nb):
                        re = sdft[0, q] + y - old
                        im = sdft[1, q]
                        sdft[0, q] = re * tw[0, q] - im * tw[1, q]
                        sdft[1, q] = re * tw[1, q] + im * tw[0, q]
                    if ist[1] < nf_:
                        ist[1] += 1
                    ist[2] += 1
                    if ist[1] >= nf_ and ist[2] >= icfg[I_FFT_HOP]:
                        ist[2] = 0
                        fsr = P[P_FFT_FS]
                        j0 = ist[4] + 2          # first bin of the band
                        best = -1.0
                        jb = j0
                        m_best_l = 0.0
                        m_best_r = 0.0
                        m_l = 0.0
                        for q in range(1, nb - 1):
                            hr = 0.5 * sdft[0, q] - 0.25 * (sdft[0, q - 1] + sdft[0, q + 1])
                            hi = 0.5 * sdft[1, q] - 0.25 * (sdft[1, q - 1] + sdft[1, q + 1])
                            mg = math.sqrt(hr * hr + hi * hi)
                            if q >= 2 and q <= nb - 3 and mg > best:
                                best = mg
                                jb = ist[4] + q
                                m_best_l = m_l
                                # right neighbour
                                hr2 = 0.5 * sdft[0, q + 1] - 0.25 * (sdft[0, q] + sdft[0, q + 2])
                                hi2 = 0.5 * sdft[1, q + 1] - 0.25 * (sdft[1, q] + sdft[1, q + 2])
                                m_best_r = math.sqrt(hr2 * hr2 + hi2 * hi2)
                            m_l = mg
                        den = m_best_l - 2.0 * best + m_best_r
                        delta = 0.0
                        if den < 0.0:
                            delta = 0.5 * (m_best_l - m_best_r) / den
                        if best > 0.0 and j0 >= 0:
                            fc = (jb + delta) * fsr / nf_
                            fs[_NOTCH + 9] = fc
                            b0, b1, b2, a1, a2 = notch_coeffs(fc, P[P_NOTCH_K1], P[P_NOTCH_K2], 1.0 / dt)
                            fs[_NOTCH + 4] = b0
                            fs[_NOTCH + 5] = b1
                            fs[_NOTCH + 6] = b2
                            fs[_NOTCH + 7] = a1
                            fs[_NOTCH + 8] = a2
                if fs[_NOTCH + 10] == 0.0:  # first sample: start at rest on the input
                    fs[_NOTCH + 10] = 1.0
                    fs[_NOTCH + 0] = y
                    fs[_NOTCH + 1] = y
                    fs[_NOTCH + 2] = y
                    fs[_NOTCH + 3] = y
                yo = (fs[_NOTCH + 4] * y + fs[_NOTCH + 5] * fs[_NOTCH + 0] + fs[_NOTCH + 6] * fs[_NOTCH + 1]
                       - fs[_NOTCH + 7] * fs[_NOTCH + 2] - fs[_NOTCH + 8] * fs[_NOTCH + 3])
                fs[_NOTCH + 1] = fs[_NOTCH + 0]
                fs[_NOTCH + 0] = y
                fs[_NOTCH + 3] = fs[_NOTCH + 2]
                fs[_NOTCH + 2] = yo
                y = yo
            elif fcode == 2:  # tracking differentiator, seed 001 eq. 22-23
                if fs[_TD + 2] == 0.0:
                    fs[_TD + 2] = 1.0
                    fs[_TD + 0] = y
                    fs[_TD + 1] = 0.0
                x1, x2 = td_step(fs[_TD + 0], fs[_TD + 1], y, P[P_TD_R0], P[P_TD_H0], dt)
                fs[_TD + 0] = x1
                fs[_TD + 1] = x2
                y = x1
            elif fcode == 3:  # running median, seed 004
                nm = icfg[I_MED_N]
                w = ist[5]
                old = med_buf[w]
                full = ist[6] == nm
                med_buf[w] = y
                w += 1
                if w == nm:
                    w = 0
                ist[5] = w
                if ist[6] < nm:
                    ist[6] += 1
                cnt = ist[6]
                if full and old != old:
                    med_nan -= 1
                if y != y:
                    med_nan += 1
                if med_nan > 0 or (full and old != old) or y != y:
                    # a NaN in the window: insertion sort of the whole window into the second half
                    for q in range(cnt):
                        mv = med_buf[q]
                        r = q
                        while r > 0 and med_buf[nm + r - 1] > mv:
                            med_buf[nm + r] = med_buf[nm + r - 1]
                            r -= 1
                        med_buf[nm + r] = mv
                else:
                    # the second half holds the window sorted: take out the value leaving it, put in y
                    # (the same sorted window as sorting it afresh, in O(window) a step)
                    # (branch-free binary searches; only the values between the leaving one and y's place
                    # move).  y's place among the sorted values before this step (cnt of them with the
                    # leaving one, else cnt - 1): after every value <= y
                    ns_ = cnt if full else cnt - 1
                    ub = 0
                    if ns_ > 0:
                        while ns_ > 1:
                            h_ = ns_ >> 1
                            ub = ub + h_ if med_buf[nm + ub + h_] <= y else ub
                            ns_ -= h_
                        if med_buf[nm + ub] <= y:
                            ub += 1
                    if full:
                        # the first value equal to the leaving one (the first not below it)
                        ns_ = cnt
                        pos = 0
                        while ns_ > 1:
                            h_ = ns_ >> 1
                            pos = pos + h_ if med_buf[nm + pos + h_] < old else pos
                            ns_ -= h_
                        if med_buf[nm + pos] < old:
                            pos += 1
                        if pos < ub:    # old <= y: the values after it move down, y goes before ub
                            r = ub - 1
                            for q in range(pos, r):
                                med_buf[nm + q] = med_buf[nm + q + 1]
                        else:           # y < old: the values from y's place up to it move up
                            r = ub
                            for q in range(pos, r, -1):
                                med_buf[nm + q] = med_buf[nm + q - 1]
                    else:
                        r = ub
                        for q in range(cnt - 1, r, -1):
                            med_buf[nm + q] = med_buf[nm + q - 1]
                    med_buf[nm + r] = y
                if cnt % 2 == 1:
                    y = med_buf[nm + cnt // 2]
                else:
                    y = 0.5 * (med_buf[nm + cnt // 2 - 1] + med_buf[nm + cnt // 2])
            elif fcode == 4:  # first-order low-pass
                if fs[_LP + 1] == 0.0:
                    fs[_LP + 1] = 1.0
                    fs[_LP + 0] = y
                fs[_LP + 0] += P[P_LP_ALPHA] * (y - fs[_LP + 0])
                y = fs[_LP + 0]
        if icfg[I_FILT_INPUT] == 1:
            sig = y
            if est == 0:  # sensor
                f_hat = sig
            else:  # MESO, seed 001 eq. 16-18 (1-DOF momentum form)
                if act == 2:  # link momentum, driven by the (filtered) joint torque
                    z1, z2 = meso_step(z1, z2, P[P_A1] * v / 1000.0, sig, P[P_E0], P[P_E1], dt)
                f_hat = -z2
        else:
            sig = meas
            f_hat = y
        fc_cmd = f_cmd[k]
        e = fc_cmd - f_hat

        # 4. force controller (outer loop, every loop_n periods; output held in between)
        if ctrl == 0:
            zc = fc_cmd / k_hat
        elif loop_c <= 1:
            if ctrl == 1:  # PIDFF, seed 000 eq. 6; e' from the motor speed (s T_f -> k_e w)
                e_int += e * t_loop
                u_force = pidff_force(e, e_int, -k_hat * v, fc_cmd, m_hat / (1000.0 * k_hat),
                                      P[P_G0], P[P_G1], P[P_G2])
            elif ctrl == 2:  # hybrid PI, seed 001 eq. 29
                e_int += e * t_loop
                u_force = hybrid_pi_force(e, e_int, fc_cmd, P[P_G0], P[P_G1])
            elif ctrl == 3:  # admittance with online stiffness, seed 002 eq. 21-25
                # eq. 21-22: environment stiffness from the force and the penetration beyond the planned
                # surface (X_e), low-passed with a 0.5 s time constant; it scales the damping so the
                # force-loop time constant B/K_e stays as designed for k_hat
                if x > 0.02 and f_hat > 0.2 * fc_cmd:
                    k_inst = f_hat / x
                    if k_inst < 0.2 * k_hat:
                        k_inst = 0.2 * k_hat
                    elif k_inst > 5.0 * k_hat:
                        k_inst = 5.0 * k_hat
                    k_est += min(1.0, t_loop / 0.5) * (k_inst - k_est)
                b_eff = P[P_G1] * (k_est / k_hat) ** P[P_G3]
                dx, dvx = admittance_step(dx, dvx, e, P[P_G0], b_eff, P[P_G2], t_loop)
                zc = dx
            elif ctrl == 4:  # impedance, seed 004 eq. 12 / 26
                dx, dvx = impedance_step(dx, dvx, e, P[P_G0], P[P_G1], t_loop)
                zc = dx
            else:  # high-frequency-impedance robust, seed 004 eq. 23-28 (f_d' = 0 between steps)
                uf = hfi_input(e, 0.0, P[P_G2], P[P_G3], P[P_G4])
                dx, dvx = impedance_step(dx, dvx, uf, P[P_G0], P[P_G1], t_loop)
                zc = dx

        if ctrl != 0:
            loop_c -= 1
            if loop_c <= 0:
                loop_c = loop_n

        # 5. actuator command (every period)
        if act == 0:
            delay[d_idx] = zc
            d_idx += 1
            if d_idx > nd:
                d_idx = 0
            zd = delay[d_idx] if not ideal else zc
        elif act == 1:  # torque motor: current command through the D/A, rated-current limit
            i_cmd = u_force / P[P_A1]
            if not ideal:
                if i_cmd > P[P_A2]:
                    i_cmd = P[P_A2]
                elif i_cmd < -P[P_A2]:
                    i_cmd = -P[P_A2]
                i_cmd = round(i_cmd / P[P_A3]) * P[P_A3]
            cur = i_cmd
            drive = i_cmd * P[P_A1]
        elif act == 2:  # PD-ADRC joint torque loop, seed 001 eq. 33-35
            tau_meas = sig
            taud = u_force
            tau_rate = (tau_meas - tau_f_prev) / dt
            qd = P[P_A8] * (taud - tau_meas) + P[P_A9] * ((taud - taud_prev) / dt - tau_rate)
            tau_f_prev = tau_meas
            taud_prev = taud
            b0a = 1000.0 / (P[P_A0] + P[P_A1])
            tau_m = P[P_A7] * (qd - z1a) - z2a / b0a
            if tau_m > P[P_A4]:
                tau_m = P[P_A4]
            elif tau_m < -P[P_A4]:
                tau_m = -P[P_A4]
            e0 = z1a - v
            z1a += dt * (z2a - P[P_A5] * e0 + b0a * tau_m)
            z2a += dt * (-P[P_A6] * e0)
            drive = tau_m
        elif act == 4:  # identified z^-nk B / A (finplan.ident): command = force / DC gain, limited
            tf_c -= 1
            if tf_c <= 0:
                tf_c = tf_hold
                ui = u_force * P[P_A3]
                if P[P_A1] > 0.0:
                    if ui > P[P_A1]:
                        ui = P[P_A1]
                    elif ui < -P[P_A1]:
                        ui = -P[P_A1]
                for q in range(tf_nb - 1, 0, -1):
                    tf_u[q] = tf_u[q - 1]
                tf_u[0] = ui
                yv = 0.0
                for q in range(tf_nb):
                    yv += P[N_P + q] * tf_u[q]
                for q in range(tf_na):
                    yv -= P[N_P + tf_nb + q] * tf_y[q]
                for q in range(tf_na - 1, 0, -1):
                    tf_y[q] = tf_y[q - 1]
                if tf_na > 0:
                    tf_y[0] = yv
                drive = yv
        else:  # voice coil: current command with gravity feedforward
            i_cmd = (u_force + P[P_A0] * P[P_A8]) / P[P_A1]
            if i_cmd > P[P_A6]:
                i_cmd = P[P_A6]
            elif i_cmd < -P[P_A6]:
                i_cmd = -P[P_A6]
            if ideal:
                cur = i_cmd

        # observers driven by the actuator force propagate with the drive applied over this period
        if est == 1:
            xh, vh, eint_obs, fo = luenberger_step(xh, vh, eint_obs, x, v, drive, m_hat,
                                                   P[P_E0], P[P_E1], P[P_E2], dt)
        elif est == 2 and act != 2:
            z1, z2 = meso_step(z1, z2, m_hat * v / 1000.0, drive, P[P_E0], P[P_E1], dt)

        # 6. plant, ``sub`` semi-implicit Euler substeps
        for s in range(sub):
            tau_s = (s + 0.5) * h
            pen = x - (err_k + errdot_k * tau_s)
            fcont = 0.0
            if pen > 0.0:
                fcont = k_env * pen + c_env * (v - errdot_k)
                if fcont < 0.0:
                    fcont = 0.0
            if act == 0:
                if ideal:
                    acc = 0.0
                    v = (zd - x) / dt
                    x = zd
                    break
                wn = P[P_A0]
                acc = wn * wn * (zd - ys) - 2.0 * P[P_A1] * wn * yd
                yd += h * acc
                ys += h * yd
                v = yd
                x = ys
            elif act == 1:
                acc = 1000.0 * (drive - fcont - P[P_A4] * v) / m_hat
                v += h * acc
                x += h * v
            elif act == 2:
                fr = P[P_A2] * v / (abs(v) + 0.5) + P[P_A3] * v
                acc = 1000.0 * (drive - fcont - fr) / (P[P_A0] + P[P_A1])
                v += h * acc
                x += h * v
            elif act == 4:  # the identified force on the moving mass, viscous friction
                acc = 1000.0 * (drive - fcont - P[P_A2] * v) / P[P_A0]
                v += h * acc
                x += h * v
            else:
                if not ideal:
                    # seed 003 eq. 2: E = R I + L I' + K_B v, E from a current loop, limited to +-v_max
                    emf = P[P_A4] * v / 1000.0
                    volt = P[P_A2] * i_cmd + emf + P[P_A3] * P[P_A9] * (i_cmd - cur)
                    if volt > P[P_A5]:
                        volt = P[P_A5]
                    elif volt < -P[P_A5]:
                        volt = -P[P_A5]
                    cur += h * (volt - P[P_A2] * cur - emf) / P[P_A3]
                drive = P[P_A1] * cur
                fr = P[P_A7] * v / (abs(v) + 0.5)
                acc = 1000.0 * (drive - P[P_A0] * P[P_A8] - fr - fcont) / P[P_A0]
                v += h * acc
                x += h * v

        out[O_FORCE, k] = f_true
        out[O_EST, k] = f_hat
        out_c -= 1
        if out_c <= 0:  # every out_stride-th step (every step by default), compacted: column k // out_stride
            out_c = out_stride
            out[O_MEAS, out_k] = meas
            out[O_ZCMD, out_k] = zc
            out[O_Z, out_k] = x
            out[O_DRIVE, out_k] = drive
            out[O_FC, out_k] = fs[_NOTCH + 9]
            if ring_rows:
                out[O_TERR, out_k] = err_k
            out_k += 1
        # 7. divergence, checked every 32 periods (NaN and inf persist); the caller finds the first bad step
        div_c -= 1
        if div_c <= 0:
            div_c = 32
            if not (abs(f_true) <= div_f and abs(x) <= div_mm and abs(f_hat) <= div_f * 10.0
                    and abs(drive) < 1e12):
                status[0] = k
                status[1] = 0
                if gen == 2:
                    store_release(status, SY_STOP, 1)
                return k + 1
    if gen == 2:
        store_release(status, SY_STOP, 1)
    return n


# --- compile (numba) or fall back to plain Python ---------------------------------------


def _td(x1, x2, v, r, h0, h):
    # seed 001 eq. 22 (same as finplan.control.filters.td_step, with the compiled fhan)
    fh = fhan(x1 - v, x2, r, h0)
    return x1 + h * x2, x2 + h * fh


def _admittance(dx_mm, dv_mm_s, e_n, m_kg, b_n_s_m, k_n_m, dt_s):
    # finplan.control.controllers.admittance_step (seed 002 eq. 25), with the compiled impedance_step
    u = e_n - k_n_m * dx_mm / 1000.0
    return impedance_step(dx_mm, dv_mm_s, u, m_kg, b_n_s_m, dt_s)


_PURE = {
    "notch_coeffs": _f.notch_coeffs, "fhan": _f.fhan, "td_step": _td,
    "luenberger_step": _e.luenberger_step, "meso_step": _e.meso_step, "vcm_force": _e.vcm_force,
    "pidff_force": _c.pidff_force, "hybrid_pi_force": _c.hybrid_pi_force,
    "impedance_step": _c.impedance_step, "hfi_input": _c.hfi_input,
}


#: the input makers, inlined into gen_chunk and compiled with its flags (the numpy reference's operations,
#: except the anchored and rotated sines)
_GEN = {"gen_seek": gen_seek, "gen_interp": gen_interp, "gen_slope": gen_slope, "gen_init": gen_init,
        "sincos_small": sincos_small, "anchored_sin": anchored_sin, "gen_track": gen_track,
        "gen_track_run": gen_track_run, "gen_rate": gen_rate, "gen_dir": gen_dir, "gen_vib": gen_vib,
        "gen_payload": gen_payload}


def _pure_python_loops():
    """The same loops as plain Python functions (the benchmark's reference): (step_loop, gen_loop)."""
    import types

    from .atomics import call_sleep_py, load_acquire_py, store_release_py

    g = dict(globals())
    g.update(_PURE)
    g.update(load_acquire=load_acquire_py, store_release=store_release_py, call_sleep=call_sleep_py)
    for name, fn in _GEN.items():
        g[name] = types.FunctionType(fn.__code__, g)
    g["_td"] = types.FunctionType(_td.__code__, g)
    g["td_step"] = g["_td"]
    g["admittance_step"] = _c.admittance_step
    g["gen_chunk"] = types.FunctionType(_gen_chunk.__code__, g)
    g["gen_loop"] = types.FunctionType(_gen_loop.__code__, g)
    return types.FunctionType(_loop.__code__, g), g["gen_loop"]


globals().update(_PURE)
admittance_step = _c.admittance_step
_gen_chunk = gen_chunk
gen_loop = _gen_loop
HAVE_NUMBA = False
try:  # pragma: no branch
    import numba as _nb

    from ..jitload import lean_cache_loads

    lean_cache_loads()
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    _nb = None

if HAVE_NUMBA:
    # error_model="numpy": no zero-division / domain branches in the inner loop (inf and NaN are caught by
    # the divergence check); fastmath without nnan/ninf keeps those checks valid
    _FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "arcp", "reassoc"})
    _jit = _nb.njit(**_FLAGS)
    for _name, _fn in list(_PURE.items()):
        if _name != "td_step":
            globals()[_name] = _jit(_fn)
    admittance_step = _jit(_admittance)
    td_step = _jit(_td)
    _jit_exact = _nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
    for _name, _fn in _GEN.items():
        globals()[_name] = _jit_exact(_fn)
    # its own function (not inlined): its short loops compiled apart from the force loop's.  With the force
    # loop's fastmath flags, stated: numba compiles a function first called from gen_loop with gen_loop's
    # flags (and caches that), so without them here the bits of every run depended on which of the two was
    # compiled first after the cache was emptied (called from gen_loop first, as finplan always did: these
    # flags; tests/test_perf_sim4.py checks both orders give the recorded bits)
    gen_chunk = _nb.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FLAGS["fastmath"])(_gen_chunk)
    gen_loop = _jit(_gen_loop)
    step_loop = _jit(_loop)
    pw_mean = _nb.njit(cache=True, nogil=True, error_model="numpy")(pw_mean)
    gen_ahead = _nb.njit(cache=True, nogil=True, error_model="numpy")(gen_ahead)
    gen_speed_max = _nb.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FLAGS["fastmath"])(gen_speed_max)
else:  # pragma: no cover
    step_loop = _loop
step_loop_py, gen_loop_py = _pure_python_loops()
