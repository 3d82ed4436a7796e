/* Status codes shared by every tavn_ solver: 0 is success, solve outcomes are
 * positive, API errors are negative. Each code has a string (tavn_status_string). */
#ifndef TAVN_STATUS_H
#define TAVN_STATUS_H

#define TAVN_OK 0
/* solve outcomes */
#define TAVN_QP_MAX_ITER 1        /* active-set limit hit; projected, re-simulated iterate used */
#define TAVN_QP_SINGULAR 2        /* reduced Hessian not positive definite */
#define TAVN_QP_TERMINAL_SINGULAR 3 /* terminal constraint unreachable with the free controls */
#define TAVN_NONFINITE_RESULT 4   /* a computed quantity was NaN or Inf */
#define TAVN_MODEL_ERROR 5        /* a generated model function reported an error */
#define TAVN_PLANNER_TARGET_LOST 6 /* planner: the solution puts the target behind the camera */
#define TAVN_PLANNER_LINESEARCH 7 /* planner: no step decreases the merit function */
#define TAVN_PLANNER_MAX_ITER_REACHED 8 /* planner: SQP iteration limit */
#define TAVN_PLANNER_CUT_SHORT 9  /* planner: budget spent; the best feasible iterate is stored */
#define TAVN_PLANNER_CUT_SHORT_FALLBACK 10 /* planner: budget spent before a feasible iterate; PBVS stored */
#define TAVN_PLANNER_STATE_VIOLATION 11 /* planner: converged, a soft state constraint violated beyond its tolerance */
#define TAVN_TRACKER_STATE_VIOLATION 12 /* tracker: the new plan violates a soft state constraint beyond its tolerance (u0 applied) */
/* API errors */
#define TAVN_ERR_NULL (-1)        /* NULL pointer argument */
#define TAVN_ERR_RANGE (-2)       /* stage index out of range */
#define TAVN_ERR_NONFINITE_INPUT (-3) /* NaN or Inf in an input */
#define TAVN_ERR_NOT_INITIALIZED (-4) /* struct not initialised by its _init function */
#define TAVN_ERR_ARGUMENT (-5)    /* invalid argument (size, option) */
#define TAVN_ERR_INPUT_RANGE (-6) /* input magnitude beyond TAVN_INPUT_MAX */
#define TAVN_ERR_TARGET_BEHIND (-7) /* planner: target behind the camera at the start or goal */
#define TAVN_ERR_CORRUPT (-20)    /* magic intact but an internal count or index out of range */
/* The disturbance observer (tavn_observer) has its own range, so that a code names the
 * solver it came from: 101 is its outcome, -101 .. -107 its API errors. */
#define TAVN_OBS_NUMERIC 101              /* observer: update would give a non-finite state */
#define TAVN_OBS_ERR_NULL (-101)          /* observer: NULL pointer argument */
#define TAVN_OBS_ERR_NONFINITE (-102)     /* observer: NaN or Inf input */
#define TAVN_OBS_ERR_PARAMS (-103)        /* observer: params out of range at init */
#define TAVN_OBS_ERR_NOT_INITIALIZED (-104) /* observer: init/reset not done (or no magic) */
#define TAVN_OBS_ERR_INPUT_RANGE (-106)   /* observer: input magnitude above TAVN_INPUT_MAX */
#define TAVN_OBS_ERR_CORRUPT (-107)       /* observer: magic intact, stored state invalid */

#define TAVN_INPUT_MAX 1e6

const char *tavn_status_string(int status);

#endif
