"""Independent NumPy reference of the controller model (never evaluated through CasADi).

Written from the equations of docs/design.md §2–§3, with its own rotation code path
(:mod:`tavn_gen.rotations`) so that the regression tests compare two derivations.
"""
from __future__ import annotations

import numpy as np

from .camera import Camera
from .config import Config
from .rotations import euler_to_R


def dynamics(cfg: Config, x, u, f_ext) -> np.ndarray:
    """ẋ of paper eq. 2 with the drag rotated back into the world frame."""
    m = cfg.model
    x = np.asarray(x, float)
    R = euler_to_R(x[3], x[4], x[5])
    T = float(u[3])
    v = x[6:9]
    K = np.diag([m.drag_kd, m.drag_kd, 0.0])
    acc = R @ (T * np.array([0.0, 0.0, 1.0]) - T * K @ R.T @ v) + np.asarray(f_ext, float) \
        + np.array([0.0, 0.0, -m.g])
    return np.concatenate([v,
                           [(m.k_roll * u[0] - x[3]) / m.tau_roll,
                            (m.k_pitch * u[1] - x[4]) / m.tau_pitch,
                            u[2]],
                           acc])


def rk4(cfg: Config, x, u, f_ext, h: float, substeps: int) -> np.ndarray:
    x = np.asarray(x, float)
    dt = h / substeps
    for _ in range(substeps):
        k1 = dynamics(cfg, x, u, f_ext)
        k2 = dynamics(cfg, x + dt / 2 * k1, u, f_ext)
        k3 = dynamics(cfg, x + dt / 2 * k2, u, f_ext)
        k4 = dynamics(cfg, x + dt * k3, u, f_ext)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rk4_jacobians(cfg: Config, x, u, f_ext, h: float, substeps: int, eps: float = 1e-6):
    """(A, B) of the RK4 step by central differences (a check independent of AD)."""
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    A = np.empty((9, 9))
    B = np.empty((9, 4))
    for i in range(9):
        d = np.zeros(9)
        d[i] = eps
        A[:, i] = (rk4(cfg, x + d, u, f_ext, h, substeps) - rk4(cfg, x - d, u, f_ext, h, substeps)) / (2 * eps)
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps
        B[:, i] = (rk4(cfg, x, u + d, f_ext, h, substeps) - rk4(cfg, x, u - d, f_ext, h, substeps)) / (2 * eps)
    return A, B


def image_residual(cfg: Config, x, P_world, p_i) -> np.ndarray:
    """H^½ (π(x, P) − p_i): the pinhole within 75° of the optical axis, beyond it (and
    behind the camera) tan θ continued by its Taylor polynomial in cos θ at 75°, written
    out here from θ and the image-plane azimuth (not from the model's expressions)."""
    cam = Camera.from_config(cfg)
    x = np.asarray(x, float)
    Pc = cam.point_in_camera(x, P_world)
    theta = np.arctan2(np.hypot(Pc[0], Pc[1]), Pc[2])
    if theta <= np.deg2rad(75.0):
        pix = cam.project(x, P_world)
    else:
        c0, c = np.cos(np.deg2rad(75.0)), np.cos(theta)
        s0 = np.sin(np.deg2rad(75.0))
        # d/dc tan(acos c) = -1/(c² s), d²/dc² = 2/(c³ s) - 1/(c s³), s = sqrt(1 - c²)
        t = c0 - c
        rho = np.tan(np.deg2rad(75.0)) + t / (c0**2 * s0) + 0.5 * t * t * (
            2.0 / (c0**3 * s0) - 1.0 / (c0 * s0**3))
        az = np.arctan2(Pc[1], Pc[0])
        pix = np.array([cam.K[0, 0] * rho * np.cos(az) + cam.K[0, 2],
                        cam.K[1, 1] * rho * np.sin(az) + cam.K[1, 2]])
    return np.sqrt(np.diag(cfg.H)) * (pix - np.asarray(p_i, float))
