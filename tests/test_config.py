import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from edits import with_value
from tavn_gen.config import ConfigError, default_dict, from_dict, load_config


def _with(path, value):
    return with_value(default_dict(), path, value)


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
    ("observer.f_max", 1e-310, ["observer.f_max", "allowed [2.22507e-308, 100]"]),  # C: >= DBL_MIN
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


def _without(*blocks):
    d = copy.deepcopy(default_dict())
    for b in blocks:
        del d[b]
    return d


def test_plant_and_sensors_are_optional(cfg):
    c = from_dict(_without("plant", "sensors"))
    assert c.plant is None and c.sensors is None
    assert "plant" not in c.to_dict() and "sensors" not in c.to_dict()
    assert c.codegen_hash() == cfg.codegen_hash() and c.hash() != cfg.hash()
    with pytest.raises(ConfigError, match=r"^plant: missing key \(the plant simulator needs"):
        from tavn_gen.plant import Plant
        Plant(c)
    with pytest.raises(ConfigError, match=r"^sensors: missing key"):
        from tavn_gen.plant import Sensors
        Sensors(c)


def test_codegen_hash_ignores_host_only_blocks(cfg):
    """A plant or sensor value changes the config hash but not the codegen hash; a
    value that generated code uses changes both."""
    for path, value in (("plant.mass", 3.5), ("plant.attitude.kp_roll", 60.0),
                        ("sensors.position_std", 0.05)):
        c = from_dict(_with(path, value))
        assert c.hash() != cfg.hash() and c.codegen_hash() == cfg.codegen_hash(), path
    for path, value in (("tracker.dt", 0.05), ("observer.q_vel", 0.2), ("model.tau_roll", 0.3)):
        c = from_dict(_with(path, value))
        assert c.codegen_hash() != cfg.codegen_hash(), path


@pytest.mark.parametrize("cmd", [["fly"], ["identify"], ["experiment"]])
def test_cli_fly_identify_need_a_plant(tmp_path, cmd):
    f = tmp_path / "noplant.yaml"
    f.write_text(yaml.safe_dump(_without("plant", "sensors")))
    r = _cli(*cmd, "--config", str(f))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "plant: missing key" in lines[0] and cmd[0] in lines[0], lines


def test_cli_config_show_without_plant(tmp_path):
    f = tmp_path / "noplant.yaml"
    f.write_text(yaml.safe_dump(_without("plant", "sensors")))
    r = _cli("config", "show", "--config", str(f))
    assert r.returncode == 0, r.stderr
    d = yaml.safe_load(r.stdout)
    d.pop("derived")
    assert "plant" not in d and from_dict(d).codegen_hash() == from_dict(_without("plant", "sensors")).codegen_hash()


def test_constraints_block_is_optional_and_validated(cfg):
    from tavn_gen import config as C
    assert cfg.constraints is None and "constraints" not in cfg.to_dict()
    d = C.default_dict()
    d["constraints"] = {"z_min": 0.5, "z_max": 9.0, "x_min": -5.0, "v_max": 3.0,
                        "tilt_max": 0.5, "weight": 200.0}
    c = C.from_dict(d)
    assert [r[0] for r in c.constraints.rows()] == ["x", "z", "roll", "pitch", "speed"]
    assert c.constraints.rows()[0] == ("x", (0,), -5.0, None)
    assert c.constraints.rows()[-1] == ("speed", (6, 7, 8), None, 3.0)
    assert c.constraints.tolerance == 0.01
    assert c.codegen_hash() != cfg.codegen_hash()
    for bad, words in (({"z_min": 3.0, "z_max": 1.0}, "constraints.z_min"),
                       ({}, "no bound given"),
                       ({"v_max": 0.0}, "constraints.v_max"),
                       ({"z_min": 1.0, "weight": 0.0}, "constraints.weight"),
                       ({"tilt_max": 2.0}, "constraints.tilt_max"),
                       ({"z_floor": 1.0}, "constraints.z_floor: unknown key")):
        d["constraints"] = bad
        with pytest.raises(C.ConfigError, match=words.replace(".", r"\.")):
            C.from_dict(d)


def test_constraints_in_manifest_and_planner_params():
    from tavn_gen import codegen, config as C
    d = C.default_dict()
    d["constraints"] = {"z_min": 0.5, "z_max": 9.0, "v_max": 3.0}
    files = codegen.render(C.from_dict(d))
    p = C.from_dict(d).prefix
    m = json.loads(files[f"{p}_manifest.json"])["constraints"]
    assert [r["name"] for r in m["rows"]] == ["z", "speed"]
    assert m["rows"][0] == {"name": "z", "state_index": [2], "lo": 0.5, "hi": 9.0}
    assert f"#define {p.upper()}_PLANNER_NSC 2 " in files[f"{p}_config.h"]
    h = files[f"{p}_config.h"]
    assert "_PLANNER_SC_HI { 9.0, 3.0 }" in h
    assert "_PLANNER_SC_LO { 0.5, -10000000000.0 }" in h
