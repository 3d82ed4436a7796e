/* Optimal visual-servoing planner (paper eq. 4): the trajectory from x0 to the goal in
 * t_f that keeps the target's re-projection error small under the dynamics.
 *
 *   min  sum_{k<N} ½|x_k - x_N|²_Q + ½|u_k - u_ref|²_R + ½ e(x_k)ᵀ H e(x_k)
 *   s.t. x_0 = x0, x_{k+1} = RK4(x_k, u_k, t_f/N), x_N = x_goal, u_min <= u_k <= u_max
 *
 * Method: SQP with a Gauss-Newton Hessian (the image term is a least-squares
 * residual), then near the solution Newton steps with the Lagrangian Hessian (inertia
 * corrected), each QP solved by the Riccati active-set solver of tavn_qp with its
 * exact terminal equality, globalised by a backtracking line search on the l1 merit
 * function f + mu*|defects|_1.  Warm start: the previous solution (after a solve or
 * tavn_planner_set_guess), else the cold start (tavn_planner_cold_start); after a
 * converged solve also its multipliers, and the next solve takes Newton steps from its
 * first iteration.
 *
 * Status: 0 success, > 0 solve outcome, < 0 API error (tavn_status_string).  On every
 * non-zero status the stored solution is the PBVS interpolation from x0 to x_goal
 * (when x0 and x_goal are valid), so tavn_planner_get_solution always returns a
 * usable, finite fallback.
 */
#ifndef TAVN_PLANNER_H
#define TAVN_PLANNER_H

#include "tavn_config.h"
#include "tavn_status.h"
#include "tavn_qp.h"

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
    double reg;                              /* Newton-phase regularisation delta */
    double objective;
    double kkt;                              /* final KKT residual (inf-norm) */
    double defect;                           /* final max |dynamics defect| */
    int iter;                                /* SQP iterations of the last solve */
    int qp_iter;                             /* active-set iterations, summed */
    int warm;                                /* x, u hold a usable initial guess */
    int lam_warm;                            /* lam holds the multipliers of a converged solve */
    int status;
    int magic;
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
/* Drop the warm start: the next solve starts cold (see tavn_planner_cold_start). */
int tavn_planner_reset(tavn_planner *p);
/* Fill the solution with the cold start for x0, x_goal, t_f (the PBVS line flown with
 * minimum-jerk timing, attitudes and thrust from its acceleration) and drop the warm
 * start; for inspection, a solve does this by itself. */
int tavn_planner_cold_start(tavn_planner *p, const double *x0, const double *x_goal, double t_f);
/* Statistics of the last solve (any pointer may be NULL). */
int tavn_planner_stats(const tavn_planner *p, int *iterations, double *kkt, double *objective,
                       double *defect, int *qp_iterations);
int tavn_planner_sizeof(void);

#endif
