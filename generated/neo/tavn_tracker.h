/* Real-time-iteration NMPC tracker (paper eq. 5): multiple shooting, Gauss-Newton,
 * box limits on u, f_ext held over the horizon, preparation / feedback split.
 *
 * Typical use at each control tick:
 *   tavn_tracker_set_reference(&t, k, x_ref, u_ref);   k = 0..N (optional)
 *   tavn_tracker_set_disturbance(&t, f_ext);            (optional)
 *   tavn_tracker_set_target(&t, target);                (optional, perception-aware term)
 *   tavn_tracker_step(&t, x0, u0);                      apply u0
 * or, to cut the latency after the state arrives, call tavn_tracker_preparation()
 * once the references are set and tavn_tracker_feedback() when x0 arrives.  Changing
 * references or disturbance after preparation makes feedback prepare again.
 * Callers whose tick equals TAVN_TRACKER_DT call tavn_tracker_shift() after each step.
 *
 * Repeated steps at the same x0 (with no new references, disturbance, guess or shift in
 * between, as the start-up iterations do) are an SQP on the OCP, globalised by a
 * backtracking line search on the l1 merit cost + mu |defects|_1: the merit at the new
 * iterate comes with the next preparation (which the tick needs anyway); only when the
 * full step did not decrease it is the step halved (one more preparation per halving).
 * A normal tick (x0 changed) skips the test and keeps its cost.
 *
 * Soft state constraints (config constraints:, the planner's rows TAVN_PLANNER_SC_* at
 * nodes 1..N, exact l1 penalty TAVN_PLANNER_SC_WEIGHT): the feedback first solves the QP
 * without them (the forward pass from the preparation's factorisation); only when that
 * step violates a linearised row does it solve the QP again with the rows, by the QP's
 * interior point (one Riccati factorisation per iteration, fallback 4 in qp_info).  A
 * step that violates no row is the constrained QP's solution too, so a tick away from
 * the bounds costs what it cost before.  The merit of repeated steps includes the l1
 * penalty.  A new plan that violates a row by more than TAVN_PLANNER_SC_TOL returns
 * TAVN_TRACKER_STATE_VIOLATION (u0 is the plan's first input, applied as on success);
 * tavn_tracker_state_violation gives the largest violation.
 * Status: 0 success, > 0 solve outcome, < 0 API error (tavn_status_string).  On every
 * non-zero status u0 is finite, inside the bounds and safe: the first input of the
 * current (shifted previous) plan, which a failed solve leaves in place, else level
 * hover.
 */
#ifndef TAVN_TRACKER_H
#define TAVN_TRACKER_H

#include "tavn_config.h"
#include "tavn_status.h"
#include "tavn_qp.h"

typedef struct tavn_tracker {
    tavn_qp qp;
    tavn_qp_stage st[TAVN_TRACKER_N + 1];
    double x[TAVN_TRACKER_N + 1][TAVN_NX];   /* plan = linearisation point */
    double u[TAVN_TRACKER_N][TAVN_NU];
    double x_ref[TAVN_TRACKER_N + 1][TAVN_NX];
    double u_ref[TAVN_TRACKER_N][TAVN_NU];
    double f_ext[3];
    double target[3];  /* world position of the target (perception-aware term) */
    int has_target;
    int prepared;      /* linearisation and factorisation match the plan and data */
    int status;        /* status of the last feedback */
    int magic;
    /* merit line search of repeated steps at one x0 (see above) */
    double xl[TAVN_TRACKER_N + 1][TAVN_NX];  /* the iterate the last step started from */
    double ul[TAVN_TRACKER_N][TAVN_NU];
    double sx[TAVN_TRACKER_N + 1][TAVN_NX];  /* the last step */
    double su[TAVN_TRACKER_N][TAVN_NU];
    double x0l[TAVN_NX];                     /* its x0 */
    double phi_l, dphi_l;                    /* merit at xl and its derivative along the step */
    double mu;                               /* l1 penalty */
    double alpha;                            /* fraction of the step taken */
    double f_cur, c_cur;                     /* cost and l1 defects at the prepared plan */
    int ls_ok;                               /* xl, sx belong to this problem */
    int backtracks;                          /* step halvings in the last feedback */
    /* soft state constraints (absent without a constraints: block) */
    double violation;                        /* largest row violation of the plan, nodes 1..N */
#ifdef TAVN_PLANNER_NSC
    tavn_qp_sc sc[TAVN_TRACKER_N + 1];       /* the rows linearised at the prepared plan */
    double p_cur;                            /* their l1 penalty at the prepared plan */
#endif
} tavn_tracker;

int tavn_tracker_init(tavn_tracker *t);
int tavn_tracker_set_reference(tavn_tracker *t, int k, const double *x_ref, const double *u_ref);
int tavn_tracker_set_disturbance(tavn_tracker *t, const double *f_ext);
int tavn_tracker_preparation(tavn_tracker *t);
int tavn_tracker_feedback(tavn_tracker *t, const double *x0, double *u0);
int tavn_tracker_step(tavn_tracker *t, const double *x0, double *u0);
int tavn_tracker_shift(tavn_tracker *t);
int tavn_tracker_get_solution(const tavn_tracker *t, int k, double *x, double *u);
/* Overwrite the warm start at stage k (x at k = 0..N, u at k = 0..N-1; either may be NULL). */
int tavn_tracker_set_guess(tavn_tracker *t, int k, const double *x, const double *u);
/* Active-set iterations and fallback mode (0 none, else the QP's fallback path) of the last QP. */
int tavn_tracker_qp_info(const tavn_tracker *t, int *iterations, int *fallback);
int tavn_tracker_sizeof(void);
/* The target's world position for the perception-aware term (tracker.image_weight > 0:
 * weight * e'He at every stage, e = pi(x_k, target) - p_i); stored but unused otherwise. */
int tavn_tracker_set_target(tavn_tracker *t, const double *target);
/* Step halvings of the merit line search in the last feedback (0 on a normal tick). */
int tavn_tracker_backtracks(const tavn_tracker *t);
/* Largest soft state-constraint violation (m, m/s, rad) of the current plan at nodes
 * 1..N, from the last feedback (0 without a constraints: block); -1 on a bad struct. */
double tavn_tracker_state_violation(const tavn_tracker *t);

#endif
