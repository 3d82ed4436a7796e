/* libFuzzer harness for the runner's input path: bytes -> runner_scan (as one UDP datagram,
 * and as a serial stream cut into pieces) -> runner_inputs_frame.  Checks after every
 * input: everything is consumed, the byte and frame counters add up, and whatever was
 * accepted is finite and inside the documented limits.  Build and run:
 *     make -C firmware_host GEN=../generated/neo fuzz-parser FUZZ_SECONDS=60
 * (needs clang; ASan + UBSan, any report or failed check is a crash). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "runner_inputs.h"
#include "runner_parse.h"

#define CHECK(c) do { if (!(c)) abort(); } while (0)

static void check_inputs(const runner_inputs *in)
{
    int i;
    if (in->state_new) {
        for (i = 0; i < 9; ++i)
            CHECK(isfinite(in->x[i]));
        for (i = 0; i < 3; ++i) {
            CHECK(fabs(in->x[i]) <= RUNNER_POS_MAX * 1.0001);
            CHECK(fabs(in->x[6 + i]) <= RUNNER_VEL_MAX * 1.0001 * 1.8);  /* |v| of rotated components */
        }
        CHECK(fabs(in->x[3]) <= 3.1416 && fabs(in->x[4]) <= 1.5708 && fabs(in->x[5]) <= 3.1416);
        CHECK(isfinite(in->t_state));
    }
    if (in->det_new) {
        double n = 0.0;
        for (i = 0; i < 3; ++i)
            CHECK(isfinite(in->p_T_C[i]));
        for (i = 0; i < 4; ++i)
            n += in->q_C_T[i] * in->q_C_T[i];
        CHECK(fabs(n - 1.0) < 1e-9 && isfinite(in->t_det));
    }
}

static void setup(runner_inputs *in, runner_link_stats *st, uint8_t flags)
{
    static const double R_bc[9] = {0.0, -0.3420201433256687, 0.9396926207859084, -1.0, 0.0,
                                   0.0, 0.0, -0.9396926207859084, -0.3420201433256687};
    memset(st, 0, sizeof *st);
    memset(in, 0, sizeof *in);
    in->sysid = 1;
    in->autopilot_compid = (flags & 4) ? 0 : 1;
    in->autopilot = flags & 1 ? RUNNER_AUTOPILOT_ARDUPILOT : RUNNER_AUTOPILOT_PX4;
    in->lockstep = (flags & 2) != 0;
    in->state_timeout = 0.1;
    in->p_cb[0] = 0.15; in->p_cb[1] = 0.055; in->p_cb[2] = -0.06;
    memcpy(in->R_bc, R_bc, sizeof R_bc);
    in->st = st;
    runner_inputs_init(in);
}

static uint64_t dropped(const runner_link_stats *st)
{
    uint64_t s = 0;
    int i;
    for (i = 0; i < RUNNER_DROP_N; ++i)
        s += st->drops[i];
    return s;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    runner_inputs in;
    runner_link_stats st;
    uint8_t buf[2 * RUNNER_FRAME_MAX];
    size_t k = 0, n = 0, used, piece;
    uint8_t flags = size ? data[0] : 0;
    /* one datagram */
    setup(&in, &st, flags);
    in.now = 1.0;
    used = runner_scan(data, size, 1, &st, runner_inputs_frame, &in);
    CHECK(used == size && st.bytes == size && st.garbage_bytes <= size);
    CHECK(st.frames_ok <= size / 12 + 1 && dropped(&st) <= size + 1);
    check_inputs(&in);
    /* a stream in pieces of 1..64 bytes (the piece sizes from the data itself) */
    setup(&in, &st, flags);
    while (k < size) {
        piece = 1 + (data[k] & 63);
        if (piece > size - k)
            piece = size - k;
        if (piece > sizeof buf - n)
            piece = sizeof buf - n;
        memcpy(buf + n, data + k, piece);
        n += piece;
        k += piece;
        in.now += 0.001;
        in.state_new = in.det_new = 0;
        used = runner_scan(buf, n, 0, &st, runner_inputs_frame, &in);
        CHECK(used <= n);
        if (used == 0 && n == sizeof buf)
            used = 1;
        memmove(buf, buf + used, n - used);
        n -= used;
        CHECK(n < RUNNER_FRAME_MAX + 64);
        check_inputs(&in);
    }
    return 0;
}
