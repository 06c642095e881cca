/* finplan._fastgeom: the per-point stages of a plan, by compiled loops.
 *
 * An optional speed-up (setup.py builds it where a C compiler is found).  Each function does the
 * arithmetic of a numpy reference in the same order, operation for operation, so its results are the
 * same bits; the reference stays the fallback where this module was not built (or where a function
 * hands a case back), and the tests compare the two bit for bit (tests/test_perf_path4.py).  The
 * transcendental functions of a numpy reference stay numpy's (its arctan2 and arccos are not the C
 * library's); the libm calls are pow(x, 2.0), which timing._sq makes through numpy.float_power, called
 * through a pointer so that the compiler cannot fold it into x * x, and quat_rotvec's atan2 and sin, whose
 * reference (scipy's compiled Rotation) calls the C library's; square roots and divisions are IEEE's.  Build without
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
 *   axis_grid, axis_cast
 *                       the first hits of rays along an axis where they are certain to be embree's, by a grid
 *                       of the triangles' projections (the others are left to embree); reference: embree's
 *                       scene, MeshSurface._first_hits.
 *   bspline3            a tensor B-spline's value and first partials; reference: bspline._evaluate3_numpy
 *                       (scipy NdBSpline's arithmetic).
 *   nearest_2d          the nearest of a plane chart's seed points to each chart point where it is certain to be
 *                       cKDTree's answer (ties left to it); reference: scipy's cKDTree.query.
 *   nearest_dist        the distance from each query to the nearest point of a k-d tree, exact; reference:
 *                       scipy's cKDTree.query with eps = 0 (the part's clearance, kinematics.reach).
 *   quat_rotvec         rotation vectors of unit quaternions; reference: scipy's Rotation.as_rotvec (with the C
 *                       library's atan2 and sin, as scipy's compiled backend: the one use of them here).
 *   nurbs_rational, unit_normals
 *                       a NURBS surface's points and partials from the homogeneous ones, and its unit normals;
 *                       reference: nurbs.NurbsSurface.derivatives and .evaluate (numpy.cross, linalg.norm).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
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

/* --- the first hits of axis rays on a mesh, where they are certain (MeshSurface._first_hits) ----------- */

/* axis_cast(tab, cell_start, cell_tri, bad, grid, o, origin, scale, axes, start, stop, out) -> uncertain rays
 * For rows start <= r < stop of the (n, 3) ray origins o (the rays run along +-axis), out[r] = the triangle
 * embree's scene certainly returns as the first hit, or -1 where that is not certain (the caller asks embree).
 * Everything is in embree's scaled coordinates ((x - origin) * scale in float64, before its float32 rounding):
 * q = the ray's two lateral coordinates, s = the coordinate along the ray (sign * axis coordinate).
 * tab (T, 16) float64 rows per triangle: the three edge functions f_i(q) = alpha_i qa + beta_i qb + gamma_i
 * (twice the signed area of q with edge i; 9), s_min, s_max over the corners, kappa (|b - a| |c - a| in 3-D
 * plus S2^2), t (the bound on how far embree's float32 edge tests can differ from these f for a ray in any
 * of the triangle's cells: the rounding of the corners and the ray, and the arithmetic), 1 + kappa / t, and
 * two columns of axis_grid's.
 * cell_start (na nb + 1) int32 and cell_tri int32: the triangles near each cell (axis_grid); bad (nbad, 8)
 * float64: the triangles every ray tests (id, the corners' lateral coordinates, float64's own error: their
 * bound t is taken at the ray's own distance from the corners).
 * grid float64: g0a, g0b, 1 / cell, na, nb, delta_s (float32 rounding bound of a coordinate along the ray),
 * cfix (|a corner - the ray's origin| <= |s| + cfix), k_t (the factor of the bound on embree's t), delta,
 * k_delta, k_eps (of the bound t, for the bad triangles).  axes int64: axis, lateral
 * a, lateral b, sign (+-1).
 * Per triangle: robustly mixed signs of the f (beyond t) -> embree cannot hit it; all beyond t with one sign
 * -> it certainly hits its plane; otherwise it is a candidate.  A candidate's depth along the ray lies within
 * [s_min, s_max] widened by how far outside its corners an accepted hit can lie (barycentrics down to
 * -t / (|sum f| - 3t)), by the rounding and by the error of embree's t; a candidate too thin for that bound
 * (|sum f| <= 4t) makes the ray uncertain.  The answer is certain where one robust hit's depth interval lies
 * strictly before every other candidate's. */
#define AXIS_CAND 8  /* candidates a ray may have before it is left to embree */
/* the larger and the smaller of two finite doubles without a branch (SSE2's maxsd, minsd where there is one) */
#if defined(__SSE2__)
#include <emmintrin.h>
static inline double max_nb(double a, double b) { return _mm_cvtsd_f64(_mm_max_sd(_mm_set_sd(a), _mm_set_sd(b))); }
static inline double min_nb(double a, double b) { return _mm_cvtsd_f64(_mm_min_sd(_mm_set_sd(a), _mm_set_sd(b))); }
#else
static inline double max_nb(double a, double b) { return a > b ? a : b; }
static inline double min_nb(double a, double b) { return a < b ? a : b; }
#endif
static PyObject *axis_cast(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer tb, csb, ctb, bb, gb, ob, orgb, axb, outb;
    double scale;
    Py_ssize_t start, stop;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*dy*nnw*", &tb, &csb, &ctb, &bb, &gb, &ob, &orgb, &scale, &axb,
                          &start, &stop, &outb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t T = tb.len / (16 * 8), ncs = csb.len / 4, nct = ctb.len / 4, nbad = bb.len / 64;
    const Py_ssize_t n = ob.len / 24;
    if (gb.len != 11 * 8 || bb.len != nbad * 64 || orgb.len != 24 || axb.len != 4 * 8 || start < 0 || stop < start || stop > n
        || outb.len < 8 * n) {
        PyErr_SetString(PyExc_ValueError, "axis_cast: bad shapes or row range");
        goto done;
    }
    {
        const double *g = (const double *)gb.buf;
        const int64_t *ax = (const int64_t *)axb.buf;
        const double g0a = g[0], g0b = g[1], inv = g[2], delta_s = g[5], cfix = g[6], kt = g[7];
        const double delta = g[8], kd = g[9], ke = g[10];
        const Py_ssize_t na = (Py_ssize_t)g[3], nb = (Py_ssize_t)g[4];
        const int axis = (int)ax[0], la = (int)ax[1], lb = (int)ax[2];
        const double sgn = (double)ax[3];
        const int32_t *cs = (const int32_t *)csb.buf, *ct = (const int32_t *)ctb.buf;
        const double *bad = (const double *)bb.buf;
        if (axis < 0 || axis > 2 || la < 0 || la > 2 || lb < 0 || lb > 2 || na < 1 || nb < 1 || ncs != na * nb + 1
            || cs[0] != 0 || cs[na * nb] != nct) {
            PyErr_SetString(PyExc_ValueError, "axis_cast: bad grid");
            goto done;
        }
        for (Py_ssize_t k = 0; k < nct; k++)
            if (ct[k] < 0 || ct[k] >= T) {
                PyErr_SetString(PyExc_ValueError, "axis_cast: a cell's triangle lies outside the table");
                goto done;
            }
        for (Py_ssize_t k = 0; k < nbad; k++)
            if (!(bad[8 * k] >= 0.0 && bad[8 * k] < (double)T)) {
                PyErr_SetString(PyExc_ValueError, "axis_cast: a bad triangle lies outside the table");
                goto done;
            }
        for (Py_ssize_t k = 0; k < na * nb; k++)
            if (cs[k + 1] < cs[k]) {
                PyErr_SetString(PyExc_ValueError, "axis_cast: cell starts must not decrease");
                goto done;
            }
        const double *tab = (const double *)tb.buf, *o = (const double *)ob.buf, *org = (const double *)orgb.buf;
        const double eps32 = 5.9604644775390625e-08;  /* 2^-24, float32's unit roundoff */
        int64_t *out = (int64_t *)outb.buf;
        Py_ssize_t unsure = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = start; r < stop; r++) {
            const double *orr = o + 3 * r;
            const double qa = (orr[la] - org[la]) * scale, qb = (orr[lb] - org[lb]) * scale;
            const double qs = sgn * ((orr[axis] - org[axis]) * scale);
            out[r] = -1;
            const double fa = (qa - g0a) * inv, fb = (qb - g0b) * inv;
            if (!(fa >= 0.0 && fa < (double)na && fb >= 0.0 && fb < (double)nb && isfinite(qs))) {
                unsure++;
                continue;
            }
            const Py_ssize_t cell = (Py_ssize_t)fb * na + (Py_ssize_t)fa;
            const double cmax = fabs(qs) + cfix;
            int64_t cand[AXIS_CAND + 1];
            double cand_af[AXIS_CAND + 1], cand_t[AXIS_CAND + 1];
            int cand_in[AXIS_CAND + 1], cand_bad[AXIS_CAND + 1];
            int ncand = 0, nbin = 0, nrobust = 0, sure = 1;
            const Py_ssize_t k0 = cs[cell], k1 = cs[cell + 1];
            /* the cell's triangles, then the bad ones: only which are candidates (not robustly outside), with
             * one store each and no branch on the data; their terms again below, for the few candidates */
            for (Py_ssize_t k = k0; k < k1 && ncand <= AXIS_CAND; k++) {
                const int64_t id = (int64_t)ct[k];
                const double *x = tab + 16 * id;
                const double f1 = (x[0] * qa + x[1] * qb) + x[2];
                const double f2 = (x[3] * qa + x[4] * qb) + x[5];
                const double f3 = (x[6] * qa + x[7] * qb) + x[8];
                const double t = x[12];
                const double fmax = max_nb(max_nb(f1, f2), f3), fmin = min_nb(min_nb(f1, f2), f3);
                cand[ncand] = id;
                ncand += !((fmax > t) & (fmin < -t));  /* robustly outside: embree cannot hit it */
            }
            nbin = ncand;
            for (Py_ssize_t k = 0; k < nbad && ncand <= AXIS_CAND; k++) {
                const double *bv = bad + 8 * k;
                const int64_t id = (int64_t)bv[0];
                const double *x = tab + 16 * id;
                const double f1 = (x[0] * qa + x[1] * qb) + x[2];
                const double f2 = (x[3] * qa + x[4] * qb) + x[5];
                const double f3 = (x[6] * qa + x[7] * qb) + x[8];
                double s2 = 0.0;  /* the bound at this ray's own distance from the corners (not the grid's largest) */
                for (int v = 0; v < 3; v++)
                    s2 = max_nb(s2, fabs(qa - bv[1 + 2 * v]) + fabs(qb - bv[2 + 2 * v]));
                s2 *= 2.0;
                const double t = kd * delta * s2 + ke * eps32 * s2 * s2 + bv[7];
                const double fmax = max_nb(max_nb(f1, f2), f3), fmin = min_nb(min_nb(f1, f2), f3);
                cand[ncand] = id;
                cand_t[ncand] = t;
                ncand += !((fmax > t) & (fmin < -t));
            }
            if (ncand > AXIS_CAND)
                sure = 0;  /* too many candidates */
            for (int c = 0; c < ncand && sure; c++) {
                const double *x = tab + 16 * cand[c];
                const double f1 = (x[0] * qa + x[1] * qb) + x[2];
                const double f2 = (x[3] * qa + x[4] * qb) + x[5];
                const double f3 = (x[6] * qa + x[7] * qb) + x[8];
                const double t = c < nbin ? x[12] : cand_t[c];
                const double fmax = max_nb(max_nb(f1, f2), f3), fmin = min_nb(min_nb(f1, f2), f3);
                cand_t[c] = t;
                cand_bad[c] = c >= nbin;
                cand_af[c] = fabs((f1 + f2) + f3);
                cand_in[c] = (fmin > t) | (fmax < -t);  /* robustly inside */
                if (!(cand_af[c] > 4.0 * t))  /* too thin to bound where a hit on it lies */
                    sure = 0;
                nrobust += cand_in[c];
            }
            if (sure && nrobust >= 1) {
                if (ncand == 1 && !cand_bad[0]) {  /* the usual case: one (robust) triangle; its hit lies after the origin */
                    const double *x = tab + 16 * cand[0];
                    const double pad = 5.0 * delta_s + 2.0 * (x[10] - x[9]) + kt * eps32 * cmax * x[13];
                    if (x[9] - pad > qs)  /* a bound of the pad below (room > t, beta < 1), no division */
                        out[r] = cand[0];
                }
                if (out[r] < 0) {
                    /* each candidate's depth interval; the robust one with the nearest far end wins if its
                     * interval lies before every other's */
                    int64_t best = -1;
                    double best_hi = INFINITY, best_lo = INFINITY, others = INFINITY;
                    double lo_of[AXIS_CAND];
                    for (int c = 0; c < ncand; c++) {
                        const double *x = tab + 16 * cand[c];
                        const double t = cand_t[c], room = cand_af[c] - 3.0 * t, ir = 1.0 / room;
                        const double beta = t * ir, ds = x[10] - x[9];
                        const double et = kt * eps32 * cmax * (1.0 + x[11] * ir);
                        const double pad = delta_s + 2.0 * beta * (ds + 2.0 * delta_s) + et;
                        const double lo = x[9] - pad, hi = x[10] + pad;
                        lo_of[c] = lo;
                        if (cand_in[c] && hi < best_hi) {
                            best = c;
                            best_hi = hi;
                            best_lo = lo;
                        }
                    }
                    for (int c = 0; c < ncand; c++)
                        if (c != best && lo_of[c] < others)
                            others = lo_of[c];
                    if (best >= 0 && others > best_hi && best_lo > qs)
                        out[r] = cand[best];
                }
            }
            if (out[r] < 0)
                unsure++;
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t(unsure);
    }
done:
    PyBuffer_Release(&tb);
    PyBuffer_Release(&csb);
    PyBuffer_Release(&ctb);
    PyBuffer_Release(&bb);
    PyBuffer_Release(&gb);
    PyBuffer_Release(&ob);
    PyBuffer_Release(&orgb);
    PyBuffer_Release(&axb);
    PyBuffer_Release(&outb);
    return result;
}

/* axis_grid(vs, faces, p) -> (tab, cell_start, cell_tri, bad, g0a, g0b, na, nb)
 * The grid of axis_cast for rays along +-axis, from the scaled vertices vs (V, 3) float64 and faces (F, 3)
 * int64.  p float64: axis, lateral a, lateral b, sign, delta, k_delta, k_eps, cell, dmax (the diagonal of a
 * grid holding every grid this makes), vmax (the largest lateral coordinate there), the smallest margin, the
 * number of margins tried (each twice the one before), lo_a, lo_b, hi_a, hi_b (the corners' lateral box).
 * tab: axis_cast's rows (its columns 14, 15 here: the margin, the status); cell_start (na nb + 1) int32 and
 * cell_tri int32 (each cell's triangles in index order): the binned triangles of every cell; bad (nbad, 8)
 * float64: the triangles every ray must test, as axis_cast reads them; as bytes.  The grid: lo - (the largest margin + a cell) to hi + as much.
 *
 * Per triangle: never hit where its three float32 corners share a lateral coordinate (embree's denominator
 * is exactly zero), else binned where it passes the bin check with one of the margins, else bad.  The bin
 * check: at a Euclidean distance D outside a triangle the most negative edge function is at most -c D (c =
 * its shortest edge times the sine of half its smallest angle, here less 10 %) and the largest at least
 * c D / 2, robust where c D / 2 exceeds the bound t at S2 = 2 sqrt 2 (D + the diameter); checked at D = dmax
 * and at half the margin (c D / 2 - t is concave in D; half: a ray's cell, found by a product with 1 / cell,
 * is one of the cells of every triangle it lies near).  A binned triangle goes into the cells of its lateral
 * box grown by its margin, less those beyond one of its edge lines by more than the margin.  The bound t of
 * a row holds for a ray anywhere in one of its cells (S2 <= 2 (the box's width + height + 2 margin + 2
 * cell)), or anywhere in the grid for a bad one. */
#define AXIS_SLACK 0.000001  /* cells, of the rounding of the cells beyond an edge line */
#define LO_(a, b) ((a) < (b) ? (a) : (b))
#define HI_(a, b) ((a) > (b) ? (a) : (b))

typedef struct {
    const double *vs;
    const int64_t *fc;
    int axis, la, lb;
    double sgn, delta, kd, ke, cell, dmax, vmax, m0;
    int nsteps;
} AxisPrep;

static inline double axis_tol(const AxisPrep *P, double s2) {
    return P->kd * P->delta * s2 + P->ke * 5.9604644775390625e-08 * s2 * s2;
}

/* row i of tab; returns the status (0 never hit, 1 binned, 2 bad) */
static int axis_row(const AxisPrep *P, Py_ssize_t i, double *x) {
    const double *cr[3] = {P->vs + 3 * P->fc[3 * i], P->vs + 3 * P->fc[3 * i + 1], P->vs + 3 * P->fc[3 * i + 2]};
    const double r2 = 1.4142135623730951;
    double qa[3], qb[3], s[3], ea[3], eb[3], el[3];
    for (int k = 0; k < 3; k++) {
        qa[k] = cr[k][P->la];
        qb[k] = cr[k][P->lb];
        s[k] = P->sgn * cr[k][P->axis];
    }
    for (int k = 0; k < 3; k++) {
        ea[k] = qa[(k + 1) % 3] - qa[k];
        eb[k] = qb[(k + 1) % 3] - qb[k];
        el[k] = sqrt(ea[k] * ea[k] + eb[k] * eb[k]);
        x[3 * k] = -eb[k];
        x[3 * k + 1] = ea[k];
        x[3 * k + 2] = eb[k] * qa[k] - ea[k] * qb[k];
    }
    x[9] = LO_(LO_(s[0], s[1]), s[2]);
    x[10] = HI_(HI_(s[0], s[1]), s[2]);
    const int never = ((float)qa[0] == (float)qa[1] && (float)qa[1] == (float)qa[2])
        || ((float)qb[0] == (float)qb[1] && (float)qb[1] == (float)qb[2]);
    double d1 = 0.0, d2 = 0.0, own = 0.0;
    for (int k = 0; k < 3; k++) {
        d1 += (cr[1][k] - cr[0][k]) * (cr[1][k] - cr[0][k]);
        d2 += (cr[2][k] - cr[0][k]) * (cr[2][k] - cr[0][k]);
        own = HI_(own, P->vmax * (fabs(ea[k]) + fabs(eb[k])) + fabs(x[3 * k + 2]));
    }
    own *= 8.0 * 2.220446049250313e-16;  /* float64's own error of the linear forms */
    const double kap = sqrt(d1) * sqrt(d2);
    const double diam = HI_(HI_(el[0], el[1]), el[2]), emin = LO_(LO_(el[0], el[1]), el[2]);
    double sh = 1.0;  /* the smallest sin^2 of half an angle */
    for (int k = 0; k < 3; k++) {
        const int j = (k + 2) % 3;  /* the edge before corner k */
        const double den = el[k] * el[j];
        const double cs_ = den > 0.0 ? -(ea[k] * ea[j] + eb[k] * eb[j]) / den : 1.0;
        double h = (1.0 - cs_) / 2.0;
        h = h < 0.0 ? 0.0 : (h > 1.0 ? 1.0 : h);
        sh = LO_(sh, h);
    }
    const double c = 0.9 * emin * sqrt(sh);
    int status = never ? 0 : 2;
    double margin = 0.0;
    if (!never && c / 2.0 * P->dmax > axis_tol(P, 2.0 * r2 * (P->dmax + diam)) + own) {
        double m = P->m0;
        for (int k = 0; k < P->nsteps; k++, m *= 2.0)
            if (c / 2.0 * (m / 2.0) > axis_tol(P, 2.0 * r2 * (m / 2.0 + diam)) + own) {
                status = 1;
                margin = m;
                break;
            }
    }
    const double w = (HI_(HI_(qa[0], qa[1]), qa[2]) - LO_(LO_(qa[0], qa[1]), qa[2]))
        + (HI_(HI_(qb[0], qb[1]), qb[2]) - LO_(LO_(qb[0], qb[1]), qb[2]));
    const double s2 = status == 1 ? 2.0 * (w + 2.0 * margin + 2.0 * P->cell) : 2.0 * r2 * (diam + P->dmax);
    x[11] = kap + s2 * s2;
    x[12] = axis_tol(P, s2) + own;
    x[13] = 1.0 + x[11] / x[12];
    x[14] = status == 2 ? own : margin;  /* a bad one's: axis_cast's bound at the ray's own distance */
    x[15] = (double)status;
    return status;
}

/* the cells of binned triangle i (row x) into count (pass 0: cs[c + 1]++) or into ct (pass 1) */
static int64_t axis_cells(const AxisPrep *P, Py_ssize_t i, const double *x, double g0a, double g0b,
                          Py_ssize_t na, Py_ssize_t nb, int pass, int32_t *cs, int32_t *cursor, int32_t *ct) {
    const double cell = P->cell, margin = x[14];
    const double *cr[3] = {P->vs + 3 * P->fc[3 * i], P->vs + 3 * P->fc[3 * i + 1], P->vs + 3 * P->fc[3 * i + 2]};
    const double amin = LO_(LO_(cr[0][P->la], cr[1][P->la]), cr[2][P->la]);
    const double amax = HI_(HI_(cr[0][P->la], cr[1][P->la]), cr[2][P->la]);
    const double bmin = LO_(LO_(cr[0][P->lb], cr[1][P->lb]), cr[2][P->lb]);
    const double bmax = HI_(HI_(cr[0][P->lb], cr[1][P->lb]), cr[2][P->lb]);
    Py_ssize_t i0 = (Py_ssize_t)floor((amin - margin - g0a) / cell), i1 = (Py_ssize_t)floor((amax + margin - g0a) / cell);
    Py_ssize_t j0 = (Py_ssize_t)floor((bmin - margin - g0b) / cell), j1 = (Py_ssize_t)floor((bmax + margin - g0b) / cell);
    i0 = i0 < 0 ? 0 : i0; j0 = j0 < 0 ? 0 : j0;
    i1 = i1 >= na ? na - 1 : i1; j1 = j1 >= nb ? nb - 1 : j1;
    const double orient = ((x[2] + x[5]) + x[8]) >= 0.0 ? 1.0 : -1.0;  /* sum f = twice the area */
    double al[3], be[3], ga[3], far[3];  /* beyond the edge line by more than the margin */
    for (int e = 0; e < 3; e++) {
        al[e] = orient * x[3 * e];
        be[e] = orient * x[3 * e + 1];
        ga[e] = orient * x[3 * e + 2];
        far[e] = -margin * sqrt(al[e] * al[e] + be[e] * be[e]);
    }
    int64_t total = 0;
    for (Py_ssize_t j = j0; j <= j1; j++) {
        /* the cells [x0, x0 + cell] of this row beyond an edge line: where the edge function's largest value
         * over the cell, yt + max(al x0, al (x0 + cell)), is below far; as a range of i from each edge
         * (AXIS_SLACK wider on each side than the division says: the rounding keeps cells in) */
        const double y0 = g0b + (double)j * cell, y1 = y0 + cell;
        Py_ssize_t lo = i0, hi = i1;
        for (int e = 0; e < 3; e++) {
            const double yt = ga[e] + HI_(be[e] * y0, be[e] * y1);
            if (al[e] > 0.0) {  /* out where al (x0 + cell) < far - yt */
                const double ib = ((far[e] - yt) / al[e] - cell - g0a) / cell - AXIS_SLACK;
                if (ib > (double)lo)
                    lo = ib >= (double)hi + 1.0 ? hi + 1 : (Py_ssize_t)ceil(ib);
            } else if (al[e] < 0.0) {  /* out where al x0 < far - yt, x0 > (far - yt) / al */
                const double ib = ((far[e] - yt) / al[e] - g0a) / cell + AXIS_SLACK;
                if (ib < (double)hi)
                    hi = ib <= (double)lo - 1.0 ? lo - 1 : (Py_ssize_t)floor(ib);
            } else if (yt < far[e]) {
                hi = lo - 1;
            }
        }
        for (Py_ssize_t k = lo; k <= hi; k++) {
            const Py_ssize_t c = j * na + k;
            if (pass == 0)
                cs[c + 1]++;
            else
                ct[cursor[c]++] = (int32_t)i;
        }
        total += hi >= lo ? hi - lo + 1 : 0;
    }
    return total;
}

static PyObject *axis_grid(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer vb, fb, pb;
    if (!PyArg_ParseTuple(args, "y*y*y*", &vb, &fb, &pb))
        return NULL;
    PyObject *result = NULL, *tab_b = NULL, *start_b = NULL, *tri_b = NULL, *bad_b = NULL;
    int32_t *cursor = NULL;
    const Py_ssize_t V = vb.len / 24, F = fb.len / 24;
    if (pb.len != 16 * 8 || vb.len != V * 24 || fb.len != F * 24 || F >= ((Py_ssize_t)1 << 31)) {
        PyErr_SetString(PyExc_ValueError, "axis_grid: bad shapes");
        goto done;
    }
    {
        const double *p = (const double *)pb.buf;
        AxisPrep P = {(const double *)vb.buf, (const int64_t *)fb.buf, (int)p[0], (int)p[1], (int)p[2], p[3], p[4],
                      p[5], p[6], p[7], p[8], p[9], p[10], (int)p[11]};
        const double lo_a = p[12], lo_b = p[13], hi_a = p[14], hi_b = p[15];
        if (P.axis < 0 || P.axis > 2 || P.la < 0 || P.la > 2 || P.lb < 0 || P.lb > 2 || !(P.cell > 0.0)
            || P.nsteps < 1 || P.nsteps > 30 || !(hi_a >= lo_a) || !(hi_b >= lo_b)) {
            PyErr_SetString(PyExc_ValueError, "axis_grid: bad parameters");
            goto done;
        }
        for (Py_ssize_t k = 0; k < 3 * F; k++)
            if (P.fc[k] < 0 || P.fc[k] >= V) {
                PyErr_SetString(PyExc_ValueError, "axis_grid: a face's corner lies outside the vertices");
                goto done;
            }
        tab_b = PyBytes_FromStringAndSize(NULL, F * 16 * 8);
        if (tab_b == NULL)
            goto done;
        double *tab = (double *)PyBytes_AS_STRING(tab_b);
        Py_ssize_t nbad = 0;
        double mmax = 0.0;
        Py_BEGIN_ALLOW_THREADS  /* the arithmetic without the GIL: a helper thread may build while others run */
        for (Py_ssize_t i = 0; i < F; i++) {
            const int st = axis_row(&P, i, tab + 16 * i);
            nbad += st == 2;
            if (st == 1)
                mmax = HI_(mmax, tab[16 * i + 14]);
        }
        Py_END_ALLOW_THREADS
        bad_b = PyBytes_FromStringAndSize(NULL, nbad * 64);
        if (bad_b == NULL)
            goto done;
        double *bad = (double *)PyBytes_AS_STRING(bad_b);
        for (Py_ssize_t i = 0, k = 0; i < F; i++)
            if (tab[16 * i + 15] == 2.0) {  /* id, the corners' lateral coordinates, float64's own error */
                double *row = bad + 8 * k++;
                row[0] = (double)i;
                for (int v = 0; v < 3; v++) {
                    row[1 + 2 * v] = P.vs[3 * P.fc[3 * i + v] + P.la];
                    row[2 + 2 * v] = P.vs[3 * P.fc[3 * i + v] + P.lb];
                }
                row[7] = tab[16 * i + 14];
            }
        /* the grid: the corners' box grown by the largest margin and a cell */
        const double edge = mmax + P.cell, g0a = lo_a - edge, g0b = lo_b - edge;
        const double fa = ceil((hi_a + edge - g0a) / P.cell), fb_ = ceil((hi_b + edge - g0b) / P.cell);
        if (!(fa >= 1.0 && fb_ >= 1.0 && fa * fb_ < (double)((Py_ssize_t)1 << 28))) {
            PyErr_SetString(PyExc_ValueError, "axis_grid: too many cells");
            goto done;
        }
        const Py_ssize_t na = (Py_ssize_t)fa, nb = (Py_ssize_t)fb_, ncell = na * nb;
        start_b = PyBytes_FromStringAndSize(NULL, (ncell + 1) * 4);
        cursor = (int32_t *)malloc(sizeof(int32_t) * (size_t)ncell);
        if (start_b == NULL || cursor == NULL) {
            if (!PyErr_Occurred())
                PyErr_NoMemory();
            goto done;
        }
        int32_t *cs = (int32_t *)PyBytes_AS_STRING(start_b), *ct = NULL;
        memset(cs, 0, (size_t)(ncell + 1) * 4);
        for (int pass = 0; pass < 2; pass++) {  /* count, then fill */
            if (pass == 1) {
                for (Py_ssize_t c = 0; c < ncell; c++)
                    cs[c + 1] += cs[c];
                tri_b = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)cs[ncell] * 4);
                if (tri_b == NULL)
                    goto done;
                ct = (int32_t *)PyBytes_AS_STRING(tri_b);
                memcpy(cursor, cs, sizeof(int32_t) * (size_t)ncell);
            }
            int64_t total = 0;
            Py_BEGIN_ALLOW_THREADS
            for (Py_ssize_t i = 0; i < F; i++)
                if (tab[16 * i + 15] == 1.0)
                    total += axis_cells(&P, i, tab + 16 * i, g0a, g0b, na, nb, pass, cs, cursor, ct);
            Py_END_ALLOW_THREADS
            if (pass == 0 && total >= ((int64_t)1 << 30)) {
                PyErr_SetString(PyExc_ValueError, "axis_grid: too many cell entries");
                goto done;
            }
        }
        result = Py_BuildValue("(OOOOddnn)", tab_b, start_b, tri_b, bad_b, g0a, g0b, na, nb);
    }
done:
    free(cursor);
    Py_XDECREF(tab_b);
    Py_XDECREF(start_b);
    Py_XDECREF(tri_b);
    Py_XDECREF(bad_b);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&fb);
    PyBuffer_Release(&pb);
    return result;
}
#undef LO_
#undef HI_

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

/* nearest_2d(pts, q, out, gap) -> how many queries are left undecided
 * For each query q[r] (n, 2 float64), the index of the nearest of the m points pts (m, 2 float64) by
 * (dx * dx + dy * dy), into out (n int64) where it is certain to be scipy's cKDTree.query answer: the
 * nearest is unique, every other point's squared distance more than (1 + gap) times its own (a tie, or a
 * near-tie within rounding, is cKDTree's to break: out[r] = -1, counted).  A bucket grid of the points
 * (about two a cell) is searched ring by ring until the ring's lower bound passes the band.  Non-finite
 * queries or points, or points spanning no area, leave every query to cKDTree.  Reference: scipy's
 * cKDTree(pts).query(q)[1], as region.PlaneChart._project_parametric seeds its Newton inversion. */
static PyObject *nearest_2d(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer pb, qb, ob;
    double gap;
    if (!PyArg_ParseTuple(args, "y*y*w*d", &pb, &qb, &ob, &gap))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = pb.len / 16, n = qb.len / 16;
    Py_ssize_t undecided = 0;
    int64_t *cell_start = NULL, *cell_pt = NULL;
    if (check_buf("nearest_2d", "out", &ob, n, 8))
        goto done;
    {
        const double *p = (const double *)pb.buf, *q = (const double *)qb.buf;
        int64_t *out = (int64_t *)ob.buf;
        double lx = INFINITY, ly = INFINITY, hx = -INFINITY, hy = -INFINITY;
        int finite = m > 0;
        for (Py_ssize_t i = 0; i < m && finite; i++) {
            const double x = p[2 * i], y = p[2 * i + 1];
            if (!isfinite(x) || !isfinite(y))
                finite = 0;
            lx = x < lx ? x : lx;
            hx = x > hx ? x : hx;
            ly = y < ly ? y : ly;
            hy = y > hy ? y : hy;
        }
        const double wx = hx - lx, wy = hy - ly;
        if (!finite || !(wx > 0.0) || !(wy > 0.0)) {
            for (Py_ssize_t r = 0; r < n; r++)
                out[r] = -1;
            result = PyLong_FromSsize_t(n);
            goto done;
        }
        double h = sqrt(wx * wy / (0.5 * (double)m)); /* about two points a cell */
        if (!(h > 0.0) || !isfinite(h))
            h = wx > wy ? wx : wy;
        const double fx_cells = ceil(wx / h), fy_cells = ceil(wy / h); /* clamped before any conversion */
        Py_ssize_t nx = fx_cells >= 4096.0 ? 4096 : (fx_cells >= 1.0 ? (Py_ssize_t)fx_cells : 1);
        Py_ssize_t ny = fy_cells >= 4096.0 ? 4096 : (fy_cells >= 1.0 ? (Py_ssize_t)fy_cells : 1);
        const double hxc = wx / (double)nx, hyc = wy / (double)ny, hmin = hxc < hyc ? hxc : hyc;
        cell_start = (int64_t *)calloc((size_t)(nx * ny + 1), sizeof(int64_t));
        cell_pt = (int64_t *)malloc((size_t)m * sizeof(int64_t));
        if (cell_start == NULL || cell_pt == NULL) {
            PyErr_NoMemory();
            goto done;
        }
        Py_BEGIN_ALLOW_THREADS
        /* counting sort of the points by cell */
        for (Py_ssize_t i = 0; i < m; i++) {
            Py_ssize_t cx = (Py_ssize_t)((p[2 * i] - lx) / hxc), cy = (Py_ssize_t)((p[2 * i + 1] - ly) / hyc);
            cx = cx < 0 ? 0 : (cx >= nx ? nx - 1 : cx);
            cy = cy < 0 ? 0 : (cy >= ny ? ny - 1 : cy);
            cell_start[cy * nx + cx + 1]++;
        }
        for (Py_ssize_t c = 0; c < nx * ny; c++)
            cell_start[c + 1] += cell_start[c];
        {
            int64_t *fill = (int64_t *)malloc((size_t)(nx * ny) * sizeof(int64_t));
            if (fill != NULL) {
                memcpy(fill, cell_start, (size_t)(nx * ny) * sizeof(int64_t));
                for (Py_ssize_t i = 0; i < m; i++) {
                    Py_ssize_t cx = (Py_ssize_t)((p[2 * i] - lx) / hxc), cy = (Py_ssize_t)((p[2 * i + 1] - ly) / hyc);
                    cx = cx < 0 ? 0 : (cx >= nx ? nx - 1 : cx);
                    cy = cy < 0 ? 0 : (cy >= ny ? ny - 1 : cy);
                    cell_pt[fill[cy * nx + cx]++] = (int64_t)i;
                }
                free(fill);
            } else {
                nx = 0; /* no memory: every query undecided */
            }
        }
        const Py_ssize_t rmax = nx > ny ? nx : ny;
        for (Py_ssize_t r = 0; r < n; r++) {
            const double x = q[2 * r], y = q[2 * r + 1];
            if (nx == 0 || !isfinite(x) || !isfinite(y)) {
                out[r] = -1;
                undecided++;
                continue;
            }
            double fx = (x - lx) / hxc, fy = (y - ly) / hyc;
            fx = fx < 0.0 ? 0.0 : (fx > (double)(nx - 1) ? (double)(nx - 1) : fx);
            fy = fy < 0.0 ? 0.0 : (fy > (double)(ny - 1) ? (double)(ny - 1) : fy);
            const Py_ssize_t cx = (Py_ssize_t)fx, cy = (Py_ssize_t)fy;
            double best = INFINITY, second = INFINITY;
            int64_t ibest = -1;
            for (Py_ssize_t ring = 0; ring <= rmax; ring++) {
                const Py_ssize_t y0 = cy - ring, y1 = cy + ring, x0 = cx - ring, x1 = cx + ring;
                for (Py_ssize_t gy = y0 < 0 ? 0 : y0; gy <= (y1 >= ny ? ny - 1 : y1); gy++) {
                    const int edge_row = (gy == y0 || gy == y1);
                    const Py_ssize_t ga = x0 < 0 ? 0 : x0, gb = x1 >= nx ? nx - 1 : x1;
                    for (Py_ssize_t gx = ga; gx <= gb; gx++) {
                        if (!edge_row && gx != x0 && gx != x1) { /* inside the ring: seen before */
                            if (x1 > gb)
                                break;
                            gx = x1 - 1;
                            continue;
                        }
                        const Py_ssize_t c = gy * nx + gx;
                        for (int64_t k = cell_start[c]; k < cell_start[c + 1]; k++) {
                            const int64_t i = cell_pt[k];
                            const double dx = x - p[2 * i], dy = y - p[2 * i + 1];
                            const double d = dx * dx + dy * dy;
                            if (d < best) {
                                second = best;
                                best = d;
                                ibest = i;
                            } else if (d < second) {
                                second = d;
                            }
                        }
                    }
                }
                /* every point not yet seen is at least ring * hmin away (less a hair for the cell rounding) */
                const double lb = ((double)ring - 1e-6) * hmin;
                if (ibest >= 0 && lb * lb > best * (1.0 + gap))
                    break;
            }
            if (ibest >= 0 && second > best * (1.0 + gap) && second > best) {
                out[r] = ibest;
            } else {
                out[r] = -1;
                undecided++;
            }
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t(undecided);
    }
done:
    free(cell_start);
    free(cell_pt);
    PyBuffer_Release(&pb);
    PyBuffer_Release(&qb);
    PyBuffer_Release(&ob);
    return result;
}

/* the knot interval of x as scipy's _find_interval and bspline._interval: ell in [k, n - 1] (k outside/NaN) */
static inline Py_ssize_t bs_interval(const double *t, Py_ssize_t nt, int k, double x, int *inside) {
    const Py_ssize_t n = nt - k - 1;
    *inside = (x >= t[k]) && (x <= t[n]);
    if (!*inside)
        return k;
    /* numpy.searchsorted(t, x, side="right") - 1: the last index with t[i] <= x */
    Py_ssize_t lo = 0, hi = nt;
    while (lo < hi) {
        const Py_ssize_t mid = lo + (hi - lo) / 2;
        if (t[mid] <= x)
            lo = mid + 1;
        else
            hi = mid;
    }
    Py_ssize_t ell = lo - 1;
    if (ell < k)
        ell = k;
    if (ell > n - 1)
        ell = n - 1;
    return ell;
}

/* one standard de Boor iteration j (bspline._standard_step): h (j + 1) from hh (j) */
static inline void bs_standard_step(const double *t, double x, Py_ssize_t ell, int j, const double *hh, double *h) {
    for (int i = 0; i <= j; i++)
        h[i] = 0.0;
    for (int n = 1; n <= j; n++) {
        const double xb = t[ell + n], xa = t[ell + n - j];
        if (xb == xa) {
            h[n] = 0.0;
            continue;
        }
        const double w = hh[n - 1] / (xb - xa);
        h[n - 1] = h[n - 1] + w * (xb - x);
        h[n] = w * (x - xa);
    }
}

#define BS_MAXK 30

/* the k + 1 basis values and first derivatives at x (bspline._basis_pair) */
static void bs_basis_pair(const double *t, double x, int k, Py_ssize_t ell, double *val, double *der) {
    double h[BS_MAXK + 1], tmp[BS_MAXK + 1];
    h[0] = 1.0;
    for (int j = 1; j < k; j++) {
        bs_standard_step(t, x, ell, j, h, tmp);
        memcpy(h, tmp, (size_t)(j + 1) * sizeof(double));
    }
    if (k == 0) {
        val[0] = h[0];
        der[0] = 0.0;
        return;
    }
    bs_standard_step(t, x, ell, k, h, val);
    der[0] = 0.0;
    for (int i = 1; i < k; i++)
        der[i] = h[i];
    der[k] = 0.0;
    for (int n = 1; n <= k; n++) {
        const double xb = t[ell + n], xa = t[ell + n - k];
        if (xb == xa) {
            der[1] = 0.0; /* sic: scipy's derivative recursion zeroes h[m], m = 1 */
            continue;
        }
        const double w1 = (double)k * h[n - 1] / (xb - xa);
        der[n - 1] = der[n - 1] - w1;
        der[n] = w1;
    }
}

/* bspline3(xi, tu, tv, ku, kv, nv, ct, out, out_u, out_v) -> None
 * The value and both first partials of a tensor B-spline at the parameters xi (n, 2) into out, out_u,
 * out_v (n, C): reference bspline._evaluate3_numpy (scipy NdBSpline's arithmetic), the same operations in
 * the same order per point; NaN rows where a parameter is outside its knot domain or NaN. ct: the (C, nu nv)
 * transposed coefficients. */
static PyObject *bspline3(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer xb, tub, tvb, ctb, ob, oub, ovb;
    int ku, kv;
    Py_ssize_t nv;
    if (!PyArg_ParseTuple(args, "y*y*y*iiny*w*w*w*", &xb, &tub, &tvb, &ku, &kv, &nv, &ctb, &ob, &oub, &ovb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = xb.len / 16, ntu = tub.len / 8, ntv = tvb.len / 8;
    const Py_ssize_t nu = ntu - ku - 1, ncoef = nu * nv;
    const Py_ssize_t nc = ncoef > 0 ? ctb.len / 8 / ncoef : 0;
    if (ku < 0 || kv < 0 || ku > BS_MAXK || kv > BS_MAXK || nu < 1 || ntv - kv - 1 != nv || nc < 1 || nc > 16
        || ctb.len != nc * ncoef * 8 || check_buf("bspline3", "out", &ob, n * nc, 8)
        || check_buf("bspline3", "out_u", &oub, n * nc, 8) || check_buf("bspline3", "out_v", &ovb, n * nc, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "bspline3: knots, degrees and coefficients do not match");
        goto done;
    }
    {
        const double *xi = (const double *)xb.buf, *tu = (const double *)tub.buf, *tv = (const double *)tvb.buf;
        const double *ct = (const double *)ctb.buf;
        double *out = (double *)ob.buf, *out_u = (double *)oub.buf, *out_v = (double *)ovb.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n; r++) {
            const double x = xi[2 * r], y = xi[2 * r + 1];
            int in_u, in_v;
            const Py_ssize_t iu = bs_interval(tu, ntu, ku, x, &in_u), iv = bs_interval(tv, ntv, kv, y, &in_v);
            const double xs = in_u ? x : tu[ku], ys = in_v ? y : tv[kv];
            double bu[BS_MAXK + 1], bu1[BS_MAXK + 1], bv[BS_MAXK + 1], bv1[BS_MAXK + 1];
            bs_basis_pair(tu, xs, ku, iu, bu, bu1);
            bs_basis_pair(tv, ys, kv, iv, bv, bv1);
            double acc[3][16];
            for (Py_ssize_t c = 0; c < nc; c++)
                acc[0][c] = acc[1][c] = acc[2][c] = 0.0;
            for (int a = 0; a <= ku; a++) {
                const Py_ssize_t base = (iu - ku + a) * nv + iv - kv;
                for (int b = 0; b <= kv; b++) {
                    const double f0 = bu[a] * bv[b], f1 = bu1[a] * bv[b], f2 = bu[a] * bv1[b];
                    for (Py_ssize_t c = 0; c < nc; c++) {
                        const double g = ct[c * ncoef + base + b];
                        acc[0][c] = acc[0][c] + g * f0;
                        acc[1][c] = acc[1][c] + g * f1;
                        acc[2][c] = acc[2][c] + g * f2;
                    }
                }
            }
            const int bad = !(in_u && in_v);
            for (Py_ssize_t c = 0; c < nc; c++) {
                out[r * nc + c] = bad ? NAN : acc[0][c];
                out_u[r * nc + c] = bad ? NAN : acc[1][c];
                out_v[r * nc + c] = bad ? NAN : acc[2][c];
            }
        }
        Py_END_ALLOW_THREADS
        result = Py_None;
        Py_INCREF(result);
    }
done:
    PyBuffer_Release(&xb);
    PyBuffer_Release(&tub);
    PyBuffer_Release(&tvb);
    PyBuffer_Release(&ctb);
    PyBuffer_Release(&ob);
    PyBuffer_Release(&oub);
    PyBuffer_Release(&ovb);
    return result;
}

/* --- a NURBS surface's points, partials and unit normals ----------------------------------------------- */

/* nurbs_rational(h, hu, hv, du, dv, s, su, sv) -> 0, or 1 where a value is not finite
 * The homogeneous value and partials h, hu, hv (n, 4) of bspline3 divided through: s = h[:3] / w,
 * su = (hu[:3] - hu[3] s) / w * du, sv likewise with dv, into s, su, sv (n, 3): NurbsSurface.derivatives'
 * numpy arithmetic, element for element.  1 where any result is NaN or infinite (the caller's numpy path then
 * names the point). */
static PyObject *nurbs_rational(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer hb, hub, hvb, sb, sub, svb;
    double du, dv;
    if (!PyArg_ParseTuple(args, "y*y*y*ddw*w*w*", &hb, &hub, &hvb, &du, &dv, &sb, &sub, &svb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = hb.len / 32;
    if (hb.len != n * 32 || check_buf("nurbs_rational", "hu", &hub, n * 4, 8)
        || check_buf("nurbs_rational", "hv", &hvb, n * 4, 8) || check_buf("nurbs_rational", "s", &sb, n * 3, 8)
        || check_buf("nurbs_rational", "su", &sub, n * 3, 8) || check_buf("nurbs_rational", "sv", &svb, n * 3, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "nurbs_rational: h must be (n, 4) float64");
        goto done;
    }
    {
        const double *h = (const double *)hb.buf, *hu = (const double *)hub.buf, *hv = (const double *)hvb.buf;
        double *s = (double *)sb.buf, *su = (double *)sub.buf, *sv = (double *)svb.buf;
        int bad = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n; r++) {
            const double w = h[4 * r + 3], wu = hu[4 * r + 3], wv = hv[4 * r + 3];
            for (int c = 0; c < 3; c++) {
                const double sc = h[4 * r + c] / w;
                const double a = (hu[4 * r + c] - wu * sc) / w * du;
                const double b = (hv[4 * r + c] - wv * sc) / w * dv;
                s[3 * r + c] = sc;
                su[3 * r + c] = a;
                sv[3 * r + c] = b;
                bad |= !(isfinite(sc) && isfinite(a) && isfinite(b));
            }
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromLong(bad);
    }
done:
    PyBuffer_Release(&hb);
    PyBuffer_Release(&hub);
    PyBuffer_Release(&hvb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&sub);
    PyBuffer_Release(&svb);
    return result;
}

/* unit_normals(pts, su, sv, normal_rel, angle_rad, sign, out, bad) -> the number of bad rows
 * NurbsSurface.evaluate's normals, element for element: m = S_u x S_v (numpy.cross), |m| and |p| as
 * numpy.linalg.norm (sqrt((x^2 + y^2) + z^2)); a row is bad where |m| < normal_rel (1 + |p|)^2, or where
 * nurbs._parallel holds (not |m| > angle_rad sqrt(|S_u|^2 |S_v|^2), or not |m| > 0); the others take
 * out = (sign m) / |m|.  bad (n,) uint8 marks the bad rows (their out rows are left alone: the caller nudges
 * them with numpy). */
static PyObject *unit_normals(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer pb, sub, svb, ob, bb;
    double normal_rel, angle_rad, sign;
    if (!PyArg_ParseTuple(args, "y*y*y*dddw*w*", &pb, &sub, &svb, &normal_rel, &angle_rad, &sign, &ob, &bb))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = pb.len / 24;
    if (pb.len != n * 24 || check_buf("unit_normals", "su", &sub, n * 3, 8)
        || check_buf("unit_normals", "sv", &svb, n * 3, 8) || check_buf("unit_normals", "out", &ob, n * 3, 8)
        || check_buf("unit_normals", "bad", &bb, n, 1)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "unit_normals: pts must be (n, 3) float64");
        goto done;
    }
    {
        const double *p = (const double *)pb.buf, *a = (const double *)sub.buf, *b = (const double *)svb.buf;
        double *out = (double *)ob.buf;
        unsigned char *badv = (unsigned char *)bb.buf;
        Py_ssize_t nbad = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n; r++) {
            const double *x = a + 3 * r, *y = b + 3 * r, *q = p + 3 * r;
            const double m0 = x[1] * y[2] - x[2] * y[1];
            const double m1 = x[2] * y[0] - x[0] * y[2];
            const double m2 = x[0] * y[1] - x[1] * y[0];
            const double norm = sqrt((m0 * m0 + m1 * m1) + m2 * m2);
            const double pn = 1.0 + sqrt((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]);
            const double a2 = (x[0] * x[0] + x[1] * x[1]) + x[2] * x[2];
            const double b2 = (y[0] * y[0] + y[1] * y[1]) + y[2] * y[2];
            const int bad = (norm < normal_rel * (pn * pn)) || !(norm > angle_rad * sqrt(a2 * b2)) || !(norm > 0.0);
            badv[r] = (unsigned char)bad;
            if (bad) {
                nbad++;
                continue;
            }
            out[3 * r] = sign * m0 / norm;
            out[3 * r + 1] = sign * m1 / norm;
            out[3 * r + 2] = sign * m2 / norm;
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t(nbad);
    }
done:
    PyBuffer_Release(&pb);
    PyBuffer_Release(&sub);
    PyBuffer_Release(&svb);
    PyBuffer_Release(&ob);
    PyBuffer_Release(&bb);
    return result;
}

/* --- the nearest part point: a k-d tree's exact query ------------------------------------------------------ */

/* nearest_dist(pts, dims, boxes, leaf, q, bound, out) -> None
 * For each query point q (n, 3), the distance to the nearest of the tree's points pts (m, 3, in the tree's
 * order: kinematics.reach._KdTree), sqrt((d0^2 + d1^2) + d2^2) with d = q - p as scipy's cKDTree computes it
 * (its exact query, eps = 0), or +inf where none is nearer than `bound`.  Node k (root 0, children 2k + 1 and
 * 2k + 2) covers rows [lo, hi) of pts, split at mid = lo + (hi - lo) / 2 (dims[k] >= 0), or is a leaf
 * (dims[k] < 0, or at most `leaf` rows); boxes[k] (6: the rows' lowest x y z, then their highest) bounds its
 * rows.  A node is skipped only where the squared distance to its box, summed as a point's is, is at least
 * the best squared distance so far: no point in it can be nearer, rounding included (|fl(a - b)| grows with
 * |a - b|, and the rounded sums with their terms), so the answer is the exact minimum. */
static inline double box_d2(const double *bx, double q0, double q1, double q2) {
    const double q[3] = {q0, q1, q2};
    double acc = 0.0;
    for (int k = 0; k < 3; k++) {
        double g = 0.0;
        if (q[k] < bx[k])
            g = bx[k] - q[k];
        else if (q[k] > bx[3 + k])
            g = q[k] - bx[3 + k];
        acc = acc + g * g;
    }
    return acc;
}

#define NN_STACK 256

static PyObject *nearest_dist(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer pb, db, bb, qb, ob;
    Py_ssize_t leaf;
    double bound;
    if (!PyArg_ParseTuple(args, "y*y*y*ny*dw*", &pb, &db, &bb, &leaf, &qb, &bound, &ob))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t m = pb.len / 24, n = qb.len / 24, nodes = db.len / 8;
    if (pb.len != m * 24 || qb.len != n * 24 || bb.len != nodes * 48 || leaf < 1 || nodes < 1
        || check_buf("nearest_dist", "out", &ob, n, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "nearest_dist: pts and q must be (., 3) float64, boxes (nodes, 6)");
        goto done;
    }
    {
        const double *P = (const double *)pb.buf, *Q = (const double *)qb.buf, *B = (const double *)bb.buf;
        const int64_t *D = (const int64_t *)db.buf;
        double *out = (double *)ob.buf;
        const double b2 = bound * bound;
        Py_ssize_t last = -1;  /* the previous query's nearest point: the next one's first candidate */
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n; r++) {
            const double q0 = Q[3 * r], q1 = Q[3 * r + 1], q2 = Q[3 * r + 2];
            double best = b2;  /* squared; nothing at or beyond the bound is wanted */
            int found = 0;
            if (last >= 0) {  /* a point's own distance: a bound the search can only lower (queries in a row
                               * along a link are near each other, and so are their nearest points) */
                const double d0 = q0 - P[3 * last], d1 = q1 - P[3 * last + 1], d2 = q2 - P[3 * last + 2];
                const double dd = ((0.0 + d0 * d0) + d1 * d1) + d2 * d2;
                if (dd < best) {
                    best = dd;
                    found = 1;
                }
            }
            Py_ssize_t sn[NN_STACK], slo[NN_STACK], shi[NN_STACK];
            int top = 0;
            sn[0] = 0; slo[0] = 0; shi[0] = m; top = 1;
            while (top > 0) {
                top--;
                const Py_ssize_t k = sn[top], lo = slo[top], hi = shi[top];
                if (k < nodes && box_d2(B + 6 * k, q0, q1, q2) >= best)
                    continue;
                if (hi - lo <= leaf || k >= nodes || D[k] < 0 || top + 2 > NN_STACK) {
                    for (Py_ssize_t i = lo; i < hi; i++) {
                        const double d0 = q0 - P[3 * i], d1 = q1 - P[3 * i + 1], d2 = q2 - P[3 * i + 2];
                        const double dd = ((0.0 + d0 * d0) + d1 * d1) + d2 * d2;
                        if (dd < best) {
                            best = dd;
                            found = 1;
                            last = i;
                        }
                    }
                    continue;
                }
                const Py_ssize_t mid = lo + (hi - lo) / 2, a = 2 * k + 1, c = 2 * k + 2;
                const double ga = a < nodes ? box_d2(B + 6 * a, q0, q1, q2) : 0.0;
                const double gc = c < nodes ? box_d2(B + 6 * c, q0, q1, q2) : 0.0;
                if (ga <= gc) {  /* the nearer child popped first */
                    sn[top] = c; slo[top] = mid; shi[top] = hi; top++;
                    sn[top] = a; slo[top] = lo; shi[top] = mid; top++;
                } else {
                    sn[top] = a; slo[top] = lo; shi[top] = mid; top++;
                    sn[top] = c; slo[top] = mid; shi[top] = hi; top++;
                }
            }
            out[r] = found ? sqrt(best) : INFINITY;
        }
        Py_END_ALLOW_THREADS
        result = Py_None;
        Py_INCREF(result);
    }
done:
    PyBuffer_Release(&pb);
    PyBuffer_Release(&db);
    PyBuffer_Release(&bb);
    PyBuffer_Release(&qb);
    PyBuffer_Release(&ob);
    return result;
}

/* --- rotation vectors of unit quaternions, as scipy's Rotation.as_rotvec -------------------------------- */

/* quat_rotvec(q, out) -> None
 * The rotation vectors (n, 3) [rad] of the unit quaternions q (n, 4, scalar last: x y z w), as scipy's
 * Rotation.as_rotvec computes them (its compiled backend, with the C library's atan2 and sin: the same
 * bits, tests/test_perf_plan9.py): the quaternion made canonical (w > 0, or the first non-zero of w, x, y, z
 * positive), angle = 2 atan2(|xyz|, w) with |xyz| = sqrt((x^2 + y^2) + z^2), scale angle / sin(angle / 2), or
 * 2 + a^2 / 12 + 7 a^4 / 2880 for an angle of at most 1e-3, times x y z.  The one place this module calls
 * the C library's transcendental functions (scipy's values are those). */
static PyObject *quat_rotvec(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer qb, ob;
    if (!PyArg_ParseTuple(args, "y*w*", &qb, &ob))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = qb.len / 32;
    if (qb.len != n * 32 || check_buf("quat_rotvec", "out", &ob, n * 3, 8)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "quat_rotvec: q must be (n, 4) float64");
        goto done;
    }
    {
        const double *Q = (const double *)qb.buf;
        double *out = (double *)ob.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t r = 0; r < n; r++) {
            double x = Q[4 * r], y = Q[4 * r + 1], z = Q[4 * r + 2], w = Q[4 * r + 3];
            int flip = w < 0.0;
            if (w == 0.0) {
                flip = flip || x < 0.0;
                if (x == 0.0) {
                    flip = flip || y < 0.0;
                    if (y == 0.0)
                        flip = flip || z < 0.0;
                }
            }
            if (flip) {
                x = -x; y = -y; z = -z; w = -w;
            }
            const double norm = sqrt((x * x + y * y) + z * z);
            const double angle = 2.0 * atan2(norm, w);
            double scale;
            if (angle <= 1e-3) {
                const double a2 = angle * angle;
                scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0;
            } else {
                scale = angle / sin(angle / 2.0);
            }
            out[3 * r] = scale * x;
            out[3 * r + 1] = scale * y;
            out[3 * r + 2] = scale * z;
        }
        Py_END_ALLOW_THREADS
        result = Py_None;
        Py_INCREF(result);
    }
done:
    PyBuffer_Release(&qb);
    PyBuffer_Release(&ob);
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
    {"axis_cast", axis_cast, METH_VARARGS,
     "axis_cast(tab, cell_start, cell_tri, bad, grid, o, origin, scale, axes, start, stop, out) -> uncertain rays"},
    {"bspline3", bspline3, METH_VARARGS, "bspline3(xi, tu, tv, ku, kv, nv, ct, out, out_u, out_v) -> None"},
    {"nearest_2d", nearest_2d, METH_VARARGS, "nearest_2d(pts, q, out, gap) -> queries left to cKDTree (out -1)"},
    {"nurbs_rational", nurbs_rational, METH_VARARGS, "nurbs_rational(h, hu, hv, du, dv, s, su, sv) -> 0, or 1 (not finite)"},
    {"unit_normals", unit_normals, METH_VARARGS,
     "unit_normals(pts, su, sv, normal_rel, angle_rad, sign, out, bad) -> the number of bad rows"},
    {"nearest_dist", nearest_dist, METH_VARARGS,
     "nearest_dist(pts, dims, boxes, leaf, q, bound, out) -> None (the exact nearest distances, inf beyond bound)"},
    {"quat_rotvec", quat_rotvec, METH_VARARGS, "quat_rotvec(q, out) -> None (scipy's Rotation.as_rotvec, the same bits)"},
    {"axis_grid", axis_grid, METH_VARARGS,
     "axis_grid(vs, faces, p) -> (tab, cell_start, cell_tri, bad, g0a, g0b, na, nb)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastgeom",
                                    "Compiled per-point plan stages (optional; the numpy code is the reference).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastgeom(void) { return PyModule_Create(&module); }
