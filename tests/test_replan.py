"""Beyond the paper: moving targets and online re-planning.

Metrics with a per-tick target (closed form), the constant-velocity target predictor on
synthetic detections, moving-target scenarios, and short closed-loop flights: re-planning
follows a moving tag (and planning once does not), and changes little on a static one.
"""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tavn_gen.camera import Camera
from tavn_gen.config import ConfigError
from tavn_gen.detection import detection_std
from oracles import MovingGoal, TargetPredictor
from tavn_gen.experiment import json_safe, run_experiment
from tavn_gen.flight import check_replan_hz, fly, load_controllers
from tavn_gen.flightlog import read_mcap
from tavn_gen.goal import goal_pose, goal_state
from tavn_gen.metrics import MetricsError, compute_metrics, pixel_error_series, target_pixels
from tavn_gen.report import format_replan_table, format_tables
from tavn_gen.scenario import default_dict, from_dict, load_scenario

TAG = np.array([5.948112675780602, 5.908813041766038, 7.971919426697325])
FX = 448.1


# ------------------------------------------------------------------- metrics, per tick
def test_metrics_with_a_per_tick_target(cfg):
    cam = Camera.from_config(cfg)
    p, yaw = goal_pose(cam, TAG, -1.571592653589793, [0, 0, 4])
    xg = goal_state(p, yaw)
    R_IC, _ = cam.camera_pose(xg)
    cx_w, cy_w = R_IC[:, 0], R_IC[:, 1]          # camera right / down in the world
    # the vehicle hovers at the goal; the tag moves right 0.2 m per tick, then down 0.4 m,
    # then behind the camera; the last tick is after t_f
    a = np.array([0.0, 0.2, 0.4, 0.6])
    P = np.vstack([TAG + ai * cx_w for ai in a] + [TAG + 0.4 * cy_w, TAG - 8.0 * R_IC[:, 2],
                                                   TAG + 1.0 * cx_w])
    M = P.shape[0]
    X = np.tile(xg, (M, 1))
    t = 0.1 * np.arange(M)
    U = np.tile([0.0, 0.0, 0.0, 9.81], (M, 1))
    m = compute_metrics(cfg, t, X, U, P, 0.55, xg)          # window: ticks 0..5
    e = FX * np.array([0.0, 0.2, 0.4, 0.6, 0.4]) / 4.0       # px, closed form
    assert m["avg_px"] == pytest.approx(e.mean(), rel=1e-9)
    assert m["max_px"] == pytest.approx(FX * 0.6 / 4.0, rel=1e-9)
    assert m["avg_px_x"] == pytest.approx(e[:4].sum() / 5, rel=1e-9)
    assert m["avg_px_y"] == pytest.approx(e[4] / 5, rel=1e-9)
    assert m["n_window"] == 6 and m["n_behind"] == 1 and m["in_view_frac"] == pytest.approx(5 / 6)
    ser = pixel_error_series(cfg, X, P)
    assert ser[3] == pytest.approx([FX * 0.6 / 4, 0.0], abs=1e-9)
    assert ser[4] == pytest.approx([0.0, FX * 0.4 / 4], abs=1e-9)
    assert np.all(np.isnan(ser[5]))
    # a target moving with the vehicle stays on p_i; a constant per-tick array is the
    # fixed target exactly
    Xm = X.copy()
    Xm[:, :3] += (P - TAG)
    pix, front, _ = target_pixels(cfg, Xm, P)
    assert np.allclose(pix, cfg.planner.pixel_target, atol=1e-9) and front.all()
    fixed = compute_metrics(cfg, t, Xm, U, TAG, 0.55, xg)
    tiled = compute_metrics(cfg, t, Xm, U, np.tile(TAG, (M, 1)), 0.55, xg)
    assert fixed == tiled
    with pytest.raises(MetricsError, match=r"target_world.*\(7, 3\)"):
        compute_metrics(cfg, t, X, U, P[:3], 0.55, xg)


# ---------------------------------------------------------------- the target predictor
def test_predictor_is_the_least_squares_line_without_process_noise():
    """q = 0 and a broad prior: the Kalman filter is the LS line through the detections."""
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.0, 4.0, 9))
    t[0] = 0.0
    truth = np.array([1.0, -2.0, 3.0, 3.0])                 # facing close to +pi ...
    rate = np.array([0.6, -0.3, 0.1, 0.05])                 # ... turning across it
    z = truth + rate * t[:, None] + rng.normal(0.0, 0.05, (t.size, 4))
    kf = TargetPredictor([0.05] * 4, accel_std=0.0, yaw_accel_std=0.0, rate_prior_std=1e3)
    for tk, zk in zip(t, z):
        kf.update(tk, zk[:3], math.remainder(zk[3], 2 * math.pi))   # wrapped yaw
    p, v, yaw, yaw_rate = kf.predict(5.0)
    for i in range(4):
        slope, icpt = np.polyfit(t, z[:, i], 1)
        assert [p[0], p[1], p[2], yaw][i] == pytest.approx(icpt + slope * 5.0, abs=1e-6)
        assert [v[0], v[1], v[2], yaw_rate][i] == pytest.approx(slope, abs=1e-6)
    assert yaw > math.pi                                    # continuous through the wrap


def test_predictor_on_noisy_detections_of_a_driving_tag(cfg):
    """2 Hz detections of a tag at 0.7 m/s with paper-sim's detection noise."""
    sc = load_scenario("moving-target")
    std = detection_std(cfg, sc)
    assert std[:2] == pytest.approx(np.hypot(0.05, 0.02 * np.hypot(*(
        Camera.from_config(cfg).p_cb + Camera.from_config(cfg).R_bc @ [0, 0, 4])[:2])))
    kf = TargetPredictor(std)
    rng = np.random.default_rng(11)
    v_true = np.array([0.7, 0.0, 0.0])
    one = TargetPredictor(std)
    one.update(0.0, TAG, -1.57)
    assert np.array_equal(one.predict(3.0)[0], TAG) and np.all(one.predict(3.0)[1] == 0)
    errs = []
    for k in range(13):                                     # t = 0 .. 6 s
        tk = 0.5 * k
        kf.update(tk, TAG + v_true * tk + rng.normal(0, std[:3]), -1.57 + rng.normal(0, std[3]))
        if k >= 4:
            errs.append(np.linalg.norm(kf.predict(tk)[1] - v_true))
    p, v, yaw, _ = kf.predict(7.0)
    sv = kf.rate_std()[:3]        # ~6 cm/s: 0.09 m detections, 5 cm/s² process noise
    assert np.all(sv < 0.07) and np.all(np.abs(v - v_true) < 3 * sv)
    assert np.linalg.norm(v - v_true) < 0.1 and max(errs) < 0.2
    s = kf.std(7.0)
    assert np.all(np.abs(p - (TAG + 7.0 * v_true)) < 3 * s[:3])
    assert abs(yaw + 1.57) < 3 * s[3]
    with pytest.raises(ValueError, match="time order"):
        kf.update(1.0, TAG, 0.0)
    with pytest.raises(ValueError, match="meas_std"):
        TargetPredictor([0.1, 0.1, 0.0, 0.1])


# ------------------------------------------------------------------------ scenarios
def test_moving_scenario_fields_and_goal(cfg):
    sc = load_scenario("moving-target")
    assert sc.moving and sc.target.velocity == (0.7, 0.0, 0.0)
    assert np.allclose(sc.target_at(2.0), TAG + [1.4, 0, 0], atol=1e-12)
    assert sc.target_at(np.array([0.0, 1.0])).shape == (2, 3)
    static = load_scenario("paper-sim")
    assert not static.moving and np.array_equal(static.target_at(5.0), static.target_world)
    assert np.array_equal(static.goal_at(cfg, 5.0), static.nominal_goal(cfg))
    # velocity and yaw rate: the goal at t sees the tag at t at d_T^C; its velocity is the
    # derivative of its position
    d = default_dict("moving-target")
    d["target"].update(velocity=[0.3, -0.2, 0.1], yaw_rate=0.15)
    sc2 = from_dict(d)
    cam = Camera.from_config(cfg)
    for t in (0.0, 1.5, 4.0):
        xg = sc2.goal_at(cfg, t)
        assert np.allclose(cam.point_in_camera(xg, sc2.target_at(t)), [0, 0, 4], atol=1e-12)
        h = 1e-6
        fd = (sc2.goal_at(cfg, t + h)[:3] - sc2.goal_at(cfg, t - h)[:3]) / (2 * h)
        assert np.allclose(xg[6:9], fd, atol=1e-6)
        mg = MovingGoal(cfg, sc2.desired_view, 0.0, sc2.target_world, sc2.target.velocity,
                        sc2.target.facing_yaw, sc2.target.yaw_rate)
        assert np.allclose(mg.state(t)[[0, 1, 2, 6, 7, 8]], xg[[0, 1, 2, 6, 7, 8]], atol=1e-12)
    # a static target's hash does not depend on spelling out zero motion
    d0 = default_dict("paper-sim")
    d0["target"].update(velocity=[0.0, 0.0, 0.0], yaw_rate=0.0)
    assert from_dict(d0).hash() == load_scenario("paper-sim").hash()
    assert from_dict(d).hash() != load_scenario("moving-target").hash()


@pytest.mark.parametrize("key,value,words", [
    ("velocity", [0.7, 0.0], ["target.velocity", "3 numbers"]),
    ("velocity", [0.7, float("nan"), 0.0], ["target.velocity[1]", "finite"]),
    ("velocity", [500.0, 0.0, 0.0], ["target.velocity[0]", "[-100, 100]"]),
    ("yaw_rate", 20.0, ["target.yaw_rate", "[-10, 10]"]),
    ("yaw_rate", "fast", ["target.yaw_rate", "number"]),
])
def test_moving_target_validation(key, value, words):
    d = default_dict("moving-target")
    d["target"][key] = value
    with pytest.raises(ConfigError) as ei:
        from_dict(d)
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), 25.0, True, "2"])
def test_bad_replan_rate(bad):
    with pytest.raises(ConfigError, match="replan_hz.*allowed \\[0, 20\\] Hz"):
        check_replan_hz(bad)
    assert check_replan_hz(0) == 0.0 and check_replan_hz(2) == 2.0


# ---------------------------------------------------------------- closed-loop flights


@pytest.fixture(scope="module")
def ctl(cfg, neo_build):
    return load_controllers(cfg, neo_build)


@pytest.fixture(scope="module")
def moving_short():
    d = default_dict("moving-target")
    d.update(name="moving-short", extra_time=1.5, t_f_values=[5.1], trials=1)
    return from_dict(d)


@pytest.mark.compiler
@pytest.mark.slow
def test_replanning_follows_a_moving_target(cfg, ctl, moving_short, tmp_path):
    tr, _ = ctl
    once = fly(cfg, moving_short, "ovs", 5.1, seed=2, tracker=tr)
    log = tmp_path / "replan.mcap"
    re = fly(cfg, moving_short, "ovs", 5.1, seed=2, tracker=tr, replan_hz=2.0,
             log=log)
    mo, mr = once.metrics, re.metrics
    # planning once flies to where the tag was at t = 0 and is left 0.7 m/s × 6.6 s behind
    assert mo["final_pos_err_true"] > 4.0 and mo["final_pos_err"] < 0.2
    # re-planning ends on the true moving goal and keeps the tag nearer the image centre
    assert mr["final_pos_err_true"] <= 0.2 and mr["final_pos_err"] <= 0.2
    assert mr["avg_px"] < 0.5 * mo["avg_px"] and mr["max_px"] < mo["max_px"]
    assert mr["in_view_frac"] == 1.0 and mr["tracker_failures"] == 0
    # the metrics saw the true tag at every tick
    assert np.allclose(re.target_path, moving_short.target_at(re.t), atol=1e-12)
    assert np.allclose(re.x_goal_true, moving_short.goal_at(cfg, re.t[-1]), atol=1e-12)
    # re-plans at 0.5, 1.0, ..., 4.0 s (t_f − t_r >= 1 s), then detections only
    times = [r["t"] for r in re.replans]
    assert times == pytest.approx(0.5 * np.arange(1, 14))
    solved = [r for r in re.replans if r["solved"]]
    assert [r["t"] for r in solved] == pytest.approx(0.5 * np.arange(1, 9))
    assert mr["n_replans"] == 8 and mr["replan_failed"] == 0 and mr["replan_not_visible"] == 0
    assert all(r["accepted"] and r["status"] == "success" and r["iterations"] > 0
               and 0 < r["solve_ms"] < 100 for r in solved)
    assert len(re.plans) == 9
    # the prediction has found the tag's velocity by the last re-plan
    assert np.allclose(solved[-1]["target_velocity"], [0.7, 0, 0], atol=0.15)
    msgs = read_mcap(log)
    assert len(msgs["/plan"]) == 9 and len(msgs["/replan"]) == len(re.replans)
    assert len(msgs["/target"]) == 1 + re.t.size
    s = json.loads(json.dumps(json_safe(re.summary())))
    assert s["replan_hz"] == 2.0 and len(s["replans"]) == 13
    # deterministic
    re2 = fly(cfg, moving_short, "ovs", 5.1, seed=2, tracker=tr, replan_hz=2.0)
    assert np.array_equal(re.x_true, re2.x_true)


@pytest.mark.compiler
@pytest.mark.slow
def test_replanning_a_static_target_changes_little(cfg, ctl):
    """paper-sim, t_f 6.6, seeds 0 and 1: the stated tolerance is a mean avg pixel error
    within 25 % of plan-once, the same max pixel error (±2 %), full view, and the goal
    reached (re-planning averages the detections: the final error to the true goal is no
    worse than plan-once + 3 cm)."""
    tr, _ = ctl
    sc = load_scenario("paper-sim")
    once = [fly(cfg, sc, "ovs", 6.6, seed=s, tracker=tr).metrics for s in (0, 1)]
    re = [fly(cfg, sc, "ovs", 6.6, seed=s, tracker=tr, replan_hz=2.0).metrics
          for s in (0, 1)]
    avg = lambda ms, k: float(np.mean([m[k] for m in ms]))  # noqa: E731
    assert avg(re, "avg_px") <= 1.25 * avg(once, "avg_px")
    assert avg(re, "max_px") == pytest.approx(avg(once, "max_px"), rel=0.02)
    assert all(m["in_view_frac"] == 1.0 and m["tracker_failures"] == 0 for m in re)
    assert all(m["n_replans"] == 11 and m["replan_failed"] == 0 for m in re)
    assert max(m["final_pos_err_true"] for m in re) <= 0.2
    assert avg(re, "final_pos_err_true") <= avg(once, "final_pos_err_true") + 0.03


@pytest.mark.compiler
@pytest.mark.slow
def test_experiment_compares_plan_once_and_replanning(cfg, neo_build, moving_short):
    res = run_experiment(cfg, moving_short, trials=1, jobs=1, lib=neo_build, progress=False,
                         replan_values=(0.0, 2.0), series_t_f=())
    keys = [(r["method"], r["t_f"], r["replan_hz"]) for r in res["runs"]]
    assert keys == [("ovs", 5.1, 0.0), ("pbvs", 5.1, 0.0), ("ovs", 5.1, 2.0), ("pbvs", 5.1, 2.0)]
    by = {(r["method"], r["replan_hz"]): r for r in res["runs"]}
    assert by[("ovs", 2.0)]["final_pos_err_true"] < 0.2 < by[("ovs", 0.0)]["final_pos_err_true"]
    assert by[("ovs", 2.0)]["n_replans"] == 8 and by[("ovs", 0.0)]["n_replans"] == 0
    text = format_replan_table(res)
    assert "re-plan 2 Hz" in text and "plan once" in text and "OVS" in text and "PBVS" in text
    assert "Table I" in format_tables(res)            # the paper tables of the plan-once runs


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.parametrize("cmd", ["fly", "experiment"])
@pytest.mark.parametrize("bad", ["-1", "nan"])
def test_cli_bad_replan_is_exit_2(cmd, bad, tmp_path):
    r = _cli(cmd, "--replan", bad, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "replan_hz" in lines[0] and "[0, 20] Hz" in lines[0]
