"""The OVS planner's cold start: the PBVS line flown with minimum-jerk timing.

The PBVS poses (:mod:`tavn_gen.pbvs`) are level and move at a constant speed, so they
violate the dynamics at both ends and everywhere in attitude.  This guess keeps their
straight line and yaw but follows s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (τ = t/t_f: at rest at both
ends), with the velocities ṡΔp, the roll and pitch that tilt the thrust to produce the
acceleration a = s̈Δp (body z along a + g e3, at the interpolated yaw; drag ignored), those angles as the
commands, ψ̇_cmd = ṡΔψ and T = |a + g e3|; inputs clipped to their bounds.  This is
the NumPy twin of the C planner's ``cold_start`` (``templates/c/tavn_planner.c``,
checked against it in the tests) and the "same start" IPOPT run of ``tavn-gen bench
planner``; the IPOPT reference itself does better from the PBVS poses.
"""
from __future__ import annotations

import numpy as np

from .pbvs import _check_inputs
from .rotations import unwrap_near
from .trajectory import HOVER_G, Trajectory


def minimum_jerk(x0, x_goal, t_f: float, N: int, g: float = HOVER_G,
                 u_min=None, u_max=None) -> Trajectory:
    """The cold start over N intervals of [0, t_f] from ``x0`` to ``x_goal``."""
    x0, xg, t_f, N = _check_inputs(x0, x_goal, t_f, N)
    xg = xg.copy()
    xg[5] = unwrap_near(xg[5], x0[5])
    d = xg - x0
    tau = np.arange(N + 1) / N
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    sd = 30.0 * tau**2 * (1.0 - tau) ** 2 / t_f
    sdd = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / t_f**2
    ax, ay, az = sdd * d[0], sdd * d[1], sdd * d[2] + g
    psi = x0[5] + s * d[5]
    x = np.zeros((N + 1, 9))
    x[:, 0:3] = x0[:3] + s[:, None] * d[:3]
    x[:, 6:9] = sd[:, None] * d[:3]
    b0 = ax * np.cos(psi) + ay * np.sin(psi)      # a + g e3 in the yawed frame: (b0, b1, az)
    x[:, 4] = np.arctan2(b0, az)
    x[:, 3] = np.arctan2(ax * np.sin(psi) - ay * np.cos(psi), np.hypot(b0, az))
    x[:, 5] = psi
    u = np.stack([x[:N, 3], x[:N, 4], sd[:N] * d[5], np.sqrt(ax**2 + ay**2 + az**2)[:N]], axis=1)
    if u_min is not None or u_max is not None:
        u = np.clip(u, -np.inf if u_min is None else u_min, np.inf if u_max is None else u_max)
    x[0] = x0
    x[N] = xg
    return Trajectory(t=t_f * tau, x=x, u=u, u_hover=np.array([0.0, 0.0, 0.0, g]))
