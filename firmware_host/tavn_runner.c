/* tavn_runner: the onboard core (tavn_onboard) behind MAVLink 2 and a clock.
 *
 * Wall clock (default), three threads:
 *   control (main)  CLOCK_MONOTONIC absolute deadlines (clock_nanosleep TIMER_ABSTIME) at
 *                   the control rate: take the newest inputs, set_state / detection,
 *                   offboard etiquette, tick, SET_ATTITUDE_TARGET out (+ HEARTBEAT 1 Hz);
 *   receive         blocks on the socket / serial device, checks and converts frames
 *                   (runner_parse, runner_inputs) into the shared inputs;
 *   planning        tavn_onboard_plan_begin / plan_solve / plan_end: begin and end are
 *                   short and run under the core's lock; the solve runs without it, so a
 *                   tick never waits for a solve (the plan is handed over at the first
 *                   tick after plan_end, inside the core).
 * Lockstep (--lockstep), one thread: every accepted state message is one tick at the
 * state's time stamp; planning is done inline before the tick, so a flight is
 * deterministic and runs as fast as the peer sends states.
 *
 * See PROTOCOL.md for the messages and README.md for the options and a PX4 flight. */
#define _GNU_SOURCE            /* pthread priority inheritance, clock_nanosleep */
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include "runner_frames.h"
#include "runner_inputs.h"
#include "runner_parse.h"
#include "runner_stats.h"
#include "runner_thrust.h"
#include "runner_transport.h"
#include "tavn_onboard.h"
#include "tavn_onboard_params.h"

#define HB_TIMEOUT 3.0          /* s without an autopilot HEARTBEAT: not offboard */
#define COMMAND_RETRY 1.0       /* s between --arm / --set-mode requests */
#define COMMAND_TRIES 5
#define PX4_MAIN_MODE_OFFBOARD 6u
#define ARDUCOPTER_GUIDED_NOGPS 20u

/* ------------------------------------------------------------------ options */
typedef struct {
    const char *udp, *peer, *serial;
    long baud;
    int autopilot;
    int sysid, compid, my_compid;
    double rate_hz;
    int method;
    double t_f, replan_hz;
    int lockstep, rt, rt_priority;
    long plan_ticks;
    double duration;
    int arm, set_mode;
    double c0, c1;
    int have_c0, have_c1;
    double hover_throttle;
    int have_hover;
    const char *stats_json;
    int quiet;
    double view[3], meas_std[4];
    int have_view, have_meas_std;
} options;

static void usage(FILE *f)
{
    fprintf(f,
"usage: tavn_runner [options]\n"
"Flies the tavn-gen onboard core (config hash %.12s) over MAVLink 2: reads the autopilot's\n"
"HEARTBEAT and state estimate and the camera's LANDING_TARGET, sends SET_ATTITUDE_TARGET\n"
"at the control rate and a HEARTBEAT (onboard controller) at 1 Hz.  PROTOCOL.md lists\n"
"every message.  The mission starts only while the autopilot reports offboard (PX4) or\n"
"guided (ArduPilot) and armed; it never arms or switches modes unless asked to.\n"
"\n"
"link:\n"
"  --udp IP:PORT        bind this UDP address (default 127.0.0.1:14540)\n"
"  --peer IP:PORT       send to this address (default: the sender of the last datagram\n"
"                       that carried an accepted autopilot frame)\n"
"  --serial DEVICE      use a serial device instead of UDP (raw 8N1)\n"
"  --baud N             serial baud rate (default 921600; a 51-byte frame at 100 Hz needs\n"
"                       more than 57600)\n"
"  --autopilot px4|ardupilot\n"
"                       SET_ATTITUDE_TARGET type_mask and mode rules (default px4):\n"
"                       px4: mask 3 (attitude + yaw rate + thrust), offboard = main mode 6;\n"
"                       ardupilot: mask 0 with zero roll/pitch rates, GUIDED / GUIDED_NOGPS\n"
"                       (set GUID_OPTIONS bit 3 so thrust is thrust, not climb rate)\n"
"  --sysid N            the vehicle's MAVLink system id (default 1); frames from other\n"
"                       systems are dropped\n"
"  --compid N           the autopilot's component id (default 1; 0 = any)\n"
"  --my-compid N        the runner's component id (default 191, onboard computer)\n"
"\n"
"mission:\n"
"  --method ovs|pbvs    OVS plan (default) or PBVS interpolation\n"
"  --tf S               final time t_f of the manoeuvre in s (default 6.6)\n"
"  --replan HZ          online re-planning rate (default %g; 0 = plan once)\n"
"  --view X,Y,Z         desired view d_T^C (m, camera frame, Z > 0) of the goal (default:\n"
"                       the config's onboard.desired_view)\n"
"  --meas-std SX,SY,SZ,SYAW\n"
"                       detection std (m, m, m, rad) for the target filter (default: the\n"
"                       config's onboard.meas_std)\n"
"  --rate HZ            control rate (default %g, the config's; the core's observer\n"
"                       and tracker are built for that rate)\n"
"  --hover-throttle H   thrust map: throttle = H / g * T (default: the config's\n"
"                       onboard.thrust_map: c0 %g, c1 %g)\n"
"  --thrust-c0 C0, --thrust-c1 C1\n"
"                       thrust map: throttle = C0 + C1 * T (T in m/s^2)\n"
"\n"
"clock and scheduling:\n"
"  --lockstep           the runner's clock is the state messages' time stamp: one tick\n"
"                       per state, planning inline (deterministic, for simulation)\n"
"  --plan-ticks L       lockstep: a plan begun after the tick of its detection is handed\n"
"                       over L ticks later (default 1, the host simulation's latency\n"
"                       model; 0 = planned before that tick)\n"
"  --rt                 SCHED_FIFO (control at --rt-priority, receive one below, planning\n"
"                       ten below) and mlockall; exits with status 3 when not permitted\n"
"  --rt-priority N      SCHED_FIFO priority of the control thread (default 80)\n"
"  --duration S         stop after S seconds of the runner's clock (default: until\n"
"                       SIGINT or SIGTERM)\n"
"\n"
"autopilot commands (only when asked):\n"
"  --arm                send MAV_CMD_COMPONENT_ARM_DISARM (arm) once setpoints stream\n"
"  --set-mode           request offboard (PX4) / GUIDED_NOGPS (ArduPilot) with\n"
"                       MAV_CMD_DO_SET_MODE once setpoints stream\n"
"\n"
"output:\n"
"  --stats-json FILE    also write the exit statistics as JSON\n"
"  --quiet              no start-up banner\n"
"  --help               this text\n"
"\n"
"SIGINT / SIGTERM: clean exit with statistics (tick time median/p99/max, deadline\n"
"misses, frames in/out, drops by reason, plans made/failed/fallen back, time per mode).\n",
            TAVN_CONFIG_HASH, (double)TAVN_ONBOARD_REPLAN_HZ, (double)TAVN_ONBOARD_CONTROL_HZ,
            (double)TAVN_ONBOARD_THRUST_C0, (double)TAVN_ONBOARD_THRUST_C1);
}

static int arg_double(const char *name, const char *v, double lo, double hi, double *out)
{
    char *end;
    double d;
    if (v == NULL) {
        fprintf(stderr, "tavn_runner: %s needs a value\n", name);
        return -1;
    }
    errno = 0;
    d = strtod(v, &end);
    if (errno || *end != '\0' || end == v || !isfinite(d) || d < lo || d > hi) {
        fprintf(stderr, "tavn_runner: %s = %s: allowed [%g, %g]\n", name, v, lo, hi);
        return -1;
    }
    *out = d;
    return 0;
}

/* a comma-separated list of exactly n numbers in [lo, hi] */
static int arg_list(const char *name, const char *v, int n, double lo, double hi, double *out)
{
    int i;
    const char *p = v;
    if (v == NULL) {
        fprintf(stderr, "tavn_runner: %s needs a value\n", name);
        return -1;
    }
    for (i = 0; i < n; ++i) {
        char *end;
        errno = 0;
        out[i] = strtod(p, &end);
        if (errno || end == p || !isfinite(out[i]) || out[i] < lo || out[i] > hi
            || (i < n - 1 ? *end != ',' : *end != '\0')) {
            fprintf(stderr, "tavn_runner: %s = %s: expected %d comma-separated numbers in "
                            "[%g, %g]\n", name, v, n, lo, hi);
            return -1;
        }
        p = end + 1;
    }
    return 0;
}

static int arg_int(const char *name, const char *v, long lo, long hi, long *out)
{
    char *end;
    long d;
    if (v == NULL) {
        fprintf(stderr, "tavn_runner: %s needs a value\n", name);
        return -1;
    }
    errno = 0;
    d = strtol(v, &end, 10);
    if (errno || *end != '\0' || end == v || d < lo || d > hi) {
        fprintf(stderr, "tavn_runner: %s = %s: allowed integers [%ld, %ld]\n", name, v, lo, hi);
        return -1;
    }
    *out = d;
    return 0;
}

/* 0 ok, 1 --help, -1 error (message printed) */
static int parse_options(int argc, char **argv, options *o)
{
    int i;
    long l;
    memset(o, 0, sizeof *o);
    o->udp = "127.0.0.1:14540";
    o->baud = 921600;
    o->autopilot = RUNNER_AUTOPILOT_PX4;
    o->sysid = 1;
    o->compid = 1;
    o->my_compid = MAV_COMP_ID_ONBOARD_COMPUTER;
    o->rate_hz = TAVN_ONBOARD_CONTROL_HZ;
    o->method = TAVN_ONBOARD_OVS;
    o->t_f = 6.6;
    o->replan_hz = TAVN_ONBOARD_REPLAN_HZ;
    o->rt_priority = 80;
    o->plan_ticks = 1;
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        int used = 1;       /* the option takes a value */
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            return 1;
        } else if (!strcmp(a, "--udp")) {
            if (!v) goto missing;
            o->udp = v;
        } else if (!strcmp(a, "--peer")) {
            if (!v) goto missing;
            o->peer = v;
        } else if (!strcmp(a, "--serial")) {
            if (!v) goto missing;
            o->serial = v;
        } else if (!strcmp(a, "--baud")) {
            if (arg_int(a, v, 1, 4000000, &l)) return -1;
            o->baud = l;
        } else if (!strcmp(a, "--autopilot")) {
            if (v && !strcmp(v, "px4")) o->autopilot = RUNNER_AUTOPILOT_PX4;
            else if (v && !strcmp(v, "ardupilot")) o->autopilot = RUNNER_AUTOPILOT_ARDUPILOT;
            else {
                fprintf(stderr, "tavn_runner: --autopilot = %s: allowed px4, ardupilot\n",
                        v ? v : "(none)");
                return -1;
            }
        } else if (!strcmp(a, "--sysid")) {
            if (arg_int(a, v, 1, 255, &l)) return -1;
            o->sysid = (int)l;
        } else if (!strcmp(a, "--compid")) {
            if (arg_int(a, v, 0, 255, &l)) return -1;
            o->compid = (int)l;
        } else if (!strcmp(a, "--my-compid")) {
            if (arg_int(a, v, 1, 255, &l)) return -1;
            o->my_compid = (int)l;
        } else if (!strcmp(a, "--rate")) {
            if (arg_double(a, v, 1.0, 1000.0, &o->rate_hz)) return -1;
        } else if (!strcmp(a, "--method")) {
            if (v && !strcmp(v, "ovs")) o->method = TAVN_ONBOARD_OVS;
            else if (v && !strcmp(v, "pbvs")) o->method = TAVN_ONBOARD_PBVS;
            else {
                fprintf(stderr, "tavn_runner: --method = %s: allowed ovs, pbvs\n",
                        v ? v : "(none)");
                return -1;
            }
        } else if (!strcmp(a, "--tf")) {
            if (arg_double(a, v, 1e-3, TAVN_PLANNER_TF_MAX, &o->t_f)) return -1;
        } else if (!strcmp(a, "--replan")) {
            if (arg_double(a, v, 0.0, TAVN_ONBOARD_REPLAN_HZ_MAX, &o->replan_hz)) return -1;
        } else if (!strcmp(a, "--view")) {
            if (arg_list(a, v, 3, -1e3, 1e3, o->view)) return -1;
            if (!(o->view[2] > 0.0)) {
                fprintf(stderr, "tavn_runner: --view = %s: Z must be > 0 (in front of the camera)\n", v);
                return -1;
            }
            o->have_view = 1;
        } else if (!strcmp(a, "--meas-std")) {
            if (arg_list(a, v, 4, 1e-9, 100.0, o->meas_std)) return -1;
            o->have_meas_std = 1;
        } else if (!strcmp(a, "--hover-throttle")) {
            if (arg_double(a, v, 1e-3, 0.999, &o->hover_throttle)) return -1;
            o->have_hover = 1;
        } else if (!strcmp(a, "--thrust-c0")) {
            if (arg_double(a, v, -1.0, 1.0, &o->c0)) return -1;
            o->have_c0 = 1;
        } else if (!strcmp(a, "--thrust-c1")) {
            if (arg_double(a, v, 1e-6, 1.0, &o->c1)) return -1;
            o->have_c1 = 1;
        } else if (!strcmp(a, "--plan-ticks")) {
            if (arg_int(a, v, 0, 1000, &l)) return -1;
            o->plan_ticks = l;
        } else if (!strcmp(a, "--rt-priority")) {
            if (arg_int(a, v, 11, 99, &l)) return -1;
            o->rt_priority = (int)l;
        } else if (!strcmp(a, "--duration")) {
            if (arg_double(a, v, 0.0, 1e7, &o->duration)) return -1;
        } else if (!strcmp(a, "--stats-json")) {
            if (!v) goto missing;
            o->stats_json = v;
        } else {
            used = 0;
            if (!strcmp(a, "--lockstep")) o->lockstep = 1;
            else if (!strcmp(a, "--rt")) o->rt = 1;
            else if (!strcmp(a, "--arm")) o->arm = 1;
            else if (!strcmp(a, "--set-mode")) o->set_mode = 1;
            else if (!strcmp(a, "--quiet")) o->quiet = 1;
            else {
                fprintf(stderr, "tavn_runner: unknown option %s (see --help)\n", a);
                return -1;
            }
        }
        i += used;
        continue;
missing:
        fprintf(stderr, "tavn_runner: %s needs a value\n", a);
        return -1;
    }
    if (o->have_hover && (o->have_c0 || o->have_c1)) {
        fprintf(stderr, "tavn_runner: --hover-throttle and --thrust-c0/--thrust-c1 exclude each other\n");
        return -1;
    }
    if (o->have_c0 != o->have_c1) {
        fprintf(stderr, "tavn_runner: --thrust-c0 and --thrust-c1 go together\n");
        return -1;
    }
    if (o->lockstep && o->rt) {
        fprintf(stderr, "tavn_runner: --lockstep has no deadlines; --rt does not apply\n");
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ shared state */
static volatile sig_atomic_t g_stop;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

typedef struct {
    options opt;
    runner_transport tr;
    runner_thrust_map thrust;
    double period;
    struct timespec t0;

    pthread_mutex_t in_lock;          /* inputs, link stats, pending peer */
    runner_inputs in;
    runner_link_stats link;
    uint8_t stream[2 * RUNNER_FRAME_MAX];
    size_t stream_n;
    int peer_pending;
    struct sockaddr_in peer;
    uint64_t used_before;

    pthread_mutex_t core_lock;        /* the core outside plan_solve */
    pthread_cond_t plan_cond;
    tavn_onboard core;
    int solving;
    long plan_due_tick;               /* lockstep: the tick of the pending plan_end */
    tavn_onboard_stats past;          /* counters of cores reset by a hold */

    /* control thread only */
    double x_last[TAVN_NX], t_state_last, yaw_last;
    int have_state;
    int mission_started;
    uint64_t missions, holds, mission_rejects, detections_in, detections_rejected;
    uint64_t states_in, ticks, misses, frames_out;
    double mode_time[TAVN_ONBOARD_NMODES];
    int tick_status_nonzero;         /* tick statuses other than OK and NO_STATE */
    int ticks_no_state;
    double next_hb, next_cmd;
    int arm_tries, mode_tries;
    runner_hist tick_hist, wake_hist;
    double t_now;
} runner;

static runner R;

static double ts_diff(const struct timespec *a, const struct timespec *b)
{
    return (double)(a->tv_sec - b->tv_sec) + 1e-9 * (double)(a->tv_nsec - b->tv_nsec);
}

static double clock_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts_diff(&ts, &R.t0);
}

static void add_stats(tavn_onboard_stats *acc, const tavn_onboard_stats *s)
{
    acc->ticks += s->ticks;
    acc->plans_due += s->plans_due;
    acc->plans_solved += s->plans_solved;
    acc->plans_accepted += s->plans_accepted;
    acc->plans_rejected += s->plans_rejected;
    acc->plans_fallback += s->plans_fallback;
    acc->detections += s->detections;
    acc->detections_rejected += s->detections_rejected;
    acc->states += s->states;
    acc->states_rejected += s->states_rejected;
    acc->tracker_errors += s->tracker_errors;
    acc->tracker_nonzero += s->tracker_nonzero;
    acc->goal_updates += s->goal_updates;
}

/* a fresh core with the options' view (start-up, and a hold on leaving offboard) */
static int core_init(void)
{
    int s = tavn_onboard_init(&R.core);
    if (s == TAVN_OK && R.opt.have_view)
        s = tavn_onboard_set_view(&R.core, R.opt.view);
    return s;
}

/* ------------------------------------------------------------------ output */
static void send_msg(const mavlink_message_t *msg)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t n = mavlink_msg_to_send_buffer(buf, msg);
    if (runner_transport_write(&R.tr, buf, n) == 0 && R.tr.have_peer)
        R.frames_out++;
}

/* the command (ENU/FLU, paper units) as SET_ATTITUDE_TARGET in NED/FRD */
static void send_command(double t, const double u[TAVN_NU])
{
    mavlink_message_t msg;
    double rpy[3], q_enu[4], q_ned[4];
    float qf[4], yaw_rate_frd, thrust;
    uint8_t mask;
    int i;
    /* yaw of the attitude target: the estimate advanced by the commanded rate over one
     * period (the tracker commands roll, pitch and the yaw rate, not a yaw angle) */
    rpy[0] = u[0];
    rpy[1] = u[1];
    rpy[2] = R.yaw_last + u[2] * R.period;
    runner_q_from_euler(rpy, q_enu);
    runner_q_enu_flu_to_ned_frd(q_enu, q_ned);
    for (i = 0; i < 4; ++i)
        qf[i] = (float)q_ned[i];
    yaw_rate_frd = (float)(-u[2]);            /* FLU z up -> FRD z down */
    thrust = (float)runner_thrust_to_throttle(&R.thrust, u[3], TAVN_ONBOARD_G);
    mask = R.opt.autopilot == RUNNER_AUTOPILOT_PX4
               ? (uint8_t)(ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                           | ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
               : (uint8_t)0;
    mavlink_msg_set_attitude_target_pack((uint8_t)R.opt.sysid, (uint8_t)R.opt.my_compid, &msg,
                                         (uint32_t)(t * 1000.0 + 0.5), (uint8_t)R.opt.sysid,
                                         (uint8_t)R.opt.compid, mask, qf, 0.0f, 0.0f,
                                         yaw_rate_frd, thrust);
    send_msg(&msg);
}

static void send_heartbeat(void)
{
    mavlink_message_t msg;
    mavlink_msg_heartbeat_pack((uint8_t)R.opt.sysid, (uint8_t)R.opt.my_compid, &msg,
                               MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                               MAV_STATE_ACTIVE);
    send_msg(&msg);
}

static void send_command_long(uint16_t command, float p1, float p2, float p3)
{
    mavlink_message_t msg;
    mavlink_msg_command_long_pack((uint8_t)R.opt.sysid, (uint8_t)R.opt.my_compid, &msg,
                                  (uint8_t)R.opt.sysid, (uint8_t)R.opt.compid, command, 0,
                                  p1, p2, p3, 0.0f, 0.0f, 0.0f, 0.0f);
    send_msg(&msg);
}

/* ------------------------------------------------------------------ input */
/* scan one read: a datagram (UDP) or a piece of a stream (serial); under in_lock */
static void take_bytes(const uint8_t *buf, size_t n, double now)
{
    uint64_t used;
    R.in.now = now;
    if (R.tr.is_udp) {
        runner_scan(buf, n, 1, &R.link, runner_inputs_frame, &R.in);
    } else {
        size_t k = 0;
        while (k < n) {          /* append what fits, scan, keep the partial frame */
            size_t room = sizeof R.stream - R.stream_n, m = n - k < room ? n - k : room;
            size_t used_bytes;
            memcpy(R.stream + R.stream_n, buf + k, m);
            R.stream_n += m;
            k += m;
            used_bytes = runner_scan(R.stream, R.stream_n, 0, &R.link, runner_inputs_frame, &R.in);
            if (used_bytes == 0 && R.stream_n == sizeof R.stream)
                used_bytes = 1;  /* cannot happen for a full frame; never stall */
            memmove(R.stream, R.stream + used_bytes, R.stream_n - used_bytes);
            R.stream_n -= used_bytes;
        }
    }
    used = R.in.hb_count + R.in.state_count;
    if (used != R.used_before && R.tr.is_udp && !R.tr.fixed_peer) {
        R.peer = R.tr.last_from;     /* a datagram from the autopilot: answer there */
        R.peer_pending = 1;
    }
    R.used_before = used;
}

static void *receive_thread(void *arg)
{
    static uint8_t buf[65536];    /* the largest UDP datagram */
    (void)arg;
    while (!g_stop) {
        int r = runner_transport_wait(&R.tr, 100000000L), k;
        if (r <= 0)
            continue;
        for (k = 0; k < 256; ++k) {
            ssize_t n = runner_transport_read(&R.tr, buf, sizeof buf);
            if (n <= 0)
                break;
            pthread_mutex_lock(&R.in_lock);
            take_bytes(buf, (size_t)n, clock_s());
            pthread_mutex_unlock(&R.in_lock);
        }
    }
    return NULL;
}

/* ------------------------------------------------------------------ control */
typedef struct {
    int state_new, det_new, have_hb, offboard, armed;
    double t_state, x[TAVN_NX], t_det, p[3], q[4], t_hb;
} inputs_copy;

static void copy_inputs(inputs_copy *c)
{
    c->state_new = R.in.state_new;
    c->det_new = R.in.det_new;
    c->have_hb = R.in.have_hb;
    c->offboard = R.in.offboard;
    c->armed = R.in.armed;
    c->t_hb = R.in.t_hb;
    c->t_state = R.in.t_state;
    memcpy(c->x, R.in.x, sizeof c->x);
    c->t_det = R.in.t_det;
    memcpy(c->p, R.in.p_T_C, sizeof c->p);
    memcpy(c->q, R.in.q_C_T, sizeof c->q);
    R.in.state_new = R.in.det_new = R.in.hb_new = 0;
    if (R.peer_pending) {
        R.tr.peer = R.peer;
        R.tr.have_peer = 1;
        R.peer_pending = 0;
    }
}

/* the offboard etiquette (under core_lock): start the mission in offboard + armed,
 * hold (a fresh core holding the current state) when the autopilot leaves it */
static void etiquette(double t, const inputs_copy *c)
{
    int ready = c->have_hb && t - c->t_hb <= HB_TIMEOUT && c->offboard && c->armed;
    if (ready && !R.mission_started) {
        int s = tavn_onboard_set_mission(&R.core, R.opt.method, R.opt.t_f, R.opt.replan_hz);
        if (s == TAVN_OK) {
            R.mission_started = 1;
            R.missions++;
        } else {
            R.mission_rejects++;     /* BUSY (a solve in flight): again at the next tick */
        }
    } else if (!ready && R.mission_started && !R.solving) {
        tavn_onboard_stats s;
        tavn_onboard_stats_get(&R.core, &s);
        add_stats(&R.past, &s);
        core_init();
        if (R.have_state)
            tavn_onboard_set_state(&R.core, R.t_state_last, R.x_last);
        R.mission_started = 0;
        R.holds++;
    }
}

static void request_commands(double t, const inputs_copy *c)
{
    if (!(R.opt.arm || R.opt.set_mode) || t < 1.0 || !R.have_state || t < R.next_cmd)
        return;
    R.next_cmd = t + COMMAND_RETRY;
    if (R.opt.set_mode && !c->offboard && R.mode_tries < COMMAND_TRIES) {
        R.mode_tries++;
        if (R.opt.autopilot == RUNNER_AUTOPILOT_PX4)
            send_command_long(MAV_CMD_DO_SET_MODE, (float)MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              (float)PX4_MAIN_MODE_OFFBOARD, 0.0f);
        else
            send_command_long(MAV_CMD_DO_SET_MODE, (float)MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              (float)ARDUCOPTER_GUIDED_NOGPS, 0.0f);
    }
    if (R.opt.arm && !c->armed && R.arm_tries < COMMAND_TRIES) {
        R.arm_tries++;
        send_command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0f, 0.0f, 0.0f);
    }
}

/* one control tick at runner time t (lockstep: the state's time stamp) */
static void control_tick(double t, const inputs_copy *c, int plan_inline)
{
    double u[TAVN_NU];
    int s, mode;
    pthread_mutex_lock(&R.core_lock);
    if (c->state_new) {
        R.states_in++;
        if (tavn_onboard_set_state(&R.core, c->t_state, c->x) == TAVN_OK) {
            memcpy(R.x_last, c->x, sizeof R.x_last);
            R.t_state_last = c->t_state;
            R.yaw_last = c->x[5];
            R.have_state = 1;
        }
    }
    if (plan_inline && R.solving && (long)R.ticks >= R.plan_due_tick) {
        tavn_onboard_plan_end(&R.core);      /* lockstep hand-over, before this tick */
        R.solving = 0;
    }
    etiquette(t, c);
    if (c->det_new) {
        R.detections_in++;
        if (tavn_onboard_detection_std(&R.core, c->t_det, c->p, c->q,
                                       R.opt.have_meas_std ? R.opt.meas_std : NULL) != TAVN_OK)
            R.detections_rejected++;
    }
    if (plan_inline && R.opt.plan_ticks == 0)
        tavn_onboard_plan_step(&R.core, t);
    s = tavn_onboard_tick(&R.core, t, u);
    mode = tavn_onboard_mode(&R.core);
    if (plan_inline && R.opt.plan_ticks > 0 && !R.solving) {
        int due = 0;            /* the planning thread of the host model: after the tick */
        if (tavn_onboard_plan_begin(&R.core, t, &due) == TAVN_OK && due) {
            tavn_onboard_plan_solve(&R.core);
            R.solving = 1;
            R.plan_due_tick = (long)R.ticks + R.opt.plan_ticks;
        }
    }
    pthread_mutex_unlock(&R.core_lock);
    if (!plan_inline && c->det_new)
        pthread_cond_signal(&R.plan_cond);
    if (s == TAVN_ONBOARD_NO_STATE)
        R.ticks_no_state++;          /* nothing to control yet: the safe command */
    else if (s != TAVN_OK)
        R.tick_status_nonzero++;
    if (mode >= 0 && mode < TAVN_ONBOARD_NMODES)
        R.mode_time[mode] += R.period;
    R.ticks++;
    send_command(t, u);
    if (t >= R.next_hb) {
        send_heartbeat();
        R.next_hb = t + 1.0;
    }
    request_commands(t, c);
}

static void *planning_thread(void *arg)
{
    (void)arg;
    while (!g_stop) {
        struct timespec until;
        int due = 0;
        clock_gettime(CLOCK_REALTIME, &until);      /* pthread_cond_timedwait's clock */
        until.tv_nsec += (long)(R.period * 1e9);
        if (until.tv_nsec >= 1000000000L) {
            until.tv_sec += until.tv_nsec / 1000000000L;
            until.tv_nsec %= 1000000000L;
        }
        pthread_mutex_lock(&R.core_lock);
        pthread_cond_timedwait(&R.plan_cond, &R.core_lock, &until);
        if (!g_stop && tavn_onboard_plan_begin(&R.core, clock_s(), &due) == TAVN_OK && due)
            R.solving = 1;
        pthread_mutex_unlock(&R.core_lock);
        if (!due)
            continue;
        tavn_onboard_plan_solve(&R.core);            /* alone: the tick keeps running */
        pthread_mutex_lock(&R.core_lock);
        tavn_onboard_plan_end(&R.core);
        R.solving = 0;
        pthread_mutex_unlock(&R.core_lock);
    }
    return NULL;
}

static int set_fifo(pthread_t th, int prio)
{
    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = prio;
    return pthread_setschedparam(th, SCHED_FIFO, &sp);
}

static void run_wall(void)
{
    struct timespec next, now;
    long period_ns = (long)(1e9 / R.opt.rate_hz + 0.5);
    clock_gettime(CLOCK_MONOTONIC, &next);
    while (!g_stop) {
        inputs_copy c;
        double t, late, work;
        next.tv_nsec += period_ns;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec += 1;
        }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR && !g_stop)
            ;
        if (g_stop)
            break;
        clock_gettime(CLOCK_MONOTONIC, &now);
        late = ts_diff(&now, &next);
        runner_hist_add(&R.wake_hist, late * 1e6);
        t = ts_diff(&now, &R.t0);
        R.t_now = t;
        pthread_mutex_lock(&R.in_lock);
        copy_inputs(&c);
        pthread_mutex_unlock(&R.in_lock);
        control_tick(t, &c, 0);
        clock_gettime(CLOCK_MONOTONIC, &now);
        work = ts_diff(&now, &next);            /* from the release to the frame sent */
        runner_hist_add(&R.tick_hist, (work - late) * 1e6);
        if (work > R.period) {                  /* finished after the next release */
            R.misses++;
            while (ts_diff(&now, &next) > R.period) {   /* skip the releases we lost */
                next.tv_nsec += period_ns;
                while (next.tv_nsec >= 1000000000L) {
                    next.tv_nsec -= 1000000000L;
                    next.tv_sec += 1;
                }
            }
        }
        if (R.opt.duration > 0 && t >= R.opt.duration)
            break;
    }
}

static void run_lockstep(void)
{
    static uint8_t buf[65536];    /* the largest UDP datagram */
    while (!g_stop) {
        int r = runner_transport_wait(&R.tr, 100000000L), k;
        if (r <= 0)
            continue;
        for (k = 0; k < 256 && !g_stop; ++k) {
            inputs_copy c;
            struct timespec a, b;
            ssize_t n = runner_transport_read(&R.tr, buf, sizeof buf);
            if (n <= 0)
                break;
            take_bytes(buf, (size_t)n, R.t_now);
            if (!R.in.state_new)
                continue;            /* a tick per state; detections wait for it */
            copy_inputs(&c);
            R.t_now = c.t_state;
            clock_gettime(CLOCK_MONOTONIC, &a);
            control_tick(c.t_state, &c, 1);
            clock_gettime(CLOCK_MONOTONIC, &b);
            runner_hist_add(&R.tick_hist, ts_diff(&b, &a) * 1e6);
            if (R.opt.duration > 0 && c.t_state >= R.opt.duration)
                g_stop = 1;
        }
    }
}

/* ------------------------------------------------------------------ statistics */
static void print_stats(FILE *f, double wall)
{
    static const char *const mode_names[TAVN_ONBOARD_NMODES] = {
        "waiting", "hold_start", "mission", "hold_goal", "safe"};
    tavn_onboard_stats s;
    int i;
    tavn_onboard_stats_get(&R.core, &s);
    add_stats(&s, &R.past);
    fprintf(f, "tavn_runner statistics (%s clock, %.3f s runner time, %.3f s wall)\n",
            R.opt.lockstep ? "lockstep" : "wall", R.t_now, wall);
    fprintf(f, "  ticks %llu at %g Hz: tick time median %.1f us, p99 %.1f us, max %.1f us; "
               "deadline misses %llu; tick status not ok %d (and %d before any state)\n",
            (unsigned long long)R.ticks, R.opt.rate_hz, runner_hist_quantile(&R.tick_hist, 0.5),
            runner_hist_quantile(&R.tick_hist, 0.99), R.tick_hist.max_us,
            (unsigned long long)R.misses, R.tick_status_nonzero, R.ticks_no_state);
    if (!R.opt.lockstep)
        fprintf(f, "  wake-up latency median %.1f us, p99 %.1f us, max %.1f us\n",
                runner_hist_quantile(&R.wake_hist, 0.5), runner_hist_quantile(&R.wake_hist, 0.99),
                R.wake_hist.max_us);
    fprintf(f, "  frames in %llu (%llu bytes; %llu used, %llu ignored), frames out %llu "
               "(write errors %llu)\n",
            (unsigned long long)R.link.frames_ok, (unsigned long long)R.link.bytes,
            (unsigned long long)(R.in.hb_count + R.in.state_count + R.in.det_count),
            (unsigned long long)R.in.ignored, (unsigned long long)R.frames_out,
            (unsigned long long)R.tr.write_errors);
    fprintf(f, "  dropped:");
    for (i = 0; i < RUNNER_DROP_N; ++i)
        fprintf(f, " %s %llu", runner_drop_name(i), (unsigned long long)R.link.drops[i]);
    fprintf(f, " (garbage bytes %llu; clock resyncs %llu)\n",
            (unsigned long long)R.link.garbage_bytes, (unsigned long long)R.in.resyncs);
    fprintf(f, "  plans: made %d, failed %d, fallen back %d (due %d, solved %d; moving-goal "
               "updates %d)\n",
            s.plans_accepted, s.plans_rejected, s.plans_fallback, s.plans_due, s.plans_solved,
            s.goal_updates);
    fprintf(f, "  states %llu accepted, %llu used by ticks; detections %llu (%llu rejected by "
               "the core); missions started %llu, holds on leaving offboard %llu\n",
            (unsigned long long)R.in.state_count, (unsigned long long)R.states_in,
            (unsigned long long)R.detections_in,
            (unsigned long long)R.detections_rejected, (unsigned long long)R.missions,
            (unsigned long long)R.holds);
    fprintf(f, "  time per mode:");
    for (i = 0; i < TAVN_ONBOARD_NMODES; ++i)
        fprintf(f, " %s %.2f s", mode_names[i], R.mode_time[i]);
    fprintf(f, "; final mode %s\n", mode_names[tavn_onboard_mode(&R.core)]);
    if (R.opt.stats_json) {
        FILE *j = fopen(R.opt.stats_json, "w");
        if (j == NULL) {
            fprintf(stderr, "tavn_runner: cannot write %s: %s\n", R.opt.stats_json,
                    strerror(errno));
            return;
        }
        fprintf(j, "{\"clock\": \"%s\", \"runner_time_s\": %.6f, \"wall_s\": %.6f, "
                   "\"rate_hz\": %g, \"ticks\": %llu, \"tick_us_median\": %.3f, "
                   "\"tick_us_p99\": %.3f, \"tick_us_max\": %.3f, \"deadline_misses\": %llu, "
                   "\"wake_us_p99\": %.3f, \"frames_in\": %llu, \"frames_out\": %llu, "
                   "\"bytes_in\": %llu, \"garbage_bytes\": %llu, \"ignored\": %llu, "
                   "\"clock_resyncs\": %llu, \"tick_status_nonzero\": %d, \"ticks_no_state\": %d, "
                   "\"drops\": {",
                R.opt.lockstep ? "lockstep" : "wall", R.t_now, wall, R.opt.rate_hz,
                (unsigned long long)R.ticks, runner_hist_quantile(&R.tick_hist, 0.5),
                runner_hist_quantile(&R.tick_hist, 0.99), R.tick_hist.max_us,
                (unsigned long long)R.misses, runner_hist_quantile(&R.wake_hist, 0.99),
                (unsigned long long)R.link.frames_ok, (unsigned long long)R.frames_out,
                (unsigned long long)R.link.bytes, (unsigned long long)R.link.garbage_bytes,
                (unsigned long long)R.in.ignored, (unsigned long long)R.in.resyncs,
                R.tick_status_nonzero, R.ticks_no_state);
        for (i = 0; i < RUNNER_DROP_N; ++i)
            fprintf(j, "%s\"%s\": %llu", i ? ", " : "", runner_drop_name(i),
                    (unsigned long long)R.link.drops[i]);
        fprintf(j, "}, \"plans_made\": %d, \"plans_failed\": %d, \"plans_fallback\": %d, "
                   "\"plans_due\": %d, \"states\": %llu, \"states_accepted\": %llu, "
                   "\"heartbeats_accepted\": %llu, \"detections_accepted\": %llu, \"detections\": %llu, "
                   "\"detections_rejected\": %llu, \"missions\": %llu, \"holds\": %llu, "
                   "\"mode_s\": {",
                s.plans_accepted, s.plans_rejected, s.plans_fallback, s.plans_due,
                (unsigned long long)R.states_in, (unsigned long long)R.in.state_count,
                (unsigned long long)R.in.hb_count, (unsigned long long)R.in.det_count,
                (unsigned long long)R.detections_in,
                (unsigned long long)R.detections_rejected, (unsigned long long)R.missions,
                (unsigned long long)R.holds);
        for (i = 0; i < TAVN_ONBOARD_NMODES; ++i)
            fprintf(j, "%s\"%s\": %.4f", i ? ", " : "", mode_names[i], R.mode_time[i]);
        fprintf(j, "}, \"final_mode\": \"%s\"}\n", mode_names[tavn_onboard_mode(&R.core)]);
        fclose(j);
    }
}

/* ------------------------------------------------------------------ main */
int main(int argc, char **argv)
{
    struct sigaction sa;
    sigset_t block, old;
    pthread_t rx, planner;
    pthread_mutexattr_t ma;
    struct timespec w0, w1;
    int r, i, threads = 0;

    r = parse_options(argc, argv, &R.opt);
    if (r == 1) {
        usage(stdout);
        return 0;
    }
    if (r < 0)
        return 2;
    R.period = 1.0 / R.opt.rate_hz;
    if (R.opt.have_hover)
        r = runner_thrust_set_hover(&R.thrust, R.opt.hover_throttle, TAVN_ONBOARD_G);
    else if (R.opt.have_c0)
        r = runner_thrust_set(&R.thrust, R.opt.c0, R.opt.c1, TAVN_ONBOARD_G);
    else
        r = runner_thrust_set(&R.thrust, TAVN_ONBOARD_THRUST_C0, TAVN_ONBOARD_THRUST_C1,
                              TAVN_ONBOARD_G);
    if (r != 0) {
        fprintf(stderr, "tavn_runner: thrust map: hover (T = g = %g) must map into (0, 1) "
                        "with c1 > 0\n", (double)TAVN_ONBOARD_G);
        return 2;
    }
    if (R.opt.serial) {
        if (runner_serial_open(&R.tr, R.opt.serial, R.opt.baud) != 0) {
            fprintf(stderr, "tavn_runner: --serial %s at %ld baud: %s\n", R.opt.serial,
                    R.opt.baud, errno == EINVAL ? "baud rate not supported" : strerror(errno));
            return 2;
        }
    } else {
        struct sockaddr_in bind_addr, peer;
        if (runner_parse_addr(R.opt.udp, &bind_addr) != 0) {
            fprintf(stderr, "tavn_runner: --udp %s: expected IPv4:PORT\n", R.opt.udp);
            return 2;
        }
        if (R.opt.peer && runner_parse_addr(R.opt.peer, &peer) != 0) {
            fprintf(stderr, "tavn_runner: --peer %s: expected IPv4:PORT\n", R.opt.peer);
            return 2;
        }
        if (runner_udp_open(&R.tr, &bind_addr, R.opt.peer ? &peer : NULL) != 0) {
            fprintf(stderr, "tavn_runner: --udp %s: %s\n", R.opt.udp, strerror(errno));
            return 2;
        }
    }
    if ((r = core_init()) != TAVN_OK) {
        fprintf(stderr, "tavn_runner: tavn_onboard_init / set_view: %s\n",
                tavn_onboard_status_string(r));
        return 1;
    }
    R.in.sysid = (uint8_t)R.opt.sysid;
    R.in.autopilot_compid = (uint8_t)R.opt.compid;
    R.in.autopilot = R.opt.autopilot;
    R.in.lockstep = R.opt.lockstep;
    R.in.state_timeout = TAVN_ONBOARD_STATE_TIMEOUT;
    memcpy(R.in.p_cb, tavn_onboard_p_cb, sizeof R.in.p_cb);
    memcpy(R.in.R_bc, tavn_onboard_R_bc, sizeof R.in.R_bc);
    R.in.st = &R.link;
    runner_inputs_init(&R.in);

    if (R.opt.rt) {
        if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
            fprintf(stderr, "tavn_runner: --rt: mlockall not permitted (%s): run as root, or "
                            "grant CAP_IPC_LOCK / raise 'memlock' in limits.conf\n", strerror(errno));
            return 3;
        }
        if ((r = set_fifo(pthread_self(), R.opt.rt_priority)) != 0) {
            fprintf(stderr, "tavn_runner: --rt: SCHED_FIFO priority %d not permitted (%s): run "
                            "as root, or grant CAP_SYS_NICE / an 'rtprio' limit in limits.conf\n",
                    R.opt.rt_priority, strerror(r));
            return 3;
        }
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    pthread_mutexattr_init(&ma);
    pthread_mutexattr_setprotocol(&ma, PTHREAD_PRIO_INHERIT);  /* no priority inversion */
    pthread_mutex_init(&R.in_lock, &ma);
    pthread_mutex_init(&R.core_lock, &ma);
    pthread_cond_init(&R.plan_cond, NULL);
    clock_gettime(CLOCK_MONOTONIC, &R.t0);
    w0 = R.t0;
    if (!R.opt.quiet)
        fprintf(stdout, "tavn_runner: config hash %.12s, %s %s port %d, %s at %g Hz, %s t_f "
                        "%g s, re-plan %g Hz, %s clock\n",
                TAVN_CONFIG_HASH, R.opt.serial ? "serial" : "udp",
                R.opt.serial ? R.opt.serial : R.opt.udp, runner_transport_port(&R.tr),
                R.opt.autopilot == RUNNER_AUTOPILOT_PX4 ? "px4" : "ardupilot", R.opt.rate_hz,
                R.opt.method == TAVN_ONBOARD_OVS ? "ovs" : "pbvs", R.opt.t_f, R.opt.replan_hz,
                R.opt.lockstep ? "lockstep" : "wall");
    fflush(stdout);
    if (R.opt.lockstep) {
        run_lockstep();
    } else {
        /* the worker threads do not take the signals: the control thread sees EINTR */
        sigemptyset(&block);
        sigaddset(&block, SIGINT);
        sigaddset(&block, SIGTERM);
        pthread_sigmask(SIG_BLOCK, &block, &old);
        r = pthread_create(&rx, NULL, receive_thread, NULL);
        if (r == 0) {
            threads = 1;
            r = pthread_create(&planner, NULL, planning_thread, NULL);
            if (r == 0)
                threads = 2;
        }
        pthread_sigmask(SIG_SETMASK, &old, NULL);
        if (r != 0) {
            fprintf(stderr, "tavn_runner: pthread_create: %s\n", strerror(r));
            g_stop = 1;
        } else if (R.opt.rt) {
            int e1 = set_fifo(rx, R.opt.rt_priority - 1), e2 = set_fifo(planner, R.opt.rt_priority - 10);
            if (e1 || e2) {
                fprintf(stderr, "tavn_runner: --rt: SCHED_FIFO for the worker threads not "
                                "permitted (%s)\n", strerror(e1 ? e1 : e2));
                g_stop = 1;
                r = 3;
            }
        }
        if (!g_stop)
            run_wall();
        g_stop = 1;
        pthread_mutex_lock(&R.core_lock);
        pthread_cond_broadcast(&R.plan_cond);
        pthread_mutex_unlock(&R.core_lock);
        for (i = threads; i > 0; --i)
            pthread_join(i == 2 ? planner : rx, NULL);
        if (r != 0) {
            runner_transport_close(&R.tr);
            return r == 3 ? 3 : 1;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &w1);
    print_stats(stdout, ts_diff(&w1, &w0));
    fflush(stdout);
    runner_transport_close(&R.tr);
    return 0;
}
