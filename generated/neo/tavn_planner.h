/* Optimal visual-servoing planner (paper eq. 4): the trajectory from x0 to the goal in
 * t_f that keeps the target's re-projection error small under the dynamics.
 *
 *   min  sum_{k<N} ½|x_k - x_N|²_Q + ½|u_k - u_ref|²_R + ½ e(x_k)ᵀ H e(x_k)
 *   s.t. x_0 = x0, x_{k+1} = RK4(x_k, u_k, t_f/N), x_N = x_goal, u_min <= u_k <= u_max
 *
 * Method: SQP, a first Gauss-Newton step (the image term is a least-squares residual),
 * then Newton steps with the Lagrangian Hessian blended towards the Gauss-Newton one,
 * H_GN + theta (H - H_GN), where it is not convex or its step does not descend (and,
 * while it is blended or after the exact QP's step was rejected at a nearly feasible
 * iterate, first the exact Newton step on the last QP's active set,
 * tavn_qp_solve_active, taken when that set is still the QP's and the step descends;
 * after a rejection, failed tries skip the next 1, 2, 4, ... rejections),
 * each QP solved by the Riccati active-set solver of tavn_qp with its exact terminal
 * equality (when that is unreachable, an elastic QP with the Gauss-Newton Hessian and a
 * terminal penalty), globalised by a backtracking line search on the l1 merit function
 * f + mu*|defects|_1: the linear full step first, then the step rolled out in closed loop
 * with the QP's Riccati gains (x' = RK4(x, u) - (1 - alpha) b: the defects shrink
 * exactly) for the full and every shorter step.  The Newton Hessian's dynamics part uses
 * half the model's RK4 substeps (model.newton_hessian_substeps) until full exact-Newton
 * steps converge only linearly (two in a row that cut the KKT residual by less than 4x),
 * then the model's own for the rest of the solve.  Warm start: the previous solution (after a solve or
 * tavn_planner_set_guess), else the cold start (tavn_planner_cold_start); after a
 * converged solve also its multipliers, and the next solve takes Newton steps from its
 * first iteration.
 *
 * Starts: a start runs while it makes progress, up to the whole budget; one that stalls
 * at an infeasible iterate (no step descends the merit) first restores feasibility, once
 * per solve (Gauss-Newton steps that keep only the input weights, onto the linearised
 * goal or, out of its reach, towards it in least squares, while each removes >= 5 % of
 * the defects and goal gap) and the SQP resumes from there; a start that still stalls
 * (line search, a failed QP) is not a failure but a reason to try the next, in this order: the warm start (if any), the
 * cold start, the cold start with the yaw held towards the target, the PBVS poses, and
 * the last converged solution time-scaled to the new t_f (if any).  The image residual is
 * smooth and bounded for any depth (tavn_gen.model.image_plane_expr), so a start that puts
 * the target behind the camera is a valid start.  TAVN_PLANNER_TARGET_LOST is returned
 * only when the converged solution has the target behind the camera (depth < 5 cm) at a
 * node although it is in front at x0.
 *
 * Budget (tavn_planner_set_budget): a total of SQP iterations over all starts (default
 * 3 * TAVN_PLANNER_MAX_ITER) and/or a deadline in microseconds on a caller-supplied
 * clock.  When it runs out (the only iteration limit: TAVN_PLANNER_MAX_ITER_REACHED is
 * no longer returned) the solve returns TAVN_PLANNER_CUT_SHORT with the best feasible iterate seen (max dynamics
 * defect and terminal gap <= 1e-6, lowest objective), or TAVN_PLANNER_CUT_SHORT_FALLBACK
 * with the PBVS interpolation when there was none.
 *
 * Converged: the stationarity residual <= tol (1 + the objective's largest x-gradient)
 * with dynamics defects and terminal gap <= 1e-10, or, when the line search on an
 * exact-Hessian QP's step fails at such a feasible iterate, the step's predicted decrease
 * (the Newton decrement |gᵀΔw|) below 1e-13 of the objective: ~10x its rounding over N
 * stage terms, so no step could show a decrease (the residual, in the Hessian's scale,
 * then stays above tol where the image term's curvature is large).
 *
 * Status: 0 success, > 0 solve outcome, < 0 API error (tavn_status_string).  On every
 * non-zero status but TAVN_PLANNER_CUT_SHORT the stored solution is the PBVS
 * interpolation from x0 to x_goal (when x0 and x_goal are valid), so
 * tavn_planner_get_solution always returns a usable, finite fallback.
 */
#ifndef TAVN_PLANNER_H
#define TAVN_PLANNER_H

#include "tavn_config.h"
#include "tavn_status.h"
#include "tavn_qp.h"

/* A monotonic clock in microseconds, for the planner's deadline (ctx: the caller's). */
typedef double (*tavn_planner_clock)(void *ctx);

typedef struct tavn_planner {
    tavn_qp qp;
    tavn_qp_stage st[TAVN_PLANNER_N + 1];
    double x[TAVN_PLANNER_N + 1][TAVN_NX];   /* current iterate / solution */
    double u[TAVN_PLANNER_N][TAVN_NU];
    double xt[TAVN_PLANNER_N + 1][TAVN_NX];  /* line-search trial */
    double ut[TAVN_PLANNER_N][TAVN_NU];
    double fx[TAVN_PLANNER_N][TAVN_NX];      /* RK4(x_k, u_k) at the iterate */
    double lam[TAVN_PLANNER_N + 1][TAVN_NX];  /* dynamics multipliers of the last QP */
    double lamt[TAVN_PLANNER_N + 1][TAVN_NX]; /* the QP's multipliers for the full-step trial */
    /* the model at the iterate (or the full-step trial): image residual, its Jacobian
     * (column-major 2 x NX) and the Lagrangian Hessian blocks (Newton phase) */
    double res[TAVN_PLANNER_N][2];
    double gdyn[TAVN_PLANNER_N][TAVN_NX + TAVN_NU]; /* (A, B)ᵀ lam_{k+1}: the KKT test */
    double gimg[TAVN_PLANNER_N][TAVN_NX];    /* Jᵀ r */
    double jac[TAVN_PLANNER_N][2 * TAVN_NX];
    double hxx[TAVN_PLANNER_N][TAVN_NX * TAVN_NX];
    double hux[TAVN_PLANNER_N][TAVN_NU * TAVN_NX];
    double huu[TAVN_PLANNER_N][TAVN_NU * TAVN_NU];
    double x_goal[TAVN_NX];                  /* goal, yaw unwrapped next to x0's */
    double target[3];
    double f_ext[3];                         /* disturbance (tavn_planner_set_disturbance) */
    double h;                                /* t_f / N */
    double mu;                               /* l1 merit penalty */
    double theta;                            /* Newton Hessian weight (H_GN + theta (H - H_GN)) */
    int hess_full;                           /* Newton Hessians with the model's RK4 substeps */
    double objective;
    double kkt;                              /* final KKT residual (inf-norm) */
    double defect;                           /* final max |dynamics defect| */
    int iter;                                /* SQP iterations of the last solve */
    int qp_iter;                             /* active-set iterations, summed */
    int warm;                                /* x, u hold a usable initial guess */
    int lam_warm;                            /* lam holds the multipliers of a converged solve */
    int status;
    int magic;
    /* multi-start and budget (see above) */
    double xb[TAVN_PLANNER_N + 1][TAVN_NX];  /* best feasible iterate of this solve */
    double ub[TAVN_PLANNER_N][TAVN_NU];
    double fb;                               /* its objective (HUGE_VAL: none yet) */
    double xs[TAVN_PLANNER_N + 1][TAVN_NX];  /* last converged solution ... */
    double us[TAVN_PLANNER_N][TAVN_NU];
    double hs;                               /* ... and its step (0: none) */
    double deadline_us;                      /* per solve, on clock (0: none) */
    double t_start;
    tavn_planner_clock clock;
    void *clock_ctx;
    int budget_iter;                         /* SQP iterations per solve, all starts */
    int iter0;                               /* iterations of the earlier starts */
    int start;                               /* the start that converged (0 warm, 1 cold, ...) */
#ifdef TAVN_PLANNER_NSC
    tavn_qp_sc sc[TAVN_PLANNER_N + 1];       /* soft state-constraint rows of the QP */
#endif
    double violation;                        /* max state-constraint violation of the solution */
} tavn_planner;

int tavn_planner_init(tavn_planner *p);
/* x0, x_goal: 9-states; target_w: the target point in the world frame; t_f in
 * [TAVN_PLANNER_TF_MIN, TAVN_PLANNER_TF_MAX] s.  NULL or invalid x0 / x_goal: the status,
 * the stored solution untouched but the warm start dropped. */
int tavn_planner_solve(tavn_planner *p, const double *x0, const double *x_goal,
                       const double *target_w, double t_f);
/* k = 0..N; u at k = N is left untouched (may be NULL). */
int tavn_planner_get_solution(const tavn_planner *p, int k, double *x, double *u);
/* Initial guess for the next solve (k = 0..N; u ignored at N). */
int tavn_planner_set_guess(tavn_planner *p, int k, const double *x, const double *u);
/* The external force per unit mass f_ext (world, m/s^2; default 0) in the dynamics
 * x_{k+1} = RK4(x_k, u_k, f_ext, t_f/N) of eq. 2, as the tracker's set_disturbance. */
int tavn_planner_set_disturbance(tavn_planner *p, const double *f_ext);
/* Drop the warm start and clear the QP's workspace: the next solve starts cold (see
 * tavn_planner_cold_start) and gives what it gives after tavn_planner_init (with the same
 * disturbance and budget), except that start 4 (the last converged solution,
 * time-scaled) is kept for when starts 1-3 fail. */
int tavn_planner_reset(tavn_planner *p);
/* Fill the solution with the cold start for x0, x_goal, t_f (the PBVS line flown with
 * minimum-jerk timing, attitudes and thrust from its acceleration) and drop the warm
 * start; for inspection, a solve does this by itself. */
int tavn_planner_cold_start(tavn_planner *p, const double *x0, const double *x_goal, double t_f);
/* Statistics of the last solve (any pointer may be NULL). */
int tavn_planner_stats(const tavn_planner *p, int *iterations, double *kkt, double *objective,
                       double *defect, int *qp_iterations);
int tavn_planner_sizeof(void);
/* The solve budget, kept until changed: at most max_iterations SQP iterations per solve
 * over all starts (<= 0: 3 * TAVN_PLANNER_MAX_ITER) and, when clock is not NULL and
 * deadline_us > 0, at most deadline_us microseconds of clock per solve. */
int tavn_planner_set_budget(tavn_planner *p, int max_iterations, double deadline_us,
                            tavn_planner_clock clock, void *clock_ctx);
/* The start (0 warm, 1 cold, 2 yaw towards the target, 3 PBVS poses, 4 time-scaled last
 * solution, 5 the cold start restored to feasibility first, tried when no other start
 * converged and one stalled at an infeasible iterate) that produced the last solution,
 * -1 for none. */
int tavn_planner_start_used(const tavn_planner *p);
/* Max violation of the config's soft state constraints (m, m/s, rad) by the stored
 * solution (0 without constraints; -1 for an invalid planner).  Above the config's
 * tolerance the solve returned TAVN_PLANNER_STATE_VIOLATION. */
double tavn_planner_state_violation(const tavn_planner *p);
/* The shortest t_f worth trying for the move x0 -> x_goal (s, > 0): rest-to-rest minimum
 * time of a point mass under the thrust and tilt limits (horizontal, climb, descent,
 * each from x0's velocity), and of the yaw under the yaw-rate limit, the largest of
 * them.  A lower bound (attitude lag, drag and coupling ignored): below it no input
 * sequence within the limits reaches the goal.  Returns -1 on NULL or non-finite input. */
double tavn_planner_min_tf(const double *x0, const double *x_goal);

#endif
