/* libFuzzer harness: the NMPC tracker driven by call sequences decoded from the input.
 * Invariants after every call: a status from the table; the command u0 of step/feedback
 * finite and inside [u_min, u_max] on every status but the pointer/struct errors; the
 * stored plan finite. */
#include "fuzz_input.h"
#include "tavn_check.h"

#define MAX_CALLS 48

static const double X0[TAVN_NX] = {8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0};
static const double U_HOVER[TAVN_NU] = {0.0, 0.0, 0.0, 9.81};
static const double F0[3] = {0.0, 0.0, 0.0};

static tavn_tracker tr;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fz_in in = {data, size};
    double x[TAVN_NX], u[TAVN_NU], f[3];
    int calls, s, k;
    unsigned op, flags;
    CHECK(tavn_tracker_init(&tr) == TAVN_OK, "init");
    for (calls = 0; calls < MAX_CALLS && in.n; ++calls) {
        op = fz_u8(&in) % 8;
        flags = fz_u8(&in);
        switch (op) {
        case 0:
            k = fz_index(&in, TAVN_TRACKER_N);
            fz_vec(&in, x, X0, TAVN_NX);
            fz_vec(&in, u, U_HOVER, TAVN_NU);
            s = tavn_tracker_set_reference(&tr, k, (flags & 1) ? NULL : x, (flags & 2) ? NULL : u);
            break;
        case 1:
            fz_vec(&in, f, F0, 3);
            s = tavn_tracker_set_disturbance(&tr, (flags & 1) ? NULL : f);
            break;
        case 2:
            s = tavn_tracker_preparation(&tr);
            break;
        case 3:
        case 4:
            fz_vec(&in, x, X0, TAVN_NX);
            u[0] = u[1] = u[2] = u[3] = NAN;
            s = op == 3 ? tavn_tracker_feedback(&tr, (flags & 1) ? NULL : x, u)
                        : tavn_tracker_step(&tr, (flags & 1) ? NULL : x, u);
            if (s != TAVN_ERR_NULL)
                CHECK(check_command_ok(u), "op %u status %d: u0 = %g %g %g %g", op, s, u[0],
                      u[1], u[2], u[3]);
            break;
        case 5:
            s = tavn_tracker_shift(&tr);
            break;
        case 6:
            k = fz_index(&in, TAVN_TRACKER_N);
            fz_vec(&in, x, X0, TAVN_NX);
            fz_vec(&in, u, U_HOVER, TAVN_NU);
            s = tavn_tracker_set_guess(&tr, k, (flags & 1) ? NULL : x, (flags & 2) ? NULL : u);
            break;
        default:
            k = fz_index(&in, TAVN_TRACKER_N);
            s = tavn_tracker_get_solution(&tr, k, x, (flags & 1) ? NULL : u);
            if (s == TAVN_OK) CHECK(check_finite_vec(x, TAVN_NX), "get_solution x");
            break;
        }
        CHECK(check_known_status(s), "op %u: unknown status %d", op, s);
        CHECK(check_tracker_plan(&tr), "op %u status %d: stored plan not finite", op, s);
    }
    return 0;
}
