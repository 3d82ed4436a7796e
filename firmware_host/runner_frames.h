/* Frame conversions at the MAVLink boundary: world ENU <-> NED, body FLU <-> FRD.
 *
 * Positions and velocities: ENU (e, n, u) <-> NED (n, e, -u), FLU (f, l, u) <-> FRD
 * (f, -l, -u).  Attitude: R_NED_FRD = M * R_ENU_FLU * D with M = R_NED_ENU (x and y
 * swapped, z negated) and D = R_FLU_FRD = diag(1, -1, -1).  Quaternions are (w, x, y, z)
 * and rotate body vectors into the world (q_A_B maps B coordinates to A); ZYX Euler
 * angles (yaw, pitch, roll) as everywhere in tavn-gen.  Pure functions, no state. */
#ifndef RUNNER_FRAMES_H
#define RUNNER_FRAMES_H

/* v_out = the same vector in the other world frame (ENU <-> NED, its own inverse) */
void runner_enu_ned(const double v[3], double out[3]);
/* the same vector in the other body frame (FLU <-> FRD, its own inverse) */
void runner_flu_frd(const double v[3], double out[3]);
/* rotation matrix (row-major) <-> unit quaternion (w, x, y, z), w >= 0 */
void runner_q_to_R(const double q[4], double R[9]);
void runner_R_to_q(const double R[9], double q[4]);
/* q_NED_FRD from q_ENU_FLU and back (the same map: M and D are their own inverses) */
void runner_q_enu_flu_to_ned_frd(const double q_enu_flu[4], double q_ned_frd[4]);
void runner_q_ned_frd_to_enu_flu(const double q_ned_frd[4], double q_enu_flu[4]);
/* ZYX Euler angles (roll, pitch, yaw) <-> rotation / quaternion */
void runner_euler_from_R(const double R[9], double rpy[3]);
void runner_q_from_euler(const double rpy[3], double q[4]);
/* out = R v (R row-major) and out = R^T v */
void runner_mat_vec(const double R[9], const double v[3], double out[3]);
void runner_mat_t_vec(const double R[9], const double v[3], double out[3]);
/* normalise q in place; returns its norm before (0 leaves q untouched) */
double runner_q_normalise(double q[4]);

#endif
