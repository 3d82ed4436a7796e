import numpy as np
import pytest

from tavn_gen.camera import Camera
from tavn_gen.goal import goal_from_detection, goal_pose, goal_state, target_from_detection
from tavn_gen.rotations import (R_to_quat, euler_to_R, quat_to_R, rot_z, unwrap_near, wrap_angle,
                                yaw_of_quat)

TAG = np.array([5.948, 5.909, 7.972])


def test_paper_sim_goal(cfg):
    cam = Camera.from_config(cfg)
    p, yaw = goal_pose(cam, TAG, 1.57 - np.pi, [0, 0, 4])
    assert np.allclose(p, [6.0, 2.0, 9.4], atol=1e-3)
    assert yaw == pytest.approx(1.57, abs=1e-12)


def _random_detection(rng, cam):
    x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-0.4, 0.4, 2),
                        rng.uniform(-np.pi, np.pi, 1), rng.uniform(-3, 3, 3)])
    p_T_C = np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(3, 15)])
    # A vertical tag facing the camera roughly: its normal (world) points back at the vehicle.
    R_IC, _ = cam.camera_pose(x)
    facing = x[5] + np.pi + rng.uniform(-0.6, 0.6)
    # OpenCV marker frame: z out of the face; choose x horizontal, y up the wall.
    z = np.array([np.cos(facing), np.sin(facing), 0.0])
    y_ax = np.array([0.0, 0.0, 1.0])
    x_ax = np.cross(y_ax, z)
    R_I_T = np.column_stack([x_ax, y_ax, z])
    return x, p_T_C, R_IC.T @ R_I_T, facing


def test_goal_round_trip(cfg, rng):
    cam = Camera.from_config(cfg)
    for _ in range(200):
        x, p_T_C, R_C_T, facing = _random_detection(rng, cam)
        d = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(2, 8)])
        xg, q = goal_from_detection(cam, x, p_T_C, R_C_T, d)
        P, fy = target_from_detection(cam, x, p_T_C, R_C_T)
        assert wrap_angle(fy - facing) == pytest.approx(0.0, abs=1e-9)
        # from the goal the target projects to p_i at the desired depth |d|
        Pc = cam.point_in_camera(xg, P)
        assert np.allclose(Pc, d, atol=1e-9)
        assert np.linalg.norm(Pc) == pytest.approx(np.linalg.norm(d), rel=1e-12)
        assert np.allclose(cam.project(xg, P), cam.pixel_of_view(d), atol=1e-7)
        assert xg[3] == 0 and xg[4] == 0 and np.all(xg[6:] == 0)
        assert yaw_of_quat(q) == pytest.approx(xg[5], abs=1e-9)


def test_goal_rejects_target_behind(cfg):
    cam = Camera.from_config(cfg)
    with pytest.raises(ValueError, match="d_T_C"):
        goal_pose(cam, TAG, 0.0, [0, 0, -4])


def test_rotation_helpers(rng):
    for _ in range(100):
        e = rng.uniform([-1, -1.4, -3.1], [1, 1.4, 3.1])
        R = euler_to_R(*e)
        assert np.allclose(quat_to_R(R_to_quat(R)), R, atol=1e-12)
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert unwrap_near(-3.0, 3.0) == pytest.approx(2 * np.pi - 3.0)
    assert np.allclose(rot_z(0.3) @ rot_z(-0.3), np.eye(3))


def test_goal_state_layout():
    x = goal_state([1, 2, 3], 0.5)
    assert x.shape == (9,) and x[5] == 0.5 and np.all(x[:3] == [1, 2, 3])


# --------------------------------------------------------------------------- wind-aware goal
from tavn_gen.goal import equilibrium_attitude, equilibrium_control, wind_aware_goal  # noqa: E402
from tavn_gen.model import dynamics  # noqa: E402
from tavn_gen.rotations import R_to_euler  # noqa: E402


def _flat_attitude(a, yaw):
    """Independent derivation (differential flatness, ZYX): body z along the required
    thrust a; R = Rz Ry Rx keeps body x in the vertical plane of the heading, i.e.
    normal to y_C = (−sin ψ, cos ψ, 0); ZYX angles of that R."""
    zb = a / np.linalg.norm(a)
    yc = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    xb = np.cross(yc, zb)
    xb /= np.linalg.norm(xb)
    yb = np.cross(zb, xb)
    return R_to_euler(np.column_stack([xb, yb, zb])), np.linalg.norm(a)


def test_equilibrium_attitude_against_flatness_and_the_model(cfg, rng):
    f = dynamics(cfg)
    for _ in range(200):
        fe = rng.uniform(-3, 3, 3)
        yaw = rng.uniform(-np.pi, np.pi)
        roll, pitch, T = equilibrium_attitude(cfg.model, fe, yaw)
        (r2, p2, y2), T2 = _flat_attitude(-fe + [0, 0, cfg.model.g], yaw)
        assert (roll, pitch, T) == pytest.approx((r2, p2, T2), abs=1e-12)
        assert wrap_angle(y2 - yaw) == pytest.approx(0.0, abs=1e-12)
        # eq. 2 (the CasADi model the controllers use) is at rest there
        u = equilibrium_control(cfg, roll, pitch, T)
        xdot = np.array(f(np.r_[rng.uniform(-9, 9, 3), roll, pitch, yaw, 0, 0, 0], u, fe)).ravel()
        assert np.allclose(xdot, 0.0, atol=1e-12)
        # at a velocity (a moving goal) the drag term is held too
        v = rng.uniform(-2, 2, 3)
        roll, pitch, T = equilibrium_attitude(cfg.model, fe, yaw, v)
        u = equilibrium_control(cfg, roll, pitch, T)
        xdot = np.array(f(np.r_[0, 0, 0, roll, pitch, yaw, v], u, fe)).ravel()
        assert np.allclose(xdot[3:], 0.0, atol=1e-10) and np.allclose(xdot[:3], v)


def test_headwind_pitches_nose_down(cfg):
    # facing +y, the wind pushes towards -y: lean forward (positive pitch, FLU / ZYX)
    roll, pitch, T = equilibrium_attitude(cfg.model, [0.0, -0.5, 0.0], np.pi / 2)
    assert roll == pytest.approx(0.0, abs=1e-15)
    assert pitch == pytest.approx(np.arctan2(0.5, cfg.model.g), abs=1e-15)
    assert T == pytest.approx(np.hypot(0.5, cfg.model.g), abs=1e-12)


def test_wind_aware_goal_round_trip(cfg, rng):
    cam = Camera.from_config(cfg)
    for _ in range(200):
        P = rng.uniform(-20, 20, 3)
        facing = rng.uniform(-np.pi, np.pi)
        d = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(2, 8)])
        fe = rng.uniform(-2.5, 2.5, 3)
        xg, ug = wind_aware_goal(cfg, cam, P, facing, d, fe)
        # from the tilted goal the target is at d_T^C: centred on p_i at depth |d|
        assert np.allclose(cam.point_in_camera(xg, P), d, atol=1e-9)
        assert np.allclose(cam.project(xg, P), cam.pixel_of_view(d), atol=1e-7)
        assert np.all(xg[6:] == 0) and ug[2] == 0
        assert xg[3:5] == pytest.approx(equilibrium_attitude(cfg.model, fe, xg[5])[:2])
        # the level goal seen from the tilted attitude is off p_i
        p_level, _ = goal_pose(cam, P, facing, d)
        x_level_tilted = np.r_[p_level, xg[3:6], 0, 0, 0]
        if np.hypot(*xg[3:5]) > 0.05:
            assert np.linalg.norm(cam.project(x_level_tilted, P) - cam.pixel_of_view(d)) > 1.0
    # no force: exactly the level goal of eq. 3
    xg, ug = wind_aware_goal(cfg, cam, TAG, 1.57 - np.pi, [0, 0, 4], [0.0, 0.0, 0.0])
    p, yaw = goal_pose(cam, TAG, 1.57 - np.pi, [0, 0, 4])
    assert np.array_equal(xg, goal_state(p, yaw)) and np.array_equal(ug, [0, 0, 0, cfg.model.g])


def test_wind_aware_goal_bad_inputs(cfg):
    cam = Camera.from_config(cfg)
    with pytest.raises(ValueError, match="below g"):
        equilibrium_attitude(cfg.model, [0, 0, cfg.model.g], 0.0)
    with pytest.raises(ValueError, match="f_ext"):
        equilibrium_attitude(cfg.model, [0, np.nan, 0], 0.0)
    with pytest.raises(ValueError, match=r"pitch_cmd .* out of range; allowed"):
        wind_aware_goal(cfg, cam, TAG, 0.0, [0, 0, 4], [-8.0, 0.0, 0.0])
