/* Invariants shared by the C hardening driver and the fuzz harnesses: a status is one of
 * the table's, a command is finite and inside [u_min, u_max], a stored plan is finite.
 * Include after the tavn_ headers; failures print and abort (test code, not library). */
#ifndef TAVN_CHECK_H
#define TAVN_CHECK_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tavn_planner.h"
#include "tavn_status.h"
#include "tavn_tracker.h"
#include "tavn_tracker_params.h"

#define CHECK(cond, ...)                                                      \
    do {                                                                      \
        if (!(cond)) {                                                        \
            fprintf(stderr, "%s:%d: check failed: %s: ", __FILE__, __LINE__, #cond); \
            fprintf(stderr, __VA_ARGS__);                                     \
            fprintf(stderr, "\n");                                            \
            abort();                                                          \
        }                                                                     \
    } while (0)

static int check_known_status(int s)
{
    return strcmp(tavn_status_string(s), "unknown status") != 0;
}

static int check_finite_vec(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static int check_command_ok(const double *u)
{
    int i;
    for (i = 0; i < TAVN_NU; ++i)
        if (!isfinite(u[i]) || u[i] < tavn_tracker_u_min[i] || u[i] > tavn_tracker_u_max[i])
            return 0;
    return 1;
}

/* every stored x (and u below N) of the planner is finite */
static int check_planner_plan(const tavn_planner *p)
{
    double x[TAVN_NX], u[TAVN_NU];
    int k;
    for (k = 0; k <= TAVN_PLANNER_N; ++k) {
        if (tavn_planner_get_solution(p, k, x, u) != TAVN_OK) return 0;
        if (!check_finite_vec(x, TAVN_NX)) return 0;
        if (k < TAVN_PLANNER_N && !check_finite_vec(u, TAVN_NU)) return 0;
    }
    return 1;
}

static int check_tracker_plan(const tavn_tracker *t)
{
    double x[TAVN_NX], u[TAVN_NU];
    int k;
    for (k = 0; k <= TAVN_TRACKER_N; ++k) {
        if (tavn_tracker_get_solution(t, k, x, k < TAVN_TRACKER_N ? u : NULL) != TAVN_OK)
            return 0;
        if (!check_finite_vec(x, TAVN_NX)) return 0;
        if (k < TAVN_TRACKER_N && !check_finite_vec(u, TAVN_NU)) return 0;
    }
    return 1;
}

#endif
