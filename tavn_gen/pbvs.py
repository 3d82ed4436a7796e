"""PBVS baseline (paper section V, docs/design.md §4): poses linearly interpolated start → goal.

N+1 poses, linear in position and yaw (the goal yaw unwrapped next to the start yaw,
so the turn is the short way), level (roll = pitch = 0); the velocity reference is the
constant Δp/t_f on nodes 0..N−1 and 0 at the goal; u = (0, 0, Δψ/t_f, g).  These are
references for the tracker, not a dynamically feasible trajectory.
"""
from __future__ import annotations


import numpy as np

from .config import NX, check_tf
from .rotations import unwrap_near
from .trajectory import HOVER_G, Trajectory


def _check_inputs(x0, x_goal, t_f, N):
    x0 = np.asarray(x0, dtype=float)
    xg = np.asarray(x_goal, dtype=float)
    for name, a in (("x0", x0), ("x_goal", xg)):
        if a.shape != (NX,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: expected {NX} finite numbers, got {a.tolist()!r}")
    t_f = check_tf(t_f, "t_f")
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ValueError(f"N = {N!r} is out of range; allowed integers >= 1")
    return x0, xg, float(t_f), int(N)


def interpolate(x0, x_goal, t_f: float, N: int, g: float = HOVER_G) -> Trajectory:
    """The PBVS reference: N intervals over [0, t_f] from ``x0`` to ``x_goal``."""
    x0, xg, t_f, N = _check_inputs(x0, x_goal, t_f, N)
    s = np.arange(N + 1) / N
    yaw_g = unwrap_near(xg[5], x0[5])
    dp = xg[:3] - x0[:3]
    dyaw = yaw_g - x0[5]
    x = np.zeros((N + 1, NX))
    x[:, 0:3] = x0[:3] + s[:, None] * dp
    x[:, 5] = x0[5] + s * dyaw
    x[-1, 0:3] = xg[:3]
    x[-1, 5] = yaw_g
    x[:N, 6:9] = dp / t_f
    u = np.tile([0.0, 0.0, dyaw / t_f, g], (N, 1))
    return Trajectory(t=t_f * s, x=x, u=u, u_hover=np.array([0.0, 0.0, 0.0, g]))
