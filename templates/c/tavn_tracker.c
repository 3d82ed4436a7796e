#include "tavn_tracker.h"

#include <math.h>
#include <string.h>

#include "tavn_model.h"
#include "tavn_tracker_params.h"
#include "tavn_util.h"

#define NX TAVN_NX
#define NU TAVN_NU
#define N TAVN_TRACKER_N
#define MAGIC 0x7461766e
#define TWO_PI TAVN_TWO_PI
#define ARMIJO 0.1          /* sufficient decrease: rejects the overshooting (GN) steps of a 2-cycle */
#define ALPHA_MIN 1e-3      /* the shortest step fraction the line search tries */

int tavn_tracker_sizeof(void) { return (int)sizeof(tavn_tracker); }

#ifdef TAVN_PLANNER_NSC
/* Soft state constraints (config constraints:, the planner's rows): row j is state
 * component sc_index[j] (kind 0) or the speed |(vx, vy, vz)| (kind 1) in [sc_lo, sc_hi]
 * at nodes 1..N (x_0 is the measured state), exact l1 penalty TAVN_PLANNER_SC_WEIGHT. */
#define NSC TAVN_PLANNER_NSC
#define SC_STEP_TOL 1e-9   /* a QP step violating no linearised row by more is their solution */
static const int sc_kind[NSC] = TAVN_PLANNER_SC_KIND;
static const int sc_index[NSC] = TAVN_PLANNER_SC_INDEX;
static const double sc_lo[NSC] = TAVN_PLANNER_SC_LO;
static const double sc_hi[NSC] = TAVN_PLANNER_SC_HI;

static const tavn_qp_rows sc_def = {NSC, sc_kind, sc_index, sc_lo, sc_hi,
                                    TAVN_PLANNER_SC_WEIGHT};

/* The l1 penalty of the plan's violations at nodes 1..N; their max into *vmax. */
static double sc_penalty(const tavn_tracker *t, double *vmax)
{
    return TAVN_PLANNER_SC_WEIGHT * tavn_qp_rows_violation(&sc_def, &t->x[0][0], 1, N, vmax);
}

/* The QP's rows linearised at the plan (tavn_qp_rows_linearise), nodes 0..N. */
static void sc_rows(tavn_tracker *t)
{
    tavn_qp_rows_linearise(&sc_def, t->sc, &t->x[0][0], 0, N);
}

/* The l1 penalty of the QP step's linearised rows; *worst: its largest violation. */
static double sc_step_penalty(const tavn_tracker *t, double *worst)
{
    int k, j, i;
    double s = 0.0;
    *worst = 0.0;
    for (k = 1; k <= N; ++k)
        for (j = 0; j < NSC; ++j) {
            const tavn_qp_sc *c = &t->sc[k];
            double y = 0.0, v = 0.0;
            for (i = 0; i < NX; ++i) y += c->C[NX * j + i] * t->st[k].dx[i];
            if (c->hi[j] < TAVN_QP_INF && y > c->hi[j]) v = y - c->hi[j];
            if (c->lo[j] > -TAVN_QP_INF && y < c->lo[j]) v = c->lo[j] - y;
            s += c->rho[j] * v;
            if (v > *worst) *worst = v;
        }
    return s;
}
#endif

/* The QP of the prepared plan from dx0: the forward pass (and active-set iterations) of
 * the preparation's factorisation; with state rows, when that step violates one, the QP
 * with the rows (the interior point: its solution replaces the step). */
static int solve_qp(tavn_tracker *t, const double *dx0)
{
    int s = tavn_qp_solve_factored(&t->qp, t->st, dx0);
#ifdef TAVN_PLANNER_NSC
    double worst;
    if ((s == TAVN_OK || s == TAVN_QP_MAX_ITER) && (sc_step_penalty(t, &worst), worst > SC_STEP_TOL)) {
        int iter = t->qp.iter;
        tavn_qp_set_state_constraints(&t->qp, t->sc, NSC);
        s = tavn_qp_solve_factored(&t->qp, t->st, dx0);
        tavn_qp_set_state_constraints(&t->qp, 0, 0);   /* the next preparation: no rows */
        t->qp.iter += iter;
    }
#endif
    return s;
}

/* 1 when every v[i] is finite: v * 0 is 0 for finite v, NaN for inf and NaN (independent
 * accumulators, no early exit: cheap for the model's outputs) */
static int finite_block(const double *v, int n)
{
    double z0 = 0.0, z1 = 0.0;
    int i;
    for (i = 0; i + 2 <= n; i += 2) {
        z0 += v[i] * 0.0;
        z1 += v[i + 1] * 0.0;
    }
    if (i < n) z0 += v[i] * 0.0;
    return z0 + z1 == 0.0;
}

static void hover(double *u0)
{
    u0[0] = 0.0;
    u0[1] = 0.0;
    u0[2] = 0.0;
    u0[3] = tavn_clampd(tavn_tracker_g, tavn_tracker_u_min[3], tavn_tracker_u_max[3]);
}

static int in_bounds(const double *u)
{
    int i;
    if (!tavn_finite_vec(u, NU)) return 0;
    for (i = 0; i < NU; ++i)
        if (!(u[i] >= tavn_tracker_u_min[i] && u[i] <= tavn_tracker_u_max[i])) return 0;
    return 1;
}

/* The safe command: the current plan's first input, else level hover. */
static void fallback(const tavn_tracker *t, double *u0)
{
    int i;
    if (in_bounds(t->u[0]))
        for (i = 0; i < NU; ++i) u0[i] = t->u[0][i];
    else
        hover(u0);
}

/* Restart the plan from level hover at x0 (after a failed solve). */
static void reset_plan(tavn_tracker *t, const double *x0)
{
    int k, i;
    double h[NU];
    hover(h);
    for (k = 0; k <= N; ++k) {
        for (i = 0; i < NX; ++i) t->x[k][i] = x0 ? x0[i] : 0.0;
        for (i = 3; i < 5; ++i) t->x[k][i] = 0.0;
        for (i = 6; i < 9; ++i) t->x[k][i] = 0.0;
        if (x0) t->x[k][5] = x0[5];
        if (k < N)
            for (i = 0; i < NU; ++i) { t->u[k][i] = h[i]; t->st[k].act[i] = 0; }
    }
    if (x0)
        for (i = 0; i < NX; ++i) t->x[0][i] = x0[i];
    t->prepared = 0;
    t->ls_ok = 0;
}

int tavn_tracker_init(tavn_tracker *t)
{
    int k, i;
    if (!t) return TAVN_ERR_NULL;
    memset(t, 0, sizeof *t);
    tavn_qp_setup(&t->qp, N, TAVN_TRACKER_QP_MAX_ITER);
    tavn_qp_set_structure(&t->qp, tavn_tracker_A_nz, tavn_tracker_B_nz);
    for (k = 0; k <= N; ++k) {
        const double *q = k < N ? tavn_tracker_Q : tavn_tracker_P;
        for (i = 0; i < NX; ++i) t->st[k].Q[i + NX * i] = q[i];
        if (k < N)
            for (i = 0; i < NU; ++i) t->st[k].R[i + NU * i] = tavn_tracker_R[i];
    }
    reset_plan(t, 0);
    for (k = 0; k <= N; ++k) {
        for (i = 0; i < NX; ++i) t->x_ref[k][i] = t->x[k][i];
        if (k < N)
            for (i = 0; i < NU; ++i) t->u_ref[k][i] = t->u[k][i];
    }
    t->magic = MAGIC;
    return TAVN_OK;
}

static int valid(const tavn_tracker *t)
{
    if (!t) return TAVN_ERR_NULL;
    if (t->magic != MAGIC) return TAVN_ERR_NOT_INITIALIZED;
    return tavn_qp_check_state(&t->qp, t->st, N, TAVN_TRACKER_QP_MAX_ITER);
}

int tavn_tracker_set_reference(tavn_tracker *t, int k, const double *x_ref, const double *u_ref)
{
    int s = valid(t), i;
    if (s) return s;
    if (k < 0 || k > N) return TAVN_ERR_RANGE;
    if (!x_ref || (k < N && !u_ref)) return TAVN_ERR_NULL;
    if ((s = tavn_check_input(x_ref, NX)) != 0) return s;
    if (k < N && (s = tavn_check_input(u_ref, NU)) != 0) return s;
    for (i = 0; i < NX; ++i) t->x_ref[k][i] = x_ref[i];
    if (k < N)
        for (i = 0; i < NU; ++i) t->u_ref[k][i] = u_ref[i];
    t->prepared = 0;
    t->ls_ok = 0;
    return TAVN_OK;
}

int tavn_tracker_set_disturbance(tavn_tracker *t, const double *f_ext)
{
    int s = valid(t), i;
    if (s) return s;
    if (!f_ext) return TAVN_ERR_NULL;
    if ((s = tavn_check_input(f_ext, 3)) != 0) return s;
    for (i = 0; i < 3; ++i) t->f_ext[i] = f_ext[i];
    t->prepared = 0;
    t->ls_ok = 0;
    return TAVN_OK;
}

int tavn_tracker_set_guess(tavn_tracker *t, int k, const double *x, const double *u)
{
    int s = valid(t), i;
    if (s) return s;
    if (k < 0 || k > N || (u && k == N)) return TAVN_ERR_RANGE;
    if (x && (s = tavn_check_input(x, NX)) != 0) return s;
    if (u) {
        if ((s = tavn_check_input(u, NU)) != 0) return s;
        if (!in_bounds(u)) return TAVN_ERR_INPUT_RANGE;
    }
    if (x)
        for (i = 0; i < NX; ++i) t->x[k][i] = x[i];
    if (u)
        for (i = 0; i < NU; ++i) t->u[k][i] = u[i];
    t->prepared = 0;
    t->ls_ok = 0;
    return TAVN_OK;
}

static int eval_stage(const double *x, const double *u, const double *f, double *xn, double *A, double *B)
{
    const casadi_real *arg[tavn_tracker_stage_SZ_ARG + 1];
    casadi_real *res[tavn_tracker_stage_SZ_RES + 1];
    casadi_int iw[tavn_tracker_stage_SZ_IW + 1];
    casadi_real w[tavn_tracker_stage_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = f;
    res[0] = xn;
    res[1] = A;
    res[2] = B;
    return tavn_tracker_stage(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

#ifdef TAVN_TRACKER_IMAGE
/* The perception-aware stage term, Gauss-Newton: Q_k = diag(w) + weight JᵀJ and
 * q_k += weight Jᵀr, with r = H^½(π(x_k, target) − p_i) and J = ∂r/∂x from the planner's
 * image residual.  No term at a stage whose target is nearer than min_depth (or behind
 * the camera), or before a target is set. */
/* The image term of stage k into its Gauss-Newton Q and q, its cost into *f (the merit's
 * objective, in the units of the state term: sum of w e^2). */
static int image_term(const tavn_tracker *t, int k, tavn_qp_stage *c, const double *w, double *f)
{
    const casadi_real *arg[tavn_tracker_image_SZ_ARG + 1];
    casadi_real *res[tavn_tracker_image_SZ_RES + 1];
    casadi_int iw[tavn_tracker_image_SZ_IW + 1];
    casadi_real wk[tavn_tracker_image_SZ_W + 1];
    double r[2], J[2 * NX], depth = 0.0;
    const double a = tavn_tracker_image_weight;
    int i, j;
    for (i = 0; i < NX * NX; ++i) c->Q[i] = 0.0;
    for (i = 0; i < NX; ++i) c->Q[i + NX * i] = w[i];
    if (!t->has_target) return TAVN_OK;
    arg[0] = t->x[k];
    arg[1] = t->target;
    arg[2] = tavn_tracker_image_p_i;
    res[0] = r;
    res[1] = J;
    res[2] = &depth;
    if (tavn_tracker_image(arg, res, iw, wk, 0)) return TAVN_MODEL_ERROR;
    if (!(depth >= tavn_tracker_image_min_depth) || !finite_block(r, 2) || !finite_block(J, 2 * NX))
        return TAVN_OK;
    for (j = 0; j < NX; ++j) {
        for (i = 0; i < NX; ++i)
            c->Q[i + NX * j] += a * (J[2 * i] * J[2 * j] + J[2 * i + 1] * J[2 * j + 1]);
        c->q[j] += a * (J[2 * j] * r[0] + J[2 * j + 1] * r[1]);
    }
    *f += a * (r[0] * r[0] + r[1] * r[1]);
    return TAVN_OK;
}
#endif

int tavn_tracker_preparation(tavn_tracker *t)
{
    int s = valid(t), k, i;
    double xn[NX], f = 0.0, cl1 = 0.0;
#ifdef TAVN_PLANNER_NSC
    double vmax;
#endif
    if (s) return s;
    t->prepared = 0;
    for (k = 0; k <= N; ++k) {
        tavn_qp_stage *c = &t->st[k];
        const double *w = k < N ? tavn_tracker_Q : tavn_tracker_P;
        for (i = 0; i < NX; ++i) {
            double e = t->x[k][i] - t->x_ref[k][i];
            if (i == 5) e = tavn_wrap(e);   /* yaw reference unwrapped next to the plan's yaw */
            c->q[i] = w[i] * e;
            f += c->q[i] * e;
        }
#ifdef TAVN_TRACKER_IMAGE
        if ((s = image_term(t, k, c, w, &f)) != 0) return s;
#endif
        if (k == N) break;
        if ((s = eval_stage(t->x[k], t->u[k], t->f_ext, xn, c->A, c->B)) != 0) return s;
        for (i = 0; i < NX; ++i) {
            c->b[i] = xn[i] - t->x[k + 1][i];
            cl1 += fabs(c->b[i]);
        }
        for (i = 0; i < NU; ++i) {
            c->r[i] = tavn_tracker_R[i] * (t->u[k][i] - t->u_ref[k][i]);
            f += c->r[i] * (t->u[k][i] - t->u_ref[k][i]);
            c->lb[i] = tavn_tracker_u_min[i] - t->u[k][i];
            c->ub[i] = tavn_tracker_u_max[i] - t->u[k][i];
            if (c->lb[i] > 0.0) c->lb[i] = 0.0;
            if (c->ub[i] < 0.0) c->ub[i] = 0.0;
        }
        if (!finite_block(c->A, NX * NX) || !finite_block(c->B, NX * NU) || !finite_block(c->b, NX))
            return TAVN_NONFINITE_RESULT;
    }
    t->f_cur = 0.5 * f;
    t->c_cur = cl1;
#ifdef TAVN_PLANNER_NSC
    sc_rows(t);
    t->p_cur = sc_penalty(t, &vmax);
    t->f_cur += t->p_cur;   /* the merit's objective: the cost and the l1 penalty */
#endif
    s = tavn_qp_factor(&t->qp, t->st);
    if (s) return s;
    t->prepared = 1;
    return TAVN_OK;
}

/* Repeated step at the same x0: while the merit at the prepared plan is not below the
 * Armijo line of the last step, halve that step (plan = its start + alpha step) and
 * prepare there again. */
static int line_search(tavn_tracker *t)
{
    int k, i, s;
    double phi = t->f_cur + t->mu * t->c_cur;
    while (!(phi <= t->phi_l + ARMIJO * t->alpha * t->dphi_l) && t->alpha > ALPHA_MIN
           && t->dphi_l < -1e-12 * (1.0 + fabs(t->phi_l))) {
        t->alpha *= 0.5;
        for (k = 0; k <= N; ++k) {
            for (i = 0; i < NX; ++i) t->x[k][i] = t->xl[k][i] + t->alpha * t->sx[k][i];
            if (k < N)
                for (i = 0; i < NU; ++i)
                    t->u[k][i] = tavn_clampd(t->ul[k][i] + t->alpha * t->su[k][i],
                                             tavn_tracker_u_min[i], tavn_tracker_u_max[i]);
        }
        if ((s = tavn_tracker_preparation(t)) != 0) return s;
        phi = t->f_cur + t->mu * t->c_cur;
        t->backtracks++;
    }
    return TAVN_OK;
}

/* Before a step from the prepared plan at x0 (= its x_0): remember its start, the l1
 * penalty (above the QP's costates) and the merit and its derivative along the step.
 * repeated: the last step was on this problem; a step that reverses it (cosine below
 * -1/2: a Gauss-Newton 2-cycle, where near the solution the merit changes at rounding
 * level only) is damped to half its length. */
static void remember_step(tavn_tracker *t, const double *x0, int repeated)
{
    int k, i;
    double lmax = 0.0, d = 0.0, dot = 0.0, n0 = 0.0, n1 = 0.0;
    if (repeated) {
        for (k = 0; k <= N; ++k) {
            for (i = 0; i < NX; ++i) {
                dot += t->sx[k][i] * t->st[k].dx[i];
                n0 += t->sx[k][i] * t->sx[k][i];
                n1 += t->st[k].dx[i] * t->st[k].dx[i];
            }
            if (k < N)
                for (i = 0; i < NU; ++i) {
                    dot += t->su[k][i] * t->st[k].du[i];
                    n0 += t->su[k][i] * t->su[k][i];
                    n1 += t->st[k].du[i] * t->st[k].du[i];
                }
        }
    }
    for (k = 1; k <= N; ++k)
        for (i = 0; i < NX; ++i)
            if (fabs(t->st[k].lam[i]) > lmax) lmax = fabs(t->st[k].lam[i]);
    if (t->mu < 1.1 * lmax) t->mu = 2.0 * lmax;
    for (k = 0; k <= N; ++k) {
        for (i = 0; i < NX; ++i) {
            t->xl[k][i] = t->x[k][i];
            t->sx[k][i] = t->st[k].dx[i];
            d += t->st[k].q[i] * t->st[k].dx[i];
        }
        if (k < N)
            for (i = 0; i < NU; ++i) {
                t->ul[k][i] = t->u[k][i];
                t->su[k][i] = t->st[k].du[i];
                d += t->st[k].r[i] * t->st[k].du[i];
            }
    }
#ifdef TAVN_PLANNER_NSC
    {
        /* the l1 penalty's directional derivative (bound): linearised minus current */
        double worst;
        d += sc_step_penalty(t, &worst) - t->p_cur;
    }
#endif
    for (i = 0; i < NX; ++i) t->x0l[i] = x0[i];
    t->phi_l = t->f_cur + t->mu * t->c_cur;
    t->dphi_l = d - t->mu * t->c_cur;
    t->alpha = 1.0;
    t->ls_ok = tavn_finite(t->phi_l) && tavn_finite(t->dphi_l);
    if (repeated && dot < -0.5 * sqrt(n0 * n1)) {
        for (k = 0; k <= N; ++k) {
            for (i = 0; i < NX; ++i) t->st[k].dx[i] *= 0.5;
            if (k < N)
                for (i = 0; i < NU; ++i) t->st[k].du[i] *= 0.5;
        }
        t->alpha = 0.5;
        t->backtracks++;
    }
}

static int same_vec(const double *a, const double *b, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (a[i] != b[i]) return 0;
    return 1;
}

int tavn_tracker_feedback(tavn_tracker *t, const double *x0, double *u0)
{
    int s = valid(t), k, i, repeated;
    double dx0[NX], m;
    if (s) {
        if (u0) hover(u0);
        return s;
    }
    if (!u0) return TAVN_ERR_NULL;
    fallback(t, u0);
    if (!x0) return (t->status = TAVN_ERR_NULL);
    if ((s = tavn_check_input(x0, NX)) != 0) return (t->status = s);
    t->backtracks = 0;
    if (!t->prepared) s = tavn_tracker_preparation(t);
    repeated = s == TAVN_OK && t->ls_ok && same_vec(x0, t->x0l, NX) && same_vec(x0, t->x[0], NX);
    if (repeated) s = line_search(t);   /* the same problem as the last step: test its merit */
    if (s == TAVN_OK) {
        /* the plan's yaw follows x0 by whole turns (the model and the cost are 2 pi periodic) */
        m = floor((x0[5] - t->x[0][5]) / TWO_PI + 0.5);
        if (m != 0.0)
            for (k = 0; k <= N; ++k) t->x[k][5] += m * TWO_PI;
        for (i = 0; i < NX; ++i) dx0[i] = x0[i] - t->x[0][i];
        s = solve_qp(t, dx0);
    }
    t->prepared = 0;
    t->ls_ok = 0;
    if (s == TAVN_OK && same_vec(x0, t->x[0], NX)) remember_step(t, x0, repeated);
    if (s == TAVN_QP_MAX_ITER) {
        /* keep the plan and send its first input (set by fallback() above); the QP's
         * active-set guess has moved on, so the next tick continues from it */
        return (t->status = s);
    }
    if (s == TAVN_OK) {
        for (k = 0; k <= N; ++k) {
            for (i = 0; i < NX; ++i) t->x[k][i] += t->st[k].dx[i];
            if (k < N)
                for (i = 0; i < NU; ++i)
                    t->u[k][i] = tavn_clampd(t->u[k][i] + t->st[k].du[i], tavn_tracker_u_min[i],
                                        tavn_tracker_u_max[i]);
        }
        for (i = 0; i < NX; ++i) t->x[0][i] = x0[i];
        for (i = 0; i < NU; ++i) u0[i] = t->u[0][i];
#ifdef TAVN_PLANNER_NSC
        sc_penalty(t, &t->violation);
        if (t->violation > TAVN_PLANNER_SC_TOL) s = TAVN_TRACKER_STATE_VIOLATION;
#endif
    } else {
        reset_plan(t, x0);
#ifdef TAVN_PLANNER_NSC
        sc_penalty(t, &t->violation);
#endif
    }
    return (t->status = s);
}

int tavn_tracker_step(tavn_tracker *t, const double *x0, double *u0)
{
    return tavn_tracker_feedback(t, x0, u0);
}

int tavn_tracker_shift(tavn_tracker *t)
{
    int s = valid(t), k, i;
    double xn[NX];
    if (s) return s;
    for (k = 0; k < N; ++k) {
        for (i = 0; i < NX; ++i) t->x[k][i] = t->x[k + 1][i];
        if (k < N - 1)
            for (i = 0; i < NU; ++i) {
                t->u[k][i] = t->u[k + 1][i];
                t->st[k].act[i] = t->st[k + 1].act[i];
            }
    }
    if (eval_stage(t->x[N - 1], t->u[N - 1], t->f_ext, xn, 0, 0) == TAVN_OK && tavn_finite_vec(xn, NX))
        for (i = 0; i < NX; ++i) t->x[N][i] = xn[i];
    t->prepared = 0;
    t->ls_ok = 0;
    return TAVN_OK;
}

int tavn_tracker_get_solution(const tavn_tracker *t, int k, double *x, double *u)
{
    int s = valid(t), i;
    if (s) return s;
    if (k < 0 || k > N) return TAVN_ERR_RANGE;
    if (x)
        for (i = 0; i < NX; ++i) x[i] = t->x[k][i];
    if (u && k < N)
        for (i = 0; i < NU; ++i) u[i] = t->u[k][i];
    return TAVN_OK;
}

int tavn_tracker_qp_info(const tavn_tracker *t, int *iterations, int *fallback_mode)
{
    int s = valid(t);
    if (s) return s;
    if (iterations) *iterations = t->qp.iter;
    if (fallback_mode) *fallback_mode = t->qp.fallback;
    return TAVN_OK;
}

int tavn_tracker_set_target(tavn_tracker *t, const double *target)
{
    int s = valid(t), i;
    if (s) return s;
    if (!target) return TAVN_ERR_NULL;
    if ((s = tavn_check_input(target, 3)) != 0) return s;
    for (i = 0; i < 3; ++i) t->target[i] = target[i];
    t->has_target = 1;
    t->prepared = 0;
    return TAVN_OK;
}

int tavn_tracker_backtracks(const tavn_tracker *t)
{
    return valid(t) ? 0 : t->backtracks;
}

double tavn_tracker_state_violation(const tavn_tracker *t)
{
    return valid(t) ? -1.0 : t->violation;
}
