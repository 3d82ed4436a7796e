/* tavn_onboard: the onboard flight loop of target-aware visual navigation as one
 * portable C99 library (no allocation, no OS calls, no I/O, no mutable globals; all
 * memory in the caller-owned struct tavn_onboard).
 *
 * It wires the generated solvers together: the disturbance observer, the RTI tracker
 * (references sampled from the active plan at t + k*TAVN_TRACKER_DT, yaw unwrapped next
 * to the estimate's continuous yaw), the eq. 3 goal pose from a camera detection, a
 * constant-velocity filter of the target, the OVS planner (warm start, one cold retry),
 * the PBVS plan as the fallback, online re-planning and the moving goal after t_f.
 *
 * Calls (see firmware_host/README.md for threads, rates and the latency budget):
 *   tavn_onboard_init(o)                         once; parameters from tavn_onboard_params.h
 *   tavn_onboard_set_mission(o, method, t_f, hz) the mission (before or after the state)
 *   tavn_onboard_set_state(o, t, x_est)          every new state estimate (ENU/FLU, 9-state)
 *   tavn_onboard_detection(o, t, p_T_C, q_C_T)   every camera detection of the target
 *   tavn_onboard_tick(o, t, u_out)               at the control rate: apply u_out
 *   tavn_onboard_plan_step(o, t)                 any rate, planning thread: plans when due
 *
 * Mode machine (tavn_onboard_mode; every transition is counted with its reason):
 *   WAITING    --first valid state (tick)------------------------> HOLD_START
 *   HOLD_START --a plan accepted (its first tick)-----------------> MISSION
 *   MISSION    --t past the active plan's end (t_start + t_f)-----> HOLD_GOAL
 *   HOLD_START, MISSION, HOLD_GOAL --state older than the timeout-> SAFE
 *   SAFE       --fresh state again-----------------------------> the mode before SAFE
 *   any mode   --set_mission (a new mission)---------------------> HOLD_START (WAITING
 *                                                                   without a state)
 * WAITING and SAFE command level attitude at the safe hover thrust; HOLD_START tracks
 * the hover at the first state's position and yaw; MISSION tracks the plan; HOLD_GOAL
 * tracks the plan's end or, after a re-planned mission, the goal moving with the
 * predicted target.  The tracker's start-up iterations (TAVN_ONBOARD_INIT_ITERATIONS
 * RTI iterations warm-started on the references) run at the first tick of HOLD_START,
 * of MISSION and after SAFE.
 *
 * Planning (tavn_onboard_plan_step = plan_begin + plan_solve + plan_end): a plan is due
 * after a detection while there is no plan yet, and at the re-plan rate (0 = plan once)
 * after a new detection while t_start + t_f - t >= TAVN_ONBOARD_REPLAN_MIN_REMAINING;
 * later detections refresh the moving goal only.  A plan becomes active at the first
 * tick after plan_end (plan_step) returns.  A failed first plan falls back to PBVS; a
 * failed re-plan is rejected and the active plan kept.
 *
 * Status: 0 success, > 0 an outcome (below, or a solver outcome of tavn_status.h),
 * < 0 an API error of tavn_status.h; tavn_onboard_status_string names every code.
 * tick writes a finite command inside the limits whenever u_out is not NULL, whatever
 * the status.
 */
#ifndef TAVN_ONBOARD_H
#define TAVN_ONBOARD_H

#include "tavn_config.h"
#include "tavn_status.h"
#include "tavn_tracker.h"
#include "tavn_planner.h"
#include "tavn_observer.h"

/* methods of set_mission */
#define TAVN_ONBOARD_OVS 0
#define TAVN_ONBOARD_PBVS 1

/* modes */
#define TAVN_ONBOARD_WAITING 0
#define TAVN_ONBOARD_HOLD_START 1
#define TAVN_ONBOARD_MISSION 2
#define TAVN_ONBOARD_HOLD_GOAL 3
#define TAVN_ONBOARD_SAFE 4
#define TAVN_ONBOARD_NMODES 5

/* reasons of a mode transition (stats.last_reason) */
#define TAVN_ONBOARD_R_NONE 0
#define TAVN_ONBOARD_R_FIRST_STATE 1     /* WAITING -> HOLD_START */
#define TAVN_ONBOARD_R_PLAN_ACCEPTED 2   /* HOLD_START -> MISSION */
#define TAVN_ONBOARD_R_ARRIVED 3         /* MISSION -> HOLD_GOAL */
#define TAVN_ONBOARD_R_STALE_STATE 4     /* -> SAFE */
#define TAVN_ONBOARD_R_STATE_RECOVERED 5 /* SAFE -> the mode before */
#define TAVN_ONBOARD_R_NEW_MISSION 6     /* set_mission -> HOLD_START / WAITING */
#define TAVN_ONBOARD_NREASONS 7

/* outcomes (> 0; distinct from the solver outcomes 1..8 of tavn_status.h) */
#define TAVN_ONBOARD_NO_STATE 20          /* tick/detection before any valid state: safe command */
#define TAVN_ONBOARD_STALE_STATE 21       /* tick: state older than the timeout: safe command */
#define TAVN_ONBOARD_TARGET_BEHIND 22     /* detection: target behind the camera (z <= 0): rejected */
#define TAVN_ONBOARD_TARGET_VERTICAL 23   /* detection: tag normal vertical, no facing: rejected */
#define TAVN_ONBOARD_NO_MISSION 24        /* plan_step: no mission set: nothing planned */
#define TAVN_ONBOARD_PLAN_REJECTED 25     /* plan_step: the re-plan failed: the active plan kept */
#define TAVN_ONBOARD_PLAN_FALLBACK 26     /* plan_step: the OVS plan failed: PBVS plan accepted */
#define TAVN_ONBOARD_BUSY 27              /* plan_begin while a plan is in flight */
#define TAVN_ONBOARD_TRACKER_FAILED 28    /* tick: tracker API error: safe command */
#define TAVN_ONBOARD_YAW_RATE_SATURATED 29 /* yaw_rate_command: the command was clipped to the limits */

/* plan_info.kind */
#define TAVN_ONBOARD_PLAN_NONE 0
#define TAVN_ONBOARD_PLAN_SOLVE 1       /* a (re-)plan was solved */
#define TAVN_ONBOARD_PLAN_GOAL 2        /* the moving goal refreshed, the plan kept */

/* The target filter: four independent channels (x, y, z of the tag centre, facing
 * yaw), each the state (value, rate) of the discrete white-noise-acceleration model
 * F = [1 dt; 0 1], Q = q [dt^3/3 dt^2/2; dt^2/2 dt]; the first detection sets the value
 * (variance R) and a zero rate (variance rate_prior^2); yaw innovations wrapped. */
typedef struct tavn_onboard_filter {
    double x[4][2];
    double P[4][2][2];
    double R[4];              /* default measurement variances */
    double q[4];              /* process noise intensities */
    double rate_var[4];       /* prior variances of the rates */
    double t;                 /* time of the last detection */
    int n;                    /* detections fused */
} tavn_onboard_filter;

/* The hover a plan's goal is held at: level (the paper's eq. 3), or with
 * onboard.wind_aware_goal the equilibrium attitude that holds the observer's f_ext at the
 * goal yaw (goal.py equilibrium_attitude); lever = Ry(pitch) Rx(roll) (p_CB + R_BC d_T^C),
 * the camera lever in the yaw frame, so the goal p = P - Rz(yaw) lever. */
typedef struct tavn_onboard_hover {
    double lever[3];
    double roll, pitch;       /* rad (0: level) */
    double u[TAVN_NU];        /* the command holding it: roll/k_roll, pitch/k_pitch, 0, T */
} tavn_onboard_hover;

/* A plan in flight time: nodes at t0 + T*j/N, x linear between nodes, u held; after
 * t0 + T either the hold of the last node (u = level hover) or the moving goal. */
typedef struct tavn_onboard_plan {
    double x[TAVN_PLANNER_N + 1][TAVN_NX];
    double u[TAVN_PLANNER_N][TAVN_NU];
    double t0, T;
    double after_t, after_P[3], after_v[3], after_facing, after_rate, after_yaw_shift;
    int has_after;
    tavn_onboard_hover hover; /* the goal's hover: the end node's hold and the moving goal */
    int method;               /* TAVN_ONBOARD_OVS or _PBVS (what the nodes are) */
    int seq;                  /* 1, 2, ... per published plan */
} tavn_onboard_plan;

/* The last plan_step that did work (kind != NONE), published by plan_end. */
typedef struct tavn_onboard_plan_info {
    double t;                 /* plan_begin time */
    double remaining;         /* t_start + t_f - t */
    double x0[TAVN_NX];       /* start state of the plan (the estimate) */
    double goal[TAVN_NX];     /* the eq. 3 goal for the target predicted at t_start + t_f */
    double target_final[3];   /* predicted target at t_start + t_f */
    double target_velocity[3];
    double target_mid[3];     /* predicted at t + remaining/2: the planner's target */
    double objective;
    int kind;                 /* TAVN_ONBOARD_PLAN_* */
    int first;                /* the mission's first plan */
    int solved, accepted, warm, cold_retry, fallback;
    int status;               /* planner status of the last solve (0 = success) */
    int iterations;           /* SQP iterations of the last solve */
    int seq;                  /* the published plan's seq (0: none published) */
    double f_ext[3];          /* the observer's f_ext the goal and the planner used (0: level) */
} tavn_onboard_plan_info;

/* The yaw-rate response compensator (onboard.yaw_rate): the vehicle's yaw rate answers a
 * held command u as the identified first order r' = (gain u - r)/tau; the command sent,
 * u_s = (r_hat + (1 - b)/(1 - a) (u - r_hat))/gain clipped to [u_min, u_max] with
 * a = exp(-dt/tau), b = exp(-dt/tau_closed), makes the rate follow the tracker's u as
 * r' = (u - r)/tau_closed (exactly, at the ticks, when the model is right and u_s is not
 * clipped).  r_hat is the model's rate, driven by the command actually sent; with
 * bandwidth > 0 a Luenberger observer on (yaw, rate) corrects it from the measured yaw
 * (both error poles at exp(-bandwidth dt)). */
typedef struct tavn_onboard_yaw_rate {
    double gain, tau, tau_closed, bandwidth, dt;   /* parameters */
    double u_min, u_max;                           /* limits of the sent command (rad/s) */
    double a, beta, boost, L1, L2;                 /* derived: exp(-dt/tau), tau (1 - a),
                                                    * (1 - b)/(1 - a), observer gains */
    double r_hat, psi_hat;                         /* the model's yaw rate and yaw */
    double u_track, u_sent;                        /* the last command in and out */
    int have_psi;                                  /* psi_hat set from a measurement */
    int saturated;                                 /* the last command was clipped */
    int n_commands, n_saturated;
    int magic;
} tavn_onboard_yaw_rate;

/* Counters (tavn_onboard_stats). */
typedef struct tavn_onboard_stats {
    int ticks;
    int mode_ticks[TAVN_ONBOARD_NMODES];
    int mode_entries[TAVN_ONBOARD_NMODES];
    int reason_counts[TAVN_ONBOARD_NREASONS];
    int transitions;
    int last_from, last_to, last_reason;
    int states, states_rejected;
    int detections, detections_rejected, detections_behind;
    int plans_due, plans_solved, plans_accepted, plans_rejected, plans_fallback;
    int goal_updates, warm_accepted, cold_retries;
    int tracker_nonzero, tracker_errors, observer_errors;
    int startups, startup_last_status;
    int last_tracker_status, last_qp_iterations;
    int plan_seq_active;
    int ticks_off_rate;       /* ticks more than half a period off 1/TAVN_ONBOARD_CONTROL_HZ */
} tavn_onboard_stats;

typedef struct tavn_onboard {
    tavn_tracker tracker;
    tavn_planner planner;
    tavn_observer observer;
    tavn_onboard_filter filter;
    tavn_onboard_plan plan[3];     /* triple buffer: active, published, in flight */
    tavn_onboard_plan_info info;       /* the last finished plan_step (plan_end) */
    tavn_onboard_plan_info work_info;  /* the plan in flight (plan_begin, plan_solve) */
    tavn_onboard_stats stats;
    double view[3];                /* desired view d_T^C */
    double c[3];                   /* p_CB + R_BC d_T^C (body) */
    double x_est[TAVN_NX];         /* last state, yaw continuous */
    double t_state;
    double t_last_tick;            /* time of the last tick (ticked: 1 after the first) */
    double t_f, replan_hz, t_start, next_replan;
    double hold[TAVN_NX];          /* HOLD_START reference */
    double x_ref0[TAVN_NX], u_ref0[TAVN_NU]; /* reference at the last tick */
    double f_ext[3];
    double u_last[TAVN_NU];
    int have_state, state_new, obs_ready, ticked;
    int method, mission;           /* mission: 1 after set_mission */
    int n_replan;
    int det_new;                   /* a detection since the last plan_begin */
    int active, ready, work;       /* plan buffer indices (-1: none) */
    int seq;
    int mode, mode_before_safe;
    int startup_due;
    tavn_onboard_yaw_rate yaw_rate; /* the compensator (used with onboard.yaw_rate) */
    int magic;
} tavn_onboard;

/* --- the entry points of the onboard contract ----------------------------------- */
int tavn_onboard_init(tavn_onboard *o);   /* parameters from the generated params header */
int tavn_onboard_set_mission(tavn_onboard *o, int method, double t_f, double replan_hz);
int tavn_onboard_set_state(tavn_onboard *o, double t, const double x_est[TAVN_NX]);
int tavn_onboard_detection(tavn_onboard *o, double t, const double p_T_C[3],
                           const double q_C_T[4]);
int tavn_onboard_plan_step(tavn_onboard *o, double t);
int tavn_onboard_tick(tavn_onboard *o, double t, double u_out[TAVN_NU]);
int tavn_onboard_mode(const tavn_onboard *o);

/* --- more ------------------------------------------------------------------------- */
/* A detection with its own standard deviations (x, y, z in m, facing yaw in rad; > 0);
 * NULL = the configured TAVN_ONBOARD_MEAS_STD. */
int tavn_onboard_detection_std(tavn_onboard *o, double t, const double p_T_C[3],
                               const double q_C_T[4], const double meas_std[4]);
/* The desired view d_T^C (m, z > 0) of the eq. 3 goal; default TAVN_ONBOARD_VIEW. */
int tavn_onboard_set_view(tavn_onboard *o, const double d_T_C[3]);
/* plan_step in three phases, for a runner with a planning thread (README): begin and
 * end are short and touch the shared inputs and the plan hand-over; solve runs alone.
 * plan_begin returns 0 with *due = 0 when nothing is due. */
int tavn_onboard_plan_begin(tavn_onboard *o, double t, int *due);
int tavn_onboard_plan_solve(tavn_onboard *o);
int tavn_onboard_plan_end(tavn_onboard *o);
/* Getters (any pointer may be NULL). */
int tavn_onboard_stats_get(const tavn_onboard *o, tavn_onboard_stats *s);
int tavn_onboard_plan_info_get(const tavn_onboard *o, tavn_onboard_plan_info *info);
/* Node k (0..N) of the newest plan (published or active): x, u (u untouched at N), t0, T. */
int tavn_onboard_plan_node(const tavn_onboard *o, int k, double *x, double *u, double *t0,
                           double *T);
/* The references of the last tick at stage 0, and the observer's f_ext (m/s^2). */
int tavn_onboard_last_reference(const tavn_onboard *o, double x_ref[TAVN_NX],
                                double u_ref[TAVN_NU], double f_ext[3]);
/* The filter's prediction of the target at t: position, velocity, facing yaw, yaw rate. */
int tavn_onboard_target(const tavn_onboard *o, double t, double P[3], double v[3],
                        double *facing, double *yaw_rate);
/* The eq. 3 goal 9-state (level, moving with the target) for a target P, v, facing,
 * yaw rate: p = P - Rz(psi) c, psi = wrap(facing + pi). */
int tavn_onboard_goal(const tavn_onboard *o, const double P[3], const double v[3],
                      double facing, double yaw_rate, double goal[TAVN_NX]);
/* The equilibrium attitude (roll, pitch in rad, thrust T in m/s^2) of eq. 2 that keeps
 * v' = 0 at velocity v against f_ext (world, m/s^2) at yaw: TAVN_ERR_ARGUMENT when
 * f_ext_z >= g (no upward thrust holds it); any output pointer may be NULL. */
int tavn_onboard_equilibrium(const double f_ext[3], double yaw, const double v[3],
                             double *roll, double *pitch, double *thrust);
/* The wind-aware eq. 3 goal: as tavn_onboard_goal at the equilibrium attitude holding
 * f_ext, and the command holding it (u_goal may be NULL); TAVN_ERR_ARGUMENT with the
 * level goal and hover when f_ext cannot be held within the limits. */
int tavn_onboard_goal_wind(const tavn_onboard *o, const double P[3], const double v[3],
                           double facing, double yaw_rate, const double f_ext[3],
                           double goal[TAVN_NX], double u_goal[TAVN_NU]);
/* The target the tracker's perception-aware term uses (set at every tick from the
 * filter's prediction when the tracker has the term): TAVN_ERR_ARGUMENT when none. */
int tavn_onboard_image_target(const tavn_onboard *o, double target[3]);
/* The references the tracker gets at time t: X (N+1 rows), U (N rows), from the active
 * plan, yaw shifted next to the estimate's continuous yaw. */
int tavn_onboard_references(const tavn_onboard *o, double t,
                            double X[TAVN_TRACKER_N + 1][TAVN_NX],
                            double U[TAVN_TRACKER_N][TAVN_NU]);
/* The yaw-rate response compensator, on its own (the core runs one from the config's
 * onboard.yaw_rate at every tick when configured).  init: TAVN_ERR_NULL, or
 * TAVN_ERR_ARGUMENT for a parameter that is not finite and in range (gain, tau,
 * tau_closed, dt in (0, 1e3], bandwidth in [0, 1e4], u_min < 0 < u_max) and c left not
 * initialised.  command: the command to send for the tracker's u_track; psi_meas the
 * measured continuous yaw (rad; used with bandwidth > 0 and have_meas = 1); advances the
 * model by dt with the command sent.  TAVN_ERR_NONFINITE_INPUT / TAVN_ERR_INPUT_RANGE for
 * a non-finite u_track or psi_meas or one beyond TAVN_INPUT_MAX (a bad u_track: *u_sent =
 * the model's present rate r_hat/gain, clipped; a bad psi_meas: no correction; the model
 * is advanced with what is sent), TAVN_ERR_NOT_INITIALIZED, TAVN_ERR_NULL; *u_sent is always finite and
 * within [u_min, u_max] when u_sent is not NULL.  Status TAVN_ONBOARD_YAW_RATE_SATURATED
 * (> 0) when the command was clipped. */
int tavn_onboard_yaw_rate_init(tavn_onboard_yaw_rate *c, double gain, double tau,
                               double tau_closed, double bandwidth, double dt, double u_min,
                               double u_max);
int tavn_onboard_yaw_rate_command(tavn_onboard_yaw_rate *c, double u_track, double psi_meas,
                                  int have_meas, double *u_sent);
/* The core's compensator state (TAVN_ERR_ARGUMENT when the config has no onboard.yaw_rate);
 * any output pointer may be NULL. */
int tavn_onboard_yaw_rate_get(const tavn_onboard *o, tavn_onboard_yaw_rate *c);
/* The level safe command (0, 0, 0, TAVN_ONBOARD_SAFE_THRUST) within the limits. */
void tavn_onboard_safe_command(double u_out[TAVN_NU]);
const char *tavn_onboard_status_string(int status);
const char *tavn_onboard_mode_string(int mode);
int tavn_onboard_sizeof(void);
int tavn_onboard_sizeof_stats(void);
int tavn_onboard_sizeof_plan_info(void);
int tavn_onboard_sizeof_yaw_rate(void);

#endif
