/* Riccati-based primal-dual active-set solver for the box-constrained LQ problem
 *
 *   min  sum_{k<N} ½dx_kᵀQ_k dx_k + q_kᵀdx_k + ½du_kᵀR_k du_k + du_kᵀS_k dx_k + r_kᵀdu_k
 *        + ½dx_NᵀQ_N dx_N + q_Nᵀdx_N
 *   s.t. dx_0 given, dx_{k+1} = A_k dx_k + B_k du_k + b_k, lb_k <= du_k <= ub_k,
 *        optionally dx_N = c (terminal equality).
 *
 * For a fixed active set (clamped components fixed at their bound) the problem is
 * solved exactly by one backward Riccati recursion on the free columns (tavn_qp_factor,
 * independent of dx_0) and a forward pass (tavn_qp_solve_factored).  The active set
 * is then updated from the bound multipliers g = R du + r + Bᵀλ_{k+1} until it no
 * longer changes; each change refactors only the stages up to the last changed one
 * (the later ones' factorisation does not depend on it).  A repeated active set (cycling) switches to a primal active-set
 * method with projected face steps (monotone objective); with the terminal constraint,
 * a failed or cycling solve first runs a primal-dual interior point on the bounds
 * (Mehrotra predictor-corrector: one Riccati factorisation and two solves per iteration,
 * at most 30 iterations, up to 60 while its steps still go >= half the way) whose bound
 * set starts the exact active set again, and if that
 * fails the method of multipliers on dx_N = c (inner box QPs without it), finished by an
 * exact solve of the final active set (with nonconvex set, the multipliers are not run:
 * a bound set that the interior point converged to and the exact solve of that set does
 * not reproduce shows a Hessian that is not convex there, TAVN_QP_SINGULAR; their
 * 30-300 factorisations gave steps the planner mostly rejected).  An interior point that
 * loses the terminal constraint, or does not converge, ends the solve as unreachable
 * (TAVN_QP_TERMINAL_SINGULAR): the multipliers never solved such a QP, at hundreds of
 * iterations each, so a QP's work stays bounded.
 * The terminal constraint uses the affine dependence on its multiplier nu (9 extra
 * right-hand sides through the backward pass, which also accumulates dx_N/dnu, then
 * a pivoted LU of a 9x9 system).
 *
 * Matrices are dense, column-major (M[i + rows*j]).  All memory is the caller's: an
 * array of N+1 stages (stage N holds Q_N, q_N) and a tavn_qp header.
 */
#ifndef TAVN_QP_H
#define TAVN_QP_H

#include "tavn_config.h"
#include "tavn_status.h"

#define TAVN_QP_HIST 16
#define TAVN_QP_NSC_MAX 8      /* soft state-constraint rows per stage */
#define TAVN_QP_INF 1e10       /* |lo| or |hi| >= this: that side of the row is absent */
#define TAVN_QP_EQ_MAX 48      /* row sides at their bound the exact finish takes at once */

/* Soft (exact l1) stage inequalities on the state, one per stage 0..N (stage 0 is fixed
 * by dx0 and ignored):  lo_j - sl_j <= C_j dx_k <= hi_j + su_j,  sl, su >= 0, the
 * objective gaining rho_j (sl_j + su_j).  The problem stays feasible whatever the
 * bounds.  Solved exactly for a classification of the rows' sides (violated, at the
 * bound, inactive) by one factorisation and one sensitivity per side at its bound; the
 * classification comes from the last solve (warm) or from a primal-dual interior point
 * whose every iteration is one Riccati factorisation (the rows condense into Q_k, q_k). */
typedef struct tavn_qp_sc {
    double C[TAVN_QP_NSC_MAX * TAVN_NX];   /* row j: C[TAVN_NX*j + i] */
    double lo[TAVN_QP_NSC_MAX], hi[TAVN_QP_NSC_MAX], rho[TAVN_QP_NSC_MAX];
    /* solution: violations (soft slacks) and multipliers (in [0, rho]) of each side */
    double sl[TAVN_QP_NSC_MAX], su[TAVN_QP_NSC_MAX];
    double yl[TAVN_QP_NSC_MAX], yu[TAVN_QP_NSC_MAX];
    /* interior-point scratch: constraint slacks t, soft-slack multipliers w; Q, q kept */
    double tl[TAVN_QP_NSC_MAX], tu[TAVN_QP_NSC_MAX], wl[TAVN_QP_NSC_MAX], wu[TAVN_QP_NSC_MAX];
    double Qs[TAVN_NX * TAVN_NX], qs[TAVN_NX], x[TAVN_NX];
    double dya[TAVN_QP_NSC_MAX];   /* the affine (predictor) step of C_j dx */
    int cls[2 * TAVN_QP_NSC_MAX];  /* side 2j (lower), 2j+1 (upper): 0 inactive, 1 at the
                                    * bound, 2 violated (the exact finish's classification) */
} tavn_qp_sc;

typedef struct tavn_qp_stage {
    /* problem data (A, B, b, R, r, lb, ub unused at stage N) */
    double A[TAVN_NX * TAVN_NX];
    double B[TAVN_NX * TAVN_NU];
    double b[TAVN_NX];
    double Q[TAVN_NX * TAVN_NX];
    double R[TAVN_NU * TAVN_NU];
    double S[TAVN_NU * TAVN_NX]; /* cross term (zero unless set, e.g. exact Hessians) */
    double q[TAVN_NX];
    double r[TAVN_NU];
    double lb[TAVN_NU];
    double ub[TAVN_NU];
    /* solution */
    double dx[TAVN_NX];
    double du[TAVN_NU];
    double lam[TAVN_NX];   /* costate: lam_k = P_k dx_k + p_k */
    double g[TAVN_NU];     /* R du + r + Bᵀlam_{k+1}; > 0 at lb, < 0 at ub, 0 when free */
    int act[TAVN_NU];      /* 0 free, -1 at lb, +1 at ub: in = guess, out = final */
    /* factorisation of the current active set */
    double P[TAVN_NX * TAVN_NX];
    double p[TAVN_NX];
    double K[TAVN_NU * TAVN_NX];
    double k[TAVN_NU];
    double L[TAVN_NU * TAVN_NU];
    /* terminal-constraint mode: p_k += Pi_k nu, du_k += Kn_k nu; Y_N = d dx_N / d nu, and
     * for 0 < k < N Y_k = Gamma_k, its partial sum over stages >= k (restart point of a
     * partial refactorisation)  (Pi row-major: Pi[NX*i + j] = (Pi_k)_ij; Kn, Y
     * column-major as the rest) */
    double Pi[TAVN_NX * TAVN_NX];
    double Kn[TAVN_NU * TAVN_NX];
    double Y[TAVN_NX * TAVN_NX];
    /* scratch (fallback paths) */
    double du_old[TAVN_NU];
    double d[TAVN_NU];
    double Rs[TAVN_NU * TAVN_NU], rs[TAVN_NU];   /* interior point: R, r kept aside */
    double sl[TAVN_NU], su[TAVN_NU], zl[TAVN_NU], zu[TAVN_NU]; /* slacks, multipliers */
    double fix[TAVN_NU];   /* act[] of the stage's current factorisation (as doubles) */
} tavn_qp_stage;

typedef struct tavn_qp {
    int N;
    int max_iter;          /* active-set iterations (factorisations after the first) */
    int terminal;          /* 1: enforce dx_N = c */
    int nonconvex;         /* 1: the Hessian may be indefinite off the free inputs (an
                            * exact or blended Newton Hessian): a terminal-mode QP whose
                            * interior point converged to a bound set that the exact active
                            * set does not confirm is not convex there, and ends as
                            * TAVN_QP_SINGULAR (fallback 7) instead of the multipliers */
    double c[TAVN_NX];
    int factored;          /* factorisation valid for the stages' act[] */
    /* statistics of the last solve */
    int iter;
    int factorizations;
    int fallback;          /* 0 none, 1 primal active set (cycling), 2 multipliers on nu
                            * (terminal), 3 interior point then active set (terminal; the
                            * interior point alone when it failed: unreachable), 7 the
                            * interior point, its bound set not confirmed (nonconvex);
                            * with state rows: 6 exact finish from the last classification,
                            * 5 interior point then exact finish, 4 interior point alone */
    double nu[TAVN_NX];
    double M[TAVN_NX * TAVN_NX]; /* LU of Y_N (terminal mode) */
    int piv[TAVN_NX];
    unsigned long long hist[TAVN_QP_HIST];
    int nhist;
    /* structural non-zeros of every A_k, B_k (tavn_qp_set_structure; dense by default):
     * column j of A has a_nz[j] non-zero rows a_row[NX*j + 0 .. a_nz[j]-1], likewise B */
    unsigned char a_nz[TAVN_NX];
    unsigned char b_nz[TAVN_NU];
    unsigned char a_row[TAVN_NX * TAVN_NX];
    unsigned char b_row[TAVN_NX * TAVN_NU];
    /* soft state constraints (tavn_qp_set_state_constraints; 0 rows: the exact active-set
     * path above, untouched) */
    int nsc;
    tavn_qp_sc *sc;
    /* exact finish of the rows: the sides at their bound (stage, 2j + upper), their
     * sensitivity matrix (LU, pivots) and multipliers */
    int neq;
    int eqk[TAVN_QP_EQ_MAX], eqj[TAVN_QP_EQ_MAX], eqp[TAVN_QP_EQ_MAX];
    double eqS[TAVN_QP_EQ_MAX * TAVN_QP_EQ_MAX], eqv[TAVN_QP_EQ_MAX];
} tavn_qp;

/* N >= 1 stages (arrays of N+1), max_iter >= 1.  Clears the terminal constraint. */
int tavn_qp_setup(tavn_qp *qp, int N, int max_iter);
/* c: terminal target dx_N = c (NX values), or NULL to remove the constraint. */
int tavn_qp_set_terminal(tavn_qp *qp, const double *c);
/* Declare the structural non-zeros of every stage's A and B (column-major 0/1 masks of
 * NX*NX and NX*NU entries; NULL = dense).  Entries outside them must be zero in every
 * stage: the products skip them.  tavn_qp_setup resets both to dense. */
int tavn_qp_set_structure(tavn_qp *qp, const unsigned char *A_nz, const unsigned char *B_nz);
/* Soft state constraints: sc is the caller's array of N+1 stages (C, lo, hi, rho of
 * rows 0..nsc-1 filled in; rho > 0), nsc in 0..TAVN_QP_NSC_MAX (0 or sc NULL: none).
 * With rows the solve is the exact finish (fallback 6 or 5, see tavn_qp.fallback) or,
 * when no classification is consistent, the interior point converged to 1e-9 (fallback
 * 4); the violations and multipliers are returned in sc[k].sl/su/yl/yu, the
 * classification in sc[k].cls (kept: the next solve's warm start). */
int tavn_qp_set_state_constraints(tavn_qp *qp, tavn_qp_sc *sc, int nsc);
/* Sum over k >= 1 of rho_j (sl_j + su_j) of the current solution (0 without rows). */
double tavn_qp_sc_penalty(const tavn_qp *qp);

/* The rows as the config states them (constraints: block): row j bounds the state
 * component index[j] (kind 0) or the speed |(vx, vy, vz)| (kind 1) to [lo_j, hi_j]
 * (+-TAVN_QP_INF: no side), exact l1 penalty weight per unit of violation. */
typedef struct {
    int n;
    const int *kind, *index;
    const double *lo, *hi;
    double weight;
} tavn_qp_rows;
/* Sum (l1) and, in *vmax, the largest of the rows' violations at nodes k0..k1 of the
 * states x (row-major, NX per node). */
double tavn_qp_rows_violation(const tavn_qp_rows *r, const double *x, int k0, int k1,
                              double *vmax);
/* sc[k0..k1]: the rows linearised at x (a box row bounds dx_i; the speed row is
 * v̄ᵀdv/|v̄| <= v_max - |v̄|, none while |v̄| ~ 0, where it cannot be active). */
void tavn_qp_rows_linearise(const tavn_qp_rows *r, tavn_qp_sc *sc, const double *x,
                            int k0, int k1);

/* Backward recursion for the stages' current act[] (independent of dx_0). */
int tavn_qp_factor(tavn_qp *qp, tavn_qp_stage *st);
/* Forward pass from dx0 and active-set iterations (refactoring when it changes). */
int tavn_qp_solve_factored(tavn_qp *qp, tavn_qp_stage *st, const double *dx0);
/* tavn_qp_factor + tavn_qp_solve_factored. */
int tavn_qp_solve(tavn_qp *qp, tavn_qp_stage *st, const double *dx0);
/* One solve for the stages' act[] as given (factorisation, forward pass, multipliers; no
 * active-set iterations, no state rows): TAVN_OK when that set is the QP's (no free input
 * outside its box, no clamped one's multiplier of the wrong sign), TAVN_QP_MAX_ITER when
 * it is not (the solution of that set is left in st), TAVN_QP_SINGULAR when the Hessian
 * is not positive definite on the free inputs.  With an active set from an earlier QP
 * this is the equality-constrained step of an SQP whose active set has settled. */
int tavn_qp_solve_active(tavn_qp *qp, tavn_qp_stage *st, const double *dx0);
/* Objective value of the stages' current (dx, du). */
double tavn_qp_objective(const tavn_qp *qp, const tavn_qp_stage *st);

int tavn_qp_sizeof_stage(void);
int tavn_qp_sizeof(void);
int tavn_qp_sizeof_sc(void);   /* sizeof(tavn_qp_sc): the bindings' layout check */
/* TAVN_ERR_CORRUPT unless every count and index the solver reads from qp and st[0..N]
 * is in range (N and max_iter as set up, flags 0/1, act[] in {-1, 0, 1}, the structure's
 * rows and the LU pivots < NX): the entry points' guard against a corrupted struct. */
int tavn_qp_check_state(const tavn_qp *qp, const tavn_qp_stage *st, int N, int max_iter);

#endif
