"""Independent NumPy oracles of the onboard core (firmware_host/tavn_onboard): the
constant-velocity target filter, the moving goal and the reference sampling of the
flight loop, as the Python host flew them before the core (kept for the tests only)."""
import math

import numpy as np

from tavn_gen.camera import Camera
from tavn_gen.config import Config
from tavn_gen.rotations import wrap_angle


class TargetPredictor:
    """Constant-velocity Kalman filter of the tag from successive detections.

    Four independent channels (x, y, z of the tag centre, facing yaw), each with the
    state (value, rate), the discrete white-noise-acceleration model

        F = [[1, Δt], [0, 1]],   Q = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]]

    (q = ``accel_std``² for x, y, z (default 5 cm/s²: a slowly driving vehicle), ``yaw_accel_std``² for the yaw) and the measurement
    of the value with variance ``meas_std``².  The first detection initialises the value
    exactly (its variance = the measurement's) and the rate at 0 with the prior standard
    deviation ``rate_prior_std`` (m/s for x, y, z, rad/s for the yaw; default 1 m/s, and
    0.1 rad/s since tags on vehicles seldom turn fast: two facing detections 0.2 s apart
    would otherwise predict a turn of a radian over a 7 s manoeuvre): one detection
    predicts a static target.  Yaw innovations are wrapped to (−π, π].  With q = 0 and a
    broad rate prior the estimate is the least-squares line through the detections.
    """

    def __init__(self, meas_std, accel_std: float = 0.05, yaw_accel_std: float = 0.01,
                 rate_prior_std=(1.0, 1.0, 1.0, 0.1)):
        r = np.asarray(meas_std, float)
        if r.shape != (4,) or not np.all(np.isfinite(r)) or not np.all(r > 0):
            raise ValueError(f"meas_std = {meas_std!r}: expected 4 finite numbers > 0 "
                             "(x, y, z in m, yaw in rad)")
        for name, v in (("accel_std", accel_std), ("yaw_accel_std", yaw_accel_std)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be finite and >= 0")
        rp = np.broadcast_to(np.asarray(rate_prior_std, float), (4,)).copy()
        if not (np.all(np.isfinite(rp)) and np.all(rp > 0)):
            raise ValueError(f"rate_prior_std = {rate_prior_std!r}: must be finite and > 0")
        self.R = r * r
        self.q = np.array([accel_std ** 2] * 3 + [yaw_accel_std ** 2])
        self.rate_prior_var = rp * rp
        self.t = None
        self.n = 0
        self.x = np.zeros((4, 2))          # per channel (value, rate)
        self.P = np.zeros((4, 2, 2))

    def _propagate(self, dt: float):
        if dt < 0:
            raise ValueError(f"TargetPredictor: detections must come in time order (Δt = {dt})")
        x = self.x.copy()
        x[:, 0] += dt * x[:, 1]
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Qb = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        P = F @ self.P @ F.T + self.q[:, None, None] * Qb
        return x, P

    def update(self, t: float, target_world, facing_yaw: float, meas_std=None) -> None:
        """Fuse one detection taken at time t: tag centre (3,) and facing yaw (rad);
        ``meas_std`` (4) overrides the filter's measurement std for this detection."""
        z = np.array([*np.asarray(target_world, float), float(facing_yaw)])
        if z.shape != (4,) or not np.all(np.isfinite(z)) or not math.isfinite(t):
            raise ValueError("TargetPredictor.update: t, target (3) and facing yaw must be finite")
        R = self.R
        if meas_std is not None:
            r = np.asarray(meas_std, float)
            if r.shape != (4,) or not np.all(np.isfinite(r)) or not np.all(r > 0):
                raise ValueError(f"meas_std = {meas_std!r}: expected 4 finite numbers > 0")
            R = r * r
        if self.n == 0:
            self.x[:, 0], self.x[:, 1] = z, 0.0
            self.P[:] = 0.0
            self.P[:, 0, 0], self.P[:, 1, 1] = R, self.rate_prior_var
        else:
            x, P = self._propagate(t - self.t)
            y = z - x[:, 0]
            y[3] = wrap_angle(y[3])
            S = P[:, 0, 0] + R
            K = P[:, :, 0] / S[:, None]                   # (4, 2)
            x += K * y[:, None]
            P = P - K[:, :, None] * P[:, 0, None, :]      # (I − K H) P, H = [1, 0]
            self.x, self.P = x, 0.5 * (P + np.transpose(P, (0, 2, 1)))
        self.t = float(t)
        self.n += 1

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(position (3,), velocity (3,), facing yaw, yaw rate) predicted at time t."""
        if self.n == 0:
            raise ValueError("TargetPredictor.predict: no detection yet")
        dt = float(t) - self.t
        v = self.x[:, 1]
        p = self.x[:, 0] + dt * v
        return p[:3].copy(), v[:3].copy(), float(p[3]), float(v[3])

    def std(self, t: float) -> np.ndarray:
        """Predicted standard deviations of (x, y, z, yaw) at time t >= the last detection."""
        _, P = self._propagate(float(t) - self.t)
        return np.sqrt(P[:, 0, 0])

    def rate_std(self) -> np.ndarray:
        """Standard deviations of the estimated rates (vx, vy, vz, yaw rate) now."""
        return np.sqrt(self.P[:, 1, 1])


class MovingGoal:
    """The eq. 3 hover pose relative to a target moving at constant velocity and yaw rate:
    from the prediction (position P, velocity v, facing ψ, rate ψ̇) valid at time t_e."""

    def __init__(self, cfg: Config, desired_view, t_e: float, P, v, facing: float,
                 yaw_rate: float):
        cam = Camera.from_config(cfg)
        self.c = cam.p_cb + cam.R_bc @ np.asarray(desired_view, float)
        self.t_e, self.P, self.v = float(t_e), np.asarray(P, float), np.asarray(v, float)
        self.facing, self.yaw_rate, self.g = float(facing), float(yaw_rate), cfg.model.g

    def sample(self, tq) -> tuple[np.ndarray, np.ndarray]:
        """(x (M, 9), u (M, 4)) at times tq (M,); the yaw is continuous (not wrapped)."""
        dt = np.asarray(tq, float) - self.t_e
        yaw = self.facing + math.pi + self.yaw_rate * dt
        cy, sy = np.cos(yaw), np.sin(yaw)
        c = self.c
        x = np.zeros((dt.size, 9))
        x[:, 0:3] = self.P + dt[:, None] * self.v
        x[:, 0] -= cy * c[0] - sy * c[1]
        x[:, 1] -= sy * c[0] + cy * c[1]
        x[:, 2] -= c[2]
        x[:, 5] = yaw
        x[:, 6:9] = self.v
        x[:, 6] += self.yaw_rate * (sy * c[0] + cy * c[1])
        x[:, 7] -= self.yaw_rate * (cy * c[0] - sy * c[1])
        u = np.tile([0.0, 0.0, self.yaw_rate, self.g], (dt.size, 1))
        return x, u

    def state(self, t: float) -> np.ndarray:
        return self.sample(np.array([float(t)]))[0][0]


class FlightReference:
    """The tracker's reference in flight time: a plan started at ``t0`` (its time 0) and,
    after its end, ``after`` (a :class:`MovingGoal`) when given, else the plan's hold."""

    def __init__(self, plan, t0: float = 0.0, after=None):
        self.plan, self.t0 = plan, float(t0)
        self.set_after(after)

    @property
    def t_end(self) -> float:
        return self.t0 + self.plan.t_f

    def set_after(self, after) -> None:
        self.after = after
        self.yaw_shift = 0.0
        if after is not None:      # the goal's yaw next to the plan's last yaw
            d = self.plan.x[-1, 5] - after.state(self.t_end)[5]
            self.yaw_shift = 2.0 * math.pi * round(d / (2.0 * math.pi))

    def sample(self, tq):
        tq = np.asarray(tq, float)
        x, u = self.plan.sample(tq - self.t0)
        if self.after is not None:
            m = np.atleast_1d(tq > self.t_end)
            if m.any():
                xa, ua = self.after.sample(np.atleast_1d(tq)[m])
                xa[:, 5] += self.yaw_shift
                x, u = np.atleast_2d(x), np.atleast_2d(u)
                x[m], u[m] = xa, ua
                if tq.ndim == 0:
                    x, u = x[0], u[0]
        return x, u

    def tracker_references(self, t: float, yaw_c: float, N: int, dt_pred: float):
        """(X (N+1, 9), U (N, 4)) the tracker gets at t: sampled at t + k dt_pred, the yaw
        shifted by 2 pi n next to the estimate's continuous yaw ``yaw_c``."""
        xr, ur = self.sample(t + dt_pred * np.arange(N + 1))
        shift = 2.0 * math.pi * round((yaw_c - xr[0, 5]) / (2.0 * math.pi))
        xr = xr.copy()
        xr[:, 5] += shift
        return xr, ur[:N]
