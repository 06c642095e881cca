/* finplan._fastfmt: the text of finplan's large files, written and read by compiled loops.
 *
 * An optional speed-up (setup.py builds it where a C compiler is found).  Each function has a Python
 * reference that stays the fallback where this module was not built, and the tests compare the two
 * byte for byte (tests/test_perf_path3.py, test_perf_path5.py).  Every loop runs with the GIL released, so callers may
 * run several at once on threads.
 *
 *   format_rows   rows of float64/int64 columns as CSV or JSON rows: '%.<d>f' % x (NaN the empty
 *                 field), str(v) for int64, or repr(numpy.round(x, d) + 0.0) (style 1); reference:
 *                 finplan.program.fixedfmt.fixed_column / int_block / repr_column through join_rows.
 *   format_words  G-code G1 lines: letters, values as '%.<d>f' ('nan', no '-' on a rounded zero) and
 *                 per-row leads and tails from small tables; reference: gcode._move_lines.
 *   scan_numbers  the number after each G-code word's letter; reference: gcode_read._scan_chunk.
 *   parse_csv_numbers  the numbers of a plain trajectory CSV; reference: pandas.read_csv.
 *   move_words    per line of a G-code text, the last X Y Z F word and modal G code the limits gate
 *                 reads (count_lines: its lines); reference: gcode_read._line_words.
 *
 * A formatting call fills a caller's buffer and starts a row only while the buffer has room for its
 * longest possible text, so it may stop early: the returned next row says where to go on.
 *
 * How the digits are exact.  For a finite x, p = |x| 10^d is one correctly rounded product
 * (10^d is exact for d <= 22), within half an ulp of the exact product.  While p < 2^52, q = rint(p)
 * is the correctly rounded integer of the exact product unless p's fraction lies within one ulp of
 * a half; those values, and values with p >= 2^52 or not finite, are written by the C library's
 * snprintf("%.*f"), which is exact (glibc converts the binary value in full precision and rounds
 * half to even, as Python's own formatter does).  A negative sign is kept on values that round to
 * zero ("-0.000000"), as Python writes them.  Numbers read back are m / 10^k with m of at most 15
 * digits: one correctly rounded division, the float Python's float() reads from the same text.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define MAX_COLUMNS 256
#define MAX_DECIMALS 22
/* the longest text of one value: '-', 309 integer digits, '.', 22 decimals (and room to spare) */
#define MAX_VALUE_BYTES 352

static const double P10[MAX_DECIMALS + 1] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

static char DIGIT_PAIRS[200];

static void init_pairs(void) {
    for (int i = 0; i < 100; i++) {
        DIGIT_PAIRS[2 * i] = (char)('0' + i / 10);
        DIGIT_PAIRS[2 * i + 1] = (char)('0' + i % 10);
    }
}

/* the digits of v < 10^4 written in place (no leading zeros; "0" for 0); returns the count */
static inline int put_small(char *dst, uint32_t v) {
    if (v < 10) {
        dst[0] = (char)('0' + v);
        return 1;
    }
    if (v < 100) {
        memcpy(dst, DIGIT_PAIRS + 2 * v, 2);
        return 2;
    }
    uint32_t hi = v / 100, lo = v - 100 * hi;
    if (v < 1000) {
        dst[0] = (char)('0' + hi);
        memcpy(dst + 1, DIGIT_PAIRS + 2 * lo, 2);
        return 3;
    }
    memcpy(dst, DIGIT_PAIRS + 2 * hi, 2);
    memcpy(dst + 2, DIGIT_PAIRS + 2 * lo, 2);
    return 4;
}

/* the decimal digits of u (no leading zeros; "0" for 0) at dst; returns the count */
static inline int put_uint(char *dst, uint64_t u) {
    if (u < 10000)
        return put_small(dst, (uint32_t)u);
    char tmp[24];
    int n = 0;
    while (u >= 100) {
        unsigned r = (unsigned)(u % 100);
        u /= 100;
        tmp[22 - n] = DIGIT_PAIRS[2 * r + 1];
        tmp[21 - n] = DIGIT_PAIRS[2 * r];
        n += 2;
    }
    if (u >= 10) {
        tmp[22 - n] = DIGIT_PAIRS[2 * u + 1];
        tmp[21 - n] = DIGIT_PAIRS[2 * u];
        n += 2;
    } else {
        tmp[22 - n] = (char)('0' + u);
        n += 1;
    }
    memcpy(dst, tmp + 23 - n, (size_t)n);
    return n;
}

/* exactly `width` digits of u, zero-filled on the left */
static inline void put_fixed_width(char *dst, uint64_t u, int width) {
    int i = width;
    while (i >= 2) {
        unsigned r = (unsigned)(u % 100);
        u /= 100;
        dst[i - 1] = DIGIT_PAIRS[2 * r + 1];
        dst[i - 2] = DIGIT_PAIRS[2 * r];
        i -= 2;
    }
    if (i == 1)
        dst[0] = (char)('0' + u % 10);
}

/* the next double above p >= 0 (finite), less p: numpy's spacing(p) */
static inline double spacing_up(double p) {
    uint64_t bits;
    double next;
    memcpy(&bits, &p, sizeof bits);
    bits += 1;
    memcpy(&next, &bits, sizeof next);
    return next - p;
}

/* exactly 6 digits of f < 10^6, zero-filled on the left, in 32-bit arithmetic */
static inline void put_six(char *dst, uint32_t f) {
    uint32_t a = f / 10000, r = f - 10000 * a;
    uint32_t b = r / 100, c = r - 100 * b;
    memcpy(dst, DIGIT_PAIRS + 2 * a, 2);
    memcpy(dst + 2, DIGIT_PAIRS + 2 * b, 2);
    memcpy(dst + 4, DIGIT_PAIRS + 2 * c, 2);
}

/* the digits of q = rint(|x| 10^d) as '<int>.<d digits>' (scale = 10^d); a constant scale lets
   the compiler turn the division into a multiplication */
static inline int put_scaled(char *dst, uint64_t u, uint64_t scale, int d) {
    const uint64_t ip = u / scale;
    int n = put_uint(dst, ip);
    dst[n++] = '.';
    put_fixed_width(dst + n, u - ip * scale, d);
    return n + d;
}

/* put_scaled for d = 6, the decimals of every trajectory column: the same text */
static inline int put_scaled6(char *dst, uint64_t u) {
    const uint64_t ip = u / 1000000u;
    int n = put_uint(dst, ip);
    dst[n++] = '.';
    put_six(dst + n, (uint32_t)(u - ip * 1000000u));
    return n + 6;
}

/* '%.<d>f' % x at dst (nothing for NaN); returns the bytes written */
static inline int put_fixed(char *dst, double x, int d, int exact) {
    if (x != x)
        return 0;
    double a = fabs(x);
    double p = a * P10[d];
    if (!exact && p < 4503599627370496.0) { /* 2^52: adding and taking 2^52 rounds to an integer, half to even */
        const double big = 4503599627370496.0;
        double q = (p + big) - big;
        double r = fabs(p - q);
        if (fabs(r - 0.5) > spacing_up(p)) {
            uint64_t u = (uint64_t)q;
            int n = 0;
            if (signbit(x))
                dst[n++] = '-';
            switch (d) {
            case 0: return n + put_uint(dst + n, u);
            case 6: return n + put_scaled6(dst + n, u);
            case 7: return n + put_scaled(dst + n, u, 10000000u, 7);
            case 8: return n + put_scaled(dst + n, u, 100000000u, 8);
            case 9: return n + put_scaled(dst + n, u, 1000000000u, 9);
            default: return n + put_scaled(dst + n, u, (uint64_t)P10[d], d);
            }
        }
    }
    return snprintf(dst, MAX_VALUE_BYTES, "%.*f", d, x);
}

static const uint64_t U10[20] = {1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull, 1000000ull, 10000000ull,
                                 100000000ull, 1000000000ull, 10000000000ull, 100000000000ull, 1000000000000ull,
                                 10000000000000ull, 100000000000000ull, 1000000000000000ull, 10000000000000000ull,
                                 100000000000000000ull, 1000000000000000000ull, 10000000000000000000ull};

/* repr(v) of v = numpy.round(x, d) + 0.0 (what json.dumps writes for it) at dst, or -1 where it needs Python
 * (x not finite, or |x| 10^d >= 2^52).  numpy rounds as rint(x 10^d) / 10^d; while q = |rint(x 10^d)| < 2^52
 * the double's spacing is below 10^-d, so repr's shortest round-trip text is q's digits with the point d
 * places from the right, trailing zeros dropped (one kept: "3.0"), and below 1e-4 the same digits in
 * exponent form ("1.2e-05"), as repr writes them. */
static inline int put_repr(char *dst, double x, int d) {
    double p = x * P10[d];
    double a = fabs(p);
    if (!(a < 4503599627370496.0))
        return -1;
    const double big = 4503599627370496.0;
    uint64_t u = (uint64_t)((a + big) - big);
    int n = 0;
    if (u == 0) {
        memcpy(dst, "0.0", 3);
        return 3;
    }
    if (p < 0)
        dst[n++] = '-';
    char digits[24];
    int nd = put_uint(digits, u);
    if (d > 4 && u < U10[d - 4]) { /* below 1e-4: d.ddde-XX */
        int keep = nd;
        while (keep > 1 && digits[keep - 1] == '0')
            keep--;
        dst[n++] = digits[0];
        if (keep > 1) {
            dst[n++] = '.';
            memcpy(dst + n, digits + 1, (size_t)(keep - 1));
            n += keep - 1;
        }
        int e = d - (nd - 1); /* the value is digits x 10^-(d - nd + 1) */
        dst[n++] = 'e';
        dst[n++] = '-';
        dst[n++] = (char)('0' + e / 10);
        dst[n++] = (char)('0' + e % 10);
        return n;
    }
    if (nd <= d) { /* 0.000ddd */
        dst[n++] = '0';
        dst[n++] = '.';
        memset(dst + n, '0', (size_t)(d - nd));
        n += d - nd;
        int keep = nd;
        while (keep > 1 && digits[keep - 1] == '0')
            keep--;
        memcpy(dst + n, digits, (size_t)keep);
        return n + keep;
    }
    memcpy(dst + n, digits, (size_t)(nd - d)); /* the integer part */
    n += nd - d;
    dst[n++] = '.';
    int keep = d;
    while (keep > 1 && digits[nd - d + keep - 1] == '0')
        keep--;
    if (d == 0) {
        dst[n++] = '0';
        return n;
    }
    memcpy(dst + n, digits + nd - d, (size_t)keep);
    return n + keep;
}

static inline int put_int(char *dst, int64_t v) {
    if (v < 0) {
        dst[0] = '-';
        return 1 + put_uint(dst + 1, (uint64_t)0 - (uint64_t)v);
    }
    return put_uint(dst, (uint64_t)v);
}

/* column i of `columns` as a 1-D buffer of 8-byte items, float64 (want_float) or int64, of at least `rows`
 * rows, into *view (*held set once it must be released); 0, or -1 with the error set */
static int column_view(const char *fn, PyObject *columns, Py_ssize_t i, int want_float, Py_ssize_t rows,
                       Py_buffer *view, int *held) {
    if (PyObject_GetBuffer(PyTuple_GET_ITEM(columns, i), view, PyBUF_STRIDES | PyBUF_FORMAT) < 0)
        return -1;
    *held = 1;
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    int ok = view->itemsize == 8 && f[1] == 0 && (want_float ? f[0] == 'd' : (f[0] == 'q' || f[0] == 'l'));
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: column %zd must be %s", fn, i, want_float ? "float64" : "int64");
        return -1;
    }
    if (view->ndim != 1 || view->shape[0] < rows) {
        PyErr_Format(PyExc_ValueError, "%s: column %zd must be 1-D with at least %zd rows", fn, i, rows);
        return -1;
    }
    return 0;
}

/* decimals[i] as an int in lo..MAX_DECIMALS; 0, or -1 with the error set */
static int decimals_at(const char *fn, PyObject *decimals, Py_ssize_t i, long lo, long *dec) {
    *dec = PyLong_AsLong(PyTuple_GET_ITEM(decimals, i));
    if (*dec == -1 && PyErr_Occurred())
        return -1;
    if (*dec < lo || *dec > MAX_DECIMALS) {
        PyErr_Format(PyExc_ValueError, "%s: decimals must be %ld..%d, got %ld", fn, lo, MAX_DECIMALS, *dec);
        return -1;
    }
    return 0;
}

static PyObject *format_rows(PyObject *Py_UNUSED(self), PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"out", "columns", "decimals", "tail", "start", "stop", "sep", "end", "lead", "exact",
                             "style", NULL};
    Py_buffer out;
    PyObject *columns, *decimals;
    Py_buffer tail;
    Py_buffer endb = {0}, leadb = {0};
    Py_ssize_t start, stop;
    int sep = ',', exact = 0, style = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "w*OOy*nn|Cy*y*pi", kwlist, &out, &columns, &decimals, &tail,
                                     &start, &stop, &sep, &endb, &leadb, &exact, &style))
        return NULL;
    const char *end_bytes = endb.buf ? (const char *)endb.buf : "\n";
    const Py_ssize_t end_len = endb.buf ? endb.len : 1;
    const char *lead_bytes = leadb.buf ? (const char *)leadb.buf : "";
    const Py_ssize_t lead_len = leadb.buf ? leadb.len : 0;
    Py_ssize_t failed_row = -1, failed_col = -1;
    PyObject *result = NULL;
    Py_buffer views[MAX_COLUMNS];
    int kinds[MAX_COLUMNS]; /* decimals >= 0: float64; -1: int64 */
    Py_ssize_t strides[MAX_COLUMNS];
    int nviews = 0;
    Py_ssize_t ncol = 0;
    if (!PyTuple_Check(columns) || !PyTuple_Check(decimals) || PyTuple_GET_SIZE(columns) != PyTuple_GET_SIZE(decimals)) {
        PyErr_SetString(PyExc_TypeError, "format_rows: columns and decimals must be tuples of one length");
        goto done;
    }
    ncol = PyTuple_GET_SIZE(columns);
    if (ncol < 1 || ncol > MAX_COLUMNS) {
        PyErr_Format(PyExc_ValueError, "format_rows: 1..%d columns, got %zd", MAX_COLUMNS, ncol);
        goto done;
    }
    if (sep < 1 || sep > 127) {
        PyErr_SetString(PyExc_ValueError, "format_rows: sep must be an ASCII character");
        goto done;
    }
    if (style != 0 && style != 1) {
        PyErr_SetString(PyExc_ValueError, "format_rows: style must be 0 (fixed) or 1 (repr of the rounded value)");
        goto done;
    }
    for (Py_ssize_t i = 0; i < ncol; i++) {
        long dec;
        int held = 0;
        if (decimals_at("format_rows", decimals, i, -1, &dec) < 0)
            goto done;
        int failed = column_view("format_rows", columns, i, dec >= 0, stop, &views[i], &held);
        nviews += held;
        if (failed)
            goto done;
        strides[i] = views[i].strides[0];
        kinds[i] = (int)dec;
    }
    if (start < 0 || stop < start) {
        PyErr_SetString(PyExc_ValueError, "format_rows: needs 0 <= start <= stop");
        goto done;
    }
    {
        const Py_ssize_t row_bound = ncol * (MAX_VALUE_BYTES + 1) + tail.len + 1 + lead_len + end_len;
        char *buf = (char *)out.buf;
        const Py_ssize_t cap = out.len;
        const char *tail_bytes = (const char *)tail.buf;
        const Py_ssize_t tail_len = tail.len;
        Py_ssize_t pos = 0, row = start;
        Py_BEGIN_ALLOW_THREADS
        for (; row < stop && cap - pos >= row_bound; row++) {
            const Py_ssize_t row_pos = pos;
            memcpy(buf + pos, lead_bytes, (size_t)lead_len);
            pos += lead_len;
            for (Py_ssize_t c = 0; c < ncol; c++) {
                const char *at = (const char *)views[c].buf + row * strides[c];
                if (kinds[c] < 0)
                    pos += put_int(buf + pos, *(const int64_t *)at);
                else if (style == 0)
                    pos += put_fixed(buf + pos, *(const double *)at, kinds[c], exact);
                else {
                    int k = put_repr(buf + pos, *(const double *)at, kinds[c]);
                    if (k < 0) {
                        failed_row = row;
                        failed_col = c;
                        break;
                    }
                    pos += k;
                }
                if (c + 1 < ncol || tail_len)
                    buf[pos++] = (char)sep;
            }
            if (failed_row >= 0) {
                pos = row_pos;
                break;
            }
            if (tail_len) {
                memcpy(buf + pos, tail_bytes, (size_t)tail_len);
                pos += tail_len;
            }
            memcpy(buf + pos, end_bytes, (size_t)end_len);
            pos += end_len;
        }
        Py_END_ALLOW_THREADS
        if (failed_row >= 0) {
            PyErr_Format(PyExc_ValueError, "format_rows: the value at row %zd, column %zd is not finite or too large "
                                           "for the repr style", failed_row, failed_col);
            goto done;
        }
        result = Py_BuildValue("nn", row, pos);
    }
done:
    for (int i = 0; i < nviews; i++)
        PyBuffer_Release(&views[i]);
    PyBuffer_Release(&out);
    PyBuffer_Release(&tail);
    if (endb.buf)
        PyBuffer_Release(&endb);
    if (leadb.buf)
        PyBuffer_Release(&leadb);
    return result;
}

/* ---- G-code move lines: words of fixed-point values (finplan.program.gcode._move_lines) ---- */

/* '%.<d>f' % x as the G-code writer writes it: "nan" for NaN, no '-' on a value that rounds to zero */
static inline int put_word_value(char *dst, double x, int d) {
    if (x != x) {
        memcpy(dst, "nan", 3);
        return 3;
    }
    int n = put_fixed(dst, x, d, 0);
    if (n > 1 && dst[0] == '-') {
        int zero = 1;
        for (int k = 1; k < n && zero; k++)
            zero = dst[k] == '0' || dst[k] == '.';
        if (zero) {
            memmove(dst, dst + 1, (size_t)(n - 1));
            n -= 1;
        }
    }
    return n;
}

static int bytes_table(PyObject *tuple, const char *what, Py_ssize_t *count, const char **text, Py_ssize_t *len,
                       Py_ssize_t *longest) {
    if (!PyTuple_Check(tuple) || PyTuple_GET_SIZE(tuple) < 1 || PyTuple_GET_SIZE(tuple) > 256) {
        PyErr_Format(PyExc_TypeError, "format_words: %s must be a tuple of 1..256 bytes", what);
        return -1;
    }
    *count = PyTuple_GET_SIZE(tuple);
    *longest = 0;
    for (Py_ssize_t i = 0; i < *count; i++) {
        PyObject *item = PyTuple_GET_ITEM(tuple, i);
        if (!PyBytes_Check(item)) {
            PyErr_Format(PyExc_TypeError, "format_words: %s must hold bytes", what);
            return -1;
        }
        text[i] = PyBytes_AS_STRING(item);
        len[i] = PyBytes_GET_SIZE(item);
        if (len[i] > *longest)
            *longest = len[i];
    }
    return 0;
}

static PyObject *format_words(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer out, lead_index, tail_index;
    PyObject *columns, *decimals, *words, *leads, *tails;
    Py_ssize_t start, stop;
    if (!PyArg_ParseTuple(args, "w*OOOnny*Oy*O", &out, &columns, &decimals, &words, &start, &stop, &lead_index,
                          &leads, &tail_index, &tails))
        return NULL;
    PyObject *result = NULL;
    Py_buffer views[MAX_COLUMNS];
    int decs[MAX_COLUMNS];
    Py_ssize_t strides[MAX_COLUMNS];
    const char *word[MAX_COLUMNS], *lead[256], *tail[256];
    Py_ssize_t word_len[MAX_COLUMNS], lead_len[256], tail_len[256], nlead, ntail, nword, lead_max, tail_max, word_max;
    int nviews = 0;
    Py_ssize_t ncol = 0;
    if (!PyTuple_Check(columns) || !PyTuple_Check(decimals) || !PyTuple_Check(words)
        || PyTuple_GET_SIZE(columns) != PyTuple_GET_SIZE(decimals) || PyTuple_GET_SIZE(columns) != PyTuple_GET_SIZE(words)) {
        PyErr_SetString(PyExc_TypeError, "format_words: columns, decimals and words must be tuples of one length");
        goto done;
    }
    ncol = PyTuple_GET_SIZE(columns);
    if (ncol < 1 || ncol > MAX_COLUMNS) {
        PyErr_Format(PyExc_ValueError, "format_words: 1..%d columns, got %zd", MAX_COLUMNS, ncol);
        goto done;
    }
    if (bytes_table(words, "words", &nword, word, word_len, &word_max) < 0
        || bytes_table(leads, "leads", &nlead, lead, lead_len, &lead_max) < 0
        || bytes_table(tails, "tails", &ntail, tail, tail_len, &tail_max) < 0)
        goto done;
    if (start < 0 || stop < start || lead_index.len < stop || tail_index.len < stop) {
        PyErr_SetString(PyExc_ValueError, "format_words: needs 0 <= start <= stop <= the index arrays' length");
        goto done;
    }
    for (Py_ssize_t i = 0; i < ncol; i++) {
        long dec;
        int held = 0;
        if (decimals_at("format_words", decimals, i, 0, &dec) < 0)
            goto done;
        int failed = column_view("format_words", columns, i, 1, stop, &views[i], &held);
        nviews += held;
        if (failed)
            goto done;
        strides[i] = views[i].strides[0];
        decs[i] = (int)dec;
    }
    {
        const unsigned char *li = (const unsigned char *)lead_index.buf, *ti = (const unsigned char *)tail_index.buf;
        for (Py_ssize_t r = start; r < stop; r++) {
            if (li[r] >= nlead || ti[r] >= ntail) {
                PyErr_Format(PyExc_ValueError, "format_words: row %zd: a lead or tail index beyond its table", r);
                goto done;
            }
        }
        const Py_ssize_t row_bound = lead_max + tail_max + 1 + ncol * (word_max + MAX_VALUE_BYTES);
        char *buf = (char *)out.buf;
        const Py_ssize_t cap = out.len;
        Py_ssize_t pos = 0, row = start;
        Py_BEGIN_ALLOW_THREADS
        for (; row < stop && cap - pos >= row_bound; row++) {
            memcpy(buf + pos, lead[li[row]], (size_t)lead_len[li[row]]);
            pos += lead_len[li[row]];
            for (Py_ssize_t c = 0; c < ncol; c++) {
                memcpy(buf + pos, word[c], (size_t)word_len[c]);
                pos += word_len[c];
                pos += put_word_value(buf + pos, *(const double *)((const char *)views[c].buf + row * strides[c]), decs[c]);
            }
            memcpy(buf + pos, tail[ti[row]], (size_t)tail_len[ti[row]]);
            pos += tail_len[ti[row]];
            buf[pos++] = '\n';
        }
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("nn", row, pos);
    }
done:
    for (int i = 0; i < nviews; i++)
        PyBuffer_Release(&views[i]);
    PyBuffer_Release(&out);
    PyBuffer_Release(&lead_index);
    PyBuffer_Release(&tail_index);
    return result;
}

/* ---- G-code words: the number after each letter (finplan.program.gcode_read._scan_chunk's fast path) ---- */

#define FAST_DIGITS 15

static PyObject *scan_numbers(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer text, pos, value, stop, ok, slow;
    if (!PyArg_ParseTuple(args, "y*y*w*w*w*w*", &text, &pos, &value, &stop, &ok, &slow))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = pos.len / 8;
    if (pos.len % 8 || value.len != n * 8 || stop.len != n * 8 || ok.len != n || slow.len != n) {
        PyErr_SetString(PyExc_ValueError, "scan_numbers: pos, value, stop (8 bytes each), ok and slow (1 byte) "
                                          "must have one length");
        goto done;
    }
    {
        const unsigned char *b = (const unsigned char *)text.buf;
        const Py_ssize_t len = text.len;
        const int64_t *at = (const int64_t *)pos.buf;
        double *val = (double *)value.buf;
        int64_t *end = (int64_t *)stop.buf;
        unsigned char *good = (unsigned char *)ok.buf, *hard = (unsigned char *)slow.buf;
        Py_ssize_t bad = 0;
        for (Py_ssize_t i = 0; i < n; i++) {
            if (at[i] < 0 || at[i] >= len) {
                bad = i + 1;
                break;
            }
        }
        if (bad) {
            PyErr_Format(PyExc_ValueError, "scan_numbers: position %zd is outside the text", bad - 1);
            goto done;
        }
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < n; i++) {
            Py_ssize_t j = (Py_ssize_t)at[i] + 1;
            int negative = 0;
            if (j < len && (b[j] == '+' || b[j] == '-')) {
                negative = b[j] == '-';
                j++;
            }
            const Py_ssize_t start = j;
            uint64_t m = 0;
            int d1 = 0, d2 = 0, dot = 0;
            while (j < len && b[j] >= '0' && b[j] <= '9') {
                if (d1 < FAST_DIGITS + 1)
                    m = m * 10 + (uint64_t)(b[j] - '0');
                d1++;
                j++;
            }
            if (j < len && b[j] == '.') {
                dot = 1;
                j++;
                while (j < len && b[j] >= '0' && b[j] <= '9') {
                    if (d1 + d2 < FAST_DIGITS + 1)
                        m = m * 10 + (uint64_t)(b[j] - '0');
                    d2++;
                    j++;
                }
            }
            const int number = d1 > 0 || d2 > 0;
            good[i] = (unsigned char)number;
            end[i] = (int64_t)(start + d1 + dot + d2);
            if (number && d1 + d2 > FAST_DIGITS) { /* read by Python's float, as the numpy path does */
                hard[i] = 1;
                val[i] = 0.0;
                continue;
            }
            hard[i] = 0;
            double v = (double)m / P10[number ? d2 : 0]; /* m < 10^15 < 2^53: exact; one rounded division */
            val[i] = negative ? -v : v;
        }
        Py_END_ALLOW_THREADS
        result = Py_None;
        Py_INCREF(result);
    }
done:
    PyBuffer_Release(&text);
    PyBuffer_Release(&pos);
    PyBuffer_Release(&value);
    PyBuffer_Release(&stop);
    PyBuffer_Release(&ok);
    PyBuffer_Release(&slow);
    return result;
}

/* ---- G-code moves: the words of the limits gate's reader, line by line (gcode_read.move_arrays) ---- */

/* Byte classes of a G-code line: 1 the line breaks of str.splitlines() in an ASCII text (\n, \r (\r\n is
 * one), \v, \f, \x1c, \x1d, \x1e), 2 a byte over 127, 3 '(' and ';' (a comment), 4 ' ' and a-z. */
static unsigned char BYTE_CLASS[256];

static void init_byte_class(void) {
    static const unsigned char breaks[] = {'\n', '\r', 0x0b, 0x0c, 0x1c, 0x1d, 0x1e};
    for (int c = 128; c < 256; c++)
        BYTE_CLASS[c] = 2;
    for (size_t k = 0; k < sizeof breaks; k++)
        BYTE_CLASS[breaks[k]] = 1;
    BYTE_CLASS['('] = BYTE_CLASS[';'] = 3;
    BYTE_CLASS[' '] = 4;
    for (int c = 'a'; c <= 'z'; c++)
        BYTE_CLASS[c] = 4;
}

static inline int is_break(unsigned char c) { return BYTE_CLASS[c] == 1; }

/* Lines of an ASCII text as str.splitlines() cuts it (a break at the very end opens no line). */
static Py_ssize_t count_lines_of(const unsigned char *b, Py_ssize_t len) {
    Py_ssize_t n = 0, i = 0;
    while (i < len) {
        while (i < len && !is_break(b[i]))
            i++;
        n++;
        if (i < len) {
            if (b[i] == '\r' && i + 1 < len && b[i + 1] == '\n')
                i++;
            i++;
        }
    }
    return n;
}

static PyObject *count_lines(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer text;
    if (!PyArg_ParseTuple(args, "y*", &text))
        return NULL;
    Py_ssize_t n;
    Py_BEGIN_ALLOW_THREADS
    n = count_lines_of((const unsigned char *)text.buf, text.len);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&text);
    return PyLong_FromSsize_t(n);
}

/* the modal groups the gate reads from G words: codes, and the per-line output each one goes to */
static const double MODAL_CODE[10] = {0, 1, 2, 3, 20, 21, 90, 91, 93, 94};
static const int MODAL_GROUP[10] = {0, 0, 0, 0, 1, 1, 2, 2, 3, 3};

/* 0: read; -1: not for this reader (a byte over 127, a number of more than 15 digits, a G value within
 * 0.05 of a modal code but not equal to it, where Python's round(v, 1) decides) */
static int move_words_of(const unsigned char *b, Py_ssize_t len, unsigned char *line, Py_ssize_t n_lines,
                         double *const out[8]) {
    Py_ssize_t row = 0, i = 0;
    while (i < len) {
        Py_ssize_t a = i;
        unsigned char seen = 0; /* bit 1 << class of the line's bytes */
        unsigned char cls;
        while (i < len && (cls = BYTE_CLASS[b[i]]) != 1) {
            seen |= (unsigned char)(1u << cls);
            i++;
        }
        const Py_ssize_t e = i;
        if (i < len) {
            if (b[i] == '\r' && i + 1 < len && b[i + 1] == '\n')
                i++;
            i++;
        }
        if (row >= n_lines || (seen & (1u << 2)))
            return -1;
        Py_ssize_t W = 0;
        if (!(seen & (1u << 3))) { /* no comment: upper case, spaces removed, in one copy */
            if (!(seen & (1u << 4))) {
                memcpy(line, b + a, (size_t)(e - a));
                W = e - a;
            } else {
                for (Py_ssize_t k = a; k < e; k++) {
                    unsigned char c = b[k];
                    if (c == ' ')
                        continue;
                    if (c >= 'a' && c <= 'z')
                        c = (unsigned char)(c - 32);
                    line[W++] = c;
                }
            }
            goto words;
        }
        /* comments: re.sub(r"\([^()\n]*\)", "") left to right, then ";" to the line's end */
        Py_ssize_t L = 0;
        for (Py_ssize_t k = a; k < e; k++) {
            if (b[k] == '(') {
                Py_ssize_t j = k + 1;
                while (j < e && b[j] != '(' && b[j] != ')')
                    j++;
                if (j < e && b[j] == ')') {
                    k = j;
                    continue;
                }
            }
            line[L++] = b[k];
        }
        for (Py_ssize_t k = 0; k < L; k++) {
            if (line[k] == ';') {
                L = k;
                break;
            }
        }
        /* upper case, spaces removed */
        for (Py_ssize_t k = 0; k < L; k++) {
            unsigned char c = line[k];
            if (c == ' ')
                continue;
            if (c >= 'a' && c <= 'z')
                c = (unsigned char)(c - 32);
            line[W++] = c;
        }
    words:
        for (int o = 0; o < 8; o++)
            out[o][row] = NAN;
        for (Py_ssize_t k = 0; k < W; k++) {
            const unsigned char c = line[k];
            int slot;
            switch (c) {
            case 'X': slot = 0; break;
            case 'Y': slot = 1; break;
            case 'Z': slot = 2; break;
            case 'F': slot = 3; break;
            case 'G': slot = 4; break;
            default: continue;
            }
            /* the number after the letter: [+-]?(\d+\.?\d*|\.\d+), as scan_numbers reads it */
            Py_ssize_t j = k + 1;
            int negative = 0;
            if (j < W && (line[j] == '+' || line[j] == '-')) {
                negative = line[j] == '-';
                j++;
            }
            uint64_t m = 0;
            int d1 = 0, d2 = 0;
            while (j < W && line[j] >= '0' && line[j] <= '9') {
                if (d1 < FAST_DIGITS + 1)
                    m = m * 10 + (uint64_t)(line[j] - '0');
                d1++;
                j++;
            }
            if (j < W && line[j] == '.') {
                j++;
                while (j < W && line[j] >= '0' && line[j] <= '9') {
                    if (d1 + d2 < FAST_DIGITS + 1)
                        m = m * 10 + (uint64_t)(line[j] - '0');
                    d2++;
                    j++;
                }
            }
            if (d1 == 0 && d2 == 0)
                continue; /* no number: not a word */
            if (d1 + d2 > FAST_DIGITS)
                return -1;
            double v = (double)m / P10[d2];
            if (negative)
                v = -v;
            if (slot < 4) {
                out[slot][row] = v;
                continue;
            }
            for (int q = 0; q < 10; q++) {
                if (v == MODAL_CODE[q]) {
                    out[4 + MODAL_GROUP[q]][row] = v;
                    break;
                }
                if (fabs(v - MODAL_CODE[q]) <= 0.0500001)
                    return -1;
            }
        }
        row++;
    }
    return row == n_lines ? 0 : -1;
}

/* move_words(text, line_buf, x, y, z, f, motion, units, distance, feed_mode) -> 0, or -1 where the text
 * needs the array reader.  text: ASCII bytes; line_buf: a writable scratch of len(text) bytes or more; the
 * eight outputs: float64 buffers of count_lines(text) rows (the last X, Y, Z and F word of each line and
 * the last G code of each modal group, NaN where the line has none). */
static PyObject *move_words(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer text, scratch, o[8];
    if (!PyArg_ParseTuple(args, "y*w*w*w*w*w*w*w*w*w*", &text, &scratch, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5],
                          &o[6], &o[7]))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = o[0].len / 8;
    int same = o[0].len % 8 == 0 && scratch.len >= text.len;
    for (int k = 1; k < 8; k++)
        same = same && o[k].len == o[0].len;
    if (!same) {
        PyErr_SetString(PyExc_ValueError, "move_words: the eight outputs must have one length (8 bytes a line) "
                                          "and the scratch the text's");
    } else {
        double *out[8];
        for (int k = 0; k < 8; k++)
            out[k] = (double *)o[k].buf;
        int rc;
        Py_BEGIN_ALLOW_THREADS
        rc = move_words_of((const unsigned char *)text.buf, text.len, (unsigned char *)scratch.buf, n, out);
        Py_END_ALLOW_THREADS
        result = PyLong_FromLong(rc);
    }
    PyBuffer_Release(&text);
    PyBuffer_Release(&scratch);
    for (int k = 0; k < 8; k++)
        PyBuffer_Release(&o[k]);
    return result;
}

/* count_rows(text, start, stop) -> the rows of an ASCII str's [start, stop): its '\n's, and one more for a last
 * row without one (parse_csv_numbers' rows). */
static PyObject *count_rows(PyObject *Py_UNUSED(self), PyObject *args) {
    PyObject *text;
    Py_ssize_t start, stop;
    if (!PyArg_ParseTuple(args, "Unn", &text, &start, &stop))
        return NULL;
    if (!PyUnicode_IS_ASCII(text) || start < 0 || start > stop || stop > PyUnicode_GET_LENGTH(text)) {
        PyErr_SetString(PyExc_ValueError, "count_rows: an ASCII text and 0 <= start <= stop <= its length");
        return NULL;
    }
    const char *b = (const char *)PyUnicode_DATA(text);
    Py_ssize_t n = 0;
    Py_BEGIN_ALLOW_THREADS
    const char *p = b + start, *end = b + stop;
    while (p < end) {
        const char *q = memchr(p, '\n', (size_t)(end - p));
        if (!q) {
            n++;
            break;
        }
        n++;
        p = q + 1;
    }
    Py_END_ALLOW_THREADS
    return PyLong_FromSsize_t(n);
}

/* ---- trajectory CSV in: rows of plain decimal numbers (finplan.program.poses.read_csv's fast path) ---- */

/* parse_csv_numbers(text, start, ncols, numeric, out) -> rows read, or -1 where the text needs pandas.
 * text: an ASCII str, read from byte start (after the header line); numeric: ncols bytes, 1 for a number
 * column (else its text is checked and skipped); out: a writable float64 buffer of ncols x rows (one
 * column after the other).  A number is [+-]?(digits[.digits] | .digits)
 * of at most 15 digits, read as m / 10**k (one correctly rounded division: the float Python's float()
 * and pandas read); an empty field is NaN.  A text column must hold one non-empty text on every row (NaN
 * is written for it).  Anything else (quotes, spaces, '\r', exponents, longer numbers, a row of another
 * length, a blank line, more rows than out holds, a text that changes) returns -1. */
static PyObject *parse_csv_numbers(PyObject *Py_UNUSED(self), PyObject *args) {
    PyObject *text;
    Py_buffer numeric, out;
    Py_ssize_t ncols, start, stop = -1, row0 = 0;
    if (!PyArg_ParseTuple(args, "Unny*w*|nn", &text, &start, &ncols, &numeric, &out, &stop, &row0))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t text_len = 0;
    const char *chars = NULL;
    if (!PyUnicode_IS_ASCII(text)) {
        PyErr_SetString(PyExc_ValueError, "parse_csv_numbers: the text must be ASCII");
        goto done;
    }
    chars = (const char *)PyUnicode_DATA(text); /* an ASCII str's own bytes: no copy */
    text_len = PyUnicode_GET_LENGTH(text);
    if (stop < 0)
        stop = text_len;
    if (ncols < 1 || numeric.len != ncols || out.len % (8 * ncols) || start < 0 || start > stop || stop > text_len ||
        row0 < 0 || row0 > out.len / (8 * ncols)) {
        PyErr_SetString(PyExc_ValueError, "parse_csv_numbers: numeric must have ncols bytes, out whole rows, "
                                          "start <= stop within the text, row0 within out");
        goto done;
    }
    {
        const unsigned char *b = (const unsigned char *)chars + start;
        const unsigned char *isnum = (const unsigned char *)numeric.buf;
        const Py_ssize_t len = stop - start, max_rows = out.len / (8 * ncols);
        double *v = (double *)out.buf;
        Py_ssize_t pos = 0, row = row0;
        int bad = 0;
        Py_ssize_t *text_at = PyMem_Malloc(sizeof(Py_ssize_t) * 2 * (size_t)ncols);
        if (!text_at) {
            PyErr_NoMemory();
            goto done;
        }
        Py_ssize_t *text_len = text_at + ncols;
        for (Py_ssize_t c = 0; c < ncols; c++)
            text_at[c] = -1;
        Py_BEGIN_ALLOW_THREADS
        while (pos < len && !bad) {
            if (row >= max_rows) {
                bad = 1;
                break;
            }
            for (Py_ssize_t c = 0; c < ncols; c++) {
                if (isnum[c]) {
                    int negative = 0, sign = 0, d1 = 0, d2 = 0, dot = 0;
                    uint64_t m = 0;
                    if (pos < len && (b[pos] == '+' || b[pos] == '-')) {
                        negative = b[pos] == '-';
                        sign = 1;
                        pos++;
                    }
                    while (pos < len && b[pos] >= '0' && b[pos] <= '9' && d1 <= FAST_DIGITS) {
                        m = m * 10 + (uint64_t)(b[pos] - '0');
                        d1++;
                        pos++;
                    }
                    if (pos < len && b[pos] == '.') {
                        dot = 1;
                        pos++;
                        while (pos < len && b[pos] >= '0' && b[pos] <= '9' && d1 + d2 <= FAST_DIGITS) {
                            m = m * 10 + (uint64_t)(b[pos] - '0');
                            d2++;
                            pos++;
                        }
                    }
                    double x;
                    if (d1 + d2 == 0) {
                        if (sign || dot) { /* a sign or a dot alone */
                            bad = 1;
                            break;
                        }
                        x = NAN; /* the empty field */
                    } else if (d1 + d2 > FAST_DIGITS) {
                        bad = 1;
                        break;
                    } else {
                        x = (double)m / P10[d2];
                        if (negative)
                            x = -x;
                    }
                    v[c * max_rows + row] = x;
                } else { /* a text column: the same non-empty text on every row, as the first row's */
                    const Py_ssize_t at = pos;
                    while (pos < len && b[pos] != ',' && b[pos] != '\n') {
                        if (b[pos] == '"' || b[pos] == '\r' || b[pos] == ' ') {
                            bad = 1;
                            break;
                        }
                        pos++;
                    }
                    if (bad || pos == at) {
                        bad = 1;
                        break;
                    }
                    if (text_at[c] < 0) {
                        text_at[c] = at;
                        text_len[c] = pos - at;
                    } else if (pos - at != text_len[c] || memcmp(b + at, b + text_at[c], (size_t)(pos - at))) {
                        bad = 1;
                        break;
                    }
                    v[c * max_rows + row] = NAN;
                }
                /* the field must end here: a comma before the next field, the row's end after the last */
                if (c + 1 < ncols) {
                    if (pos >= len || b[pos] != ',') {
                        bad = 1;
                        break;
                    }
                    pos++;
                } else if (pos < len) {
                    if (b[pos] != '\n') {
                        bad = 1;
                        break;
                    }
                    pos++;
                }
            }
            if (!bad)
                row++;
        }
        Py_END_ALLOW_THREADS
        PyMem_Free(text_at);
        result = PyLong_FromSsize_t(bad ? -1 : row - row0);
    }
done:
    PyBuffer_Release(&numeric);
    PyBuffer_Release(&out);
    return result;
}

static PyMethodDef methods[] = {
    {"format_rows", (PyCFunction)(void (*)(void))format_rows, METH_VARARGS | METH_KEYWORDS,
     "format_rows(out, columns, decimals, tail, start, stop, sep=',', end=b'\\n', lead=b'', exact=False, style=0)\n"
     "-> (next_row, used)\n\n"
     "Rows [start, stop) of the columns as text into the writable buffer out: float64 columns as\n"
     "'%.<d>f' % x (NaN empty), int64 columns (decimals < 0) as str(v), then tail; stops early when out\n"
     "has no room for another row.  exact=True writes every float through snprintf (the reference).  lead and\n"
     "end: bytes before and after each row.  style=1: each float as repr(numpy.round(x, d) + 0.0) (JSON's text),\n"
     "a ValueError for a value not finite or with |x| 10**d >= 2**52 (Python's repr is needed)."},
    {"format_words", format_words, METH_VARARGS,
     "format_words(out, columns, decimals, words, start, stop, lead_index, leads, tail_index, tails) -> (next_row, used)\n\n"
     "G-code lines of rows [start, stop): leads[lead_index[r]], then per float64 column words[c] and the value as\n"
     "'%.<d>f' (NaN as nan, no '-' on a value that rounds to zero), then tails[tail_index[r]] and a newline;\n"
     "lead_index and tail_index are uint8 arrays, leads, tails and words tuples of bytes."},
    {"parse_csv_numbers", parse_csv_numbers, METH_VARARGS,
     "parse_csv_numbers(text, start, ncols, numeric, out, stop=len(text), row0=0) -> rows read, or -1 where the text\n"
     "needs another reader\n\n"
     "Rows of ncols comma-separated fields of the ASCII str text's [start, stop): plain decimal numbers of at most 15\n"
     "digits (m / 10**k, the float Python reads) or empty (NaN) in the columns numeric marks, one constant text\n"
     "in the others (NaN written), into the float64 buffer out (ncols x rows, column after column) from row row0."},
    {"count_lines", count_lines, METH_VARARGS,
     "count_lines(text) -> the number of lines str.splitlines() cuts the ASCII bytes text into"},
    {"move_words", move_words, METH_VARARGS,
     "move_words(text, line_buf, x, y, z, f, motion, units, distance, feed_mode) -> 0, or -1 (the array reader decides)\n\n"
     "Per line of the ASCII bytes text (as str.splitlines() cuts it; comments and ';' removed, upper case, no\n"
     "spaces): the last X, Y, Z and F word and the last G code of the groups 0-3, 20/21, 90/91 and 93/94 into the\n"
     "float64 outputs of count_lines(text) rows (NaN where none); line_buf: a writable scratch of len(text) bytes."},
    {"count_rows", count_rows, METH_VARARGS,
     "count_rows(text, start, stop) -> the rows of the ASCII str text's [start, stop) (a last row without '\\n' counts)"},
    {"scan_numbers", scan_numbers, METH_VARARGS,
     "scan_numbers(text, pos, value, stop, ok, slow) -> None\n\n"
     "For each letter at byte pos[i] (int64) of the ASCII text: the value of the number after it\n"
     "([+-]?(digits[.digits] or .digits): float64 value[i] = m / 10**k), the byte after it (int64 stop[i])\n"
     "and whether there is one (ok[i]); slow[i] = 1 where it has more than 15 digits (then read by Python)."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastfmt",
                                    "Compiled CSV row formatting (optional; finplan.program.fixedfmt is the reference).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastfmt(void) {
    init_pairs();
    init_byte_class();
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "MAX_VALUE_BYTES", MAX_VALUE_BYTES) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
