/* Bare-metal test object for Cortex-M7: the tracker and the observer in static storage,
 * a few control ticks from main.  Linked with newlib's nosys stubs (.ci/cortex_m7.sh); it
 * proves the generated code compiles, links and needs no OS, heap or I/O.  With
 * -DWITH_PLANNER the planner is linked in as well (for its size). */
#include "tavn_observer.h"
#include "tavn_observer_params.h"
#include "tavn_tracker.h"
#ifdef WITH_PLANNER
#include "tavn_planner.h"
static tavn_planner planner;
#endif

static tavn_tracker tracker;
static tavn_observer observer;
volatile double sink[TAVN_NU];
volatile int status;

int main(void)
{
    double x[TAVN_NX] = {0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double u_ref[TAVN_NU] = {0.0, 0.0, 0.0, 9.81}, u[TAVN_NU], f[3];
    int k, j;
    status = tavn_tracker_init(&tracker);
    status |= tavn_observer_init(&observer, &tavn_observer_default_params);
    status |= tavn_observer_reset(&observer, x);
    for (j = 0; j <= TAVN_TRACKER_N; ++j)
        status |= tavn_tracker_set_reference(&tracker, j, x, j < TAVN_TRACKER_N ? u_ref : 0);
    for (k = 0; k < 10; ++k) {
        status |= tavn_observer_force(&observer, f);
        status |= tavn_tracker_set_disturbance(&tracker, f);
        status |= tavn_tracker_step(&tracker, x, u);
        status |= tavn_observer_predict(&observer, u);
        status |= tavn_observer_update(&observer, x);
        status |= tavn_tracker_shift(&tracker);
        for (j = 0; j < TAVN_NU; ++j) sink[j] = u[j];
    }
#ifdef WITH_PLANNER
    {
        const double xg[TAVN_NX] = {1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
        const double P[3] = {5.0, 0.0, 1.0};
        status |= tavn_planner_init(&planner);
        status |= tavn_planner_solve(&planner, x, xg, P, 5.0);
    }
#endif
    return status;
}
