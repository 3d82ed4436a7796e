#include "tavn_planner.h"

#include <math.h>
#include <string.h>

#include "tavn_model.h"
#include "tavn_planner_params.h"
#include "tavn_util.h"

#define NX TAVN_NX
#define NU TAVN_NU
#define N TAVN_PLANNER_N
#define MAGIC 0x74706c6e
#define DEPTH_MIN 0.05      /* m: the target must stay this far in front of the camera */
#define ARMIJO 1e-4
#define MAX_BACKTRACK 30
#define NEWTON_SWITCH 1e30 /* KKT level for Newton steps: from the 2nd iteration (theta blends to GN) */
#define FEAS_TOL 1e-10      /* max |dynamics defect| and |x_N - x_goal| at convergence */
#define THETA_MIN 0.02     /* Newton-Hessian weight below which the Hessian is Gauss-Newton */
#define THETA_STEP_FAR 0.25 /* the blend's factor per failed QP (and 1/x per full step) ... */
#define THETA_STEP_NEAR 0.7 /* ... and once the iterate's max defect is <= THETA_NEAR */
#define THETA_NEAR 1e-3
#define NEWTON_TERMINAL_WEIGHT 1e7  /* convexifies the Riccati tail (solution unchanged) */
#define ELASTIC_WEIGHT 1e4  /* terminal penalty (relative) when the exact terminal QP is singular */
#define PRECHECK 1e3        /* KKT-test the full step with the plain model when stat² <= this tol */
#define CUT_FEAS 1e-6       /* l1 dynamics defects + terminal gap of a "feasible" iterate */
#define SLOW_RATE 0.25      /* KKT ratio of a full exact-Newton step that counts as slow ... */
#define SLOW_STEPS 2        /* ... this many in a row: Newton Hessians with the full substeps */
#define OUT_OF_REACH 0.5    /* elastic QP leaving this fraction of the terminal gap: still unreachable */
#define DECREMENT_TOL 1e-13 /* Newton decrement (relative) below the merit's rounding: converged */
#define RESTORE_ITER 20     /* feasibility restoration: Gauss-Newton steps on the defects alone */
#define RESTORE_GAP_WEIGHT 1e6  /* its terminal-gap weight, the goal out of reach (R: 2-150) */
#define RESTORE_PROGRESS 0.05   /* least fraction of the infeasibility a restoration step removes */
/* A crawl: CRAWL_STEPS steps in a row of at most CRAWL_ALPHA from nearly feasible iterates
 * (max defect <= THETA_NEAR).  The next rolled-out full step is then taken without the
 * merit test, a nonmonotone step as in the watchdog technique (Chamberlain et al.), but
 * not undone: undoing it when the merit was not below the iterate's before it within 5,
 * 10 or 20 iterations solved fewer field problems than keeping it */
#define CRAWL_ALPHA 0.25
#define CRAWL_STEPS 3
#define N_STARTS 5          /* warm, cold, yaw towards the target, PBVS poses, time-scaled last;
                             * then the cold start restored to feasibility first (index 5) */

int tavn_planner_sizeof(void) { return (int)sizeof(tavn_planner); }

#ifdef TAVN_PLANNER_NSC
/* Soft state constraints (config constraints:): row j is state component sc_index[j]
 * (kind 0) or the speed |(vx, vy, vz)| (kind 1) in [sc_lo, sc_hi] at nodes 1..N, with
 * the exact l1 penalty TAVN_PLANNER_SC_WEIGHT in the objective. */
#define NSC TAVN_PLANNER_NSC
static const int sc_kind[NSC] = TAVN_PLANNER_SC_KIND;
static const int sc_index[NSC] = TAVN_PLANNER_SC_INDEX;
static const double sc_lo[NSC] = TAVN_PLANNER_SC_LO;
static const double sc_hi[NSC] = TAVN_PLANNER_SC_HI;

static const tavn_qp_rows sc_def = {NSC, sc_kind, sc_index, sc_lo, sc_hi,
                                    TAVN_PLANNER_SC_WEIGHT};

/* Sum (l1) and max of the rows' violations over nodes 1..N of X. */
static double sc_violation(const double *X, double *vmax)
{
    return tavn_qp_rows_violation(&sc_def, X, 1, N, vmax);
}

/* The QP's rows linearised at the iterate (tavn_qp_rows_linearise), nodes 1..N. */
static void sc_rows(tavn_planner *p)
{
    tavn_qp_rows_linearise(&sc_def, p->sc, &p->x[0][0], 1, N);
}

static double sc_penalty(const double *X)
{
    double vmax;
    return TAVN_PLANNER_SC_WEIGHT * sc_violation(X, &vmax);
}
#else
#define NSC 0
#endif

static int valid(const tavn_planner *p)
{
    if (!p) return TAVN_ERR_NULL;
    if (p->magic != MAGIC) return TAVN_ERR_NOT_INITIALIZED;
    return tavn_qp_check_state(&p->qp, p->st, N, TAVN_PLANNER_QP_MAX_ITER);
}

/* The QP's set-up, its stages and the multipliers cleared: nothing of an earlier solve
 * (active sets, the interior point's slacks and multipliers) reaches the next. */
static void clear_qp(tavn_planner *p)
{
    memset(p->st, 0, sizeof p->st);
    memset(p->lam, 0, sizeof p->lam);
    tavn_qp_setup(&p->qp, N, TAVN_PLANNER_QP_MAX_ITER);
    tavn_qp_set_structure(&p->qp, tavn_planner_A_nz, tavn_planner_B_nz);
#ifdef TAVN_PLANNER_NSC
    tavn_qp_set_state_constraints(&p->qp, p->sc, NSC);
#endif
}

int tavn_planner_init(tavn_planner *p)
{
    int k, i;
    if (!p) return TAVN_ERR_NULL;
    memset(p, 0, sizeof *p);
    clear_qp(p);
    p->fb = HUGE_VAL;
    p->start = -1;
    for (k = 0; k < N; ++k)
        for (i = 0; i < NU; ++i) p->u[k][i] = tavn_clampd(tavn_planner_u_ref[i],
                                                         tavn_planner_u_min[i], tavn_planner_u_max[i]);
    p->magic = MAGIC;
    return TAVN_OK;
}

int tavn_planner_reset(tavn_planner *p)
{
    int s = valid(p);
    if (s) return s;
    p->warm = 0;
    p->lam_warm = 0;
    clear_qp(p);
    return TAVN_OK;
}

/* The external force per unit mass f_ext (world, m/s^2) held over the horizon, as the
 * tracker's tavn_tracker_set_disturbance; 0 after init. */
int tavn_planner_set_disturbance(tavn_planner *p, const double *f_ext)
{
    int s = valid(p), i;
    if (s) return s;
    if (!f_ext) return TAVN_ERR_NULL;
    if ((s = tavn_check_input(f_ext, 3)) != 0) return s;
    for (i = 0; i < 3; ++i) p->f_ext[i] = f_ext[i];
    return TAVN_OK;
}

int tavn_planner_set_guess(tavn_planner *p, int k, const double *x, const double *u)
{
    int s = valid(p), i;
    if (s) return s;
    if (k < 0 || k > N) return TAVN_ERR_RANGE;
    if (x && (s = tavn_check_input(x, NX)) != 0) return s;
    if (u && k < N && (s = tavn_check_input(u, NU)) != 0) return s;
    if (x)
        for (i = 0; i < NX; ++i) p->x[k][i] = x[i];
    if (u && k < N)   /* as the tracker's: a u outside [u_min, u_max] is refused, not clamped */
        for (i = 0; i < NU; ++i)
            if (!(u[i] >= tavn_planner_u_min[i] && u[i] <= tavn_planner_u_max[i]))
                return TAVN_ERR_INPUT_RANGE;
    if (u && k < N)
        for (i = 0; i < NU; ++i) p->u[k][i] = u[i];
    p->warm = 1;
    p->lam_warm = 0;
    return TAVN_OK;
}

/* Depth of the target in the camera optical frame for the vehicle in state x. */
static double depth(const double *x, const double *P)
{
    double cr = cos(x[3]), sr = sin(x[3]), cp = cos(x[4]), sp = sin(x[4]);
    double cy = cos(x[5]), sy = sin(x[5]);
    double d0 = P[0] - x[0], d1 = P[1] - x[1], d2 = P[2] - x[2], b[3];
    /* b = Rᵀ (P - p) - p_cb with R = Rz(yaw) Ry(pitch) Rx(roll) */
    b[0] = cy * cp * d0 + sy * cp * d1 - sp * d2 - tavn_planner_p_cb[0];
    b[1] = (cy * sp * sr - sy * cr) * d0 + (sy * sp * sr + cy * cr) * d1 + cp * sr * d2
           - tavn_planner_p_cb[1];
    b[2] = (cy * sp * cr + sy * sr) * d0 + (sy * sp * cr - cy * sr) * d1 + cp * cr * d2
           - tavn_planner_p_cb[2];
    /* optical z axis is the third column of R_bc (row-major storage) */
    return tavn_planner_R_bc[2] * b[0] + tavn_planner_R_bc[5] * b[1] + tavn_planner_R_bc[8] * b[2];
}

/* One Gauss-Newton stage: RK4 end xn, A, B and the image residual r with ∂r/∂x. */
static int eval_gn(const double *x, const double *u, const double *fe, double h, const double *P, double *xn,
                   double *A, double *B, double *r, double *J)
{
    static const double zero3[3] = {0.0, 0.0, 0.0};
    const casadi_real *arg[tavn_planner_gn_SZ_ARG + 1];
    casadi_real *res[tavn_planner_gn_SZ_RES + 1];
    casadi_int iw[tavn_planner_gn_SZ_IW + 1];
    casadi_real w[tavn_planner_gn_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = fe ? fe : zero3;
    arg[3] = &h;
    arg[4] = P;
    arg[5] = tavn_planner_pixel_target;
    res[0] = xn;
    res[1] = A;
    res[2] = B;
    res[3] = r;
    res[4] = J;
    return tavn_planner_gn(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

static int eval_step(const double *x, const double *u, const double *fe, double h, double *xn)
{
    static const double zero3[3] = {0.0, 0.0, 0.0};
    const casadi_real *arg[tavn_planner_step_SZ_ARG + 1];
    casadi_real *res[tavn_planner_step_SZ_RES + 1];
    casadi_int iw[tavn_planner_step_SZ_IW + 1];
    casadi_real w[tavn_planner_step_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = fe ? fe : zero3;
    arg[3] = &h;
    res[0] = xn;
    return tavn_planner_step(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

/* One Newton stage: RK4 end xn, A, B, the blocks of ∇² of λᵀRK4(x, u) + ½|r(x)|² (its
 * RK4 with newton_hessian_substeps, see tavn_gen.model; full: with the model's substeps),
 * and r, ∂r/∂x, in one call. */
static int eval_newton(int full, const double *x, const double *u, const double *fe, double h,
                       const double *lam, const double *P, double *xn, double *A, double *B,
                       double *Hxx, double *Hux, double *Huu, double *r, double *J)
{
    static const double zero3[3] = {0.0, 0.0, 0.0};
    const casadi_real *arg[tavn_planner_newton_full_SZ_ARG + 1];
    casadi_real *res[tavn_planner_newton_full_SZ_RES + 1];
    casadi_int iw[tavn_planner_newton_full_SZ_IW + 1];
    casadi_real w[tavn_planner_newton_full_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = fe ? fe : zero3;
    arg[3] = &h;
    arg[4] = lam;
    arg[5] = P;
    arg[6] = tavn_planner_pixel_target;
    res[0] = xn;
    res[1] = A;
    res[2] = B;
    res[3] = Hxx;
    res[4] = Hux;
    res[5] = Huu;
    res[6] = r;
    res[7] = J;
    if (full || h > tavn_planner_newton_full_h)   /* its RK4 with the model's substeps */
        return tavn_planner_newton_full(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
    return tavn_planner_newton(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

/* A stage's share of the KKT residual: RK4 end xn, (A, B)ᵀlam, Jᵀr and r. */
static int eval_kkt(const double *x, const double *u, const double *fe, double h, const double *lam,
                    const double *P, double *xn, double *gdyn, double *gimg, double *r)
{
    static const double zero3[3] = {0.0, 0.0, 0.0};
    const casadi_real *arg[tavn_planner_kkt_SZ_ARG + 1];
    casadi_real *res[tavn_planner_kkt_SZ_RES + 1];
    casadi_int iw[tavn_planner_kkt_SZ_IW + 1];
    casadi_real w[tavn_planner_kkt_SZ_W + 1];
    arg[0] = x;
    arg[1] = u;
    arg[2] = fe ? fe : zero3;
    arg[3] = &h;
    arg[4] = lam;
    arg[5] = P;
    arg[6] = tavn_planner_pixel_target;
    res[0] = xn;
    res[1] = gdyn;
    res[2] = gimg;
    res[3] = r;
    return tavn_planner_kkt(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

/* r = H^½ (π(x, P) − p_i) and, when J is not NULL, ∂r/∂x (2 x NX, column-major). */
static int eval_residual(const double *x, const double *P, double *r, double *J)
{
    const casadi_real *arg[tavn_image_residual_SZ_ARG + 1];
    casadi_real *res[tavn_image_residual_SZ_RES + 1];
    casadi_int iw[tavn_image_residual_SZ_IW + 1];
    casadi_real w[tavn_image_residual_SZ_W + 1];
    arg[0] = x;
    arg[1] = P;
    arg[2] = tavn_planner_pixel_target;
    res[0] = r;
    res[1] = J;
    return tavn_image_residual(arg, res, iw, w, 0) ? TAVN_MODEL_ERROR : TAVN_OK;
}

/* The PBVS interpolation from x0 to the goal: the fallback.  With no
 * usable t_f (<= 0 or non-finite) the poses are interpolated at rest (zero velocities and
 * yaw rate), so that even an invalid call leaves a finite, in-bounds fallback. */
static void interpolate(tavn_planner *p, const double *x0, double t_f)
{
    int k, i;
    double s, u[NU], inv_tf = (tavn_finite(t_f) && t_f >= TAVN_PLANNER_TF_MIN) ? 1.0 / t_f : 0.0;
    for (k = 0; k <= N; ++k) {
        s = (double)k / N;
        for (i = 0; i < NX; ++i) p->x[k][i] = x0[i] + s * (p->x_goal[i] - x0[i]);
        p->x[k][3] = p->x[k][4] = 0.0;
        for (i = 0; i < 3; ++i)
            p->x[k][6 + i] = k < N ? (p->x_goal[i] - x0[i]) * inv_tf : 0.0;
    }
    for (i = 0; i < NX; ++i) {
        p->x[0][i] = x0[i];
        p->x[N][i] = p->x_goal[i];
    }
    u[0] = u[1] = 0.0;
    u[2] = (p->x_goal[5] - x0[5]) * inv_tf;
    u[3] = tavn_planner_g;
    for (k = 0; k < N; ++k)
        for (i = 0; i < NU; ++i)
            p->u[k][i] = tavn_clampd(u[i], tavn_planner_u_min[i], tavn_planner_u_max[i]);
}

/* The cold start: the PBVS line flown with the minimum-jerk timing s(τ) = 10τ³ − 15τ⁴ + 6τ⁵
 * (at rest at both ends), velocities from ṡ, roll, pitch and thrust from the acceleration
 * s̈ (the body z axis along a + g e3 at the interpolated yaw; drag ignored) and
 * the commands at those values.  Dynamically much closer than the PBVS poses, so the SQP
 * needs fewer iterations; tavn_gen.initial_guess is its NumPy twin.  With yaw not NULL
 * the yaw at node k is yaw[k] (and the yaw-rate commands its differences). */
static void cold_start_yaw(tavn_planner *p, const double *x0, double t_f, const double *yaw)
{
    int k, i;
    double d[NX];
    for (i = 0; i < NX; ++i) d[i] = p->x_goal[i] - x0[i];
    for (k = 0; k <= N; ++k) {
        double tau = (double)k / N, t2 = tau * tau, s, sd, sdd, ax, ay, az, psi, c, sn;
        s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2);
        sd = 30.0 * t2 * (1.0 - tau) * (1.0 - tau) / t_f;
        sdd = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (t_f * t_f);
        ax = sdd * d[0];
        ay = sdd * d[1];
        az = sdd * d[2] + tavn_planner_g;
        psi = yaw ? yaw[k] : x0[5] + s * d[5];
        c = cos(psi);
        sn = sin(psi);
        for (i = 0; i < 3; ++i) {
            p->x[k][i] = x0[i] + s * d[i];
            p->x[k][6 + i] = sd * d[i];
        }
        /* body z along (ax, ay, az) = a + g e3: in the yawed frame (b0, b1, az) */
        p->x[k][4] = atan2(ax * c + ay * sn, az);
        p->x[k][3] = atan2(ax * sn - ay * c, sqrt((ax * c + ay * sn) * (ax * c + ay * sn) + az * az));
        p->x[k][5] = psi;
        if (k < N) {
            double u[NU];
            u[0] = p->x[k][3];
            u[1] = p->x[k][4];
            u[2] = yaw ? (yaw[k + 1] - yaw[k]) * N / t_f : sd * d[5];
            u[3] = sqrt(ax * ax + ay * ay + az * az);
            for (i = 0; i < NU; ++i)
                p->u[k][i] = tavn_clampd(u[i], tavn_planner_u_min[i], tavn_planner_u_max[i]);
        }
    }
    for (i = 0; i < NX; ++i) {
        p->x[0][i] = x0[i];
        p->x[N][i] = p->x_goal[i];
    }
}

static void cold_start(tavn_planner *p, const double *x0, double t_f)
{
    cold_start_yaw(p, x0, t_f, 0);
}

/* The cold start with the yaw held towards the target: at node k the bearing of the
 * target from the minimum-jerk position, plus the start's offset from it fading out and
 * the goal's fading in (unwrapped along the path, ending at the goal yaw exactly). */
static void aim_yaw(tavn_planner *p, const double *x0, double t_f)
{
    int k;
    double yaw[N + 1], o0, oN, prev = 0.0, d[3];
    for (k = 0; k < 3; ++k) d[k] = p->x_goal[k] - x0[k];
    o0 = tavn_wrap(x0[5] - atan2(p->target[1] - x0[1], p->target[0] - x0[0]));
    oN = tavn_wrap(p->x_goal[5]
                   - atan2(p->target[1] - p->x_goal[1], p->target[0] - p->x_goal[0]));
    for (k = 0; k <= N; ++k) {
        double tau = (double)k / N, sp = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        double b = atan2(p->target[1] - (x0[1] + sp * d[1]), p->target[0] - (x0[0] + sp * d[0]));
        b += (1.0 - sp) * o0 + sp * oN;
        yaw[k] = k == 0 ? x0[5] : prev + tavn_wrap(b - prev);
        prev = yaw[k];
    }
    /* end at the goal yaw as unwrapped next to x0's (it differs by a multiple of 2 pi) */
    o0 = yaw[N] - p->x_goal[5];
    for (k = 1; k <= N; ++k) yaw[k] -= (double)k / N * o0;
    cold_start_yaw(p, x0, t_f, yaw);
}

int tavn_planner_cold_start(tavn_planner *p, const double *x0, const double *x_goal, double t_f)
{
    int s = valid(p), i;
    if (s) return s;
    if (!x0 || !x_goal) return TAVN_ERR_NULL;
    if ((s = tavn_check_input(x0, NX)) || (s = tavn_check_input(x_goal, NX))) return s;
    if (!tavn_finite(t_f)) return TAVN_ERR_NONFINITE_INPUT;
    if (!(t_f > 0.0 && t_f <= TAVN_PLANNER_TF_MAX)) return TAVN_ERR_ARGUMENT;
    if (t_f < TAVN_PLANNER_TF_MIN) return TAVN_ERR_ARGUMENT;   /* 1/t_f, t_f² stay in range */
    for (i = 0; i < NX; ++i) p->x_goal[i] = x_goal[i];
    p->x_goal[5] = x0[5] + tavn_wrap(x_goal[5] - x0[5]);
    cold_start(p, x0, t_f);
    p->warm = 0;
    p->lam_warm = 0;
    return TAVN_OK;
}

/* Objective of eq. 4 at (X, U) (+Inf if not finite); the image residual is bounded for
 * any depth, so a target behind the camera costs much but is not refused. */
static double objective(const tavn_planner *p, double (*X)[NX], double (*U)[NU])
{
    int k, i;
    double f = 0.0, e, r[2];
    for (k = 0; k < N; ++k) {
        for (i = 0; i < NX; ++i) {
            e = X[k][i] - p->x_goal[i];
            f += 0.5 * tavn_planner_Q[i] * e * e;
        }
        for (i = 0; i < NU; ++i) {
            e = U[k][i] - tavn_planner_u_ref[i];
            f += 0.5 * tavn_planner_R[i] * e * e;
        }
        if (eval_residual(X[k], p->target, r, 0)) return HUGE_VAL;
        f += 0.5 * (r[0] * r[0] + r[1] * r[1]);
    }
#ifdef TAVN_PLANNER_NSC
    f += sc_penalty(&X[0][0]);
#endif
    return tavn_finite(f) ? f : HUGE_VAL;
}

/* The objective at (X, U) from the residuals in p->res (evaluate at X, U). */
static double objective_evaluated(const tavn_planner *p, double (*X)[NX], double (*U)[NU])
{
    int k, i;
    double f = 0.0, e;
    for (k = 0; k < N; ++k) {
        for (i = 0; i < NX; ++i) {
            e = X[k][i] - p->x_goal[i];
            f += 0.5 * tavn_planner_Q[i] * e * e;
        }
        for (i = 0; i < NU; ++i) {
            e = U[k][i] - tavn_planner_u_ref[i];
            f += 0.5 * tavn_planner_R[i] * e * e;
        }
        f += 0.5 * (p->res[k][0] * p->res[k][0] + p->res[k][1] * p->res[k][1]);
    }
#ifdef TAVN_PLANNER_NSC
    f += sc_penalty(&X[0][0]);
#endif
    return tavn_finite(f) ? f : HUGE_VAL;
}

/* l1 norm of the dynamics defects of (X, U) with their RK4 ends in F (evaluated). */
static double defects_evaluated(double (*X)[NX], double (*F)[NX], double *dmax)
{
    int k, i;
    double s = 0.0, d;
    *dmax = 0.0;
    for (k = 0; k < N; ++k)
        for (i = 0; i < NX; ++i) {
            d = fabs(F[k][i] - X[k + 1][i]);
            s += d;
            if (d > *dmax) *dmax = d;
        }
    return tavn_finite(s) ? s : HUGE_VAL;
}

/* l1 norm and max of x_N - x_goal. */
static double terminal_gap(const tavn_planner *p, const double *xN, double *gmax)
{
    int i;
    double s = 0.0, d;
    *gmax = 0.0;
    for (i = 0; i < NX; ++i) {
        d = fabs(xN[i] - p->x_goal[i]);
        s += d;
        if (d > *gmax) *gmax = d;
    }
    return s;
}

#define EVAL_GN 0      /* RK4 ends, A, B, image residual and Jacobian */
#define EVAL_NEWTON 1  /* and the Lagrangian Hessian blocks */
#define EVAL_KKT 2     /* RK4 ends, residuals and the KKT test's gradients only */
#define EVAL_STEP 3    /* RK4 ends only */

/* The model at (X, U) for every stage: RK4 ends (p->fx) and image residuals (p->res) in
 * every mode; EVAL_GN/NEWTON: A, B (into the QP stages) and ∂r/∂x, NEWTON also the
 * Lagrangian Hessian blocks with the multipliers L[k+1]; EVAL_KKT: (A, B)ᵀL[k+1] and Jᵀr.
 * The line search evaluates its first (full-step) trial this way, so an accepted full
 * step needs no new model evaluation in the next linearisation. */
static int eval_stage(tavn_planner *p, int k, const double *x, const double *u, int mode,
                      double (*L)[NX])
{
    tavn_qp_stage *c = &p->st[k];
    if (mode == EVAL_NEWTON)
        return eval_newton(p->hess_full, x, u, p->f_ext, p->h, L[k + 1], p->target, p->fx[k],
                           c->A, c->B, p->hxx[k], p->hux[k], p->huu[k], p->res[k], p->jac[k]);
    if (mode == EVAL_KKT)
        return eval_kkt(x, u, p->f_ext, p->h, L[k + 1], p->target, p->fx[k], p->gdyn[k],
                        p->gimg[k], p->res[k]);
    if (mode == EVAL_GN)
        return eval_gn(x, u, p->f_ext, p->h, p->target, p->fx[k], c->A, c->B, p->res[k], p->jac[k]);
    return eval_step(x, u, p->f_ext, p->h, p->fx[k]);
}

static int evaluate(tavn_planner *p, double (*X)[NX], double (*U)[NU], int mode,
                    double (*L)[NX])
{
    int k, s;
    for (k = 0; k < N; ++k)
        if ((s = eval_stage(p, k, X[k], U[k], mode, L)) != 0) return s;
    return TAVN_OK;
}

/* Build the QP at the iterate (Gauss-Newton, or with newton the Newton Hessian); have:
 * the model is already evaluated there (evaluate, same newton). */
static int linearize(tavn_planner *p, int newton, int have)
{
    int k, i, j, s;
    double th = newton ? p->theta : 0.0;
    if (!have && (s = evaluate(p, p->x, p->u, newton ? EVAL_NEWTON : EVAL_GN, p->lam)) != 0)
        return s;
    p->qp.nonconvex = th > 0.0;   /* Gauss-Newton QPs are convex: the QP must solve them */
    for (k = 0; k <= N; ++k) {
        tavn_qp_stage *c = &p->st[k];
        const double *r, *J;
        memset(c->Q, 0, sizeof c->Q);
        memset(c->q, 0, sizeof c->q);
        if (k == N) break;
        r = p->res[k];
        J = p->jac[k];
        memset(c->R, 0, sizeof c->R);
        memset(c->S, 0, sizeof c->S);
        if (newton) {
            for (i = 0; i < NU * NU; ++i) c->R[i] = th * p->huu[k][i];
            for (i = 0; i < NU * NX; ++i) c->S[i] = k > 0 ? th * p->hux[k][i] : 0.0;
        }
        for (i = 0; i < NX; ++i) c->b[i] = p->fx[k][i] - p->x[k + 1][i];
        for (i = 0; i < NU; ++i) {
            c->R[i + NU * i] += tavn_planner_R[i];
            c->r[i] = tavn_planner_R[i] * (p->u[k][i] - tavn_planner_u_ref[i]);
            c->lb[i] = tavn_planner_u_min[i] - p->u[k][i];
            c->ub[i] = tavn_planner_u_max[i] - p->u[k][i];
            if (c->lb[i] > 0.0) c->lb[i] = 0.0;
            if (c->ub[i] < 0.0) c->ub[i] = 0.0;
        }
        for (i = 0; i < NX; ++i) {
            c->Q[i + NX * i] = tavn_planner_Q[i];
            c->q[i] = tavn_planner_Q[i] * (p->x[k][i] - p->x_goal[i]);
        }
        if (k == 0) continue;   /* x_0 is fixed: its image term is a constant */
        for (j = 0; j < NX; ++j) {
            c->q[j] += J[2 * j] * r[0] + J[2 * j + 1] * r[1];
            for (i = 0; i < NX; ++i)
                c->Q[i + NX * j] += (newton ? th * p->hxx[k][i + NX * j] : 0.0)
                                    + (1.0 - th) * (J[2 * i] * J[2 * j] + J[2 * i + 1] * J[2 * j + 1]);
        }
        if (!tavn_finite_vec(c->A, NX * NX) || !tavn_finite_vec(c->B, NX * NU)
            || !tavn_finite_vec(c->Q, NX * NX) || !tavn_finite_vec(c->q, NX))
            return TAVN_NONFINITE_RESULT;
    }
#ifdef TAVN_PLANNER_NSC
    sc_rows(p);
#endif
    return TAVN_OK;
}

/* Terminal cost ½ rho |dx_N - c|²: the elastic penalty without the terminal constraint;
 * with it, a regularisation that leaves the solution unchanged but keeps the Riccati
 * tail convex when Newton Hessians make the stage blocks indefinite. */
static void terminal_weight(tavn_planner *p, const double *c, double rho)
{
    int i;
    memset(p->st[N].Q, 0, sizeof p->st[N].Q);
    for (i = 0; i < NX; ++i) {
        p->st[N].Q[i + NX * i] = rho;
        p->st[N].q[i] = -rho * c[i];
    }
}

/* The QP without the terminal constraint, its gap to c penalised by rho (the elastic QP:
 * Gauss-Newton steps towards a goal out of the linearisation's reach). */
static int solve_elastic(tavn_planner *p, const double *c, double rho)
{
    static const double zero[NX] = {0};
    int s;
    tavn_qp_set_terminal(&p->qp, 0);
    terminal_weight(p, c, rho);
    s = tavn_qp_solve(&p->qp, p->st, zero);
    p->qp_iter += p->qp.iter;
    return s;
}

/* ||H Δw||∞ over the free components: the stationarity residual of the NLP at the
 * iterate with the QP's multipliers (exact for the Gauss-Newton Lagrangian). */
static double stationarity(const tavn_planner *p)
{
    int k, i, j;
    double m = 0.0, v;
    for (k = 1; k < N; ++k)
        for (i = 0; i < NX; ++i) {
            v = 0.0;
            for (j = 0; j < NX; ++j) v += p->st[k].Q[i + NX * j] * p->st[k].dx[j];
            for (j = 0; j < NU; ++j) v += p->st[k].S[j + NU * i] * p->st[k].du[j];
            if (fabs(v) > m) m = fabs(v);
        }
    for (k = 0; k < N; ++k)
        for (i = 0; i < NU; ++i) {
            if (p->st[k].act[i]) continue;
            v = 0.0;
            for (j = 0; j < NU; ++j) v += p->st[k].R[i + NU * j] * p->st[k].du[j];
            for (j = 0; j < NX; ++j) v += p->st[k].S[i + NU * j] * p->st[k].dx[j];
            if (fabs(v) > m) m = fabs(v);
        }
    return m;
}

/* The KKT residual of the NLP itself at (X, U) with dynamics multipliers L, the model
 * evaluated there in EVAL_KKT mode (p->gdyn, p->gimg): max over the free variables of
 * |∇_w (f + Σ L_{k+1}ᵀ(RK4(x_k, u_k) − x_{k+1}))|, an input at a bound (act: the active
 * set of the step that reached it) counting only a wrong-signed gradient.  gmax: max of
 * the objective's x-gradient, the scale of the tolerance. */
static double kkt_at(const tavn_planner *p, double (*X)[NX], double (*U)[NU], double (*L)[NX],
                     double *gmax)
{
    int k, i;
    double m = 0.0, g, v;
    *gmax = 0.0;
    for (k = 0; k < N; ++k) {
        const tavn_qp_stage *c = &p->st[k];
        for (i = 0; i < NX && k > 0; ++i) {
            g = tavn_planner_Q[i] * (X[k][i] - p->x_goal[i]) + p->gimg[k][i];
            if (fabs(g) > *gmax) *gmax = fabs(g);
            v = g - L[k][i] + p->gdyn[k][i];
            if (fabs(v) > m) m = fabs(v);
        }
        for (i = 0; i < NU; ++i) {
            v = tavn_planner_R[i] * (U[k][i] - tavn_planner_u_ref[i]) + p->gdyn[k][NX + i];
            if (c->act[i] < 0) v = v < 0.0 ? -v : 0.0;
            else if (c->act[i] > 0) v = v > 0.0 ? v : 0.0;
            if (fabs(v) > m) m = fabs(v);
        }
    }
    return tavn_finite(m) ? m : HUGE_VAL;
}

static int fail(tavn_planner *p, const double *x0, double t_f, int status)
{
    interpolate(p, x0, t_f);
    p->warm = 0;
    p->lam_warm = 0;
    return (p->status = status);
}

/* Budget spent: the iteration budget, or the deadline on the caller's clock. */
static int over_budget(const tavn_planner *p, int it, int budget)
{
    if (p->iter0 + it >= budget) return 1;
    return p->clock && p->deadline_us > 0.0
           && !(p->clock(p->clock_ctx) - p->t_start < p->deadline_us);
}

/* The line-search trial into xt, ut, the model evaluated there in mode (EVAL_*; the RK4
 * ends into fx in every mode) as evaluate does.  roll: a closed-loop rollout of the
 * step, u_t = u + alpha du + K (x_t - x - alpha dx) (clamped into its box) and
 * x_t' = RK4(x_t, u_t) - (1 - alpha) b, with the QP's Riccati gains K: its defects are
 * exactly (1 - alpha) times the iterate's, so the dynamics add no curvature to the merit
 * (only the last one, into the fixed x_N, is nonlinear); to first order in alpha it is
 * the linear trial for any K.  Else the linear trial x + alpha dx, u + alpha du (u
 * clamped). */
static int trial_point(tavn_planner *p, const double *x0, double alpha, int mode, int roll)
{
    int k, i, j;
    for (i = 0; i < NX; ++i) p->xt[0][i] = x0[i];
    for (k = 0; k < N; ++k) {
        const tavn_qp_stage *c = &p->st[k];
        double e[NX];
        for (j = 0; j < NX; ++j) e[j] = roll ? p->xt[k][j] - p->x[k][j] - alpha * c->dx[j] : 0.0;
        for (i = 0; i < NU; ++i) {
            double v = p->u[k][i] + alpha * c->du[i];
            for (j = 0; j < NX; ++j) v += c->K[i + NU * j] * e[j];
            p->ut[k][i] = tavn_clampd(v, tavn_planner_u_min[i], tavn_planner_u_max[i]);
        }
        if (eval_stage(p, k, p->xt[k], p->ut[k], mode, p->lamt)) return TAVN_MODEL_ERROR;
        if (k + 1 < N) {
            for (i = 0; i < NX; ++i)
                p->xt[k + 1][i] = roll ? p->fx[k][i] - (1.0 - alpha) * c->b[i]
                                       : p->x[k + 1][i] + alpha * p->st[k + 1].dx[i];
            if (!tavn_finite_vec(p->xt[k + 1], NX)) return TAVN_NONFINITE_RESULT;
        }
    }
    for (i = 0; i < NX; ++i) p->xt[N][i] = p->x[N][i] + alpha * p->st[N].dx[i];
    return TAVN_OK;
}

/* l1 dynamics defects plus terminal gap of the states X (their RK4 ends in fx: the
 * iterate after an evaluation, or the trial xt); their largest in *dmax. */
static double infeasibility(tavn_planner *p, double (*X)[NX], double *dmax)
{
    double t, d = defects_evaluated(X, p->fx, dmax);
    if (d == HUGE_VAL) return d;
    d += terminal_gap(p, X[N], &t);
    if (t > *dmax) *dmax = t;
    return d;
}

static int armijo(double phi, double phi0, double alpha, double D)
{
    return phi <= phi0 + ARMIJO * alpha * D;
}

/* What the merit needs of the QP's step: D, the objective's directional derivative
 * (with the state rows' linearised penalty change), dl1 and dmax, the iterate's l1 and
 * max dynamics defects and terminal gap, lam, the largest multiplier (dynamics,
 * terminal), and gmax, the objective's largest x-gradient (the tolerances' scale). */
typedef struct {
    double D, dl1, dmax, lam, gmax;
} step_slope;

static step_slope slope_of(const tavn_planner *p)
{
    int k, i;
    double t, tmax;
    step_slope r = {0.0, 0.0, 0.0, 0.0, 0.0};
    for (k = 0; k < N; ++k) {
        for (i = 0; i < NX; ++i) {
            double b = fabs(p->st[k].b[i]);
            r.dl1 += b;
            if (b > r.dmax) r.dmax = b;
            if (fabs(p->st[k + 1].lam[i]) > r.lam) r.lam = fabs(p->st[k + 1].lam[i]);
            r.D += p->st[k].q[i] * p->st[k].dx[i];
            if (k > 0 && fabs(p->st[k].q[i]) > r.gmax) r.gmax = fabs(p->st[k].q[i]);
        }
        for (i = 0; i < NU; ++i) r.D += p->st[k].r[i] * p->st[k].du[i];
    }
#ifdef TAVN_PLANNER_NSC
    /* the l1 penalty's directional derivative: linearised violation (the QP's slacks)
     * minus the current one */
    r.D += tavn_qp_sc_penalty(&p->qp) - sc_penalty(&p->x[0][0]);
#endif
    t = terminal_gap(p, p->x[N], &tmax);
    r.dl1 += t;
    if (tmax > r.dmax) r.dmax = tmax;
    for (i = 0; i < NX; ++i)
        if (p->qp.terminal && fabs(p->qp.nu[i]) > r.lam) r.lam = fabs(p->qp.nu[i]);
    return r;
}

/* The QP's step descends the l1 merit (slope < 0 with the penalty the line search will
 * use): a Newton QP whose Hessian is not convex enough can pass every Riccati pivot
 * and still return a step that climbs (its active set crossed a non-convex region). */
static int descent(const tavn_planner *p)
{
    step_slope r = slope_of(p);
    double mu = p->mu < 1.1 * r.lam ? 2.0 * r.lam : p->mu;
    return r.D - mu * r.dl1 < 0.0;
}

/* A try that keeps failing backs off: after its k-th failure in a row the next 2^(k-1)
 * chances to try it are skipped; a success resets it. */
typedef struct {
    int skip, wait;
} backoff;

static void backoff_result(backoff *b, int ok)
{
    b->skip = ok ? 0 : (b->skip ? 2 * b->skip : 1);
    b->wait = b->skip;
}

/* 1 (and one chance used up) while the back-off skips */
static int backoff_skips(backoff *b)
{
    if (b->wait <= 0) return 0;
    --b->wait;
    return 1;
}

/* The SQP from the iterate in p->x, p->u (x_0 = x0, x_N = the goal set): TAVN_OK when
 * converged, else why not; newton: take Newton steps from the first iteration. */
static int sqp(tavn_planner *p, const double *x0, int newton, int budget)
{
    static const double zero[NX] = {0};
    int s, k, i, it, ls, have = -1, polish = 0, precheck, done = 0, eqp, grow = 1, linear_ok = 1;
    int exact = 0, exact_qp, slow = 0, cut = 0, crawl = 0;
    backoff eqp_bo = {0, 0}, nc_bo = {0, 0};   /* the exact step after a cut; exact QPs
                                                * found not convex */
    int elastic = 0, reach;   /* elastic: the last step was the elastic QP's */
    double f, phi0, phi, dl1, dmax, D, alpha, lam, kkt = HUGE_VAL, stat, switch_at = NEWTON_SWITCH, gmax, c[NX];
    double kkt_prev, defect = HUGE_VAL, theta_step;   /* defect: max defect of the last iteration's iterate */
    step_slope sl;
    f = objective(p, p->x, p->u);
    if (f == HUGE_VAL) return TAVN_NONFINITE_RESULT;
    p->mu = 0.0;
    p->theta = 1.0;
    for (it = 0;; ++it) {   /* a start that makes progress keeps the whole budget */
        if (over_budget(p, it, budget)) {
            p->iter = p->iter0 + it;
            p->objective = f;
            return TAVN_PLANNER_CUT_SHORT;
        }
        /* the blend's factor: coarse far from feasibility, where the first QPs' exact
         * Hessians are far from convex (a fine factor there took more SQP iterations on
         * the field problems and solved fewer); fine near it, where the largest convex
         * blend keeps the most curvature (the blended steps converge linearly there,
         * the faster the larger theta) */
        theta_step = defect <= THETA_NEAR ? THETA_STEP_NEAR : THETA_STEP_FAR;
        if (newton && it > 0 && grow)   /* the Newton Hessian's weight recovers after a full step */
            p->theta = p->theta > 0.0 ? (p->theta < theta_step ? p->theta / theta_step : 1.0)
                                      : THETA_MIN;
        if (newton && p->theta == 1.0 && backoff_skips(&nc_bo))
            /* the last exact QP's interior point (~10 factorisations) found the Hessian
             * not convex on its bound set (tavn_qp.nonconvex): the blend stays for the
             * next 1, 2, 4, ... iterations that would try it again */
            p->theta = theta_step;
        if ((s = linearize(p, newton && !elastic, have == (newton && !elastic))) != 0) return s;
        have = -1;
        for (i = 0; i < NX; ++i) c[i] = p->x_goal[i] - p->x[N][i];
        tavn_qp_set_terminal(&p->qp, c);
        terminal_weight(p, c, newton ? NEWTON_TERMINAL_WEIGHT : 0.0);
        eqp = 0;
        reach = 1;
        if (elastic) {
            /* the goal was out of reach of the last linearisation: the elastic QP first
             * (Gauss-Newton, terminal penalty); when it still leaves more than half the
             * terminal gap, the goal is out of reach again and the terminal-mode QPs are
             * skipped (their interior point would run to its cap to find that out: 30
             * factorisations per iteration on the field problems both solvers fail) */
            double gap = 0.0, cmax = 0.0;
            s = solve_elastic(p, c, ELASTIC_WEIGHT);
            for (i = 0; i < NX; ++i) {
                if (fabs(p->st[N].dx[i] - c[i]) > gap) gap = fabs(p->st[N].dx[i] - c[i]);
                if (fabs(c[i]) > cmax) cmax = fabs(c[i]);
            }
            reach = !(s == TAVN_OK && gap > OUT_OF_REACH * cmax);
            if (reach) {   /* within reach: the iteration as usual */
                tavn_qp_set_terminal(&p->qp, c);
                if ((s = linearize(p, newton, 0)) != 0) return s;
                terminal_weight(p, c, newton ? NEWTON_TERMINAL_WEIGHT : 0.0);
            } else {
                newton = 0;   /* (so the Newton QPs below are skipped too) */
            }
        }
        elastic = !reach;
        if (reach && cut && p->theta == 1.0 && backoff_skips(&eqp_bo))
            cut = 0;   /* its last tries failed: wait */
        if (newton && (p->theta < 1.0 || cut) && it > 0 && NSC == 0) {
            /* the blend is in use, or the last exact QP was rejected at a feasible
             * iterate (cut): first the exact Newton step on the last QP's active set,
             * taken when that set is this QP's too (tavn_qp_solve_active) and the step
             * descends.  Where the exact Hessian is indefinite only off the free inputs
             * (large image residuals, many inputs at their bounds) the full QP has no
             * convex model, but near the solution this step converges as Newton (where
             * the blended steps converge linearly, at ~0.85 per step on the field
             * problems).  After a cut, failed tries back off: the next 1, 2, 4, ...
             * cuts are skipped */
            double th = p->theta;
            p->theta = 1.0;
            if ((s = linearize(p, 1, 1)) != 0) return s;
            terminal_weight(p, c, NEWTON_TERMINAL_WEIGHT);
            s = tavn_qp_solve_active(&p->qp, p->st, zero);
            p->qp_iter += 1;
            eqp = s == TAVN_OK && descent(p);
            p->theta = th;
            if (th == 1.0) backoff_result(&eqp_bo, eqp);
            if (!eqp) {
                if ((s = linearize(p, 1, 1)) != 0) return s;
                terminal_weight(p, c, NEWTON_TERMINAL_WEIGHT);
            }
        }
        cut = 0;
        if (reach) {
            s = eqp ? TAVN_OK : tavn_qp_solve(&p->qp, p->st, zero);
            if (!eqp) p->qp_iter += p->qp.iter;
        }
        if (newton && !eqp) {
            /* a Newton QP that is not convex on the reduced space (a Riccati pivot
             * fails) or whose step does not descend: the Hessian moves towards the
             * Gauss-Newton one, H = H_GN + theta (H_exact - H_GN), theta cut by the
             * step factor (0 below THETA_MIN: Gauss-Newton); it grows by its inverse
             * again per full step */
            double th = p->theta;
            if (s == TAVN_OK && !descent(p)) s = TAVN_QP_SINGULAR;
            cut = th == 1.0 && s == TAVN_QP_SINGULAR && defect <= CUT_FEAS;
            if (th == 1.0 && s == TAVN_QP_SINGULAR && p->qp.fallback == 7)   /* not convex */
                backoff_result(&nc_bo, 0);
            else if (th == 1.0 && s == TAVN_OK)
                backoff_result(&nc_bo, 1);
            while (s == TAVN_QP_SINGULAR && th > 0.0) {
                th = th > THETA_MIN ? theta_step * th : 0.0;
                p->theta = th;
                if ((s = linearize(p, 1, 1)) != 0) return s;
                terminal_weight(p, c, NEWTON_TERMINAL_WEIGHT);
                s = tavn_qp_solve(&p->qp, p->st, zero);
                p->qp_iter += p->qp.iter;
                if (s == TAVN_OK && !descent(p)) s = TAVN_QP_SINGULAR;
            }
        }
        if (newton && s != TAVN_OK) {
            /* the Hessian is not positive definite on the reduced space here:
             * Gauss-Newton again until the iterate is closer (straight to the elastic
             * mode below when the goal was unreachable: its reach does not depend on
             * the Hessian) */
            int unreachable = s == TAVN_QP_TERMINAL_SINGULAR;
            newton = 0;
            switch_at *= 0.1;
            if ((s = linearize(p, 0, 0)) != 0) return s;
            terminal_weight(p, c, 0.0);
            if (unreachable) {
                s = TAVN_QP_TERMINAL_SINGULAR;
            } else {
                s = tavn_qp_solve(&p->qp, p->st, zero);
                p->qp_iter += p->qp.iter;
            }
        }
        if (s == TAVN_QP_TERMINAL_SINGULAR) {
            /* elastic mode: the goal is not reachable from this linearisation with the
             * free controls; penalise the terminal gap instead and keep iterating */
            s = solve_elastic(p, c, ELASTIC_WEIGHT);
            elastic = 1;
        }
        if (s && s != TAVN_QP_MAX_ITER) return s;
        exact_qp = eqp || (newton && p->theta == 1.0);
        sl = slope_of(p);
        D = sl.D;
        dl1 = sl.dl1;
        dmax = sl.dmax;
        lam = sl.lam;
        gmax = sl.gmax;
        stat = stationarity(p);
        kkt_prev = kkt;
        kkt = stat > dmax ? stat : dmax;
        /* full steps with the exact Hessian that converge only linearly: the Hessian of
         * the halved RK4 substeps (newton_hessian_substeps) is too far off for this
         * problem; the model's own substeps from here on */
        slow = exact && kkt > SLOW_RATE * kkt_prev ? slow + 1 : 0;
        if (slow >= SLOW_STEPS) p->hess_full = 1;
        p->kkt = kkt;
        p->defect = defect = dmax;
        p->objective = f;
        p->iter = p->iter0 + it;
        if (stat <= TAVN_PLANNER_TOL * (1.0 + gmax) && dmax <= FEAS_TOL && s == TAVN_OK) {
            for (k = 0; k <= N; ++k)   /* the multipliers at the solution, for a warm start */
                for (i = 0; i < NX; ++i) p->lam[k][i] = p->st[k].lam[i];
            break;
        }
        /* near a Newton solution the full step is evaluated for the KKT test only (RK4
         * ends, residuals, reverse-mode gradients: EVAL_KKT) and, when the merit accepts
         * it, tested there: a converged point then needs no Hessian, no Jacobians
         * and no further QP (see the acceptance below) */
        /* (the NLP KKT test kkt_at knows no state-constraint multipliers: not with rows) */
        precheck = NSC == 0 && (newton || polish)
                   && stat * stat <= PRECHECK * TAVN_PLANNER_TOL * (1.0 + gmax);
        if (p->mu < 1.1 * lam) p->mu = 2.0 * lam;
        D -= p->mu * dl1;
        phi0 = f + p->mu * dl1;
        alpha = 1.0;
        /* trial 0: the linear full step x + dx (the model evaluated there for the next
         * linearisation); when the merit rejects it, trial 1 rolls the full step out in
         * closed loop (trial_point) and the backtracking rolls out every shorter one */
        for (ls = 0; ls < MAX_BACKTRACK + 1; ++ls, alpha = ls <= 1 ? 1.0 : 0.5 * alpha) {
            double ft = HUGE_VAL, dt_l1 = HUGE_VAL, dt_max, k2 = HUGE_VAL, g2 = 0.0, d2 = HUGE_VAL;
            int ok, stationary = 0;
            /* the full step: the model is evaluated there as the next linearisation
             * needs it (Newton Hessians with this QP's multipliers if it will use them) */
            int nx_newton = ls == 0 && !precheck && (newton || kkt <= switch_at * (1.0 + gmax));
            /* the switch to Newton steps: the Gauss-Newton full step is often rejected
             * there, so the merit is tested first with the plain model (RK4 ends,
             * residuals) and the Newton evaluation, which recomputes the same merit, is
             * made only when it accepts */
            int full = precheck ? EVAL_KKT : nx_newton ? EVAL_NEWTON : EVAL_GN;
            /* (and when the last linear full step was rejected, as it is again and again
             * where the rollout carries the iteration: its evaluation is then saved) */
            int pretest = ls == 0 && ((nx_newton && !newton && !polish) || !linear_ok);
            int mode = ls > 0 || pretest ? EVAL_STEP : full;
            if (full == EVAL_NEWTON || full == EVAL_KKT)   /* the modes that take L */
                for (k = 0; k <= N; ++k)
                    for (i = 0; i < NX; ++i) p->lamt[k][i] = p->st[k].lam[i];
            have = -1;
            if (trial_point(p, x0, alpha, mode, ls > 0)) {
                ft = dt_l1 = HUGE_VAL;   /* rejected: the rollout left the model's domain */
            } else if (mode == EVAL_STEP) {
                ft = objective(p, p->xt, p->ut);
                dt_l1 = ft == HUGE_VAL ? HUGE_VAL : infeasibility(p, p->xt, &dt_max);
                if (pretest && dt_l1 != HUGE_VAL && armijo(ft + p->mu * dt_l1, phi0, alpha, D)) {
                    if (evaluate(p, p->xt, p->ut, full, p->lamt)) {
                        ft = dt_l1 = HUGE_VAL;
                    } else {
                        ft = objective_evaluated(p, p->xt, p->ut);
                        dt_l1 = ft == HUGE_VAL ? HUGE_VAL : infeasibility(p, p->xt, &dt_max);
                        have = precheck ? -1 : nx_newton;
                    }
                }
            } else {
                ft = objective_evaluated(p, p->xt, p->ut);
                dt_l1 = ft == HUGE_VAL ? HUGE_VAL : infeasibility(p, p->xt, &dt_max);
                have = precheck ? -1 : nx_newton;
            }
            phi = dt_l1 == HUGE_VAL ? HUGE_VAL : ft + p->mu * dt_l1;
            ok = phi != HUGE_VAL && ((crawl >= CRAWL_STEPS && ls == 1)   /* out of a crawl */
                                     || armijo(phi, phi0, alpha, D)
                                     || (alpha == 1.0 && phi <= phi0 && D > -1e-14 * (1.0 + fabs(phi0))));
            if (precheck && ls == 0 && phi != HUGE_VAL) {
                /* the NLP's KKT test at the full step (its multipliers the QP's); when
                 * the merit's decrease is lost in its rounding near a solution, a full
                 * step that lands on a KKT point is taken all the same */
                k2 = kkt_at(p, p->xt, p->ut, p->lamt, &g2);
                infeasibility(p, p->xt, &d2);
                stationary = k2 <= TAVN_PLANNER_TOL * (1.0 + g2);
                ok = ok || (stationary && d2 <= FEAS_TOL);
            }
            if (ok) {
                memcpy(p->x, p->xt, sizeof p->x);
                memcpy(p->u, p->ut, sizeof p->u);
                for (k = 0; k <= N; ++k)
                    for (i = 0; i < NX; ++i) p->lam[k][i] = p->st[k].lam[i];
                if (kkt <= switch_at * (1.0 + gmax)) newton = 1;
                f = ft;
                if (dt_l1 <= CUT_FEAS && f < p->fb) {   /* the best feasible iterate */
                    memcpy(p->xb, p->x, sizeof p->xb);
                    memcpy(p->ub, p->u, sizeof p->ub);
                    p->fb = f;
                }
                if (precheck && ls == 0) {
                    polish = 0;
                    if (stationary && d2 <= FEAS_TOL) {
                        p->kkt = k2 > d2 ? k2 : d2;
                        p->defect = d2;
                        p->iter = p->iter0 + it + 1;
                        done = 1;
                    } else if (stationary) {
                        /* stationary, a defect left: one Gauss-Newton step restores
                         * feasibility (its step is tiny) */
                        polish = 1;
                        newton = 0;
                    } else {
                        newton = 1;
                        have = evaluate(p, p->x, p->u, EVAL_NEWTON, p->lam) ? -1 : 1;
                    }
                } else if (precheck) {
                    polish = 0;   /* a shortened step: Newton steps again */
                    newton = 1;
                }
                break;
            }
        }
        if (done) break;
        crawl = alpha <= CRAWL_ALPHA && dmax <= THETA_NEAR ? crawl + 1 : 0;
        grow = alpha == 1.0;
        exact = grow && ls <= MAX_BACKTRACK && exact_qp;
        linear_ok = ls == 0;
        if (ls == MAX_BACKTRACK + 1 && exact_qp && s == TAVN_OK && dmax <= FEAS_TOL
            && fabs(sl.D) <= DECREMENT_TOL * (1.0 + fabs(f))) {
            /* converged to the precision of the arithmetic: the exact-Hessian QP's step
             * predicts a decrease (the Newton decrement |gᵀΔw|) ~10x below the rounding of
             * the N-term objective, so no step length can show a decrease the line search
             * could measure; the KKT residual in the Hessian's scale (stat) may then stay
             * above the tolerance where the image term's curvature is large */
            for (k = 0; k <= N; ++k)
                for (i = 0; i < NX; ++i) p->lam[k][i] = p->st[k].lam[i];
            break;
        }
        if (ls == MAX_BACKTRACK + 1 && polish) {
            polish = 0;
            newton = 1;
            continue;
        }
        if (ls == MAX_BACKTRACK + 1 && newton) {
            newton = 0;
            switch_at *= 0.1;
            continue;
        }
        if (ls == MAX_BACKTRACK + 1) {
            p->iter = p->iter0 + it + 1;
            p->objective = f;
            return TAVN_PLANNER_LINESEARCH;
        }
    }
    p->objective = f;
    return TAVN_OK;
}

/* Feasibility restoration, after a start ended at an infeasible iterate where no step
 * of the SQP decreases the merit (the objective drew the iterates where the steps that
 * meet the linearised dynamics and goal no longer reduce the true defects by enough to
 * pay for it): Gauss-Newton linearisations whose QP keeps only the input weights (the
 * least input change, in R's metric, that meets the linearised dynamics and goal), the
 * line search on the l1 infeasibility alone.  TAVN_OK at a feasible iterate (CUT_FEAS),
 * from which the SQP resumes; the iterations count against the budget, and a restoration
 * that the budget ends returns TAVN_PLANNER_CUT_SHORT (the best iterate kept).  A QP that finds
 * the goal out of reach sets *reach = 0.  exact (the restoration of the last start,
 * from the cold start): while *reach is 0 its QPs are the elastic QP alone (the
 * terminal-mode QPs of an unreachable goal run their interior point to its cap first),
 * and a QP that ends at its iteration cap ends the restoration (on the field problems the
 * restorations that got there solved every QP; capped ones, 50 iterations each, showed a
 * goal out of reach).  Else each iteration tries the terminal-mode QP first (a
 * restoration from a stalled iterate that kept to the elastic QP solved fewer). */
static int restore(tavn_planner *p, const double *x0, int budget, int *reach, int exact)
{
    static const double zero[NX] = {0};
    int it, k, i, ls, s = TAVN_OK;
    double dprev = HUGE_VAL;
    for (it = 0; it < RESTORE_ITER; ++it) {
        double d0, dmax, alpha = 1.0, c[NX];
        if (over_budget(p, it, budget)) {
            p->iter0 += it;
            return TAVN_PLANNER_CUT_SHORT;
        }
        if ((s = linearize(p, 0, 0)) != 0) return s;
        d0 = infeasibility(p, p->x, &dmax);
        if (d0 <= CUT_FEAS) {
            p->iter0 += it;
            return TAVN_OK;
        }
        /* a step that removes less than RESTORE_PROGRESS of the infeasibility: the goal
         * is out of reach from here (the field problems that neither solver solves:
         * 0.1-2 %; the one restored: 12-70 % per step) */
        if (d0 > (1.0 - RESTORE_PROGRESS) * dprev) break;
        dprev = d0;
        for (k = 0; k <= N; ++k) {
            memset(p->st[k].Q, 0, sizeof p->st[k].Q);
            memset(p->st[k].q, 0, sizeof p->st[k].q);
            if (k < N) memset(p->st[k].r, 0, sizeof p->st[k].r);
        }
        for (i = 0; i < NX; ++i) c[i] = p->x_goal[i] - p->x[N][i];
        if (*reach || !exact) {
            tavn_qp_set_terminal(&p->qp, c);
            terminal_weight(p, c, 0.0);
            s = tavn_qp_solve(&p->qp, p->st, zero);
            p->qp_iter += p->qp.iter;
            if (s == TAVN_QP_TERMINAL_SINGULAR) *reach = 0;
        }
        if (s == TAVN_QP_TERMINAL_SINGULAR || (exact && !*reach))
            /* the goal out of the linearisation's reach: the gap's least squares */
            s = solve_elastic(p, c, RESTORE_GAP_WEIGHT);
        if (s && (exact || s != TAVN_QP_MAX_ITER)) break;
        for (ls = 0; ls <= MAX_BACKTRACK; ++ls, alpha *= 0.5) {
            if (trial_point(p, x0, alpha, EVAL_STEP, 1)) continue;
            if (infeasibility(p, p->xt, &dmax) <= (1.0 - ARMIJO * alpha) * d0) break;
        }
        if (ls > MAX_BACKTRACK) break;
        memcpy(p->x, p->xt, sizeof p->x);
        memcpy(p->u, p->ut, sizeof p->u);
    }
    p->iter0 += it;
    return TAVN_PLANNER_LINESEARCH;
}

/* A start's fixed ends (x_0 = x0, x_N = the goal) and, with cold, its QPs' active sets
 * cleared (a warm start with multipliers keeps the last solve's). */
static void start_ends(tavn_planner *p, const double *x0, int cold)
{
    int k, i;
    if (cold)
        for (k = 0; k < N; ++k)
            for (i = 0; i < NU; ++i) p->st[k].act[i] = 0;
    for (i = 0; i < NX; ++i) {
        p->x[0][i] = x0[i];
        p->x[N][i] = p->x_goal[i];
    }
}

/* The start of index st (N_STARTS, see tavn_planner.h; 0, the warm start, is in p->x
 * already) into p->x, p->u; 0 when it does not exist. */
static int start_guess(tavn_planner *p, const double *x0, double t_f, int st)
{
    int k, i;
    if (st == 1) {
        cold_start(p, x0, t_f);
    } else if (st == 2) {
        aim_yaw(p, x0, t_f);
    } else if (st == 3) {
        interpolate(p, x0, t_f);
    } else if (st == 4) {
        double sc, e0[NX], eN[NX];
        if (!(p->hs > 0.0)) return 0;
        sc = p->hs / p->h;
        for (i = 0; i < NX; ++i) {
            e0[i] = x0[i] - p->xs[0][i];
            eN[i] = p->x_goal[i] - p->xs[N][i];
        }
        for (k = 0; k <= N; ++k) {
            double w = (double)k / N;
            for (i = 0; i < NX; ++i) p->x[k][i] = p->xs[k][i] + (1.0 - w) * e0[i] + w * eN[i];
            for (i = 6; i < 9; ++i) p->x[k][i] = p->xs[k][i] * sc + (1.0 - w) * e0[i] + w * eN[i];
            if (k < N)
                for (i = 0; i < NU; ++i)
                    p->u[k][i] = tavn_clampd(i == 2 ? p->us[k][i] * sc : p->us[k][i],
                                             tavn_planner_u_min[i], tavn_planner_u_max[i]);
        }
    } else {
        return 0;
    }
    return 1;
}

/* The converged solution has the target behind the camera at a node although x0 has it
 * in front: it lost the target. */
static int loses_target(const tavn_planner *p, const double *x0)
{
    int k;
    if (depth(x0, p->target) < DEPTH_MIN) return 0;
    for (k = 1; k < N; ++k)
        if (depth(p->x[k], p->target) < DEPTH_MIN) return 1;
    return 0;
}

int tavn_planner_solve(tavn_planner *p, const double *x0, const double *x_goal,
                       const double *target_w, double t_f)
{
    int s = valid(p), i, st, last = TAVN_PLANNER_MAX_ITER_REACHED, budget, restored = 0;
    int reach = 1;   /* the goal in reach of the restorations */
    if (s) return s;
    p->iter = p->qp_iter = 0;
    p->start = -1;
    p->hess_full = 0;
    p->violation = 0.0;
    if (!x0 || !x_goal || (s = tavn_check_input(x0, NX)) || (s = tavn_check_input(x_goal, NX))) {
        p->warm = p->lam_warm = 0;   /* no fallback can be stored: at least drop the warm start */
        return (p->status = x0 && x_goal ? s : TAVN_ERR_NULL);
    }
    for (i = 0; i < NX; ++i) p->x_goal[i] = x_goal[i];
    p->x_goal[5] = x0[5] + tavn_wrap(x_goal[5] - x0[5]);
    /* from here on x0 and the goal are valid: every failure stores the PBVS fallback */
    if (!target_w) return fail(p, x0, t_f, TAVN_ERR_NULL);
    if ((s = tavn_check_input(target_w, 3)) != 0) return fail(p, x0, t_f, s);
    if (!tavn_finite(t_f)) return fail(p, x0, t_f, TAVN_ERR_NONFINITE_INPUT);
    if (!(t_f > 0.0 && t_f <= TAVN_PLANNER_TF_MAX)) return fail(p, x0, t_f, TAVN_ERR_ARGUMENT);
    if (t_f < TAVN_PLANNER_TF_MIN) return fail(p, x0, t_f, TAVN_ERR_ARGUMENT);
    for (i = 0; i < 3; ++i) p->target[i] = target_w[i];
    p->h = t_f / N;
    if (depth(p->x_goal, target_w) < DEPTH_MIN) return fail(p, x0, t_f, TAVN_ERR_TARGET_BEHIND);
    budget = p->budget_iter > 0 ? p->budget_iter : 3 * TAVN_PLANNER_MAX_ITER;
    p->fb = HUGE_VAL;
    p->iter0 = 0;
    p->t_start = p->clock && p->deadline_us > 0.0 ? p->clock(p->clock_ctx) : 0.0;
    for (st = p->warm ? 0 : 1; st <= N_STARTS; ++st) {
        int newton = st == 0 && p->lam_warm;
        if (st == N_STARTS && !restored) break;   /* no start stalled at an infeasible iterate */
        if (st > 0 && !start_guess(p, x0, t_f, st == N_STARTS ? 1 : st)) continue;
        start_ends(p, x0, st > 0 || !p->lam_warm);
        p->lam_warm = 0;
        if (st == N_STARTS) {
            /* no start converged and one stalled at an infeasible iterate: the cold start
             * restored to feasibility first (where the objective drew every start's
             * iterates away from the feasible set, e.g. a t_f near min_tf), then the SQP */
            s = restore(p, x0, budget, &reach, 1);
            p->iter = p->iter0;
            if (s == TAVN_OK) {
                s = sqp(p, x0, 0, budget);
                p->iter0 = p->iter;
            }
        } else {
            s = sqp(p, x0, newton, budget);
            p->iter0 = p->iter;
            if (s == TAVN_PLANNER_LINESEARCH && p->defect > CUT_FEAS && !restored++) {
                int r = restore(p, x0, budget, &reach, 0);
                p->iter = p->iter0;
                if (r == TAVN_OK) {
                    s = sqp(p, x0, 0, budget);   /* from the feasible iterate */
                    p->iter0 = p->iter;
                } else if (r == TAVN_PLANNER_CUT_SHORT) {
                    s = r;
                }
            }
        }
        if (s == TAVN_OK && !loses_target(p, x0)) {
            memcpy(p->xs, p->x, sizeof p->xs);
            memcpy(p->us, p->u, sizeof p->us);
            p->hs = p->h;
            p->start = st;
            p->warm = 1;
            p->lam_warm = 1;
#ifdef TAVN_PLANNER_NSC
            sc_violation(&p->x[0][0], &p->violation);
            if (p->violation > TAVN_PLANNER_SC_TOL)
                return (p->status = TAVN_PLANNER_STATE_VIOLATION);
#endif
            return (p->status = TAVN_OK);
        }
        last = s == TAVN_OK ? TAVN_PLANNER_TARGET_LOST : s;
        if (s == TAVN_PLANNER_CUT_SHORT) break;
    }
    if (last == TAVN_PLANNER_CUT_SHORT) {
        if (p->fb == HUGE_VAL) return fail(p, x0, t_f, TAVN_PLANNER_CUT_SHORT_FALLBACK);
        memcpy(p->x, p->xb, sizeof p->x);
        memcpy(p->u, p->ub, sizeof p->u);
        p->objective = p->fb;
#ifdef TAVN_PLANNER_NSC
        sc_violation(&p->x[0][0], &p->violation);
#endif
        p->warm = 1;   /* the next solve continues from it */
        p->lam_warm = 0;
        return (p->status = TAVN_PLANNER_CUT_SHORT);
    }
    return fail(p, x0, t_f, last);
}

int tavn_planner_set_budget(tavn_planner *p, int max_iterations, double deadline_us,
                            tavn_planner_clock clock, void *clock_ctx)
{
    int s = valid(p);
    if (s) return s;
    if (!tavn_finite(deadline_us)) return TAVN_ERR_NONFINITE_INPUT;
    p->budget_iter = max_iterations > 0 ? max_iterations : 0;
    p->deadline_us = deadline_us > 0.0 ? deadline_us : 0.0;
    p->clock = clock;
    p->clock_ctx = clock_ctx;
    return TAVN_OK;
}

double tavn_planner_state_violation(const tavn_planner *p)
{
    return valid(p) ? -1.0 : p->violation;
}

int tavn_planner_start_used(const tavn_planner *p)
{
    return valid(p) ? -1 : p->start;
}

int tavn_planner_get_solution(const tavn_planner *p, int k, double *x, double *u)
{
    int s = valid(p), i;
    if (s) return s;
    if (k < 0 || k > N) return TAVN_ERR_RANGE;
    if (x)
        for (i = 0; i < NX; ++i) x[i] = p->x[k][i];
    if (u && k < N)
        for (i = 0; i < NU; ++i) u[i] = p->u[k][i];
    return TAVN_OK;
}

int tavn_planner_stats(const tavn_planner *p, int *iterations, double *kkt, double *objective_value,
                       double *defect, int *qp_iterations)
{
    int s = valid(p);
    if (s) return s;
    if (iterations) *iterations = p->iter;
    if (kkt) *kkt = p->kkt;
    if (objective_value) *objective_value = p->objective;
    if (defect) *defect = p->defect;
    if (qp_iterations) *qp_iterations = p->qp_iter;
    return TAVN_OK;
}

/* Minimum time of a 1-D double integrator from distance-to-go d and velocity v (towards
 * the goal positive) to rest at the goal, accelerating with at most a1 towards the goal
 * and a2 away from it. */
static double min_time_1d(double d, double v, double a1, double a2)
{
    double vp, o;
    if (d < 0.0) {   /* mirror: the goal behind */
        d = -d;
        v = -v;
        o = a1;
        a1 = a2;
        a2 = o;
    }
    if (v > 0.0 && v * v / (2.0 * a2) > d) {   /* overshoots: brake, then come back */
        o = v * v / (2.0 * a2) - d;
        vp = sqrt(2.0 * o / (1.0 / a2 + 1.0 / a1));
        return v / a2 + vp / a2 + vp / a1;
    }
    vp = sqrt((2.0 * d + v * v / a1) / (1.0 / a1 + 1.0 / a2));
    return (vp - v) / a1 + vp / a2;
}

double tavn_planner_min_tf(const double *x0, const double *x_goal)
{
    double g = tavn_planner_g, tr, tp, tilt, ah, aup, adn, dx, dy, dh, ex, ey, t, m, dyaw;
    int i;
    if (!x0 || !x_goal) return -1.0;
    for (i = 0; i < NX; ++i)
        if (!tavn_finite(x0[i]) || !tavn_finite(x_goal[i])) return -1.0;
    tr = tavn_planner_k_att[0] * (fabs(tavn_planner_u_min[0]) > fabs(tavn_planner_u_max[0])
                                  ? fabs(tavn_planner_u_min[0]) : fabs(tavn_planner_u_max[0]));
    tp = tavn_planner_k_att[1] * (fabs(tavn_planner_u_min[1]) > fabs(tavn_planner_u_max[1])
                                  ? fabs(tavn_planner_u_min[1]) : fabs(tavn_planner_u_max[1]));
    if (tr > 1.5) tr = 1.5;
    if (tp > 1.5) tp = 1.5;
    /* the largest tilt (both angles at their limits) and the thrust that holds the height */
    tilt = acos(cos(tr) * cos(tp));
    ah = g * tan(tilt);
    m = tavn_planner_u_max[3] * tavn_planner_u_max[3] - g * g;
    if (m > 0.0 && sqrt(m) < ah) ah = sqrt(m);
    aup = tavn_planner_u_max[3] - g;
    adn = g - tavn_planner_u_min[3];
    if (!(ah > 1e-9) || !(aup > 1e-9)) return TAVN_PLANNER_TF_MAX;
    if (adn < 1e-9) adn = 1e-9;
    dx = x_goal[0] - x0[0];
    dy = x_goal[1] - x0[1];
    dh = sqrt(dx * dx + dy * dy);
    ex = dh > 1e-12 ? dx / dh : 1.0;
    ey = dh > 1e-12 ? dy / dh : 0.0;
    /* horizontal: along the move and across it (the start's sideways speed to cancel) */
    t = min_time_1d(dh, x0[6] * ex + x0[7] * ey, ah, ah);
    m = min_time_1d(0.0, x0[7] * ex - x0[6] * ey, ah, ah);
    if (m > t) t = m;
    m = min_time_1d(x_goal[2] - x0[2], x0[8], aup, adn);
    if (m > t) t = m;
    dyaw = fabs(tavn_wrap(x_goal[5] - x0[5]));
    m = dyaw / (fabs(tavn_planner_u_min[2]) > fabs(tavn_planner_u_max[2])
                ? fabs(tavn_planner_u_min[2]) : fabs(tavn_planner_u_max[2]));
    if (m > t) t = m;
    return t;
}
