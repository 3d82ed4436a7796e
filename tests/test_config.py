import copy
import subprocess
import sys

import numpy as np
import pytest
import yaml

from tavn_gen.config import ConfigError, default_dict, from_dict, load_config


def _with(path, value):
    d = copy.deepcopy(default_dict())
    node = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return d


def test_default_loads(cfg):
    assert cfg.name == "neo" and cfg.prefix == "tavn"
    assert cfg.tracker.N == 20 and cfg.planner.N == 55
    assert cfg.camera.width == 752 and cfg.camera.fx == pytest.approx(448.1)


def test_H_follows_eq_4f(cfg):
    hx, hy = cfg.H.diagonal()
    assert hy == pytest.approx(hx * 752 / 480, rel=1e-15)


def test_H_portrait_camera_scales_x():
    d = _with("camera.width", 480)
    d["camera"]["height"] = 752
    c = from_dict(d)
    hx, hy = c.H.diagonal()
    assert hx == pytest.approx(hy * 752 / 480)  # the smaller side (x) gets sigma


def test_H_explicit():
    c = from_dict(_with("planner.H", [1.0, 2.0]))
    assert np.allclose(c.H.diagonal(), [1.0, 2.0])


@pytest.mark.parametrize("path,value,words", [
    ("plant.mass", -1.0, ["plant.mass", "-1.0", "(0, 10000]"]),
    ("model.tau_roll", 0.0, ["model.tau_roll", "(0, 10]"]),
    ("camera.fx", 0.0, ["camera.fx", "(0,"]),
    ("tracker.N", 0, ["tracker.N", "[1, 500]"]),
    ("tracker.N", 2.5, ["tracker.N", "integer"]),
    ("tracker.Q", [1.0, 2.0], ["tracker.Q", "9 numbers"]),
    ("tracker.dt", "fast", ["tracker.dt", "number"]),
    ("limits.u_min", [-0.4, -0.4, -1.5, 25.0], ["limits.u_min[3]", "limits.u_max[3]"]),
    ("camera.R_bc", [[1, 0, 0], [0, 1, 0], [0, 0.5, 1]], ["camera.R_bc", "rotation"]),
    ("prefix", "9bad", ["prefix", "C identifier"]),
    ("model.g", KeyError, ["model.g", "missing"]),
])
def test_bad_values_name_the_key(path, value, words):
    with pytest.raises(ConfigError) as e:
        from_dict(_with(path, value))
    msg = str(e.value)
    for w in words:
        assert w in msg, msg
    assert isinstance(e.value, ValueError)


def test_unknown_key_is_rejected():
    d = default_dict()
    d["tracker"]["dtt"] = 0.1
    with pytest.raises(ConfigError, match=r"tracker\.dtt: unknown key"):
        from_dict(d)


def test_missing_file():
    with pytest.raises(ConfigError, match="no such file"):
        load_config("/nonexistent/x.yaml")


def test_hash_is_stable_and_sensitive(cfg):
    assert cfg.hash() == load_config("neo").hash()
    assert from_dict(_with("tracker.dt", 0.05)).hash() != cfg.hash()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", *args],
                          capture_output=True, text=True)


def test_cli_config_show_roundtrips(cfg):
    r = _cli("config", "show")
    assert r.returncode == 0, r.stderr
    d = yaml.safe_load(r.stdout)
    d.pop("derived")
    assert from_dict(d).hash() == cfg.hash()


@pytest.mark.parametrize("path,value", [("plant.mass", -3.0), ("tracker.NN", 20)])
def test_cli_bad_config_one_line_exit_2(tmp_path, path, value):
    d = default_dict()
    section, key = path.split(".")
    d[section][key] = value
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(d))
    r = _cli("config", "show", "--config", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and path in lines[0]
