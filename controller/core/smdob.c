/* The control law, one element at a time (smdob.h).  Each function mirrors, operation for
 * operation, its Python reference in controller/laws.py and controller/schemes.py, so the
 * double build computes what they compute, bit for bit. */
#include "smdob.h"

#include <math.h>

#ifdef SMDOB_FLOAT
#define R(c) c##f
#define EXP smdob_expf                /* the core's own (smdob_mathf.c): the same bits on every target */
#define LOG smdob_logf
#define SQRT sqrtf
#define FABS fabsf
#define EPS R(1.1920928955078125e-07)    /* 2**-23 */
#define ACCEPT R(2.44140625e-04)         /* 2**-12: a step this small is taken unevaluated */
#define TINY R(1e-37)
#define HUGE_R R(1e37)
#else
#define R(c) c
#define EXP exp
#define LOG log
#define SQRT sqrt
#define FABS fabs
#define EPS 2.220446049250313e-16        /* 2**-52 */
#define ACCEPT 1.4901161193847656e-08    /* 2**-26 */
#define TINY 1e-300
#define HUGE_R 1e300
#endif
#define TOLERANCE (R(4.0) * EPS)         /* relative size of a Newton step that counts as converged */
#define MAX_ITER 64

/* ---- the laws (notation of eq. 1: sig(e, p) = |e|**p sign(e)) ------------------------- */

smdob_real smdob_sgn(smdob_real e)
{
    if (e > R(0.0)) return R(1.0);
    if (e < R(0.0)) return R(-1.0);
    return e;                                                        /* 0 or NaN */
}

smdob_real smdob_sig_half(smdob_real e)
{
    if (e > R(0.0)) return SQRT(e);                                  /* sig(e, 1/2) */
    if (e < R(0.0)) return -SQRT(-e);
    return e;
}

void smdob_eso_rates(smdob_real xi, smdob_real a_hat, smdob_real rho, smdob_real lam1, smdob_real th1,
                     smdob_real *ds, smdob_real *da)
{
    smdob_real ax, sg, lg, g1, gt, r;
    if (xi == R(0.0) || FABS(xi) == (smdob_real)INFINITY) {         /* sig(0, p) = 0, sig(inf, p) = inf */
        *ds = a_hat + rho * (xi + xi);
        *da = rho * rho * (xi + xi);
        return;
    }
    ax = FABS(xi);
    sg = xi > R(0.0) ? R(1.0) : R(-1.0);                             /* NaN: lg is NaN, so is every term */
    lg = LOG(ax);
    g1 = sg * EXP(lam1 * lg);                                        /* sig(xi, lam1) */
    gt = sg * EXP(th1 * lg);                                         /* sig(xi, th1) */
    r = g1 / xi;                                                     /* |xi|**(lam1 - 1), Remark 5 */
    *ds = a_hat + rho * (g1 + gt);                                   /* (12), first line */
    *da = rho * rho * (g1 * r + gt * r);                             /* (12), second line: lam2, th2 */
}

static smdob_real smdob_output(smdob_real sbar, smdob_real a_hat, smdob_real integral, smdob_real c1, smdob_real c2)
{
    return -a_hat - c1 * smdob_sig_half(sbar) - c2 * integral;       /* (13) / (26) / (32) */
}

/* ---- explicit Euler: the paper's equations as written ------------------------------- */

static void eso_explicit(smdob_real y, smdob_real *s, smdob_real *a, const smdob_observer_params *p, smdob_real h)
{
    smdob_real ds, da;
    smdob_real xi = p->flip * (y - *s);                              /* (12); (24) as printed when flip = -1 */
    smdob_eso_rates(xi, *a, p->rho, p->lam1, p->th1, &ds, &da);      /* (12) / (24), Remark 5's exponents */
    *s = *s + h * ds;                                                /* (12), explicit Euler */
    *a = *a + h * da;
}

static smdob_real smdob_explicit(smdob_real y, smdob_real a, smdob_real *integral, const smdob_observer_params *p,
                                 smdob_real h)
{
    smdob_real sbar = y + a;                                         /* sbar = s + a_hat, (13), (26) */
    smdob_real d_hat = smdob_output(sbar, a, *integral, p->c1, p->c2); /* (13) / (26) / (32) */
    *integral = *integral + h * smdob_sgn(sbar);                     /* integral of sign(sbar) */
    return d_hat;
}

static smdob_real smeso_explicit(smdob_real y, smdob_observer_state *st, const smdob_observer_params *p,
                                 smdob_real h)
{
    smdob_real d_hat = smdob_explicit(y, st->a_hat, &st->integral, p, h); /* (13), from the held state */
    eso_explicit(y, &st->s_hat, &st->a_hat, p, h);                   /* (12) */
    return d_hat;
}

/* ---- substeps: n explicit steps of h / n on the within-period model y' = d_hat ------- */

static smdob_real smeso_substeps(smdob_real y, smdob_observer_state *st, const smdob_observer_params *p, int n)
{
    smdob_real hs = p->h / (smdob_real)n, acc = R(0.0), d_hat;
    int i;
    for (i = 0; i < n; i++) {
        d_hat = smeso_explicit(y, st, p, hs);                        /* (12), (13), h / n */
        y += hs * d_hat;
        acc += d_hat;
    }
    return acc / (smdob_real)n;
}

static smdob_real smdob_substeps(smdob_real y, smdob_real a, smdob_real *integral, const smdob_observer_params *p,
                                 int n)
{
    smdob_real hs = p->h / (smdob_real)n, acc = R(0.0), d_hat;
    int i;
    for (i = 0; i < n; i++) {
        d_hat = smdob_explicit(y, a, integral, p, hs);               /* (13), h / n */
        y += hs * d_hat;
        acc += d_hat;
    }
    return acc / (smdob_real)n;
}

/* ---- implicit: backward Euler, the set-valued sign solved exactly (docs/paper.md 7.1) - */

static smdob_real sig_exp(smdob_real e, smdob_real q)
{
    if (e == R(0.0)) return e;                                       /* sig(e, q) = sign(e) exp(q log|e|) */
    return e > R(0.0) ? EXP(q * LOG(e)) : -EXP(q * LOG(-e));
}

/* xi and the ESO rates' correction terms at u = sig(xi, lam2), eq. (12), with their
 * derivatives in u: t[0..5] = (xi, f1, f2, dxi, df1, df2). */
static void eso_terms(smdob_real u, const smdob_observer_params *p, smdob_real t[6])
{
    smdob_real r2 = p->rho * p->rho, q, e1, e2, e3, lg, sg, g1, g2, g3, r, xi;
    if (u == R(0.0)) {                                               /* every exponent in u is > 1 but lam2's */
        t[0] = t[1] = t[2] = t[3] = t[4] = R(0.0);
        t[5] = r2;
        return;
    }
    q = R(1.0) / p->lam2;
    e1 = p->lam1 * q;
    e2 = p->th1 * q;
    e3 = p->th2 * q;
    lg = LOG(FABS(u));
    sg = u > R(0.0) ? R(1.0) : R(-1.0);
    g1 = sg * EXP(e1 * lg);                                          /* sig(u, e1) */
    g2 = sg * EXP(e2 * lg);                                          /* sig(u, e2) */
    r = g1 / u;                                                      /* |u|**(e1 - 1), Remark 5 */
    if (TINY < r && r < HUGE_R) {
        xi = g1 * r;                                                 /* sig(u, 1 / lam2) */
        g3 = g2 / r;                                                 /* sig(u, e3) */
    } else {                                                         /* r under- or overflows: the powers */
        xi = sg * EXP(q * lg);
        g3 = sg * EXP(e3 * lg);
    }
    t[0] = xi;
    t[1] = p->rho * (g1 + g2);                                       /* (12), first line */
    t[2] = r2 * (u + g3);                                            /* (12), second line */
    t[3] = q * xi / u;
    t[4] = p->rho * (e1 * g1 + e2 * g2) / u;
    t[5] = r2 * (R(1.0) + e3 * g3 / u);
}

void smdob_super_twisting(smdob_real b, smdob_real h, smdob_real c1, smdob_real c2, smdob_real *sigma,
                          smdob_real *nu, smdob_real *slope)
{
    /* sigma + h c1 sig(sigma, 1/2) + h^2 c2 nu = b, nu in Sign(sigma), in closed form */
    smdob_real edge = h * h * c2, excess, r;
    if (FABS(b) <= edge) {                                           /* on the sliding surface */
        *sigma = R(0.0);
        *nu = b / edge;
        *slope = R(0.0);
        return;
    }
    excess = FABS(b) - edge;
    r = R(2.0) * excess / (h * c1 + SQRT(h * h * c1 * c1 + R(4.0) * excess)); /* no cancellation */
    *nu = b > R(0.0) ? R(1.0) : R(-1.0);
    *sigma = *nu * r * r;
    *slope = R(2.0) * r / (R(2.0) * r + h * c1);
}

/* The residual G(u) of the solve and its terms: g[0..8] = (G, dG/du, xi, dxi, f1, f2,
 * size, df1, df2).  mode 1: ESO + SMDOB; mode 2: the ESO alone (controller/schemes.py). */
static void residual(smdob_real u, int mode, smdob_real k_b, smdob_real k_s, const smdob_observer_params *p,
                     smdob_real g[9])
{
    smdob_real h = p->h, t[6], b, sigma, nu, slope;
    eso_terms(u, p, t);
    g[2] = t[0];
    g[3] = t[3];
    g[4] = t[1];
    g[5] = t[2];
    g[7] = t[4];
    g[8] = t[5];
    if (mode == 2) {
        g[6] = FABS(t[0]) + h * FABS(t[1]) + h * h * FABS(t[2]) + FABS(k_s);
        g[0] = t[0] + h * t[1] + h * h * t[2] + k_s;
        g[1] = t[3] + h * t[4] + h * h * t[5];
        return;
    }
    b = (h - h * h) * t[2] + k_b;
    smdob_super_twisting(b, h, p->c1, p->c2, &sigma, &nu, &slope);
    g[0] = t[0] + h * t[1] + (h + h * h) * t[2] + k_s - sigma;
    g[1] = t[3] + h * t[4] + (h + h * h - slope * (h - h * h)) * t[5];
    g[6] = FABS(t[0]) + h * FABS(t[1]) + (h + h * h) * FABS(t[2]) + FABS(k_s) + FABS(sigma) + slope * FABS(b);
}

static smdob_real newton(smdob_real x, smdob_real du, smdob_real df, smdob_real xi, smdob_real dxi,
                         const smdob_observer_params *p)
{
    if (dxi > df - dxi) return sig_exp(xi + dxi * du, p->lam2);      /* the step in xi, far from 0 */
    return x + du;                                                   /* in u, near 0 */
}

smdob_real smdob_root(smdob_real xi_start, int mode, smdob_real k_b, smdob_real k_s,
                      const smdob_observer_params *p, int take, int *evaluations, smdob_real *xi, smdob_real *f1,
                      smdob_real *f2)
{
    smdob_real end = sig_exp(xi_start, p->lam2), h = p->h, c, x, lo, hi, flo, fhi, step_old, accept, g[9], g2[9];
    smdob_real du, xn, th;
    int kept = 0, extra = 0, it;
    if (end == R(0.0)) {
        *evaluations = 0;
        *xi = *f1 = *f2 = R(0.0);
        return R(0.0);
    }
    /* start at the nearer of the bracket's far end and where the sig(xi, lam2) term alone puts the root */
    c = (mode == 1 ? h + h * h : h * h) * p->rho * p->rho;
    x = FABS(xi_start) < c * FABS(end) ? xi_start / c : end;
    if (end < R(0.0)) {
        lo = end;
        hi = R(0.0);
    } else {
        lo = R(0.0);
        hi = end;
    }
    flo = fhi = (smdob_real)NAN;                                     /* evaluated only if false position needs them */
    step_old = hi - lo;
    th = p->th1 > R(1.0) ? p->th1 : R(1.0);                          /* max(1, th1) */
    accept = take ? ACCEPT / (th / p->lam2) : R(-1.0);
    for (it = 0; it < MAX_ITER; it++) {
        residual(x, mode, k_b, k_s, p, g);
        if (FABS(g[0]) <= R(4.0) * EPS * g[6]) {                     /* G is 0 to the rounding of its terms */
            break;
        }
        if (g[0] < R(0.0)) {
            lo = x;
            flo = g[0];
            fhi = kept == 1 ? R(0.5) * fhi : fhi;                    /* Illinois */
            kept = 1;
        } else {
            hi = x;
            fhi = g[0];
            flo = kept == -1 ? R(0.5) * flo : flo;
            kept = -1;
        }
        du = g[1] > R(0.0) && isfinite(g[1]) ? -g[0] / g[1] : (smdob_real)INFINITY;
        xn = du != (smdob_real)INFINITY ? newton(x, du, g[1], g[2], g[3], p) : lo - R(1.0);
        if (lo <= xn && xn <= hi && FABS(xn - x) <= TOLERANCE * FABS(x)) {
            break;                                                   /* converged to rounding */
        }
        if (lo <= xn && xn <= hi && FABS(du) <= accept * FABS(x)) {
            /* the next error is of the step squared: take it, the terms by their Taylor step */
            *evaluations = it + 1 + extra;
            *xi = g[2] + g[3] * du;
            *f1 = g[4] + g[7] * du;
            *f2 = g[5] + g[8] * du;
            return xn;
        }
        if (!(lo < xn && xn < hi) || FABS(xn - x) > R(0.5) * step_old) {
            if (isnan(flo)) {
                residual(lo, mode, k_b, k_s, p, g2);
                flo = g2[0];
                extra++;
            }
            if (isnan(fhi)) {
                residual(hi, mode, k_b, k_s, p, g2);
                fhi = g2[0];
                extra++;
            }
            xn = lo - flo * (hi - lo) / (fhi - flo);                 /* false position */
            if (!(lo < xn && xn < hi)) xn = R(0.5) * (lo + hi);     /* bisect */
        }
        step_old = FABS(xn - x);
        if (xn == x || xn == lo || xn == hi) break;
        x = xn;
    }
    if (it == MAX_ITER) {
        residual(x, mode, k_b, k_s, p, g);
        *evaluations = MAX_ITER + 1 + extra;
    } else {
        *evaluations = it + 1 + extra;
    }
    *xi = g[2];
    *f1 = g[4];
    *f2 = g[5];
    return x;
}

static smdob_real smeso_implicit(smdob_real y, smdob_observer_state *st, const smdob_observer_params *p)
{
    smdob_real h = p->h, s = st->s_hat, a = st->a_hat, integral = st->integral;
    smdob_real k_b = y + (R(1.0) - h) * a - h * p->c2 * integral;
    smdob_real k_s = s + (R(1.0) + h) * a;
    smdob_real sigma, nu, slope, xi, f1, f2, a_new, sbar;
    int evaluations;
    smdob_super_twisting(k_b, h, p->c1, p->c2, &sigma, &nu, &slope);
    /* the root lies between xi = 0 and where the linear part alone puts it */
    smdob_root(sigma - k_s, 1, k_b, k_s, p, 1, &evaluations, &xi, &f1, &f2);
    a_new = a + h * f2;                                              /* (12), backward Euler */
    st->s_hat = s + h * (a_new + f1);                                /* (12), backward Euler */
    smdob_super_twisting((h - h * h) * f2 + k_b, h, p->c1, p->c2, &sbar, &nu, &slope); /* (13) at the new step */
    st->a_hat = a_new;
    st->integral = integral + h * nu;                                /* integral of sign(sbar+), (13) */
    return -a_new - p->c1 * smdob_sig_half(sbar) - p->c2 * st->integral; /* (13) / (26) / (32) */
}

static void eso_implicit(smdob_real y, smdob_real *s, smdob_real *a, const smdob_observer_params *p)
{
    /* xi + h f1 + h^2 f2 = y - s - h a, eq. (12) */
    smdob_real k_s = *s + p->h * *a - y, xi, f1, f2;
    int evaluations;
    smdob_root(-k_s, 2, R(0.0), k_s, p, 1, &evaluations, &xi, &f1, &f2);
    *s = y - xi;                                                     /* (12), backward Euler */
    *a = *a + p->h * f2;
}

static smdob_real smdob_implicit(smdob_real y, smdob_real a_hat, smdob_real *integral, const smdob_observer_params *p)
{
    smdob_real h = p->h, sbar, nu, slope;
    smdob_super_twisting(y + (R(1.0) - h) * a_hat - h * p->c2 * *integral, h, p->c1, p->c2, &sbar, &nu, &slope);
    *integral = *integral + h * nu;                                  /* integral of sign(sbar+), (13) */
    return -a_hat - p->c1 * smdob_sig_half(sbar) - p->c2 * *integral; /* (13) */
}

/* ---- one period of an observer, by its scheme ---------------------------------------- */

smdob_real smdob_smeso_step(const smdob_observer_params *p, smdob_observer_state *s, smdob_real y)
{
    if (p->scheme == SMDOB_IMPLICIT) return smeso_implicit(y, s, p);     /* (12), (13), backward Euler */
    if (p->scheme == SMDOB_SUBSTEPS) return smeso_substeps(y, s, p, p->substeps); /* (12), (13), h / n */
    return smeso_explicit(y, s, p, p->h);                                /* (12), (13), explicit Euler */
}

void smdob_eso_step(const smdob_observer_params *p, smdob_real y, smdob_real *s_hat, smdob_real *a_hat)
{
    int steps = p->scheme == SMDOB_SUBSTEPS ? p->substeps : 1, i;
    smdob_real h = p->h / (smdob_real)steps;                         /* h / 1 is h, exactly */
    if (p->scheme == SMDOB_IMPLICIT) {
        eso_implicit(y, s_hat, a_hat, p);                            /* (12) */
        return;
    }
    for (i = 0; i < steps; i++) eso_explicit(y, s_hat, a_hat, p, h); /* (12), on the held sample */
}

smdob_real smdob_smdob_step(const smdob_observer_params *p, smdob_real y, smdob_real a_hat, smdob_real *integral)
{
    if (p->scheme == SMDOB_IMPLICIT) return smdob_implicit(y, a_hat, integral, p);           /* (13) */
    if (p->scheme == SMDOB_SUBSTEPS) return smdob_substeps(y, a_hat, integral, p, p->substeps);
    return smdob_explicit(y, a_hat, integral, p, p->h);                                     /* (13) */
}

/* ---- the protocols ------------------------------------------------------------------ */

void smdob_none_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                     smdob_outputs *out)
{
    smdob_real ev = in->v - (-p->eta * in->ex + in->v_ff);           /* (7), (8) */
    smdob_real big_h = in->fx + p->eta * in->evc;                    /* (31) */
    (void)state;
    (void)start;
    out->command = -big_h - p->k * ev;                               /* baseline: (33), no estimates */
    out->sliding = ev;
    out->dh_hat = R(0.0);
}

void smdob_theorem7_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                         smdob_outputs *out)
{
    smdob_theorem7_state *st = (smdob_theorem7_state *)state;
    smdob_real ev = in->v - (-p->eta * in->ex + in->v_ff);           /* (7), (8) */
    smdob_real big_f = in->fx + p->eta * in->evc;                    /* (9) */
    smdob_real sv, df_hat, u;
    if (start) st->zv += ev;                                         /* sv(0) = 0, or the bridged sv */
    sv = st->zv - ev;                                                /* (11) */
    df_hat = smdob_smeso_step(&p->obs[0], &st->obs, sv);             /* (12), (13) */
    u = -big_f - df_hat - p->k * st->zv;                             /* (16) */
    st->zv += p->h * (big_f + u + df_hat);                           /* (10), explicit Euler */
    out->command = u;
    out->sliding = ev;
    out->dh_hat = R(0.0);
}

void smdob_theorem11_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                          smdob_outputs *out)
{
    smdob_theorem11_state *st = (smdob_theorem11_state *)state;
    smdob_real sx, dh_hat, ev, alpha, big_h, zeta, dbig_h, vr;
    if (start) st->zx += in->x;                                      /* sx(0) = 0, or the bridged sx */
    sx = st->zx - in->x;                                             /* (23) */
    dh_hat = smdob_smeso_step(&p->obs[0], &st->obs_x, sx);           /* (24), (26) */
    ev = in->v - (-p->eta * in->ex + in->v_ff);                      /* (29), ev of (30) */
    alpha = ev + dh_hat;                                             /* (30) */
    big_h = in->fx + p->eta * in->evc;                               /* (31) */
    if (start) st->alpha_hat += alpha;                               /* zeta(0) = 0, or the bridged zeta */
    zeta = st->alpha_hat - alpha;                                    /* (32) */
    dbig_h = smdob_smeso_step(&p->obs[1], &st->obs_alpha, zeta);     /* second ESO + SMDOB, (32) */
    vr = -big_h - dbig_h - p->k * st->alpha_hat;                     /* (33) */
    st->zx += p->h * (in->v + dh_hat);                               /* (22), explicit Euler */
    st->alpha_hat += p->h * (big_h + vr + dbig_h);                   /* (32), explicit Euler */
    out->command = vr;
    out->sliding = alpha;
    out->dh_hat = dh_hat;
}

const smdob_protocol_info smdob_protocols[] = {
    {"none", 0, smdob_none_step},
    {"theorem7", (int)(sizeof(smdob_theorem7_state) / sizeof(smdob_real)), smdob_theorem7_step},
    {"theorem11", (int)(sizeof(smdob_theorem11_state) / sizeof(smdob_real)), smdob_theorem11_step},
    {0, 0, 0},
};

/* ---- the leader-velocity estimator and the brackets --------------------------------- */

smdob_real smdob_cao_ren_step(smdob_real w, smdob_real d, smdob_real step, smdob_real degree, int implicit)
{
    /* w' = -beta sign(d) (Cao and Ren 2012); implicit: sign at the new step, neighbours held */
    if (implicit && FABS(d) <= degree * step) return w - d / degree; /* lands on agreement */
    return w - step * smdob_sgn(d);
}

void smdob_disagreement_rows(const smdob_real *z, const smdob_real *z0, const smdob_real *pin, const long *indptr,
                             const long *indices, const smdob_real *weights, int m, smdob_real *out, long lo,
                             long hi)
{
    long i, e;
    int j;
    for (i = lo; i < hi; i++) {
        for (j = 0; j < m; j++) {
            smdob_real zi = z[i * m + j];
            smdob_real acc = pin[i] * (zi - z0[j]);                  /* b_i (z_i - z0), eqs. (7), (9) */
            for (e = indptr[i]; e < indptr[i + 1]; e++)
                acc += weights[e] * (zi - z[indices[e] * m + j]);    /* sum_j a_ij (z_i - z_j) */
            out[i * m + j] = acc;
        }
    }
}

void smdob_row_brackets(const smdob_real *x, const smdob_real *v, const smdob_real *w, const smdob_real *nx,
                        const smdob_real *nv, const smdob_real *nw, int d, int m, const smdob_real *x0,
                        const smdob_real *v0, const smdob_real *wx, const smdob_real *ww, const smdob_real *pin,
                        int pinned, int estimated, smdob_real *ex, smdob_real *evc, smdob_real *ew)
{
    int j, r;
    for (j = 0; j < m; j++) {
        smdob_real a = R(0.0), b = R(0.0), c = R(0.0);
        if (pinned) {
            a = pin[0] * (x[j] - x0[j]);                             /* b_i (x_i - x0), (7), (29) */
            b = pin[0] * (v[j] - v0[j]);                             /* b_i (v_i - v0), (9), (31) */
            c = estimated ? pin[1] * (w[j] - v0[j]) : R(0.0);        /* b_i (w_i - v0), Cao-Ren */
        }
        for (r = 0; r < d; r++) {
            a += wx[r] * (x[j] - nx[r * m + j]);                     /* sum_j a_ij (x_i - x_j) */
            b += wx[r] * (v[j] - nv[r * m + j]);                     /* sum_j a_ij (v_i - v_j) */
            if (estimated) c += ww[r] * (w[j] - nw[r * m + j]);      /* sum_j a_ij (w_i - w_j) */
        }
        ex[j] = a;
        evc[j] = b;
        ew[j] = c;
    }
}

void smdob_pack_brackets(const smdob_real *xs, const smdob_real *vs, const smdob_real *ws, const smdob_real *x0,
                         const smdob_real *v0, const smdob_real *w_own, const long *own, const long *ptr,
                         const long *nbr, const long *nbr_w, const smdob_real *wx, const smdob_real *ww,
                         const smdob_real *pin, const char *pinned, int estimated, int k, int m, smdob_real *x,
                         smdob_real *v, smdob_real *ex, smdob_real *evc, smdob_real *ew)
{
    int r, j;
    long e;
    for (r = 0; r < k; r++) {
        long o = own[r];
        for (j = 0; j < m; j++) {
            smdob_real xi = xs[o * m + j], vi = vs[o * m + j], wi = w_own[r * m + j];
            smdob_real a = R(0.0), b = R(0.0), c = R(0.0);
            x[r * m + j] = xi;
            v[r * m + j] = vi;
            if (pinned[r]) {
                a = pin[2 * r] * (xi - x0[j]);                       /* b_i (x_i - x0), (7), (29) */
                b = pin[2 * r] * (vi - v0[j]);                       /* b_i (v_i - v0), (9), (31) */
                c = estimated ? pin[2 * r + 1] * (wi - v0[j]) : R(0.0); /* b_i (w_i - v0), Cao-Ren */
            }
            for (e = ptr[r]; e < ptr[r + 1]; e++) {
                long s = nbr[e], q = nbr_w[e];
                a += wx[e] * (xi - xs[s * m + j]);                   /* sum_j a_ij (x_i - x_j) */
                b += wx[e] * (vi - vs[s * m + j]);                   /* sum_j a_ij (v_i - v_j) */
                if (estimated)                                       /* sum_j a_ij (w_i - w_j) */
                    c += ww[e] * (wi - (q >= 0 ? ws[q * m + j] : w_own[(-1 - q) * m + j]));
            }
            ex[r * m + j] = a;
            evc[r * m + j] = b;
            ew[r * m + j] = c;
        }
    }
}

smdob_real smdob_van_der_pol(smdob_real x, smdob_real v, smdob_real a, smdob_real b, smdob_real bc)
{
    return (b - bc * x * x) * v - a * x;                             /* (38) */
}
