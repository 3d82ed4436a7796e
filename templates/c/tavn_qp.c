#include "tavn_qp.h"

#include <math.h>

#define NX TAVN_NX
#define NU TAVN_NU
#define BOUND_TOL 1e-10   /* violation / multiplier tolerance of the active-set test */

int tavn_qp_sizeof_stage(void) { return (int)sizeof(tavn_qp_stage); }
int tavn_qp_sizeof(void) { return (int)sizeof(tavn_qp); }
int tavn_qp_sizeof_sc(void) { return (int)sizeof(tavn_qp_sc); }

static int finite_vec(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!(v[i] - v[i] == 0.0)) return 0;
    return 1;
}

int tavn_qp_setup(tavn_qp *qp, int N, int max_iter)
{
    int i;
    if (!qp) return TAVN_ERR_NULL;
    if (N < 1 || max_iter < 1) return TAVN_ERR_ARGUMENT;
    qp->N = N;
    qp->max_iter = max_iter;
    qp->terminal = 0;
    qp->nonconvex = 0;
    qp->factored = 0;
    qp->iter = 0;
    qp->factorizations = 0;
    qp->fallback = 0;
    qp->nhist = 0;
    for (i = 0; i < NX; ++i) { qp->c[i] = 0.0; qp->nu[i] = 0.0; qp->piv[i] = i; }
    for (i = 0; i < NX * NX; ++i) qp->M[i] = 0.0;
    for (i = 0; i < TAVN_QP_HIST; ++i) qp->hist[i] = 0;
    qp->nsc = 0;
    qp->sc = 0;
    return tavn_qp_set_structure(qp, 0, 0);
}

int tavn_qp_set_state_constraints(tavn_qp *qp, tavn_qp_sc *sc, int nsc)
{
    if (!qp) return TAVN_ERR_NULL;
    if (nsc < 0 || nsc > TAVN_QP_NSC_MAX) return TAVN_ERR_ARGUMENT;
    qp->nsc = sc ? nsc : 0;
    qp->sc = sc;
    qp->factored = 0;
    return TAVN_OK;
}

double tavn_qp_sc_penalty(const tavn_qp *qp)
{
    int k, j;
    double v = 0.0;
    if (!qp || !qp->sc) return 0.0;
    for (k = 1; k <= qp->N; ++k)
        for (j = 0; j < qp->nsc; ++j)
            v += qp->sc[k].rho[j] * (qp->sc[k].sl[j] + qp->sc[k].su[j]);
    return v;
}

static double rows_value(const tavn_qp_rows *r, int j, const double *x)
{
    return r->kind[j] ? sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8]) : x[r->index[j]];
}

double tavn_qp_rows_violation(const tavn_qp_rows *r, const double *x, int k0, int k1,
                              double *vmax)
{
    int k, j;
    double s = 0.0, v;
    *vmax = 0.0;
    for (k = k0; k <= k1; ++k)
        for (j = 0; j < r->n; ++j) {
            double y = rows_value(r, j, &x[NX * k]);
            v = r->lo[j] > -TAVN_QP_INF && y < r->lo[j] ? r->lo[j] - y
                : (r->hi[j] < TAVN_QP_INF && y > r->hi[j] ? y - r->hi[j] : 0.0);
            s += v;
            if (v > *vmax) *vmax = v;
        }
    return s;
}

void tavn_qp_rows_linearise(const tavn_qp_rows *r, tavn_qp_sc *sc, const double *x,
                            int k0, int k1)
{
    int k, j, i;
    for (k = k0; k <= k1; ++k) {
        tavn_qp_sc *c = &sc[k];
        const double *xk = &x[NX * k];
        for (j = 0; j < r->n; ++j) {
            double *row = &c->C[NX * j], y = rows_value(r, j, xk);
            for (i = 0; i < NX; ++i) row[i] = 0.0;
            c->rho[j] = r->weight;
            c->lo[j] = r->lo[j] > -TAVN_QP_INF ? r->lo[j] - y : -TAVN_QP_INF;
            c->hi[j] = r->hi[j] < TAVN_QP_INF ? r->hi[j] - y : TAVN_QP_INF;
            if (r->kind[j] == 0) {
                row[r->index[j]] = 1.0;
            } else if (y > 1e-9) {
                for (i = 6; i < 9; ++i) row[i] = xk[i] / y;
            } else {
                c->lo[j] = -TAVN_QP_INF;
                c->hi[j] = TAVN_QP_INF;
            }
        }
    }
}

int tavn_qp_set_structure(tavn_qp *qp, const unsigned char *A_nz, const unsigned char *B_nz)
{
    int i, j;
    if (!qp) return TAVN_ERR_NULL;
    for (j = 0; j < NX; ++j) {
        qp->a_nz[j] = 0;
        for (i = 0; i < NX; ++i)
            if (!A_nz || A_nz[i + NX * j]) qp->a_row[NX * j + qp->a_nz[j]++] = (unsigned char)i;
    }
    for (j = 0; j < NU; ++j) {
        qp->b_nz[j] = 0;
        for (i = 0; i < NX; ++i)
            if (!B_nz || B_nz[i + NX * j]) qp->b_row[NX * j + qp->b_nz[j]++] = (unsigned char)i;
    }
    qp->factored = 0;
    return TAVN_OK;
}

int tavn_qp_set_terminal(tavn_qp *qp, const double *c)
{
    int i;
    if (!qp) return TAVN_ERR_NULL;
    if (c && !finite_vec(c, NX)) return TAVN_ERR_NONFINITE_INPUT;
    qp->terminal = c != 0;
    for (i = 0; i < NX; ++i) qp->c[i] = c ? c[i] : 0.0;
    qp->factored = 0;
    return TAVN_OK;
}

/* Cholesky of G with the active rows/columns replaced by the identity. */
static int chol_reduced(const double *G, const int *act, double *L)
{
    int i, j, l;
    for (j = 0; j < NU; ++j) {
        for (i = 0; i < NU; ++i) {
            double v = (act[i] || act[j]) ? (i == j ? 1.0 : 0.0) : G[i + NU * j];
            L[i + NU * j] = v;
        }
    }
    for (j = 0; j < NU; ++j) {
        double d = L[j + NU * j];
        for (l = 0; l < j; ++l) d -= L[j + NU * l] * L[j + NU * l];
        if (!(d > 1e-14 * (1.0 + fabs(L[j + NU * j])))) return TAVN_QP_SINGULAR;
        d = sqrt(d);
        L[j + NU * j] = d;
        for (i = j + 1; i < NU; ++i) {
            double v = L[i + NU * j];
            for (l = 0; l < j; ++l) v -= L[i + NU * l] * L[j + NU * l];
            L[i + NU * j] = v / d;
        }
        for (i = 0; i < j; ++i) L[i + NU * j] = 0.0;
    }
    return TAVN_OK;
}

static double bound_of(const tavn_qp_stage *s, int i)
{
    return s->act[i] < 0 ? s->lb[i] : s->ub[i];
}

/* x = L⁻ᵀL⁻¹x with the inverse diagonal dinv of L */
static void chol_solve_d(const double *L, const double *dinv, double *x)
{
    int i, l;
    for (i = 0; i < NU; ++i) {
        double v = x[i];
        for (l = 0; l < i; ++l) v -= L[i + NU * l] * x[l];
        x[i] = v * dinv[i];
    }
    for (i = NU - 1; i >= 0; --i) {
        double v = x[i];
        for (l = i + 1; l < NU; ++l) v -= L[l + NU * i] * x[l];
        x[i] = v * dinv[i];
    }
}

/* One backward Riccati step: stage s from its successor n (P, p, Pi).  The products
 * with A and B run over their structural non-zeros (qp->a_row, b_row) as axpys of
 * contiguous columns.  With G = R + BᵀPB reduced to the free set and G~ = L Lᵀ,
 * S~ = S + BᵀPA with the clamped rows zeroed and V = L⁻¹S~: K = -L⁻ᵀV and
 * P = Q + AᵀPA - VᵀV (mirrored from its upper triangle). */
static int backward_stage(tavn_qp *qp, tavn_qp_stage *s, const tavn_qp_stage *n,
                          int terminal)
{
    /* row-major work arrays (Xr[a][j] = X[a, j]); PAt[l][.] = row l of PA */
    double PA[NX][NX], PAt[NX][NX], PB[NU][NX], PBt[NX][NU], w[NX], Sr[NU][NX], Vr[NU][NX];
    double Kr[NU][NX], H[NX], G[NU * NU], gu[NU], rhs[NU], dinv[NU];
    double S[NU * NX];
    int i, j, l, a, t, st;
    const double *P = n->P, *A = s->A, *B = s->B;

    /* PA = P A, PB = P B (columns), w = p + P b */
    for (j = 0; j < NX; ++j) {
        const unsigned char *rows = qp->a_row + NX * j;
        double c[NX];
        for (i = 0; i < NX; ++i) c[i] = 0.0;
        for (t = 0; t < qp->a_nz[j]; ++t) {
            const double *Pl = P + NX * rows[t], v = A[rows[t] + NX * j];
            for (i = 0; i < NX; ++i) c[i] += Pl[i] * v;
        }
        for (i = 0; i < NX; ++i) PA[j][i] = c[i];
    }
    for (j = 0; j < NU; ++j) {
        const unsigned char *rows = qp->b_row + NX * j;
        double c[NX];
        for (i = 0; i < NX; ++i) c[i] = 0.0;
        for (t = 0; t < qp->b_nz[j]; ++t) {
            const double *Pl = P + NX * rows[t], v = B[rows[t] + NX * j];
            for (i = 0; i < NX; ++i) c[i] += Pl[i] * v;
        }
        for (i = 0; i < NX; ++i) PB[j][i] = c[i];
    }
    for (i = 0; i < NX; ++i) w[i] = n->p[i];
    for (l = 0; l < NX; ++l) {
        const double v = s->b[l];
        for (i = 0; i < NX; ++i) w[i] += P[i + NX * l] * v;
    }
    for (l = 0; l < NX; ++l) {
        for (j = 0; j < NX; ++j) PAt[l][j] = PA[j][l];
        for (a = 0; a < NU; ++a) PBt[l][a] = PB[a][l];
    }
    /* rows of S = S_k + BᵀPA and G = R + BᵀPB, gu = r + Bᵀw */
    for (a = 0; a < NU; ++a) {
        const unsigned char *rows = qp->b_row + NX * a;
        double c[NX], g[NU], v = s->r[a];
        for (j = 0; j < NX; ++j) c[j] = s->S[a + NU * j];
        for (j = 0; j < NU; ++j) g[j] = s->R[a + NU * j];
        for (t = 0; t < qp->b_nz[a]; ++t) {
            const int r = rows[t];
            const double bv = B[r + NX * a];
            for (j = 0; j < NX; ++j) c[j] += bv * PAt[r][j];
            for (j = 0; j < NU; ++j) g[j] += bv * PBt[r][j];
        }
        for (l = 0; l < NX; ++l) v += B[l + NX * a] * w[l];
        for (j = 0; j < NX; ++j) Sr[a][j] = c[j];
        for (j = 0; j < NU; ++j) G[a + NU * j] = g[j];
        gu[a] = v;
    }
    st = chol_reduced(G, s->act, s->L);
    if (st) return st;
    for (a = 0; a < NU; ++a) dinv[a] = 1.0 / s->L[a + NU * a];
    /* V = L⁻¹S~ and K = -L⁻ᵀV, row by row (zero rows at the clamped components) */
    for (a = 0; a < NU; ++a) {
        double c[NX];
        for (j = 0; j < NX; ++j) c[j] = s->act[a] ? 0.0 : Sr[a][j];
        for (l = 0; l < a; ++l) {
            const double v = s->L[a + NU * l];
            for (j = 0; j < NX; ++j) c[j] -= v * Vr[l][j];
        }
        for (j = 0; j < NX; ++j) Vr[a][j] = c[j] * dinv[a];
    }
    for (a = NU - 1; a >= 0; --a) {
        double c[NX];
        for (j = 0; j < NX; ++j) c[j] = -Vr[a][j];
        for (l = a + 1; l < NU; ++l) {
            const double v = s->L[l + NU * a];
            for (j = 0; j < NX; ++j) c[j] -= v * Kr[l][j];
        }
        for (j = 0; j < NX; ++j) Kr[a][j] = c[j] * dinv[a];
    }
    for (j = 0; j < NX; ++j)
        for (a = 0; a < NU; ++a) {
            s->K[a + NU * j] = Kr[a][j];
            S[a + NU * j] = Sr[a][j];
        }
    /* k: G_ff k_f = -(gu_f + G_fa c_a), k_a = c_a */
    for (a = 0; a < NU; ++a) {
        if (s->act[a]) {
            rhs[a] = bound_of(s, a);
        } else {
            double v = -gu[a];
            for (l = 0; l < NU; ++l)
                if (s->act[l]) v -= G[a + NU * l] * bound_of(s, l);
            rhs[a] = v;
        }
    }
    chol_solve_d(s->L, dinv, rhs);
    for (a = 0; a < NU; ++a) s->k[a] = rhs[a];
    /* P = Q + AᵀPA - VᵀV: column j = A's columns weighted ... mirrored from i <= j */
    for (j = 0; j < NX; ++j) {
        const unsigned char *rows = qp->a_row + NX * j;
        for (i = 0; i < NX; ++i) H[i] = 0.0;
        for (t = 0; t < qp->a_nz[j]; ++t) {
            const double v = A[rows[t] + NX * j];
            for (i = 0; i < NX; ++i) H[i] += v * PAt[rows[t]][i];
        }
        for (a = 0; a < NU; ++a) {
            const double v = Vr[a][j];
            for (i = 0; i < NX; ++i) H[i] -= v * Vr[a][i];
        }
        for (i = 0; i <= j; ++i) {
            const double v = H[i] + 0.5 * (s->Q[i + NX * j] + s->Q[j + NX * i]);
            s->P[i + NX * j] = v;
            s->P[j + NX * i] = v;
        }
    }
    /* p = q + Aᵀw + Sᵀk (dense dots of contiguous columns: cheaper than gathers) */
    for (i = 0; i < NX; ++i) {
        double v = s->q[i];
        for (l = 0; l < NX; ++l) v += A[l + NX * i] * w[l];
        for (a = 0; a < NU; ++a) v += S[a + NU * i] * s->k[a];
        s->p[i] = v;
    }
    if (terminal) {
        /* p_k += Pi_k nu, du_k += Kn_k nu: Kn = -G~^-1 (BᵀPi_{k+1}) on the free rows,
         * Pi_k = AᵀPi_{k+1} + SᵀKn; and Y_N = d dx_N / d nu accumulates backward as
         * Gamma_k = Gamma_{k+1} - Knᵀ G Kn = Gamma_{k+1} - Knᵀ M (M = -BᵀPi, free rows),
         * in qp->M, so no forward sweep is needed.  A and B enter by their non-zeros. */
        const double *Pn = n->Pi;   /* row-major: row r of Pi_{k+1} is Pn + NX*r */
        double Mf[NU][NX], Knr[NU][NX];
        for (a = 0; a < NU; ++a) {
            double c[NX];
            for (j = 0; j < NX; ++j) c[j] = 0.0;
            if (!s->act[a]) {
                const unsigned char *rows = qp->b_row + NX * a;
                for (t = 0; t < qp->b_nz[a]; ++t) {
                    const double *pr = Pn + NX * rows[t], v = B[rows[t] + NX * a];
                    for (j = 0; j < NX; ++j) c[j] -= v * pr[j];
                }
            }
            for (j = 0; j < NX; ++j) Mf[a][j] = c[j];
        }
        /* Kn = G~^-1 Mf, all NX columns at once by rows (zero rows at the clamped ones) */
        for (a = 0; a < NU; ++a) {
            double c[NX];
            for (j = 0; j < NX; ++j) c[j] = Mf[a][j];
            for (l = 0; l < a; ++l) {
                const double v = s->L[a + NU * l];
                for (j = 0; j < NX; ++j) c[j] -= v * Knr[l][j];
            }
            for (j = 0; j < NX; ++j) Knr[a][j] = c[j] * dinv[a];
        }
        for (a = NU - 1; a >= 0; --a) {
            double c[NX];
            for (j = 0; j < NX; ++j) c[j] = Knr[a][j];
            for (l = a + 1; l < NU; ++l) {
                const double v = s->L[l + NU * a];
                for (j = 0; j < NX; ++j) c[j] -= v * Knr[l][j];
            }
            for (j = 0; j < NX; ++j) Knr[a][j] = c[j] * dinv[a];
        }
        for (j = 0; j < NX; ++j)
            for (a = 0; a < NU; ++a) s->Kn[a + NU * j] = Knr[a][j];
        /* row i of Pi_k = sum_r A[r][i] (row r of Pi_{k+1}) + sum_a S~[a][i] (row a of Kn) */
        for (i = 0; i < NX; ++i) {
            const unsigned char *rows = qp->a_row + NX * i;
            double c[NX];
            for (j = 0; j < NX; ++j) c[j] = 0.0;
            for (t = 0; t < qp->a_nz[i]; ++t) {
                const double *pr = Pn + NX * rows[t], v = A[rows[t] + NX * i];
                for (j = 0; j < NX; ++j) c[j] += v * pr[j];
            }
            for (a = 0; a < NU; ++a) {
                const double v = Sr[a][i];
                for (j = 0; j < NX; ++j) c[j] += v * Knr[a][j];
            }
            for (j = 0; j < NX; ++j) s->Pi[NX * i + j] = c[j];
        }
        /* Gamma -= Knᵀ Mf, column j: axpys of the rows of Kn */
        for (j = 0; j < NX; ++j) {
            double *Mc = qp->M + NX * j, c[NX];
            for (i = 0; i < NX; ++i) c[i] = Mc[i];
            for (a = 0; a < NU; ++a) {
                const double v = Mf[a][j];
                for (i = 0; i < NX; ++i) c[i] -= v * Knr[a][i];
            }
            for (i = 0; i < NX; ++i) Mc[i] = c[i];
        }
    }
    return TAVN_OK;
}

/* LU with partial pivoting of the m x m matrix M (in place, column-major). */
static int lu_factor_n(double *M, int *piv, int m)
{
    int i, j, l;
    double scale = 0.0;
    for (i = 0; i < m * m; ++i)
        if (fabs(M[i]) > scale) scale = fabs(M[i]);
    if (!(scale > 0.0)) return TAVN_QP_TERMINAL_SINGULAR;
    for (j = 0; j < m; ++j) {
        int pr = j;
        double best = fabs(M[j + m * j]);
        for (i = j + 1; i < m; ++i)
            if (fabs(M[i + m * j]) > best) { best = fabs(M[i + m * j]); pr = i; }
        piv[j] = pr;
        if (!(best > 1e-12 * scale)) return TAVN_QP_TERMINAL_SINGULAR;
        if (pr != j)
            for (l = 0; l < m; ++l) {
                double t = M[j + m * l];
                M[j + m * l] = M[pr + m * l];
                M[pr + m * l] = t;
            }
        for (i = j + 1; i < m; ++i) {
            double f = M[i + m * j] / M[j + m * j];
            M[i + m * j] = f;
            for (l = j + 1; l < m; ++l) M[i + m * l] -= f * M[j + m * l];
        }
    }
    return TAVN_OK;
}

static void lu_solve_n(const double *M, const int *piv, int m, double *x)
{
    int i, l;
    for (i = 0; i < m; ++i) {
        double t = x[piv[i]];
        x[piv[i]] = x[i];
        x[i] = t;
    }
    for (i = 0; i < m; ++i)
        for (l = 0; l < i; ++l) x[i] -= M[i + m * l] * x[l];
    for (i = m - 1; i >= 0; --i) {
        for (l = i + 1; l < m; ++l) x[i] -= M[i + m * l] * x[l];
        x[i] /= M[i + m * i];
    }
}

static int lu_factor(double *M, int *piv) { return lu_factor_n(M, piv, NX); }
static void lu_solve(const double *M, const int *piv, double *x) { lu_solve_n(M, piv, NX, x); }

/* Backward pass for the stages' act[].  top = N-1: the whole horizon.  top < N-1: only
 * stages top..0, the later ones keeping their factorisation (valid when the problem data
 * are those of the last factorisation and only stages <= top changed their act[]: see
 * refactor); in terminal mode Gamma restarts from Gamma_{top+1}, kept in st[top+1].Y.
 * Each factored stage records its active set in fix[] and (terminal) Gamma_k in Y. */
static int factor_from(tavn_qp *qp, tavn_qp_stage *st, int top)
{
    int N, i, j, k, a, s;
    N = qp->N;
    qp->factored = 0;
    if (top >= N - 1) {
        top = N - 1;
        for (j = 0; j < NX; ++j)
            for (i = 0; i < NX; ++i) {
                st[N].P[i + NX * j] = 0.5 * (st[N].Q[i + NX * j] + st[N].Q[j + NX * i]);
                st[N].Pi[i + NX * j] = i == j ? 1.0 : 0.0;
            }
        for (i = 0; i < NX; ++i) st[N].p[i] = st[N].q[i];
        if (qp->terminal)
            for (i = 0; i < NX * NX; ++i) qp->M[i] = 0.0;   /* Gamma_N = 0 */
    } else if (qp->terminal && top >= 0) {
        for (i = 0; i < NX * NX; ++i) qp->M[i] = st[top + 1].Y[i];   /* Gamma_{top+1} */
    }
    for (k = top; k >= 0; --k) {
        s = backward_stage(qp, &st[k], &st[k + 1], qp->terminal);
        if (s) {
            st[k].fix[0] = 2.0;   /* no active set: a later refactor redoes this stage */
            return s;
        }
        for (a = 0; a < NU; ++a) st[k].fix[a] = (double)st[k].act[a];
        if (qp->terminal && k > 0)
            for (i = 0; i < NX * NX; ++i) st[k].Y[i] = qp->M[i];   /* Gamma_k */
    }
    qp->factorizations++;
    if (qp->terminal && top >= 0) {
        for (i = 0; i < NX * NX; ++i) st[N].Y[i] = qp->M[i];   /* Y_N = Gamma_0 */
        s = lu_factor(qp->M, qp->piv);
        if (s) return s;
    }
    qp->factored = 1;
    return TAVN_OK;
}

static int factor(tavn_qp *qp, tavn_qp_stage *st)
{
    return factor_from(qp, st, qp->N - 1);
}

/* Refactorisation after an active-set change, the data unchanged since the last
 * (successful) factorisation: from the last stage whose act[] differs from the one it was
 * factored with (fix[]) backwards. */
static int refactor(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, a, top = -1;
    for (k = qp->N - 1; k >= 0 && top < 0; --k)
        for (a = 0; a < NU; ++a)
            if ((double)st[k].act[a] != st[k].fix[a]) { top = k; break; }
    return factor_from(qp, st, top);
}

int tavn_qp_factor(tavn_qp *qp, tavn_qp_stage *st)
{
    if (!qp || !st) return TAVN_ERR_NULL;
    return factor(qp, st);
}

/* The vector part of the backward step (p_k, k_k) for new q, r, b with the matrices of
 * the current factorisation (P_{k+1}, L, and K, Pi, Kn, Y_N unchanged):
 * k = -G~⁻¹(r + Bᵀw + G_fa c_a) with w = p_{k+1} + P_{k+1} b, and
 * p = q + Aᵀw + (S_k + BᵀP_{k+1}A)ᵀk = q + S_kᵀk + Aᵀ(w + P_{k+1} B k).
 * hom: the homogeneous problem (b, r, q and the clamped values zero) with the extra
 * linear term qx (or none) at this stage: a sensitivity of the solution. */
static void backward_vector(const tavn_qp_stage *n, tavn_qp_stage *s, int hom, const double *qx)
{
    double w[NX], v[NX], bk[NX], rhs[NU], dinv[NU], ca[NX], pca[NX];
    int i, l, a, any = 0;
    const double *P = n->P, *A = s->A, *B = s->B;
    for (i = 0; i < NX; ++i) { w[i] = n->p[i]; ca[i] = 0.0; }
    if (!hom)
        for (l = 0; l < NX; ++l) {
            const double bl = s->b[l];
            for (i = 0; i < NX; ++i) w[i] += P[i + NX * l] * bl;
        }
    for (a = 0; a < NU; ++a)
        if (s->act[a] && !hom) {
            const double c = bound_of(s, a);
            any = 1;
            for (i = 0; i < NX; ++i) ca[i] += B[i + NX * a] * c;
        }
    if (any)
        for (i = 0; i < NX; ++i) {
            double t = 0.0;
            for (l = 0; l < NX; ++l) t += P[i + NX * l] * ca[l];
            pca[i] = t;
        }
    for (a = 0; a < NU; ++a) {
        double t;
        dinv[a] = 1.0 / s->L[a + NU * a];
        if (s->act[a]) { rhs[a] = hom ? 0.0 : bound_of(s, a); continue; }
        t = hom ? 0.0 : s->r[a];
        for (l = 0; l < NX; ++l) t += B[l + NX * a] * (any ? w[l] + pca[l] : w[l]);
        if (any)
            for (l = 0; l < NU; ++l)
                if (s->act[l]) t += s->R[a + NU * l] * bound_of(s, l);
        rhs[a] = -t;
    }
    chol_solve_d(s->L, dinv, rhs);
    for (a = 0; a < NU; ++a) s->k[a] = rhs[a];
    for (i = 0; i < NX; ++i) bk[i] = 0.0;
    for (a = 0; a < NU; ++a)
        for (i = 0; i < NX; ++i) bk[i] += B[i + NX * a] * rhs[a];
    for (i = 0; i < NX; ++i) {
        double t = w[i];
        for (l = 0; l < NX; ++l) t += P[i + NX * l] * bk[l];
        v[i] = t;
    }
    for (i = 0; i < NX; ++i) {
        double t = (hom ? 0.0 : s->q[i]) + (qx ? qx[i] : 0.0);
        for (a = 0; a < NU; ++a) t += s->S[a + NU * i] * rhs[a];
        for (l = 0; l < NX; ++l) t += A[l + NX * i] * v[l];
        s->p[i] = t;
    }
}

/* The backward pass's vectors alone for the current (complete) factorisation. */
static void factor_vector(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, i;
    for (i = 0; i < NX; ++i) st[qp->N].p[i] = st[qp->N].q[i];
    for (k = qp->N - 1; k >= 0; --k) backward_vector(&st[k + 1], &st[k], 0, 0);
}

/* The same for the homogeneous problem with the linear term qx at stage kx alone (the
 * later stages' p and k are zero). */
static void factor_sensitivity(tavn_qp *qp, tavn_qp_stage *st, int kx, const double *qx)
{
    int N = qp->N, k, i;
    for (k = kx; k <= N; ++k) {
        for (i = 0; i < NX; ++i) st[k].p[i] = (k == N && kx == N) ? qx[i] : 0.0;
        if (k < N)
            for (i = 0; i < NU; ++i) st[k].k[i] = 0.0;
    }
    for (k = kx < N ? kx : N - 1; k >= 0; --k)
        backward_vector(&st[k + 1], &st[k], 1, k == kx ? qx : 0);
}

/* dx, du from dx0 with du = K dx + k + Kn nu (nu used when use_nu; hom: b taken as 0). */
static void forward_b(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, int use_nu, int hom)
{
    int N = qp->N, i, l, a, k;
    for (i = 0; i < NX; ++i) st[0].dx[i] = dx0[i];
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        double *xn = st[k + 1].dx, du[NU];
        for (a = 0; a < NU; ++a) du[a] = c->k[a];
        for (l = 0; l < NX; ++l)
            for (a = 0; a < NU; ++a) du[a] += c->K[a + NU * l] * c->dx[l];
        if (use_nu)
            for (l = 0; l < NX; ++l)
                for (a = 0; a < NU; ++a) du[a] += c->Kn[a + NU * l] * qp->nu[l];
        for (a = 0; a < NU; ++a) c->du[a] = du[a];
        /* dx_{k+1} = b + A dx + B du: dense axpys of contiguous columns (cheaper here than
         * scattering the structural non-zeros) */
        for (i = 0; i < NX; ++i) xn[i] = hom ? 0.0 : c->b[i];
        for (l = 0; l < NX; ++l) {
            const double v = c->dx[l];
            for (i = 0; i < NX; ++i) xn[i] += c->A[i + NX * l] * v;
        }
        for (a = 0; a < NU; ++a) {
            const double v = du[a];
            for (i = 0; i < NX; ++i) xn[i] += c->B[i + NX * a] * v;
        }
    }
}

static void forward(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, int use_nu)
{
    forward_b(qp, st, dx0, use_nu, 0);
}

/* lam_k = P_k dx_k + p_k (+ Pi_k nu) and g_k = R du + r + Bᵀlam_{k+1}. */
static void duals(tavn_qp *qp, tavn_qp_stage *st)
{
    int N = qp->N, i, l, a, k;
    for (k = 0; k <= N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (i = 0; i < NX; ++i) {
            double v = c->p[i];
            for (l = 0; l < NX; ++l) v += c->P[l + NX * i] * c->dx[l];   /* P symmetric */
            if (qp->terminal)
                for (l = 0; l < NX; ++l) v += c->Pi[NX * i + l] * qp->nu[l];   /* row-major */
            c->lam[i] = v;
        }
    }
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (a = 0; a < NU; ++a) {
            double v = c->r[a];
            for (l = 0; l < NU; ++l) v += c->R[a + NU * l] * c->du[l];
            for (l = 0; l < NX; ++l) v += c->S[a + NU * l] * c->dx[l];
            for (l = 0; l < NX; ++l) v += c->B[l + NX * a] * st[k + 1].lam[l];
            c->g[a] = v;
        }
    }
}

static int solve_fixed(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int i;
    if (qp->terminal) {
        double rhs[NX];
        forward(qp, st, dx0, 0);
        for (i = 0; i < NX; ++i) rhs[i] = qp->c[i] - st[qp->N].dx[i];
        lu_solve(qp->M, qp->piv, rhs);
        for (i = 0; i < NX; ++i) qp->nu[i] = rhs[i];
        forward(qp, st, dx0, 1);
    } else {
        forward(qp, st, dx0, 0);
    }
    duals(qp, st);
    return TAVN_OK;
}

/* dx, du of the current factorisation (as solve_fixed, without the duals); hom: the
 * homogeneous problem (dx0, b and c zero). */
static void solve_primal(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, int hom)
{
    int i;
    forward_b(qp, st, dx0, 0, hom);
    if (qp->terminal) {
        double rhs[NX];
        for (i = 0; i < NX; ++i) rhs[i] = (hom ? 0.0 : qp->c[i]) - st[qp->N].dx[i];
        lu_solve(qp->M, qp->piv, rhs);
        for (i = 0; i < NX; ++i) qp->nu[i] = rhs[i];
        forward_b(qp, st, dx0, 1, hom);
    }
}

static unsigned long long act_hash(const tavn_qp *qp, const tavn_qp_stage *st)
{
    unsigned long long h = 1469598103934665603ULL;
    int k, a;
    for (k = 0; k < qp->N; ++k)
        for (a = 0; a < NU; ++a) {
            h ^= (unsigned long long)(st[k].act[a] + 1);
            h *= 1099511628211ULL;
        }
    return h;
}

/* Primal-dual active-set update: clamp violated bounds, free wrong-signed multipliers. */
static int update_active(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, a, changes = 0;
    for (k = 0; k < qp->N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (a = 0; a < NU; ++a) {
            double z = c->du[a] - c->g[a] / c->R[a + NU * a];
            int nw = z < c->lb[a] - BOUND_TOL ? -1 : (z > c->ub[a] + BOUND_TOL ? 1 : 0);
            if (nw != c->act[a]) {
                c->act[a] = nw;
                ++changes;
            }
        }
    }
    return changes;
}

static double clampd(double v, double lo, double hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* dx from dx0 and the current du (linear dynamics). */
static void simulate(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int N = qp->N, i, l, a, k;
    for (i = 0; i < NX; ++i) st[0].dx[i] = dx0[i];
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (i = 0; i < NX; ++i) {
            double v = c->b[i];
            for (l = 0; l < NX; ++l) v += c->A[i + NX * l] * c->dx[l];
            for (a = 0; a < NU; ++a) v += c->B[i + NX * a] * c->du[a];
            st[k + 1].dx[i] = v;
        }
    }
}

static void project(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, a;
    for (k = 0; k < qp->N; ++k)
        for (a = 0; a < NU; ++a) st[k].du[a] = clampd(st[k].du[a], st[k].lb[a], st[k].ub[a]);
}

double tavn_qp_objective(const tavn_qp *qp, const tavn_qp_stage *st)
{
    int N = qp->N, i, l, k;
    double J = 0.0;
    for (k = 0; k <= N; ++k) {
        const tavn_qp_stage *c = &st[k];
        for (i = 0; i < NX; ++i) {
            double v = 0.0;
            for (l = 0; l < NX; ++l) v += c->Q[i + NX * l] * c->dx[l];
            J += c->dx[i] * (0.5 * v + c->q[i]);
        }
        if (k < N)
            for (i = 0; i < NU; ++i) {
                double v = 0.0;
                for (l = 0; l < NU; ++l) v += c->R[i + NU * l] * c->du[l];
                for (l = 0; l < NX; ++l) v += c->S[i + NU * l] * c->dx[l];
                J += c->du[i] * (0.5 * v + c->r[i]);
            }
    }
    return J;
}

/* Adjoint gradient g_k = dJ/du_k of the reduced (dx eliminated) problem, lam = costate. */
static void gradient(tavn_qp *qp, tavn_qp_stage *st)
{
    int N = qp->N, i, l, a, k;
    for (k = N; k >= 0; --k) {
        tavn_qp_stage *c = &st[k];
        for (i = 0; i < NX; ++i) {
            double v = c->q[i];
            for (l = 0; l < NX; ++l) v += c->Q[i + NX * l] * c->dx[l];
            if (k < N) {
                for (l = 0; l < NX; ++l) v += c->A[l + NX * i] * st[k + 1].lam[l];
                for (l = 0; l < NU; ++l) v += c->S[l + NU * i] * c->du[l];
            }
            c->lam[i] = v;
        }
        if (k < N)
            for (a = 0; a < NU; ++a) {
                double v = c->r[a];
                for (l = 0; l < NU; ++l) v += c->R[a + NU * l] * c->du[l];
                for (l = 0; l < NX; ++l) v += c->S[a + NU * l] * c->dx[l];
                for (l = 0; l < NX; ++l) v += c->B[l + NX * a] * st[k + 1].lam[l];
                c->g[a] = v;
            }
    }
}

/* Primal active set (no terminal constraint), the fallback when the primal-dual
 * iterations cycle: from the projection of the current iterate, with the working set W
 * = the components at a bound, each iteration solves the problem with W fixed (one
 * factorisation), then takes the projection of that solution onto the box when it
 * lowers the objective (the bounds it clamps join W), else moves towards the solution
 * up to the first bound that blocks (added to W), or, when none blocks, releases the components of W with wrong-signed
 * multipliers.  The objective decreases monotonically and a strictly convex problem
 * ends in finitely many steps, unlike primal-dual updates (which may cycle) or
 * projected Newton (which stalls when the Hessian is far from diagonal).  On the
 * iteration limit the feasible, re-simulated current iterate is returned. */
static int primal_active_set(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int N = qp->N, k, a, s, first = 1;
    project(qp, st);
    for (k = 0; k < N; ++k)
        for (a = 0; a < NU; ++a) {
            tavn_qp_stage *c = &st[k];
            c->act[a] = c->du[a] <= c->lb[a] ? -1 : (c->du[a] >= c->ub[a] ? 1 : 0);
        }
    while (1) {
        double alpha = 1.0, worst = 0.0, J0, J1;
        int kb = -1;
        if (qp->iter >= qp->max_iter) {
            simulate(qp, st, dx0);
            gradient(qp, st);
            return TAVN_QP_MAX_ITER;
        }
        ++qp->iter;
        for (k = 0; k < N; ++k)
            for (a = 0; a < NU; ++a) st[k].du_old[a] = st[k].du[a];
        simulate(qp, st, dx0);
        J0 = tavn_qp_objective(qp, st);
        /* the first factorisation is a full one (the data may be new), later ones redo
         * only the stages up to the last changed one */
        s = first ? factor(qp, st) : refactor(qp, st);
        first = 0;
        qp->factored = 0;
        if (s) return s;
        forward(qp, st, dx0, 0);
        /* ratio test on the free components: du_old + alpha (du - du_old) */
        for (k = 0; k < N; ++k)
            for (a = 0; a < NU; ++a) {
                tavn_qp_stage *c = &st[k];
                double p = c->du[a] - c->du_old[a], t;
                if (c->act[a]) continue;
                if (p < 0.0 && c->du[a] < c->lb[a]) {
                    t = (c->lb[a] - c->du_old[a]) / p;
                    if (t < alpha) { alpha = t; kb = k; }
                } else if (p > 0.0 && c->du[a] > c->ub[a]) {
                    t = (c->ub[a] - c->du_old[a]) / p;
                    if (t < alpha) { alpha = t; kb = k; }
                }
            }
        if (kb >= 0) {
            /* first the projection of the face's minimiser (it may add many bounds at
             * once); kept only when it lowers the objective */
            for (k = 0; k < N; ++k)
                for (a = 0; a < NU; ++a) {
                    tavn_qp_stage *c = &st[k];
                    c->d[a] = c->du[a];
                    c->du[a] = clampd(c->d[a], c->lb[a], c->ub[a]);
                }
            simulate(qp, st, dx0);
            J1 = tavn_qp_objective(qp, st);
            if (J1 < J0 - 1e-14 * (1.0 + fabs(J0))) {
                for (k = 0; k < N; ++k)
                    for (a = 0; a < NU; ++a) {
                        tavn_qp_stage *c = &st[k];
                        if (c->d[a] < c->lb[a]) c->act[a] = -1;
                        else if (c->d[a] > c->ub[a]) c->act[a] = 1;
                    }
                continue;
            }
            for (k = 0; k < N; ++k)
                for (a = 0; a < NU; ++a) st[k].du[a] = st[k].d[a];
            /* else move to the first blocking bound; every component blocking there (ties,
             * e.g. all released ones that leave their bound at once) joins W */
            double tie = alpha + 1e-12 * (1.0 + alpha);
            if (alpha < 0.0) alpha = 0.0;
            for (k = 0; k < N; ++k)
                for (a = 0; a < NU; ++a) {
                    tavn_qp_stage *c = &st[k];
                    double p = c->du[a] - c->du_old[a];
                    if (c->act[a]) continue;
                    if (p < 0.0 && c->du[a] < c->lb[a] && (c->lb[a] - c->du_old[a]) / p <= tie) {
                        c->act[a] = -1;
                        c->du[a] = c->lb[a];
                    } else if (p > 0.0 && c->du[a] > c->ub[a] && (c->ub[a] - c->du_old[a]) / p <= tie) {
                        c->act[a] = 1;
                        c->du[a] = c->ub[a];
                    } else {
                        c->du[a] = clampd(c->du_old[a] + alpha * p, c->lb[a], c->ub[a]);
                    }
                }
            continue;
        }
        /* the minimiser on W: release every wrong-signed multiplier (the step to the
         * minimiser of the larger face still descends, by convexity) */
        duals(qp, st);
        for (k = 0; k < N; ++k)
            for (a = 0; a < NU; ++a) {
                tavn_qp_stage *c = &st[k];
                double v = (double)c->act[a] * c->g[a] / sqrt(c->R[a + NU * a]);
                if (c->act[a] && v > worst) worst = v;
            }
        if (worst <= BOUND_TOL) {
            for (k = 0; k < N; ++k)
                for (a = 0; a < NU; ++a)
                    if (st[k].act[a]) st[k].du[a] = bound_of(&st[k], a);
            return TAVN_OK;
        }
        for (k = 0; k < N; ++k)
            for (a = 0; a < NU; ++a) {
                tavn_qp_stage *c = &st[k];
                if ((double)c->act[a] * c->g[a] / sqrt(c->R[a + NU * a]) > BOUND_TOL) c->act[a] = 0;
            }
    }
}

static int check_solution(const tavn_qp *qp, const tavn_qp_stage *st)
{
    int k;
    for (k = 0; k <= qp->N; ++k) {
        if (!finite_vec(st[k].dx, NX) || !finite_vec(st[k].lam, NX)) return TAVN_NONFINITE_RESULT;
        if (k < qp->N && (!finite_vec(st[k].du, NU) || !finite_vec(st[k].g, NU)))
            return TAVN_NONFINITE_RESULT;
    }
    return TAVN_OK;
}

#define CYCLE 100   /* internal: the active set repeated (terminal mode) */

/* Active-set iterations from the current factorisation. */
static int active_set(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int s, i, prev = qp->N * NU + 1, grow = 0;
    if (!qp->factored) {
        s = tavn_qp_factor(qp, st);
        if (s) return s;
    }
    qp->nhist = 0;
    qp->hist[qp->nhist++] = act_hash(qp, st);
    while (1) {
        unsigned long long h;
        int seen = 0, changes;
        solve_fixed(qp, st, dx0);
        if ((changes = update_active(qp, st)) == 0) break;
        qp->factored = 0;
        /* terminal mode: more changes twice in a row is the primal-dual update diverging
         * (the interior point takes over, see tavn_qp_solve_factored) */
        grow = changes > prev ? grow + 1 : 0;
        prev = changes;
        if (qp->terminal && grow >= 2) return CYCLE;
        if (qp->iter >= qp->max_iter) {
            project(qp, st);
            simulate(qp, st, dx0);
            gradient(qp, st);
            s = check_solution(qp, st);
            return s ? s : TAVN_QP_MAX_ITER;
        }
        ++qp->iter;
        h = act_hash(qp, st);
        for (i = 0; i < qp->nhist && i < TAVN_QP_HIST; ++i)
            if (qp->hist[i] == h) seen = 1;
        qp->hist[qp->nhist % TAVN_QP_HIST] = h;
        qp->nhist++;
        if (seen) {
            if (qp->terminal) return CYCLE;
            qp->fallback = 1;
            s = primal_active_set(qp, st, dx0);
            qp->factored = 0;
            if (s == TAVN_OK || s == TAVN_QP_MAX_ITER) {
                int c = check_solution(qp, st);
                if (c) return c;
            }
            return s;
        }
        s = refactor(qp, st);   /* same data, new active set */
        if (s) return s;
    }
    return check_solution(qp, st);
}

/* Terminal mode, robust path: the method of multipliers on dx_N = c.  Each inner
 * problem is the box QP without the equality, with the terminal cost
 * ½dx_NᵀQ_N dx_N + q_Nᵀdx_N + νᵀ(dx_N − c) + ½ρ|dx_N − c|², solved by the active-set
 * iterations (projected Newton on cycling) warm-started from the previous inner active
 * set; then ν += ρ(dx_N − c), and ρ grows tenfold whenever the residual did not fall by
 * a factor of 4.  Unlike Newton ascent on the dual of ν this needs no invertible
 * d dx_N/dν (many clamped inputs, strong cross terms).  Whenever the inner active set
 * repeats, the exact terminal-mode solve of that set is tried: it ends the loop when
 * its bounds and multipliers are consistent, so the result is exact, not a penalty
 * approximation.  An unreachable c shows as a residual that ρ at its cap cannot reduce. */
#define ALM_OUTER 60
#define ALM_RHO_MAX 1e12   /* times the initial ρ */

/* Inner problem: Q_N + ρI, q_N + ν − ρc.  The first one starts the primal-dual
 * iterations from the active set of st[]; later ones (a small change of ν, ρ) the primal
 * active set from the previous inner solution, which is feasible and nearly optimal. */
static int inner(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, const double *QN,
                 const double *qN, const double *nu, double rho, int first)
{
    int i, s;
    tavn_qp_stage *t = &st[qp->N];
    for (i = 0; i < NX * NX; ++i) t->Q[i] = QN[i];
    for (i = 0; i < NX; ++i) {
        t->Q[i + NX * i] += rho;
        t->q[i] = qN[i] + nu[i] - rho * qp->c[i];
    }
    qp->terminal = 0;
    qp->factored = 0;
    qp->iter = 0;
    s = first ? active_set(qp, st, dx0) : primal_active_set(qp, st, dx0);
    if (s == TAVN_OK || s == TAVN_QP_MAX_ITER) {
        int c = check_solution(qp, st);
        if (c) s = c;
    }
    qp->terminal = 1;
    return s;
}

/* Exact terminal-mode solve for the current active set; OK only when the set is optimal
 * (no bound violated, no wrong-signed multiplier).  Leaves act[] as the update proposes. */
static int exact_finish(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, const double *QN,
                        const double *qN)
{
    int i, s;
    tavn_qp_stage *t = &st[qp->N];
    for (i = 0; i < NX * NX; ++i) t->Q[i] = QN[i];
    for (i = 0; i < NX; ++i) t->q[i] = qN[i];
    s = factor(qp, st);
    qp->factored = 0;
    if (s) return s;
    solve_fixed(qp, st, dx0);
    if (update_active(qp, st) != 0) return CYCLE;
    return check_solution(qp, st);
}

static int dual_newton(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int N = qp->N, i, outer, s = TAVN_OK, total = 0;
    double QN[NX * NX], qN[NX], nu[NX], rho = 0.0, rho0, rn = 0.0, rn_prev = HUGE_VAL, scale = 1.0;
    unsigned long long h, h_prev = 0;
    for (i = 0; i < NX * NX; ++i) QN[i] = st[N].Q[i];
    for (i = 0; i < NX; ++i) {
        qN[i] = st[N].q[i];
        nu[i] = 0.0;
        if (fabs(qp->c[i]) > scale) scale = fabs(qp->c[i]);
    }
    /* ρ from the scale of d dx_N/dν = Y_N (last terminal factorisation): ρ|Y_N| ~ 1e3 */
    for (i = 0; i < NX; ++i) rho -= st[N].Y[i + NX * i];
    rho /= NX;
    rho = (rho > 0.0 && rho - rho == 0.0) ? 1e3 / rho : 1e3;
    rho0 = rho;
    for (outer = 0; outer < ALM_OUTER; ++outer) {
        s = inner(qp, st, dx0, QN, qN, nu, rho, outer == 0);
        total += qp->iter;
        if (s != TAVN_OK && s != TAVN_QP_MAX_ITER) break;
        rn = 0.0;
        for (i = 0; i < NX; ++i)
            if (fabs(st[N].dx[i] - qp->c[i]) > rn) rn = fabs(st[N].dx[i] - qp->c[i]);
        /* the inner λ_N = Q_N dx_N + q_N + ν + ρ(dx_N − c): the updated multiplier */
        for (i = 0; i < NX; ++i) nu[i] += rho * (st[N].dx[i] - qp->c[i]);
        if (s == TAVN_OK && rn <= 1e-11 * scale) break;
        h = act_hash(qp, st);
        if (s == TAVN_OK && outer > 0 && h == h_prev) {
            qp->terminal = 1;
            s = exact_finish(qp, st, dx0, QN, qN);
            if (s == TAVN_OK) {
                for (i = 0; i < NX; ++i) nu[i] = qp->nu[i];
                rn = 0.0;
                break;
            }
            if (s != CYCLE && s != TAVN_QP_TERMINAL_SINGULAR) break;
            s = TAVN_OK;
        }
        h_prev = h;
        if (rn > 0.25 * rn_prev && rn > 1e-11 * scale) {
            if (rho >= ALM_RHO_MAX * rho0) { s = TAVN_QP_TERMINAL_SINGULAR; break; }
            rho *= 10.0;
        }
        rn_prev = rn;
    }
    if (outer == ALM_OUTER) s = TAVN_QP_TERMINAL_SINGULAR;
    if (s == TAVN_OK && rn > 1e-11 * scale) s = TAVN_QP_TERMINAL_SINGULAR;
    for (i = 0; i < NX * NX; ++i) st[N].Q[i] = QN[i];
    for (i = 0; i < NX; ++i) {
        st[N].q[i] = qN[i];
        qp->nu[i] = nu[i];
    }
    qp->terminal = 1;
    qp->factored = 0;
    qp->fallback = 2;
    qp->iter = total;
    if (s == TAVN_QP_MAX_ITER) s = TAVN_QP_TERMINAL_SINGULAR;
    return s ? s : check_solution(qp, st);
}

/* Terminal mode, the first fallback when the primal-dual active set wanders, and the
 * solver of the soft state rows: a primal-dual interior point (Mehrotra predictor-
 * corrector) on the input bounds (slacks s, multipliers z) and on the rows' sides (see
 * below).  Each iteration factors one barrier-modified QP (R + diag(z_l/s_l + z_u/s_u),
 * Q + H CᵀC at the rows) by the Riccati recursion and solves it twice: the affine
 * (predictor) step with s z -> 0, then, through the same factorisation with a second
 * right-hand side (backward_vector: the vector part of the recursion alone, a fifth of
 * its cost), the combined step with the centring target σμ, σ = (μ_aff/μ)³, and the
 * affine second-order products subtracted.  The dynamics and dx_N = c hold at every
 * full step.  For the input-bound fallback its converged bound set then starts the exact
 * primal-dual active set, which finishes in one or two iterations.  The problem's R, r
 * (and Q, q) are restored on return. */
#define IPM_MAX_ITER 60
/* with the terminal constraint and no rows: 99 % of the solves that converge take <= 24
 * iterations (med 11; 2800 field QPs), the ones that end unreachable 17-51 (med 27).  One
 * that is still converging there (its last step >= IPM_EXTEND_ALPHA of the way) runs on to
 * IPM_MAX_ITER: where the image term's gradient is ~1e8 (a target far off the image at the
 * start) the bound multipliers start ~1e4x too small, the first ~25 steps are short
 * (alpha ~0.01) and the solve converges only after the cap; such QPs were reported
 * unreachable (field problems of seed 2: 9 more solved of 600) */
#define IPM_MAX_ITER_TERMINAL 30
#define IPM_EXTEND_ALPHA 0.5
#define IPM_TAU 0.995
/* In terminal mode (no rows) a bound multiplier starts at the larger of that and the
 * last interior point's (kept in the stage: the SQP's QPs share their multipliers' scale,
 * ~1e3-1e5 where the image term's gradient runs through the dynamics): field problems,
 * total time -4 / -9 / -5 % (light / quad / neo), p95 -8 to -17 %, same successes; seed 2
 * and 3 p95/p99 -10 to -25 % on quad; unless above IPM_Z_KEEP_MAX (a corrupted value). */
#define IPM_Z_KEEP_MAX 1e12
/* Start of the bound multipliers, times 1 + |r| (no state rows).  The multipliers of the
 * inputs at their bounds carry the image term's gradient through the dynamics, far above
 * |r|: a start 10x higher saves the first, short steps, and its barrier term keeps more of
 * the blended Newton QPs convex at the start (200 bench problems, quad: -26 % time on the
 * slowest 10 %, p95 12.4 -> 8.5 ms; field: -12/-8/-2 % total on neo/quad/light; 3-30
 * all did about as well) */
#define IPM_Z0 10.0
/* With state rows the interior point stops at IPM_FINISH (relative μ, residuals) for
 * the exact finish (exact_rows); when that fails it resumes to IPM_SC_MU, IPM_SC_RES and
 * its solution is the answer (a weakly active row, multiplier 1e-3, within ~1e-8) */
#define IPM_FINISH 1e-10
#define IPM_SIGMA_MIN 0.1
#define IPM_SC_MU 1e-11
#define IPM_SC_RES 1e-9

/* The slack and multiplier steps of input a of stage c for the step dd of du from the
 * iterate du = c->d[a]: the linearised bound residuals and s z, with the right-hand
 * sides cl = target - s_l z_l (- corrector), ch likewise. */
static void ipm_direction(const tavn_qp_stage *c, int a, double dd, double cl, double ch,
                          double *dsl, double *dsu, double *dzl, double *dzu)
{
    double pl = c->d[a] - c->lb[a] - c->sl[a], ph = c->ub[a] - c->d[a] - c->su[a];
    *dsl = dd + pl;
    *dsu = ph - dd;
    *dzl = (cl - c->zl[a] * *dsl) / c->sl[a];
    *dzu = (ch - c->zu[a] * *dsu) / c->su[a];
}

/* Complementarity right-hand sides of input a: target - s z, and with corr the affine
 * step's products Δs Δz (its Δdu kept in du_old) subtracted (Mehrotra's corrector). */
static void ipm_targets(const tavn_qp_stage *c, int a, double target, int corr,
                        double *cl, double *ch)
{
    *cl = target - c->sl[a] * c->zl[a];
    *ch = target - c->su[a] * c->zu[a];
    if (corr) {
        double dsl, dsu, dzl, dzu;
        ipm_direction(c, a, c->du_old[a], -c->sl[a] * c->zl[a], -c->su[a] * c->zu[a],
                      &dsl, &dsu, &dzl, &dzu);
        *cl -= dsl * dzl;
        *ch -= dsu * dzu;
    }
}

static void ipm_restore(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, i;
    for (k = 0; k < qp->N; ++k) {
        for (i = 0; i < NU * NU; ++i) st[k].R[i] = st[k].Rs[i];
        for (i = 0; i < NU; ++i) st[k].r[i] = st[k].rs[i];
    }
}

/* Soft state rows in the interior point.  Side e of row j at stage k (e = +1: upper,
 * y = C_j dx <= hi + s; e = -1: lower, y = -C_j dx <= -lo + s) has the soft slack s >= 0
 * (multiplier w), the constraint slack t = h + s - y >= 0 (multiplier z) and
 * rho - z - w = 0.  Eliminating Δs, Δt, Δz, Δw from the linearised system leaves, for
 * y, the convex term ½H y² + (g0 - H y_cur) y with H = D_t D_s / (D_t + D_s),
 * D_t = z/t, D_s = w/s: Q += H CᵀC, q += e (g0 - H y_cur) Cᵀ (the README derives it). */
typedef struct sc_pair {
    double *s, *t, *z, *w;   /* the side's soft slack, constraint slack, multipliers */
    double h, rho;           /* its bound (e > 0: hi, else -lo) and weight */
    double y, dya;           /* e C_j dx at the iterate, e times the affine step of C_j dx */
} sc_pair;

static double sc_row(const tavn_qp_sc *c, int j, const double *dx)
{
    int i;
    double v = 0.0;
    for (i = 0; i < NX; ++i) v += c->C[NX * j + i] * dx[i];
    return v;
}

/* One side of row j (e = ±1) of the stage's rows at the iterate c->x: 0 when absent. */
static int sc_load(tavn_qp_sc *c, int j, int e, sc_pair *v)
{
    double b = e > 0 ? c->hi[j] : -c->lo[j];
    if (!(b < TAVN_QP_INF)) return 0;
    v->h = b;
    v->rho = c->rho[j];
    v->s = e > 0 ? &c->su[j] : &c->sl[j];
    v->t = e > 0 ? &c->tu[j] : &c->tl[j];
    v->z = e > 0 ? &c->yu[j] : &c->yl[j];
    v->w = e > 0 ? &c->wu[j] : &c->wl[j];
    v->y = e * sc_row(c, j, c->x);
    v->dya = e * c->dya[j];
    return 1;
}

/* The Newton steps (Δs, Δt, Δz, Δw) of a side for the step dy of its y, with the
 * complementarity right-hand sides ct (for t z), cs (for s w). */
static void sc_direction(const sc_pair *v, double dy, double ct, double cs,
                         double *ds, double *dt, double *dz, double *dw)
{
    double s = *v->s, t = *v->t, z = *v->z, w = *v->w;
    double rp = v->y - s + t - v->h, rs = v->rho - z - w;
    double Dt = z / t, Ds = w / s, E = ct / t + cs / s - rs;
    *ds = (Dt * (rp + dy) + E) / (Dt + Ds);
    *dt = -rp - dy + *ds;
    *dz = (ct - z * *dt) / t;
    *dw = (cs - w * *ds) / s;
}

/* The side's complementarity right-hand sides (as ipm_targets). */
static void sc_targets(const sc_pair *v, double target, int corr, double *ct, double *cs)
{
    *ct = target - *v->t * *v->z;
    *cs = target - *v->s * *v->w;
    if (corr) {
        double ds, dt, dz, dw;
        sc_direction(v, v->dya, -*v->t * *v->z, -*v->s * *v->w, &ds, &dt, &dz, &dw);
        *ct -= dt * dz;
        *cs -= ds * dw;
    }
}

static void sc_ratio(double v, double dv, double tau, double *alpha)
{
    if (dv < 0.0 && -tau * v / dv < *alpha) *alpha = -tau * v / dv;
}

/* The barrier-modified QP of the iterate (du in d, dx in the rows' x): r~ at the inputs
 * and q~ at the rows for the complementarity target (corr: the corrector's), and with
 * mat also R + D and Q + H CᵀC. */
static void ipm_condense(tavn_qp *qp, tavn_qp_stage *st, double target, int corr, int mat)
{
    int N = qp->N, k, a, j, e, i, l;
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        if (mat)
            for (a = 0; a < NU * NU; ++a) c->R[a] = c->Rs[a];
        for (a = 0; a < NU; ++a) {
            double dl = c->zl[a] / c->sl[a], dh = c->zu[a] / c->su[a], cl, ch;
            double pl = c->d[a] - c->lb[a] - c->sl[a], ph = c->ub[a] - c->d[a] - c->su[a];
            ipm_targets(c, a, target, corr, &cl, &ch);
            if (mat) c->R[a + NU * a] += dl + dh;
            c->r[a] = c->rs[a] - c->zl[a] + c->zu[a] - (cl - c->zl[a] * pl) / c->sl[a]
                      + (ch - c->zu[a] * ph) / c->su[a] - (dl + dh) * c->d[a];
        }
    }
    for (k = 1; k <= N && qp->nsc > 0; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        double *Q = st[k].Q, *q = st[k].q;
        if (mat)
            for (a = 0; a < NX * NX; ++a) Q[a] = c->Qs[a];
        for (a = 0; a < NX; ++a) q[a] = c->qs[a];
        for (j = 0; j < qp->nsc; ++j)
            for (e = -1; e <= 1; e += 2) {
                sc_pair v;
                double ct, cs, Dt, Ds, H, g0, rp, rs, *row = &c->C[NX * j];
                if (!sc_load(c, j, e, &v)) continue;
                sc_targets(&v, target, corr, &ct, &cs);
                rp = v.y - *v.s + *v.t - v.h;
                rs = v.rho - *v.z - *v.w;
                Dt = *v.z / *v.t;
                Ds = *v.w / *v.s;
                H = Dt * Ds / (Dt + Ds);
                g0 = *v.z + ct / *v.t + H * rp - Dt * (ct / *v.t + cs / *v.s - rs) / (Dt + Ds);
                for (l = 0; l < NX; ++l) {
                    if (row[l] == 0.0) continue;
                    q[l] += e * (g0 - H * v.y) * row[l];
                    if (mat)
                        for (i = 0; i < NX; ++i) Q[i + NX * l] += H * row[i] * row[l];
                }
            }
    }
}

/* After the affine solve: its Δdu (du_old) and its steps of the rows (dya). */
static void ipm_keep_affine(tavn_qp *qp, tavn_qp_stage *st)
{
    int k, a, j;
    for (k = 0; k < qp->N; ++k)
        for (a = 0; a < NU; ++a) st[k].du_old[a] = st[k].du[a] - st[k].d[a];
    for (k = 1; k <= qp->N && qp->nsc > 0; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        for (j = 0; j < qp->nsc; ++j) c->dya[j] = sc_row(c, j, st[k].dx) - sc_row(c, j, c->x);
    }
}

#define IPM_RATIO 0   /* the largest step to the boundary (fraction tau) */
#define IPM_GAP 1     /* the complementarity sum after the step alpha */
#define IPM_TAKE 2    /* take the step alpha; the largest primal residual after it */

/* One pass over every slack/multiplier pair with the step of the last solve (affine:
 * du_old, dya; else du - d and dx against x, for the target and corrector). */
static double ipm_sweep(tavn_qp *qp, tavn_qp_stage *st, int what, int affine, double target,
                        double tau, double alpha)
{
    int N = qp->N, k, a, j, e;
    double out = what == IPM_RATIO ? 1.0 : 0.0;
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (a = 0; a < NU; ++a) {
            double dd = affine ? c->du_old[a] : c->du[a] - c->d[a], cl, ch, dsl, dsu, dzl, dzu;
            ipm_targets(c, a, affine ? 0.0 : target, !affine, &cl, &ch);
            ipm_direction(c, a, dd, cl, ch, &dsl, &dsu, &dzl, &dzu);
            if (what == IPM_RATIO) {
                sc_ratio(c->sl[a], dsl, tau, &out);
                sc_ratio(c->su[a], dsu, tau, &out);
                sc_ratio(c->zl[a], dzl, tau, &out);
                sc_ratio(c->zu[a], dzu, tau, &out);
            } else if (what == IPM_GAP) {
                out += (c->sl[a] + alpha * dsl) * (c->zl[a] + alpha * dzl)
                       + (c->su[a] + alpha * dsu) * (c->zu[a] + alpha * dzu);
            } else {
                double pl, ph;
                c->du[a] = c->d[a] + alpha * dd;
                c->sl[a] += alpha * dsl;
                c->su[a] += alpha * dsu;
                c->zl[a] += alpha * dzl;
                c->zu[a] += alpha * dzu;
                pl = c->du[a] - c->lb[a] - c->sl[a];
                ph = c->ub[a] - c->du[a] - c->su[a];
                if (fabs(pl) > out) out = fabs(pl);
                if (fabs(ph) > out) out = fabs(ph);
            }
        }
    }
    for (k = 1; k <= N && qp->nsc > 0; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        for (j = 0; j < qp->nsc; ++j)
            for (e = -1; e <= 1; e += 2) {
                sc_pair v;
                double dy, ds, dt, dz, dw, ct, cs;
                if (!sc_load(c, j, e, &v)) continue;
                dy = affine ? v.dya : e * sc_row(c, j, st[k].dx) - v.y;
                sc_targets(&v, affine ? 0.0 : target, !affine, &ct, &cs);
                sc_direction(&v, dy, ct, cs, &ds, &dt, &dz, &dw);
                if (what == IPM_RATIO) {
                    sc_ratio(*v.s, ds, tau, &out);
                    sc_ratio(*v.t, dt, tau, &out);
                    sc_ratio(*v.z, dz, tau, &out);
                    sc_ratio(*v.w, dw, tau, &out);
                } else if (what == IPM_GAP) {
                    out += (*v.s + alpha * ds) * (*v.w + alpha * dw)
                           + (*v.t + alpha * dt) * (*v.z + alpha * dz);
                } else {
                    double y = v.y + alpha * dy, r;
                    *v.s += alpha * ds;
                    *v.t += alpha * dt;
                    *v.z += alpha * dz;
                    *v.w += alpha * dw;
                    r = fabs(y - *v.s + *v.t - v.h);
                    if (r > out) out = r;
                    r = fabs(v.rho - *v.z - *v.w);
                    if (r > out) out = r;
                }
            }
    }
    return out;
}

/* The iterate's complementarity sum. */
static double ipm_gap(const tavn_qp *qp, const tavn_qp_stage *st)
{
    int k, a, j;
    double gap = 0.0;
    for (k = 0; k < qp->N; ++k)
        for (a = 0; a < NU; ++a) gap += st[k].sl[a] * st[k].zl[a] + st[k].su[a] * st[k].zu[a];
    for (k = 1; k <= qp->N && qp->nsc > 0; ++k)
        for (j = 0; j < qp->nsc; ++j) {
            const tavn_qp_sc *c = &qp->sc[k];
            if (c->hi[j] < TAVN_QP_INF) gap += c->su[j] * c->wu[j] + c->tu[j] * c->yu[j];
            if (c->lo[j] > -TAVN_QP_INF) gap += c->sl[j] * c->wl[j] + c->tl[j] * c->yl[j];
        }
    return gap;
}

/* resume: continue from the iterate of an earlier call (its du kept in d) to the
 * tight tolerance; else from the start below, with state rows only to IPM_FINISH. */
static int interior_point(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, int resume)
{
    int N = qp->N, k, a, it, s = TAVN_OK, j, m = 2 * N * NU, keep, converged = 0;
    int max_iter = qp->terminal && qp->nsc == 0 ? IPM_MAX_ITER_TERMINAL : IPM_MAX_ITER;
    double mu = 0.0, scale = 1.0, res = HUGE_VAL, dres = 1.0, last_alpha = 0.0, z0;
    double mu_tol = qp->nsc == 0 ? 1e-9 : (resume ? IPM_SC_MU : IPM_FINISH);
    double res_tol = qp->nsc == 0 ? 1e-9 : (resume ? IPM_SC_RES : IPM_FINISH);
    double dres_tol = qp->nsc == 0 ? 1e-9 : (resume ? 1e-10 : IPM_FINISH);
    for (k = 0; k < N; ++k) {
        tavn_qp_stage *c = &st[k];
        for (a = 0; a < NU * NU; ++a) c->Rs[a] = c->R[a];
        for (a = 0; a < NU; ++a) {
            double w = c->ub[a] - c->lb[a];
            c->rs[a] = c->r[a];
            c->act[a] = 0;
            if (fabs(c->Rs[a + NU * a]) > scale) scale = fabs(c->Rs[a + NU * a]);
            if (resume) { c->du[a] = c->d[a]; continue; }
            c->du[a] = 0.5 * (c->lb[a] + c->ub[a]);
            c->sl[a] = c->su[a] = w > 2e-2 ? 0.5 * w : 1e-2;
            z0 = (1.0 + fabs(c->r[a])) * (qp->nsc == 0 ? IPM_Z0 : 1.0);
            /* terminal mode: the last interior point's multiplier where it is larger */
            keep = qp->nsc == 0 && qp->terminal && c->zl[a] < IPM_Z_KEEP_MAX
                   && c->zu[a] < IPM_Z_KEEP_MAX;   /* (false for NaN) */
            c->zl[a] = keep && c->zl[a] > z0 ? c->zl[a] : z0;
            c->zu[a] = keep && c->zu[a] > z0 ? c->zu[a] : z0;
        }
    }
    if (qp->nsc > 0) {
        simulate(qp, st, dx0);
        for (k = 1; k <= N; ++k) {
            tavn_qp_sc *c = &qp->sc[k];
            for (a = 0; a < NX * NX; ++a) c->Qs[a] = st[k].Q[a];
            for (a = 0; a < NX; ++a) c->qs[a] = st[k].q[a];
            for (j = 0; j < qp->nsc; ++j) {
                double y, gu, gl;
                if (c->rho[j] > scale) scale = c->rho[j];
                m += 2 * ((c->hi[j] < TAVN_QP_INF) + (c->lo[j] > -TAVN_QP_INF));
                if (resume) continue;
                /* a start on y - s + t = h (the rows' primal residual stays 0) */
                y = sc_row(c, j, st[k].dx);
                gu = c->hi[j] - y;
                gl = y - c->lo[j];
                c->su[j] = 1.0 + (gu < 0.0 ? -gu : 0.0);
                c->tu[j] = 1.0 + (gu > 0.0 ? gu : 0.0);
                c->sl[j] = 1.0 + (gl < 0.0 ? -gl : 0.0);
                c->tl[j] = 1.0 + (gl > 0.0 ? gl : 0.0);
                c->yl[j] = c->yu[j] = c->wl[j] = c->wu[j] = 0.5 * c->rho[j];
            }
        }
    }
    mu = ipm_gap(qp, st) / (double)m;
    for (it = 0; it < max_iter || (it < IPM_MAX_ITER && last_alpha >= IPM_EXTEND_ALPHA); ++it) {
        double alpha, mu_aff, sigma;
        /* the iterate: du in d, dx in the rows' x */
        for (k = 0; k < N; ++k)
            for (a = 0; a < NU; ++a) st[k].d[a] = st[k].du[a];
        for (k = 1; k <= N && qp->nsc > 0; ++k)
            for (a = 0; a < NX; ++a) qp->sc[k].x[a] = st[k].dx[a];
        /* predictor: the affine step (s z -> 0) */
        ipm_condense(qp, st, 0.0, 0, 1);
        if ((s = factor(qp, st)) != 0) break;
        solve_primal(qp, st, dx0, 0);
        ipm_keep_affine(qp, st);
        alpha = ipm_sweep(qp, st, IPM_RATIO, 1, 0.0, 1.0, 0.0);
        mu_aff = ipm_sweep(qp, st, IPM_GAP, 1, 0.0, 0.0, alpha) / (double)m;
        sigma = mu_aff / mu;
        sigma = sigma > 1.0 ? 1.0 : sigma * sigma * sigma;
        /* resumed (the answer is the iterate itself): kept centred, as accuracy near the
         * end needs balanced products more than the fewest iterations */
        if (resume && sigma < IPM_SIGMA_MIN) sigma = IPM_SIGMA_MIN;
        /* corrector: target σμ less the affine products, same factorisation */
        ipm_condense(qp, st, sigma * mu, 1, 0);
        factor_vector(qp, st);
        solve_primal(qp, st, dx0, 0);
        alpha = ipm_sweep(qp, st, IPM_RATIO, 0, sigma * mu, IPM_TAU, 0.0);
        res = ipm_sweep(qp, st, IPM_TAKE, 0, sigma * mu, 0.0, alpha);
        last_alpha = alpha;
        dres *= 1.0 - alpha;
        if (qp->nsc > 0) simulate(qp, st, dx0);   /* dx of the damped du */
        qp->iter++;
        mu = ipm_gap(qp, st) / (double)m;
        if (!(mu - mu == 0.0)) { s = TAVN_NONFINITE_RESULT; break; }
        if (mu <= mu_tol * scale && res <= res_tol && dres <= dres_tol) {
            converged = 1;
            break;
        }
    }
    ipm_restore(qp, st);
    for (k = 1; k <= N && qp->nsc > 0; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        for (a = 0; a < NX * NX; ++a) st[k].Q[a] = c->Qs[a];
        for (a = 0; a < NX; ++a) st[k].q[a] = c->qs[a];
    }
    qp->factored = 0;
    if (s) return s;
    if (!converged) return TAVN_QP_MAX_ITER;
    /* the bound set of the interior solution: a bound is active where its slack is
     * smaller than its multiplier */
    for (k = 0; k < N; ++k)
        for (a = 0; a < NU; ++a) {
            tavn_qp_stage *c = &st[k];
            c->act[a] = c->sl[a] < c->zl[a] ? -1 : (c->su[a] < c->zu[a] ? 1 : 0);
        }
    return TAVN_OK;
}

/* The exact finish of the rows.  For a classification of every side (violated: the
 * linear term e rho C_j in q; at the bound: e C_j dx_k = h, multiplier eta; inactive)
 * and the input bound set act[], the solution is affine in the multipliers eta of the m
 * sides at their bound: one factorisation, the solution without them and m homogeneous
 * sensitivities (vector passes through the same factorisation, factor_sensitivity)
 * give the m x m system S eta = -y0, then the exact solution.  It is the answer when
 * consistent (0 <= eta <= rho, violated sides beyond, inactive within their bound, the
 * input bounds optimal); else the classification is updated as a primal-dual active
 * set and the solve repeated (at most SC_TRIES_WARM / _IPM times). */
#define SC_INACTIVE 0
#define SC_BOUND 1
#define SC_VIOL 2
#define SC_TRIES_WARM 12  /* from the last classification */
#define SC_TRIES_IPM 8    /* from the interior point's */

/* The classification of the sides from the interior point's iterate: violated where
 * the soft slack exceeds its multiplier, inactive where the constraint slack does. */
static void sc_classify(tavn_qp *qp)
{
    int k, j, e;
    for (k = 1; k <= qp->N; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        for (j = 0; j < qp->nsc; ++j)
            for (e = -1; e <= 1; e += 2) {
                double sv = e > 0 ? c->su[j] : c->sl[j], zv = e > 0 ? c->yu[j] : c->yl[j];
                double tv = e > 0 ? c->tu[j] : c->tl[j], wv = e > 0 ? c->wu[j] : c->wl[j];
                c->cls[2 * j + (e > 0)] = sv > wv ? SC_VIOL : (tv > zv ? SC_INACTIVE : SC_BOUND);
            }
    }
}

static int exact_rows(tavn_qp *qp, tavn_qp_stage *st, const double *dx0, int max_tries)
{
    static const double zero[NX] = {0};
    int N = qp->N, k, j, e, i, l, m, s = TAVN_OK, tries;
    for (tries = 0; tries < max_tries; ++tries) {
        int changes;
        sc_pair v;
        qp->iter++;
        /* q with the violated sides' terms; the list of the sides at their bound */
        m = 0;
        for (k = 1; k <= N; ++k) {
            tavn_qp_sc *c = &qp->sc[k];
            for (i = 0; i < NX; ++i) st[k].q[i] = c->qs[i];
            for (j = 0; j < qp->nsc; ++j)
                for (e = -1; e <= 1; e += 2) {
                    int cl;
                    if (!sc_load(c, j, e, &v)) continue;
                    /* with dx_N = c the rows at N are known: violated or not, never a
                     * multiplier of their own (it would duplicate the terminal one) */
                    if (k == N && qp->terminal)
                        c->cls[2 * j + (e > 0)] = e * sc_row(c, j, qp->c) - v.h > 0.0 ? SC_VIOL
                                                                                  : SC_INACTIVE;
                    cl = c->cls[2 * j + (e > 0)];
                    if (cl == SC_VIOL) {
                        for (i = 0; i < NX; ++i) st[k].q[i] += e * v.rho * c->C[NX * j + i];
                    } else if (cl == SC_BOUND) {
                        if (m == TAVN_QP_EQ_MAX) { s = TAVN_QP_MAX_ITER; goto out; }
                        qp->eqk[m] = k;
                        qp->eqj[m++] = 2 * j + (e > 0);
                    }
                }
        }
        qp->neq = m;
        /* the rows enter q alone: after the first try only the stages whose input bound
         * set changed are refactored (the sensitivities overwrote p, k: recomputed) */
        if ((s = tries == 0 ? factor(qp, st) : refactor(qp, st)) != 0) goto out;
        if (tries > 0) factor_vector(qp, st);
        solve_primal(qp, st, dx0, 0);
        for (i = 0; i < m; ++i) {
            tavn_qp_sc *c = &qp->sc[qp->eqk[i]];
            int jj = qp->eqj[i] / 2, ee = qp->eqj[i] % 2 ? 1 : -1;
            double h = ee > 0 ? c->hi[jj] : -c->lo[jj];
            qp->eqv[i] = h - ee * sc_row(c, jj, st[qp->eqk[i]].dx);
        }
        for (l = 0; l < m; ++l) {
            double qx[NX];
            int jl = qp->eqj[l] / 2, el = qp->eqj[l] % 2 ? 1 : -1;
            for (i = 0; i < NX; ++i) qx[i] = el * qp->sc[qp->eqk[l]].C[NX * jl + i];
            factor_sensitivity(qp, st, qp->eqk[l], qx);
            solve_primal(qp, st, zero, 1);
            for (i = 0; i < m; ++i) {
                int ji = qp->eqj[i] / 2, ei = qp->eqj[i] % 2 ? 1 : -1;
                qp->eqS[i + m * l] = ei * sc_row(&qp->sc[qp->eqk[i]], ji, st[qp->eqk[i]].dx);
            }
        }
        if (m > 0) {
            if (lu_factor_n(qp->eqS, qp->eqp, m) != TAVN_OK) { s = TAVN_QP_SINGULAR; goto out; }
            lu_solve_n(qp->eqS, qp->eqp, m, qp->eqv);
        }
        /* the solution with the multipliers eta */
        for (i = 0; i < m; ++i) {
            int ji = qp->eqj[i] / 2, ei = qp->eqj[i] % 2 ? 1 : -1;
            const double *row = &qp->sc[qp->eqk[i]].C[NX * ji];
            for (l = 0; l < NX; ++l) st[qp->eqk[i]].q[l] += ei * qp->eqv[i] * row[l];
        }
        factor_vector(qp, st);
        solve_fixed(qp, st, dx0);
        if (!finite_vec(qp->eqv, m)) { s = TAVN_NONFINITE_RESULT; goto out; }
        /* consistency, or the primal-dual active-set update of the classification */
        changes = update_active(qp, st);
        i = 0;
        for (k = 1; k <= N; ++k) {
            tavn_qp_sc *c = &qp->sc[k];
            for (j = 0; j < qp->nsc; ++j)
                for (e = -1; e <= 1; e += 2) {
                    int *cl = &c->cls[2 * j + (e > 0)];
                    double d, tol;
                    if (!sc_load(c, j, e, &v)) continue;
                    d = e * sc_row(c, j, st[k].dx) - v.h;
                    tol = 1e-9 * (1.0 + fabs(v.h));
                    if (*cl == SC_BOUND) {
                        double eta = qp->eqv[i++];
                        if (eta < -1e-9 * (1.0 + v.rho)) { *cl = SC_INACTIVE; ++changes; }
                        else if (eta > v.rho * (1.0 + 1e-9) + 1e-9) { *cl = SC_VIOL; ++changes; }
                    } else if (!(k == N && qp->terminal) && (*cl == SC_VIOL ? d < -tol : d > tol)) {
                        *cl = SC_BOUND;
                        ++changes;
                    }
                }
        }
        if (changes == 0) {
            /* the multipliers of the sides (the violations follow in state_constrained) */
            i = 0;
            for (k = 1; k <= N; ++k) {
                tavn_qp_sc *c = &qp->sc[k];
                for (j = 0; j < qp->nsc; ++j)
                    for (e = -1; e <= 1; e += 2) {
                        int cl = c->cls[2 * j + (e > 0)];
                        double z = 0.0;
                        if (sc_load(c, j, e, &v)) {
                            if (cl == SC_VIOL) z = v.rho;
                            else if (cl == SC_BOUND) z = clampd(qp->eqv[i++], 0.0, v.rho);
                        }
                        if (e > 0) c->yu[j] = z; else c->yl[j] = z;
                    }
            }
            s = check_solution(qp, st);
            goto out;
        }
    }
    s = TAVN_QP_MAX_ITER;
out:
    for (k = 1; k <= N; ++k)
        for (i = 0; i < NX; ++i) st[k].q[i] = qp->sc[k].qs[i];
    qp->factored = 0;
    return s;
}

/* With soft state rows: first the exact finish from the classification the last solve
 * left in cls[] (warm: a QP whose bound set barely changed, e.g. the next SQP iteration,
 * needs no interior point), else the interior point to IPM_FINISH and the exact finish
 * from its classification (fallback 5), else the interior point to the tight
 * tolerance, whose solution is the answer (fallback 4); then the exact violations. */
static int state_constrained(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int k, j, s, a;
    qp->fallback = 6;
    for (k = 1; k <= qp->N; ++k)
        for (a = 0; a < NX; ++a) qp->sc[k].qs[a] = st[k].q[a];
    s = exact_rows(qp, st, dx0, SC_TRIES_WARM);   /* cls[] as the last solve left it (0: inactive) */
    if (s != TAVN_OK) {
        qp->fallback = 5;
        s = interior_point(qp, st, dx0, 0);
        /* a barrier factorisation that failed or the iteration limit still leave an
         * interior iterate whose classification may be the right one */
        if (s != TAVN_OK && s != TAVN_QP_SINGULAR && s != TAVN_QP_MAX_ITER) return s;
        for (k = 0; k < qp->N; ++k)
            for (a = 0; a < NU; ++a) st[k].d[a] = st[k].du[a];   /* the iterate, to resume */
        sc_classify(qp);
        s = exact_rows(qp, st, dx0, SC_TRIES_IPM);
        if (s != TAVN_OK) {
            qp->fallback = 4;
            s = interior_point(qp, st, dx0, 1);
            if (s) return s;
            simulate(qp, st, dx0);
            duals(qp, st);   /* costates of the converged barrier problem, g with the true R, r */
        }
    }
    for (k = 1; k <= qp->N; ++k) {
        tavn_qp_sc *c = &qp->sc[k];
        for (j = 0; j < qp->nsc; ++j) {
            double y = sc_row(c, j, st[k].dx);
            c->su[j] = c->hi[j] < TAVN_QP_INF && y > c->hi[j] ? y - c->hi[j] : 0.0;
            c->sl[j] = c->lo[j] > -TAVN_QP_INF && y < c->lo[j] ? c->lo[j] - y : 0.0;
        }
    }
    return TAVN_OK;
}

int tavn_qp_solve_factored(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int s;
    if (!qp || !st || !dx0) return TAVN_ERR_NULL;
    if (!finite_vec(dx0, NX)) return TAVN_ERR_NONFINITE_INPUT;
    qp->iter = 0;
    qp->fallback = 0;
    if (qp->nsc > 0) return state_constrained(qp, st, dx0);
    s = active_set(qp, st, dx0);
    if (qp->terminal && (s == CYCLE || s == TAVN_QP_TERMINAL_SINGULAR || s == TAVN_QP_MAX_ITER)) {
        int iter = qp->iter, si;
        qp->iter = 0;
        si = interior_point(qp, st, dx0, 0);
        iter += qp->iter;
        qp->iter = iter;
        if (si != TAVN_OK) {
            /* the barrier iterates lost the terminal constraint (or it got no closer
             * within IPM_MAX_ITER_TERMINAL): unreachable with the inputs inside their
             * bounds, which the multiplier method then never solved either (0 of 800
             * such field QPs, at ~150-600 iterations each) */
            qp->fallback = 3;
            return si == TAVN_QP_MAX_ITER ? TAVN_QP_TERMINAL_SINGULAR : si;
        }
        qp->iter = 0;
        s = active_set(qp, st, dx0);
        qp->iter += iter;
        if (s == TAVN_OK) {
            qp->fallback = 3;
            return s;
        }
    }
    if (qp->terminal && (s == CYCLE || s == TAVN_QP_TERMINAL_SINGULAR || s == TAVN_QP_MAX_ITER)) {
        /* the primal-dual sets wandered (often to nearly every bound, where dx_N/dnu is
         * singular): the next solve, or the multiplier method, starts from the free set */
        int k, a;
        for (k = 0; k < qp->N; ++k)
            for (a = 0; a < NU; ++a) st[k].act[a] = 0;
        qp->factored = 0;
        if (qp->nonconvex) {
            /* the interior point converged (the barrier kept its reduced Hessians convex)
             * to a bound set whose exact solve is not its solution: the Hessian is not
             * convex on that face (see tavn_qp.nonconvex) */
            qp->fallback = 7;
            return TAVN_QP_SINGULAR;
        }
        s = dual_newton(qp, st, dx0);
    }
    return s;
}

/* The stages' act[] is the QP's active set at the current solution: every free input
 * inside its box and every clamped one's multiplier of the right sign (to BOUND_TOL).
 * The test needs no diagonal of R (update_active's does), so it holds for a Hessian
 * that is indefinite off the free inputs. */
static int active_set_optimal(const tavn_qp *qp, const tavn_qp_stage *st)
{
    int k, a;
    for (k = 0; k < qp->N; ++k)
        for (a = 0; a < NU; ++a) {
            const tavn_qp_stage *c = &st[k];
            if (c->act[a] == 0 ? c->du[a] < c->lb[a] - BOUND_TOL || c->du[a] > c->ub[a] + BOUND_TOL
                               : c->act[a] * c->g[a] > BOUND_TOL)
                return 0;
        }
    return 1;
}

int tavn_qp_solve_active(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int s;
    if (!qp || !st || !dx0) return TAVN_ERR_NULL;
    if (!finite_vec(dx0, NX)) return TAVN_ERR_NONFINITE_INPUT;
    if (qp->nsc > 0) return TAVN_ERR_ARGUMENT;
    qp->iter = 0;
    qp->fallback = 0;
    if ((s = factor(qp, st)) != 0) return s;
    solve_fixed(qp, st, dx0);
    if ((s = check_solution(qp, st)) != 0) return s;
    return active_set_optimal(qp, st) ? TAVN_OK : TAVN_QP_MAX_ITER;
}

int tavn_qp_solve(tavn_qp *qp, tavn_qp_stage *st, const double *dx0)
{
    int s;
    if (!qp || !st) return TAVN_ERR_NULL;
    if (qp->nsc > 0) return tavn_qp_solve_factored(qp, st, dx0);
    s = tavn_qp_factor(qp, st);
    if (s) return s;
    return tavn_qp_solve_factored(qp, st, dx0);
}

int tavn_qp_check_state(const tavn_qp *qp, const tavn_qp_stage *st, int N, int max_iter)
{
    int i, j, k;
    if (!qp || !st) return TAVN_ERR_NULL;
    if (qp->N != N || qp->max_iter != max_iter || (qp->terminal & ~1) || (qp->nonconvex & ~1)
        || (qp->factored & ~1)
        || qp->nhist < 0 || qp->nhist > TAVN_QP_HIST * (max_iter + 2)
        || qp->nsc < 0 || qp->nsc > TAVN_QP_NSC_MAX || (qp->nsc > 0 && !qp->sc))
        return TAVN_ERR_CORRUPT;
    for (i = 0; i < NX; ++i)
        if (qp->piv[i] < 0 || qp->piv[i] >= NX) return TAVN_ERR_CORRUPT;
    for (j = 0; j < NX; ++j) {
        if (qp->a_nz[j] > NX) return TAVN_ERR_CORRUPT;
        for (i = 0; i < qp->a_nz[j]; ++i)
            if (qp->a_row[NX * j + i] >= NX) return TAVN_ERR_CORRUPT;
    }
    for (j = 0; j < NU; ++j) {
        if (qp->b_nz[j] > NX) return TAVN_ERR_CORRUPT;
        for (i = 0; i < qp->b_nz[j]; ++i)
            if (qp->b_row[NX * j + i] >= NX) return TAVN_ERR_CORRUPT;
    }
    for (k = 0; k <= N; ++k)
        for (i = 0; i < NU; ++i)
            if (st[k].act[i] < -1 || st[k].act[i] > 1) return TAVN_ERR_CORRUPT;
    return TAVN_OK;
}
