"""The onboard core (firmware_host/tavn_onboard) against independent NumPy references:
the eq. 3 goal by round trip through a camera-frame detection (goal.py), the target
filter (tests/oracles.py, the NumPy filter the host flew before), the reference sampling
with the yaw wrap and the moving goal, the PBVS plan, every mode transition, and bad
input (NaN, Inf, NULL, an uninitialised struct) at every entry point."""
import ctypes
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from oracles import FlightReference, MovingGoal, TargetPredictor
from tavn_gen import binding
from tavn_gen.binding import ONBOARD_MODES, ONBOARD_OVS, ONBOARD_PBVS, PLAN_GOAL, PLAN_SOLVE
from tavn_gen.camera import Camera
from tavn_gen.detection import camera_frame_detection
from tavn_gen.goal import goal_from_detection, goal_pose, goal_state, target_from_detection
from tavn_gen.pbvs import interpolate
from tavn_gen.rotations import R_to_quat, euler_to_R, quat_to_R, wrap_angle
from tavn_gen.trajectory import Trajectory

pytestmark = pytest.mark.compiler

TAG = np.array([5.948112675780602, 5.908813041766038, 7.971919426697325])
FACING = -1.571592653589793
X0 = np.array([8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0])
VIEW = np.array([0.0, 0.0, 4.0])
D = ctypes.POINTER(ctypes.c_double)
FIRMWARE = str(Path(__file__).resolve().parents[1] / "firmware_host")


def mode(o):
    return ONBOARD_MODES[o.mode()]


def trajectory(o, cfg):
    t0, T, X, U = o.plan()
    n = U.shape[0]
    return t0, Trajectory(t=T * (np.arange(n + 1) / n), x=X, u=U,
                          u_hover=np.array([0.0, 0.0, 0.0, cfg.model.g]))


def in_bounds(cfg, u):
    return np.all(np.isfinite(u)) and np.all(u >= cfg.u_min) and np.all(u <= cfg.u_max)


def detect(o, cam, t, x, P=TAG, facing=FACING, std=None):
    p, q = camera_frame_detection(cam, x, P, facing)
    return o.detection(t, p, q, std)


# ------------------------------------------------------------------ goal (eq. 3)
def test_goal_round_trip_equals_goal_py(cfg, cam, onb, rng):
    """Random states and tag poses (any tag roll about its normal): the core's world tag,
    facing and eq. 3 goal equal goal.py's from the same camera-frame detection."""
    for i in range(25):
        x = np.r_[rng.uniform(-20, 20, 3), rng.uniform(-0.4, 0.4, 2), rng.uniform(-7, 7),
                  rng.uniform(-2, 2, 3)]
        R_IC, t_IC = cam.camera_pose(x)
        p = np.r_[rng.uniform(-3, 3, 2), rng.uniform(2.0, 20.0)]
        P = t_IC + R_IC @ p
        # a tag normal towards the camera with some tilt, rolled at random about it
        n = -(R_IC @ p) / np.linalg.norm(p) + rng.normal(0, 0.2, 3)
        n /= np.linalg.norm(n)
        a = np.cross(n, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        r = rng.uniform(-math.pi, math.pi)
        xt, yt = math.cos(r) * a + math.sin(r) * b, -math.sin(r) * a + math.cos(r) * b
        R_CT = R_IC.T @ np.column_stack([xt, yt, n])
        q = R_to_quat(R_CT) * (1.0 if i % 2 else -2.5)     # sign and scale do not matter
        onb.init()
        onb.set_view(VIEW)
        assert onb.set_state(0.0, x) == 0
        assert onb.detection(0.0, p, q) == 0
        P_c, v_c, f_c, r_c = onb.target(0.0)
        P_n, f_n = target_from_detection(cam, x, p, R_CT)
        assert np.allclose(P_c, P_n, rtol=0, atol=1e-12) and abs(f_c - f_n) < 1e-12
        assert np.all(v_c == 0) and r_c == 0
        g_n, _ = goal_from_detection(cam, x, p, R_CT, VIEW)
        assert np.allclose(onb.goal(P_c, v_c, f_c, r_c), g_n, rtol=0, atol=1e-12)
        # the host's inverse (camera_frame_detection) round-trips through goal.py
        p2, q2 = camera_frame_detection(cam, x, P_n, f_n)
        P_b, f_b = target_from_detection(cam, x, p2, quat_to_R(q2))
        assert np.allclose(P_b, P_n, atol=1e-12) and abs(wrap_angle(f_b - f_n)) < 1e-12


def test_moving_goal_state_equals_numpy(cfg, onb, rng):
    for _ in range(10):
        P, v = rng.uniform(-10, 10, 3), rng.uniform(-1, 1, 3)
        f, r = rng.uniform(-4, 4), rng.uniform(-0.3, 0.3)
        p, yaw = goal_pose(Camera.from_config(cfg), P, f, VIEW)
        g = goal_state(p, yaw)
        g[6:9] = MovingGoal(cfg, VIEW, 0.0, P, v, f, r).state(0.0)[6:9]
        assert np.allclose(onb.goal(P, v, f, r), g, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ the target filter
def test_filter_equals_numpy_to_1e12(cfg, cam, onb, rng):
    """Detections of a driving, turning tag at irregular times (some with their own std)
    through the facing wrap: the C filter's prediction equals the NumPy filter."""
    ob = cfg.onboard
    kf = TargetPredictor(ob.meas_std, ob.accel_std, ob.yaw_accel_std, ob.rate_prior_std)
    assert onb.set_state(0.0, X0) == 0
    t = 0.0
    for k in range(30):
        P = TAG + np.array([0.7, -0.2, 0.05]) * t + rng.normal(0, 0.05, 3)
        f = math.pi - 0.2 + 0.15 * t + rng.normal(0, 0.02)          # crosses +pi
        std = None if k % 3 else rng.uniform(0.01, 0.3, 4)
        p, q = camera_frame_detection(cam, X0, P, f)
        assert onb.detection(t, p, q, std) == 0
        Pn, fn = target_from_detection(cam, X0, p, quat_to_R(q))
        kf.update(t, Pn, fn, std)
        for tq in (t, t + 0.37, t + 3.0):
            P_c, v_c, f_c, r_c = onb.target(tq)
            P_n, v_n, f_n, r_n = kf.predict(tq)
            assert np.allclose(P_c, P_n, rtol=0, atol=1e-12)
            assert np.allclose(v_c, v_n, rtol=0, atol=1e-12)
            assert abs(f_c - f_n) < 1e-12 and abs(r_c - r_n) < 1e-12
        t += rng.uniform(0.05, 0.6)
    assert onb.stats()["detections"] == 30
    assert f_c > math.pi                                            # continuous
    # out of time order: rejected, the filter unchanged
    p, q = camera_frame_detection(cam, X0, TAG, FACING)
    assert onb.detection(0.0, p, q) == binding.ERR_ARGUMENT
    assert np.allclose(onb.target(t)[0], kf.predict(t)[0], atol=1e-12)


# ------------------------------------------------------------------ plans and references
def _fly_ticks(o, t0, t1, dt, x, check=None):
    """Ticks from t0 to t1 (exclusive) with the state x; returns the last status."""
    n = int(round((t1 - t0) / dt))
    st = None
    for k in range(n):
        t = t0 + k * dt
        assert o.set_state(t, x) == 0
        st, u = o.tick(t)
        if check:
            check(t, st, u)
    return st


def test_pbvs_plan_and_references_with_yaw_wrap(cfg, cam, onb):
    """A PBVS plan across yaw = pi, the estimate's yaw several turns away: plan nodes =
    pbvs.interpolate, the tracker's references = the NumPy sampling (yaw shifted by
    2 pi n next to the continuous yaw), the start-up at the first mission tick."""
    dt = cfg.observer.dt
    x = X0.copy()
    x[5] = 3.0
    facing = 0.3               # goal yaw wrap(0.3 + pi) = -2.84: the short way crosses pi
    P = x[:3] + euler_to_R(0, 0, 3.0) @ np.array([8.0, 0.5, -1.0])
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_PBVS, 4.0, 0.0) == 0
    # the estimate turns twice around before the mission: yaw 3.0 + 4 pi (continuous)
    yaws = 3.0 + np.linspace(0.0, 4.0 * math.pi, 41)
    for k, yw in enumerate(yaws):
        xs = x.copy()
        xs[5] = wrap_angle(yw)
        assert onb.set_state(k * dt, xs) == 0
        assert onb.tick(k * dt)[0] == 0
    t = len(yaws) * dt
    xs = x.copy()
    assert onb.set_state(t, xs) == 0
    yaw_c = 3.0 + 4.0 * math.pi
    assert detect(onb, cam, t, xs, P, facing) == 0
    assert mode(onb) == "hold_start"
    assert onb.plan_step(t) == 0
    info = onb.plan_info()
    assert info["kind"] == PLAN_SOLVE and info["accepted"] and info["first"]
    assert mode(onb) == "hold_start"                 # active only at the next tick
    x0c = xs.copy()
    x0c[5] = yaw_c
    assert np.allclose(info["x0"], x0c, atol=1e-12)
    p_c, q_c = camera_frame_detection(cam, xs, P, facing)
    p_g, yaw_g = goal_pose(cam, *target_from_detection(cam, xs, p_c, quat_to_R(q_c)), VIEW)
    t0, traj = trajectory(onb, cfg)
    ref_np = interpolate(x0c, goal_state(p_g, yaw_g), 4.0, cfg.planner.N, g=cfg.model.g)
    assert t0 == t and np.allclose(traj.x, ref_np.x, atol=1e-12)
    assert np.allclose(traj.u, ref_np.u, atol=1e-12) and np.allclose(traj.t, ref_np.t, atol=1e-15)
    assert traj.x[-1, 5] - traj.x[0, 5] == pytest.approx(wrap_angle(yaw_g - yaw_c), abs=1e-12)
    s0 = onb.stats()["startups"]
    t += dt
    assert onb.set_state(t, xs) == 0
    assert onb.tick(t)[0] == 0
    st = onb.stats()
    assert mode(onb) == "mission" and st["last_reason"] == 2 and st["startups"] == s0 + 1
    oracle = FlightReference(traj, t0=t0)
    for tq in np.r_[t + np.linspace(0.0, 4.5, 23), t0 + np.arange(56) * 4.0 / 55]:
        X, U = onb.references(tq)
        Xn, Un = oracle.tracker_references(tq, yaw_c, cfg.tracker.N, cfg.tracker.dt)
        assert np.allclose(X, Xn, rtol=0, atol=1e-12), tq
        assert np.allclose(U, Un, rtol=0, atol=1e-12), tq
    X, _ = onb.references(t)
    assert abs(X[0, 5] - yaw_c) < math.pi


def test_replan_moving_goal_and_references(cfg, cam, onb):
    """A re-planning PBVS mission of a driving tag: the second plan starts at its
    detection from the estimate, and after its end the references follow the moving
    goal of the prediction at that detection (NumPy MovingGoal, yaw shift included)."""
    dt = cfg.observer.dt
    v = np.array([0.7, 0.0, 0.0])
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_PBVS, 3.0, 2.0) == 0
    assert onb.set_state(0.0, X0) == 0 and detect(onb, cam, 0.0, X0) == 0
    assert onb.tick(0.0)[0] == 0 and onb.plan_step(0.0) == 0
    _fly_ticks(onb, dt, 0.5, dt, X0)
    # the second detection at 0.5 s: a re-plan is due (2 Hz), 2.5 s remain
    assert detect(onb, cam, 0.5, X0, TAG + 0.5 * v) == 0
    assert onb.plan_begin(0.49)[1] is False           # not yet due
    assert onb.plan_step(0.5) == 0
    info = onb.plan_info()
    assert info["kind"] == PLAN_SOLVE and not info["first"] and info["remaining"] == 2.5
    assert onb.set_state(0.5, X0) == 0 and onb.tick(0.5)[0] == 0
    t0, traj = trajectory(onb, cfg)
    assert t0 == 0.5 and traj.t_f == 2.5
    Pe, ve, fe, re = onb.target(0.5)
    P_f, v_f, f_f, r_f = onb.target(3.0)
    assert np.allclose(info["goal"], onb.goal(P_f, v_f, f_f, r_f), atol=1e-12)
    assert np.allclose(info["target_mid"], onb.target(0.5 + 1.25)[0], atol=1e-12)
    oracle = FlightReference(traj, t0=0.5, after=MovingGoal(cfg, VIEW, 0.5, Pe, ve, fe, re))
    for tq in (0.5, 1.7, 2.999, 3.0, 3.0001, 3.5, 5.0):
        X, U = onb.references(tq)
        Xn, Un = oracle.tracker_references(tq, X0[5], cfg.tracker.N, cfg.tracker.dt)
        assert np.allclose(X, Xn, rtol=0, atol=1e-12), tq
        assert np.allclose(U, Un, rtol=0, atol=1e-12), tq
    # after t_f - t < 1 s a detection refreshes the moving goal only
    _fly_ticks(onb, 0.5 + dt, 2.5, dt, X0)
    assert detect(onb, cam, 2.5, X0, TAG + 2.5 * v) == 0
    seq = onb.plan_info()["seq"]
    assert onb.plan_step(2.5) == 0
    info = onb.plan_info()
    assert info["kind"] == PLAN_GOAL and not info["solved"] and info["seq"] == seq + 1
    assert onb.set_state(2.5, X0) == 0 and onb.tick(2.5)[0] == 0
    Pe, ve, fe, re = onb.target(2.5)
    oracle.set_after(MovingGoal(cfg, VIEW, 2.5, Pe, ve, fe, re))
    for tq in (2.6, 3.2, 6.0):
        X, U = onb.references(tq)
        Xn, Un = oracle.tracker_references(tq, X0[5], cfg.tracker.N, cfg.tracker.dt)
        assert np.allclose(X, Xn, rtol=0, atol=1e-12) and np.allclose(U, Un, rtol=0, atol=1e-12)
    st = _fly_ticks(onb, 2.5 + dt, 3.2, dt, X0)
    assert st == 0 and mode(onb) == "hold_goal" and onb.stats()["last_reason"] == 3


# ------------------------------------------------------------------ the mode machine
def test_mode_transitions(cfg, cam, onb):
    dt = cfg.observer.dt
    safe = onb.safe_command()
    assert np.array_equal(safe, [0.0, 0.0, 0.0, cfg.model.g])
    # waiting: no state -> the safe command
    assert mode(onb) == "waiting"
    st, u = onb.tick(0.0)
    assert st == binding.ONBOARD_NO_STATE and np.array_equal(u, safe)
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_OVS, 6.6, 0.0) == 0
    # first state -> hold the start; no detection: nothing is planned, the start is held
    st = _fly_ticks(onb, 0.0, 0.5, dt, X0, lambda t, s, u: in_bounds(cfg, u))
    s = onb.stats()
    assert st == 0 and mode(onb) == "hold_start" and s["last_reason"] == 1
    assert onb.plan_step(0.5) == 0 and onb.stats()["plans_due"] == 0
    X, U = onb.references(0.5)
    assert np.allclose(X[:, [0, 1, 2, 5]], X0[[0, 1, 2, 5]]) and np.all(X[:, 6:9] == 0)
    # a target behind the camera: rejected, counted, nothing due
    p, q = camera_frame_detection(cam, X0, TAG, FACING)
    assert onb.detection(0.5, -p, q) == binding.ONBOARD_TARGET_BEHIND
    assert onb.plan_step(0.5) == 0 and onb.stats()["plans_due"] == 0
    s = onb.stats()
    assert s["detections_behind"] == 1 and s["detections_rejected"] == 1 and s["detections"] == 0
    # a detection and an accepted plan -> mission at the next tick
    assert detect(onb, cam, 0.5, X0) == 0 and onb.plan_step(0.5) == 0
    assert mode(onb) == "hold_start" and onb.plan_info()["accepted"]
    assert onb.plan_info()["status"] == 0 and onb.plan_info()["iterations"] > 0
    _fly_ticks(onb, 0.5, 0.6, dt, X0)
    s = onb.stats()
    assert mode(onb) == "mission" and s["last_reason"] == 2 and s["plan_seq_active"] == 1
    # plan once: later detections plan nothing
    assert detect(onb, cam, 1.0, X0) == 0 and onb.plan_step(1.0) == 0
    assert onb.stats()["plans_due"] == 1
    # past t_start + t_f -> hold at the goal
    _fly_ticks(onb, 0.6, 7.2, dt, X0)
    assert mode(onb) == "hold_goal" and onb.stats()["last_reason"] == 3
    # stale state beyond the timeout -> safe (level, hover thrust); fresh state -> back
    t = 7.2 + cfg.onboard.state_timeout + 0.05
    st, u = onb.tick(t)
    s = onb.stats()
    assert st == binding.ONBOARD_STALE_STATE and np.array_equal(u, safe)
    assert mode(onb) == "safe" and s["last_reason"] == 4 and s["last_from"] == 3
    st, u = onb.tick(t + dt)
    assert st == binding.ONBOARD_STALE_STATE and np.array_equal(u, safe)
    n_startups = s["startups"]
    assert onb.set_state(t + 2 * dt, X0) == 0
    st, u = onb.tick(t + 2 * dt)
    s = onb.stats()
    assert st == 0 and mode(onb) == "hold_goal" and s["last_reason"] == 5
    assert s["startups"] == n_startups + 1 and in_bounds(cfg, u)
    assert s["mode_entries"][4] == 1 and s["mode_ticks"][4] == 2
    assert s["ticks_off_rate"] == 2            # t = 0 ticked twice, the jump to the stale tick
    # a new mission -> hold the start again, waiting for a plan
    assert onb.set_mission(ONBOARD_PBVS, 5.0, 0.0) == 0
    assert mode(onb) == "hold_start" and onb.stats()["last_reason"] == 6
    assert onb.stats()["reason_counts"] == [0, 1, 1, 1, 1, 1, 1]


def test_planner_failure_falls_back_to_pbvs(cfg, cam, onb):
    """An OVS plan the C planner cannot solve (20 m in 0.2 s): the PBVS plan flies."""
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_OVS, 0.2, 0.0) == 0
    assert onb.set_state(0.0, X0) == 0 and detect(onb, cam, 0.0, X0) == 0
    assert onb.plan_step(0.0) == binding.ONBOARD_PLAN_FALLBACK
    info = onb.plan_info()
    assert info["accepted"] and info["fallback"] and info["status"] != 0
    assert onb.stats()["plans_fallback"] == 1
    _, traj = trajectory(onb, cfg)
    ref = interpolate(info["x0"], info["goal"], 0.2, cfg.planner.N, g=cfg.model.g)
    assert np.allclose(traj.x, ref.x, atol=1e-12) and np.allclose(traj.u, ref.u, atol=1e-12)
    st, u = onb.tick(0.0)
    assert mode(onb) == "mission" and in_bounds(cfg, u)


def test_replan_rejected_keeps_the_plan(cfg, cam, onb):
    """A re-plan the planner cannot solve (the tag jumps 40 m with 1.2 s left): rejected,
    the active plan kept; the stats count it."""
    dt = cfg.observer.dt
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_OVS, 6.6, 1.0) == 0
    assert onb.set_state(0.0, X0) == 0 and detect(onb, cam, 0.0, X0) == 0
    assert onb.tick(0.0)[0] == 0 and onb.plan_step(0.0) == 0
    _, plan1 = trajectory(onb, cfg)
    _fly_ticks(onb, dt, 5.4, dt, X0)
    jump = TAG + np.array([40.0, 0.0, 0.0])
    assert detect(onb, cam, 5.4, X0, jump, std=[1e-3] * 4) == 0
    assert onb.plan_step(5.4) == binding.ONBOARD_PLAN_REJECTED
    info, s = onb.plan_info(), onb.stats()
    assert info["solved"] and not info["accepted"] and info["cold_retry"] and info["status"] != 0
    assert s["plans_rejected"] == 1 and s["cold_retries"] == 1 and s["plans_accepted"] == 1
    _, plan = trajectory(onb, cfg)
    assert np.array_equal(plan.x, plan1.x)
    assert onb.set_state(5.4, X0) == 0
    st, u = onb.tick(5.4)
    assert st == 0 and mode(onb) == "mission" and onb.stats()["plan_seq_active"] == 1


# ------------------------------------------------------------------ bad input
def _dp(a):
    return np.ascontiguousarray(a, float).ctypes.data_as(D)


def test_bad_input_at_every_entry_point(cfg, cam, onb):
    o = onb.handle
    nan, inf = math.nan, math.inf
    x = X0.copy()
    p, q = camera_frame_detection(cam, X0, TAG, FACING)
    bad_x = [np.r_[nan, x[1:]], np.r_[x[:5], inf, x[6:]], np.r_[x[:8], 2e6]]
    assert onb.set_view(VIEW) == 0
    for call, args in [
        ("set_mission", [(o, 0, nan, 0.0), (o, 0, inf, 0.0), (o, 0, 6.6, nan), (o, 7, 6.6, 0.0),
                         (o, 0, -1.0, 0.0), (o, 0, 6.6, 50.0), (None, 0, 6.6, 0.0)]),
        ("set_state", [(o, nan, _dp(x)), (o, inf, _dp(x)), (o, 0.0, None), (None, 0.0, _dp(x))]
         + [(o, 0.0, _dp(b)) for b in bad_x]),
        ("detection", [(o, nan, _dp(p), _dp(q)), (o, 0.0, None, _dp(q)), (o, 0.0, _dp(p), None),
                       (o, 0.0, _dp([nan, 0, 4]), _dp(q)), (o, 0.0, _dp(p), _dp([inf, 0, 0, 1])),
                       (o, 0.0, _dp(p), _dp([0.0, 0, 0, 0])), (None, 0.0, _dp(p), _dp(q))]),
        ("detection_std", [(o, 0.0, _dp(p), _dp(q), _dp([0.1, nan, 0.1, 0.1])),
                           (o, 0.0, _dp(p), _dp(q), _dp([0.1, 0.1, 0.0, 0.1]))]),
        ("set_view", [(o, None), (o, _dp([0, 0, nan])), (o, _dp([0, 0, -1.0])), (None, _dp(VIEW))]),
        ("plan_step", [(o, nan), (o, inf), (None, 0.0)]),
        ("plan_begin", [(o, nan, ctypes.byref(ctypes.c_int())), (o, 0.0, None)]),
        ("plan_solve", [(None,)]), ("plan_end", [(None,)]), ("mode", [(None,)]),
        ("references", [(o, nan, _dp(np.zeros(200)), _dp(np.zeros(100))), (o, 0.0, None, None)]),
        ("target", [(o, nan, None, None, None, None)]),
        ("goal", [(o, None, _dp([0, 0, 0]), 0.0, 0.0, _dp(np.zeros(9))),
                  (o, _dp(TAG), _dp([0, 0, 0]), nan, 0.0, _dp(np.zeros(9)))]),
        ("stats_get", [(None, ctypes.byref(onb.Stats()))]),
        ("plan_info_get", [(None, ctypes.byref(onb.PlanInfo()))]),
        ("plan_node", [(o, -1, None, None, None, None), (o, 99, None, None, None, None),
                       (o, 0, None, None, None, None), (None, 0, None, None, None, None)]),
        ("last_reference", [(None, None, None, None)]),
    ]:
        for a in args:
            s = onb.call_raw(call, *a)
            assert s < 0, (call, a, s)
            st, u = onb.tick(0.0)
            assert in_bounds(cfg, u), (call, a)
    # nothing bad got in: no state yet, the safe command; then a valid flight start
    assert onb.stats()["states"] == 0 and onb.stats()["detections"] == 0
    st, u = onb.tick(0.0)
    assert st == binding.ONBOARD_NO_STATE and np.array_equal(u, onb.safe_command())
    # a state after the bad ones: ticks with NaN/Inf times give a status and the safe command
    assert onb.set_state(0.0, X0) == 0 and onb.tick(0.0)[0] == 0
    for t in (nan, inf, -inf):
        st, u = onb.tick(t)
        assert st == binding.ERR_NONFINITE_INPUT and np.array_equal(u, onb.safe_command())
    assert onb.call_raw("tick", o, 0.01, None) == binding.ERR_NULL
    u = np.full(4, nan)
    assert onb.call_raw("tick", None, 0.0, _dp(u)) == binding.ERR_NULL
    # the state older than the last one: rejected
    assert onb.set_state(0.02, X0) == 0 and onb.set_state(0.01, X0) == binding.ERR_ARGUMENT
    # an uninitialised struct: every entry point says so; tick writes the safe command
    raw = (ctypes.c_double * (onb.sizeof // 8 + 1))()
    z = ctypes.cast(raw, ctypes.c_void_p)
    assert onb.call_raw("set_mission", z, 0, 6.6, 0.0) == binding.ERR_NOT_INITIALIZED
    assert onb.call_raw("set_state", z, 0.0, _dp(X0)) == binding.ERR_NOT_INITIALIZED
    assert onb.call_raw("detection", z, 0.0, _dp(p), _dp(q)) == binding.ERR_NOT_INITIALIZED
    assert onb.call_raw("plan_step", z, 0.0) == binding.ERR_NOT_INITIALIZED
    assert onb.call_raw("mode", z) == binding.ERR_NOT_INITIALIZED
    u = np.full(4, nan)
    assert onb.call_raw("tick", z, 0.0, _dp(u)) == binding.ERR_NOT_INITIALIZED
    assert np.array_equal(u, onb.safe_command())


def test_nonfinite_plant_state_never_reaches_the_command(cfg, cam, onb):
    """A mission whose state estimate turns NaN: set_state rejects it, the state goes
    stale, the core goes safe and the command stays finite and in bounds."""
    dt = cfg.observer.dt
    assert onb.set_mission(ONBOARD_PBVS, 5.0, 0.0) == 0
    assert onb.set_state(0.0, X0) == 0 and detect(onb, cam, 0.0, X0) == 0
    assert onb.plan_step(0.0) == 0
    bad = X0.copy()
    bad[3] = math.nan
    for k in range(30):
        t = k * dt
        if k >= 5:
            assert onb.set_state(t, bad) == binding.ERR_NONFINITE_INPUT
        else:
            assert onb.set_state(t, X0) == 0
        st, u = onb.tick(t)
        assert in_bounds(cfg, u)
    assert mode(onb) == "safe" and onb.stats()["states_rejected"] == 25


# ------------------------------------------------------------------ builds
def test_firmware_makefile_builds_warning_free(neo_build, tmp_path):
    r = subprocess.run(["make", "-C", FIRMWARE, f"GEN={neo_build}", f"OUT={tmp_path}",
                        "CFLAGS=-std=c99 -O2 -Wall -Wextra -Wpedantic -Werror"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "warning" not in (r.stdout + r.stderr).lower()
    assert (tmp_path / "libtavn_onboard.a").is_file()
    su = (tmp_path / "tavn_onboard.su").read_text()
    assert "tavn_onboard_tick" in su


def test_generated_core_is_the_firmware_source(neo_build):
    """One source of truth: the generated folder's core is firmware_host's (prefix tavn)."""
    for name in ("tavn_onboard.c", "tavn_onboard.h"):
        assert (neo_build / name).read_text() == (Path(FIRMWARE) / name).read_text()


# ------------------------------------------------------------------ the hand-over
def test_plan_hand_over_in_three_phases(cfg, cam, onb):
    """A planning thread's sequence: ticks go on with the old plan while one is in
    flight; begin and set_mission answer BUSY; the plan is active at the first tick
    after plan_end, not before."""
    dt = cfg.observer.dt
    assert onb.set_view(VIEW) == 0 and onb.set_mission(ONBOARD_OVS, 6.6, 2.0) == 0
    assert onb.set_state(0.0, X0) == 0 and detect(onb, cam, 0.0, X0) == 0
    st, due = onb.plan_begin(0.0)
    assert st == 0 and due
    for k in range(3):                         # the control loop runs on, holding the start
        assert onb.set_state(k * dt, X0) == 0 and onb.tick(k * dt)[0] == 0
        assert mode(onb) == "hold_start"
    assert onb.plan_begin(0.03) == (binding.ONBOARD_BUSY, False)
    assert onb.set_mission(ONBOARD_PBVS, 5.0, 0.0) == binding.ONBOARD_BUSY
    assert onb.plan_info()["seq"] == 0         # nothing published yet
    assert onb.plan_solve() == 0
    assert onb.set_state(0.03, X0) == 0 and onb.tick(0.03)[0] == 0
    assert mode(onb) == "hold_start"           # solved, not handed over
    assert onb.plan_end() == 0 and onb.plan_info()["seq"] == 1
    assert mode(onb) == "hold_start"
    assert onb.set_state(0.04, X0) == 0 and onb.tick(0.04)[0] == 0
    s = onb.stats()
    assert mode(onb) == "mission" and s["plan_seq_active"] == 1 and s["plans_accepted"] == 1
    # plan_end without plan_solve drops the plan
    assert detect(onb, cam, 0.5, X0) == 0
    st, due = onb.plan_begin(0.5)
    assert st == 0 and due
    assert onb.plan_end() == binding.ONBOARD_PLAN_REJECTED
    assert onb.stats()["plan_seq_active"] == 1 and onb.plan_info()["seq"] == 0


# ------------------------------------------------------------------ the onboard: config block
@pytest.mark.parametrize("key,value,words", [
    ("control_hz", 50.0, ["onboard.control_hz", "1/observer.dt"]),
    ("state_timeout", 0.0, ["onboard.state_timeout", "(0, 10]"]),
    ("replan_hz", 30.0, ["onboard.replan_hz", "[0, 20]"]),
    ("meas_std", [0.1, 0.1, 0.0, 0.02], ["onboard.meas_std[2]", "(0, 100]"]),
    ("desired_view", [0.0, 0.0, -1.0], ["onboard.desired_view[2]", "in front"]),
    ("safe_thrust", 30.0, ["onboard.safe_thrust", "[5, 20]"]),
    ("init_iterations", 2.5, ["onboard.init_iterations", "integer"]),
    ("bogus", 1.0, ["onboard.bogus", "unknown key"]),
])
def test_onboard_config_validation(key, value, words):
    from tavn_gen.config import ConfigError, default_dict, from_dict
    d = default_dict()
    d["onboard"][key] = value
    with pytest.raises(ConfigError) as ei:
        from_dict(d)
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))


def test_onboard_block_is_optional_and_generated(cfg):
    from tavn_gen import codegen
    from tavn_gen.config import default_dict, from_dict
    d = default_dict()
    d.pop("onboard")
    c = from_dict(d)
    assert c.onboard.state_timeout == 0.1 and c.onboard.safe_thrust is None
    d["onboard"] = {"state_timeout": 0.25, "safe_thrust": 9.0, "control_hz": 100.0}
    h = codegen.render(from_dict(d))["tavn_onboard_params.h"]
    assert "#define TAVN_ONBOARD_STATE_TIMEOUT 0.25 " in h
    assert "#define TAVN_ONBOARD_SAFE_THRUST 9.0 " in h
    assert "#define TAVN_ONBOARD_CONTROL_HZ 100.0 " in h
    assert "tavn_onboard_view[3] = { 0.0, 0.0, 4.0 }" in h


@pytest.mark.slow
def test_firmware_makefile_with_another_prefix(tmp_path):
    """The core from firmware_host/ against a prefix-quad build: the Makefile substitutes
    the prefix exactly as codegen does for the folder's own copy."""
    from tavn_gen import codegen
    from tavn_gen.config import default_dict, from_dict
    d = default_dict()
    d["prefix"] = "quad"
    gen = tmp_path / "gen"
    codegen.generate(from_dict(d), gen)
    out = tmp_path / "out"
    r = subprocess.run(["make", "-C", FIRMWARE, f"GEN={gen}", f"OUT={out}",
                        "CFLAGS=-std=c99 -O1 -Wall -Wextra -Wpedantic -Werror"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("quad_onboard.c", "quad_onboard.h"):
        assert (out / name).read_text() == (gen / name).read_text()
    assert (out / "libquad_onboard.a").is_file()


# ------------------------------------------------------------------ the host's latency model
@pytest.mark.slow
def test_fly_hands_plans_over_after_the_latency(cfg, neo_build):
    """Re-plans handed over one tick after their detection (the default), L ticks for a
    longer latency, at once for 0; the flights differ only by that."""
    from tavn_gen.flight import fly
    from tavn_gen.scenario import default_dict, from_dict
    d = default_dict("moving-target")
    d.update(name="moving-short", extra_time=0.5)
    sc = from_dict(d)
    runs = {lat: fly(cfg, sc, "ovs", 5.1, seed=1, lib=neo_build, replan_hz=2.0,
                     plan_latency=lat) for lat in (None, 0.0, 0.035)}
    for lat, ticks in ((None, 1), (0.0, 0), (0.035, 4)):
        solved = [r for r in runs[lat].replans if r["solved"]]
        assert len(solved) == 8 and all(r["accepted"] for r in solved)
        for r in solved:
            assert r["handed_over_t"] == pytest.approx(r["t"] + ticks * cfg.observer.dt)
        assert runs[lat].metrics["onboard_mode_ticks"]["hold_start"] == ticks   # the first plan
    assert not np.array_equal(runs[None].x_true, runs[0.0].x_true)
    assert np.allclose(runs[None].x_true[-1, :3], runs[0.0].x_true[-1, :3], atol=0.05)
    assert all(runs[lat].metrics["final_pos_err_true"] < 0.2 for lat in runs)
