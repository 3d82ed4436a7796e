"""The target as the vehicle knows it: detections (simulated or from the camera) and a
constant-velocity prediction of a (moving) tag, and the goal pose that moves with it.

* detection models: ``detect`` — the paper's (the eq. 3 goal of the true tag perturbed by
  the scenario's w, and the tag that goal implies); ``camera_detect`` — a rendered image
  of the tag located by OpenCV (:mod:`tavn_gen.vision`), with a range-dependent std;
* :class:`TargetPredictor` — the Kalman filter the re-planner feeds with detections;
* :class:`MovingGoal` — the eq. 3 hover pose relative to a tag moving at constant velocity.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import Camera
from .config import Config
from .goal import target_from_detection
from .rotations import rot_z, wrap_angle


def detected_target(cfg: Config, x_goal, desired_view) -> np.ndarray:
    """The tag centre a goal implies (eq. 3 inverted): p_goal + Rz(ψ_g)(p_CB + R_BC d_T^C)."""
    cam = Camera.from_config(cfg)
    xg = np.asarray(x_goal, float)
    return xg[:3] + rot_z(xg[5]) @ (cam.p_cb + cam.R_bc @ np.asarray(desired_view, float))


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


def detection_std(cfg: Config, scenario) -> np.ndarray:
    """Standard deviations of a detected tag (x, y, z in m, facing yaw in rad) under the
    scenario's detection model (goal noise w, the tag the goal implies): horizontally the
    goal's σ_xy plus the yaw noise through the lever |c_xy| of c = p_CB + R_BC d_T^C
    (an isotropic bound), vertically σ_z; floored at 1 mm / 1 mrad."""
    cam = Camera.from_config(cfg)
    c = cam.p_cb + cam.R_bc @ np.asarray(scenario.desired_view, float)
    sx, sy, sz, syaw = scenario.detection_noise.std
    sh = math.sqrt(max(sx, sy) ** 2 + (math.hypot(c[0], c[1]) * syaw) ** 2)
    return np.maximum([sh, sh, sz, syaw], [1e-3, 1e-3, 1e-3, 1e-3])


def detect(cfg: Config, scenario, t: float, rng: np.random.Generator):
    """(tag centre, facing yaw) of one noisy detection at time t (the model of
    ``Scenario.goal``: the eq. 3 goal of the true tag at t plus w, the tag it implies)."""
    xg = scenario.goal_at(cfg, t)
    xg[[0, 1, 2, 5]] += rng.normal(0.0, 1.0, 4) * scenario.detection_noise.std
    return detected_target(cfg, xg, scenario.desired_view), float(xg[5] - math.pi)


def camera_std(distance: float) -> np.ndarray:
    """Std of a camera detection (x, y, z in m, facing yaw in rad) at a range: an empirical
    fit to the rendered-tag detections of :mod:`tavn_gen.vision` (1 m tag, VI-Sensor):
    position grows linearly with range, the facing (planar-pose ambiguity of a small
    square) quadratically, about 1 cm / 1.5° at 4 m and 6 cm / 15° at 18 m."""
    sp = 0.005 + 0.003 * distance
    return np.array([sp, sp, sp, 0.01 + 0.0008 * distance * distance])


def camera_detect(cfg: Config, scenario, t: float, x_true, x_est, rng: np.random.Generator):
    """(tag centre, facing yaw, std) from one rendered camera image of the true tag at t,
    seen from the true state and located with the estimated state (eq. 3's p, R); None
    when OpenCV finds no tag (out of view, clipped by the border, too small)."""
    from .vision import TagCamera
    tag = scenario.target
    tc = TagCamera(cfg, scenario.target_at(t), float(scenario.facing_at(t)), tag.size,
                   tag.tag_id)
    det = tc.detect(tc.render(x_true, rng))
    if det is None:
        return None
    P, facing = target_from_detection(tc.camera, x_est, det.p_T_C, det.R_C_T)
    return P, facing, camera_std(float(np.linalg.norm(det.p_T_C)))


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
