/* libFuzzer harness: the OVS planner driven by call sequences decoded from the input.
 * Invariants after every call: a status from the table; the stored plan finite with
 * every stored command inside [u_min, u_max]. */
#include "fuzz_input.h"
#include "tavn_check.h"
#include "tavn_planner_params.h"

#define MAX_CALLS 12
#define MAX_SOLVES 2

static const double X0[TAVN_NX] = {8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0};
static const double XG[TAVN_NX] = {6.0, 2.0, 9.4, 0.0, 0.0, 1.57, 0.0, 0.0, 0.0};
static const double TARGET[3] = {5.948112675780602, 5.908813041766038, 7.971919426697325};
static const double U_HOVER[TAVN_NU] = {0.0, 0.0, 0.0, 9.81};

static tavn_planner pl;

static int commands_in_box(void)
{
    double u[TAVN_NU];
    int k, i;
    for (k = 0; k < TAVN_PLANNER_N; ++k) {
        tavn_planner_get_solution(&pl, k, NULL, u);
        for (i = 0; i < TAVN_NU; ++i)
            if (!(u[i] >= tavn_planner_u_min[i] && u[i] <= tavn_planner_u_max[i])) return 0;
    }
    return 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fz_in in = {data, size};
    double x0[TAVN_NX], xg[TAVN_NX], P[3], x[TAVN_NX], u[TAVN_NU], tf, kkt, obj, dfc;
    int calls, solves = 0, s, k, it, qpi;
    unsigned op, flags;
    CHECK(tavn_planner_init(&pl) == TAVN_OK, "init");
    for (calls = 0; calls < MAX_CALLS && in.n; ++calls) {
        op = fz_u8(&in) % 6;
        flags = fz_u8(&in);
        switch (op) {
        case 0:
            fz_vec(&in, x0, X0, TAVN_NX);
            fz_vec(&in, xg, XG, TAVN_NX);
            fz_vec(&in, P, TARGET, 3);
            tf = fz_double(&in, 6.6);
            if (solves++ >= MAX_SOLVES) {   /* bound the time per input */
                s = TAVN_OK;
                break;
            }
            s = tavn_planner_solve(&pl, (flags & 1) ? NULL : x0, (flags & 2) ? NULL : xg,
                                   (flags & 4) ? NULL : P, tf);
            break;
        case 1:
            fz_vec(&in, x0, X0, TAVN_NX);
            fz_vec(&in, xg, XG, TAVN_NX);
            tf = fz_double(&in, 6.6);
            s = tavn_planner_cold_start(&pl, (flags & 1) ? NULL : x0, (flags & 2) ? NULL : xg, tf);
            break;
        case 2:
            k = fz_index(&in, TAVN_PLANNER_N);
            fz_vec(&in, x, X0, TAVN_NX);
            fz_vec(&in, u, U_HOVER, TAVN_NU);
            s = tavn_planner_set_guess(&pl, k, (flags & 1) ? NULL : x, (flags & 2) ? NULL : u);
            break;
        case 3:
            s = tavn_planner_reset(&pl);
            break;
        case 4:
            k = fz_index(&in, TAVN_PLANNER_N);
            s = tavn_planner_get_solution(&pl, k, (flags & 1) ? NULL : x, (flags & 2) ? NULL : u);
            break;
        default:
            s = tavn_planner_stats(&pl, &it, &kkt, &obj, &dfc, &qpi);
            break;
        }
        CHECK(check_known_status(s), "op %u: unknown status %d", op, s);
        CHECK(check_planner_plan(&pl), "op %u status %d: stored plan not finite", op, s);
        CHECK(commands_in_box(), "op %u status %d: a stored command outside the box", op, s);
    }
    return 0;
}
