/* libFuzzer harness: the disturbance observer driven by call sequences decoded from the
 * input.  Invariants after every call: a status from the shared table (its own range);
 * on success the estimate finite with |f_ext| <= f_max; on an error the state unchanged. */
#include "fuzz_input.h"
#include "tavn_check.h"
#include "tavn_observer.h"
#include "tavn_observer_params.h"

#define MAX_CALLS 64

static const double Y0[TAVN_OBSERVER_NY] = {8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0};
static const double U_HOVER[TAVN_OBSERVER_NU] = {0.0, 0.0, 0.0, 9.81};

static tavn_observer obs;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fz_in in = {data, size};
    tavn_observer_params prm = tavn_observer_default_params;
    tavn_observer before;
    double y[TAVN_OBSERVER_NY], u[TAVN_OBSERVER_NU], f[3], z[TAVN_OBSERVER_NZ];
    static double cov[TAVN_OBSERVER_NZ * TAVN_OBSERVER_NZ];
    int calls, s, i;
    unsigned op, flags;
    memset(&obs, 0, sizeof obs);
    for (calls = 0; calls < MAX_CALLS && in.n; ++calls) {
        op = fz_u8(&in) % 6;
        flags = fz_u8(&in);
        memcpy(&before, &obs, sizeof obs);
        switch (op) {
        case 0:
            if (flags & 2) {
                double *fields[11];   /* one fuzzed parameter */
                int which = (int)(fz_u8(&in) % 11);
                fields[0] = &prm.dt, fields[1] = &prm.g, fields[2] = &prm.drag_kd;
                fields[3] = &prm.q_vel, fields[4] = &prm.q_force, fields[5] = &prm.r_pos;
                fields[6] = &prm.r_vel, fields[7] = &prm.init_std_pos;
                fields[8] = &prm.init_std_vel, fields[9] = &prm.init_std_force;
                fields[10] = &prm.f_max;
                *fields[which] = fz_double(&in, *fields[which]);
            }
            s = tavn_observer_init(&obs, (flags & 1) ? NULL : &prm);
            break;
        case 1:
            fz_vec(&in, y, Y0, TAVN_OBSERVER_NY);
            s = tavn_observer_reset(&obs, (flags & 1) ? NULL : y);
            break;
        case 2:
            fz_vec(&in, y, Y0, TAVN_OBSERVER_NY);
            s = tavn_observer_update(&obs, (flags & 1) ? NULL : y);
            break;
        case 3:
            fz_vec(&in, u, U_HOVER, TAVN_OBSERVER_NU);
            s = tavn_observer_predict(&obs, (flags & 1) ? NULL : u);
            break;
        case 4:
            s = tavn_observer_force(&obs, (flags & 1) ? NULL : f);
            if (s == TAVN_OBSERVER_OK) {
                /* |f| with its squares scaled (a plain sum underflows below ~1e-154) */
                double m = fmax(fabs(f[0]), fmax(fabs(f[1]), fabs(f[2]))), n = 0.0;
                CHECK(check_finite_vec(f, 3), "force not finite");
                if (m > 0.0)
                    n = m * sqrt((f[0] / m) * (f[0] / m) + (f[1] / m) * (f[1] / m)
                                 + (f[2] / m) * (f[2] / m));
                CHECK(n <= obs.params.f_max * (1.0 + 1e-12), "|f| above f_max");
            }
            break;
        default:
            s = tavn_observer_state(&obs, z, (flags & 1) ? NULL : cov);
            if (s == TAVN_OBSERVER_OK)
                CHECK(check_finite_vec(z, TAVN_OBSERVER_NZ)
                      && check_finite_vec(cov, TAVN_OBSERVER_NZ * TAVN_OBSERVER_NZ),
                      "state not finite");
            break;
        }
        CHECK(check_known_status(s), "op %u: unknown status %d", op, s);
        if (s != TAVN_OBSERVER_OK)
            CHECK(memcmp(&before, &obs, sizeof obs) == 0, "op %u status %d changed the state",
                  op, s);
        for (i = 0; i < TAVN_OBSERVER_NZ; ++i)
            CHECK(isfinite(obs.z[i]), "stored state not finite");
    }
    return 0;
}
