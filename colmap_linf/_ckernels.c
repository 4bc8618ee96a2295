/* The compiled kernels of the `fast` interior point and of the decision stage (colmap_linf._ckernels).

   The same functions, arguments and arithmetic as the numba kernels of colmap_linf/solvers/_fast_kernels.py and
   colmap_linf/pipeline/_decision_kernels.py (their docstrings say what each computes): every sum is taken in
   the same order, nothing is contracted to a fused multiply-add (-ffp-contract=off in setup.py) and nothing is
   reassociated (no -ffast-math), so both give the same bits (tests/test_fast_solver.py,
   tests/test_decision.py). Compiled when the package is installed, so a process loads it like any extension
   module: no JIT, no cache, no compiler at run time (numba's import, registries and cache loads cost a process
   about 0.5 s; docs/fast_solver.md, "Start-up").

   Arrays arrive through the buffer protocol: C-contiguous float64, or int64 index arrays (int32 accepted and
   widened; the CSR arrays of `extract` are read as they are). The loops run without the GIL, so the chunks of
   one pass run on separate threads (colmap_linf/solvers/_chunks.py). */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BIG_PIVOT 1e128 /* a pivot that is not clearly positive becomes this (direction dropped) */
#define MAXARGS 24

/* ---------------- arguments ---------------- */

typedef struct {
    double *f;        /* float64 data */
    int64_t *i;       /* int64 data (a widened copy for int32 input) */
    int32_t *i32;     /* int32 data as given (spec 'I' only) */
    Py_ssize_t n;     /* number of items */
    Py_ssize_t sh[4]; /* shape (missing dimensions 1) */
} Arr;

typedef struct {
    Arr a[MAXARGS];
    Py_buffer v[MAXARGS];
    int held[MAXARGS];
    int64_t *copy[MAXARGS];
    Py_ssize_t n[8];
    double d[8];
    int na;
} Args;

static char last_code(const Py_buffer *v) {
    const char *f = v->format ? v->format : "B";
    size_t k = strlen(f);
    return k ? f[k - 1] : 'B';
}

static void release(Args *A) {
    for (int k = 0; k < A->na; k++) {
        if (A->held[k]) PyBuffer_Release(&A->v[k]);
        free(A->copy[k]);
    }
}

/* the sizes a numba slice assignment would have checked (rt[:] = r_theta, dtheta[:3F] = dtf, ...) */
static int sizes_ok(Args *A, int ok, const char *name) {
    if (ok) return 1;
    release(A);
    PyErr_Format(PyExc_ValueError, "%s(): array sizes do not match", name);
    return 0;
}

/* spec: 'r' float64 array, 'w' writable float64 array, 'i' int64 array (int32 widened), 'I' int32 or int64 array
   kept as given, 'n' integer, 'd' float */
static int parse(PyObject *args, const char *spec, const char *name, Args *A) {
    Py_ssize_t nargs = PyTuple_GET_SIZE(args), want = (Py_ssize_t)strlen(spec);
    int kn = 0, kd = 0;
    memset(A, 0, sizeof(*A));
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", name, want, nargs);
        return 0;
    }
    for (Py_ssize_t j = 0; j < want; j++) {
        PyObject *o = PyTuple_GET_ITEM(args, j);
        char c = spec[j];
        if (c == 'n') {
            A->n[kn++] = PyNumber_AsSsize_t(o, PyExc_OverflowError);
            if (PyErr_Occurred()) goto fail;
            continue;
        }
        if (c == 'd') {
            A->d[kd++] = PyFloat_AsDouble(o);
            if (PyErr_Occurred()) goto fail;
            continue;
        }
        int k = A->na++;
        Arr *a = &A->a[k];
        Py_buffer *v = &A->v[k];
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (c == 'w' ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(o, v, flags) != 0) {
            PyErr_Format(PyExc_TypeError, "%s(): argument %zd must be a C-contiguous%s array", name, j + 1,
                         c == 'w' ? " writable" : "");
            goto fail;
        }
        A->held[k] = 1;
        a->n = v->itemsize ? v->len / v->itemsize : 0;
        for (int d = 0; d < 4; d++) a->sh[d] = (v->shape && d < v->ndim) ? v->shape[d] : 1;
        if (v->ndim == 0) a->sh[0] = 1;
        char code = last_code(v);
        if (c == 'r' || c == 'w') {
            if (code != 'd' || v->itemsize != 8) {
                PyErr_Format(PyExc_TypeError, "%s(): argument %zd must be float64", name, j + 1);
                goto fail;
            }
            a->f = (double *)v->buf;
        } else if (v->itemsize == 8 && (code == 'l' || code == 'q')) {
            a->i = (int64_t *)v->buf;
        } else if (v->itemsize == 4 && (code == 'i' || code == 'l')) {
            if (c == 'I') {
                a->i32 = (int32_t *)v->buf;
            } else {
                A->copy[k] = (int64_t *)malloc((size_t)(a->n ? a->n : 1) * sizeof(int64_t));
                if (!A->copy[k]) {
                    PyErr_NoMemory();
                    goto fail;
                }
                for (Py_ssize_t t = 0; t < a->n; t++) A->copy[k][t] = ((int32_t *)v->buf)[t];
                a->i = A->copy[k];
            }
        } else {
            PyErr_Format(PyExc_TypeError, "%s(): argument %zd must be an int64 (or int32) array", name, j + 1);
            goto fail;
        }
    }
    return 1;
fail:
    release(A);
    return 0;
}

/* ---------------- one observation ---------------- */

/* The observation's 6 slot values of theta (frame slots 0 for the fixed frame). */
static inline void gather(const double *theta, int64_t pc, int64_t fc, double g[6]) {
    g[0] = theta[pc];
    g[1] = theta[pc + 1];
    g[2] = theta[pc + 2];
    if (fc >= 0) {
        g[3] = theta[fc];
        g[4] = theta[fc + 1];
        g[5] = theta[fc + 2];
    } else {
        g[3] = g[4] = g[5] = 0.0;
    }
}

/* b = Bas_p g (3 values); B points at Bas[p] (3 x 6) */
static inline void basis_values(const double *B, const double g[6], double b[3]) {
    for (int a = 0; a < 3; a++) {
        const double *r = B + 6 * a;
        b[a] = r[0] * g[0] + r[1] * g[1] + r[2] * g[2] + r[3] * g[3] + r[4] * g[4] + r[5] * g[5];
    }
}

/* The five rows (4 residual, depth) from the basis values; T points at T13[p] (2 x 3). */
static inline void five_rows(const double *T, const double b[3], double r[5]) {
    r[0] = b[0];
    r[1] = T[0] * b[0] + T[1] * b[1] + T[2] * b[2];
    r[2] = b[1];
    r[3] = T[3] * b[0] + T[4] * b[1] + T[5] * b[2];
    r[4] = b[2];
}

/* T' y for the five row values y: the basis coefficients (3 values). */
static inline void basis_dual(const double *T, double y0, double y1, double y2, double y3, double y4, double t[3]) {
    t[0] = y0 + T[0] * y1 + T[3] * y3;
    t[1] = y2 + T[1] * y1 + T[4] * y3;
    t[2] = y4 + T[2] * y1 + T[5] * y3;
}

/* out[slots] += scale * Bas_p' t */
static inline void scatter(double *out, const double *B, int64_t pc, int64_t fc, double t0, double t1, double t2,
                           double scale) {
    for (int i = 0; i < 3; i++) out[pc + i] += scale * (B[i] * t0 + B[6 + i] * t1 + B[12 + i] * t2);
    if (fc >= 0)
        for (int i = 0; i < 3; i++) out[fc + i] += scale * (B[3 + i] * t0 + B[9 + i] * t1 + B[15 + i] * t2);
}

/* Python's min / max of two floats (the second argument wins only when strictly smaller / larger) */
static inline double pmin(double a, double b) { return b < a ? b : a; }
static inline double pmax(double a, double b) { return b > a ? b : a; }

/* min(d, -1e-300), as the numba kernel's _negative */
static inline double negative(double d) { return pmin(d, -1e-300); }

/* ---------------- reading the LP ---------------- */

#define EXTRACT_LOOP(IP, IX)                                                                                          \
    for (Py_ssize_t t = 0; t < hi - lo && !code; t++) {                                                             \
        Py_ssize_t p = lo + t;                                                                                       \
        int64_t pc = pcol[p], fc = fcol[p];                                                                          \
        for (int k = 0; k < 5 && !code; k++) {                                                                       \
            int64_t r = k < 4 ? 4 * p + k : 4 * N + p;                                                               \
            for (int64_t j = IP[r]; j < IP[r + 1]; j++) {                                                            \
                int64_t c = IX[j];                                                                                   \
                double v = data[j];                                                                                  \
                if (!isfinite(v)) { code = 3; break; }                                                               \
                if (c >= M) {                                                                                        \
                    if (k == 4 || c - M != p) { code = 2; break; }                                                   \
                    E[4 * t + k] += v;                                                                               \
                } else if (pc <= c && c < pc + 3) {                                                                  \
                    G[30 * t + 6 * k + (c - pc)] += v;                                                               \
                } else if (fc >= 0 && fc <= c && c < fc + 3) {                                                       \
                    G[30 * t + 6 * k + 3 + (c - fc)] += v;                                                           \
                } else { code = 1; break; }                                                                          \
            }                                                                                                        \
        }                                                                                                            \
    }

static PyObject *k_extract(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "IIrnniinnww", "extract", &A)) return NULL;
    /* indptr, indices, data, N, M, pcol, fcol, lo, hi, G, E */
    const double *data = A.a[2].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *G = A.a[5].f, *E = A.a[6].f;
    Py_ssize_t N = A.n[0], M = A.n[1], lo = A.n[2], hi = A.n[3];
    int code = 0;
    Py_BEGIN_ALLOW_THREADS
    memset(G, 0, (size_t)A.a[5].n * sizeof(double));
    memset(E, 0, (size_t)A.a[6].n * sizeof(double));
    if (A.a[0].i32 && A.a[1].i32) {
        const int32_t *ip = A.a[0].i32, *ix = A.a[1].i32;
        EXTRACT_LOOP(ip, ix)
    } else if (A.a[0].i && A.a[1].i) {
        const int64_t *ip = A.a[0].i, *ix = A.a[1].i;
        EXTRACT_LOOP(ip, ix)
    } else if (A.a[0].i32) {
        const int32_t *ip = A.a[0].i32;
        const int64_t *ix = A.a[1].i;
        EXTRACT_LOOP(ip, ix)
    } else {
        const int64_t *ip = A.a[0].i;
        const int32_t *ix = A.a[1].i32;
        EXTRACT_LOOP(ip, ix)
    }
    Py_END_ALLOW_THREADS
    release(&A);
    return PyLong_FromLong(code);
}

/* One observation's basis: B (3 x 6) = its rows 0, 2, 4 of Gp (5 x 6), T (2 x 3) the coefficients of rows 1 and 3
   in it; 0 when the basis rows do not span (or do not fit) the other two. */
static inline int basis_one(const double *Gp, double *B, double *T) {
    for (int a = 0; a < 3; a++)
        for (int i = 0; i < 6; i++) B[6 * a + i] = Gp[6 * (2 * a) + i];
    double g00 = 0.0, g01 = 0.0, g02 = 0.0, g11 = 0.0, g12 = 0.0, g22 = 0.0;
    for (int i = 0; i < 6; i++) {
        double b0 = B[i], b1 = B[6 + i], b2 = B[12 + i];
        g00 += b0 * b0;
        g01 += b0 * b1;
        g02 += b0 * b2;
        g11 += b1 * b1;
        g12 += b1 * b2;
        g22 += b2 * b2;
    }
    double scale = g00 + g11 + g22;
    if (!(scale > 0.0)) return 0;
    double x = g00;
    if (!(x > 1e-15 * scale)) return 0;
    double l00 = sqrt(x);
    double l10 = g01 / l00, l20 = g02 / l00;
    x = g11 - l10 * l10;
    if (!(x > 1e-15 * scale)) return 0;
    double l11 = sqrt(x);
    double l21 = (g12 - l20 * l10) / l11;
    x = g22 - l20 * l20 - l21 * l21;
    if (!(x > 1e-15 * scale)) return 0;
    double l22 = sqrt(x);
    for (int m = 0; m < 2; m++) {
        int k = 2 * m + 1;
        double q0 = 0.0, q1 = 0.0, q2 = 0.0, gmax = 0.0;
        for (int i = 0; i < 6; i++) {
            double gk = Gp[6 * k + i];
            q0 += B[i] * gk;
            q1 += B[6 + i] * gk;
            q2 += B[12 + i] * gk;
            gmax = pmax(gmax, fabs(gk));
        }
        double y0 = q0 / l00;
        double y1 = (q1 - l10 * y0) / l11;
        double y2 = (q2 - l20 * y0 - l21 * y1) / l22;
        double x2 = y2 / l22;
        double x1 = (y1 - l21 * x2) / l11;
        double x0 = (y0 - l10 * x1 - l20 * x2) / l00;
        T[3 * m] = x0;
        T[3 * m + 1] = x1;
        T[3 * m + 2] = x2;
        for (int i = 0; i < 6; i++) {
            double fit = Gp[6 * k + i] - (x0 * B[i] + x1 * B[6 + i] + x2 * B[12 + i]);
            if (fabs(fit) > 1e-12 * (1.0 + gmax)) return 0;
        }
    }
    return 1;
}

static PyObject *k_basis(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rww", "basis", &A)) return NULL;
    const double *G = A.a[0].f;
    double *Bas = A.a[1].f, *T13 = A.a[2].f;
    Py_ssize_t N = A.a[0].sh[0];
    int ok = 1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < N && ok; p++) ok = basis_one(G + 30 * p, Bas + 18 * p, T13 + 6 * p);
    Py_END_ALLOW_THREADS
    release(&A);
    return PyBool_FromLong(ok);
}

/* The basis of the slack LP's rows straight from the residual model's rows (SlackBlocks.block's arithmetic), for
   internal observations lo..hi-1: internal i is observation order[i] of rows (N, 3, 6: a_p1, a_p2, c_p) and sigma
   (N,) (order empty: i itself); l1 nonzero: the L1 norm's four sign rows. Writes Bas[i], T13[i]; returns 0, 3 at a
   non-finite row value, 4 where the basis does not span the other two rows. */
static PyObject *k_slack_basis(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrinnnww", "slack_basis", &A)) return NULL;
    const double *rows = A.a[0].f, *sigma = A.a[1].f;
    const int64_t *order = A.a[2].i;
    Py_ssize_t N = A.a[1].n, no = A.a[2].n, l1 = A.n[0], lo = A.n[1], hi = A.n[2];
    double *Bas = A.a[3].f, *T13 = A.a[4].f;
    if (!sizes_ok(&A, A.a[0].n == 18 * N && (no == 0 || no == N) && A.a[3].n == 18 * N && A.a[4].n == 6 * N &&
                          0 <= lo && lo <= hi && hi <= N, "slack_basis"))
        return NULL;
    int code = 0, bad_index = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = lo; i < hi && !code; i++) {
        int64_t p = no ? order[i] : (int64_t)i;
        if (p < 0 || p >= N) { bad_index = 1; break; }
        const double *a1 = rows + 18 * p, *a2 = a1 + 6, *c = a1 + 12;
        double s = sigma[p], G[30];
        for (int j = 0; j < 6; j++) {
            double sc = s * c[j];
            if (l1) {
                G[j] = a1[j] + a2[j] - sc;
                G[6 + j] = a1[j] - a2[j] - sc;
                G[12 + j] = -a1[j] + a2[j] - sc;
                G[18 + j] = -a1[j] - a2[j] - sc;
            } else {
                G[j] = a1[j] - sc;
                G[6 + j] = -a1[j] - sc;
                G[12 + j] = a2[j] - sc;
                G[18 + j] = -a2[j] - sc;
            }
            G[24 + j] = -c[j];
        }
        for (int j = 0; j < 30; j++) {
            G[j] = G[j] + 0.0; /* -0.0 -> 0.0, as SlackBlocks.block */
            if (!isfinite(G[j])) code = 3;
        }
        if (!code && !basis_one(G, Bas + 18 * i, T13 + 6 * i)) code = 4;
    }
    Py_END_ALLOW_THREADS
    release(&A);
    if (bad_index) {
        PyErr_SetString(PyExc_ValueError, "slack_basis(): an order entry outside 0..N-1");
        return NULL;
    }
    return PyLong_FromLong(code);
}

/* ---------------- products with A ---------------- */

static PyObject *k_rows(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirrwnn", "rows", &A)) return NULL;
    /* Bas, T13, E, pcol, fcol, theta, s, out, lo, hi */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *theta = A.a[5].f, *s = A.a[6].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *out = A.a[7].f;
    Py_ssize_t N = A.a[7].sh[1], lo = A.n[0], hi = A.n[1];
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = lo; p < hi; p++) {
        double g[6], b[3], r[5];
        gather(theta, pcol[p], fcol[p], g);
        basis_values(Bas + 18 * p, g, b);
        five_rows(T13 + 6 * p, b, r);
        double sp = s[p];
        const double *e = E + 4 * p;
        out[p] = r[0] + e[0] * sp;
        out[N + p] = r[1] + e[1] * sp;
        out[2 * N + p] = r[2] + e[2] * sp;
        out[3 * N + p] = r[3] + e[3] * sp;
        out[4 * N + p] = r[4];
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_rows_t(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirww", "rows_t", &A)) return NULL;
    /* Bas, T13, E, pcol, fcol, y, out_theta, out_s */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *y = A.a[5].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *ot = A.a[6].f, *os = A.a[7].f;
    Py_ssize_t N = A.a[0].sh[0], Ny = A.a[5].sh[1];
    Py_BEGIN_ALLOW_THREADS
    memset(ot, 0, (size_t)A.a[6].n * sizeof(double));
    for (Py_ssize_t p = 0; p < N; p++) {
        double t[3];
        double y0 = y[p], y1 = y[Ny + p], y2 = y[2 * Ny + p], y3 = y[3 * Ny + p], y4 = y[4 * Ny + p];
        basis_dual(T13 + 6 * p, y0, y1, y2, y3, y4, t);
        scatter(ot, Bas + 18 * p, pcol[p], fcol[p], t[0], t[1], t[2], 1.0);
        const double *e = E + 4 * p;
        os[p] = e[0] * y0 + e[1] * y1 + e[2] * y2 + e[3] * y3;
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

/* ---------------- the normal matrix ---------------- */

static PyObject *k_assemble(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrrrriiiwwwwwnn", "assemble", &A)) return NULL;
    /* Bas, T13, E, D, Ds, point, frame, pair, Hss, ut, Kpp, Kff, Kpf, lo, hi */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *D = A.a[3].f, *Ds = A.a[4].f;
    const int64_t *point = A.a[5].i, *frame = A.a[6].i, *pair = A.a[7].i;
    double *Hss = A.a[8].f, *ut = A.a[9].f, *Kpp = A.a[10].f, *Kff = A.a[11].f, *Kpf = A.a[12].f;
    Py_ssize_t N = A.a[3].sh[1], lo = A.n[0], hi = A.n[1];
    Py_BEGIN_ALLOW_THREADS
    memset(Kff, 0, (size_t)A.a[11].n * sizeof(double));
    for (Py_ssize_t p = lo; p < hi; p++) {
        double W[3][3], K[6][6], u[3];
        double d0 = D[p], d1 = D[N + p], d2 = D[2 * N + p], d3 = D[3 * N + p], d4 = D[4 * N + p];
        const double *e = E + 4 * p, *T = T13 + 6 * p, *B = Bas + 18 * p;
        double e0 = e[0], e1 = e[1], e2 = e[2], e3 = e[3];
        double h = Ds[p] + d0 * e0 * e0 + d1 * e1 * e1 + d2 * e2 * e2 + d3 * e3 * e3;
        Hss[p] = h;
        basis_dual(T, d0 * e0, d1 * e1, d2 * e2, d3 * e3, 0.0, u);
        double ut0 = u[0], ut1 = u[1], ut2 = u[2];
        double a0 = T[0], a1 = T[1], a2 = T[2], c0 = T[3], c1 = T[4], c2 = T[5];
        W[0][0] = d0 + d1 * a0 * a0 + d3 * c0 * c0 - ut0 * ut0 / h;
        W[1][1] = d2 + d1 * a1 * a1 + d3 * c1 * c1 - ut1 * ut1 / h;
        W[2][2] = d4 + d1 * a2 * a2 + d3 * c2 * c2 - ut2 * ut2 / h;
        W[0][1] = W[1][0] = d1 * a0 * a1 + d3 * c0 * c1 - ut0 * ut1 / h;
        W[0][2] = W[2][0] = d1 * a0 * a2 + d3 * c0 * c2 - ut0 * ut2 / h;
        W[1][2] = W[2][1] = d1 * a1 * a2 + d3 * c1 * c2 - ut1 * ut2 / h;
        ut[3 * p] = ut0;
        ut[3 * p + 1] = ut1;
        ut[3 * p + 2] = ut2;
        for (int i = 0; i < 6; i++) {
            double w0 = W[0][0] * B[i] + W[0][1] * B[6 + i] + W[0][2] * B[12 + i];
            double w1 = W[1][0] * B[i] + W[1][1] * B[6 + i] + W[1][2] * B[12 + i];
            double w2 = W[2][0] * B[i] + W[2][1] * B[6 + i] + W[2][2] * B[12 + i];
            for (int j = i; j < 6; j++) {
                double acc = B[j] * w0 + B[6 + j] * w1 + B[12 + j] * w2;
                K[i][j] = acc;
                K[j][i] = acc;
            }
        }
        double *kp = Kpp + 9 * point[p], *kf = Kff + 9 * frame[p], *kq = Kpf + 9 * pair[p];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                kp[3 * i + j] += K[i][j];
                kf[3 * i + j] += K[3 + i][3 + j];
                kq[3 * i + j] += K[i][3 + j];
            }
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_point_factor(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rdw", "point_factor", &A)) return NULL;
    const double *Kpp = A.a[0].f;
    double *L = A.a[1].f, reg = A.d[0];
    Py_ssize_t P = A.a[0].sh[0];
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < P; j++) {
        const double *k = Kpp + 9 * j;
        double k00 = k[0] + reg, k11 = k[4] + reg, k22 = k[8] + reg;
        double scale = pmax(fabs(k00) + fabs(k11) + fabs(k22), 1e-300);
        double x = k00;
        double l00 = sqrt(x > 1e-15 * scale ? x : BIG_PIVOT);
        double l10 = k[3] / l00;
        double l20 = k[6] / l00;
        x = k11 - l10 * l10;
        double l11 = sqrt(x > 1e-15 * scale ? x : BIG_PIVOT);
        double l21 = (k[7] - l20 * l10) / l11;
        x = k22 - l20 * l20 - l21 * l21;
        double l22 = sqrt(x > 1e-15 * scale ? x : BIG_PIVOT);
        double *l = L + 6 * j;
        l[0] = l00;
        l[1] = l10;
        l[2] = l11;
        l[3] = l20;
        l[4] = l21;
        l[5] = l22;
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_pair_v(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rriwnn", "pair_v", &A)) return NULL;
    /* L, Kpf, pair_point, V, lo, hi: the pairs lo..hi-1 */
    const double *L = A.a[0].f, *Kpf = A.a[1].f;
    const int64_t *pair_point = A.a[2].i;
    double *V = A.a[3].f;
    Py_ssize_t Q = A.a[1].sh[0], lo = A.n[0], hi = A.n[1];
    if (!sizes_ok(&A, 0 <= lo && lo <= hi && hi <= Q && A.a[2].n >= Q && A.a[3].n >= 9 * Q, "pair_v")) return NULL;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t q = lo; q < hi; q++) {
        const double *l = L + 6 * pair_point[q], *k = Kpf + 9 * q;
        double l00 = l[0], l10 = l[1], l11 = l[2], l20 = l[3], l21 = l[4], l22 = l[5];
        double *v = V + 9 * q;
        for (int b = 0; b < 3; b++) {
            double y0 = k[b] / l00;
            double y1 = (k[3 + b] - l10 * y0) / l11;
            double y2 = (k[6 + b] - l20 * y0 - l21 * y1) / l22;
            v[b] = y0;
            v[3 + b] = y1;
            v[6 + b] = y2;
        }
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_schur_dense_pairs(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "riirnwnn", "schur_dense_pairs", &A)) return NULL;
    /* V, pair_frame, pair_start, Kff, F, S, f_lo, f_hi: the block rows of the frames f_lo..f_hi-1 */
    const double *V = A.a[0].f, *Kff = A.a[3].f;
    const int64_t *pair_frame = A.a[1].i, *pair_start = A.a[2].i;
    double *S = A.a[4].f;
    Py_ssize_t F = A.n[0], npt = A.a[2].sh[0] - 1, ld = A.a[4].sh[1], f_lo = A.n[1], f_hi = A.n[2];
    if (!sizes_ok(&A, 0 <= f_lo && f_lo <= f_hi && f_hi <= F && A.a[4].n == 9 * F * F && A.a[4].sh[0] == 3 * F &&
                  ld == 3 * F && A.a[3].n >= 9 * F &&
                  npt >= 0 && A.a[1].n >= pair_start[npt] && A.a[0].n >= 9 * pair_start[npt], "schur_dense_pairs"))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    memset(S + 3 * f_lo * ld, 0, (size_t)(3 * (f_hi - f_lo) * ld) * sizeof(double));
    for (Py_ssize_t f = f_lo; f < f_hi; f++)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) S[(3 * f + i) * ld + 3 * f + j] = Kff[9 * f + 3 * i + j];
    for (Py_ssize_t pt = 0; pt < npt; pt++) {
        int64_t q0 = pair_start[pt], q1 = pair_start[pt + 1];
        for (int64_t qa = q0; qa < q1; qa++) {
            int64_t fa = pair_frame[qa];
            if (fa < f_lo) continue;
            if (fa >= f_hi) break; /* a point's pairs are sorted by frame */
            const double *a = V + 9 * qa;
            double a00 = a[0], a01 = a[1], a02 = a[2], a10 = a[3], a11 = a[4], a12 = a[5], a20 = a[6], a21 = a[7],
                   a22 = a[8];
            double *s0 = S + (3 * fa) * ld, *s1 = s0 + ld, *s2 = s1 + ld;
            for (int64_t qb = q0; qb <= qa; qb++) {
                int64_t rb = 3 * pair_frame[qb];
                const double *vb = V + 9 * qb;
                for (int c = 0; c < 3; c++) {
                    double v0 = vb[c], v1 = vb[3 + c], v2 = vb[6 + c];
                    s0[rb + c] -= a00 * v0 + a10 * v1 + a20 * v2;
                    s1[rb + c] -= a01 * v0 + a11 * v1 + a21 * v2;
                    s2[rb + c] -= a02 * v0 + a12 * v1 + a22 * v2;
                }
            }
        }
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_dense_v(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "riinwnn", "dense_v", &A)) return NULL;
    /* V, pair_start, pair_frame, F, Vd, p_lo, p_hi: the block rows of the points p_lo..p_hi-1 */
    const double *V = A.a[0].f;
    const int64_t *pair_start = A.a[1].i, *pair_frame = A.a[2].i;
    double *Vd = A.a[3].f;
    Py_ssize_t F = A.n[0], P = A.a[1].sh[0] - 1, ld = A.a[3].sh[1], p_lo = A.n[1], p_hi = A.n[2];
    if (!sizes_ok(&A, P >= 0 && 0 <= p_lo && p_lo <= p_hi && p_hi <= P && A.a[3].n == 9 * P * F &&
                  A.a[3].sh[0] == 3 * P && ld == 3 * F &&
                  A.a[2].n >= pair_start[P] && A.a[0].n >= 9 * pair_start[P], "dense_v"))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    memset(Vd + 3 * p_lo * ld, 0, (size_t)(3 * (p_hi - p_lo) * ld) * sizeof(double));
    for (Py_ssize_t j = p_lo; j < p_hi; j++)
        for (int64_t q = pair_start[j]; q < pair_start[j + 1]; q++) {
            int64_t f = pair_frame[q];
            if (f >= F) continue;
            for (int a = 0; a < 3; a++)
                for (int b = 0; b < 3; b++) Vd[(3 * j + a) * ld + 3 * f + b] = V[9 * q + 3 * a + b];
        }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

/* ---------------- block solves ---------------- */

static void points_forward(const double *rt, const double *L, Py_ssize_t P, const double *V, Py_ssize_t Q,
                           const int64_t *pair_point, const int64_t *pair_frame, Py_ssize_t F, double *Y,
                           double *rtf) {
    Py_ssize_t o = 3 * F;
    for (Py_ssize_t j = 0; j < P; j++) {
        const double *l = L + 6 * j;
        double y0 = rt[o + 3 * j] / l[0];
        double y1 = (rt[o + 3 * j + 1] - l[1] * y0) / l[2];
        double y2 = (rt[o + 3 * j + 2] - l[3] * y0 - l[4] * y1) / l[5];
        Y[3 * j] = y0;
        Y[3 * j + 1] = y1;
        Y[3 * j + 2] = y2;
    }
    memcpy(rtf, rt, (size_t)o * sizeof(double));
    for (Py_ssize_t q = 0; q < Q; q++) {
        int64_t f = pair_frame[q];
        if (f >= F) continue;
        const double *y = Y + 3 * pair_point[q], *v = V + 9 * q;
        for (int b = 0; b < 3; b++) rtf[3 * f + b] -= v[b] * y[0] + v[3 + b] * y[1] + v[6 + b] * y[2];
    }
}

static PyObject *k_points_forward(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriinww", "points_forward", &A)) return NULL;
    /* rt, L, V, pair_point, pair_frame, F, Y, rtf */
    if (!sizes_ok(&A, A.a[6].n == 3 * A.n[0] && A.a[0].n >= 3 * A.n[0] + 3 * A.a[1].sh[0] &&
                          A.a[5].n >= 3 * A.a[1].sh[0], "points_forward"))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    points_forward(A.a[0].f, A.a[1].f, A.a[1].sh[0], A.a[2].f, A.a[2].sh[0], A.a[3].i, A.a[4].i, A.n[0], A.a[5].f,
                   A.a[6].f);
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_solve_forward(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirriirrnwww", "solve_forward", &A)) return NULL;
    /* Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, r_theta, r_s, F, rt, Y, rtf */
    if (!sizes_ok(&A, A.a[11].n == A.a[9].n && A.a[13].n == 3 * A.n[0] &&
                          A.a[11].n >= 3 * A.n[0] + 3 * A.a[5].sh[0] && A.a[12].n >= 3 * A.a[5].sh[0], "solve_forward"))
        return NULL;
    const double *Bas = A.a[0].f, *ut = A.a[1].f, *Hss = A.a[2].f, *r_theta = A.a[9].f, *r_s = A.a[10].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *rt = A.a[11].f;
    Py_ssize_t N = A.a[2].sh[0];
    Py_BEGIN_ALLOW_THREADS
    memcpy(rt, r_theta, (size_t)A.a[11].n * sizeof(double));
    for (Py_ssize_t p = 0; p < N; p++) {
        double f = r_s[p] / Hss[p];
        scatter(rt, Bas + 18 * p, pcol[p], fcol[p], ut[3 * p], ut[3 * p + 1], ut[3 * p + 2], -f);
    }
    points_forward(rt, A.a[5].f, A.a[5].sh[0], A.a[6].f, A.a[6].sh[0], A.a[7].i, A.a[8].i, A.n[0], A.a[12].f,
                   A.a[13].f);
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static int points_backward(const double *L, Py_ssize_t P, const double *V, Py_ssize_t Q, const int64_t *pair_point,
                           const int64_t *pair_frame, Py_ssize_t F, const double *Y, const double *dtf,
                           double *dtheta) {
    Py_ssize_t o = 3 * F;
    double *Z = (double *)malloc((size_t)(3 * P + 1) * sizeof(double));
    if (!Z) return 0;
    memcpy(Z, Y, (size_t)(3 * P) * sizeof(double));
    for (Py_ssize_t q = 0; q < Q; q++) {
        int64_t f = pair_frame[q];
        if (f >= F) continue;
        double *z = Z + 3 * pair_point[q];
        const double *v = V + 9 * q;
        for (int a = 0; a < 3; a++) z[a] -= v[3 * a] * dtf[3 * f] + v[3 * a + 1] * dtf[3 * f + 1] + v[3 * a + 2] * dtf[3 * f + 2];
    }
    memcpy(dtheta, dtf, (size_t)o * sizeof(double));
    for (Py_ssize_t j = 0; j < P; j++) {
        const double *l = L + 6 * j;
        double x2 = Z[3 * j + 2] / l[5];
        double x1 = (Z[3 * j + 1] - l[4] * x2) / l[2];
        double x0 = (Z[3 * j] - l[1] * x1 - l[3] * x2) / l[0];
        dtheta[o + 3 * j] = x0;
        dtheta[o + 3 * j + 1] = x1;
        dtheta[o + 3 * j + 2] = x2;
    }
    free(Z);
    return 1;
}

static PyObject *k_points_backward(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rriinrrw", "points_backward", &A)) return NULL;
    /* L, V, pair_point, pair_frame, F, Y, dtf, dtheta */
    if (!sizes_ok(&A, A.a[5].n == 3 * A.n[0] && A.a[4].n >= 3 * A.a[0].sh[0] &&
                          A.a[6].n >= 3 * A.n[0] + 3 * A.a[0].sh[0], "points_backward"))
        return NULL;
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = points_backward(A.a[0].f, A.a[0].sh[0], A.a[1].f, A.a[1].sh[0], A.a[2].i, A.a[3].i, A.n[0], A.a[4].f,
                         A.a[5].f, A.a[6].f);
    Py_END_ALLOW_THREADS
    release(&A);
    if (!ok) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

static PyObject *k_solve_backward(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirriirrrnww", "solve_backward", &A)) return NULL;
    /* Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, Y, dtf, r_s, F, dtheta, ds */
    if (!sizes_ok(&A, A.a[10].n == 3 * A.n[0] && A.a[9].n >= 3 * A.a[5].sh[0] &&
                          A.a[12].n >= 3 * A.n[0] + 3 * A.a[5].sh[0], "solve_backward"))
        return NULL;
    const double *Bas = A.a[0].f, *ut = A.a[1].f, *Hss = A.a[2].f, *r_s = A.a[11].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *dtheta = A.a[12].f, *ds = A.a[13].f;
    Py_ssize_t N = A.a[2].sh[0];
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = points_backward(A.a[5].f, A.a[5].sh[0], A.a[6].f, A.a[6].sh[0], A.a[7].i, A.a[8].i, A.n[0], A.a[9].f,
                         A.a[10].f, dtheta);
    for (Py_ssize_t p = 0; p < N && ok; p++) {
        double g[6], b[3];
        const double *u = ut + 3 * p;
        gather(dtheta, pcol[p], fcol[p], g);
        basis_values(Bas + 18 * p, g, b);
        ds[p] = (r_s[p] - (u[0] * b[0] + u[1] * b[1] + u[2] * b[2])) / Hss[p];
    }
    Py_END_ALLOW_THREADS
    release(&A);
    if (!ok) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* ---------------- iterates ---------------- */

static PyObject *k_residuals(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirrrrrrrwwwwnn", "residuals", &A)) return NULL;
    /* Bas, T13, E, pcol, fcol, b, w, theta, s, z, y, ys, rp, gt, rd_s, out, lo, hi */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *bb = A.a[5].f, *w = A.a[6].f,
                 *theta = A.a[7].f, *s = A.a[8].f, *z = A.a[9].f, *y = A.a[10].f, *ys = A.a[11].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *rp = A.a[12].f, *gt = A.a[13].f, *rd_s = A.a[14].f, *out = A.a[15].f;
    Py_ssize_t Nb = A.a[5].sh[1], Nz = A.a[9].sh[1], Ny = A.a[10].sh[1], Nr = A.a[12].sh[1];
    Py_ssize_t lo = A.n[0], hi = A.n[1];
    Py_BEGIN_ALLOW_THREADS
    memset(gt, 0, (size_t)A.a[13].n * sizeof(double));
    double mp = 0.0, md = 0.0, pobj = 0.0, by = 0.0, zy = 0.0, mf = 0.0, chk = 0.0;
    for (Py_ssize_t p = lo; p < hi; p++) {
        int64_t pc = pcol[p], fc = fcol[p];
        double g[6], b[3], r[5], ax[5], t[3];
        gather(theta, pc, fc, g);
        basis_values(Bas + 18 * p, g, b);
        five_rows(T13 + 6 * p, b, r);
        double sp = s[p];
        const double *e = E + 4 * p;
        ax[0] = r[0] + e[0] * sp;
        ax[1] = r[1] + e[1] * sp;
        ax[2] = r[2] + e[2] * sp;
        ax[3] = r[3] + e[3] * sp;
        ax[4] = r[4];
        for (int k = 0; k < 5; k++) {
            double v = ax[k] + z[k * Nz + p] - bb[k * Nb + p];
            rp[k * Nr + p] = v;
            chk += v;
            mp = pmax(mp, fabs(v));
            by += bb[k * Nb + p] * y[k * Ny + p];
            zy += z[k * Nz + p] * y[k * Ny + p];
        }
        double y0 = y[p], y1 = y[Ny + p], y2 = y[2 * Ny + p], y3 = y[3 * Ny + p], y4 = y[4 * Ny + p];
        basis_dual(T13 + 6 * p, y0, y1, y2, y3, y4, t);
        scatter(gt, Bas + 18 * p, pc, fc, t[0], t[1], t[2], 1.0);
        double gs = e[0] * y0 + e[1] * y1 + e[2] * y2 + e[3] * y3;
        double v = gs + w[p] - ys[p];
        rd_s[p] = v;
        chk += v;
        md = pmax(md, fabs(v));
        mf = pmax(mf, fabs(gs - ys[p]));
        pobj += w[p] * sp;
        zy += sp * ys[p];
    }
    out[0] = mp;
    out[1] = md;
    out[2] = pobj;
    out[3] = by;
    out[4] = zy;
    out[5] = mf;
    out[6] = chk;
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_forward_observations(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirrrrrrrrrwwnn", "forward_observations", &A)) return NULL;
    /* Bas, T13, E, pcol, fcol, ut, Hss, D, rp, rd_s, z, s, rc, rcs, rs, acc, lo, hi */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *ut = A.a[5].f, *Hss = A.a[6].f, *D = A.a[7].f,
                 *rp = A.a[8].f, *rd_s = A.a[9].f, *z = A.a[10].f, *s = A.a[11].f, *rc = A.a[12].f,
                 *rcs = A.a[13].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *rs = A.a[14].f, *acc = A.a[15].f;
    Py_ssize_t ND = A.a[7].sh[1], Nr = A.a[8].sh[1], Nz = A.a[10].sh[1], Nc = A.a[12].sh[1];
    Py_ssize_t lo = A.n[0], hi = A.n[1];
    Py_BEGIN_ALLOW_THREADS
    memset(acc, 0, (size_t)A.a[15].n * sizeof(double));
    for (Py_ssize_t p = lo; p < hi; p++) {
        double q[5], t[3];
        for (int k = 0; k < 5; k++) q[k] = D[k * ND + p] * rp[k * Nr + p] - rc[k * Nc + p] / z[k * Nz + p];
        const double *e = E + 4 * p, *u = ut + 3 * p;
        double qs = e[0] * q[0] + e[1] * q[1] + e[2] * q[2] + e[3] * q[3];
        double v = -rd_s[p] - qs - rcs[p] / s[p];
        rs[p] = v;
        double f = v / Hss[p];
        basis_dual(T13 + 6 * p, q[0], q[1], q[2], q[3], q[4], t);
        scatter(acc, Bas + 18 * p, pcol[p], fcol[p], t[0] + f * u[0], t[1] + f * u[1], t[2] + f * u[2], 1.0);
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_backward_observations(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrriirrrrrrrrrrrwwwwwnn", "backward_observations", &A)) return NULL;
    /* Bas, T13, E, pcol, fcol, ut, Hss, dth, rs, rp, z, y, s, ys, rc, rcs, ds, dz, dy, dys, out, lo, hi */
    const double *Bas = A.a[0].f, *T13 = A.a[1].f, *E = A.a[2].f, *ut = A.a[5].f, *Hss = A.a[6].f,
                 *dth = A.a[7].f, *rs = A.a[8].f, *rp = A.a[9].f, *z = A.a[10].f, *y = A.a[11].f, *s = A.a[12].f,
                 *ys = A.a[13].f, *rc = A.a[14].f, *rcs = A.a[15].f;
    const int64_t *pcol = A.a[3].i, *fcol = A.a[4].i;
    double *ds = A.a[16].f, *dz = A.a[17].f, *dy = A.a[18].f, *dys = A.a[19].f, *out = A.a[20].f;
    Py_ssize_t Nr = A.a[9].sh[1], Nz = A.a[10].sh[1], Ny = A.a[11].sh[1], Nc = A.a[14].sh[1],
               Ndz = A.a[17].sh[1], Ndy = A.a[18].sh[1];
    Py_ssize_t lo = A.n[0], hi = A.n[1];
    Py_BEGIN_ALLOW_THREADS
    double ap = 1.0, ad = 1.0;
    for (Py_ssize_t p = lo; p < hi; p++) {
        double g[6], b[3], r[5], ax[5];
        const double *u = ut + 3 * p, *e = E + 4 * p;
        gather(dth, pcol[p], fcol[p], g);
        basis_values(Bas + 18 * p, g, b);
        double dsp = (rs[p] - (u[0] * b[0] + u[1] * b[1] + u[2] * b[2])) / Hss[p];
        ds[p] = dsp;
        five_rows(T13 + 6 * p, b, r);
        ax[0] = r[0] + e[0] * dsp;
        ax[1] = r[1] + e[1] * dsp;
        ax[2] = r[2] + e[2] * dsp;
        ax[3] = r[3] + e[3] * dsp;
        ax[4] = r[4];
        for (int k = 0; k < 5; k++) {
            double zk = z[k * Nz + p], yk = y[k * Ny + p];
            double dzk = -rp[k * Nr + p] - ax[k];
            double dyk = (-rc[k * Nc + p] - yk * dzk) / zk;
            dz[k * Ndz + p] = dzk;
            dy[k * Ndy + p] = dyk;
            ap = pmin(ap, -zk / negative(dzk));
            ad = pmin(ad, -yk / negative(dyk));
        }
        double dysp = (-rcs[p] - ys[p] * dsp) / s[p];
        dys[p] = dysp;
        ap = pmin(ap, -s[p] / negative(dsp));
        ad = pmin(ad, -ys[p] / negative(dysp));
    }
    out[0] = ap;
    out[1] = ad;
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

/* ---------------- elementwise steps of an iteration ---------------- */

static PyObject *k_products_after_step(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrrrdd", "products_after_step", &A)) return NULL;
    const double *z = A.a[0].f, *y = A.a[1].f, *dz = A.a[2].f, *dy = A.a[3].f;
    double ap = A.d[0], ad = A.d[1], acc = 0.0;
    Py_ssize_t n = A.a[0].n;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) acc += (z[i] + ap * dz[i]) * (y[i] + ad * dy[i]);
    Py_END_ALLOW_THREADS
    release(&A);
    return PyFloat_FromDouble(acc);
}

static PyObject *k_corrector_target(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrrrdw", "corrector_target", &A)) return NULL;
    const double *z = A.a[0].f, *y = A.a[1].f, *dz = A.a[2].f, *dy = A.a[3].f;
    double shift = A.d[0], *out = A.a[4].f;
    Py_ssize_t n = A.a[0].n;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) out[i] = z[i] * y[i] + dz[i] * dy[i] - shift;
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyObject *k_step(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "wrd", "step", &A)) return NULL;
    double *x = A.a[0].f, a = A.d[0];
    const double *dx = A.a[1].f;
    Py_ssize_t n = A.a[0].n;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) x[i] += a * dx[i];
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

/* ---------------- the decision stage ---------------- */

static PyObject *k_triangulation_sums(PyObject *self, PyObject *args) {
    Args A;
    if (!parse(args, "rrrirrrww", "triangulation_sums", &A)) return NULL;
    /* R, X, t, obs_point, uv, s, w, H6, g */
    const double *R = A.a[0].f, *X = A.a[1].f, *t = A.a[2].f, *uv = A.a[4].f, *s = A.a[5].f, *w = A.a[6].f;
    const int64_t *obs_point = A.a[3].i;
    double *H6 = A.a[7].f, *g = A.a[8].f;
    Py_ssize_t N = A.a[3].n;
    Py_BEGIN_ALLOW_THREADS
    memset(H6, 0, (size_t)A.a[7].n * sizeof(double));
    memset(g, 0, (size_t)A.a[8].n * sizeof(double));
    for (Py_ssize_t n = 0; n < N; n++) {
        int64_t p = obs_point[n];
        const double *Rn = R + 9 * n, *x = X + 3 * p, *tn = t + 3 * n;
        double x0 = x[0], x1 = x[1], x2 = x[2];
        double c0 = Rn[0] * x0 + Rn[1] * x1 + Rn[2] * x2 + tn[0];
        double c1 = Rn[3] * x0 + Rn[4] * x1 + Rn[5] * x2 + tn[1];
        double zc = Rn[6] * x0 + Rn[7] * x1 + Rn[8] * x2 + tn[2];
        double wk = zc > 0 ? w[n] : 0.0, zs = zc > 0 ? zc : 1.0;
        double u = c0 / zs, v = c1 / zs;
        double r0 = (uv[2 * n] - u) / s[n], r1 = (uv[2 * n + 1] - v) / s[n];
        double d = zs * s[n];
        double j00 = (Rn[0] - u * Rn[6]) / d, j01 = (Rn[3] - v * Rn[6]) / d;
        double j10 = (Rn[1] - u * Rn[7]) / d, j11 = (Rn[4] - v * Rn[7]) / d;
        double j20 = (Rn[2] - u * Rn[8]) / d, j21 = (Rn[5] - v * Rn[8]) / d;
        double *h = H6 + 6 * p, *gp = g + 3 * p;
        h[0] += (j00 * j00 + j01 * j01) * wk;
        h[1] += (j00 * j10 + j01 * j11) * wk;
        h[2] += (j00 * j20 + j01 * j21) * wk;
        h[3] += (j10 * j10 + j11 * j11) * wk;
        h[4] += (j10 * j20 + j11 * j21) * wk;
        h[5] += (j20 * j20 + j21 * j21) * wk;
        gp[0] += (j00 * r0 + j01 * r1) * wk;
        gp[1] += (j10 * r0 + j11 * r1) * wk;
        gp[2] += (j20 * r0 + j21 * r1) * wk;
    }
    Py_END_ALLOW_THREADS
    release(&A);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"extract", k_extract, METH_VARARGS, "extract(indptr, indices, data, N, M, pcol, fcol, lo, hi, G, E) -> code"},
    {"basis", k_basis, METH_VARARGS, "basis(G, Bas, T13) -> bool"},
    {"slack_basis", k_slack_basis, METH_VARARGS, "slack_basis(rows, sigma, order, l1, lo, hi, Bas, T13) -> code"},
    {"rows", k_rows, METH_VARARGS, "rows(Bas, T13, E, pcol, fcol, theta, s, out, lo, hi)"},
    {"rows_t", k_rows_t, METH_VARARGS, "rows_t(Bas, T13, E, pcol, fcol, y, out_theta, out_s)"},
    {"assemble", k_assemble, METH_VARARGS,
     "assemble(Bas, T13, E, D, Ds, point, frame, pair, Hss, ut, Kpp, Kff, Kpf, lo, hi)"},
    {"point_factor", k_point_factor, METH_VARARGS, "point_factor(Kpp, reg, L)"},
    {"pair_v", k_pair_v, METH_VARARGS, "pair_v(L, Kpf, pair_point, V, lo, hi)"},
    {"schur_dense_pairs", k_schur_dense_pairs, METH_VARARGS,
     "schur_dense_pairs(V, pair_frame, pair_start, Kff, F, S, f_lo, f_hi)"},
    {"dense_v", k_dense_v, METH_VARARGS, "dense_v(V, pair_start, pair_frame, F, Vd, p_lo, p_hi)"},
    {"points_forward", k_points_forward, METH_VARARGS, "points_forward(rt, L, V, pair_point, pair_frame, F, Y, rtf)"},
    {"solve_forward", k_solve_forward, METH_VARARGS,
     "solve_forward(Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, r_theta, r_s, F, rt, Y, rtf)"},
    {"points_backward", k_points_backward, METH_VARARGS,
     "points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dtheta)"},
    {"solve_backward", k_solve_backward, METH_VARARGS,
     "solve_backward(Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, Y, dtf, r_s, F, dtheta, ds)"},
    {"residuals", k_residuals, METH_VARARGS,
     "residuals(Bas, T13, E, pcol, fcol, b, w, theta, s, z, y, ys, rp, gt, rd_s, out, lo, hi)"},
    {"forward_observations", k_forward_observations, METH_VARARGS,
     "forward_observations(Bas, T13, E, pcol, fcol, ut, Hss, D, rp, rd_s, z, s, rc, rcs, rs, acc, lo, hi)"},
    {"backward_observations", k_backward_observations, METH_VARARGS,
     "backward_observations(Bas, T13, E, pcol, fcol, ut, Hss, dth, rs, rp, z, y, s, ys, rc, rcs, ds, dz, dy, dys, "
     "out, lo, hi)"},
    {"products_after_step", k_products_after_step, METH_VARARGS, "products_after_step(z, y, dz, dy, ap, ad) -> float"},
    {"corrector_target", k_corrector_target, METH_VARARGS, "corrector_target(z, y, dz, dy, shift, out)"},
    {"step", k_step, METH_VARARGS, "step(x, dx, a)"},
    {"triangulation_sums", k_triangulation_sums, METH_VARARGS, "triangulation_sums(R, X, t, obs_point, uv, s, w, H6, g)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ckernels",
                                    "Compiled kernels of the fast interior point and the decision stage.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__ckernels(void) { return PyModule_Create(&module); }
