/* smdob: the control law of "A Novel Disturbance Observer for Multiagent Tracking Control
 * with Matched and Unmatched Uncertainties" as a C99 library (docs/paper.md).
 *
 * No allocation, no mutable globals, no I/O, no clock: every function works on the flat
 * structs its caller owns.  One source builds in double (the default) and, with
 * SMDOB_FLOAT defined, in float.  Compile with -ffp-contract=off and no fast-math: the
 * arithmetic is IEEE, operation for operation what controller/laws.py and
 * controller/schemes.py write.
 */
#ifndef SMDOB_H
#define SMDOB_H

#ifdef SMDOB_FLOAT
typedef float smdob_real;
#else
typedef double smdob_real;
#endif

/* The observers' discretisations (controller.scheme, docs/paper.md section 7.1). */
enum { SMDOB_EULER = 0, SMDOB_SUBSTEPS = 1, SMDOB_IMPLICIT = 2 };

/* One observer pair's constants: the ESO of eq. (12)/(24), the SMDOB of eq. (13)/(26)/(32).
 * flip = 1 gives eq. (12)'s xi = y - s_hat, flip = -1 eq. (24) as printed. */
typedef struct {
    smdob_real rho, lam1, th1, lam2, th2, c1, c2, h, flip;
    int scheme, substeps;
} smdob_observer_params;

typedef struct {
    smdob_real s_hat, a_hat, integral;
} smdob_observer_state;

/* A protocol's gains eta (eqs. 8, 29), k (eqs. 16, 33), its period h and its observers
 * (obs[0]: on sv of eq. 11 or sx of eq. 23; obs[1]: on zeta of eq. 32). */
typedef struct {
    smdob_real eta, k, h;
    smdob_observer_params obs[2];
} smdob_protocol_params;

/* One element's inputs: its state, the consensus brackets of eqs. (7)/(29) and (9)/(31),
 * the leader-velocity feedforward and the known drift f(x, v) of eq. (4). */
typedef struct {
    smdob_real x, v, ex, evc, v_ff, fx;
} smdob_inputs;

/* What a step writes: the command (u or vr), the sliding variable (ev, or alpha of
 * eq. 30) and the unmatched estimate (Theorem 11; 0 elsewhere). */
typedef struct {
    smdob_real command, sliding, dh_hat;
} smdob_outputs;

typedef struct {
    smdob_real zv;               /* auxiliary state of eq. (10) */
    smdob_observer_state obs;    /* ESO + SMDOB on sv, eqs. (12), (13) */
} smdob_theorem7_state;

typedef struct {
    smdob_real zx;               /* auxiliary state of eq. (22) */
    smdob_real alpha_hat;        /* auxiliary state of eq. (32) */
    smdob_observer_state obs_x;  /* ESO + SMDOB on sx, eqs. (24), (26) */
    smdob_observer_state obs_alpha; /* ESO + SMDOB on zeta, eq. (32) */
} smdob_theorem11_state;

/* A protocol's step on one element.  state points at the protocol's state struct, which
 * holds smdob_real fields only: n_state of them. */
typedef void (*smdob_step_fn)(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in,
                              int start, smdob_outputs *out);

typedef struct {
    const char *name;
    int n_state;
    smdob_step_fn step;
} smdob_protocol_info;

/* The protocols, by index; the list ends with a NULL name.  Constant. */
extern const smdob_protocol_info smdob_protocols[];

/* The laws (controller/laws.py). */
smdob_real smdob_sgn(smdob_real e);
smdob_real smdob_sig_half(smdob_real e);
void smdob_eso_rates(smdob_real xi, smdob_real a_hat, smdob_real rho, smdob_real lam1, smdob_real th1,
                     smdob_real *ds, smdob_real *da);

/* One period of the observers on one element (controller/schemes.py). */
smdob_real smdob_smeso_step(const smdob_observer_params *p, smdob_observer_state *s, smdob_real y);
void smdob_eso_step(const smdob_observer_params *p, smdob_real y, smdob_real *s_hat, smdob_real *a_hat);
smdob_real smdob_smdob_step(const smdob_observer_params *p, smdob_real y, smdob_real a_hat, smdob_real *integral);
void smdob_super_twisting(smdob_real b, smdob_real h, smdob_real c1, smdob_real c2, smdob_real *sigma,
                          smdob_real *nu, smdob_real *slope);
smdob_real smdob_root(smdob_real xi_start, int mode, smdob_real k_b, smdob_real k_s,
                      const smdob_observer_params *p, int take, int *evaluations, smdob_real *xi, smdob_real *f1,
                      smdob_real *f2);

/* The protocols on one element. */
void smdob_none_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                     smdob_outputs *out);
void smdob_theorem7_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                         smdob_outputs *out);
void smdob_theorem11_step(const smdob_protocol_params *p, smdob_real *state, const smdob_inputs *in, int start,
                          smdob_outputs *out);

/* The leader-velocity estimator of Cao and Ren (2012), one element: the new estimate. */
smdob_real smdob_cao_ren_step(smdob_real w, smdob_real d, smdob_real step, smdob_real degree, int implicit);

/* out_i = b_i (z_i - z0) + sum_j a_ij (z_i - z_j) over rows lo .. hi - 1 of the CSR graph
 * (indices[indptr[i] .. indptr[i + 1]), ascending j); z, out are n x m, row-major. */
void smdob_disagreement_rows(const smdob_real *z, const smdob_real *z0, const smdob_real *pin, const long *indptr,
                             const long *indices, const smdob_real *weights, int m, smdob_real *out, long lo,
                             long hi);

/* One follower's three brackets from the samples it received: ex of eqs. (7)/(29) on x,
 * evc of (9)/(31) on v and (estimated) the Cao-Ren estimator's on its own estimate w.
 * nx, nv, nw: d x m, row r the r-th in-neighbour's sample; wx, ww their weights;
 * pin = (b_i for the states, b_i for the estimate). */
void smdob_row_brackets(const smdob_real *x, const smdob_real *v, const smdob_real *w, const smdob_real *nx,
                        const smdob_real *nv, const smdob_real *nw, int d, int m, const smdob_real *x0,
                        const smdob_real *v0, const smdob_real *wx, const smdob_real *ww, const smdob_real *pin,
                        int pinned, int estimated, smdob_real *ex, smdob_real *evc, smdob_real *ew);

/* The brackets of k followers hosted together, from one set of samples, each read once:
 * row r's own state is slot own[r] of xs, vs (slots x m), its in-neighbours' the slots
 * nbr[ptr[r] .. ptr[r + 1]) (ascending j) and their estimates the slots nbr_w[...] of ws,
 * with weights wx, ww per edge and pin[2 r], pin[2 r + 1] = b_i for the states and the
 * estimate; w_own[r] is row r's own estimate, and a neighbour hosted in the same batch has
 * nbr_w = -1 - its row (its estimate read from w_own).  Writes x, v (the own states) and
 * ex, evc, ew (k x m): per row, the operations of smdob_row_brackets in the same order. */
void smdob_pack_brackets(const smdob_real *xs, const smdob_real *vs, const smdob_real *ws, const smdob_real *x0,
                         const smdob_real *v0, const smdob_real *w_own, const long *own, const long *ptr,
                         const long *nbr, const long *nbr_w, const smdob_real *wx, const smdob_real *ww,
                         const smdob_real *pin, const char *pinned, int estimated, int k, int m, smdob_real *x,
                         smdob_real *v, smdob_real *ex, smdob_real *evc, smdob_real *ew);

#ifdef SMDOB_FLOAT
/* The float build's exp and log (smdob_mathf.c): plain float arithmetic, within 1 ulp,
 * the same bits on the host and on a microcontroller. */
float smdob_expf(float x);
float smdob_logf(float x);
#endif

/* The known drift of eq. (38), f = -a x + b (1 - c x^2) v, as (b - bc x x) v - a x. */
smdob_real smdob_van_der_pol(smdob_real x, smdob_real v, smdob_real a, smdob_real b, smdob_real bc);

#endif
