
import numpy as np
import pytest
import yaml

from edits import with_value
from tavn_gen.camera import Camera
from tavn_gen.config import ConfigError
from tavn_gen.scenario import builtin_names, default_dict, from_dict, load_scenario


def _with(path, value):
    return with_value(default_dict(), path, value)


def test_paper_sim_loads():
    assert "paper-sim" in builtin_names()
    s = load_scenario("paper-sim")
    assert s.name == "paper-sim" and s.source == "builtin:paper-sim"
    assert np.array_equal(s.x0, [8, -12, 14, 0, 0, 1.918, 0, 0, 0])
    assert s.t_f_values == (10.2, 7.5, 6.6, 5.1) and s.trials == 10
    assert s.target.tag_id == 0 and s.target.size == 1.0
    assert s.desired_view == (0.0, 0.0, 4.0)
    assert s.wind.gust_std == 0.0 and s.external_force.gust_std == 0.0


def test_paper_sim_goal_is_exact(cfg):
    s = load_scenario("paper-sim")
    xg, P = s.goal(cfg)
    assert np.allclose(xg, [6, 2, 9.4, 0, 0, 1.57, 0, 0, 0], rtol=0, atol=1e-12)
    # the paper's rounded tag centre (docs/design.md §6)
    assert np.allclose(P, [5.948, 5.909, 7.972], atol=5e-4)
    # round trip: from the goal the tag is at d_T^C in the camera frame
    cam = Camera.from_config(cfg)
    assert np.allclose(cam.point_in_camera(xg, P), [0, 0, 4], atol=1e-12)
    assert np.allclose(cam.project(xg, P), cfg.planner.pixel_target, atol=1e-9)


def test_start_view_matches_paper(cfg):
    """docs/design.md §6: at the start the tag is about 103 px from the principal point, in view."""
    s = load_scenario("paper-sim")
    cam = Camera.from_config(cfg)
    assert cam.in_image(s.x0, s.target_world)
    err = np.linalg.norm(cam.project(s.x0, s.target_world) - [cam.K[0, 2], cam.K[1, 2]])
    assert 95 < err < 110


def test_nominal_speed_reproduces_paper_column(cfg):
    s = load_scenario("paper-sim")
    xg, _ = s.goal(cfg)
    paper = {10.2: 2.01, 7.5: 2.73, 6.6: 3.10, 5.1: 4.02}
    for tf, snom in paper.items():
        v = s.nominal_speed(xg, tf)
        assert v == pytest.approx(20.6 / tf, rel=1e-12)  # |Δx|+|Δy|+|Δz| = 2 + 14 + 4.6
        # the paper prints 3 digits of ~20.5/t_f (its goals carried detection noise)
        assert v == pytest.approx(snom, rel=7e-3)
    with pytest.raises(ConfigError, match="t_f"):
        s.nominal_speed(xg, 0.0)


def test_detected_goal_noise(cfg):
    s = load_scenario("paper-sim")
    x_nom, P_nom = s.goal(cfg)
    draws = []
    rng = np.random.default_rng(7)
    for _ in range(4000):
        xg, P = s.goal(cfg, rng)
        assert np.array_equal(P, P_nom)  # the true target never moves
        assert np.all(xg[[3, 4, 6, 7, 8]] == 0.0)
        draws.append(xg[[0, 1, 2, 5]] - x_nom[[0, 1, 2, 5]])
    draws = np.array(draws)
    assert np.allclose(draws.mean(0), 0, atol=4 * np.array([0.05, 0.05, 0.05, 0.02]) / np.sqrt(4000))
    assert np.allclose(draws.std(0), [0.05, 0.05, 0.05, 0.02], rtol=0.05)
    # reproducible from the seed
    a = s.goal(cfg, np.random.default_rng(3))[0]
    b = s.goal(cfg, np.random.default_rng(3))[0]
    assert np.array_equal(a, b)


def test_defaults_for_optional_sections():
    d = default_dict()
    for k in ("wind", "external_force", "detection_noise", "sensor_noise_scale", "trials",
              "extra_time"):
        del d[k]
    s = from_dict(d)
    assert s.wind.mean == (0.0, 0.0, 0.0) and s.trials == 10 and s.extra_time == 3.0
    assert np.all(s.detection_noise.std == 0) and s.sensor_noise_scale == 1.0


def test_load_from_file(tmp_path):
    d = _with("name", "windy")
    d["wind"] = {"mean": [1.0, 0.0, 0.0], "gust_std": 0.5, "gust_tau": 1.5}
    p = tmp_path / "windy.yaml"
    p.write_text(yaml.safe_dump(d))
    s = load_scenario(str(p))
    assert s.name == "windy" and s.wind.mean == (1.0, 0.0, 0.0) and s.source == str(p)
    assert s.hash() != load_scenario("paper-sim").hash()
    assert s.hash() == from_dict(d).hash()


@pytest.mark.parametrize("path,value,words", [
    ("start", [0.0] * 8, ["start", "9 numbers"]),
    ("start", [8, -12, 14, 2.0, 0, 0, 0, 0, 0], ["start[3]", "roll", "2.0"]),
    ("desired_view", [0.0, 0.0, -4.0], ["desired_view[2]", "-4.0", "(0, 1000]"]),
    ("t_f_values", [], ["t_f_values", "non-empty"]),
    ("t_f_values", [5.0, 0.0], ["t_f_values[1]", "0.0", "[0.01, 50]"]),
    ("trials", 0, ["trials", "[1, 100000]"]),
    ("trials", 2.5, ["trials", "integer"]),
    ("extra_time", -1.0, ["extra_time", "-1.0", "[0, 1000]"]),
    ("sensor_noise_scale", "big", ["sensor_noise_scale", "number"]),
    ("target.size", 0.0, ["target.size", "(0, 100]"]),
    ("target.tag_id", 600, ["target.tag_id", "[0, 586]"]),
    ("target.position", KeyError, ["target.position", "missing"]),
    ("detection_noise.yaw_std", -0.1, ["detection_noise.yaw_std", "[0, 1]"]),
    ("wind.gust_tau", 0.0, ["wind.gust_tau", "(0, 10000]"]),
    ("external_force.constant", [1.0, 2.0], ["external_force.constant", "3 numbers"]),
    ("name", "bad name!", ["name", "bad name!"]),
    ("desired_view", KeyError, ["desired_view", "missing"]),
    ("bogus", 1, ["bogus", "unknown key"]),
    ("wind.speed", 1, ["wind.speed", "unknown key"]),
])
def test_validation_errors(path, value, words):
    with pytest.raises(ConfigError) as ei:
        from_dict(_with(path, value))
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))


def test_missing_file():
    with pytest.raises(ConfigError, match="no such file.*paper-sim"):
        load_scenario("/nonexistent/scen.yaml")


def test_builtin_windy_is_paper_sim_in_wind():
    w, p = load_scenario("windy"), load_scenario("paper-sim")
    assert "windy" in builtin_names()
    assert np.linalg.norm(w.wind.mean) == pytest.approx(2.0) and w.wind.gust_std == 1.0
    assert (w.start, w.target, w.desired_view, w.detection_noise, w.t_f_values) == \
        (p.start, p.target, p.desired_view, p.detection_noise, p.t_f_values)
