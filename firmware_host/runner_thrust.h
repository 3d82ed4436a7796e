/* Thrust map: the tracker's mass-normalised thrust T (m/s^2) <-> the autopilot's
 * normalised throttle 0..1 of SET_ATTITUDE_TARGET.thrust.
 *
 *     throttle = c0 + c1 * T        (clamped to [0, 1])
 *
 * "hover throttle h" is the first-order map c0 = 0, c1 = h / g.  The map drifts with
 * the battery; fit c0, c1 from logs (thrust setpoint against vertical acceleration). */
#ifndef RUNNER_THRUST_H
#define RUNNER_THRUST_H

typedef struct {
    double c0, c1;
} runner_thrust_map;

/* 0 when c0, c1 are finite, c1 > 0 and hover (T = g) maps strictly inside (0, 1);
 * -1 otherwise (the map is left unchanged) */
int runner_thrust_set(runner_thrust_map *m, double c0, double c1, double g);
int runner_thrust_set_hover(runner_thrust_map *m, double hover_throttle, double g);
/* throttle for T, clamped to [0, 1] (a non-finite T gives the hover throttle) */
double runner_thrust_to_throttle(const runner_thrust_map *m, double T, double g);
/* T for a throttle (the inverse, what the SIL plant applies) */
double runner_throttle_to_thrust(const runner_thrust_map *m, double throttle);

#endif
