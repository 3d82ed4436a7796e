"""Goal pose from a target detection (paper eq. 3, corrected as in DESIGN §3).

The printed eq. 3.a has a sign and a term out of place.  Derivation: the camera on
the vehicle in state x sees the target at p_T^C, so in the world

    P = p + R (p_CB + R_BC p_T^C).

At the goal the vehicle is level with yaw ψ_g and sees the same P at d_T^C:

    P = p_goal + Rz(ψ_g)(p_CB + R_BC d_T^C)  ⇒  p_goal = P − Rz(ψ_g)(p_CB + R_BC d_T^C).

ψ_g looks against the target's outward normal (the detected facing yaw + π).

Wind-aware goal (beyond the paper): a vehicle that holds a steady external force f_ext
(per unit mass, world; the disturbance observer's estimate) hovers tilted, not level.
:func:`equilibrium_attitude` gives the roll, pitch and thrust with which eq. 2 holds
v̇ = 0 against f_ext, and :func:`wind_aware_goal` puts the eq. 3 goal at that attitude,

    P = p_goal + R(φ_e, θ_e, ψ_g)(p_CB + R_BC d_T^C),

so that the tilted camera, not a level one, sees the target at d_T^C (centred at p_i).
"""
from __future__ import annotations

import numpy as np

from .camera import Camera
from .rotations import R_to_quat, euler_to_R, rot_z, wrap_angle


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


def goal_pose(camera: Camera, P_world, facing_yaw: float, d_T_C, roll: float = 0.0,
              pitch: float = 0.0) -> tuple[np.ndarray, float]:
    """(p_goal, ψ_goal): the body pose that sees the target at d_T^C, level unless a
    roll and pitch are given (the attitude the vehicle will hover at)."""
    d = np.asarray(d_T_C, float)
    if not (d.shape == (3,) and np.all(np.isfinite(d)) and d[2] > 0):
        raise ValueError(f"d_T_C = {d_T_C!r}: must be 3 finite numbers with z > 0 "
                         "(in front of the camera)")
    yaw = wrap_angle(facing_yaw + np.pi)
    R = rot_z(yaw) if roll == 0.0 and pitch == 0.0 else euler_to_R(roll, pitch, yaw)
    p = np.asarray(P_world, float) - R @ (camera.p_cb + camera.R_bc @ d)
    return p, float(yaw)


def goal_state(p_goal, yaw: float, roll: float = 0.0, pitch: float = 0.0,
               velocity=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The 9-state at the goal: level and at rest unless an attitude / velocity is given."""
    v = np.asarray(velocity, float)
    return np.array([p_goal[0], p_goal[1], p_goal[2], roll, pitch, yaw, v[0], v[1], v[2]])


def _tilt(a, yaw: float) -> tuple[float, float, float]:
    """(φ, θ, T) with Rz(ψ)Ry(θ)Rx(φ)·T·e3 = a: T = ‖a‖ and, with
    b = Rz(ψ)ᵀa/T = (cos φ sin θ, −sin φ, cos φ cos θ), φ = asin(−b_y), θ = atan2(b_x, b_z)."""
    T = float(np.linalg.norm(a))
    b = rot_z(yaw).T @ a / T
    return float(np.arcsin(np.clip(-b[1], -1.0, 1.0))), float(np.arctan2(b[0], b[2])), T


def equilibrium_attitude(model, f_ext, yaw: float, velocity=(0.0, 0.0, 0.0),
                         tol: float = 1e-12, max_iter: int = 30) -> tuple[float, float, float]:
    """(roll, pitch, thrust T in m/s²) with which the model of eq. 2 (``model``: a
    ``cfg.model``) keeps v̇ = 0 at the velocity ``velocity`` against ``f_ext`` at yaw ψ:

        R(φ, θ, ψ)(T e3 − T K_drag Rᵀ v) = a := −f_ext − g,    g = (0, 0, −g).

    At rest (the hover) the drag vanishes and the tilt is closed form (:func:`_tilt`);
    at a velocity (a moving goal) Newton's method from the drag-free tilt.  ValueError
    when a points down or sideways (f_ext ≥ g upwards: no upward thrust holds it)."""
    f = np.asarray(f_ext, float)
    v = np.asarray(velocity, float)
    if f.shape != (3,) or v.shape != (3,) or not (np.all(np.isfinite(f))
                                                  and np.all(np.isfinite(v))):
        raise ValueError(f"f_ext = {f_ext!r}, velocity = {velocity!r}: expected 3 finite "
                         "numbers each (m/s², m/s; world)")
    a = -f + np.array([0.0, 0.0, model.g])
    if not a[2] > 1e-6 * model.g:
        raise ValueError(f"f_ext = {f.tolist()}: its z component must stay below g = "
                         f"{model.g} (m/s²) to be held by upward thrust")
    z = np.array(_tilt(a, yaw))
    if not np.any(v) or model.drag_kd == 0.0:
        return float(z[0]), float(z[1]), float(z[2])
    K = np.diag([model.drag_kd, model.drag_kd, 0.0])

    def resid(q):
        R = euler_to_R(q[0], q[1], yaw)
        return R @ (q[2] * (np.array([0.0, 0.0, 1.0]) - K @ (R.T @ v))) - a

    for _ in range(max_iter):
        r = resid(z)
        if np.max(np.abs(r)) <= tol * max(1.0, float(np.linalg.norm(a))):
            return float(z[0]), float(z[1]), float(z[2])
        h = 1e-7
        J = np.column_stack([(resid(z + h * e) - resid(z - h * e)) / (2 * h) for e in np.eye(3)])
        z = z - np.linalg.solve(J, r)
    raise ValueError(f"equilibrium_attitude: no equilibrium found for f_ext = {f.tolist()} "
                     f"at velocity {v.tolist()} (residual {np.max(np.abs(resid(z))):.2e})")


def equilibrium_control(cfg, roll: float, pitch: float, thrust: float) -> np.ndarray:
    """The command u = (φ/k_φ, θ/k_θ, 0, T) that holds the attitude in eq. 2's first-order
    attitude loops; ValueError naming the limits when it is outside them."""
    m = cfg.model
    u = np.array([roll / m.k_roll, pitch / m.k_pitch, 0.0, thrust])
    lo, hi = cfg.u_min, cfg.u_max
    bad = [i for i in range(4) if not lo[i] <= u[i] <= hi[i]]
    if bad:
        names = ("roll_cmd", "pitch_cmd", "yaw_rate_cmd", "thrust_cmd")
        i = bad[0]
        raise ValueError(f"equilibrium {names[i]} = {u[i]:.4g} is out of range; allowed "
                         f"[{lo[i]:g}, {hi[i]:g}] (the external force cannot be held)")
    return u


def wind_aware_goal(cfg, camera: Camera, P_world, facing_yaw: float, d_T_C, f_ext,
                    velocity=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(x_goal, u_goal): the eq. 3 goal at the equilibrium attitude that holds ``f_ext``
    (world, m/s²) at ``velocity`` (default at rest), and the command that holds it there.
    With f_ext = 0 at rest: the level goal of :func:`goal_pose` and hover thrust g."""
    yaw = float(wrap_angle(facing_yaw + np.pi))
    roll, pitch, T = equilibrium_attitude(cfg.model, f_ext, yaw, velocity)
    if abs(roll) < 1e-15 and abs(pitch) < 1e-15:
        roll = pitch = 0.0
    p, yaw = goal_pose(camera, P_world, facing_yaw, d_T_C, roll, pitch)
    return goal_state(p, yaw, roll, pitch, velocity), equilibrium_control(cfg, roll, pitch, T)


def goal_from_detection(camera: Camera, x, p_T_C, R_C_T, d_T_C) -> tuple[np.ndarray, np.ndarray]:
    """Goal state and goal attitude quaternion (w, x, y, z) from a detection (eq. 3.a, 3.b)."""
    P, facing = target_from_detection(camera, x, p_T_C, R_C_T)
    p, yaw = goal_pose(camera, P, facing, d_T_C)
    return goal_state(p, yaw), R_to_quat(rot_z(yaw))
