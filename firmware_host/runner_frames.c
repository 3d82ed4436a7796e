/* Frame conversions: see runner_frames.h. */
#include <math.h>

#include "runner_frames.h"

void runner_enu_ned(const double v[3], double out[3])
{
    double a = v[0], b = v[1], c = v[2];
    out[0] = b;
    out[1] = a;
    out[2] = -c;
}

void runner_flu_frd(const double v[3], double out[3])
{
    double a = v[0], b = v[1], c = v[2];
    out[0] = a;
    out[1] = -b;
    out[2] = -c;
}

void runner_q_to_R(const double q[4], double R[9])
{
    double w = q[0], x = q[1], y = q[2], z = q[3];
    R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - w * z);     R[2] = 2 * (x * z + w * y);
    R[3] = 2 * (x * y + w * z);     R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - w * x);
    R[6] = 2 * (x * z - w * y);     R[7] = 2 * (y * z + w * x);     R[8] = 1 - 2 * (x * x + y * y);
}

void runner_R_to_q(const double R[9], double q[4])
{
    /* Shepperd: from the largest of w, x, y, z, so no division by a small number */
    double t = R[0] + R[4] + R[8], s;
    if (t >= R[0] && t >= R[4] && t >= R[8]) {
        s = 2.0 * sqrt(1.0 + t);
        q[0] = 0.25 * s;
        q[1] = (R[7] - R[5]) / s;
        q[2] = (R[2] - R[6]) / s;
        q[3] = (R[3] - R[1]) / s;
    } else if (R[0] >= R[4] && R[0] >= R[8]) {
        s = 2.0 * sqrt(1.0 + R[0] - R[4] - R[8]);
        q[0] = (R[7] - R[5]) / s;
        q[1] = 0.25 * s;
        q[2] = (R[1] + R[3]) / s;
        q[3] = (R[2] + R[6]) / s;
    } else if (R[4] >= R[8]) {
        s = 2.0 * sqrt(1.0 - R[0] + R[4] - R[8]);
        q[0] = (R[2] - R[6]) / s;
        q[1] = (R[1] + R[3]) / s;
        q[2] = 0.25 * s;
        q[3] = (R[5] + R[7]) / s;
    } else {
        s = 2.0 * sqrt(1.0 - R[0] - R[4] + R[8]);
        q[0] = (R[3] - R[1]) / s;
        q[1] = (R[2] + R[6]) / s;
        q[2] = (R[5] + R[7]) / s;
        q[3] = 0.25 * s;
    }
    if (q[0] < 0) {
        q[0] = -q[0]; q[1] = -q[1]; q[2] = -q[2]; q[3] = -q[3];
    }
    runner_q_normalise(q);
}

/* R' = M R D: M swaps rows 0/1 and negates row 2, D negates columns 1 and 2 */
static void world_body_swap(const double R[9], double out[9])
{
    int c;
    for (c = 0; c < 3; ++c) {
        double s = c == 0 ? 1.0 : -1.0;
        out[0 * 3 + c] = s * R[1 * 3 + c];
        out[1 * 3 + c] = s * R[0 * 3 + c];
        out[2 * 3 + c] = -s * R[2 * 3 + c];
    }
}

void runner_q_enu_flu_to_ned_frd(const double q_enu_flu[4], double q_ned_frd[4])
{
    double R[9], S[9];
    runner_q_to_R(q_enu_flu, R);
    world_body_swap(R, S);
    runner_R_to_q(S, q_ned_frd);
}

void runner_q_ned_frd_to_enu_flu(const double q_ned_frd[4], double q_enu_flu[4])
{
    runner_q_enu_flu_to_ned_frd(q_ned_frd, q_enu_flu);
}

void runner_euler_from_R(const double R[9], double rpy[3])
{
    double s = -R[6];
    if (s > 1.0) s = 1.0;
    if (s < -1.0) s = -1.0;
    rpy[0] = atan2(R[7], R[8]);
    rpy[1] = asin(s);
    rpy[2] = atan2(R[3], R[0]);
}

void runner_q_from_euler(const double rpy[3], double q[4])
{
    double cr = cos(0.5 * rpy[0]), sr = sin(0.5 * rpy[0]);
    double cp = cos(0.5 * rpy[1]), sp = sin(0.5 * rpy[1]);
    double cy = cos(0.5 * rpy[2]), sy = sin(0.5 * rpy[2]);
    q[0] = cy * cp * cr + sy * sp * sr;
    q[1] = cy * cp * sr - sy * sp * cr;
    q[2] = cy * sp * cr + sy * cp * sr;
    q[3] = sy * cp * cr - cy * sp * sr;
    if (q[0] < 0) {
        q[0] = -q[0]; q[1] = -q[1]; q[2] = -q[2]; q[3] = -q[3];
    }
}

void runner_mat_vec(const double R[9], const double v[3], double out[3])
{
    double a = v[0], b = v[1], c = v[2];
    out[0] = R[0] * a + R[1] * b + R[2] * c;
    out[1] = R[3] * a + R[4] * b + R[5] * c;
    out[2] = R[6] * a + R[7] * b + R[8] * c;
}

void runner_mat_t_vec(const double R[9], const double v[3], double out[3])
{
    double a = v[0], b = v[1], c = v[2];
    out[0] = R[0] * a + R[3] * b + R[6] * c;
    out[1] = R[1] * a + R[4] * b + R[7] * c;
    out[2] = R[2] * a + R[5] * b + R[8] * c;
}

double runner_q_normalise(double q[4])
{
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (n > 0.0 && isfinite(n)) {
        q[0] /= n; q[1] /= n; q[2] /= n; q[3] /= n;
    }
    return n;
}
