/* What the runner accepts from MAVLink: the autopilot's HEARTBEAT (mode, armed), its
 * state estimate (ODOMETRY, or ATTITUDE_QUATERNION + LOCAL_POSITION_NED) converted from
 * NED/FRD to the 9-state in ENU/FLU, and the camera process's LANDING_TARGET converted
 * into the camera optical frame.  Each frame that runner_parse handed on is checked
 * here (system id, time stamps, finite and physical fields); a bad one is dropped and
 * counted by reason in the same runner_link_stats.  No allocation, no I/O. */
#ifndef RUNNER_INPUTS_H
#define RUNNER_INPUTS_H

#include <stdint.h>

#include "runner_parse.h"

#define RUNNER_AUTOPILOT_PX4 0
#define RUNNER_AUTOPILOT_ARDUPILOT 1

/* limits of "absurd" (see PROTOCOL.md) */
#define RUNNER_POS_MAX 1.0e4        /* m, |position component| */
#define RUNNER_VEL_MAX 100.0        /* m/s, |velocity component| */
#define RUNNER_QNORM_TOL 0.1        /* | |q| - 1 | */
#define RUNNER_TARGET_DIST_MIN 0.05 /* m */
#define RUNNER_TARGET_DIST_MAX 1000.0
#define RUNNER_CLOCK_DRIFT 1e-4     /* s/s the time offset estimate may creep up */

typedef struct {
    /* settings (fill before use) */
    uint8_t sysid;          /* the vehicle's system id: autopilot and camera */
    uint8_t autopilot_compid; /* HEARTBEAT and state from this component (0 = any) */
    int autopilot;          /* RUNNER_AUTOPILOT_* */
    int lockstep;           /* 1: the runner's clock is the state's time stamp */
    double state_timeout;   /* s: older state / detection is stale */
    double p_cb[3], R_bc[9];/* camera mount in the body (FLU), R_BC row-major */
    runner_link_stats *st;  /* where drops are counted */
    double now;             /* the runner's clock (s) when the scanned bytes arrived */

    /* results: *_new set when a new item arrived (the caller clears them) */
    int hb_new, have_hb;
    int offboard, armed;    /* from the last autopilot HEARTBEAT */
    uint32_t custom_mode;
    uint8_t base_mode, autopilot_type;
    double t_hb;            /* runner clock of the last HEARTBEAT */

    int state_new;
    double t_state;         /* runner clock of the state (lockstep: its time stamp) */
    double x[9];            /* px py pz roll pitch yaw vx vy vz, ENU/FLU, yaw in (-pi, pi] */
    uint64_t state_us;      /* time stamp of the last accepted state (us) */
    int have_state_us, used_odometry;

    int det_new;
    double t_det, p_T_C[3], q_C_T[4];
    uint64_t det_us;
    int have_det_us;

    /* ATTITUDE_QUATERNION waiting for its LOCAL_POSITION_NED */
    int have_att;
    uint32_t att_ms;
    double att_q_enu_flu[4];
    uint32_t pos_ms;
    int have_pos_ms;

    /* autopilot clock -> runner clock: offset = min over states of (now - t_msg) */
    int have_offset;
    double offset, offset_now;
    double state_rx_now;    /* runner clock when the last state was accepted */
    int time_rejects;       /* time-rejected states in a row */
    uint64_t resyncs;       /* clock mappings restarted */

    uint64_t ignored;       /* well-formed, from us-relevant senders, but not used */
    uint64_t hb_count, state_count, det_count;   /* accepted HEARTBEATs, states, detections */
} runner_inputs;

void runner_inputs_init(runner_inputs *in);
/* runner_frame_fn: check and take one frame (ctx is the runner_inputs) */
void runner_inputs_frame(void *ctx, const mavlink_message_t *msg);

#endif
