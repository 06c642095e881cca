/* finplan._fastgeom: the per-point stages of a plan, by compiled loops.
 *
 * An optional speed-up (setup.py builds it where a C compiler is found).  Each function does the
 * arithmetic of a numpy reference in the same order, operation for operation, so its results are the
 * same bits; the reference stays the fallback where this module was not built (or where a function
 * hands a case back), and the tests compare the two bit for bit (tests/test_perf_path4.py).  The
 * transcendental functions stay numpy's (its arctan2 and arccos are not the C library's); the one
 * libm call is pow(x, 2.0), which timing._sq makes through numpy.float_power, called through a pointer
 * so that the compiler cannot fold it into x * x; square roots and divisions are IEEE's.  Build without
 * FMA contraction (-ffp-contract=off) and without fast-math.  Every loop runs with the GIL released, so
 * callers may run parts of one array on two threads.
 *
 *   frames_transport    spin: minimal's travel frames of the samples and of the corners' arrivals in one
 *                       sequence, and the parallel transport's (sin, cos) terms between neighbours;
 *                       reference: orientation._travel_columns, _frame_columns, spin._incoming_directions,
 *                       spin._transport_angles_cols as spin.spin_frames calls them.
 *   frames_quats        those frames (kept by frames_transport), turned by their spin angles, as
 *                       hemisphere-continuous quaternions split into the samples' and the corners' arrivals;
 *                       reference: the rest of spin.spin_frames (orientation._shepperd, continuous=True).
 *   frames_quats_of     the same, the frames made again instead of kept (less memory, more arithmetic).
 *   corner_tail         the arrivals put in the hemisphere of the sample before, and their turns' cosines;
 *                       reference: spin._corner_tail.
 *   sweep_trapezoid, trapezoid_phases, assemble_trapezoid
 *                       the trapezoid's blended corners; reference: timing._sweep, _trapezoid_phases_many,
 *                       _assemble_cols as timing._blend calls them.
 *   segment_times_quad, speed_accel, law_positions
 *                       the samples on the time law; reference: PathTiming.segment_times, .speed_accel and
 *                       build._sample's arc lengths.
 *   chart_turns, polyline_measure
 *                       a toolpath's chart corners and its arc length and corner cosines on the surface;
 *                       reference: model._turns_over and the rest of model.polyline_toolpath.
 *   plane_rays, mesh_hits, embree_rays
 *                       a plane chart's rays, their hits on a mesh, and the float32 rays embree is given;
 *                       reference: region.PlaneChart.to_3d with MeshSurface.project, MeshSurface._hits,
 *                       mesh._EmbreeScene.run.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

/* buffer checks: a contiguous buffer of at least `need` items of `size` bytes */
static int check_buf(const char *fn, const char *name, Py_buffer *b, Py_ssize_t need, Py_ssize_t size) {
    if (b->len < need * size) {
        PyErr_Format(PyExc_ValueError, "%s: %s holds %zd bytes, needs %zd", fn, name, b->len, need * size);
        return -1;
    }
    return 0;
}

/* numpy's minimum and maximum of two floats: a NaN wins */
static inline double np_min(double a, double b) { return (a <= b || isnan(a)) ? a : (isnan(b) ? b : b); }
static inline double np_max(double a, double b) { return (a >= b || isnan(a)) ? a : (isnan(b) ? b : b); }

/* --- tool frames ---------------------------------------------------------------------------------- */

/* status codes (>= 0: an augmented index where the numpy reference must take over) */
#define OK (-1)

typedef struct {
    const double *nrm;  /* (n, 3) normals */
    const double *d0, *d1, *d2; /* (n,) travel direction columns */
    const double *pts;  /* (n, 3) points */
    const int64_t *corners; /* (k,) inner corners, strictly increasing, 1 <= c <= n - 2 */
    Py_ssize_t n, k;
    int rotate;         /* lead/tilt: rot[k][j] (row-major) applied as _frame_columns does */
    double rot[9];
    double angle_tol, length_tol, reverse_lim;
    int own_dirs;       /* no direction columns given: the travel directions computed here */
} FrameIn;

/* orientation._travel_columns at sample i (1 < n): the central chord sum p[i+1] - p[i-1] as two chords,
 * the outgoing chord at an inner break (is_break) and the one-sided chords at the ends, over its length;
 * 1 where that length is within length_tol (the reference then carries a direction: numpy's case) */
static inline int travel_dir(const FrameIn *in, Py_ssize_t i, int is_break, double *d) {
    const double *p = in->pts;
    const Py_ssize_t n = in->n;
    for (int k = 0; k < 3; k++) {
        if (i == 0)
            d[k] = p[3 + k] - p[k];
        else if (i == n - 1)
            d[k] = p[3 * (n - 1) + k] - p[3 * (n - 2) + k];
        else if (is_break)
            d[k] = p[3 * (i + 1) + k] - p[3 * i + k];
        else
            d[k] = (p[3 * (i + 1) + k] - p[3 * i + k]) + (p[3 * i + k] - p[3 * (i - 1) + k]);
    }
    const double ln = sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]);
    if (!(ln > in->length_tol))
        return 1;
    d[0] = d[0] / ln;
    d[1] = d[1] / ln;
    d[2] = d[2] / ln;
    return 0;
}

/* the travel direction of sample i: the given columns', or travel_dir's */
static inline int dir_of(const FrameIn *in, Py_ssize_t i, int is_break, double *d) {
    if (in->own_dirs)
        return travel_dir(in, i, is_break, d);
    d[0] = in->d0[i];
    d[1] = in->d1[i];
    d[2] = in->d2[i];
    return 0;
}

/* _frame_columns for one normal and direction: f = (x0 x1 x2 y0 y1 y2 z0 z1 z2); 0, or 1 where x is
 * undefined (lx < angle_tol: the reference's alternative tangent is numpy's) */
static inline int frame_of(const FrameIn *in, const double *nv, double dx, double dy, double dz, double *f) {
    const double n0 = nv[0], n1 = nv[1], n2 = nv[2];
    const double ln = sqrt((n0 * n0 + n1 * n1) + n2 * n2);
    const double z0 = -n0 / ln, z1 = -n1 / ln, z2 = -n2 / ln;
    const double dot = (dx * z0 + dz * z2) + dy * z1;
    double x0 = dx - dot * z0, x1 = dy - dot * z1, x2 = dz - dot * z2;
    const double lx = sqrt((x0 * x0 + x1 * x1) + x2 * x2);
    if (lx < in->angle_tol)
        return 1;
    x0 = x0 / lx;
    x1 = x1 / lx;
    x2 = x2 / lx;
    const double y0 = z1 * x2 - z2 * x1, y1 = z2 * x0 - z0 * x2, y2 = z0 * x1 - z1 * x0;
    if (!in->rotate) {
        f[0] = x0; f[1] = x1; f[2] = x2;
        f[3] = y0; f[4] = y1; f[5] = y2;
        f[6] = z0; f[7] = z1; f[8] = z2;
        return 0;
    }
    const double ax[3][3] = {{x0, x1, x2}, {y0, y1, y2}, {z0, z1, z2}};
    for (int j = 0; j < 3; j++) {
        for (int i = 0; i < 3; i++) {
            double acc = 0.0;
            int have = 0;
            for (int kk = 0; kk < 3; kk++) {
                const double w = in->rot[3 * kk + j];
                if (w == 0.0)
                    continue;
                const double term = (w == 1.0) ? ax[kk][i] : ax[kk][i] * w;
                acc = have ? acc + term : term;
                have = 1;
            }
            /* a column with no non-zero weight cannot happen for a rotation */
            f[3 * j + i] = acc;
        }
    }
    return 0;
}

/* the arriving direction at inner corner c (spin._incoming_directions): 1 where numpy must decide */
static inline int incoming(const FrameIn *in, Py_ssize_t c, int prev_is_break, double *dx, double *dy, double *dz) {
    const double *p = in->pts + 3 * c, *q = in->pts + 3 * (c - 1);
    const double cx = p[0] - q[0], cy = p[1] - q[1], cz = p[2] - q[2];
    const double ln = sqrt((cx * cx + cy * cy) + cz * cz);
    if (ln > in->length_tol) {
        *dx = cx / ln;
        *dy = cy / ln;
        *dz = cz / ln;
        return 0;
    }
    double d[3];
    if (dir_of(in, c - 1, prev_is_break, d))
        return 1;
    *dx = d[0];
    *dy = d[1];
    *dz = d[2];
    return 0;
}

/* _dot_cols: from 0.0, components 0, 1, 2 */
static inline double dot3(const double *a, const double *b) {
    return ((0.0 + a[0] * b[0]) + a[1] * b[1]) + a[2] * b[2];
}

static inline void cross3(const double *a, const double *b, double *o) {
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

/* the transport of frame `pf` onto frame `f` (spin._transport_angles_cols): *num, *den of the angle's
 * arctan2; 1 where the axis reverses (c <= lim) */
static inline int transport(const FrameIn *in, const double *pf, const double *f, double *num, double *den) {
    const double *a0 = pf + 6, *a1 = f + 6;
    const double c = dot3(a0, a1);
    if (c <= in->reverse_lim)
        return 1;
    double v[3], vxu[3], t[3];
    cross3(a0, a1, v);
    const double *u = pf;
    cross3(v, u, vxu);
    const double fv = dot3(v, u) / (1.0 + c);
    for (int k = 0; k < 3; k++)
        t[k] = (c * u[k] + vxu[k]) + fv * v[k];
    *num = dot3(t, f + 3);
    *den = dot3(t, f);
    return 0;
}

static int parse_frame_in(const char *fn, FrameIn *in, Py_buffer *nrm, Py_buffer *d0, Py_buffer *d1, Py_buffer *d2,
                          Py_buffer *pts, Py_buffer *corners, Py_buffer *rot) {
    in->n = nrm->len / (3 * (Py_ssize_t)sizeof(double));
    in->k = corners->len / (Py_ssize_t)sizeof(int64_t);
    in->own_dirs = d0->len == 0;
    if ((!in->own_dirs && (check_buf(fn, "d0", d0, in->n, 8) || check_buf(fn, "d1", d1, in->n, 8)
                           || check_buf(fn, "d2", d2, in->n, 8)))
        || check_buf(fn, "points", pts, 3 * in->n, 8))
        return -1;
    if (in->own_dirs && in->n < 2) {
        PyErr_Format(PyExc_ValueError, "%s: needs two points to compute directions", fn);
        return -1;
    }
    if (rot->len != 0 && rot->len != 9 * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "%s: rot must be empty or 9 float64", fn);
        return -1;
    }
    in->nrm = (const double *)nrm->buf;
    in->d0 = (const double *)d0->buf;
    in->d1 = (const double *)d1->buf;
    in->d2 = (const double *)d2->buf;
    in->pts = (const double *)pts->buf;
    in->corners = (const int64_t *)corners->buf;
    in->rotate = rot->len != 0;
    if (in->rotate)
        memcpy(in->rot, rot->buf, sizeof in->rot);
    for (Py_ssize_t j = 0; j < in->k; j++) {
        const int64_t c = in->corners[j];
        if (c < 1 || c > in->n - 2 || (j && c <= in->corners[j - 1])) {
            PyErr_Format(PyExc_ValueError, "%s: corners must increase strictly within 1..n-2", fn);
            return -1;
        }
    }
    return 0;
}

/* frames_transport(nrm, d0, d1, d2, pts, corners, rot, angle_tol, length_tol, reverse_lim, i0, i1, j0,
 *                  frames, num, den) -> status
 * Samples i0 <= i < i1 (j0: the corners before i0): each corner's arriving frame, then the sample's own,
 * at augmented index a = i + (corners at or before i) (the arrival at i + j): frames[a] (9 float64), and
 * for a >= 1 the transport terms num[a - 1], den[a - 1] from frame a - 1.  Returns -1, or the first
 * augmented index where the numpy reference must decide (an undefined x, a reversing axis). */
static PyObject *frames_transport(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer nrm, d0, d1, d2, pts, corners, rot, frames, num, den;
    double angle_tol, length_tol, reverse_lim;
    Py_ssize_t i0, i1, j0;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*dddnnnw*w*w*", &nrm, &d0, &d1, &d2, &pts, &corners, &rot, &angle_tol,
                          &length_tol, &reverse_lim, &i0, &i1, &j0, &frames, &num, &den))
        return NULL;
    PyObject *result = NULL;
    FrameIn in;
    in.angle_tol = angle_tol;
    in.length_tol = length_tol;
    in.reverse_lim = reverse_lim;
    if (parse_frame_in("frames_transport", &in, &nrm, &d0, &d1, &d2, &pts, &corners, &rot) < 0)
        goto done;
    {
        const Py_ssize_t N = in.n + in.k;
        if (i0 < 0 || i1 < i0 || i1 > in.n || j0 < 0 || j0 > in.k || (j0 < in.k && in.corners[j0] < i0)
            || (j0 > 0 && in.corners[j0 - 1] >= i0)) {
            PyErr_SetString(PyExc_ValueError, "frames_transport: bad sample range or corner start");
            goto done;
        }
        /* the frames kept: all 9 entries, or (no lead or tilt) x and z only, y = z x x made again from them */
        const int width = frames.len == 6 * N * 8 && !in.rotate ? 6 : 9;
        if ((frames.len && check_buf("frames_transport", "frames", &frames, width * N, 8))
            || check_buf("frames_transport", "num", &num, N > 0 ? N - 1 : 0, 8)
            || check_buf("frames_transport", "den", &den, N > 0 ? N - 1 : 0, 8))
            goto done;
        double *fr = frames.len ? (double *)frames.buf : NULL, *nu = (double *)num.buf, *de = (double *)den.buf;
        Py_ssize_t status = OK;
        Py_BEGIN_ALLOW_THREADS
        double prev[9], ring[2][9]; /* the frames in turn in two slots (then kept in frames, if given) */
        const double *pf = NULL; /* the frame before the current one */
        Py_ssize_t j = j0;
        Py_ssize_t a = i0 + j0;
        double dv[3];
        if (i0 > 0 && i0 < i1) { /* augmented index a - 1 is sample i0 - 1's own frame */
            const int brk = j0 > 0 && in.corners[j0 - 1] == i0 - 1;
            if (dir_of(&in, i0 - 1, brk, dv) || frame_of(&in, in.nrm + 3 * (i0 - 1), dv[0], dv[1], dv[2], prev))
                status = a - 1;
            pf = prev;
        }
        int prev_brk = j0 > 0 && in.corners[j0 - 1] == i0 - 1; /* sample i - 1 is an inner break */
        for (Py_ssize_t i = i0; i < i1 && status == OK; i++) {
            const int brk = j < in.k && in.corners[j] == i;
            for (int pass = 0; pass < 2 && status == OK; pass++) {
                double *f = ring[a & 1];
                if (pass == 0) {
                    if (!brk)
                        continue;
                    double dx, dy, dz;
                    j++;
                    if (incoming(&in, i, prev_brk, &dx, &dy, &dz) || frame_of(&in, in.nrm + 3 * i, dx, dy, dz, f)) {
                        status = a;
                        break;
                    }
                } else if (dir_of(&in, i, brk, dv) || frame_of(&in, in.nrm + 3 * i, dv[0], dv[1], dv[2], f)) {
                    status = a;
                    break;
                }
                if (pf && transport(&in, pf, f, nu + a - 1, de + a - 1)) {
                    status = a;
                    break;
                }
                if (fr) {
                    double *st = fr + width * a;
                    if (width == 9)
                        memcpy(st, f, 9 * sizeof(double));
                    else {
                        st[0] = f[0]; st[1] = f[1]; st[2] = f[2];
                        st[3] = f[6]; st[4] = f[7]; st[5] = f[8];
                    }
                }
                pf = f;
                a++;
            }
            prev_brk = brk;
        }
        Py_END_ALLOW_THREADS
        (void)N;
        result = PyLong_FromSsize_t(status);
    }
done:
    PyBuffer_Release(&nrm);
    PyBuffer_Release(&d0);
    PyBuffer_Release(&d1);
    PyBuffer_Release(&d2);
    PyBuffer_Release(&pts);
    PyBuffer_Release(&corners);
    PyBuffer_Release(&rot);
    PyBuffer_Release(&frames);
    PyBuffer_Release(&num);
    PyBuffer_Release(&den);
    return result;
}

/* Shepperd (orientation._shepperd) of the frame f turned by (cs, sn) about its axis: the unnormalised
 * 4 q q_k into q and the scale sign / |.| (before the continuity flips) */
static inline double shepperd_turned(const double *f, double cs, double sn, double *q) {
    /* x = cs xr + sn yr, y = cs yr - sn xr (spin_frames); m_ij = (x, y, axis)_j component i */
    const double x0 = cs * f[0] + sn * f[3], x1 = cs * f[1] + sn * f[4], x2 = cs * f[2] + sn * f[5];
    const double y0 = cs * f[3] - sn * f[0], y1 = cs * f[4] - sn * f[1], y2 = cs * f[5] - sn * f[2];
    const double m00 = x0, m01 = y0, m02 = f[6];
    const double m10 = x1, m11 = y1, m12 = f[7];
    const double m20 = x2, m21 = y2, m22 = f[8];
    const double tr = (m00 + m11) + m22;
    const int c1 = (m00 > tr) & (m00 >= m11) & (m00 >= m22);
    const int c2 = (m11 > tr) & (m11 > m00) & (m11 >= m22);
    const int c3 = (m22 > tr) & (m22 > m00) & (m22 > m11);
    double w, x, y, z;
    if (c1) {
        w = m21 - m12; x = ((1.0 + m00) - m11) - m22; y = m01 + m10; z = m02 + m20;
    } else if (c2) {
        w = m02 - m20; x = m01 + m10; y = ((1.0 + m11) - m00) - m22; z = m12 + m21;
    } else if (c3) {
        w = m10 - m01; x = m02 + m20; y = m12 + m21; z = ((1.0 + m22) - m00) - m11;
    } else {
        w = 1.0 + ((m00 + m11) + m22); x = m21 - m12; y = m02 - m20; z = m10 - m01;
    }
    q[0] = w; q[1] = x; q[2] = y; q[3] = z;
    return (w < 0 ? -1.0 : 1.0) / sqrt(((w * w + x * x) + y * y) + z * z);
}

/* numpy's einsum("ij,ij->i") of two contiguous (k, 4) float64 rows: (p0 + p2) + (p1 + p3) */
static inline double dot4_einsum(const double *a, const double *b) {
    return (a[0] * b[0] + a[2] * b[2]) + (a[1] * b[1] + a[3] * b[3]);
}

/* corner_tail(q, q_in, corners, d) -> None
 * spin._corner_tail's arithmetic: each arrival q_in[j] times the sign (-1 where negative) of its dot with
 * q[c - 1], in place, then d[j] = clip(|q_in[j] . q[c]|, 0, 1) (the turn is 2 arccos(d), numpy's). */
static PyObject *corner_tail(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer qb, qib, cb, db;
    if (!PyArg_ParseTuple(args, "y*w*y*w*", &qb, &qib, &cb, &db))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = qb.len / 32, k = cb.len / 8;
    const int64_t *cr = (const int64_t *)cb.buf;
    if (check_buf("corner_tail", "q_in", &qib, 4 * k, 8) || check_buf("corner_tail", "d", &db, k, 8))
        goto done;
    for (Py_ssize_t j = 0; j < k; j++)
        if (cr[j] < 1 || cr[j] >= n) {
            PyErr_SetString(PyExc_ValueError, "corner_tail: corners must lie in 1..n-1");
            goto done;
        }
    {
        const double *q = (const double *)qb.buf;
        double *qi = (double *)qib.buf, *d = (double *)db.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t j = 0; j < k; j++) {
            double *r = qi + 4 * j;
            const double s = dot4_einsum(r, q + 4 * (cr[j] - 1));
            const double f = s < 0 ? -1.0 : 1.0; /* numpy.sign(s) < 0 exactly where s < 0 */
            for (int t = 0; t < 4; t++)
                r[t] = r[t] * f;
            d[j] = np_min(np_max(fabs(dot4_einsum(r, q + 4 * cr[j])), 0.0), 1.0);
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&qb);
    PyBuffer_Release(&qib);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&db);
    return result;
}

/* --- toolpaths ------------------------------------------------------------------------------------ */

/* chart_turns(c, thr, band, tiny, length_tol, step, slack, cos, code) -> (repeated, all_one)
 * model.polyline_toolpath's look at the chart polyline c (k, 2): segment lengths sqrt(x^2 + y^2) (repeated = 1
 * where one is within length_tol: numpy drops those vertices first, and nothing else is written), the
 * cosine between consecutive unit segments (u = d / max(|d|, tiny)), clipped to [-1, 1], into cos (k - 2),
 * code 1 where it is below thr (a corner), 2 where it lies within band of thr (numpy's arccos decides),
 * else 0; all_one: every segment's count of pieces max(1, ceil(|d| / step - slack)) is 1. */
static PyObject *chart_turns(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer cb, cosb, codeb;
    double thr, band, tiny, length_tol, step, slack;
    if (!PyArg_ParseTuple(args, "y*ddddddw*w*", &cb, &thr, &band, &tiny, &length_tol, &step, &slack, &cosb, &codeb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t k = cb.len / 16;
    if (k < 2 || check_buf("chart_turns", "cos", &cosb, k - 2, 8) || check_buf("chart_turns", "code", &codeb, k - 2, 1)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "chart_turns: needs two points");
        goto done;
    }
    {
        const double *c = (const double *)cb.buf;
        double *co = (double *)cosb.buf;
        uint8_t *cd = (uint8_t *)codeb.buf;
        int repeated = 0, all_one = 1;
        Py_BEGIN_ALLOW_THREADS
        double pux = 0.0, puy = 0.0;
        for (Py_ssize_t i = 0; i + 1 < k; i++) {
            const double sx = c[2 * i + 2] - c[2 * i], sy = c[2 * i + 3] - c[2 * i + 1];
            const double ln = sqrt(sx * sx + sy * sy);
            if (!(ln > length_tol)) {
                repeated = 1;
                break;
            }
            if (np_max(1.0, ceil(ln / step - slack)) != 1.0)
                all_one = 0;
            const double l = np_max(ln, tiny);
            const double ux = sx / l, uy = sy / l;
            if (i) {
                const double cs = np_min(np_max(pux * ux + puy * uy, -1.0), 1.0);
                co[i - 1] = cs;
                cd[i - 1] = fabs(cs - thr) < band ? 2 : (cs < thr ? 1 : 0);
            }
            pux = ux;
            puy = uy;
        }
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("ii", repeated, all_one);
    }
done:
    PyBuffer_Release(&cb);
    PyBuffer_Release(&cosb);
    PyBuffer_Release(&codeb);
    return result;
}

/* polyline_measure(pts, inner, tiny, s, cos, what=3) -> None (what: 1 the arc length, 2 the cosines, 3 both)
 * model.polyline_toolpath's arc length and corner cosines: s[i] the running sum of the chord lengths
 * sqrt((x^2 + y^2) + z^2) (numpy's cumsum, in order), and at each inner break b the cosine between chords
 * b - 1 and b, ((x x' + z z') + y y') / max(|c||c'|, tiny), clipped to [-1, 1] (its arccos stays numpy's). */
static PyObject *polyline_measure(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer pb, bb, sb, cb;
    double tiny;
    int what = 3;
    if (!PyArg_ParseTuple(args, "y*y*dw*w*|i", &pb, &bb, &tiny, &sb, &cb, &what))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = pb.len / 24, k = bb.len / 8;
    const int64_t *br = (const int64_t *)bb.buf;
    if (n < 1 || check_buf("polyline_measure", "s", &sb, n, 8) || check_buf("polyline_measure", "cos", &cb, k, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "polyline_measure: no points");
        goto done;
    }
    for (Py_ssize_t j = 0; j < k; j++)
        if (br[j] < 1 || br[j] > n - 2) {
            PyErr_SetString(PyExc_ValueError, "polyline_measure: inner breaks must lie in 1..n-2");
            goto done;
        }
    {
        const double *p = (const double *)pb.buf;
        double *so = (double *)sb.buf, *co = (double *)cb.buf;
        Py_BEGIN_ALLOW_THREADS
        if (what & 1) {
            so[0] = 0.0;
            for (Py_ssize_t i = 0; i + 1 < n; i++) {
                const double *a = p + 3 * i;
                const double cx = a[3] - a[0], cy = a[4] - a[1], cz = a[5] - a[2];
                const double ln = sqrt((cx * cx + cy * cy) + cz * cz);
                so[i + 1] = i ? so[i] + ln : ln;
            }
        }
        for (Py_ssize_t j = 0; j < k && (what & 2); j++) {
            const double *a = p + 3 * (br[j] - 1), *b = p + 3 * br[j];
            const double ux = b[0] - a[0], uy = b[1] - a[1], uz = b[2] - a[2];
            const double vx = b[3] - b[0], vy = b[4] - b[1], vz = b[5] - b[2];
            const double lu = sqrt((ux * ux + uy * uy) + uz * uz), lv = sqrt((vx * vx + vy * vy) + vz * vz);
            const double dot = (ux * vx + uz * vz) + uy * vy;
            co[j] = np_min(np_max(dot / np_max(lu * lv, tiny), -1.0), 1.0);
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&pb);
    PyBuffer_Release(&bb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&cb);
    return result;
}

/* frame a of the frames kept by frames_transport: all 9 entries, or x and z with y = z x x as frame_of makes it */
static inline void kept_frame(const double *fr, int width, Py_ssize_t a, double *f) {
    const double *st = fr + width * a;
    if (width == 9) {
        memcpy(f, st, 9 * sizeof(double));
        return;
    }
    const double x0 = st[0], x1 = st[1], x2 = st[2], z0 = st[3], z1 = st[4], z2 = st[5];
    f[0] = x0; f[1] = x1; f[2] = x2;
    f[3] = z1 * x2 - z2 * x1; f[4] = z2 * x0 - z0 * x2; f[5] = z0 * x1 - z1 * x0;
    f[6] = z0; f[7] = z1; f[8] = z2;
}

/* frames_quats(frames, cs, sn, corners, n, i0, i1, j0, q, q_in) -> flips (0/1)
 * Augmented entries of samples i0 <= i < i1 (j0: corners before i0): Shepperd's quaternion of the frame
 * turned by (cs, sn), made continuous along the sequence from the chunk's first entry (flipped where the
 * unit rows of neighbours lie in opposite hemispheres, the flips counted from this chunk's start: the
 * returned parity, 1 when the rows after the chunk must be negated), the samples' rows into q (n, 4), the
 * corners' arrivals into q_in (k, 4). */
static PyObject *frames_quats(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer frames, cs, sn, corners, q, qin;
    Py_ssize_t n, i0, i1, j0;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nnnnw*w*", &frames, &cs, &sn, &corners, &n, &i0, &i1, &j0, &q, &qin))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t k = corners.len / (Py_ssize_t)sizeof(int64_t);
    const Py_ssize_t N = n + k;
    const int64_t *cr = (const int64_t *)corners.buf;
    const int width = frames.len == 6 * N * 8 ? 6 : 9; /* 6: x and z kept, y = z x x (no lead or tilt) */
    if (check_buf("frames_quats", "frames", &frames, width * N, 8) || check_buf("frames_quats", "cs", &cs, N, 8)
        || check_buf("frames_quats", "sn", &sn, N, 8) || check_buf("frames_quats", "q", &q, 4 * n, 8)
        || check_buf("frames_quats", "q_in", &qin, 4 * k, 8))
        goto done;
    if (i0 < 0 || i1 < i0 || i1 > n || j0 < 0 || j0 > k || (j0 < k && cr[j0] < i0) || (j0 > 0 && cr[j0 - 1] >= i0)) {
        PyErr_SetString(PyExc_ValueError, "frames_quats: bad sample range or corner start");
        goto done;
    }
    {
        const double *fr = (const double *)frames.buf, *c = (const double *)cs.buf, *s = (const double *)sn.buf;
        double *qo = (double *)q.buf, *qi = (double *)qin.buf;
        int parity = 0;
        Py_BEGIN_ALLOW_THREADS
        double pu[4];
        int have_prev = 0;
        Py_ssize_t a = i0 + j0, j = j0;
        if (a > 0 && i0 < i1) { /* the unit row before the chunk, for its first flip */
            double r[4];
            double f[9];
            kept_frame(fr, width, a - 1, f);
            const double sc = shepperd_turned(f, c[a - 1], s[a - 1], r);
            for (int t = 0; t < 4; t++)
                pu[t] = r[t] * sc;
            have_prev = 1;
        }
        for (Py_ssize_t i = i0; i < i1; i++) {
            for (int pass = 0; pass < 2; pass++) {
                double *out;
                if (pass == 0) {
                    if (!(j < k && cr[j] == i))
                        continue;
                    out = qi + 4 * j;
                    j++;
                } else {
                    out = qo + 4 * i;
                }
                double r[4], u[4];
                double f[9];
                kept_frame(fr, width, a, f);
                double sc = shepperd_turned(f, c[a], s[a], r);
                for (int t = 0; t < 4; t++)
                    u[t] = r[t] * sc;
                if (have_prev) {
                    const double dot = ((u[0] * pu[0] + u[1] * pu[1]) + u[2] * pu[2]) + u[3] * pu[3];
                    parity ^= dot < 0;
                }
                if (parity)
                    sc = -sc;
                for (int t = 0; t < 4; t++) {
                    out[t] = r[t] * sc;
                    pu[t] = u[t];
                }
                have_prev = 1;
                a++;
            }
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromLong(parity);
    }
done:
    PyBuffer_Release(&frames);
    PyBuffer_Release(&cs);
    PyBuffer_Release(&sn);
    PyBuffer_Release(&corners);
    PyBuffer_Release(&q);
    PyBuffer_Release(&qin);
    return result;
}

/* frames_quats_of(nrm, d0, d1, d2, pts, corners, rot, angle_tol, length_tol, cs, sn, i0, i1, j0, q, q_in) -> flips
 * Augmented entries of samples i0 <= i < i1 (j0: corners before i0): each frame computed again as
 * frames_transport computed it, turned by (cs, sn) and made a quaternion by Shepperd's method, continuous
 * along the sequence from the chunk's first entry (flipped where the unit rows of neighbours lie in opposite
 * hemispheres; the returned parity is 1 when the rows after the chunk must be negated), the samples' rows
 * into q (n, 4), the corners' arrivals into q_in (k, 4). */
static PyObject *frames_quats_of(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer nrm, d0, d1, d2, pts, corners, rot, cs, sn, q, qin;
    double angle_tol, length_tol;
    Py_ssize_t i0, i1, j0;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*ddy*y*nnnw*w*", &nrm, &d0, &d1, &d2, &pts, &corners, &rot, &angle_tol,
                          &length_tol, &cs, &sn, &i0, &i1, &j0, &q, &qin))
        return NULL;
    PyObject *result = NULL;
    FrameIn in;
    in.angle_tol = angle_tol;
    in.length_tol = length_tol;
    in.reverse_lim = -2.0;
    if (parse_frame_in("frames_quats_of", &in, &nrm, &d0, &d1, &d2, &pts, &corners, &rot) < 0)
        goto done;
    {
        const Py_ssize_t n = in.n, k = in.k, N = n + k;
        const int64_t *cr = in.corners;
        if (check_buf("frames_quats_of", "cs", &cs, N, 8) || check_buf("frames_quats_of", "sn", &sn, N, 8)
            || check_buf("frames_quats_of", "q", &q, 4 * n, 8) || check_buf("frames_quats_of", "q_in", &qin, 4 * k, 8))
            goto done;
        if (i0 < 0 || i1 < i0 || i1 > n || j0 < 0 || j0 > k || (j0 < k && cr[j0] < i0) || (j0 > 0 && cr[j0 - 1] >= i0)) {
            PyErr_SetString(PyExc_ValueError, "frames_quats_of: bad sample range or corner start");
            goto done;
        }
        const double *c = (const double *)cs.buf, *s = (const double *)sn.buf;
        double *qo = (double *)q.buf, *qi = (double *)qin.buf;
        int parity = 0, failed = 0;
        Py_BEGIN_ALLOW_THREADS
        double pu[4] = {0}, f[9] = {0}, dv[3] = {0};
        int have_prev = 0;
        Py_ssize_t a = i0 + j0, j = j0;
        if (a > 0 && i0 < i1) { /* the unit row before the chunk (sample i0 - 1's own frame), for its first flip */
            const int brk = j0 > 0 && cr[j0 - 1] == i0 - 1;
            double r[4];
            failed |= dir_of(&in, i0 - 1, brk, dv) || frame_of(&in, in.nrm + 3 * (i0 - 1), dv[0], dv[1], dv[2], f);
            const double sc = shepperd_turned(f, c[a - 1], s[a - 1], r);
            for (int t = 0; t < 4; t++)
                pu[t] = r[t] * sc;
            have_prev = 1;
        }
        int prev_brk = j0 > 0 && cr[j0 - 1] == i0 - 1;
        for (Py_ssize_t i = i0; i < i1 && !failed; i++) {
            const int brk = j < k && cr[j] == i;
            for (int pass = 0; pass < 2; pass++) {
                double *out;
                if (pass == 0) {
                    if (!brk)
                        continue;
                    double dx, dy, dz;
                    failed |= incoming(&in, i, prev_brk, &dx, &dy, &dz) || frame_of(&in, in.nrm + 3 * i, dx, dy, dz, f);
                    out = qi + 4 * j;
                    j++;
                } else {
                    failed |= dir_of(&in, i, brk, dv) || frame_of(&in, in.nrm + 3 * i, dv[0], dv[1], dv[2], f);
                    out = qo + 4 * i;
                }
                double r[4], u[4];
                double sc = shepperd_turned(f, c[a], s[a], r);
                for (int t = 0; t < 4; t++)
                    u[t] = r[t] * sc;
                if (have_prev) {
                    const double dot = ((u[0] * pu[0] + u[1] * pu[1]) + u[2] * pu[2]) + u[3] * pu[3];
                    parity ^= dot < 0;
                }
                if (parity)
                    sc = -sc;
                for (int t = 0; t < 4; t++) {
                    out[t] = r[t] * sc;
                    pu[t] = u[t];
                }
                have_prev = 1;
                a++;
            }
            prev_brk = brk;
        }
        Py_END_ALLOW_THREADS
        if (failed) /* cannot happen after frames_transport accepted the same frames */
            PyErr_SetString(PyExc_RuntimeError, "frames_quats_of: a frame frames_transport accepted failed");
        else
            result = PyLong_FromLong(parity);
    }
done:
    PyBuffer_Release(&nrm);
    PyBuffer_Release(&d0);
    PyBuffer_Release(&d1);
    PyBuffer_Release(&d2);
    PyBuffer_Release(&pts);
    PyBuffer_Release(&corners);
    PyBuffer_Release(&rot);
    PyBuffer_Release(&cs);
    PyBuffer_Release(&sn);
    PyBuffer_Release(&q);
    PyBuffer_Release(&qin);
    return result;
}

/* --- mesh hits ------------------------------------------------------------------------------------ */

/* mesh_hits(table, width, tri, o, d, vertex, offsets, start, stop, pts, nrm) -> None
 * Rows start <= r < stop: the hit of ray o[r] + t d on triangle tri[r] (its plane), and the face's normal or
 * the barycentric blend of its corner normals, normalised, turned against d; table: (F, width) float64 of
 * MeshSurface._face_rows, offsets: int64 (V0, E0, E1, D00, N0, FN, ND). */
static PyObject *mesh_hits(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer table, tri, o, dv, offs, pts, nrm;
    Py_ssize_t width, start, stop;
    int vertex;
    if (!PyArg_ParseTuple(args, "y*ny*y*y*py*nnw*w*", &table, &width, &tri, &o, &dv, &vertex, &offs, &start, &stop,
                          &pts, &nrm))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t F = width > 0 ? table.len / (width * 8) : 0;
    const Py_ssize_t m = tri.len / 8;
    if (offs.len != 7 * 8 || dv.len != 3 * 8) {
        PyErr_SetString(PyExc_ValueError, "mesh_hits: offsets must be 7 int64, d 3 float64");
        goto done;
    }
    const int64_t *of = (const int64_t *)offs.buf;
    for (int t = 0; t < 7; t++) {
        if (of[t] < 0 || of[t] + (t == 4 ? 9 : t == 3 ? 4 : t == 6 ? 1 : 3) > width) {
            PyErr_SetString(PyExc_ValueError, "mesh_hits: an offset lies outside the table's rows");
            goto done;
        }
    }
    if (start < 0 || stop < start || stop > m || check_buf("mesh_hits", "o", &o, 3 * m, 8)
        || check_buf("mesh_hits", "pts", &pts, 3 * m, 8) || check_buf("mesh_hits", "nrm", &nrm, 3 * m, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "mesh_hits: bad row range");
        goto done;
    }
    {
        const int64_t *tr = (const int64_t *)tri.buf;
        for (Py_ssize_t r = start; r < stop; r++) {
            if (tr[r] < 0 || tr[r] >= F) {
                PyErr_SetString(PyExc_ValueError, "mesh_hits: a triangle index lies outside the table");
                goto done;
            }
        }
        const double *tb = (const double *)table.buf, *ob = (const double *)o.buf, *d = (const double *)dv.buf;
        double *po = (double *)pts.buf, *no = (double *)nrm.buf;
        const Py_ssize_t V0 = of[0], E0 = of[1], E1 = of[2], D00 = of[3], N0 = of[4], FN = of[5], ND = of[6];
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = start; r < stop; r++) {
            const double *g = tb + width * tr[r];
            const double *orr = ob + 3 * r;
            const double num = ((g[V0] - orr[0]) * g[FN] + (g[V0 + 2] - orr[2]) * g[FN + 2])
                + (g[V0 + 1] - orr[1]) * g[FN + 1];
            const double t = num / g[ND];
            const double px = orr[0] + t * d[0], py = orr[1] + t * d[1], pz = orr[2] + t * d[2];
            double nx, ny, nz;
            if (!vertex) {
                nx = g[FN]; ny = g[FN + 1]; nz = g[FN + 2];
            } else {
                const double ex = px - g[V0], ey = py - g[V0 + 1], ez = pz - g[V0 + 2];
                const double d20 = (ex * g[E0] + ey * g[E0 + 1]) + ez * g[E0 + 2];
                const double d21 = (ex * g[E1] + ey * g[E1 + 1]) + ez * g[E1 + 2];
                const double d00 = g[D00], d01 = g[D00 + 1], d11 = g[D00 + 2], inv = g[D00 + 3];
                const double b1 = (d11 * d20 - d01 * d21) * inv;
                const double b2 = (d00 * d21 - d01 * d20) * inv;
                const double b0 = (1.0 - b1) - b2;
                nx = (b0 * g[N0] + b1 * g[N0 + 3]) + b2 * g[N0 + 6];
                ny = (b0 * g[N0 + 1] + b1 * g[N0 + 4]) + b2 * g[N0 + 7];
                nz = (b0 * g[N0 + 2] + b1 * g[N0 + 5]) + b2 * g[N0 + 8];
                const double ln = sqrt((nx * nx + ny * ny) + nz * nz);
                nx = nx / ln; ny = ny / ln; nz = nz / ln;
            }
            const double sign = ((nx * d[0] + nz * d[2]) + ny * d[1]) > 0 ? -1.0 : 1.0;
            po[3 * r] = px; po[3 * r + 1] = py; po[3 * r + 2] = pz;
            no[3 * r] = nx * sign; no[3 * r + 1] = ny * sign; no[3 * r + 2] = nz * sign;
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&table);
    PyBuffer_Release(&tri);
    PyBuffer_Release(&o);
    PyBuffer_Release(&dv);
    PyBuffer_Release(&offs);
    PyBuffer_Release(&pts);
    PyBuffer_Release(&nrm);
    return result;
}

/* plane_rays(c, e1, e2, centre, axis, diag, d, origins) -> 1, or 0 where numpy must decide
 * region.PlaneChart.to_3d then MeshSurface.project's ray origins for a direction d along axis `axis` (d[axis]
 * = +-1, the others 0): p = a e1 + b e2 column by column, back = |(p - centre) . d| + diag (the dot is exact:
 * one term of +-1, the others zero, whatever the order of its sum) and origins = p - back d; 0 where a
 * point is not finite or beyond 1e300 (then the products by zero are not exactly zero: numpy's case). */
static PyObject *plane_rays(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer cb, e1b, e2b, ctb, db, ob;
    int axis;
    double diag;
    if (!PyArg_ParseTuple(args, "y*y*y*y*idy*w*", &cb, &e1b, &e2b, &ctb, &axis, &diag, &db, &ob))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = cb.len / 16;
    if (e1b.len != 24 || e2b.len != 24 || ctb.len != 24 || db.len != 24 || axis < 0 || axis > 2
        || check_buf("plane_rays", "origins", &ob, 3 * n, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "plane_rays: e1, e2, centre, d must be 3 float64, axis 0..2");
        goto done;
    }
    {
        const double *c = (const double *)cb.buf, *e1 = (const double *)e1b.buf, *e2 = (const double *)e2b.buf;
        const double *ct = (const double *)ctb.buf, *d = (const double *)db.buf;
        double *o = (double *)ob.buf;
        int ok = 1;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n && ok; r++) {
            const double a = c[2 * r], b = c[2 * r + 1];
            double p[3];
            for (int k = 0; k < 3; k++) {
                p[k] = a * e1[k] + b * e2[k];
                if (!(fabs(p[k]) <= 1e300))
                    ok = 0;
            }
            const double back = fabs(p[axis] - ct[axis]) + diag;
            for (int k = 0; k < 3; k++)
                o[3 * r + k] = p[k] - back * d[k];
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromLong(ok);
    }
done:
    PyBuffer_Release(&cb);
    PyBuffer_Release(&e1b);
    PyBuffer_Release(&e2b);
    PyBuffer_Release(&ctb);
    PyBuffer_Release(&db);
    PyBuffer_Release(&ob);
    return result;
}

/* embree_rays(o, origin, scale, start, stop, out) -> None
 * Rows start <= r < stop of the float32 (n, 3) out: ((o[r] - origin) * scale) rounded to float32. */
static PyObject *embree_rays(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer o, org, out;
    double scale;
    Py_ssize_t start, stop;
    if (!PyArg_ParseTuple(args, "y*y*dnnw*", &o, &org, &scale, &start, &stop, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = o.len / 24;
    if (org.len != 24 || start < 0 || stop < start || stop > m || out.len < 12 * m) {
        PyErr_SetString(PyExc_ValueError, "embree_rays: bad shapes or row range");
        goto done;
    }
    {
        const double *ob = (const double *)o.buf, *c = (const double *)org.buf;
        float *ou = (float *)out.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 3 * start; r < 3 * stop; r += 3) {
            ou[r] = (float)((ob[r] - c[0]) * scale);
            ou[r + 1] = (float)((ob[r + 1] - c[1]) * scale);
            ou[r + 2] = (float)((ob[r + 2] - c[2]) * scale);
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&o);
    PyBuffer_Release(&org);
    PyBuffer_Release(&out);
    return result;
}

/* --- time laws (trajectory.timing, the trapezoid) ----------------------------------------------- */

/* libm's pow, called: compilers fold pow(x, 2.0) into x * x, which differs from glibc's pow in the last
 * bit on about 0.1 % of values (timing._sq calls pow through numpy.float_power, as the scalar code did) */
static double (*volatile libm_pow)(double, double) = pow;


/* a buffer of float64 that is one value (broadcast) or one per row */
typedef struct {
    const double *p;
    Py_ssize_t step;
} Bcast;

static int bcast_of(const char *fn, const char *name, Py_buffer *b, Py_ssize_t rows, Bcast *out) {
    out->p = (const double *)b->buf;
    if (b->len == 8) {
        out->step = 0;
        return 0;
    }
    out->step = 1;
    return check_buf(fn, name, b, rows, 8);
}

/* sweep_trapezoid(bound, h, amax, vmax, reach_rel, out, reverse=False) -> None
 * The pass x[0] = bound[0], x[i + 1] = min(bound[i + 1], min(vmax_i, sqrt(pow(x[i], 2) + 2 amax h[i]) (1 - reach_rel)))
 * (timing._sweep with the trapezoid's _reach_many); vmax: one float64 or one per move; reverse: the pass over
 * the reversed arrays, its result reversed back (timing._blend's backward pass), in place if out is bound. */
static PyObject *sweep_trapezoid(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer bound, h, vmax, out;
    double amax, reach_rel;
    int reverse = 0;
    if (!PyArg_ParseTuple(args, "y*y*dy*dw*|p", &bound, &h, &amax, &vmax, &reach_rel, &out, &reverse))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = h.len / 8;
    Bcast vm;
    if (check_buf("sweep_trapezoid", "bound", &bound, m + 1, 8) || check_buf("sweep_trapezoid", "out", &out, m + 1, 8)
        || bcast_of("sweep_trapezoid", "vmax", &vmax, m, &vm) < 0)
        goto done;
    {
        const double *bd = (const double *)bound.buf, *hh = (const double *)h.buf;
        double *x = (double *)out.buf;
        const double two_a = 2 * amax, keep = 1 - reach_rel;
        Py_BEGIN_ALLOW_THREADS
        if (!reverse) {
            x[0] = bd[0];
            for (Py_ssize_t i = 0; i < m; i++) {
                const double r = np_min(vm.p[i * vm.step], sqrt(libm_pow(x[i], 2.0) + two_a * hh[i]) * keep);
                x[i + 1] = np_min(bd[i + 1], r);
            }
        } else { /* the same pass over the reversed arrays, written back in order (out may be bound) */
            x[m] = bd[m];
            for (Py_ssize_t i = m - 1; i >= 0; i--) {
                const double r = np_min(vm.p[i * vm.step], sqrt(libm_pow(x[i + 1], 2.0) + two_a * hh[i]) * keep);
                x[i] = np_min(bd[i], r);
            }
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&bound);
    PyBuffer_Release(&h);
    PyBuffer_Release(&vmax);
    PyBuffer_Release(&out);
    return result;
}

/* trapezoid_phases(h, vmax, vmax2, amax, speed_change_rel, v, ta, tv, td) -> (bad, kept): bad -1, or the first
 * move numpy must refuse (timing._trapezoid_phases_many: a start or end speed above the feed, a change too steep for the
 * move); kept: the phases of positive duration; v: (m + 1,) the corner speeds (v0 = v[:-1], v1 = v[1:]); vmax, vmax2 (= vmax ** 2 as the
 * reference computes it): one float64 or one per move. */
static PyObject *trapezoid_phases(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer h, vmax, vmax2, v, ta, tv, td;
    double amax, rel;
    if (!PyArg_ParseTuple(args, "y*y*y*ddy*w*w*w*", &h, &vmax, &vmax2, &amax, &rel, &v, &ta, &tv, &td))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = h.len / 8;
    Bcast vm, vm2;
    if (bcast_of("trapezoid_phases", "vmax", &vmax, m, &vm) < 0 || bcast_of("trapezoid_phases", "vmax2", &vmax2, m, &vm2) < 0
        || check_buf("trapezoid_phases", "v", &v, m + 1, 8) || check_buf("trapezoid_phases", "ta", &ta, m, 8)
        || check_buf("trapezoid_phases", "tv", &tv, m, 8) || check_buf("trapezoid_phases", "td", &td, m, 8))
        goto done;
    {
        const double *hh = (const double *)h.buf, *vv_ = (const double *)v.buf;
        double *oa = (double *)ta.buf, *ov = (double *)tv.buf, *od = (double *)td.buf;
        Py_ssize_t bad = -1, kept = 0;
        const double keep = 1 - rel;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < m; i++) {
            const double vx = vm.p[i * vm.step];
            if (vv_[i] > vx || vv_[i + 1] > vx) {
                bad = i;
                break;
            }
        }
        double s_next = m > 0 ? libm_pow(vv_[0], 2.0) : 0.0; /* pow(v[i], 2), once per corner */
        for (Py_ssize_t i = 0; i < m && bad < 0; i++) {
            const double v0 = vv_[i], v1 = vv_[i + 1], hi = hh[i];
            const double s0 = s_next, s1 = libm_pow(v1, 2.0);
            s_next = s1;
            if (hi * amax < fabs(s1 - s0) / 2.0 * keep) {
                bad = i;
                break;
            }
            const double sq = (s0 + s1) / 2.0;
            const double vx = vm.p[i * vm.step];
            const double vv = (hi * amax >= vm2.p[i * vm2.step] - sq) ? vx : sqrt(hi * amax + sq);
            const double a = np_max(vv - v0, 0.0) / amax, d = np_max(vv - v1, 0.0) / amax;
            double t = np_max(0.0, hi / vv - a / 2.0 * (1 + v0 / vv) - d / 2.0 * (1 + v1 / vv));
            oa[i] = a;
            od[i] = d;
            ov[i] = vv > 0 ? t : 0.0;
            kept += (a > 0) + (ov[i] > 0) + (d > 0);
        }
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("nn", bad, kept);
    }
done:
    PyBuffer_Release(&h);
    PyBuffer_Release(&vmax);
    PyBuffer_Release(&vmax2);
    PyBuffer_Release(&v);
    PyBuffer_Release(&ta);
    PyBuffer_Release(&tv);
    PyBuffer_Release(&td);
    return result;
}

/* assemble_trapezoid(ta, tv, td, amax, v0, kept, t0, s0, vs, as, dd, move_t, move_s) -> kept segments
 * timing._assemble_cols for the trapezoid (3 segments of zero jerk, accelerations amax, 0, -amax): each
 * move's state integrated over its segments, the moves' start times and arc lengths summed in order,
 * the segments of positive duration written (the jerk column is all zero); kept: their count (as
 * trapezoid_phases returns it), or -1 to count them and return the count only. */
static PyObject *assemble_trapezoid(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer ta, tv, td, v0b, t0b, s0b, vsb, asb, ddb, mtb, msb;
    double amax;
    Py_ssize_t kept;
    if (!PyArg_ParseTuple(args, "y*y*y*dy*nw*w*w*w*w*w*w*", &ta, &tv, &td, &amax, &v0b, &kept, &t0b, &s0b, &vsb,
                          &asb, &ddb, &mtb, &msb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = ta.len / 8;
    if (check_buf("assemble_trapezoid", "tv", &tv, m, 8) || check_buf("assemble_trapezoid", "td", &td, m, 8)
        || check_buf("assemble_trapezoid", "v0", &v0b, m, 8))
        goto done;
    {
        const double *col[3] = {(const double *)ta.buf, (const double *)tv.buf, (const double *)td.buf};
        const double *v0 = (const double *)v0b.buf;
        const int count_only = kept < 0;
        if (count_only) {
            kept = 0;
            for (Py_ssize_t i = 0; i < m; i++)
                for (int c = 0; c < 3; c++)
                    kept += np_max(col[c][i], 0.0) > 0;
        } else {
            if (check_buf("assemble_trapezoid", "t0", &t0b, kept, 8) || check_buf("assemble_trapezoid", "s0", &s0b, kept, 8)
                || check_buf("assemble_trapezoid", "vs", &vsb, kept, 8) || check_buf("assemble_trapezoid", "as", &asb, kept, 8)
                || check_buf("assemble_trapezoid", "dd", &ddb, kept, 8)
                || check_buf("assemble_trapezoid", "move_t", &mtb, m + 1, 8)
                || check_buf("assemble_trapezoid", "move_s", &msb, m + 1, 8))
                goto done;
            double *t0 = (double *)t0b.buf, *s0 = (double *)s0b.buf, *vs = (double *)vsb.buf, *as = (double *)asb.buf;
            double *dd = (double *)ddb.buf, *mt = (double *)mtb.buf, *ms = (double *)msb.buf;
            const double acc[3] = {amax, 0.0, -amax};
            int at_rest = 1;
            for (Py_ssize_t i = 0; i < m; i++)
                if (v0[i] != 0.0) {
                    at_rest = 0;
                    break;
                }
            Py_ssize_t pos = 0;
            Py_BEGIN_ALLOW_THREADS
            mt[0] = 0.0;
            ms[0] = 0.0;
            for (Py_ssize_t i = 0; i < m; i++) {
                double tr[4], sr[4], vr[4], dv[3];
                tr[0] = 0.0;
                sr[0] = 0.0;
                vr[0] = v0[i];
                double cum = 0.0;
                for (int c = 0; c < 3; c++) {
                    const double d = np_max(col[c][i], 0.0);
                    const double a = acc[c];
                    const double v = vr[c];
                    const double d2 = d * d;
                    double ds, ss;
                    if (a == 0.0) {
                        ds = 0.0;
                        ss = (c || !at_rest) ? v * d : 0.0;
                    } else {
                        ds = a * d;
                        ss = v * d + (0.5 * a) * d2;
                    }
                    tr[c + 1] = tr[c] + d;
                    sr[c + 1] = sr[c] + ss;
                    if (at_rest)
                        vr[c + 1] = vr[c] + ds;
                    else {
                        cum = c == 0 ? ds : cum + ds;
                        vr[c + 1] = v0[i] + cum;
                    }
                    dv[c] = d;
                }
                mt[i + 1] = mt[i] + tr[3];
                ms[i + 1] = ms[i] + sr[3];
                for (int c = 0; c < 3; c++) {
                    if (dv[c] > 0 && pos < kept) {
                        t0[pos] = tr[c] + mt[i];
                        s0[pos] = sr[c] + ms[i];
                        vs[pos] = vr[c];
                        as[pos] = acc[c];
                        dd[pos] = dv[c];
                        pos++;
                    } else if (dv[c] > 0) {
                        pos = kept + 1; /* more than the count given: an error below */
                    }
                }
            }
            Py_END_ALLOW_THREADS
            if (pos != kept) {
                PyErr_SetString(PyExc_ValueError, "assemble_trapezoid: kept is not the count of positive durations");
                goto done;
            }
        }
        result = PyLong_FromSsize_t(kept);
    }
done:
    PyBuffer_Release(&ta);
    PyBuffer_Release(&tv);
    PyBuffer_Release(&td);
    PyBuffer_Release(&v0b);
    PyBuffer_Release(&t0b);
    PyBuffer_Release(&s0b);
    PyBuffer_Release(&vsb);
    PyBuffer_Release(&asb);
    PyBuffer_Release(&ddb);
    PyBuffer_Release(&mtb);
    PyBuffer_Release(&msb);
    return result;
}

/* the count of sorted[0..n) <= x (numpy's searchsorted side="right"; a NaN x counts all), by a gallop
 * from the count *at of the previous, smaller x, else by bisection */
static inline Py_ssize_t upper_bound(const double *sorted, Py_ssize_t n, double x, Py_ssize_t *at, double *last) {
    if (isnan(x))
        return n;
    Py_ssize_t lo = 0, hi = n;
    if (x >= *last && *at <= n) {
        lo = *at; /* every element before lo is <= last <= x */
        Py_ssize_t step = 1;
        hi = lo;
        while (hi < n && sorted[hi] <= x) {
            lo = hi + 1;
            hi += step;
            step <<= 1;
        }
        if (hi > n)
            hi = n;
    }
    while (lo < hi) {
        const Py_ssize_t mid = lo + (hi - lo) / 2;
        if (sorted[mid] <= x)
            lo = mid + 1;
        else
            hi = mid;
    }
    *at = lo;
    *last = x;
    return lo;
}

/* segment_times_quad(s0, t0, v0, a0, jerk, dur, length, tiny, s, t, seg) -> -1, or a query numpy must answer
 * PathTiming.segment_times where every segment reached has zero jerk (the quadratic's stable root):
 * s clipped to [0, length], its segment (the last starting at or before it), the time reached there. */
static PyObject *segment_times_quad(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer s0b, t0b, v0b, a0b, jb, db, sb, tb, ib;
    double length, tiny;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*ddy*w*w*", &s0b, &t0b, &v0b, &a0b, &jb, &db, &length, &tiny, &sb, &tb, &ib))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = s0b.len / 8, k = sb.len / 8;
    if (n < 1 || check_buf("segment_times_quad", "t0", &t0b, n, 8) || check_buf("segment_times_quad", "v0", &v0b, n, 8)
        || check_buf("segment_times_quad", "a0", &a0b, n, 8) || check_buf("segment_times_quad", "jerk", &jb, n, 8)
        || check_buf("segment_times_quad", "dur", &db, n, 8) || check_buf("segment_times_quad", "t", &tb, k, 8)
        || check_buf("segment_times_quad", "seg", &ib, k, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "segment_times_quad: no segments");
        goto done;
    }
    {
        const double *S0 = (const double *)s0b.buf, *T0 = (const double *)t0b.buf, *V0 = (const double *)v0b.buf;
        const double *A0 = (const double *)a0b.buf, *J = (const double *)jb.buf, *D = (const double *)db.buf;
        const double *sq = (const double *)sb.buf;
        double *to = (double *)tb.buf;
        int64_t *io = (int64_t *)ib.buf;
        Py_ssize_t bad = -1;
        Py_BEGIN_ALLOW_THREADS
        Py_ssize_t at = 0;
        double last = -INFINITY;
        for (Py_ssize_t r = 0; r < k; r++) {
            const double s = np_min(np_max(sq[r], 0.0), length);
            Py_ssize_t i = upper_bound(S0, n, s, &at, &last) - 1;
            if (i < 0)
                i = 0;
            if (i > n - 1)
                i = n - 1;
            const double target = np_max(s - S0[i], 0.0);
            double t = T0[i];
            if (target > 0) {
                if (J[i] != 0.0) {
                    bad = r;
                    break;
                }
                const double v0 = V0[i], a0 = A0[i];
                const double disc = sqrt(np_max(v0 * v0 + 2.0 * a0 * target, 0.0));
                const double dt = 2.0 * target / np_max(v0 + disc, tiny);
                t += np_min(dt, D[i]);
            }
            to[r] = t;
            io[r] = i;
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t(bad);
    }
done:
    PyBuffer_Release(&s0b);
    PyBuffer_Release(&t0b);
    PyBuffer_Release(&v0b);
    PyBuffer_Release(&a0b);
    PyBuffer_Release(&jb);
    PyBuffer_Release(&db);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&tb);
    PyBuffer_Release(&ib);
    return result;
}

/* law_positions(s, move, corner_s, move_s, out) -> None
 * build._sample's time-law arc lengths of path arc lengths: out = min(move_s[k] + max(s - corner_s[k], 0),
 * move_s[k + 1]) with k = move[p] (corner_s, move_s: (m + 1,), move in 0..m-1). */
static PyObject *law_positions(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer sb, mb, cb, msb, ob;
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*", &sb, &mb, &cb, &msb, &ob))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = sb.len / 8, m1 = cb.len / 8;
    const int64_t *mv = (const int64_t *)mb.buf;
    if (m1 < 2 || msb.len != cb.len || check_buf("law_positions", "move", &mb, n, 8)
        || check_buf("law_positions", "out", &ob, n, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "law_positions: corner_s and move_s must be (m + 1,), m >= 1");
        goto done;
    }
    for (Py_ssize_t p = 0; p < n; p++)
        if (mv[p] < 0 || mv[p] > m1 - 2) {
            PyErr_SetString(PyExc_ValueError, "law_positions: a move index lies outside the moves");
            goto done;
        }
    {
        const double *s = (const double *)sb.buf, *cs = (const double *)cb.buf, *ms = (const double *)msb.buf;
        double *o = (double *)ob.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t p = 0; p < n; p++) {
            const int64_t k = mv[p];
            o[p] = np_min(ms[k] + np_max(s[p] - cs[k], 0.0), ms[k + 1]);
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&sb);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&msb);
    PyBuffer_Release(&ob);
    return result;
}

/* speed_accel(t0, v0, a0, jerk, dur, duration, t, hint, v, a) -> None
 * PathTiming.speed_accel: t clipped to [0, duration], its segment (the hint where t0[i] <= t < t0[i + 1] or
 * i is the last, else the last segment starting at or before t), the time into it clipped to the
 * segment, v = max((v0 + a0 dt) + (j / 2) dt^2, 0) and a = a0 + j dt; hint: int64 or empty (none). */
static PyObject *speed_accel(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer t0b, v0b, a0b, jb, db, tb, hb, vb, ab;
    double duration;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*dy*y*w*w*", &t0b, &v0b, &a0b, &jb, &db, &duration, &tb, &hb, &vb, &ab))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = t0b.len / 8, k = tb.len / 8;
    if (n < 1 || check_buf("speed_accel", "v0", &v0b, n, 8) || check_buf("speed_accel", "a0", &a0b, n, 8)
        || check_buf("speed_accel", "jerk", &jb, n, 8) || check_buf("speed_accel", "dur", &db, n, 8)
        || (hb.len && check_buf("speed_accel", "hint", &hb, k, 8)) || check_buf("speed_accel", "v", &vb, k, 8)
        || check_buf("speed_accel", "a", &ab, k, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "speed_accel: no segments");
        goto done;
    }
    {
        const double *T0 = (const double *)t0b.buf, *V0 = (const double *)v0b.buf, *A0 = (const double *)a0b.buf;
        const double *J = (const double *)jb.buf, *D = (const double *)db.buf, *tq = (const double *)tb.buf;
        const int64_t *hint = hb.len ? (const int64_t *)hb.buf : NULL;
        double *vo = (double *)vb.buf, *ao = (double *)ab.buf;
        int bad_hint = 0;
        if (hint)
            for (Py_ssize_t r = 0; r < k; r++)
                if (hint[r] < 0 || hint[r] >= n) {
                    bad_hint = 1;
                    break;
                }
        if (bad_hint) {
            PyErr_SetString(PyExc_ValueError, "speed_accel: a hint lies outside the segments");
            goto done;
        }
        Py_BEGIN_ALLOW_THREADS
        Py_ssize_t at = 0;
        double last = -INFINITY;
        for (Py_ssize_t r = 0; r < k; r++) {
            const double t = np_min(np_max(tq[r], 0.0), duration);
            Py_ssize_t i;
            if (hint && T0[hint[r]] <= t && (hint[r] == n - 1 || t < T0[hint[r] + 1]))
                i = hint[r];
            else {
                i = upper_bound(T0, n, t, &at, &last) - 1;
                if (i < 0)
                    i = 0;
                if (i > n - 1)
                    i = n - 1;
            }
            const double dt = np_min(np_max(t - T0[i], 0.0), D[i]);
            const double j = J[i];
            vo[r] = np_max(V0[i] + A0[i] * dt + 0.5 * j * (dt * dt), 0.0);
            ao[r] = A0[i] + j * dt;
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&t0b);
    PyBuffer_Release(&v0b);
    PyBuffer_Release(&a0b);
    PyBuffer_Release(&jb);
    PyBuffer_Release(&db);
    PyBuffer_Release(&tb);
    PyBuffer_Release(&hb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&ab);
    return result;
}

static PyMethodDef methods[] = {
    {"frames_transport", frames_transport, METH_VARARGS,
     "frames_transport(nrm, d0, d1, d2, pts, corners, rot, angle_tol, length_tol, reverse_lim, i0, i1, j0,\n"
     "                 frames, num, den) -> -1, or the augmented index where numpy must decide"},
    {"frames_quats", frames_quats, METH_VARARGS,
     "frames_quats(frames, cs, sn, corners, n, i0, i1, j0, q, q_in) -> the chunk's flip parity (0 or 1)"},
    {"frames_quats_of", frames_quats_of, METH_VARARGS,
     "frames_quats_of(nrm, d0, d1, d2, pts, corners, rot, angle_tol, length_tol, cs, sn, i0, i1, j0, q, q_in) -> flips"},
    {"corner_tail", corner_tail, METH_VARARGS, "corner_tail(q, q_in, corners, d) -> None"},
    {"chart_turns", chart_turns, METH_VARARGS,
     "chart_turns(c, thr, band, tiny, length_tol, step, slack, cos, code) -> (repeated, all_one)"},
    {"polyline_measure", polyline_measure, METH_VARARGS, "polyline_measure(pts, inner, tiny, s, cos, what=3) -> None"},
    {"mesh_hits", mesh_hits, METH_VARARGS,
     "mesh_hits(table, width, tri, o, d, vertex, offsets, start, stop, pts, nrm) -> None"},
    {"sweep_trapezoid", sweep_trapezoid, METH_VARARGS, "sweep_trapezoid(bound, h, amax, vmax, reach_rel, out, reverse=False) -> None"},
    {"trapezoid_phases", trapezoid_phases, METH_VARARGS,
     "trapezoid_phases(h, vmax, vmax2, amax, speed_change_rel, v, ta, tv, td) -> (bad, kept)"},
    {"assemble_trapezoid", assemble_trapezoid, METH_VARARGS,
     "assemble_trapezoid(ta, tv, td, amax, v0, kept, t0, s0, vs, as, dd, move_t, move_s) -> kept segments"},
    {"segment_times_quad", segment_times_quad, METH_VARARGS,
     "segment_times_quad(s0, t0, v0, a0, jerk, dur, length, tiny, s, t, seg) -> -1 or a query numpy must answer"},
    {"law_positions", law_positions, METH_VARARGS, "law_positions(s, move, corner_s, move_s, out) -> None"},
    {"speed_accel", speed_accel, METH_VARARGS, "speed_accel(t0, v0, a0, jerk, dur, duration, t, hint, v, a) -> None"},
    {"plane_rays", plane_rays, METH_VARARGS, "plane_rays(c, e1, e2, centre, axis, diag, d, origins) -> 1 or 0"},
    {"embree_rays", embree_rays, METH_VARARGS, "embree_rays(o, origin, scale, start, stop, out) -> None"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastgeom",
                                    "Compiled per-point plan stages (optional; the numpy code is the reference).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastgeom(void) { return PyModule_Create(&module); }
