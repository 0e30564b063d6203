/* The Python binding of the C core (controller/core/smdob.h): thin loops over the step
 * objects' (agents, m) arrays, which it reads through the buffer protocol, calling the
 * core once per element.  Built twice by pip install: controller.core64 (double) and
 * controller.core32 (float, SMDOB_FLOAT).  Bad arguments raise TypeError or ValueError
 * naming the argument; nothing here allocates on the step path. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <pthread.h>
#include <string.h>

#include "smdob.h"

#ifdef SMDOB_FLOAT
#define MODNAME "core32"
#define INIT PyInit_core32
#define REAL_FMT 'f'
#define REAL_NAME "float"
#else
#define MODNAME "core64"
#define INIT PyInit_core64
#define REAL_FMT 'd'
#define REAL_NAME "double"
#endif

#define MAX_BUFS 24
#define MAX_STATE 16
#define MAX_THREADS 16

typedef struct {
    Py_buffer b[MAX_BUFS];
    int n;
} Bufs;

static void release(Bufs *B)
{
    int i;
    for (i = 0; i < B->n; i++) PyBuffer_Release(&B->b[i]);
    B->n = 0;
}

/* kind: 'r' the core's real, 'i' a 64-bit integer, 'b' a bool.  n0, n1 < 0: any. */
static void *array(Bufs *B, PyObject *o, const char *name, int write, char kind, int ndim, Py_ssize_t n0,
                   Py_ssize_t n1)
{
    Py_buffer *b;
    char f;
    int ok;
    if (B->n >= MAX_BUFS) {
        PyErr_SetString(PyExc_RuntimeError, "too many arrays in one call");
        return NULL;
    }
    b = &B->b[B->n];
    if (PyObject_GetBuffer(o, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (write ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s array of %s", name, write ? " writable" : "",
                     kind == 'r' ? REAL_NAME : kind == 'i' ? "int64" : "bool");
        return NULL;
    }
    B->n++;
    f = b->format ? b->format[0] : 'B';
    if (f == '<' || f == '=' || f == '@') f = b->format[1];
    if (kind == 'r')
        ok = f == REAL_FMT && b->itemsize == (Py_ssize_t)sizeof(smdob_real);
    else if (kind == 'i')
        ok = (f == 'l' || f == 'q') && b->itemsize == 8;
    else
        ok = f == '?' && b->itemsize == 1;
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: expected an array of %s, got format %s", name,
                     kind == 'r' ? REAL_NAME : kind == 'i' ? "int64" : "bool", b->format ? b->format : "B");
        return NULL;
    }
    if (b->ndim != ndim || (n0 >= 0 && b->shape[0] != n0) || (ndim == 2 && n1 >= 0 && b->shape[1] != n1)) {
        PyErr_Format(PyExc_ValueError, "%s: expected a %d-d array of shape (%zd, %zd), got %d-d", name, ndim, n0,
                     n1, b->ndim);
        return NULL;
    }
    return b->buf;
}

static Py_ssize_t dim(Bufs *B, int k) { return B->b[B->n - 1].shape[k]; }

static int real_arg(PyObject *o, const char *name, smdob_real *out)
{
    double v = PyFloat_AsDouble(o);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected a number", name);
        return -1;
    }
    *out = (smdob_real)v;
    return 0;
}

static int int_arg(PyObject *o, const char *name, long *out)
{
    long v = PyLong_AsLong(o);
    if (v == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected an integer", name);
        return -1;
    }
    *out = v;
    return 0;
}

static int nargs_is(Py_ssize_t nargs, Py_ssize_t want, const char *fn)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd arguments, got %zd", fn, want, nargs);
        return -1;
    }
    return 0;
}

static const void *record(PyObject *o, const char *name, size_t size)
{
    if (!PyBytes_Check(o) || (size_t)PyBytes_GET_SIZE(o) != size) {
        PyErr_Format(PyExc_TypeError, "%s: expected the core's record (%zu bytes)", name, size);
        return NULL;
    }
    return PyBytes_AS_STRING(o);
}

#define REAL(i, name, var) if (real_arg(args[i], name, &var) < 0) return NULL
#define INT(i, name, var) if (int_arg(args[i], name, &var) < 0) return NULL

/* observer_params(rho, lam1, th1, lam2, th2, c1, c2, h, flip, scheme, substeps) -> bytes */
static PyObject *observer_params(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    smdob_observer_params p;
    long scheme, substeps;
    (void)self;
    if (nargs_is(nargs, 11, "observer_params") < 0) return NULL;
    memset(&p, 0, sizeof p);
    REAL(0, "rho", p.rho);
    REAL(1, "lam1", p.lam1);
    REAL(2, "th1", p.th1);
    REAL(3, "lam2", p.lam2);
    REAL(4, "th2", p.th2);
    REAL(5, "c1", p.c1);
    REAL(6, "c2", p.c2);
    REAL(7, "h", p.h);
    REAL(8, "flip", p.flip);
    INT(9, "scheme", scheme);
    INT(10, "substeps", substeps);
    if (scheme < SMDOB_EULER || scheme > SMDOB_IMPLICIT || substeps < 1) {
        PyErr_Format(PyExc_ValueError, "scheme %ld or substeps %ld out of range", scheme, substeps);
        return NULL;
    }
    p.scheme = (int)scheme;
    p.substeps = (int)substeps;
    return PyBytes_FromStringAndSize((const char *)&p, sizeof p);
}

/* protocol_params(eta, k, h, obs0 | None, obs1 | None) -> bytes */
static PyObject *protocol_params(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    smdob_protocol_params p;
    int i;
    (void)self;
    if (nargs_is(nargs, 5, "protocol_params") < 0) return NULL;
    memset(&p, 0, sizeof p);
    REAL(0, "eta", p.eta);
    REAL(1, "k", p.k);
    REAL(2, "h", p.h);
    for (i = 0; i < 2; i++) {
        const void *o;
        if (args[3 + i] == Py_None) continue;
        o = record(args[3 + i], "observer", sizeof(smdob_observer_params));
        if (!o) return NULL;
        memcpy(&p.obs[i], o, sizeof(smdob_observer_params));
    }
    return PyBytes_FromStringAndSize((const char *)&p, sizeof p);
}

/* protocols() -> ((name, n_state), ...) */
static PyObject *protocols(PyObject *self, PyObject *unused)
{
    PyObject *out = PyList_New(0);
    const smdob_protocol_info *q;
    (void)self;
    (void)unused;
    if (!out) return NULL;
    for (q = smdob_protocols; q->name; q++) {
        PyObject *item = Py_BuildValue("(si)", q->name, q->n_state);
        if (!item || PyList_Append(out, item) < 0) {
            Py_XDECREF(item);
            Py_DECREF(out);
            return NULL;
        }
        Py_DECREF(item);
    }
    return out;
}

static int n_protocols(void)
{
    int n = 0;
    while (smdob_protocols[n].name) n++;
    return n;
}

/* One protocol's step over rows lo .. hi - 1 of a batch: what a thread runs. */
typedef struct {
    const smdob_protocol_info *q;
    const smdob_protocol_params *p;
    int ns, m, start;
    smdob_real *st[MAX_STATE], *in[6];
    smdob_real *command, *sliding, *dh;
    long lo, hi;
} Rows;

static void *step_rows(void *arg)
{
    const Rows *r = (const Rows *)arg;
    smdob_real state[MAX_STATE];
    long i, e;
    int j, f;
    for (i = r->lo; i < r->hi; i++) {
        for (j = 0; j < r->m; j++) {
            smdob_inputs inp;
            smdob_outputs out;
            e = i * r->m + j;
            inp.x = r->in[0][e];
            inp.v = r->in[1][e];
            inp.ex = r->in[2][e];
            inp.evc = r->in[3][e];
            inp.v_ff = r->in[4][e];
            inp.fx = r->in[5][e];
            for (f = 0; f < r->ns; f++) state[f] = r->st[f][e];
            r->q->step(r->p, state, &inp, r->start, &out);
            for (f = 0; f < r->ns; f++) r->st[f][e] = state[f];
            r->command[e] = out.command;
            r->sliding[e] = out.sliding;
            if (r->dh) r->dh[e] = out.dh_hat;
        }
    }
    return NULL;
}

/* The rows of job in `threads` blocks, the first in this thread, without the GIL: the
 * elements are independent, so the values are the same for any number of threads. */
static void run_rows(const Rows *job, int threads)
{
    pthread_t tid[MAX_THREADS];
    Rows part[MAX_THREADS];
    long n = job->hi - job->lo;
    int t, started = 0;
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    if (threads < 1 || n < threads) threads = 1;
    Py_BEGIN_ALLOW_THREADS
    for (t = 0; t < threads; t++) {
        part[t] = *job;
        part[t].lo = job->lo + n * t / threads;
        part[t].hi = job->lo + n * (t + 1) / threads;
    }
    for (t = 1; t < threads; t++) {
        if (pthread_create(&tid[t], NULL, step_rows, &part[t]) != 0)
            step_rows(&part[t]);                                     /* no thread: in this one */
        else
            started |= 1 << t;
    }
    step_rows(&part[0]);
    for (t = 1; t < threads; t++)
        if (started & (1 << t)) pthread_join(tid[t], NULL);
    Py_END_ALLOW_THREADS
}

/* protocol_rows(kind, params, states, x, v, ex, evc, v_ff, fx, start, command, sliding, dh_hat | None, lo, hi,
 *               threads): rows lo .. hi - 1 of a batch, every array (agents, m); states the protocol's
 * state arrays in its struct's field order; threads: how many share the rows. */
static PyObject *protocol_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[] = {"x", "v", "ex", "evc", "v_ff", "model(x, v)"};
    Bufs B = {.n = 0};
    const smdob_protocol_params *p;
    const smdob_protocol_info *q;
    smdob_real *st[MAX_STATE], *in[6], *command, *sliding, *dh = NULL;
    long kind, start, lo, hi, threads;
    Py_ssize_t n, m;
    int f, ns;
    (void)self;
    if (nargs_is(nargs, 16, "protocol_rows") < 0) return NULL;
    INT(0, "kind", kind);
    if (kind < 0 || kind >= n_protocols()) {
        PyErr_Format(PyExc_ValueError, "kind: no protocol %ld in the core", kind);
        return NULL;
    }
    q = &smdob_protocols[kind];
    ns = q->n_state;
    if (!(p = record(args[1], "params", sizeof *p))) return NULL;
    if (!PyTuple_Check(args[2]) || PyTuple_GET_SIZE(args[2]) != ns) {
        PyErr_Format(PyExc_TypeError, "states: expected a tuple of the %d state arrays of %s", ns, q->name);
        return NULL;
    }
    INT(9, "start", start);
    INT(13, "lo", lo);
    INT(14, "hi", hi);
    INT(15, "threads", threads);
    if (!(in[0] = array(&B, args[3], "x", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    for (f = 1; f < 6; f++)
        if (!(in[f] = array(&B, args[3 + f], names[f], 0, 'r', 2, n, m))) goto fail;
    for (f = 0; f < ns; f++)
        if (!(st[f] = array(&B, PyTuple_GET_ITEM(args[2], f), "state", 1, 'r', 2, n, m))) goto fail;
    if (!(command = array(&B, args[10], "command", 1, 'r', 2, n, m))) goto fail;
    if (!(sliding = array(&B, args[11], "sliding", 1, 'r', 2, n, m))) goto fail;
    if (args[12] != Py_None && !(dh = array(&B, args[12], "dh_hat", 1, 'r', 2, n, m))) goto fail;
    if (lo < 0 || hi > n || lo > hi) {
        PyErr_Format(PyExc_ValueError, "rows %ld .. %ld: outside the batch's %zd", lo, hi, n);
        goto fail;
    }
    {
        Rows job = {q, p, ns, (int)m, (int)start, {0}, {0}, command, sliding, dh, lo, hi};
        memcpy(job.st, st, sizeof(smdob_real *) * (size_t)ns);
        memcpy(job.in, in, sizeof in);
        run_rows(&job, (int)threads);
    }
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* smeso_rows(params, y, s_hat, a_hat, integral, out): ESO + SMDOB, eqs. (12), (13). */
static PyObject *smeso_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    const smdob_observer_params *p;
    smdob_real *y, *s, *a, *in, *out;
    Py_ssize_t n, m, e;
    (void)self;
    if (nargs_is(nargs, 6, "smeso_rows") < 0) return NULL;
    if (!(p = record(args[0], "params", sizeof *p))) return NULL;
    if (!(y = array(&B, args[1], "y", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(s = array(&B, args[2], "s_hat", 1, 'r', 2, n, m)) || !(a = array(&B, args[3], "a_hat", 1, 'r', 2, n, m)) ||
        !(in = array(&B, args[4], "integral", 1, 'r', 2, n, m)) || !(out = array(&B, args[5], "out", 1, 'r', 2, n, m)))
        goto fail;
    for (e = 0; e < n * m; e++) {
        smdob_observer_state st = {s[e], a[e], in[e]};
        out[e] = smdob_smeso_step(p, &st, y[e]);                     /* (12), (13) */
        s[e] = st.s_hat;
        a[e] = st.a_hat;
        in[e] = st.integral;
    }
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* eso_rows(params, y, s_hat, a_hat): the ESO alone, eq. (12). */
static PyObject *eso_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    const smdob_observer_params *p;
    smdob_real *y, *s, *a;
    Py_ssize_t n, m, e;
    (void)self;
    if (nargs_is(nargs, 4, "eso_rows") < 0) return NULL;
    if (!(p = record(args[0], "params", sizeof *p))) return NULL;
    if (!(y = array(&B, args[1], "y", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(s = array(&B, args[2], "s_hat", 1, 'r', 2, n, m)) || !(a = array(&B, args[3], "a_hat", 1, 'r', 2, n, m)))
        goto fail;
    for (e = 0; e < n * m; e++) smdob_eso_step(p, y[e], &s[e], &a[e]); /* (12) */
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* smdob_rows(params, y, a_hat, integral, out): the SMDOB alone, eqs. (13)/(26)/(32). */
static PyObject *smdob_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    const smdob_observer_params *p;
    smdob_real *y, *a, *in, *out;
    Py_ssize_t n, m, e;
    (void)self;
    if (nargs_is(nargs, 5, "smdob_rows") < 0) return NULL;
    if (!(p = record(args[0], "params", sizeof *p))) return NULL;
    if (!(y = array(&B, args[1], "y", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(a = array(&B, args[2], "a_hat", 0, 'r', 2, n, m)) || !(in = array(&B, args[3], "integral", 1, 'r', 2, n, m)) ||
        !(out = array(&B, args[4], "out", 1, 'r', 2, n, m)))
        goto fail;
    for (e = 0; e < n * m; e++) out[e] = smdob_smdob_step(p, y[e], a[e], &in[e]); /* (13) */
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* cao_ren_rows(w, d, step, degree, implicit): the leader-velocity estimator, in place. */
static PyObject *cao_ren_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *w, *d, *degree, step;
    long implicit;
    Py_ssize_t n, m, i, j;
    (void)self;
    if (nargs_is(nargs, 5, "cao_ren_rows") < 0) return NULL;
    REAL(2, "step", step);
    INT(4, "implicit", implicit);
    if (!(w = array(&B, args[0], "w", 1, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(d = array(&B, args[1], "disagreement", 0, 'r', 2, n, m)) ||
        !(degree = array(&B, args[3], "degree", 0, 'r', 1, n, -1)))
        goto fail;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++)
            w[i * m + j] = smdob_cao_ren_step(w[i * m + j], d[i * m + j], step, degree[i], (int)implicit); /* Cao-Ren */
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* disagreement(z, z0, pin, indptr, indices, weights, out): every row's bracket. */
static PyObject *disagreement(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *z, *z0, *pin, *w, *out;
    long *indptr, *indices;
    Py_ssize_t n, m, edges;
    (void)self;
    if (nargs_is(nargs, 7, "disagreement") < 0) return NULL;
    if (!(z = array(&B, args[0], "z", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(z0 = array(&B, args[1], "z0", 0, 'r', 1, m, -1)) || !(pin = array(&B, args[2], "pinning", 0, 'r', 1, n, -1)) ||
        !(indptr = array(&B, args[3], "indptr", 0, 'i', 1, n + 1, -1)))
        goto fail;
    if (!(indices = array(&B, args[4], "indices", 0, 'i', 1, -1, -1))) goto fail;
    edges = dim(&B, 0);
    if (!(w = array(&B, args[5], "weights", 0, 'r', 1, edges, -1)) || !(out = array(&B, args[6], "out", 1, 'r', 2, n, m)))
        goto fail;
    if (indptr[0] != 0 || indptr[n] != edges) {
        PyErr_SetString(PyExc_ValueError, "indptr: does not span the edges");
        goto fail;
    }
    smdob_disagreement_rows(z, z0, pin, indptr, indices, w, (int)m, out, 0, n);
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* row_brackets(x, v, w, nx, nv, nw, x0, v0, wx, ww, pin, pinned, estimated, ex, evc, ew) */
static PyObject *row_brackets(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *x, *v, *w, *nx, *nv, *nw, *x0, *v0, *wx, *ww, *pin, *ex, *evc, *ew;
    long pinned, estimated;
    Py_ssize_t m, d;
    (void)self;
    if (nargs_is(nargs, 16, "row_brackets") < 0) return NULL;
    INT(11, "pinned", pinned);
    INT(12, "estimated", estimated);
    if (!(x = array(&B, args[0], "x", 0, 'r', 1, -1, -1))) goto fail;
    m = dim(&B, 0);
    if (!(nx = array(&B, args[3], "nx", 0, 'r', 2, -1, m))) goto fail;
    d = dim(&B, 0);
    if (!(v = array(&B, args[1], "v", 0, 'r', 1, m, -1)) || !(w = array(&B, args[2], "w", 0, 'r', 1, m, -1)) ||
        !(nv = array(&B, args[4], "nv", 0, 'r', 2, d, m)) || !(nw = array(&B, args[5], "nw", 0, 'r', 2, d, m)) ||
        !(x0 = array(&B, args[6], "x0", 0, 'r', 1, m, -1)) || !(v0 = array(&B, args[7], "v0", 0, 'r', 1, m, -1)) ||
        !(wx = array(&B, args[8], "wx", 0, 'r', 1, d, -1)) || !(ww = array(&B, args[9], "ww", 0, 'r', 1, d, -1)) ||
        !(pin = array(&B, args[10], "pin", 0, 'r', 1, 2, -1)) || !(ex = array(&B, args[13], "ex", 1, 'r', 2, 1, m)) ||
        !(evc = array(&B, args[14], "evc", 1, 'r', 2, 1, m)) || !(ew = array(&B, args[15], "ew", 1, 'r', 2, 1, m)))
        goto fail;
    smdob_row_brackets(x, v, w, nx, nv, nw, (int)d, (int)m, x0, v0, wx, ww, pin, (int)pinned, (int)estimated, ex,
                       evc, ew);
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* pack_brackets(xs, vs, ws, x0, v0, w_own, own, ptr, nbr, nbr_w, wx, ww, pin, pinned, estimated,
 *               x, v, ex, evc, ew): the brackets of several followers from one set of
 * samples; a neighbour hosted in the batch has nbr_w = -1 - its row (its estimate in w_own). */
static PyObject *pack_brackets(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *xs, *vs, *ws, *x0, *v0, *w_own, *wx, *ww, *pin, *x, *v, *ex, *evc, *ew;
    long *own, *ptr, *nbr, *nbr_w, estimated;
    char *pinned;
    Py_ssize_t k, m, slots, wslots, edges, r, e;
    (void)self;
    if (nargs_is(nargs, 20, "pack_brackets") < 0) return NULL;
    INT(14, "estimated", estimated);
    if (!(x = array(&B, args[15], "x", 1, 'r', 2, -1, -1))) goto fail;
    k = dim(&B, 0);
    m = dim(&B, 1);
    if (!(xs = array(&B, args[0], "xs", 0, 'r', 2, -1, m))) goto fail;
    slots = dim(&B, 0);
    if (!(ws = array(&B, args[2], "ws", 0, 'r', 2, -1, m))) goto fail;
    wslots = dim(&B, 0);
    if (!(ptr = array(&B, args[7], "ptr", 0, 'i', 1, k + 1, -1))) goto fail;
    edges = ptr[k];
    if (!(vs = array(&B, args[1], "vs", 0, 'r', 2, slots, m)) || !(x0 = array(&B, args[3], "x0", 0, 'r', 1, m, -1)) ||
        !(v0 = array(&B, args[4], "v0", 0, 'r', 1, m, -1)) || !(w_own = array(&B, args[5], "w_own", 0, 'r', 2, k, m)) ||
        !(own = array(&B, args[6], "own", 0, 'i', 1, k, -1)) || !(nbr = array(&B, args[8], "nbr", 0, 'i', 1, edges, -1)) ||
        !(nbr_w = array(&B, args[9], "nbr_w", 0, 'i', 1, edges, -1)) ||
        !(wx = array(&B, args[10], "wx", 0, 'r', 1, edges, -1)) || !(ww = array(&B, args[11], "ww", 0, 'r', 1, edges, -1)) ||
        !(pin = array(&B, args[12], "pin", 0, 'r', 2, k, 2)) || !(pinned = array(&B, args[13], "pinned", 0, 'b', 1, k, -1)) ||
        !(v = array(&B, args[16], "v", 1, 'r', 2, k, m)) || !(ex = array(&B, args[17], "ex", 1, 'r', 2, k, m)) ||
        !(evc = array(&B, args[18], "evc", 1, 'r', 2, k, m)) || !(ew = array(&B, args[19], "ew", 1, 'r', 2, k, m)))
        goto fail;
    for (r = 0; r < k; r++) {
        if (own[r] < 0 || own[r] >= slots || ptr[r] > ptr[r + 1]) goto bad;
        for (e = ptr[r]; e < ptr[r + 1]; e++)
            if (nbr[e] < 0 || nbr[e] >= slots || nbr_w[e] >= wslots || -1 - nbr_w[e] >= k) goto bad;
    }
    smdob_pack_brackets(xs, vs, ws, x0, v0, w_own, own, ptr, nbr, nbr_w, wx, ww, pin, pinned, (int)estimated, (int)k,
                        (int)m, x, v, ex, evc, ew);
    release(&B);
    Py_RETURN_NONE;
bad:
    PyErr_SetString(PyExc_ValueError, "pack_brackets: a slot or a row pointer is out of range");
fail:
    release(&B);
    return NULL;
}

/* van_der_pol(x, v, a, b, bc, out): the known drift of eq. (38), element by element. */
static PyObject *van_der_pol(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *x, *v, *a, *b, *bc, *out;
    Py_ssize_t n, m, e;
    (void)self;
    if (nargs_is(nargs, 6, "van_der_pol") < 0) return NULL;
    if (!(x = array(&B, args[0], "x", 0, 'r', 2, -1, -1))) goto fail;
    n = dim(&B, 0);
    m = dim(&B, 1);
    if (!(v = array(&B, args[1], "v", 0, 'r', 2, n, m)) || !(a = array(&B, args[2], "a", 0, 'r', 2, n, m)) ||
        !(b = array(&B, args[3], "b", 0, 'r', 2, n, m)) || !(bc = array(&B, args[4], "bc", 0, 'r', 2, n, m)) ||
        !(out = array(&B, args[5], "out", 1, 'r', 2, n, m)))
        goto fail;
    for (e = 0; e < n * m; e++) out[e] = smdob_van_der_pol(x[e], v[e], a[e], b[e], bc[e]); /* (38) */
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* elementary(which, x, out): out = exp(x) (which 0) or log(x) (which 1), element by element,
 * as the core computes them: the host's libm in double, smdob_mathf.c in float. */
static PyObject *elementary(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Bufs B = {.n = 0};
    smdob_real *x, *out;
    Py_ssize_t n, e;
    long which;
    (void)self;
    if (nargs_is(nargs, 3, "elementary") < 0) return NULL;
    INT(0, "which", which);
    if (which != 0 && which != 1) {
        PyErr_SetString(PyExc_ValueError, "which: 0 (exp) or 1 (log)");
        return NULL;
    }
    if (!(x = array(&B, args[1], "x", 0, 'r', 1, -1, -1))) goto fail;
    n = dim(&B, 0);
    if (!(out = array(&B, args[2], "out", 1, 'r', 1, n, -1))) goto fail;
#ifdef SMDOB_FLOAT
    for (e = 0; e < n; e++) out[e] = which ? smdob_logf(x[e]) : smdob_expf(x[e]);
#else
    for (e = 0; e < n; e++) out[e] = which ? log(x[e]) : exp(x[e]);
#endif
    release(&B);
    Py_RETURN_NONE;
fail:
    release(&B);
    return NULL;
}

/* Scalars, for the back-to-back tests against controller/laws.py and schemes.py. */

static PyObject *smeso(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const smdob_observer_params *p;
    smdob_observer_state st;
    smdob_real y, d;
    (void)self;
    if (nargs_is(nargs, 5, "smeso") < 0) return NULL;
    if (!(p = record(args[0], "params", sizeof *p))) return NULL;
    REAL(1, "y", y);
    REAL(2, "s_hat", st.s_hat);
    REAL(3, "a_hat", st.a_hat);
    REAL(4, "integral", st.integral);
    d = smdob_smeso_step(p, &st, y);
    return Py_BuildValue("(dddd)", (double)d, (double)st.s_hat, (double)st.a_hat, (double)st.integral);
}

static PyObject *root(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const smdob_observer_params *p;
    smdob_real xi_start, k_b, k_s, u, xi, f1, f2;
    long mode, take;
    int evaluations;
    (void)self;
    if (nargs_is(nargs, 6, "root") < 0) return NULL;
    if (!(p = record(args[0], "params", sizeof *p))) return NULL;
    REAL(1, "xi_start", xi_start);
    INT(2, "mode", mode);
    REAL(3, "k_b", k_b);
    REAL(4, "k_s", k_s);
    INT(5, "take", take);
    u = smdob_root(xi_start, (int)mode, k_b, k_s, p, (int)take, &evaluations, &xi, &f1, &f2);
    return Py_BuildValue("(diddd)", (double)u, evaluations, (double)xi, (double)f1, (double)f2);
}

static PyObject *super_twisting(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    smdob_real b, h, c1, c2, sigma, nu, slope;
    (void)self;
    if (nargs_is(nargs, 4, "super_twisting") < 0) return NULL;
    REAL(0, "b", b);
    REAL(1, "h", h);
    REAL(2, "c1", c1);
    REAL(3, "c2", c2);
    smdob_super_twisting(b, h, c1, c2, &sigma, &nu, &slope);
    return Py_BuildValue("(ddd)", (double)sigma, (double)nu, (double)slope);
}

static PyObject *eso_rates(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    smdob_real xi, a, rho, lam1, th1, ds, da;
    (void)self;
    if (nargs_is(nargs, 5, "eso_rates") < 0) return NULL;
    REAL(0, "xi", xi);
    REAL(1, "a_hat", a);
    REAL(2, "rho", rho);
    REAL(3, "lam1", lam1);
    REAL(4, "th1", th1);
    smdob_eso_rates(xi, a, rho, lam1, th1, &ds, &da);
    return Py_BuildValue("(dd)", (double)ds, (double)da);
}

#define FAST(name) {#name, (PyCFunction)(void (*)(void))name, METH_FASTCALL, NULL}

static PyMethodDef methods[] = {
    FAST(observer_params), FAST(protocol_params), {"protocols", protocols, METH_NOARGS, NULL},
    FAST(protocol_rows), FAST(smeso_rows), FAST(eso_rows), FAST(smdob_rows), FAST(cao_ren_rows),
    FAST(disagreement), FAST(row_brackets), FAST(pack_brackets), FAST(van_der_pol), FAST(smeso), FAST(root),
    FAST(super_twisting), FAST(eso_rates), FAST(elementary), {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, MODNAME, "The C core of the control law.", -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC INIT(void)
{
    PyObject *mod = PyModule_Create(&module);
    if (!mod) return NULL;
    if (PyModule_AddStringConstant(mod, "real", REAL_NAME) < 0 ||
        PyModule_AddIntConstant(mod, "max_state", MAX_STATE) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
