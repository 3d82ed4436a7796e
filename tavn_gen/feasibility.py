"""The shortest t_f worth planning for: a lower bound on the OVS move's duration.

NumPy twin of the C planner's ``tavn_planner_min_tf`` (checked against it in the tests).
The vehicle is a point mass whose horizontal acceleration is at most g·tan(tilt) with
the largest tilt the attitude limits hold (both angles at their limit, times k) and at
most √(T_max² − g²); it climbs with T_max − g and descends with g − T_min.  Each of the
move along the horizontal line, the sideways start velocity and the climb is a
rest-to-rest (from x0's velocity) minimum-time double integrator; the yaw turn takes
|Δψ|/ψ̇_max.  The bound is the largest of these: attitude lag, drag and the coupling of
the axes only lengthen a real flight, so no input sequence within the limits reaches the
goal sooner.
"""
from __future__ import annotations

import math

import numpy as np

from .config import NX, Config, ConfigError, check_tf
from .rotations import wrap_angle


class InfeasibleTimeError(ConfigError):
    """t_f is below what the input limits allow for the move (the CLI exits 2)."""


def _min_time_1d(d: float, v: float, a1: float, a2: float) -> float:
    """Minimum time from distance-to-go d, velocity v (towards the goal positive) to rest
    at the goal, accelerating with at most a1 towards it and a2 away from it."""
    if d < 0.0:
        d, v, a1, a2 = -d, -v, a2, a1
    if v > 0.0 and v * v / (2.0 * a2) > d:          # overshoots: brake, then come back
        o = v * v / (2.0 * a2) - d
        vp = math.sqrt(2.0 * o / (1.0 / a2 + 1.0 / a1))
        return v / a2 + vp / a2 + vp / a1
    vp = math.sqrt((2.0 * d + v * v / a1) / (1.0 / a1 + 1.0 / a2))
    return (vp - v) / a1 + vp / a2


def min_tf(cfg: Config, x0, x_goal) -> float:
    """The shortest t_f (s) in which the limits of ``cfg`` can take x0 to x_goal."""
    x0 = np.asarray(x0, float).reshape(-1)
    xg = np.asarray(x_goal, float).reshape(-1)
    if x0.size != NX or xg.size != NX or not (np.all(np.isfinite(x0)) and np.all(np.isfinite(xg))):
        raise ValueError(f"x0, x_goal: expected {NX} finite numbers each")
    g = cfg.model.g
    umin, umax = np.asarray(cfg.u_min, float), np.asarray(cfg.u_max, float)
    tr = min(1.5, cfg.model.k_roll * max(abs(umin[0]), abs(umax[0])))
    tp = min(1.5, cfg.model.k_pitch * max(abs(umin[1]), abs(umax[1])))
    ah = g * math.tan(math.acos(math.cos(tr) * math.cos(tp)))
    m = umax[3] ** 2 - g * g
    if m > 0.0:
        ah = min(ah, math.sqrt(m))
    aup, adn = umax[3] - g, max(g - umin[3], 1e-9)
    if not (ah > 1e-9 and aup > 1e-9):
        from .codegen import PLANNER_TF_MAX
        return float(PLANNER_TF_MAX)
    dx, dy = xg[0] - x0[0], xg[1] - x0[1]
    dh = math.hypot(dx, dy)
    ex, ey = (dx / dh, dy / dh) if dh > 1e-12 else (1.0, 0.0)
    t = max(_min_time_1d(dh, x0[6] * ex + x0[7] * ey, ah, ah),
            _min_time_1d(0.0, x0[7] * ex - x0[6] * ey, ah, ah),
            _min_time_1d(xg[2] - x0[2], x0[8], aup, adn),
            abs(wrap_angle(xg[5] - x0[5])) / max(abs(umin[2]), abs(umax[2])))
    return float(t)


def check_min_tf(cfg: Config, x0, x_goal, t_f: float, what: str = "t_f") -> float:
    """t_f, or :class:`InfeasibleTimeError` (one line, with the figure) below :func:`min_tf`."""
    t_f = check_tf(t_f, "t_f")
    t_min = min_tf(cfg, x0, x_goal)
    if t_f < t_min:
        raise InfeasibleTimeError(
            f"{what} = {t_f:g} s is below the shortest feasible time for this move, "
            f"{t_min:.2f} s (from the input limits of config {cfg.name!r}); allowed t_f >= {t_min:.2f} s")
    return t_min
