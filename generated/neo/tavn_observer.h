/* tavn_observer: disturbance observer (linear Kalman filter) for the NMPC tracker.
 *
 * State z = [p (3), v (3), d (3)], d = f_ext per unit mass (m/s^2), a random walk.
 * Per control period dt, with a_nom the controller model's nominal acceleration
 *
 *     a_nom = R(phi, theta, psi) (T e3 - T K_drag R^T v) + g,   K_drag = diag(K_D, K_D, 0),
 *
 * evaluated at the last measured attitude and velocity and the applied thrust T = u[3]:
 *
 *     p+ = p + dt v + dt^2/2 (a_nom + d),   v+ = v + dt (a_nom + d),   d+ = d.
 *
 * Process noise: white on v with density q_vel ((m/s)/sqrt(s)) and on d with density
 * q_force ((m/s^2)/sqrt(s)), i.e. per step Q = diag(0, q_vel^2 dt, q_force^2 dt) on each
 * axis.  Measurement: p and v with standard deviations r_pos, r_vel.  Covariance update
 * in Joseph form.  The three axes share no terms, so the filter is kept as three
 * independent 3-state filters (p_i, v_i, d_i).  After each update |d| is clamped to f_max.
 *
 * Use: init(params) once; reset(x_meas) at the first measurement; then every period
 * update(x_meas) -> estimate -> (controller) -> predict(u applied over the next period).
 *
 * C99, no allocation, no globals, no I/O.  Every call returns a status (0 = ok); on an
 * error the filter state is left exactly as it was.  Inputs are refused beyond
 * TAVN_INPUT_MAX (1e6) in magnitude; every call checks the init magic and that the stored
 * parameters and state are valid (a corrupted struct gives TAVN_OBSERVER_ERR_CORRUPT).
 */
#ifndef TAVN_OBSERVER_H
#define TAVN_OBSERVER_H

#define TAVN_OBSERVER_NZ 9 /* filter state: p, v, d */
#define TAVN_OBSERVER_NY 9 /* measurement vector layout: the 9-state [p, rpy, v] */
#define TAVN_OBSERVER_NU 4 /* u = [roll_cmd, pitch_cmd, yaw_rate_cmd, thrust_cmd] */

#include "tavn_status.h"

/* Status codes: the observer's own range of the shared table (tavn_status.h), so they
 * never collide with the tracker's and planner's; tavn_status_string names them too. */
#define TAVN_OBSERVER_OK 0
#define TAVN_OBSERVER_ERR_NULL TAVN_OBS_ERR_NULL                    /* -101: NULL argument */
#define TAVN_OBSERVER_ERR_NONFINITE TAVN_OBS_ERR_NONFINITE          /* -102: NaN or Inf input */
#define TAVN_OBSERVER_ERR_PARAMS TAVN_OBS_ERR_PARAMS                /* -103: params at init */
#define TAVN_OBSERVER_ERR_NOT_INITIALISED TAVN_OBS_ERR_NOT_INITIALIZED /* -104: no init/reset */
#define TAVN_OBSERVER_ERR_INPUT_RANGE TAVN_OBS_ERR_INPUT_RANGE      /* -106: |input| > 1e6 */
#define TAVN_OBSERVER_ERR_CORRUPT TAVN_OBS_ERR_CORRUPT              /* -107: stored state bad */
#define TAVN_OBSERVER_ERR_NUMERIC TAVN_OBS_NUMERIC /* 101: update would give a non-finite state */

typedef struct {
    double dt;             /* filter period (s), > 0 */
    double g;              /* gravity (m/s^2), > 0 */
    double drag_kd;        /* K_D of the controller model, >= 0 */
    double q_vel;          /* process noise density on v ((m/s)/sqrt(s)), >= 0 */
    double q_force;        /* random-walk density on d ((m/s^2)/sqrt(s)), >= 0 */
    double r_pos;          /* measurement std of p (m), > 0 */
    double r_vel;          /* measurement std of v (m/s), > 0 */
    double init_std_pos;   /* initial std of p (m), > 0 */
    double init_std_vel;   /* initial std of v (m/s), > 0 */
    double init_std_force; /* initial std of d (m/s^2), > 0 */
    double f_max;          /* clamp on |d| (m/s^2), >= DBL_MIN (a normal double > 0) */
} tavn_observer_params;

typedef struct {
    tavn_observer_params params;
    double z[TAVN_OBSERVER_NZ];  /* [p, v, d] */
    double P[3][3][3];           /* per axis i: covariance of (p_i, v_i, d_i) */
    double att[3];               /* last measured roll, pitch, yaw (rad) */
    double v_meas[3];            /* last measured velocity (m/s) */
    int initialised;             /* 1 after init, 2 after reset */
    int clamped;                 /* 1 if the last update clamped |d| to f_max */
    int magic;                   /* set by init: a struct of other bytes is refused */
} tavn_observer;

int tavn_observer_init(tavn_observer *obs, const tavn_observer_params *params);
/* Start from a measurement: p, v from x_meas, d = 0, covariance from the init stds. */
int tavn_observer_reset(tavn_observer *obs, const double x_meas[TAVN_OBSERVER_NY]);
/* Measurement update with p = x_meas[0..2], v = x_meas[6..8]; stores the attitude. */
int tavn_observer_update(tavn_observer *obs, const double x_meas[TAVN_OBSERVER_NY]);
/* Time update over one period dt with the command u applied over that period. */
int tavn_observer_predict(tavn_observer *obs, const double u[TAVN_OBSERVER_NU]);
/* The current estimate of f_ext per unit mass (m/s^2). */
int tavn_observer_force(const tavn_observer *obs, double f_ext[3]);
/* The whole filter state z = [p, v, d] and its 9x9 covariance (row-major, z order). */
int tavn_observer_state(const tavn_observer *obs, double z[TAVN_OBSERVER_NZ],
                        double cov[TAVN_OBSERVER_NZ * TAVN_OBSERVER_NZ]);
/* sizeof(tavn_observer), for hosts that allocate the struct as an opaque buffer. */
unsigned long tavn_observer_struct_size(void);
const char *tavn_observer_status_string(int status);

#endif /* TAVN_OBSERVER_H */
