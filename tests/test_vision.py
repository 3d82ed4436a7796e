"""Rendered AprilTag images and their OpenCV detection against the known geometry."""
import numpy as np
import pytest

from tavn_gen.scenario import load_scenario
from tavn_gen.vision import TagCamera


@pytest.fixture(scope="module")
def scene(cfg):
    sc = load_scenario("paper-sim")
    t = sc.target
    return sc, TagCamera(cfg, t.position, t.facing_yaw, t.size, t.tag_id)


def _true_corners(tc, x):
    """Image corners of the black square by the pinhole model (independent of OpenCV)."""
    return np.array([tc.camera.project(x, tc.P + tc.R_IT @ p) for p in tc.object_points])


def test_detection_at_the_goal(cfg, scene):
    sc, tc = scene
    xg, P = sc.goal(cfg)
    det = tc.detect(tc.render(xg, np.random.default_rng(0)))
    assert det is not None and det.tag_id == 0
    # corners to sub-pixel accuracy (112 px tag), pose to ~1 cm at 4 m
    assert np.abs(det.corners - _true_corners(tc, xg)).max() < 0.5
    assert np.linalg.norm(det.p_T_C - tc.camera.point_in_camera(xg, P)) < 0.03
    R_IC, _ = tc.camera.camera_pose(xg)
    n_true = R_IC.T @ tc.R_IT[:, 2]
    assert np.degrees(np.arccos(np.clip(det.R_C_T[:, 2] @ n_true, -1, 1))) < 2.0
    g, P_est, _ = tc.goal(xg, sc.desired_view, np.random.default_rng(0))
    assert np.linalg.norm(g[:3] - xg[:3]) < 0.05 and abs(g[5] - xg[5]) < np.radians(2)
    assert np.linalg.norm(P_est - P) < 0.03


def test_detection_from_the_start_18m(cfg, scene):
    """At 18 m the tag is ~25 px wide: position to a few cm, orientation much worse
    (the planar-pose ambiguity of a small square): that is why the goal needs re-detection."""
    sc, tc = scene
    x0 = sc.x0
    det = tc.detect(tc.render(x0, np.random.default_rng(1)))
    assert det is not None
    _, P = sc.goal(cfg)
    true = tc.camera.point_in_camera(x0, P)
    assert np.linalg.norm(det.p_T_C - true) < 0.15
    assert np.abs(det.corners - _true_corners(tc, x0)).max() < 1.0


def test_no_detection_when_out_of_view_or_clipped(cfg, scene):
    sc, tc = scene
    xg, _ = sc.goal(cfg)
    away = xg.copy()
    away[5] += np.pi
    assert tc.render(away) is None or tc.detect(tc.render(away)) is None
    # yawed until the tag straddles the image's right border: clipped tags are not detected
    clipped = xg.copy()
    clipped[5] += np.radians(38.0)
    corners = _true_corners(tc, clipped)
    assert corners[:, 0].min() < cfg.camera.width < corners[:, 0].max()
    assert tc.detect(tc.render(clipped, np.random.default_rng(2))) is None


def test_rendering_is_deterministic(cfg, scene):
    sc, tc = scene
    xg, _ = sc.goal(cfg)
    a = tc.render(xg, np.random.default_rng(5))
    b = tc.render(xg, np.random.default_rng(5))
    assert np.array_equal(a, b) and a.shape == (cfg.camera.height, cfg.camera.width)
    assert not np.array_equal(a, tc.render(xg, np.random.default_rng(6)))


def test_bad_tag_arguments(cfg):
    with pytest.raises(ValueError, match="size"):
        TagCamera(cfg, [0, 0, 0], 0.0, size=0.0)
    with pytest.raises(ValueError, match="tag_id"):
        TagCamera(cfg, [0, 0, 0], 0.0, tag_id=100000)


def test_scenario_detector_field():
    from tavn_gen.config import ConfigError
    from tavn_gen.scenario import default_dict, from_dict
    base = from_dict(default_dict("paper-sim"))
    d = default_dict("paper-sim")
    d["detector"] = "camera"
    cam = from_dict(d)
    assert base.detector == "model" and cam.detector == "camera"
    assert base.hash() == load_scenario("paper-sim").hash() != cam.hash()
    d["detector"] = "lidar"
    with pytest.raises(ConfigError, match="detector"):
        from_dict(d)


@pytest.mark.compiler
@pytest.mark.slow
def test_camera_detection_flight_needs_redetection(cfg, neo_build):
    """Detected from 18 m the tag's facing is ~15° off (planar-pose ambiguity), so the
    goal is ~1 m off; re-planning at 2 Hz on closer detections ends at the true goal."""
    from tavn_gen.flight import fly
    from tavn_gen.scenario import default_dict, from_dict
    d = default_dict("paper-sim")
    d["detector"] = "camera"
    sc = from_dict(d)
    once = fly(cfg, sc, "ovs", 6.6, seed=0, lib=neo_build)
    replan = fly(cfg, sc, "ovs", 6.6, seed=0, lib=neo_build, replan_hz=2.0)
    assert np.linalg.norm(once.x_goal[:3] - once.x_goal_true[:3]) > 0.5
    assert once.metrics["final_pos_err_true"] > 0.5
    assert replan.metrics["final_pos_err_true"] < 0.1
    assert sum(r["accepted"] for r in replan.replans) >= 5
    assert replan.metrics["tracker_failures"] == 0 and replan.metrics["in_view_frac"] == 1.0
