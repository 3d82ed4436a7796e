"""Goal pose from a target detection (paper eq. 3, corrected as in docs/design.md §3).

The printed eq. 3.a has a sign and a term out of place.  Derivation: the camera on
the vehicle in state x sees the target at p_T^C, so in the world

    P = p + R (p_CB + R_BC p_T^C).

At the goal the vehicle is level with yaw ψ_g and sees the same P at d_T^C:

    P = p_goal + Rz(ψ_g)(p_CB + R_BC d_T^C)  ⇒  p_goal = P − Rz(ψ_g)(p_CB + R_BC d_T^C).

ψ_g looks against the target's outward normal (the detected facing yaw + π).
"""
from __future__ import annotations

import numpy as np

from .camera import Camera
from .rotations import R_to_quat, rot_z, wrap_angle


def target_from_detection(camera: Camera, x, p_T_C, R_C_T) -> tuple[np.ndarray, float]:
    """World position of the target and the yaw of its outward normal.

    ``R_C_T`` is the tag orientation in the optical frame (OpenCV marker frame: z out
    of the tag face, towards the viewer), as solvePnP returns it.
    """
    R_IC, t_IC = camera.camera_pose(np.asarray(x, float))
    P = t_IC + R_IC @ np.asarray(p_T_C, float)
    n = R_IC @ np.asarray(R_C_T, float)[:, 2]
    if np.hypot(n[0], n[1]) < 1e-6:
        raise ValueError("target_from_detection: the target normal is vertical; "
                         "its facing yaw is undefined")
    return P, float(np.arctan2(n[1], n[0]))


def goal_pose(camera: Camera, P_world, facing_yaw: float, d_T_C) -> tuple[np.ndarray, float]:
    """(p_goal, ψ_goal): the level body pose that sees the target at d_T^C."""
    d = np.asarray(d_T_C, float)
    if not (d.shape == (3,) and np.all(np.isfinite(d)) and d[2] > 0):
        raise ValueError(f"d_T_C = {d_T_C!r}: must be 3 finite numbers with z > 0 "
                         "(in front of the camera)")
    yaw = wrap_angle(facing_yaw + np.pi)
    p = np.asarray(P_world, float) - rot_z(yaw) @ (camera.p_cb + camera.R_bc @ d)
    return p, float(yaw)


def goal_state(p_goal, yaw: float) -> np.ndarray:
    """The 9-state hover at the goal: level, at rest."""
    return np.array([p_goal[0], p_goal[1], p_goal[2], 0.0, 0.0, yaw, 0.0, 0.0, 0.0])


def goal_from_detection(camera: Camera, x, p_T_C, R_C_T, d_T_C) -> tuple[np.ndarray, np.ndarray]:
    """Goal state and goal attitude quaternion (w, x, y, z) from a detection (eq. 3.a, 3.b)."""
    P, facing = target_from_detection(camera, x, p_T_C, R_C_T)
    p, yaw = goal_pose(camera, P, facing, d_T_C)
    return goal_state(p, yaw), R_to_quat(rot_z(yaw))
