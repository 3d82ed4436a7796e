/* tavn_observer: disturbance observer (linear Kalman filter); see tavn_observer.h. */
#include "tavn_observer.h"

#include <float.h>
#include <math.h>

static int tavn_obs_all_finite(const double *a, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(a[i])) {
            return 0;
        }
    }
    return 1;
}

#define TAVN_OBS_MAGIC 0x6f627376

/* 1 when every |a[i]| <= TAVN_INPUT_MAX (a[] finite). */
static int tavn_obs_in_range(const double *a, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (fabs(a[i]) > TAVN_INPUT_MAX) {
            return 0;
        }
    }
    return 1;
}

static int tavn_obs_params_ok(const tavn_observer_params *p);

/* The struct was set up by init (magic), has reached init (need 1) or reset (need 2),
 * and its stored parameters and state are valid. */
static int tavn_obs_check(const tavn_observer *obs, int need)
{
    if (obs->magic != TAVN_OBS_MAGIC || obs->initialised < need) {
        return TAVN_OBSERVER_ERR_NOT_INITIALISED;
    }
    if (obs->initialised > 2 || !tavn_obs_params_ok(&obs->params) ||
        !tavn_obs_all_finite(obs->z, TAVN_OBSERVER_NZ) ||
        !tavn_obs_all_finite(&obs->P[0][0][0], 27) || !tavn_obs_all_finite(obs->att, 3) ||
        !tavn_obs_all_finite(obs->v_meas, 3)) {
        return TAVN_OBSERVER_ERR_CORRUPT;
    }
    return TAVN_OBSERVER_OK;
}

static int tavn_obs_pos(double x) { return isfinite(x) && x > 0.0; }
static int tavn_obs_nonneg(double x) { return isfinite(x) && x >= 0.0; }

/* |v| of a 3-vector, its squares scaled so they neither underflow nor overflow (a plain
 * sum of squares loses the clamp's precision below ~1e-154: |f_ext| then above f_max) */
static double tavn_obs_norm3(const double *v)
{
    double m = 0.0, s = 0.0;
    int i;
    for (i = 0; i < 3; ++i) {
        if (fabs(v[i]) > m) {
            m = fabs(v[i]);
        }
    }
    if (!(m > 0.0) || !isfinite(m)) {
        return m;
    }
    for (i = 0; i < 3; ++i) {
        s += (v[i] / m) * (v[i] / m);
    }
    return m * sqrt(s);
}

static int tavn_obs_params_ok(const tavn_observer_params *p)
{
    return tavn_obs_pos(p->dt) && tavn_obs_pos(p->g) && tavn_obs_nonneg(p->drag_kd) &&
           tavn_obs_nonneg(p->q_vel) && tavn_obs_nonneg(p->q_force) && tavn_obs_pos(p->r_pos) &&
           tavn_obs_pos(p->r_vel) && tavn_obs_pos(p->init_std_pos) &&
           tavn_obs_pos(p->init_std_vel) && tavn_obs_pos(p->init_std_force) &&
           tavn_obs_pos(p->f_max) && p->f_max >= DBL_MIN;
}

int tavn_observer_init(tavn_observer *obs, const tavn_observer_params *params)
{
    int i, a, b;
    if (obs == 0 || params == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if (!tavn_obs_params_ok(params)) {
        return TAVN_OBSERVER_ERR_PARAMS;
    }
    obs->params = *params;
    for (i = 0; i < TAVN_OBSERVER_NZ; ++i) {
        obs->z[i] = 0.0;
    }
    for (i = 0; i < 3; ++i) {
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                obs->P[i][a][b] = 0.0;
            }
        }
        obs->att[i] = 0.0;
        obs->v_meas[i] = 0.0;
    }
    obs->initialised = 1;
    obs->clamped = 0;
    obs->magic = TAVN_OBS_MAGIC;
    return TAVN_OBSERVER_OK;
}

int tavn_observer_reset(tavn_observer *obs, const double x_meas[TAVN_OBSERVER_NY])
{
    int st;
    int i, a, b;
    const tavn_observer_params *p;
    if (obs == 0 || x_meas == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if ((st = tavn_obs_check(obs, 1)) != TAVN_OBSERVER_OK) {
        return st;
    }
    if (!tavn_obs_all_finite(x_meas, TAVN_OBSERVER_NY)) {
        return TAVN_OBSERVER_ERR_NONFINITE;
    }
    if (!tavn_obs_in_range(x_meas, TAVN_OBSERVER_NY)) {
        return TAVN_OBSERVER_ERR_INPUT_RANGE;
    }
    p = &obs->params;
    for (i = 0; i < 3; ++i) {
        obs->z[i] = x_meas[i];
        obs->z[3 + i] = x_meas[6 + i];
        obs->z[6 + i] = 0.0;
        obs->att[i] = x_meas[3 + i];
        obs->v_meas[i] = x_meas[6 + i];
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                obs->P[i][a][b] = 0.0;
            }
        }
        obs->P[i][0][0] = p->init_std_pos * p->init_std_pos;
        obs->P[i][1][1] = p->init_std_vel * p->init_std_vel;
        obs->P[i][2][2] = p->init_std_force * p->init_std_force;
    }
    obs->initialised = 2;
    obs->clamped = 0;
    return TAVN_OBSERVER_OK;
}

int tavn_observer_update(tavn_observer *obs, const double x_meas[TAVN_OBSERVER_NY])
{
    int st;
    double z[TAVN_OBSERVER_NZ];
    double P[3][3][3];
    double fn;
    int i, a, b, c;
    int clamped = 0;
    const tavn_observer_params *p;
    if (obs == 0 || x_meas == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if ((st = tavn_obs_check(obs, 2)) != TAVN_OBSERVER_OK) {
        return st;
    }
    if (!tavn_obs_all_finite(x_meas, TAVN_OBSERVER_NY)) {
        return TAVN_OBSERVER_ERR_NONFINITE;
    }
    if (!tavn_obs_in_range(x_meas, TAVN_OBSERVER_NY)) {
        return TAVN_OBSERVER_ERR_INPUT_RANGE;
    }
    p = &obs->params;
    for (i = 0; i < 3; ++i) {
        double(*Pi)[3] = obs->P[i];
        double S00 = Pi[0][0] + p->r_pos * p->r_pos;
        double S01 = Pi[0][1];
        double S10 = Pi[1][0];
        double S11 = Pi[1][1] + p->r_vel * p->r_vel;
        double det = S00 * S11 - S01 * S10;
        double Si00, Si01, Si10, Si11;
        double K[3][2];
        double IKH[3][3];
        double T[3][3];
        double e0 = x_meas[i] - obs->z[i];
        double e1 = x_meas[6 + i] - obs->z[3 + i];
        if (!(isfinite(det) && det > 0.0)) {
            return TAVN_OBSERVER_ERR_NUMERIC;
        }
        Si00 = S11 / det;
        Si01 = -S01 / det;
        Si10 = -S10 / det;
        Si11 = S00 / det;
        /* K = P H^T S^-1, with P H^T the first two columns of P. */
        for (a = 0; a < 3; ++a) {
            K[a][0] = Pi[a][0] * Si00 + Pi[a][1] * Si10;
            K[a][1] = Pi[a][0] * Si01 + Pi[a][1] * Si11;
        }
        z[i] = obs->z[i] + K[0][0] * e0 + K[0][1] * e1;
        z[3 + i] = obs->z[3 + i] + K[1][0] * e0 + K[1][1] * e1;
        z[6 + i] = obs->z[6 + i] + K[2][0] * e0 + K[2][1] * e1;
        /* Joseph form: P+ = (I - K H) P (I - K H)^T + K R K^T. */
        for (a = 0; a < 3; ++a) {
            IKH[a][0] = (a == 0 ? 1.0 : 0.0) - K[a][0];
            IKH[a][1] = (a == 1 ? 1.0 : 0.0) - K[a][1];
            IKH[a][2] = (a == 2 ? 1.0 : 0.0);
        }
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) {
                    s += IKH[a][c] * Pi[c][b];
                }
                T[a][b] = s;
            }
        }
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) {
                    s += T[a][c] * IKH[b][c];
                }
                s += K[a][0] * (p->r_pos * p->r_pos) * K[b][0] +
                     K[a][1] * (p->r_vel * p->r_vel) * K[b][1];
                P[i][a][b] = s;
            }
        }
    }
    fn = tavn_obs_norm3(&z[6]);
    if (fn > p->f_max) {
        double s = p->f_max / fn;
        for (i = 0; i < 3; ++i) {
            z[6 + i] *= s;
        }
        clamped = 1;
    }
    if (!tavn_obs_all_finite(z, TAVN_OBSERVER_NZ) || !tavn_obs_all_finite(&P[0][0][0], 27)) {
        return TAVN_OBSERVER_ERR_NUMERIC;
    }
    for (i = 0; i < TAVN_OBSERVER_NZ; ++i) {
        obs->z[i] = z[i];
    }
    for (i = 0; i < 3; ++i) {
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                obs->P[i][a][b] = P[i][a][b];
            }
        }
        obs->att[i] = x_meas[3 + i];
        obs->v_meas[i] = x_meas[6 + i];
    }
    obs->clamped = clamped;
    return TAVN_OBSERVER_OK;
}

int tavn_observer_predict(tavn_observer *obs, const double u[TAVN_OBSERVER_NU])
{
    int st;
    double z[TAVN_OBSERVER_NZ];
    double P[3][3][3];
    double acc[3];
    double R[3][3];
    double vb[3];
    double fb[3];
    double cr, sr, cp, sp, cy, sy, T, dt, h2, qv, qf;
    int i, a, b, c;
    const tavn_observer_params *p;
    if (obs == 0 || u == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if ((st = tavn_obs_check(obs, 2)) != TAVN_OBSERVER_OK) {
        return st;
    }
    if (!tavn_obs_all_finite(u, TAVN_OBSERVER_NU)) {
        return TAVN_OBSERVER_ERR_NONFINITE;
    }
    if (!tavn_obs_in_range(u, TAVN_OBSERVER_NU)) {
        return TAVN_OBSERVER_ERR_INPUT_RANGE;
    }
    p = &obs->params;
    dt = p->dt;
    h2 = 0.5 * dt * dt;
    T = u[3];
    cr = cos(obs->att[0]);
    sr = sin(obs->att[0]);
    cp = cos(obs->att[1]);
    sp = sin(obs->att[1]);
    cy = cos(obs->att[2]);
    sy = sin(obs->att[2]);
    /* R = Rz(yaw) Ry(pitch) Rx(roll), body (FLU) to world (ENU). */
    R[0][0] = cy * cp;
    R[0][1] = cy * sp * sr - sy * cr;
    R[0][2] = cy * sp * cr + sy * sr;
    R[1][0] = sy * cp;
    R[1][1] = sy * sp * sr + cy * cr;
    R[1][2] = sy * sp * cr - cy * sr;
    R[2][0] = -sp;
    R[2][1] = cp * sr;
    R[2][2] = cp * cr;
    for (a = 0; a < 3; ++a) {
        vb[a] = R[0][a] * obs->v_meas[0] + R[1][a] * obs->v_meas[1] + R[2][a] * obs->v_meas[2];
    }
    /* body specific force: T e3 - T K_drag R^T v */
    fb[0] = -T * p->drag_kd * vb[0];
    fb[1] = -T * p->drag_kd * vb[1];
    fb[2] = T;
    for (a = 0; a < 3; ++a) {
        acc[a] = R[a][0] * fb[0] + R[a][1] * fb[1] + R[a][2] * fb[2];
    }
    acc[2] -= p->g;
    qv = p->q_vel * p->q_vel * dt;
    qf = p->q_force * p->q_force * dt;
    for (i = 0; i < 3; ++i) {
        const double F[3][3] = {{1.0, dt, h2}, {0.0, 1.0, dt}, {0.0, 0.0, 1.0}};
        double FP[3][3];
        double pi = obs->z[i], vi = obs->z[3 + i], di = obs->z[6 + i];
        z[i] = pi + dt * vi + h2 * (acc[i] + di);
        z[3 + i] = vi + dt * (acc[i] + di);
        z[6 + i] = di;
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) {
                    s += F[a][c] * obs->P[i][c][b];
                }
                FP[a][b] = s;
            }
        }
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) {
                    s += FP[a][c] * F[b][c];
                }
                P[i][a][b] = s;
            }
        }
        P[i][1][1] += qv;
        P[i][2][2] += qf;
    }
    if (!tavn_obs_all_finite(z, TAVN_OBSERVER_NZ) || !tavn_obs_all_finite(&P[0][0][0], 27)) {
        return TAVN_OBSERVER_ERR_NUMERIC;
    }
    for (i = 0; i < TAVN_OBSERVER_NZ; ++i) {
        obs->z[i] = z[i];
    }
    for (i = 0; i < 3; ++i) {
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                obs->P[i][a][b] = P[i][a][b];
            }
        }
    }
    return TAVN_OBSERVER_OK;
}

int tavn_observer_force(const tavn_observer *obs, double f_ext[3])
{
    int st;
    int i;
    if (obs == 0 || f_ext == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if ((st = tavn_obs_check(obs, 2)) != TAVN_OBSERVER_OK) {
        return st;
    }
    for (i = 0; i < 3; ++i) {
        f_ext[i] = obs->z[6 + i];
    }
    return TAVN_OBSERVER_OK;
}

int tavn_observer_state(const tavn_observer *obs, double z[TAVN_OBSERVER_NZ],
                        double cov[TAVN_OBSERVER_NZ * TAVN_OBSERVER_NZ])
{
    int st;
    int i, a, b;
    if (obs == 0 || z == 0 || cov == 0) {
        return TAVN_OBSERVER_ERR_NULL;
    }
    if ((st = tavn_obs_check(obs, 2)) != TAVN_OBSERVER_OK) {
        return st;
    }
    for (i = 0; i < TAVN_OBSERVER_NZ; ++i) {
        z[i] = obs->z[i];
    }
    for (i = 0; i < TAVN_OBSERVER_NZ * TAVN_OBSERVER_NZ; ++i) {
        cov[i] = 0.0;
    }
    /* z order is [p_x p_y p_z v_x v_y v_z d_x d_y d_z]: block a, axis i -> index 3a + i. */
    for (i = 0; i < 3; ++i) {
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) {
                cov[(3 * a + i) * TAVN_OBSERVER_NZ + (3 * b + i)] = obs->P[i][a][b];
            }
        }
    }
    return TAVN_OBSERVER_OK;
}

unsigned long tavn_observer_struct_size(void) { return (unsigned long)sizeof(tavn_observer); }

const char *tavn_observer_status_string(int status)
{
    switch (status) {
    case TAVN_OBSERVER_OK:
        return "ok";
    case TAVN_OBSERVER_ERR_NULL:
        return "NULL pointer argument";
    case TAVN_OBSERVER_ERR_NONFINITE:
        return "non-finite input (NaN or Inf); state unchanged";
    case TAVN_OBSERVER_ERR_PARAMS:
        return "observer params out of range (dt, g, r_*, init_std_*, f_max > 0, f_max >= "
               "DBL_MIN; drag_kd, q_* >= 0)";
    case TAVN_OBSERVER_ERR_NOT_INITIALISED:
        return "observer not initialised (call init, then reset)";
    case TAVN_OBSERVER_ERR_NUMERIC:
        return "update would give a non-finite state; state unchanged";
    case TAVN_OBSERVER_ERR_INPUT_RANGE:
        return "input out of range (magnitude above TAVN_INPUT_MAX); state unchanged";
    case TAVN_OBSERVER_ERR_CORRUPT:
        return "observer struct corrupted (stored parameters or state invalid)";
    default:
        return "unknown observer status";
    }
}
