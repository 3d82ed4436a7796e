"""The target as the vehicle knows it: detections (simulated or from the camera) and a
constant-velocity prediction of a (moving) tag, and the goal pose that moves with it.

* detection models: ``detect`` — the paper's (the eq. 3 goal of the true tag perturbed by
  the scenario's w, and the tag that goal implies); ``camera_detect`` — a rendered image
  of the tag located by OpenCV (:mod:`tavn_gen.vision`), with a range-dependent std;
* :func:`camera_frame_detection` — a detected tag (world centre, facing yaw) as the
  camera reports it (p_T^C and the quaternion of R_C_T in the optical frame of a state),
  the input of the onboard core, which filters the target and computes the goal itself.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import Camera
from .config import Config
from .goal import target_from_detection
from .rotations import R_to_quat, rot_z


def detected_target(cfg: Config, x_goal, desired_view) -> np.ndarray:
    """The tag centre a goal implies (eq. 3 inverted): p_goal + Rz(ψ_g)(p_CB + R_BC d_T^C)."""
    cam = Camera.from_config(cfg)
    xg = np.asarray(x_goal, float)
    return xg[:3] + rot_z(xg[5]) @ (cam.p_cb + cam.R_bc @ np.asarray(desired_view, float))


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


def replan_detection(cfg: Config, scenario, t: float, x_true, x_est, target_now,
                     rng: np.random.Generator):
    """The host camera at a re-plan time t: ``(found, status)``, ``found`` the detection
    (target, facing, std) or None, ``status`` "detected", "not visible" (the tag not in
    the image from the true state; no draw) or "not detected" (the rendered camera found
    no tag).  Shared by the in-process and the runner flight, draw for draw."""
    from .metrics import target_pixels
    _, _, vis = target_pixels(cfg, np.asarray(x_true)[None, :], target_now)
    if not vis[0]:
        return None, "not visible"
    found = (camera_detect(cfg, scenario, t, x_true, x_est, rng) if scenario.detector == "camera"
             else (*detect(cfg, scenario, t, rng), detection_std(cfg, scenario)))
    return found, "not detected" if found is None else "detected"


def camera_frame_detection(camera: Camera, x, P_world, facing_yaw: float):
    """(p_T_C (3), q_C_T (4, w x y z)): the tag centre ``P_world`` facing ``facing_yaw``
    as a camera on a vehicle in state ``x`` detects it, in the OpenCV marker frame (z out
    of the tag face, y up); :func:`tavn_gen.goal.target_from_detection` with the same x
    inverts it (the world centre and the facing yaw)."""
    R_IC, t_IC = camera.camera_pose(np.asarray(x, float))
    c, s = np.cos(facing_yaw), np.sin(facing_yaw)
    R_IT = np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]])   # columns x, y, z
    p = R_IC.T @ (np.asarray(P_world, float) - t_IC)
    return p, R_to_quat(R_IC.T @ R_IT)
