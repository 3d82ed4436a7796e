/* Thrust map: see runner_thrust.h. */
#include <math.h>

#include "runner_thrust.h"

int runner_thrust_set(runner_thrust_map *m, double c0, double c1, double g)
{
    double h;
    if (m == 0 || !isfinite(c0) || !isfinite(c1) || !isfinite(g) || !(c1 > 0.0) || !(g > 0.0))
        return -1;
    h = c0 + c1 * g;
    if (!(h > 0.0 && h < 1.0))
        return -1;
    m->c0 = c0;
    m->c1 = c1;
    return 0;
}

int runner_thrust_set_hover(runner_thrust_map *m, double hover_throttle, double g)
{
    if (!isfinite(g) || !(g > 0.0))
        return -1;
    return runner_thrust_set(m, 0.0, hover_throttle / g, g);
}

double runner_thrust_to_throttle(const runner_thrust_map *m, double T, double g)
{
    double thr = m->c0 + m->c1 * (isfinite(T) ? T : g);
    if (!(thr >= 0.0))
        thr = 0.0;     /* also catches NaN */
    if (thr > 1.0)
        thr = 1.0;
    return thr;
}

double runner_throttle_to_thrust(const runner_thrust_map *m, double throttle)
{
    return (throttle - m->c0) / m->c1;
}
