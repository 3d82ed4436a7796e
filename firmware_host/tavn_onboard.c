/* tavn_onboard: the onboard flight loop (see tavn_onboard.h and firmware_host/README.md). */
#include <math.h>
#include <string.h>

#include "tavn_onboard.h"
#include "tavn_onboard_params.h"
#include "tavn_observer_params.h"
#include "tavn_tracker_params.h"   /* TAVN_TRACKER_IMAGE: the perception-aware term */
#include "tavn_util.h"

#define NX TAVN_NX
#define NU TAVN_NU
#define NT TAVN_TRACKER_N
#define NP TAVN_PLANNER_N
#define MAGIC 0x6f6e6264
#define PI (0.5 * TAVN_TWO_PI)
#define TIME_EPS 1e-9
#define MIN_HORIZON 1e-3   /* s: the shortest re-plan horizon */

/* ------------------------------------------------------------------ small helpers */
static double round_half(double v) { return floor(v + 0.5); }

static double wrap_shift(double from, double to)
{   /* 2 pi n closest to (to - from) */
    return TAVN_TWO_PI * round_half((to - from) / TAVN_TWO_PI);
}

static void copy(double *dst, const double *src, int n)
{
    int i;
    for (i = 0; i < n; ++i) dst[i] = src[i];
}

static int finite_in_range(const double *v, int n) { return tavn_check_input(v, n) == TAVN_OK; }

void tavn_onboard_safe_command(double u_out[TAVN_NU])
{
    int i;
    if (!u_out) return;
    for (i = 0; i < NU; ++i) u_out[i] = 0.0;
    u_out[3] = TAVN_ONBOARD_SAFE_THRUST;
    for (i = 0; i < NU; ++i)
        u_out[i] = tavn_clampd(u_out[i], tavn_onboard_u_min[i], tavn_onboard_u_max[i]);
}

static int command_ok(const double *u)
{
    int i;
    for (i = 0; i < NU; ++i)
        if (!tavn_finite(u[i]) || u[i] < tavn_onboard_u_min[i] || u[i] > tavn_onboard_u_max[i])
            return 0;
    return 1;
}

static int valid(const tavn_onboard *o)
{
    if (!o) return TAVN_ERR_NULL;
    if (o->magic != MAGIC) return TAVN_ERR_NOT_INITIALIZED;
    return TAVN_OK;
}

/* ------------------------------------------------------------------ target filter */
static void filter_init(tavn_onboard_filter *f)
{
    int i;
    memset(f, 0, sizeof *f);
    for (i = 0; i < 4; ++i) {
        double q = i < 3 ? TAVN_ONBOARD_ACCEL_STD : TAVN_ONBOARD_YAW_ACCEL_STD;
        f->R[i] = tavn_onboard_meas_std[i] * tavn_onboard_meas_std[i];
        f->q[i] = q * q;
        f->rate_var[i] = tavn_onboard_rate_prior_std[i] * tavn_onboard_rate_prior_std[i];
    }
}

/* x, P of channel i propagated by dt >= 0 */
static void filter_propagate(const tavn_onboard_filter *f, int i, double dt, double x[2],
                             double P[2][2])
{
    const double (*Q)[2] = f->P[i];
    double a00 = Q[0][0] + dt * Q[1][0], a01 = Q[0][1] + dt * Q[1][1];
    double a10 = Q[1][0], a11 = Q[1][1];
    double q = f->q[i];
    x[0] = f->x[i][0] + dt * f->x[i][1];
    x[1] = f->x[i][1];
    P[0][0] = a00 + dt * a01 + q * (dt * dt * dt / 3.0);
    P[0][1] = a01 + q * (dt * dt / 2.0);
    P[1][0] = a10 + dt * a11 + q * (dt * dt / 2.0);
    P[1][1] = a11 + q * dt;
}

static void filter_update(tavn_onboard_filter *f, double t, const double z[4], const double R[4])
{
    int i;
    if (f->n == 0) {
        for (i = 0; i < 4; ++i) {
            f->x[i][0] = z[i];
            f->x[i][1] = 0.0;
            f->P[i][0][0] = R[i];
            f->P[i][0][1] = f->P[i][1][0] = 0.0;
            f->P[i][1][1] = f->rate_var[i];
        }
    } else {
        double dt = t - f->t;
        for (i = 0; i < 4; ++i) {
            double x[2], P[2][2], y, S, K0, K1, p00, p01, p10, p11;
            filter_propagate(f, i, dt, x, P);
            y = z[i] - x[0];
            if (i == 3) y = tavn_wrap(y);
            S = P[0][0] + R[i];
            K0 = P[0][0] / S;
            K1 = P[1][0] / S;
            x[0] += K0 * y;
            x[1] += K1 * y;
            p00 = P[0][0] - K0 * P[0][0];
            p01 = P[0][1] - K0 * P[0][1];
            p10 = P[1][0] - K1 * P[0][0];
            p11 = P[1][1] - K1 * P[0][1];
            f->x[i][0] = x[0];
            f->x[i][1] = x[1];
            f->P[i][0][0] = p00;
            f->P[i][1][1] = p11;
            f->P[i][0][1] = f->P[i][1][0] = 0.5 * (p01 + p10);
        }
    }
    f->t = t;
    f->n += 1;
}

static void filter_predict(const tavn_onboard_filter *f, double t, double P[3], double v[3],
                           double *facing, double *rate)
{
    double dt = t - f->t;
    int i;
    for (i = 0; i < 3; ++i) {
        if (P) P[i] = f->x[i][0] + dt * f->x[i][1];
        if (v) v[i] = f->x[i][1];
    }
    if (facing) *facing = f->x[3][0] + dt * f->x[3][1];
    if (rate) *rate = f->x[3][1];
}

/* ------------------------------------------------------------------ goal (eq. 3) */
static void body_lever(const double view[3], double c[3])
{   /* c = p_CB + R_BC d_T^C */
    int i;
    for (i = 0; i < 3; ++i)
        c[i] = tavn_onboard_p_cb[i] + tavn_onboard_R_bc[3 * i] * view[0]
               + tavn_onboard_R_bc[3 * i + 1] * view[1] + tavn_onboard_R_bc[3 * i + 2] * view[2];
}

/* R = Rz(yaw) Ry(pitch) Rx(roll) (ZYX, body to world), row-major */
static void euler_R(double roll, double pitch, double yaw, double R[9])
{
    double cr = cos(roll), sr = sin(roll), cp = cos(pitch), sp = sin(pitch);
    double cy = cos(yaw), sy = sin(yaw);
    R[0] = cy * cp; R[1] = cy * sp * sr - sy * cr; R[2] = cy * sp * cr + sy * sr;
    R[3] = sy * cp; R[4] = sy * sp * sr + cy * cr; R[5] = sy * sp * cr - cy * sr;
    R[6] = -sp;     R[7] = cp * sr;                R[8] = cp * cr;
}

/* The level hover: the lever c itself, zero roll and pitch, hover thrust. */
static void hover_level(const double c[3], tavn_onboard_hover *h)
{
    int i;
    copy(h->lever, c, 3);
    h->roll = h->pitch = 0.0;
    for (i = 0; i < NU; ++i) h->u[i] = 0.0;
    h->u[3] = TAVN_ONBOARD_G;
}

/* (roll, pitch, T) with Rz(yaw) Ry(pitch) Rx(roll) T e3 = a: T = |a|, b = Rz(yaw)' a / T =
 * (cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)) (goal.py _tilt) */
static void tilt(const double a[3], double yaw, double z[3])
{
    double T = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    double cy = cos(yaw), sy = sin(yaw);
    double b0 = (cy * a[0] + sy * a[1]) / T, b1 = (-sy * a[0] + cy * a[1]) / T, b2 = a[2] / T;
    z[0] = asin(tavn_clampd(-b1, -1.0, 1.0));
    z[1] = atan2(b0, b2);
    z[2] = T;
}

/* r = R(z0, z1, yaw) z2 (e3 - K R' v) - a, K = diag(kd, kd, 0) (eq. 2 with v' = 0) */
static void equilibrium_residual(const double z[3], double yaw, const double v[3],
                                 const double a[3], double r[3])
{
    double R[9], w[3];
    int i;
    euler_R(z[0], z[1], yaw, R);
    for (i = 0; i < 3; ++i)
        w[i] = -TAVN_ONBOARD_DRAG_KD * (R[i] * v[0] + R[3 + i] * v[1] + R[6 + i] * v[2]);
    w[2] = 1.0;
    for (i = 0; i < 3; ++i) r[i] = z[2] * (R[3 * i] * w[0] + R[3 * i + 1] * w[1] + R[3 * i + 2] * w[2]) - a[i];
}

/* x = M^-1 r for a 3x3 M (row-major) by Cramer's rule; 0 when M is singular */
static int solve3(const double M[9], const double r[3], double x[3])
{
    double d = M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6])
               + M[2] * (M[3] * M[7] - M[4] * M[6]);
    int i, j;
    if (!(fabs(d) > 1e-300) || !tavn_finite(d)) return 0;
    for (j = 0; j < 3; ++j) {
        double A[9];
        for (i = 0; i < 9; ++i) A[i] = M[i];
        for (i = 0; i < 3; ++i) A[3 * i + j] = r[i];
        x[j] = (A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6])
                + A[2] * (A[3] * A[7] - A[4] * A[6])) / d;
    }
    return 1;
}

/* The equilibrium attitude of eq. 2 against f_ext at yaw and velocity v (goal.py
 * equilibrium_attitude): R(roll, pitch, yaw)(T e3 - T K R' v) = a := -f_ext + (0, 0, g).
 * At rest (or without drag) closed form, else Newton from the drag-free tilt with the
 * central-difference Jacobian.  TAVN_ERR_ARGUMENT when a_z <= 1e-6 g (no upward thrust
 * holds it) or Newton does not converge. */
static int equilibrium(const double f[3], double yaw, const double v[3], double z[3])
{
    double a[3], na, r[3], J[9], dz[3];
    int it, i, j;
    a[0] = -f[0];
    a[1] = -f[1];
    a[2] = -f[2] + TAVN_ONBOARD_G;
    if (!(a[2] > 1e-6 * TAVN_ONBOARD_G)) return TAVN_ERR_ARGUMENT;
    tilt(a, yaw, z);
    if ((v[0] == 0.0 && v[1] == 0.0 && v[2] == 0.0) || TAVN_ONBOARD_DRAG_KD == 0.0) return TAVN_OK;
    na = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    for (it = 0; it < 30; ++it) {
        double rmax = 0.0;
        equilibrium_residual(z, yaw, v, a, r);
        for (i = 0; i < 3; ++i) rmax = fabs(r[i]) > rmax ? fabs(r[i]) : rmax;
        if (rmax <= 1e-12 * (na > 1.0 ? na : 1.0)) return TAVN_OK;
        for (j = 0; j < 3; ++j) {
            double zp[3], zm[3], rp[3], rm[3];
            copy(zp, z, 3);
            copy(zm, z, 3);
            zp[j] += 1e-7;
            zm[j] -= 1e-7;
            equilibrium_residual(zp, yaw, v, a, rp);
            equilibrium_residual(zm, yaw, v, a, rm);
            for (i = 0; i < 3; ++i) J[3 * i + j] = (rp[i] - rm[i]) / 2e-7;
        }
        if (!solve3(J, r, dz)) return TAVN_ERR_ARGUMENT;
        for (i = 0; i < 3; ++i) z[i] -= dz[i];
    }
    return TAVN_ERR_ARGUMENT;
}

/* The hover at the equilibrium attitude that holds f_ext at the goal yaw and velocity v:
 * the lever Ry(pitch) Rx(roll) c in the yaw frame and the command (roll / k_roll,
 * pitch / k_pitch, 0, T).  TAVN_ERR_ARGUMENT (and h the level hover) when f_ext cannot
 * be held within the command limits. */
static int hover_wind(const double c[3], const double f[3], double yaw, const double v[3],
                      tavn_onboard_hover *h)
{
    double z[3], d[3], cr, sr, cp, sp;
    int i, s;
    hover_level(c, h);
    s = equilibrium(f, yaw, v, z);
    if (s) return s;
    h->u[0] = z[0] / TAVN_ONBOARD_K_ROLL;
    h->u[1] = z[1] / TAVN_ONBOARD_K_PITCH;
    h->u[3] = z[2];
    for (i = 0; i < NU; ++i)
        if (!tavn_finite(h->u[i]) || h->u[i] < tavn_onboard_u_min[i] || h->u[i] > tavn_onboard_u_max[i]) {
            hover_level(c, h);
            return TAVN_ERR_ARGUMENT;
        }
    cr = cos(z[0]), sr = sin(z[0]), cp = cos(z[1]), sp = sin(z[1]);
    d[0] = c[0];
    d[1] = cr * c[1] - sr * c[2];
    d[2] = sr * c[1] + cr * c[2];
    h->lever[0] = cp * d[0] + sp * d[2];
    h->lever[1] = d[1];
    h->lever[2] = -sp * d[0] + cp * d[2];
    h->roll = z[0];
    h->pitch = z[1];
    return TAVN_OK;
}

/* the moving goal state at time tq for a target (P, v, facing, rate) valid at t_e, at
 * the hover h (its attitude and its lever in the yaw frame) */
static void moving_goal(const tavn_onboard_hover *h, double t_e, const double P[3],
                        const double v[3], double facing, double rate, double tq, double x[NX],
                        double u[NU])
{
    const double *c = h->lever;
    double dt = tq - t_e;
    double yaw = facing + PI + rate * dt;
    double cy = cos(yaw), sy = sin(yaw);
    int i;
    for (i = 0; i < 3; ++i) x[i] = P[i] + dt * v[i];
    x[0] -= cy * c[0] - sy * c[1];
    x[1] -= sy * c[0] + cy * c[1];
    x[2] -= c[2];
    x[3] = h->roll;
    x[4] = h->pitch;
    x[5] = yaw;
    for (i = 0; i < 3; ++i) x[6 + i] = v[i];
    x[6] += rate * (sy * c[0] + cy * c[1]);
    x[7] -= rate * (cy * c[0] - sy * c[1]);
    if (u) {
        copy(u, h->u, NU);
        u[2] = rate;
    }
}

/* the eq. 3 goal: the pose at the hover h seeing P at d_T^C, yaw wrapped, moving with the
 * target (h level: the paper's level goal) */
static void goal_state(const tavn_onboard_hover *h, const double P[3], const double v[3],
                       double facing, double rate, double goal[NX])
{
    const double *c = h->lever;
    double yaw = tavn_wrap(facing + PI);
    double cy = cos(yaw), sy = sin(yaw), xm[NX];
    moving_goal(h, 0.0, P, v, facing, rate, 0.0, xm, NULL);
    goal[0] = P[0] - (cy * c[0] - sy * c[1]);
    goal[1] = P[1] - (sy * c[0] + cy * c[1]);
    goal[2] = P[2] - c[2];
    goal[3] = h->roll;
    goal[4] = h->pitch;
    goal[5] = yaw;
    goal[6] = xm[6];
    goal[7] = xm[7];
    goal[8] = xm[8];
}

/* ------------------------------------------------------------------ plans */
static double node_time(const tavn_onboard_plan *p, int j) { return p->T * ((double)j / NP); }

/* x, u of plan p at flight time tq (the plan, then its hold or moving goal) */
static void plan_sample(const tavn_onboard_plan *p, double tq, double x[NX], double u[NU])
{
    double s = tq - p->t0;
    int i, j;
    if (p->has_after && tq > p->t0 + p->T) {
        moving_goal(&p->hover, p->after_t, p->after_P, p->after_v, p->after_facing,
                    p->after_rate, tq, x, u);
        x[5] += p->after_yaw_shift;
        return;
    }
    if (s <= 0.0) {
        copy(x, p->x[0], NX);
        copy(u, p->u[0], NU);
        if (s >= p->T) u[3] = TAVN_ONBOARD_G;
        return;
    }
    if (s >= p->T) {
        copy(x, p->x[NP], NX);
        copy(u, p->hover.u, NU);   /* the goal's hover (level: 0, 0, 0, g) */
        u[2] = 0.0;
        return;
    }
    /* the interval j with t_j <= s < t_{j+1} */
    j = (int)(s / p->T * NP);
    if (j > NP - 1) j = NP - 1;
    if (j < 0) j = 0;
    while (j < NP - 1 && node_time(p, j + 1) <= s) ++j;
    while (j > 0 && node_time(p, j) > s) --j;
    {
        double tj = node_time(p, j), tj1 = node_time(p, j + 1);
        for (i = 0; i < NX; ++i) {
            if (s == tj) {
                x[i] = p->x[j][i];
            } else {
                double slope = (p->x[j + 1][i] - p->x[j][i]) / (tj1 - tj);
                x[i] = slope * (s - tj) + p->x[j][i];
            }
        }
    }
    copy(u, p->u[j], NU);
}

static void plan_set_after(tavn_onboard_plan *p, double t_e, const double P[3], const double v[3],
                           double facing, double rate)
{
    double xe[NX];
    p->has_after = 1;
    p->after_t = t_e;
    copy(p->after_P, P, 3);
    copy(p->after_v, v, 3);
    p->after_facing = facing;
    p->after_rate = rate;
    p->after_yaw_shift = 0.0;
    moving_goal(&p->hover, t_e, P, v, facing, rate, p->t0 + p->T, xe, NULL);
    p->after_yaw_shift = wrap_shift(xe[5], p->x[NP][5]);
}

/* the PBVS plan: poses linear in position and yaw (the short way), level */
static void pbvs_plan(tavn_onboard_plan *p, const double x0[NX], const double xg[NX], double T)
{
    double yaw_g = x0[5] + tavn_wrap(xg[5] - x0[5]);
    double dp[3], dyaw = yaw_g - x0[5];
    int i, j;
    for (i = 0; i < 3; ++i) dp[i] = xg[i] - x0[i];
    for (j = 0; j <= NP; ++j) {
        double s = (double)j / NP;
        for (i = 0; i < NX; ++i) p->x[j][i] = 0.0;
        for (i = 0; i < 3; ++i) p->x[j][i] = x0[i] + s * dp[i];
        p->x[j][5] = x0[5] + s * dyaw;
        if (j < NP) {
            for (i = 0; i < 3; ++i) p->x[j][6 + i] = dp[i] / T;
            p->u[j][0] = p->u[j][1] = 0.0;
            p->u[j][2] = dyaw / T;
            p->u[j][3] = TAVN_ONBOARD_G;
        }
    }
    for (i = 0; i < 3; ++i) p->x[NP][i] = xg[i];
    p->x[NP][3] = xg[3];          /* the goal's hover attitude (0 when level) */
    p->x[NP][4] = xg[4];
    p->x[NP][5] = yaw_g;
    p->T = T;
    p->method = TAVN_ONBOARD_PBVS;
}

static const tavn_onboard_plan *newest_plan(const tavn_onboard *o)
{
    if (o->ready >= 0) return &o->plan[o->ready];
    if (o->active >= 0) return &o->plan[o->active];
    return NULL;
}

/* ------------------------------------------------------------------ yaw-rate response */
#define YAW_RATE_MAGIC 0x79617772

static int in_range(double v, double lo, double hi) { return tavn_finite(v) && v >= lo && v <= hi; }

int tavn_onboard_yaw_rate_init(tavn_onboard_yaw_rate *c, double gain, double tau,
                               double tau_closed, double bandwidth, double dt, double u_min,
                               double u_max)
{
    double b, p;
    if (!c) return TAVN_ERR_NULL;
    c->magic = 0;
    if (!(in_range(gain, 1e-12, 1e3) && in_range(tau, 1e-12, 1e3)
          && in_range(tau_closed, 1e-12, 1e3) && in_range(dt, 1e-12, 1e3)
          && in_range(bandwidth, 0.0, 1e4) && tavn_finite(u_min) && tavn_finite(u_max)
          && u_min < 0.0 && u_max > 0.0))
        return TAVN_ERR_ARGUMENT;
    memset(c, 0, sizeof *c);
    c->gain = gain;
    c->tau = tau;
    c->tau_closed = tau_closed;
    c->bandwidth = bandwidth;
    c->dt = dt;
    c->u_min = u_min;
    c->u_max = u_max;
    c->a = exp(-dt / tau);
    c->beta = tau * (1.0 - c->a);
    b = exp(-dt / tau_closed);
    c->boost = (1.0 - b) / (1.0 - c->a);
    if (!(tavn_finite(c->boost) && c->beta > 0.0)) return TAVN_ERR_ARGUMENT;
    if (bandwidth > 0.0) {
        /* observer x+ = A x + B u, y = yaw, corrected x += L (y - yaw_hat): the error
         * matrix (I - L C) A has trace 2p and determinant p^2 (both poles at p) */
        p = exp(-bandwidth * dt);
        c->L1 = 1.0 - p * p / c->a;
        c->L2 = (p - c->a) * (p - c->a) / (c->a * c->beta);
        if (!(tavn_finite(c->L1) && tavn_finite(c->L2))) return TAVN_ERR_ARGUMENT;
    }
    c->magic = YAW_RATE_MAGIC;
    return TAVN_OK;
}

/* the model advanced by dt with the command u held: yaw by the exact integral of r */
static void yaw_rate_advance(tavn_onboard_yaw_rate *c, double u)
{
    double ku = c->gain * u;
    c->psi_hat += ku * c->dt + (c->r_hat - ku) * c->beta;
    c->r_hat = c->a * c->r_hat + (1.0 - c->a) * ku;
    c->u_sent = u;
}

int tavn_onboard_yaw_rate_command(tavn_onboard_yaw_rate *c, double u_track, double psi_meas,
                                  int have_meas, double *u_sent)
{
    double u;
    int s_meas = TAVN_OK, s_u;
    if (!c) return TAVN_ERR_NULL;
    if (c->magic != YAW_RATE_MAGIC) {
        if (u_sent) *u_sent = 0.0;
        return TAVN_ERR_NOT_INITIALIZED;
    }
    if (!u_sent) return TAVN_ERR_NULL;
    if (have_meas && c->bandwidth > 0.0) {
        s_meas = tavn_check_input(&psi_meas, 1);   /* a bad yaw: no correction */
        if (s_meas == TAVN_OK && !c->have_psi) {
            c->psi_hat = psi_meas;
            c->have_psi = 1;
        } else if (s_meas == TAVN_OK) {
            double e = tavn_wrap(psi_meas - c->psi_hat);   /* the yaw is wrapped, the model not */
            c->psi_hat += c->L1 * e;
            c->r_hat += c->L2 * e;
        }
    }
    s_u = tavn_check_input(&u_track, 1);
    if (s_u == TAVN_OK) {
        c->u_track = u_track;
        u = (c->r_hat + c->boost * (u_track - c->r_hat)) / c->gain;
    } else {
        u = c->r_hat / c->gain;            /* a bad command: hold the model's present rate */
    }
    if (!tavn_finite(u)) u = 0.0;
    c->saturated = u < c->u_min || u > c->u_max;
    u = tavn_clampd(u, c->u_min, c->u_max);
    c->n_commands += 1;
    c->n_saturated += c->saturated;
    yaw_rate_advance(c, u);
    if (!(tavn_finite(c->r_hat) && tavn_finite(c->psi_hat))) {   /* never: bounded inputs */
        c->r_hat = c->psi_hat = 0.0;
        c->have_psi = 0;
    }
    *u_sent = u;
    if (s_u) return s_u;
    if (s_meas) return s_meas;
    return c->saturated ? TAVN_ONBOARD_YAW_RATE_SATURATED : TAVN_OK;
}

/* the command sent on the yaw-rate axis: with onboard.yaw_rate the compensator's for the
 * tracker's u_out[2] (track), else the model advanced with what is sent (the safe command) */
static void yaw_rate_send(tavn_onboard *o, double u_out[NU], int track, int meas)
{
#ifdef TAVN_ONBOARD_YAW_RATE_GAIN
    double us;
    if (o->yaw_rate.magic != YAW_RATE_MAGIC) return;
    if (track) {
        /* whatever the status, us is finite and within the limits */
        tavn_onboard_yaw_rate_command(&o->yaw_rate, u_out[2], o->x_est[5], meas, &us);
        u_out[2] = us;
    } else {
        yaw_rate_advance(&o->yaw_rate, u_out[2]);
    }
#else
    (void)o;
    (void)u_out;
    (void)track;
    (void)meas;
#endif
}

/* ------------------------------------------------------------------ modes */
static void transition(tavn_onboard *o, int to, int reason)
{
    tavn_onboard_stats *s = &o->stats;
    s->last_from = o->mode;
    s->last_to = to;
    s->last_reason = reason;
    s->transitions += 1;
    s->mode_entries[to] += 1;
    s->reason_counts[reason] += 1;
    o->mode = to;
}

static void set_hold(tavn_onboard *o)
{
    int i;
    for (i = 0; i < NX; ++i) o->hold[i] = 0.0;
    for (i = 0; i < 3; ++i) o->hold[i] = o->x_est[i];
    o->hold[5] = o->x_est[5];
}

/* ------------------------------------------------------------------ entry points */
int tavn_onboard_init(tavn_onboard *o)
{
    int s;
    if (!o) return TAVN_ERR_NULL;
    memset(o, 0, sizeof *o);
    s = tavn_tracker_init(&o->tracker);
    if (s) return s;
    s = tavn_planner_init(&o->planner);
    if (s) return s;
    if (tavn_observer_init(&o->observer, &tavn_observer_default_params) != TAVN_OBSERVER_OK)
        return TAVN_ERR_ARGUMENT;
    filter_init(&o->filter);
#ifdef TAVN_ONBOARD_YAW_RATE_GAIN
    s = tavn_onboard_yaw_rate_init(&o->yaw_rate, TAVN_ONBOARD_YAW_RATE_GAIN,
                                   TAVN_ONBOARD_YAW_RATE_TAU, TAVN_ONBOARD_YAW_RATE_TAU_CLOSED,
                                   TAVN_ONBOARD_YAW_RATE_BANDWIDTH, 1.0 / TAVN_ONBOARD_CONTROL_HZ,
                                   tavn_onboard_u_min[2], tavn_onboard_u_max[2]);
    if (s) return s;
#endif
    copy(o->view, tavn_onboard_view, 3);
    body_lever(o->view, o->c);
    o->active = o->ready = o->work = -1;
    o->mode = o->mode_before_safe = TAVN_ONBOARD_WAITING;
    o->stats.mode_entries[TAVN_ONBOARD_WAITING] = 1;
    tavn_onboard_safe_command(o->u_last);
    o->magic = MAGIC;
    return TAVN_OK;
}

int tavn_onboard_set_mission(tavn_onboard *o, int method, double t_f, double replan_hz)
{
    int s = valid(o);
    if (s) return s;
    if (!tavn_finite(t_f) || !tavn_finite(replan_hz)) return TAVN_ERR_NONFINITE_INPUT;
    if (method != TAVN_ONBOARD_OVS && method != TAVN_ONBOARD_PBVS) return TAVN_ERR_ARGUMENT;
    if (!(t_f > 0.0 && t_f <= TAVN_PLANNER_TF_MAX)) return TAVN_ERR_ARGUMENT;
    if (!(replan_hz >= 0.0 && replan_hz <= TAVN_ONBOARD_REPLAN_HZ_MAX)) return TAVN_ERR_ARGUMENT;
    if (o->work >= 0) return TAVN_ONBOARD_BUSY;
    o->method = method;
    o->t_f = t_f;
    o->replan_hz = replan_hz;
    o->mission = 1;
    o->active = o->ready = -1;
    o->n_replan = 0;
    o->t_start = o->next_replan = 0.0;
    memset(&o->info, 0, sizeof o->info);
    if (o->mode == TAVN_ONBOARD_SAFE) {
        o->mode_before_safe = o->have_state ? TAVN_ONBOARD_HOLD_START : TAVN_ONBOARD_WAITING;
        if (o->have_state) set_hold(o);
    } else if (o->mode != TAVN_ONBOARD_WAITING) {
        set_hold(o);
        transition(o, TAVN_ONBOARD_HOLD_START, TAVN_ONBOARD_R_NEW_MISSION);
    }
    return TAVN_OK;
}

int tavn_onboard_set_state(tavn_onboard *o, double t, const double x_est[TAVN_NX])
{
    int s = valid(o), i;
    if (s) return s;
    if (!x_est) {
        o->stats.states_rejected += 1;
        return TAVN_ERR_NULL;
    }
    if (!tavn_finite(t)) {
        o->stats.states_rejected += 1;
        return TAVN_ERR_NONFINITE_INPUT;
    }
    s = tavn_check_input(x_est, NX);
    if (s) {
        o->stats.states_rejected += 1;
        return s;
    }
    if (o->have_state && t < o->t_state) {
        o->stats.states_rejected += 1;
        return TAVN_ERR_ARGUMENT;
    }
    {
        double yaw = o->have_state ? o->x_est[5] + tavn_wrap(x_est[5] - o->x_est[5]) : x_est[5];
        for (i = 0; i < NX; ++i) o->x_est[i] = x_est[i];
        o->x_est[5] = yaw;
    }
    o->t_state = t;
    o->have_state = 1;
    o->state_new = 1;
    o->stats.states += 1;
    return TAVN_OK;
}

int tavn_onboard_set_view(tavn_onboard *o, const double d_T_C[3])
{
    int s = valid(o);
    if (s) return s;
    if (!d_T_C) return TAVN_ERR_NULL;
    s = tavn_check_input(d_T_C, 3);
    if (s) return s;
    if (!(d_T_C[2] > 0.0)) return TAVN_ERR_ARGUMENT;
    copy(o->view, d_T_C, 3);
    body_lever(o->view, o->c);
    return TAVN_OK;
}

int tavn_onboard_detection_std(tavn_onboard *o, double t, const double p_T_C[3],
                               const double q_C_T[4], const double meas_std[4])
{
    int s = valid(o), i;
    double q[4], nq = 0.0, R_IB[9], R_IC[9], t_IC[3], P[3], n[3], col[3], z[4], R[4];
    if (s) return s;
    if (!p_T_C || !q_C_T) s = TAVN_ERR_NULL;
    else if (!tavn_finite(t)) s = TAVN_ERR_NONFINITE_INPUT;
    else if ((s = tavn_check_input(p_T_C, 3)) == TAVN_OK && (s = tavn_check_input(q_C_T, 4)) == TAVN_OK
             && meas_std)
        s = tavn_check_input(meas_std, 4);
    if (!s && meas_std)
        for (i = 0; i < 4; ++i)
            if (!(meas_std[i] > 0.0)) s = TAVN_ERR_ARGUMENT;
    if (!s) {
        for (i = 0; i < 4; ++i) nq += q_C_T[i] * q_C_T[i];
        if (!(nq > 1e-12)) s = TAVN_ERR_ARGUMENT;
    }
    if (!s && o->filter.n > 0 && t < o->filter.t) s = TAVN_ERR_ARGUMENT;
    if (!s && !o->have_state) s = TAVN_ONBOARD_NO_STATE;
    if (!s && !(p_T_C[2] > 0.0)) {
        o->stats.detections_behind += 1;
        s = TAVN_ONBOARD_TARGET_BEHIND;
    }
    if (s) {
        o->stats.detections_rejected += 1;
        return s;
    }
    nq = sqrt(nq);
    for (i = 0; i < 4; ++i) q[i] = q_C_T[i] / nq;
    /* third column of R_C_T (the tag normal in the optical frame) */
    col[0] = 2.0 * (q[1] * q[3] + q[0] * q[2]);
    col[1] = 2.0 * (q[2] * q[3] - q[0] * q[1]);
    col[2] = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]);
    {   /* camera pose of the state estimate: R_IC = R_IB R_BC, t_IC = p + R_IB p_CB */
        const double *x = o->x_est;
        double cr = cos(x[3]), sr = sin(x[3]), cp = cos(x[4]), sp = sin(x[4]);
        double cy = cos(x[5]), sy = sin(x[5]);
        int r, k;
        R_IB[0] = cy * cp; R_IB[1] = cy * sp * sr - sy * cr; R_IB[2] = cy * sp * cr + sy * sr;
        R_IB[3] = sy * cp; R_IB[4] = sy * sp * sr + cy * cr; R_IB[5] = sy * sp * cr - cy * sr;
        R_IB[6] = -sp;     R_IB[7] = cp * sr;                R_IB[8] = cp * cr;
        for (r = 0; r < 3; ++r)
            for (k = 0; k < 3; ++k)
                R_IC[3 * r + k] = R_IB[3 * r] * tavn_onboard_R_bc[k]
                                  + R_IB[3 * r + 1] * tavn_onboard_R_bc[3 + k]
                                  + R_IB[3 * r + 2] * tavn_onboard_R_bc[6 + k];
        for (r = 0; r < 3; ++r) {
            t_IC[r] = x[r] + R_IB[3 * r] * tavn_onboard_p_cb[0] + R_IB[3 * r + 1] * tavn_onboard_p_cb[1]
                      + R_IB[3 * r + 2] * tavn_onboard_p_cb[2];
            P[r] = t_IC[r] + R_IC[3 * r] * p_T_C[0] + R_IC[3 * r + 1] * p_T_C[1]
                   + R_IC[3 * r + 2] * p_T_C[2];
            n[r] = R_IC[3 * r] * col[0] + R_IC[3 * r + 1] * col[1] + R_IC[3 * r + 2] * col[2];
        }
    }
    if (!(hypot(n[0], n[1]) >= 1e-6)) {
        o->stats.detections_rejected += 1;
        return TAVN_ONBOARD_TARGET_VERTICAL;
    }
    z[0] = P[0];
    z[1] = P[1];
    z[2] = P[2];
    z[3] = atan2(n[1], n[0]);
    for (i = 0; i < 4; ++i) R[i] = meas_std ? meas_std[i] * meas_std[i] : o->filter.R[i];
    filter_update(&o->filter, t, z, R);
    o->det_new = 1;
    o->stats.detections += 1;
    return TAVN_OK;
}

int tavn_onboard_detection(tavn_onboard *o, double t, const double p_T_C[3],
                           const double q_C_T[4])
{
    return tavn_onboard_detection_std(o, t, p_T_C, q_C_T, NULL);
}

/* ------------------------------------------------------------------ planning */
int tavn_onboard_plan_begin(tavn_onboard *o, double t, int *due)
{
    int s = valid(o), first, w, j, kind;
    const tavn_onboard_plan *cur;
    tavn_onboard_plan *p;
    tavn_onboard_plan_info *in;
    double T, Pf[3], vf[3], ff, rf, Pe[3], ve[3], fe, re;
    tavn_onboard_hover hv;
    if (due) *due = 0;
    if (s) return s;
    if (!due) return TAVN_ERR_NULL;
    if (!tavn_finite(t)) return TAVN_ERR_NONFINITE_INPUT;
    if (o->work >= 0) return TAVN_ONBOARD_BUSY;
    if (!o->mission) return TAVN_ONBOARD_NO_MISSION;
    if (!o->have_state) return TAVN_ONBOARD_NO_STATE;
    if (!o->det_new || o->filter.n == 0) return TAVN_OK;
    cur = newest_plan(o);
    first = cur == NULL;
    if (!first) {
        if (!(o->replan_hz > 0.0) || t < o->next_replan - TIME_EPS) return TAVN_OK;
        while (o->next_replan <= t + TIME_EPS) {
            o->n_replan += 1;
            o->next_replan = o->t_start + o->n_replan / o->replan_hz;
        }
        T = o->t_start + o->t_f - t;
        /* re-plan while enough time remains (and never over a vanishing horizon) */
        kind = T >= TAVN_ONBOARD_REPLAN_MIN_REMAINING - TIME_EPS && T > MIN_HORIZON
                   ? TAVN_ONBOARD_PLAN_SOLVE : TAVN_ONBOARD_PLAN_GOAL;
    } else {
        o->t_start = t;
        o->n_replan = 1;
        o->next_replan = o->replan_hz > 0.0 ? t + 1.0 / o->replan_hz : 0.0;
        T = o->t_f;
        kind = TAVN_ONBOARD_PLAN_SOLVE;
    }
    for (w = 0; w < 3; ++w)
        if (w != o->active && w != o->ready) break;
    p = &o->plan[w];
    in = &o->work_info;
    memset(in, 0, sizeof *in);
    in->t = t;
    in->remaining = o->t_start + o->t_f - t;
    in->kind = kind;
    in->first = first;
    copy(in->x0, o->x_est, NX);
    filter_predict(&o->filter, o->t_start + o->t_f, Pf, vf, &ff, &rf);
    if (kind == TAVN_ONBOARD_PLAN_GOAL) {
        hv = cur->hover;                 /* the goal refreshed at the plan's hover */
    } else if (TAVN_ONBOARD_WIND_AWARE_GOAL) {
        /* the goal at the equilibrium attitude holding the observer's f_ext now (the
         * level hover when it cannot be held); the planner gets the same f_ext */
        copy(in->f_ext, o->f_ext, 3);
        hover_wind(o->c, in->f_ext, tavn_wrap(ff + PI), vf, &hv);
    } else {
        hover_level(o->c, &hv);
    }
    goal_state(&hv, Pf, vf, ff, rf, in->goal);
    copy(in->target_final, Pf, 3);
    copy(in->target_velocity, vf, 3);
    filter_predict(&o->filter, t + 0.5 * T, in->target_mid, NULL, NULL, NULL);
    filter_predict(&o->filter, t, Pe, ve, &fe, &re);
    if (kind == TAVN_ONBOARD_PLAN_GOAL) {
        *p = *cur;
        plan_set_after(p, t, Pe, ve, fe, re);
    } else {
        p->hover = hv;
        p->t0 = t;
        p->T = T;
        p->method = o->method;
        p->has_after = 0;
        if (!first) {
            /* after acceptance the goal moves with the target predicted now */
            p->after_t = t;
            copy(p->after_P, Pe, 3);
            copy(p->after_v, ve, 3);
            p->after_facing = fe;
            p->after_rate = re;
        }
        if (!first && o->method == TAVN_ONBOARD_OVS) {
            /* warm start: the current reference on the new nodes, yaw next to x0's */
            double sh, xs[NX], us[NU];
            for (j = 0; j <= NP; ++j) {
                double tn = t + T * j / NP;
                plan_sample(cur, tn, p->x[j], us);
                if (j < NP) {
                    plan_sample(cur, tn, xs, p->u[j]);
                }
            }
            sh = wrap_shift(p->x[0][5], o->x_est[5]);
            for (j = 0; j <= NP; ++j) p->x[j][5] += sh;
            copy(p->x[0], o->x_est, NX);
            copy(p->x[NP], in->goal, NX);
            p->x[NP][5] = o->x_est[5] + tavn_wrap(in->goal[5] - o->x_est[5]);
        }
    }
    o->stats.plans_due += 1;
    o->det_new = 0;
    o->work = w;
    *due = 1;
    return TAVN_OK;
}

static int status_of(const tavn_onboard_plan_info *in)
{
    if (in->kind != TAVN_ONBOARD_PLAN_SOLVE) return TAVN_OK;
    if (!in->accepted) return TAVN_ONBOARD_PLAN_REJECTED;
    return in->fallback ? TAVN_ONBOARD_PLAN_FALLBACK : TAVN_OK;
}

int tavn_onboard_plan_solve(tavn_onboard *o)
{
    int s = valid(o), k, first, attempt;
    tavn_onboard_plan *p;
    tavn_onboard_plan_info *in;
    double goal[NX];
    if (s) return s;
    if (o->work < 0) return TAVN_OK;
    p = &o->plan[o->work];
    in = &o->work_info;
    if (in->kind != TAVN_ONBOARD_PLAN_SOLVE || in->solved) return status_of(in);
    first = in->first;
    in->solved = 1;
    copy(goal, in->goal, NX);
    goal[5] = in->x0[5] + tavn_wrap(goal[5] - in->x0[5]);
    if (o->method == TAVN_ONBOARD_PBVS) {
        pbvs_plan(p, in->x0, goal, p->T);
        in->accepted = 1;
        in->status = TAVN_OK;
        return TAVN_OK;
    }
    /* a re-plan has a budget (deterministic: SQP iterations), the first plan the planner's
     * own; cut short, the planner's best feasible iterate is flown */
    tavn_planner_set_budget(&o->planner, first ? 0 : TAVN_ONBOARD_REPLAN_MAX_ITER, 0.0, NULL, NULL);
    for (attempt = 0; attempt < 2; ++attempt) {
        int warm = attempt == 0 && !first;
        if (attempt == 0 && first) continue;          /* the first plan starts cold */
        if (warm) {
            for (k = 0; k <= NP && s == TAVN_OK; ++k)
                s = tavn_planner_set_guess(&o->planner, k, p->x[k], k < NP ? p->u[k] : NULL);
            if (s) continue;
        } else {
            if (attempt == 1 && !first) {
                in->cold_retry = 1;
            }
            tavn_planner_reset(&o->planner);
        }
        tavn_planner_set_disturbance(&o->planner, in->f_ext);   /* 0 unless wind-aware */
        s = tavn_planner_solve(&o->planner, in->x0, goal, in->target_mid, p->T);
        in->status = s;
        tavn_planner_stats(&o->planner, &in->iterations, NULL, &in->objective, NULL, NULL);
        if (s == TAVN_OK || s == TAVN_PLANNER_CUT_SHORT) {
            in->warm = warm;
            break;
        }
    }
    tavn_planner_set_budget(&o->planner, 0, 0.0, NULL, NULL);
    if (s == TAVN_OK || s == TAVN_PLANNER_CUT_SHORT) {   /* cut short: its best feasible iterate */
        for (k = 0; k <= NP; ++k)
            tavn_planner_get_solution(&o->planner, k, p->x[k], k < NP ? p->u[k] : NULL);
        p->method = TAVN_ONBOARD_OVS;
        in->accepted = 1;
    } else if (first) {
        pbvs_plan(p, in->x0, goal, p->T);
        in->accepted = 1;
        in->fallback = 1;
    } else {
        in->accepted = 0;
    }
    return status_of(in);
}

int tavn_onboard_plan_end(tavn_onboard *o)
{
    int s = valid(o), w;
    tavn_onboard_plan *p;
    tavn_onboard_plan_info *in;
    tavn_onboard_stats *c;
    if (s) return s;
    if (o->work < 0) return TAVN_OK;
    w = o->work;
    p = &o->plan[w];
    in = &o->work_info;
    c = &o->stats;
    o->work = -1;
    if (in->kind == TAVN_ONBOARD_PLAN_SOLVE && !in->solved) {
        c->plans_rejected += 1;          /* begun but never solved: dropped */
        o->info = *in;
        return TAVN_ONBOARD_PLAN_REJECTED;
    }
    s = status_of(in);
    if (in->kind == TAVN_ONBOARD_PLAN_SOLVE) {
        c->plans_solved += 1;
        c->cold_retries += in->cold_retry;
        c->warm_accepted += in->accepted && in->warm;
        c->plans_fallback += in->fallback;
        if (!in->accepted) {
            c->plans_rejected += 1;
            o->info = *in;
            return s;
        }
        if (!in->first)    /* a re-plan: after its end the goal moves with the target */
            plan_set_after(p, p->after_t, p->after_P, p->after_v, p->after_facing,
                           p->after_rate);
        c->plans_accepted += 1;
    } else {
        c->goal_updates += 1;
    }
    o->seq += 1;
    p->seq = o->seq;
    in->seq = o->seq;
    o->info = *in;
    o->ready = w;
    return s;
}

int tavn_onboard_plan_step(tavn_onboard *o, double t)
{
    int due = 0, s = tavn_onboard_plan_begin(o, t, &due);
    if (s || !due) return s;
    tavn_onboard_plan_solve(o);
    return tavn_onboard_plan_end(o);
}

/* ------------------------------------------------------------------ references, tick */
int tavn_onboard_references(const tavn_onboard *o, double t, double X[TAVN_TRACKER_N + 1][TAVN_NX],
                            double U[TAVN_TRACKER_N][TAVN_NU])
{
    int s = valid(o), k;
    double sh, u[NU];
    const tavn_onboard_plan *p;
    if (s) return s;
    if (!X || !U) return TAVN_ERR_NULL;
    if (!tavn_finite(t)) return TAVN_ERR_NONFINITE_INPUT;
    p = o->active >= 0 ? &o->plan[o->active] : NULL;
    for (k = 0; k <= NT; ++k) {
        if (p && o->mode != TAVN_ONBOARD_HOLD_START) {
            plan_sample(p, t + TAVN_TRACKER_DT * (double)k, X[k], u);
        } else {
            copy(X[k], o->hold, NX);
            u[0] = u[1] = u[2] = 0.0;
            u[3] = TAVN_ONBOARD_G;
        }
        if (k < NT) copy(U[k], u, NU);
    }
    sh = wrap_shift(X[0][5], o->x_est[5]);
    if (sh != 0.0)
        for (k = 0; k <= NT; ++k) X[k][5] += sh;
    return TAVN_OK;
}

int tavn_onboard_tick(tavn_onboard *o, double t, double u_out[TAVN_NU])
{
    int s, k, st, mode_ok, meas;
    double X[NT + 1][NX], U[NT][NU], u[NU];
    if (!u_out) return TAVN_ERR_NULL;
    tavn_onboard_safe_command(u_out);
    s = valid(o);
    if (s) return s;
    o->stats.ticks += 1;
    if (!tavn_finite(t)) {
        o->stats.mode_ticks[o->mode] += 1;
        yaw_rate_send(o, u_out, 0, 0);
        return TAVN_ERR_NONFINITE_INPUT;
    }
    if (o->ready >= 0) {               /* the hand-over: a published plan becomes active */
        o->active = o->ready;
        o->ready = -1;
        o->stats.plan_seq_active = o->plan[o->active].seq;
    }
    if (o->ticked) {                   /* the observer assumes one control period per tick */
        double dt_tick = t - o->t_last_tick, period = 1.0 / TAVN_ONBOARD_CONTROL_HZ;
        if (fabs(dt_tick - period) > 0.5 * period) o->stats.ticks_off_rate += 1;
    }
    o->t_last_tick = t;
    o->ticked = 1;
    if (!o->have_state) {
        o->stats.mode_ticks[o->mode] += 1;
        yaw_rate_send(o, u_out, 0, 0);
        return TAVN_ONBOARD_NO_STATE;
    }
    if (t - o->t_state > TAVN_ONBOARD_STATE_TIMEOUT + TIME_EPS) {
        if (o->mode != TAVN_ONBOARD_SAFE) {
            o->mode_before_safe = o->mode == TAVN_ONBOARD_WAITING ? TAVN_ONBOARD_HOLD_START : o->mode;
            if (o->mode == TAVN_ONBOARD_WAITING) set_hold(o);
            transition(o, TAVN_ONBOARD_SAFE, TAVN_ONBOARD_R_STALE_STATE);
        }
        o->obs_ready = 0;
        o->startup_due = 1;
        o->stats.mode_ticks[o->mode] += 1;
        yaw_rate_send(o, u_out, 0, 0);
        copy(o->u_last, u_out, NU);
        return TAVN_ONBOARD_STALE_STATE;
    }
    if (o->mode == TAVN_ONBOARD_SAFE) {
        transition(o, o->mode_before_safe, TAVN_ONBOARD_R_STATE_RECOVERED);
        o->startup_due = 1;
    }
    if (o->mode == TAVN_ONBOARD_WAITING) {
        set_hold(o);
        transition(o, TAVN_ONBOARD_HOLD_START, TAVN_ONBOARD_R_FIRST_STATE);
        o->startup_due = 1;
    }
    if (o->mode == TAVN_ONBOARD_HOLD_START && o->mission && o->active >= 0) {
        transition(o, TAVN_ONBOARD_MISSION, TAVN_ONBOARD_R_PLAN_ACCEPTED);
        o->startup_due = 1;
    }
    if (o->mode == TAVN_ONBOARD_MISSION && t > o->t_start + o->t_f + TIME_EPS)
        transition(o, TAVN_ONBOARD_HOLD_GOAL, TAVN_ONBOARD_R_ARRIVED);
    o->stats.mode_ticks[o->mode] += 1;
    /* the disturbance observer */
    if (!o->obs_ready) {
        s = tavn_observer_reset(&o->observer, o->x_est);
        o->obs_ready = s == TAVN_OBSERVER_OK;
    } else if (o->state_new) {
        s = tavn_observer_update(&o->observer, o->x_est);
    } else {
        s = TAVN_OBSERVER_OK;
    }
    if (s != TAVN_OBSERVER_OK) o->stats.observer_errors += 1;
    meas = o->state_new;
    o->state_new = 0;
    if (tavn_observer_force(&o->observer, o->f_ext) != TAVN_OBSERVER_OK || !finite_in_range(o->f_ext, 3))
        o->f_ext[0] = o->f_ext[1] = o->f_ext[2] = 0.0;
    tavn_tracker_set_disturbance(&o->tracker, o->f_ext);
#ifdef TAVN_TRACKER_IMAGE
    /* the perception-aware term: the target predicted by the filter at t (finite only) */
    if (o->filter.n > 0) {
        double Pt[3];
        filter_predict(&o->filter, t, Pt, NULL, NULL, NULL);
        if (finite_in_range(Pt, 3)) tavn_tracker_set_target(&o->tracker, Pt);
    }
#endif
    /* references */
    tavn_onboard_references(o, t, X, U);
    copy(o->x_ref0, X[0], NX);
    copy(o->u_ref0, U[0], NU);
    for (k = 0; k <= NT; ++k) tavn_tracker_set_reference(&o->tracker, k, X[k], k < NT ? U[k] : NULL);
    if (o->startup_due) {
        for (k = 0; k <= NT; ++k) tavn_tracker_set_guess(&o->tracker, k, X[k], k < NT ? U[k] : NULL);
        st = TAVN_OK;
        for (k = 0; k < TAVN_ONBOARD_INIT_ITERATIONS; ++k) st = tavn_tracker_step(&o->tracker, o->x_est, u);
        o->stats.startups += 1;
        o->stats.startup_last_status = st;
        o->startup_due = 0;
    }
    st = tavn_tracker_step(&o->tracker, o->x_est, u);
    tavn_tracker_qp_info(&o->tracker, &o->stats.last_qp_iterations, &k);
    o->stats.last_tracker_status = st;
    if (st != TAVN_OK) o->stats.tracker_nonzero += 1;
    mode_ok = st >= 0 && command_ok(u);
    if (mode_ok) {
        copy(u_out, u, NU);
    } else {
        o->stats.tracker_errors += 1;
        st = st < 0 ? TAVN_ONBOARD_TRACKER_FAILED : st;
    }
    yaw_rate_send(o, u_out, mode_ok, meas);
    if (tavn_observer_predict(&o->observer, u_out) != TAVN_OBSERVER_OK) o->stats.observer_errors += 1;
    copy(o->u_last, u_out, NU);
    return st;
}

int tavn_onboard_mode(const tavn_onboard *o)
{
    int s = valid(o);
    return s ? s : o->mode;
}

/* ------------------------------------------------------------------ getters */
int tavn_onboard_stats_get(const tavn_onboard *o, tavn_onboard_stats *s)
{
    int v = valid(o);
    if (v) return v;
    if (s) *s = o->stats;
    return TAVN_OK;
}

int tavn_onboard_plan_info_get(const tavn_onboard *o, tavn_onboard_plan_info *info)
{
    int v = valid(o);
    if (v) return v;
    if (info) *info = o->info;
    return TAVN_OK;
}

int tavn_onboard_plan_node(const tavn_onboard *o, int k, double *x, double *u, double *t0,
                           double *T)
{
    int v = valid(o);
    const tavn_onboard_plan *p;
    if (v) return v;
    if (k < 0 || k > NP) return TAVN_ERR_RANGE;
    p = newest_plan(o);
    if (!p) return TAVN_ERR_ARGUMENT;
    if (x) copy(x, p->x[k], NX);
    if (u && k < NP) copy(u, p->u[k], NU);
    if (t0) *t0 = p->t0;
    if (T) *T = p->T;
    return TAVN_OK;
}

int tavn_onboard_last_reference(const tavn_onboard *o, double x_ref[TAVN_NX],
                                double u_ref[TAVN_NU], double f_ext[3])
{
    int v = valid(o);
    if (v) return v;
    if (x_ref) copy(x_ref, o->x_ref0, NX);
    if (u_ref) copy(u_ref, o->u_ref0, NU);
    if (f_ext) copy(f_ext, o->f_ext, 3);
    return TAVN_OK;
}

int tavn_onboard_target(const tavn_onboard *o, double t, double P[3], double v[3],
                        double *facing, double *yaw_rate)
{
    int s = valid(o);
    if (s) return s;
    if (!tavn_finite(t)) return TAVN_ERR_NONFINITE_INPUT;
    if (o->filter.n == 0) return TAVN_ERR_ARGUMENT;
    filter_predict(&o->filter, t, P, v, facing, yaw_rate);
    return TAVN_OK;
}

int tavn_onboard_goal(const tavn_onboard *o, const double P[3], const double v[3],
                      double facing, double yaw_rate, double goal[TAVN_NX])
{
    int s = valid(o);
    if (s) return s;
    if (!P || !v || !goal) return TAVN_ERR_NULL;
    if (tavn_check_input(P, 3) || tavn_check_input(v, 3) || !tavn_finite(facing)
        || !tavn_finite(yaw_rate))
        return TAVN_ERR_NONFINITE_INPUT;
    {
        tavn_onboard_hover h;
        hover_level(o->c, &h);
        goal_state(&h, P, v, facing, yaw_rate, goal);
    }
    return TAVN_OK;
}

int tavn_onboard_equilibrium(const double f_ext[3], double yaw, const double v[3],
                             double *roll, double *pitch, double *thrust)
{
    double z[3];
    int s;
    if (!f_ext || !v) return TAVN_ERR_NULL;
    if (tavn_check_input(f_ext, 3) || tavn_check_input(v, 3) || !tavn_finite(yaw))
        return TAVN_ERR_NONFINITE_INPUT;
    s = equilibrium(f_ext, yaw, v, z);
    if (s) return s;
    if (roll) *roll = z[0];
    if (pitch) *pitch = z[1];
    if (thrust) *thrust = z[2];
    return TAVN_OK;
}

int tavn_onboard_goal_wind(const tavn_onboard *o, const double P[3], const double v[3],
                           double facing, double yaw_rate, const double f_ext[3],
                           double goal[TAVN_NX], double u_goal[TAVN_NU])
{
    int s = valid(o), i;
    tavn_onboard_hover h;
    if (s) return s;
    if (!P || !v || !f_ext || !goal) return TAVN_ERR_NULL;
    if (tavn_check_input(P, 3) || tavn_check_input(v, 3) || tavn_check_input(f_ext, 3)
        || !tavn_finite(facing) || !tavn_finite(yaw_rate))
        return TAVN_ERR_NONFINITE_INPUT;
    s = hover_wind(o->c, f_ext, tavn_wrap(facing + PI), v, &h);
    goal_state(&h, P, v, facing, yaw_rate, goal);
    if (u_goal) {
        for (i = 0; i < NU; ++i) u_goal[i] = h.u[i];
        u_goal[2] = yaw_rate;
    }
    return s;
}

int tavn_onboard_yaw_rate_get(const tavn_onboard *o, tavn_onboard_yaw_rate *c)
{
    int s = valid(o);
    if (s) return s;
    if (o->yaw_rate.magic != YAW_RATE_MAGIC) return TAVN_ERR_ARGUMENT;
    if (c) *c = o->yaw_rate;
    return TAVN_OK;
}

int tavn_onboard_image_target(const tavn_onboard *o, double target[3])
{
    int s = valid(o);
    if (s) return s;
    if (!target) return TAVN_ERR_NULL;
    if (!o->tracker.has_target) return TAVN_ERR_ARGUMENT;
    copy(target, o->tracker.target, 3);
    return TAVN_OK;
}

const char *tavn_onboard_status_string(int status)
{
    switch (status) {
    case TAVN_ONBOARD_NO_STATE: return "onboard: no valid state estimate yet (safe command)";
    case TAVN_ONBOARD_STALE_STATE: return "onboard: state estimate older than the timeout (safe command)";
    case TAVN_ONBOARD_TARGET_BEHIND: return "onboard: detection rejected, target behind the camera";
    case TAVN_ONBOARD_TARGET_VERTICAL: return "onboard: detection rejected, target normal vertical";
    case TAVN_ONBOARD_NO_MISSION: return "onboard: no mission set";
    case TAVN_ONBOARD_PLAN_REJECTED: return "onboard: re-plan failed, the active plan kept";
    case TAVN_ONBOARD_PLAN_FALLBACK: return "onboard: OVS plan failed, PBVS plan accepted";
    case TAVN_ONBOARD_BUSY: return "onboard: a plan is in flight";
    case TAVN_ONBOARD_TRACKER_FAILED: return "onboard: tracker error (safe command)";
    case TAVN_ONBOARD_YAW_RATE_SATURATED: return "onboard: yaw-rate command clipped to the limits";
    default: return tavn_status_string(status);
    }
}

const char *tavn_onboard_mode_string(int mode)
{
    switch (mode) {
    case TAVN_ONBOARD_WAITING: return "waiting";
    case TAVN_ONBOARD_HOLD_START: return "hold_start";
    case TAVN_ONBOARD_MISSION: return "mission";
    case TAVN_ONBOARD_HOLD_GOAL: return "hold_goal";
    case TAVN_ONBOARD_SAFE: return "safe";
    default: return "unknown";
    }
}

int tavn_onboard_sizeof(void) { return (int)sizeof(tavn_onboard); }
int tavn_onboard_sizeof_stats(void) { return (int)sizeof(tavn_onboard_stats); }
int tavn_onboard_sizeof_plan_info(void) { return (int)sizeof(tavn_onboard_plan_info); }
int tavn_onboard_sizeof_yaw_rate(void) { return (int)sizeof(tavn_onboard_yaw_rate); }
