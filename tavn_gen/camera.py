"""Pinhole camera on the body (docs/design.md §3), NumPy: projection and re-projection error.

P_C = R_BCᵀ (R_IBᵀ (P_I − p) − p_CB);  pixel = (fx X/Z + cx, fy Y/Z + cy).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config
from .rotations import euler_to_R


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    K: np.ndarray
    p_cb: np.ndarray
    R_bc: np.ndarray

    @classmethod
    def from_config(cls, cfg: Config) -> "Camera":
        c = cfg.camera
        return cls(c.width, c.height, c.K, np.array(c.p_cb, float), np.array(c.R_bc, float))

    def point_in_camera(self, x: np.ndarray, P_world: np.ndarray) -> np.ndarray:
        """World point expressed in the optical frame of the camera on a vehicle in state x."""
        R_ib = euler_to_R(x[3], x[4], x[5])
        return self.R_bc.T @ (R_ib.T @ (np.asarray(P_world, float) - x[:3]) - self.p_cb)

    def project_camera_point(self, P_c: np.ndarray) -> np.ndarray:
        return np.array([self.K[0, 0] * P_c[0] / P_c[2] + self.K[0, 2],
                         self.K[1, 1] * P_c[1] / P_c[2] + self.K[1, 2]])

    def project(self, x: np.ndarray, P_world: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of a world point; no check that it is in front of the camera."""
        return self.project_camera_point(self.point_in_camera(x, P_world))

    def pixel_of_view(self, d_c) -> np.ndarray:
        """The desired pixel p_i of a target placed at d_T^C in the camera frame."""
        return self.project_camera_point(np.asarray(d_c, float))

    def in_image(self, x: np.ndarray, P_world: np.ndarray) -> bool:
        P_c = self.point_in_camera(x, P_world)
        if P_c[2] <= 1e-6:
            return False
        u, v = self.project_camera_point(P_c)
        return bool(0.0 <= u < self.width and 0.0 <= v < self.height)

    def camera_pose(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, t_IC): optical-frame orientation and origin in the world."""
        R_ib = euler_to_R(x[3], x[4], x[5])
        return R_ib @ self.R_bc, np.asarray(x[:3], float) + R_ib @ self.p_cb
