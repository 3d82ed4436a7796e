/* MAVLink inputs: see runner_inputs.h and PROTOCOL.md.
 *
 * Time stamps.  Lockstep: the state's time stamp is the runner's clock.  Wall clock:
 * the autopilot's clock is mapped to the runner's by offset = min(now - t_msg) over the
 * accepted states (the least-delayed message), allowed to creep up by
 * RUNNER_CLOCK_DRIFT s/s; a state is stale when it arrives more than the state timeout
 * after that, out of order when not after the last one, and a time jump (absurd) when
 * it advances more than the runner's clock plus the timeout.  RUNNER_RESYNC time-rejected
 * states in a row (an autopilot reboot, a clock step) restart the mapping. */
#include <math.h>
#include <string.h>

#include "runner_frames.h"
#include "runner_inputs.h"

#define RUNNER_RESYNC 20
#define PAIR_MAX_MS 100          /* ATTITUDE_QUATERNION within this of LOCAL_POSITION_NED */
#define PX4_MAIN_MODE_OFFBOARD 6
#define ARDUCOPTER_GUIDED 4
#define ARDUCOPTER_GUIDED_NOGPS 20

void runner_inputs_init(runner_inputs *in)
{
    runner_link_stats *st = in->st;
    uint8_t sysid = in->sysid, compid = in->autopilot_compid;
    int autopilot = in->autopilot, lockstep = in->lockstep;
    double timeout = in->state_timeout, p_cb[3], R_bc[9];
    memcpy(p_cb, in->p_cb, sizeof p_cb);
    memcpy(R_bc, in->R_bc, sizeof R_bc);
    memset(in, 0, sizeof *in);
    in->st = st;
    in->sysid = sysid;
    in->autopilot_compid = compid;
    in->autopilot = autopilot;
    in->lockstep = lockstep;
    in->state_timeout = timeout;
    memcpy(in->p_cb, p_cb, sizeof p_cb);
    memcpy(in->R_bc, R_bc, sizeof R_bc);
}

static void drop(runner_inputs *in, int reason)
{
    if (in->st != NULL)
        in->st->drops[reason]++;
}

static int all_finite(const float *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static int q_ok(const float q[4])
{
    double n = sqrt((double)q[0] * q[0] + (double)q[1] * q[1] + (double)q[2] * q[2]
                    + (double)q[3] * q[3]);
    return fabs(n - 1.0) <= RUNNER_QNORM_TOL;
}

static void heartbeat(runner_inputs *in, const mavlink_message_t *msg)
{
    mavlink_heartbeat_t hb;
    mavlink_msg_heartbeat_decode(msg, &hb);
    if (in->autopilot_compid != 0 && msg->compid != in->autopilot_compid) {
        in->ignored++;           /* another component of the vehicle (the camera...) */
        return;
    }
    if (hb.autopilot == MAV_AUTOPILOT_INVALID || hb.type == MAV_TYPE_GCS) {
        in->ignored++;
        return;
    }
    if ((in->autopilot == RUNNER_AUTOPILOT_PX4 && hb.autopilot != MAV_AUTOPILOT_PX4)
        || (in->autopilot == RUNNER_AUTOPILOT_ARDUPILOT
            && hb.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA)) {
        drop(in, RUNNER_DROP_UNSUPPORTED);
        return;
    }
    in->custom_mode = hb.custom_mode;
    in->base_mode = hb.base_mode;
    in->autopilot_type = hb.autopilot;
    in->armed = (hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) != 0;
    if (!(hb.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED))
        in->offboard = 0;
    else if (in->autopilot == RUNNER_AUTOPILOT_PX4)
        in->offboard = ((hb.custom_mode >> 16) & 0xFF) == PX4_MAIN_MODE_OFFBOARD;
    else
        in->offboard = hb.custom_mode == ARDUCOPTER_GUIDED
                       || hb.custom_mode == ARDUCOPTER_GUIDED_NOGPS;
    in->have_hb = in->hb_new = 1;
    in->hb_count++;
    in->t_hb = in->now;
}

/* the time checks of a state stamped us; 1 with *t (runner clock) when accepted */
static int state_time(runner_inputs *in, uint64_t us, double *t)
{
    double t_msg = (double)us * 1e-6;
    int reason = -1;
    if (in->have_state_us && us <= in->state_us) {
        reason = RUNNER_DROP_OUT_OF_ORDER;
    } else if (!in->lockstep && in->have_offset) {
        double d_msg = t_msg - (double)in->state_us * 1e-6;
        double d_now = in->now - in->state_rx_now;
        double floor_off = in->offset + RUNNER_CLOCK_DRIFT * (in->now - in->offset_now);
        if (d_msg > d_now + in->state_timeout)
            reason = RUNNER_DROP_ABSURD;                 /* jumped ahead of our clock */
        else if ((in->now - t_msg) - floor_off > in->state_timeout)
            reason = RUNNER_DROP_STALE;
    }
    if (reason >= 0 && ++in->time_rejects < RUNNER_RESYNC) {
        drop(in, reason);
        return 0;
    }
    if (reason >= 0) {           /* a clock step: restart the mapping with this state */
        in->have_offset = 0;
        in->have_state_us = 0;
        in->resyncs++;
    }
    in->time_rejects = 0;
    if (in->lockstep) {
        *t = t_msg;
    } else {
        double off = in->now - t_msg;
        if (!in->have_offset) {
            in->offset = off;
            in->have_offset = 1;
        } else {
            double floor_off = in->offset + RUNNER_CLOCK_DRIFT * (in->now - in->offset_now);
            in->offset = off < floor_off ? off : floor_off;
        }
        in->offset_now = in->now;
        *t = t_msg + in->offset;
        if (*t > in->now)
            *t = in->now;
    }
    in->state_us = us;
    in->state_rx_now = in->now;
    in->have_state_us = 1;
    return 1;
}

/* the 9-state from position / velocity in NED and q_NED_FRD */
static void make_state(runner_inputs *in, double t, const double p_ned[3],
                       const double v_ned[3], const double q_ned_frd[4])
{
    double q[4], R[9], rpy[3], p[3], v[3];
    runner_q_ned_frd_to_enu_flu(q_ned_frd, q);
    runner_q_to_R(q, R);
    runner_euler_from_R(R, rpy);
    runner_enu_ned(p_ned, p);
    runner_enu_ned(v_ned, v);
    in->x[0] = p[0]; in->x[1] = p[1]; in->x[2] = p[2];
    in->x[3] = rpy[0]; in->x[4] = rpy[1]; in->x[5] = rpy[2];
    in->x[6] = v[0]; in->x[7] = v[1]; in->x[8] = v[2];
    in->t_state = t;
    in->state_new = 1;
    in->state_count++;
}

static int vec_absurd(const double *v, int n, double lim)
{
    int i;
    for (i = 0; i < n; ++i)
        if (fabs(v[i]) > lim)
            return 1;
    return 0;
}

static void odometry(runner_inputs *in, const mavlink_message_t *msg)
{
    mavlink_odometry_t od;
    float f[10];
    double p[3], v[3], q[4], t;
    mavlink_msg_odometry_decode(msg, &od);
    if (in->autopilot_compid != 0 && msg->compid != in->autopilot_compid) {
        in->ignored++;            /* e.g. a vision system feeding the autopilot */
        return;
    }
    if (od.frame_id != MAV_FRAME_LOCAL_NED
        || (od.child_frame_id != MAV_FRAME_BODY_FRD && od.child_frame_id != MAV_FRAME_LOCAL_NED)) {
        drop(in, RUNNER_DROP_UNSUPPORTED);
        return;
    }
    f[0] = od.x; f[1] = od.y; f[2] = od.z;
    f[3] = od.q[0]; f[4] = od.q[1]; f[5] = od.q[2]; f[6] = od.q[3];
    f[7] = od.vx; f[8] = od.vy; f[9] = od.vz;
    if (!all_finite(f, 10)) {
        drop(in, RUNNER_DROP_NONFINITE);
        return;
    }
    p[0] = od.x; p[1] = od.y; p[2] = od.z;
    v[0] = od.vx; v[1] = od.vy; v[2] = od.vz;
    q[0] = od.q[0]; q[1] = od.q[1]; q[2] = od.q[2]; q[3] = od.q[3];
    if (vec_absurd(p, 3, RUNNER_POS_MAX) || vec_absurd(v, 3, RUNNER_VEL_MAX) || !q_ok(f + 3)
        || od.quality == -1) {
        drop(in, RUNNER_DROP_ABSURD);
        return;
    }
    if (!state_time(in, od.time_usec, &t))
        return;
    runner_q_normalise(q);
    if (od.child_frame_id == MAV_FRAME_BODY_FRD) {     /* velocity in the body: to NED */
        double R[9], vb[3];
        runner_q_to_R(q, R);
        memcpy(vb, v, sizeof vb);
        runner_mat_vec(R, vb, v);
    }
    in->used_odometry = 1;
    make_state(in, t, p, v, q);
}

static void attitude_quaternion(runner_inputs *in, const mavlink_message_t *msg)
{
    mavlink_attitude_quaternion_t a;
    float f[4];
    double q[4];
    mavlink_msg_attitude_quaternion_decode(msg, &a);
    if ((in->autopilot_compid != 0 && msg->compid != in->autopilot_compid) || in->used_odometry) {
        in->ignored++;
        return;
    }
    f[0] = a.q1; f[1] = a.q2; f[2] = a.q3; f[3] = a.q4;
    if (!all_finite(f, 4)) {
        drop(in, RUNNER_DROP_NONFINITE);
        return;
    }
    if (!q_ok(f)) {
        drop(in, RUNNER_DROP_ABSURD);
        return;
    }
    q[0] = a.q1; q[1] = a.q2; q[2] = a.q3; q[3] = a.q4;
    runner_q_normalise(q);
    runner_q_ned_frd_to_enu_flu(q, in->att_q_enu_flu);   /* kept in ENU/FLU */
    in->att_ms = a.time_boot_ms;
    in->have_att = 1;
}

static void local_position(runner_inputs *in, const mavlink_message_t *msg)
{
    mavlink_local_position_ned_t lp;
    float f[6];
    double p[3], v[3], q[4], t;
    long dms;
    mavlink_msg_local_position_ned_decode(msg, &lp);
    if ((in->autopilot_compid != 0 && msg->compid != in->autopilot_compid) || in->used_odometry) {
        in->ignored++;
        return;
    }
    f[0] = lp.x; f[1] = lp.y; f[2] = lp.z; f[3] = lp.vx; f[4] = lp.vy; f[5] = lp.vz;
    if (!all_finite(f, 6)) {
        drop(in, RUNNER_DROP_NONFINITE);
        return;
    }
    p[0] = lp.x; p[1] = lp.y; p[2] = lp.z;
    v[0] = lp.vx; v[1] = lp.vy; v[2] = lp.vz;
    if (vec_absurd(p, 3, RUNNER_POS_MAX) || vec_absurd(v, 3, RUNNER_VEL_MAX)) {
        drop(in, RUNNER_DROP_ABSURD);
        return;
    }
    dms = (long)lp.time_boot_ms - (long)in->att_ms;
    if (!in->have_att || dms > PAIR_MAX_MS || dms < -PAIR_MAX_MS) {
        drop(in, RUNNER_DROP_STALE);           /* no attitude near this position */
        return;
    }
    if (!state_time(in, (uint64_t)lp.time_boot_ms * 1000u, &t))
        return;
    runner_q_ned_frd_to_enu_flu(in->att_q_enu_flu, q);  /* back to NED/FRD for make_state */
    make_state(in, t, p, v, q);
}

static void landing_target(runner_inputs *in, const mavlink_message_t *msg)
{
    mavlink_landing_target_t lt;
    float f[7];
    double p_frd[3], p_flu[3], q[4], R_frd_T[9], R_flu_T[9], R_c_T[9], d[3], t;
    double dist;
    int i, c;
    mavlink_msg_landing_target_decode(msg, &lt);
    if (lt.position_valid != 1 || lt.frame != MAV_FRAME_BODY_FRD) {
        drop(in, RUNNER_DROP_UNSUPPORTED);
        return;
    }
    f[0] = lt.x; f[1] = lt.y; f[2] = lt.z;
    f[3] = lt.q[0]; f[4] = lt.q[1]; f[5] = lt.q[2]; f[6] = lt.q[3];
    if (!all_finite(f, 7)) {
        drop(in, RUNNER_DROP_NONFINITE);
        return;
    }
    p_frd[0] = lt.x; p_frd[1] = lt.y; p_frd[2] = lt.z;
    dist = sqrt(p_frd[0] * p_frd[0] + p_frd[1] * p_frd[1] + p_frd[2] * p_frd[2]);
    if (!(dist >= RUNNER_TARGET_DIST_MIN && dist <= RUNNER_TARGET_DIST_MAX) || !q_ok(f + 3)) {
        drop(in, RUNNER_DROP_ABSURD);
        return;
    }
    /* time: lockstep stamps are the runner's clock; 0 means "now" */
    if (lt.time_usec == 0) {
        t = in->lockstep ? in->t_state : in->now;
    } else if (in->have_det_us && lt.time_usec <= in->det_us) {
        drop(in, RUNNER_DROP_OUT_OF_ORDER);
        return;
    } else if (in->lockstep) {
        t = (double)lt.time_usec * 1e-6;
    } else {
        if (!in->have_offset) {
            drop(in, RUNNER_DROP_STALE);         /* no state yet to map its clock */
            return;
        }
        t = (double)lt.time_usec * 1e-6 + in->offset;
        if (in->now - t > in->state_timeout) {
            drop(in, RUNNER_DROP_STALE);
            return;
        }
        if (t > in->now + in->state_timeout) {
            drop(in, RUNNER_DROP_ABSURD);
            return;
        }
        if (t > in->now)
            t = in->now;
    }
    if (lt.time_usec != 0) {
        in->det_us = lt.time_usec;
        in->have_det_us = 1;
    }
    /* body FRD -> FLU -> camera optical: p_C = R_BC^T (p_B - p_CB), R_C_T = R_BC^T R_B_T */
    q[0] = lt.q[0]; q[1] = lt.q[1]; q[2] = lt.q[2]; q[3] = lt.q[3];
    runner_q_normalise(q);
    runner_q_to_R(q, R_frd_T);
    runner_flu_frd(p_frd, p_flu);
    for (c = 0; c < 3; ++c) {      /* D R: rows 1 and 2 negated */
        R_flu_T[0 * 3 + c] = R_frd_T[0 * 3 + c];
        R_flu_T[1 * 3 + c] = -R_frd_T[1 * 3 + c];
        R_flu_T[2 * 3 + c] = -R_frd_T[2 * 3 + c];
    }
    for (i = 0; i < 3; ++i)
        d[i] = p_flu[i] - in->p_cb[i];
    runner_mat_t_vec(in->R_bc, d, in->p_T_C);
    for (i = 0; i < 3; ++i)
        for (c = 0; c < 3; ++c)
            R_c_T[i * 3 + c] = in->R_bc[0 * 3 + i] * R_flu_T[0 * 3 + c]
                               + in->R_bc[1 * 3 + i] * R_flu_T[1 * 3 + c]
                               + in->R_bc[2 * 3 + i] * R_flu_T[2 * 3 + c];
    runner_R_to_q(R_c_T, in->q_C_T);
    in->t_det = t;
    in->det_new = 1;
    in->det_count++;
}

void runner_inputs_frame(void *ctx, const mavlink_message_t *msg)
{
    runner_inputs *in = (runner_inputs *)ctx;
    if (in == NULL || msg == NULL)
        return;
    if (msg->sysid != in->sysid) {
        drop(in, RUNNER_DROP_FOREIGN_SYSID);
        return;
    }
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_HEARTBEAT: heartbeat(in, msg); break;
    case MAVLINK_MSG_ID_ODOMETRY: odometry(in, msg); break;
    case MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion(in, msg); break;
    case MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position(in, msg); break;
    case MAVLINK_MSG_ID_LANDING_TARGET: landing_target(in, msg); break;
    default: in->ignored++; break;
    }
}
