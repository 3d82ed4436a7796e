/* Small numeric helpers shared by the tavn_ solvers (header-only, static inline). */
#ifndef TAVN_UTIL_H
#define TAVN_UTIL_H

#include <math.h>

#include "tavn_status.h"

#define TAVN_TWO_PI 6.283185307179586476925286766559

static inline int tavn_finite(double v) { return v - v == 0.0; }

static inline int tavn_finite_vec(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!(v[i] - v[i] == 0.0)) return 0;
    return 1;
}

/* 0 when every value is finite and within TAVN_INPUT_MAX, else the input status. */
static inline int tavn_check_input(const double *v, int n)
{
    int i;
    if (!tavn_finite_vec(v, n)) return TAVN_ERR_NONFINITE_INPUT;
    for (i = 0; i < n; ++i)
        if (fabs(v[i]) > TAVN_INPUT_MAX) return TAVN_ERR_INPUT_RANGE;
    return TAVN_OK;
}

/* Wrap an angle to (-pi, pi]. */
static inline double tavn_wrap(double a)
{
    double w = fmod(a + 0.5 * TAVN_TWO_PI, TAVN_TWO_PI);
    if (w < 0.0) w += TAVN_TWO_PI;
    w -= 0.5 * TAVN_TWO_PI;
    if (w <= -0.5 * TAVN_TWO_PI) w += TAVN_TWO_PI;
    return w;
}

/* v limited to [lo, hi]; a NaN v gives lo, so a clamped value is always in the box. */
static inline double tavn_clampd(double v, double lo, double hi)
{
    return v >= lo ? (v > hi ? hi : v) : lo;
}

#endif
